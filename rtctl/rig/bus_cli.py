"""CLI: ``rtctl bus up|down|status`` and ``rtctl plant MODEL --bus SPEC`` (a plant-ECU process).

    rtctl bus up [--name N] [--no-vcan] [--transport auto|unix|hub] [--host 127.0.0.1] [--port 0] [--allow-non-loopback]
        vcan0 if present or creatable, else the hub-less unix bus (--transport hub: a local
        python-can-remote hub); the spec to use is the last line
    rtctl bus down [--name N]       stop what `bus up` started
    rtctl bus status [--name N]
    rtctl plant MODEL --bus SPEC [--mode free|lockstep] [--period-ms P] [--param K=V ...]
                [--fault kind=drop,frame=F,t=2.0,count=3 ...] [--duration S] [--stats FILE]
        run one plant as a CAN ECU (MODEL: clutch, hydrostat or any registered plant model)
    rtctl node FILE --name NODE --bus SPEC --out DIR [--mode free|lockstep] [--t0-ns T]
        run the tasks of one [[node]] of a scenario as a process on the bus (rtctl run does this)
"""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path

PLANT_ALIASES = {"clutch": "wet_clutch", "hydrostat": "hydrostat", "msd": "msd_discrete"}


def _cmd_bus_up(args) -> int:
    from drivers.busup import bus_up, load_handle, save_handle

    old = load_handle(args.name)
    if old is not None and old.alive():
        print(f"bus '{args.name}' is already up ({old.note})", file=sys.stderr)
        print(old.spec)
        return 0
    h = bus_up(prefer_vcan=not args.no_vcan, create_vcan=not args.no_vcan, host=args.host, port=args.port,
               allow_non_loopback=args.allow_non_loopback, detached=True, transport=args.transport, name=args.name)
    f = save_handle(args.name, h)
    print(f"bus '{args.name}' up: {h.note} (state {f}); stop it with `rtctl bus down"
          f"{'' if args.name == 'default' else ' --name ' + args.name}`", file=sys.stderr)
    print(h.spec)
    return 0


def _cmd_bus_down(args) -> int:
    from drivers.busup import forget_handle, load_handle

    h = load_handle(args.name)
    if h is None:
        print(f"bus '{args.name}' is not up (no state file)", file=sys.stderr)
        return 0
    print(f"bus '{args.name}': {h.stop()}")
    forget_handle(args.name)
    return 0


def _cmd_bus_status(args) -> int:
    from drivers.busup import load_handle

    h = load_handle(args.name)
    if h is None:
        print(f"bus '{args.name}': down")
        return 1
    print(f"bus '{args.name}': {'up' if h.alive() else 'gone (stale state file)'} — {h.note}")
    print(h.spec)
    return 0 if h.alive() else 1


def resolve_plant_model(name: str) -> str:
    from plants.registry import PLANT_TYPES
    from rtctl.errors import ConfigError

    model = PLANT_ALIASES.get(name, name)
    if model not in PLANT_TYPES:
        raise ConfigError(f"unknown plant '{name}' (known: {', '.join(sorted({*PLANT_ALIASES, *PLANT_TYPES}))})")
    return model


def _parse_params(pairs: list[str], params_json: str | None) -> dict:
    from rtctl.errors import ConfigError

    params = json.loads(params_json) if params_json else {}
    for p in pairs:
        k, sep, v = p.partition("=")
        if not sep:
            raise ConfigError(f"--param {p!r}: expected KEY=VALUE")
        try:
            params[k] = float(v)
        except ValueError:
            raise ConfigError(f"--param {p!r}: value must be a number") from None
    return params


def build_ecu(model: str, *, name: str, params: dict, period_ms: float | None, ecu_index: int, faults, late_check: bool):
    """The :class:`~plants.ecu.PlantEcu` of a registered plant model (not connected)."""
    from plants.ecu import PlantEcu
    from plants.registry import PLANT_TYPES, plant_dbc, plant_frames

    plant = PLANT_TYPES[model].build(dict(params), name)
    if period_ms is None:
        if plant_dbc(model):
            frames = plant_frames(model, plant.inputs, plant.outputs, plant.dt_s)
            period_s = min(f.cycle_s for f in frames.frames if f.cycle_s)
        else:
            period_s = plant.dt_s
    else:
        period_s = period_ms * 1e-3
    frames = plant_frames(model, plant.inputs, plant.outputs, period_s)
    return PlantEcu(name, plant, frames, period_s, ecu_index=ecu_index, faults=faults, late_check=late_check)


def _cmd_plant(args) -> int:
    from drivers.canlink import CanLink, parse_bus_spec
    from drivers.frames import DBC_DIR
    from plants.ecu import install_stop_signals, parse_fault, process_cpu_s, run_free, run_lockstep
    from rtctl.errors import ConfigError
    from rtctl.platform.rt_os import apply_affinity, apply_sched_fifo, set_process_name

    model = resolve_plant_model(args.model)
    params = _parse_params(args.param, args.params_json)
    if args.dump_dbc:
        from plants.registry import PLANT_TYPES, generated_dbc_text, plant_dbc

        plant = PLANT_TYPES[model].build(dict(params), args.name or model)
        if plant_dbc(model):
            print((DBC_DIR / plant_dbc(model)).read_text(), end="")
        else:
            print(generated_dbc_text(model, plant.inputs, plant.outputs, (args.period_ms or plant.dt_s * 1e3) * 1e-3), end="")
        return 0
    if not args.bus:
        raise ConfigError("rtctl plant needs --bus SPEC (e.g. the last line of `rtctl bus up`)")
    try:
        faults = [parse_fault(f) for f in args.fault]
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    from drivers.busup import require_bus_up

    require_bus_up(args.bus)
    name = args.name or model
    late_check = args.mode == "free" and parse_bus_spec(args.bus).stamp_clock == "monotonic"
    ecu = build_ecu(model, name=name, params=params, period_ms=args.period_ms, ecu_index=args.ecu_index,
                    faults=faults, late_check=late_check)
    from drivers.canlink import link_io_for

    per_tick = sum(1.0 / max(rf.cycle_steps, 1) for rf in ecu.receiver.all)
    link = CanLink(args.bus, rx_ids=[*ecu.receiver.by_id, ecu.lock.frame_id],
                   io="thread" if args.mode == "lockstep" else link_io_for(args.bus, per_tick),
                   send_timeout_s=2.0 if args.mode == "lockstep" else 0.0)
    set_process_name(f"ecu-{name}")
    stop = threading.Event()
    install_stop_signals(stop)
    rt = {"affinity": apply_affinity(args.cpus).__dict__ if args.cpus else None,
          "sched_fifo": apply_sched_fifo(args.rt_priority).__dict__ if args.rt_priority else None}
    link.open(timeout_s=args.connect_timeout)
    print(f"ready {name} {model} {args.mode} period {ecu.period_s * 1e3:g} ms on {args.bus}", flush=True)
    cpu0 = process_cpu_s()
    try:
        if args.mode == "lockstep":
            timing = run_lockstep(ecu, link, stop)
        else:
            epoch = None
            if args.t0_from_stdin:  # the rig sends "start T0_NS PHASE_NS" once its groups are ready
                from plants.ecu import Epoch

                epoch = Epoch()

                def read_start():
                    parts = sys.stdin.readline().split()
                    if len(parts) == 3 and parts[0] == "start":
                        epoch.set(int(parts[1]) + int(parts[2]))

                threading.Thread(target=read_start, name="ecu-epoch", daemon=True).start()
            timing = run_free(ecu, link, stop, duration_s=args.duration, spin_ns=int(args.spin_us * 1e3), epoch=epoch)
    finally:
        link.close()
    report = ecu.report()
    report.update({"model": model, "mode": args.mode, "bus": args.bus, "latency_kind": link.spec.latency_kind,
                   "link_io": link.io, "io_policy": link.io_policy, "transport": link.transport_stats(),
                   "timing": timing, "cpu_s": process_cpu_s() - cpu0, "rt_os": rt, "link": link.counters.__dict__})
    if args.stats:
        out = Path(args.stats)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(report, indent=2, default=str))
        tmp.replace(out)
    st = report["stats"]
    print(f"ecu {name}: {st['steps']} steps, {report['rx_totals']['accepted']} command frames, "
          f"{st['command_timeouts']} command time-outs, cpu {report['cpu_s']:.2f} s", file=sys.stderr)
    return 0


def _cmd_node(args) -> int:
    import os
    import signal

    from rtctl.errors import ConfigError
    from rtctl.rig.run import build_groups
    from rtctl.platform.rt_os import rate_monotonic_priorities, set_process_name
    from rtctl.runtime.scheduler import Scheduler, SchedulerConfig
    from rtctl.rig.scenario import CanBinding, CanSection, load_scenario

    if args.file.endswith(".pickle"):  # written by the rig (the scenario may have no TOML file)
        import pickle

        scen = pickle.loads(Path(args.file).read_bytes())
    else:
        scen = load_scenario(args.file)
    node = next((n for n in scen.nodes if n.name == args.name), None)
    if node is None:
        raise ConfigError(f"scenario has no node '{args.name}' (nodes: {', '.join(n.name for n in scen.nodes) or 'none'})",
                          file=scen.file, key="node")
    can = scen.can or CanSection()
    from drivers.busup import require_bus_up

    require_bus_up(args.bus)
    binding = CanBinding(bus=args.bus, mode=args.mode, startup_timeout_s=can.startup_timeout_s,
                         lockstep_timeout_s=can.lockstep_timeout_s)
    groups = build_groups(scen, binding, process=node.name)
    set_process_name(f"node-{node.name}")

    def terminate(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminate)
    duration = args.duration if args.duration is not None else scen.scenario.duration_s
    sc = scen.scenario
    if args.mode == "lockstep":
        for g in groups:  # connect before the run: the supervisor resets the ECU only after "ready"
            for d in g.drivers:
                d.configure()
        cfg = SchedulerConfig(duration_s=duration, tick_ns=sc.tick_ns, clock="sim")
    else:
        if args.t0_ns is None and not args.t0_from_stdin:
            raise ConfigError("a free-running node needs --t0-ns or --t0-from-stdin (the rig's common start time)")
        # rate-monotonic among all the run's periods, as if the node's group were one of main's
        periods = {f"main-{t.period_ms:g}": scen.period_ticks(t.period_ms) for t in scen.tasks}
        periods.update({f"main-plant-{p.period_ms:g}": scen.period_ticks(p.period_ms) for p in scen.plants})
        mine = {g.name: g.period_ticks for g in groups}
        rm = rate_monotonic_priorities({**periods, **mine}, 80)
        cpus = can.emulator_cpu_list()
        if args.rt_priority is not None:  # the rig's CPU plan (rtctl.rig.cpu_plan)
            rm = {g: args.rt_priority for g in mine}
            cpus = args.cpus
        cfg = SchedulerConfig(
            duration_s=duration, tick_ns=sc.tick_ns, clock="real", spin_ns=round(sc.spin_us * 1e3),
            priorities={g: rm[g] for g in mine} if all(rm[g] for g in mine) else None,
            cpu_affinity={g: tuple(cpus) for g in mine} if cpus else None,
            sched_fifo=bool(all(rm[g] for g in mine)),
        )
    print(f"ready node {node.name} ({', '.join(node.tasks)}) {args.mode} on {args.bus}", flush=True)
    on_ready = None
    if args.mode != "lockstep":
        def on_ready() -> int | None:
            """Our groups are configured: say so, then take the common start time from the supervisor."""
            if args.t0_ns is not None:
                return int(args.t0_ns) + round(node.phase_ms * 1e6)
            print("groups ready", flush=True)
            line = sys.stdin.readline().split()
            if len(line) != 2 or line[0] != "start":
                raise KeyboardInterrupt  # the supervisor gave up: end without running
            return int(line[1]) + round(node.phase_ms * 1e6)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        res = Scheduler(cfg, groups).run(out, on_ready=on_ready)
    except KeyboardInterrupt:
        return 1
    print(f"node {node.name}: {res.status}, run directory {out} (pid {os.getpid()})", file=sys.stderr)
    return 0 if res.status == "completed" else 1


def add_commands(sub) -> None:
    b = sub.add_parser("bus", help="bring a CAN bus up or down (vcan0, else a local python-can-remote hub)")
    bsub = b.add_subparsers(dest="bus_cmd", required=True, parser_class=type(b))
    s = bsub.add_parser("up", help="vcan0 if present or creatable, else a hub on 127.0.0.1; prints the spec last")
    s.add_argument("--name", default="default")
    s.add_argument("--no-vcan", action="store_true", help="do not use or create vcan0")
    s.add_argument("--transport", choices=("auto", "unix", "hub"), default="auto",
                   help="without vcan0: the hub-less unix bus (auto, unix) or a python-can-remote hub (hub, for a bus across hosts)")
    s.add_argument("--host", default="127.0.0.1", help="hub address (loopback unless --allow-non-loopback)")
    s.add_argument("--port", type=int, default=0, help="hub port (0: a free one)")
    s.add_argument("--allow-non-loopback", action="store_true")
    s.set_defaults(fn=_cmd_bus_up)
    s = bsub.add_parser("down", help="stop what `rtctl bus up` started")
    s.add_argument("--name", default="default")
    s.set_defaults(fn=_cmd_bus_down)
    s = bsub.add_parser("status", help="is the bus up? prints its spec")
    s.add_argument("--name", default="default")
    s.set_defaults(fn=_cmd_bus_status)

    p = sub.add_parser("plant", help="run a plant as a CAN ECU process (clutch, hydrostat or any registered plant)")
    p.add_argument("model")
    p.add_argument("--bus", help="bus spec: socketcan:vcan0 | remote:ws://127.0.0.1:PORT/ | virtual:NAME")
    p.add_argument("--mode", choices=["free", "lockstep"], default="free")
    p.add_argument("--period-ms", type=float, help="ECU period (default: its fastest frame's cycle)")
    p.add_argument("--name", help="ECU name (default: the model)")
    p.add_argument("--ecu-index", type=int, default=0, help="address in RTCTL_LOCKSTEP frames")
    p.add_argument("--param", action="append", default=[], metavar="K=V", help="plant parameter")
    p.add_argument("--params-json", help="plant parameters as one JSON object")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="transmit fault kind=drop|delay|duplicate|bad_crc|counter_jump|unknown_id,frame=F,t=S[,count=N,delay_ms=D,jump=J,id=0x6FF]")
    p.add_argument("--duration", type=float, help="stop after this many seconds (free mode)")
    p.add_argument("--stats", help="write the ECU's counters and latencies (JSON) here at exit")
    p.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (0: normal scheduling)")
    p.add_argument("--cpus", type=lambda s: [int(c) for c in s.split(",")], help="CPU affinity, e.g. 0 or 0,1")
    p.add_argument("--spin-us", type=float, default=0.0, help="busy-wait this long before each tick")
    p.add_argument("--t0-from-stdin", action="store_true",
                   help="free: move the tick grid to T0 + PHASE when 'start T0_NS PHASE_NS' comes on stdin (rtctl run does this)")
    p.add_argument("--connect-timeout", type=float, default=10.0)
    p.add_argument("--dump-dbc", action="store_true", help="print the ECU's DBC file and exit")
    p.set_defaults(fn=_cmd_plant)

    n = sub.add_parser("node", help="run the tasks of one [[node]] of a scenario as a process on the CAN bus")
    n.add_argument("file")
    n.add_argument("--name", required=True)
    n.add_argument("--bus", required=True)
    n.add_argument("--mode", choices=["free", "lockstep"], default="free")
    n.add_argument("--out", required=True, help="the node's run directory")
    n.add_argument("--t0-ns", type=int, help="free: CLOCK_MONOTONIC start time shared with the supervisor")
    n.add_argument("--t0-from-stdin", action="store_true", help="free: read 'start T0' from stdin (rtctl run does this)")
    n.add_argument("--duration", type=float)
    n.add_argument("--rt-priority", type=int, help="free: SCHED_FIFO priority of the node's groups (0: SCHED_OTHER; the rig's CPU plan)")
    n.add_argument("--cpus", type=lambda s: [int(c) for c in s.split(",")], help="free: CPU set of the node's groups")
    n.set_defaults(fn=_cmd_node)
