"""The CAN rig around a run: bus, plant-ECU processes, CPU accounting; all stopped on exit.

``with CanRig(scenario, clock=..., run_dir=...) as rig:`` brings up what the scenario's CAN
plants need and ``rig.binding`` tells the CAN drivers how to reach them:

- ``[can] bus = "simtime"``: one :class:`~drivers.simbus.SimCanNetwork` and every CAN plant's
  ECU in this process on the simulated clock (no processes, deterministic, wire timing);
- otherwise a bus spec (``"auto"``: vcan0 if present or creatable, else a local hub started
  now and stopped at the end) and one ``rtctl plant`` process per CAN plant, free-running or
  in lockstep, each started in its own session (so a Ctrl-C reaches only the supervisor,
  which stops them in order) with a parent-death signal (so they never outlive it).

On exit (normal, exception, Ctrl-C) the ECU processes get SIGTERM (then SIGKILL), the hub is
stopped, and ``can.json`` is written into the run directory: per ECU its counters and the
latency of the frames it received, the simulated bus load per frame id, and the CPU time of
every process of the run (supervisor, rate groups, ECUs, hub) sampled with psutil.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from rtctl.errors import RuntimeFault

ECU_PHASE = 0.7  # free-running ECU of the fastest period: its tick at t0 + 0.7 period (see CanRig._ecu_phase)
from rtctl.rig.scenario import CanBinding, CanSection, Scenario, build_plant, plant_frames_of


class CpuMonitor:
    """Samples the CPU time of this process, its descendants and extra pids (psutil) every
    ``interval_s``; a process that ends keeps its last sample (resolution ``interval_s``)."""

    def __init__(self, labels: dict[int, str] | None = None, interval_s: float = 0.2):
        import psutil

        self._psutil = psutil
        self.labels = dict(labels or {})
        self.interval_s = interval_s
        self._procs: dict[int, object] = {}
        self._first: dict[int, tuple[float, float]] = {}
        self._last: dict[int, tuple[float, float]] = {}
        self._names: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="rtctl-cpu-monitor", daemon=True)
        self.me = os.getpid()

    def watch(self, pid: int, label: str) -> None:
        self.labels[pid] = label

    def rebase(self) -> None:
        """Measure from now on (the run's start): forget the CPU time spent so far."""
        self._sample()
        self._first = dict(self._last)

    def start(self) -> "CpuMonitor":
        self._sample()
        self._thread.start()
        return self

    def stop(self) -> dict:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sample()
        out = {}
        for pid, (t1, c1) in self._last.items():
            t0, c0 = self._first[pid]
            label = self.labels.get(pid) or self._names.get(pid, str(pid))
            wall = max(t1 - t0, 1e-9)
            key = label if label not in out else f"{label} ({pid})"
            out[key] = {"pid": pid, "cpu_s": round(c1 - c0, 3), "wall_s": round(wall, 3), "cpu_percent": round(100 * (c1 - c0) / wall, 1)}
        return out

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._sample()

    def _sample(self) -> None:
        ps = self._psutil
        pids = {self.me, *self.labels}
        try:
            pids.update(c.pid for c in ps.Process(self.me).children(recursive=True))
        except ps.Error:
            pass
        now = time.monotonic()
        for pid in pids:
            p = self._procs.get(pid)
            try:
                if p is None:
                    p = self._procs[pid] = ps.Process(pid)
                ct = p.cpu_times()
                cpu = ct.user + ct.system
                if pid not in self._names:
                    parent = self.labels.get(p.ppid())  # a rate group of a node: "node agent1: rtctl-agent1-g1"
                    name = "supervisor" if pid == self.me else p.name()
                    self._names[pid] = f"{parent}: {name}" if parent else name
            except ps.Error:
                continue
            if pid not in self._first:
                self._first[pid] = (now, cpu)
            self._last[pid] = (now, cpu)


@dataclass
class _EcuProcess:
    name: str
    proc: subprocess.Popen
    stats_path: Path
    log_path: Path
    exit_code: int | None = None


@dataclass
class CanRig:
    scenario: Scenario
    clock: str
    run_dir: Path
    progress: object = lambda msg: None
    duration_s: float | None = None  # the run's duration when it overrides the scenario's (nodes run as long)
    binding: CanBinding | None = None
    bus_note: str = ""
    _handle: object = None
    _ecus: list = field(default_factory=list)
    _sim_ecus: list = field(default_factory=list)
    _sim_links: list = field(default_factory=list)
    _network: object = None
    _monitor: CpuMonitor | None = None
    _exited: bool = False
    _nodes: list = field(default_factory=list)
    t0_ns: int | None = None  # common start time of the supervisor's and the nodes' schedulers (free-running nodes)
    _status: str = "completed"
    plan: object = None  # CpuPlan (real clock, free-running ECUs; rtctl.rig.cpu_plan)
    _deaths: list = field(default_factory=list)  # processes of the rig that ended during the run
    _watch_stop: object = None
    _run_t0: float | None = None  # monotonic s when the groups were started (run_starts)
    _ecu_phase_ns: dict = field(default_factory=dict)

    @property
    def can(self) -> CanSection:
        return self.scenario.can or CanSection()

    # -- bring-up ------------------------------------------------------------------------------
    def __enter__(self) -> "CanRig":
        can = self.can
        mode = can.resolved_mode(self.clock)
        if can.bus == "simtime" and self.clock != "sim":
            raise RuntimeFault("the simulated-time CAN bus needs the simulated clock")
        if self.clock == "sim" and mode == "free" and can.bus != "simtime":
            raise RuntimeFault("free-running ECU processes need the real clock (mode = \"lockstep\" or bus = \"simtime\")")
        self.can_dir = Path(self.run_dir) / "can"
        self.can_dir.mkdir(parents=True, exist_ok=True)
        try:
            self._monitor = CpuMonitor().start()
            if self.clock == "real" and mode == "free" and can.bus != "simtime" and can.cpu_plan == "auto":
                self.plan = self._make_plan(can)
                self.progress(self.plan.summary_line())
            if can.bus == "simtime":
                self._bring_up_simtime(can)
            else:
                spec = self._bring_up_bus(can)
                self.binding = CanBinding(bus=spec, mode=mode, startup_timeout_s=can.startup_timeout_s,
                                          lockstep_timeout_s=can.lockstep_timeout_s)
                self._start_ecus(spec, mode, can)
                if self.scenario.nodes:
                    self._start_nodes(spec, mode, can)
        except BaseException:
            self.__exit__(*sys.exc_info())
            raise
        return self

    def _make_plan(self, can: CanSection):
        from rtctl.rig.cpu_plan import plan_rig
        from rtctl.platform.rt_os import available_cpus

        node_tasks = {t for n in self.scenario.nodes for t in n.tasks}
        periods = {t.period_ms for t in self.scenario.tasks if t.name not in node_tasks}
        periods |= {p.period_ms for p in self.scenario.plants if p.driver != "can"}
        periods |= {p.period_ms for p in self.scenario.can_plants}
        groups = [(f"g{ms:g}ms".replace(".", "p"), ms) for ms in sorted(periods)]
        task_period = {t.name: t.period_ms for t in self.scenario.tasks}
        nodes = [(n.name, task_period[n.tasks[0]]) for n in self.scenario.nodes]
        ecus = [(p.name, p.period_ms) for p in self.scenario.can_plants]
        uses_hub = can.bus.startswith("remote:") or (can.bus == "auto" and can.transport == "hub")
        return plan_rig(groups, ecus, nodes, hub=uses_hub, cpus=available_cpus())

    def group_schedule(self) -> tuple[dict | None, dict | None]:
        """(priorities, cpu_affinity) for the supervisor's rate groups from the plan (None, None without one)."""
        if self.plan is None:
            return None, None
        prios, cpus = {}, {}
        for p in self.plan.processes:
            if p.kind == "group":
                if p.priority is not None:
                    prios[p.name] = p.priority
                if p.cpus is not None:
                    cpus[p.name] = p.cpus
        return prios, (cpus or None)

    def _placement(self, name: str, can: CanSection, kind: str) -> tuple[int, list[int] | None]:
        """(SCHED_FIFO priority or 0, CPUs or None) of an ECU / the hub: the plan's, else the [can] keys."""
        if self.plan is not None:
            pl = self.plan.get(name)
            if pl is not None:
                return pl.priority or 0, list(pl.cpus) if pl.cpus else None
        hub_prio, ecu_prio = can.emulator_priorities()
        return (hub_prio if kind == "hub" else ecu_prio), can.emulator_cpu_list()

    def _bring_up_simtime(self, can: CanSection) -> None:
        from drivers.simbus import SimCanNetwork
        from plants.ecu import PlantEcu, attach_sim

        net = SimCanNetwork(bitrate=can.bitrate, stuffing=can.stuffing)
        self._network = net
        for i, ps in enumerate(self.scenario.can_plants):
            plant = build_plant(ps)
            frames = plant_frames_of(ps, plant)
            ecu = PlantEcu(ps.name, plant, frames, ps.period_ms * 1e-3, ecu_index=i,
                           faults=[f.fault() for f in ps.can_faults], late_check=True)
            self._sim_links.append(attach_sim(ecu, net, phase_s=ps.ecu_phase_ms * 1e-3))
            self._sim_ecus.append(ecu)
        self.binding = CanBinding(bus=net, mode="free", startup_timeout_s=can.startup_timeout_s)
        self.bus_note = f"simulated-time CAN at {can.bitrate} bit/s, {can.stuffing}-case bit stuffing"
        self.progress(self.bus_note)

    def _bring_up_bus(self, can: CanSection) -> str:
        from drivers.busup import bus_up, require_bus_up

        if can.bus != "auto":
            require_bus_up(can.bus)  # one line naming the spec, before any process is started
            self.bus_note = f"bus {can.bus} (given by the scenario)"
            return can.bus
        hub_prio, hub_cpus = self._placement("hub", can, "hub")
        self._handle = bus_up(detached=False, host="127.0.0.1", rt_priority=hub_prio, cpus=hub_cpus,
                              log_path=self.can_dir / "hub.log", create_vcan=can.create_vcan, transport=can.transport)
        if self._handle.pid:
            self._monitor.watch(self._handle.pid, "hub")
        self.bus_note = f"{self._handle.spec}: {self._handle.note} (brought up for this run)"
        self.progress(f"bus up: {self.bus_note}")
        return self._handle.spec

    def _start_ecus(self, spec: str, mode: str, can: CanSection) -> None:
        from drivers.busup import _pdeathsig, child_env

        for i, ps in enumerate(self.scenario.can_plants):
            stats = self.can_dir / f"ecu_{ps.name}.json"
            log = self.can_dir / f"ecu_{ps.name}.log"
            cmd = [sys.executable, "-m", "rtctl", "plant", ps.model, "--bus", spec, "--mode", mode,
                   "--period-ms", repr(ps.period_ms), "--name", ps.name, "--ecu-index", str(i),
                   "--params-json", json.dumps(ps.params), "--stats", str(stats),
                   "--connect-timeout", repr(can.startup_timeout_s)]
            for f in ps.can_faults:
                cmd += ["--fault", f.cli()]
            if mode == "free":
                cmd += ["--t0-from-stdin"]
            ecu_prio, cpus = self._placement(f"ecu {ps.name}", can, "ecu")
            if ecu_prio:
                cmd += ["--rt-priority", str(ecu_prio)]
            if cpus:
                cmd += ["--cpus", ",".join(str(c) for c in cpus)]
            with open(log, "ab") as lf:
                proc = subprocess.Popen(cmd, env=child_env(), stdin=subprocess.PIPE if mode == "free" else subprocess.DEVNULL,
                                        stdout=subprocess.PIPE, stderr=lf, start_new_session=True, preexec_fn=_pdeathsig,
                                        bufsize=0)
            self._ecus.append(_EcuProcess(ps.name, proc, stats, log))
            self._ecu_phase_ns[ps.name] = self._ecu_phase(ps)
            self._monitor.watch(proc.pid, f"ecu {ps.name}")
        deadline = time.monotonic() + can.startup_timeout_s
        for e in self._ecus:
            self._await_ready(e, "plant ECU", "ECU", deadline)
            e.proc.stdout.close()

    def _await_ready(self, e: _EcuProcess, kind: str, label: str, deadline: float) -> None:
        """Wait for process ``e``'s "ready" line (until ``deadline``, monotonic s); a process that
        exits or says anything else stops the run with the tail of its log."""
        line = _readline_until(e.proc, deadline)
        if not line.startswith("ready"):
            tail = e.log_path.read_text(errors="replace").strip().splitlines()[-3:]
            raise RuntimeFault(f"{kind} '{e.name}' did not start (exit {e.proc.poll()}): {' | '.join(tail)}")
        self.progress(f"{label} {e.name}: {line.strip()} (pid {e.proc.pid})")

    def run_finished(self, status: str) -> None:
        """The supervisor's run ended with ``status`` (nodes of an interrupted run are not waited for)."""
        self._status = status

    def run_starts(self) -> None:
        """Called right before the scheduler runs: CPU is accounted from here, and the ECU and
        node processes are watched (one that ends during the run is counted and reported)."""
        if self._monitor is not None:
            self._monitor.rebase()
        self._run_t0 = time.monotonic()
        if self._ecus or self._nodes:
            self._watch_stop = threading.Event()
            threading.Thread(target=self._watch, name="rtctl-rig-watch", daemon=True).start()

    def _watch(self) -> None:
        seen = set()
        run_s = self.duration_s if self.duration_s is not None else self.scenario.scenario.duration_s
        while not self._watch_stop.wait(0.05):
            for kind, procs in (("ECU", self._ecus), ("node", self._nodes)):
                for e in procs:
                    code = e.proc.poll()
                    if code is not None and e.name not in seen:
                        seen.add(e.name)
                        t0 = self.t0_ns / 1e9 if self.t0_ns else self._run_t0
                        t_run = time.monotonic() - t0
                        if kind == "node" and code == 0 and t_run >= run_s:
                            continue  # a node whose run is over ends by itself (the supervisor may still be writing)
                        self._deaths.append({"kind": kind, "name": e.name, "pid": e.proc.pid, "exit_code": code,
                                             "t_run_s": round(t_run, 3)})

    def _start_nodes(self, spec: str, mode: str, can: CanSection) -> None:
        """One `rtctl node` process per [[node]] (the scenario goes to them pickled)."""
        import pickle

        from drivers.busup import _pdeathsig, child_env
        from rtctl.rig.nodes import node_run_dir

        pick = self.can_dir / "scenario.pickle"
        pick.write_bytes(pickle.dumps(self.scenario))
        self._node_margin_ns = round(can.node_start_margin_s * 1e9)
        for n in self.scenario.nodes:
            out = node_run_dir(self.run_dir, n.name)
            log = self.can_dir / f"node_{n.name}.log"
            cmd = [sys.executable, "-m", "rtctl", "node", str(pick), "--name", n.name, "--bus", spec, "--mode", mode,
                   "--out", str(out)]
            if mode == "free":
                cmd += ["--t0-from-stdin"]
            if self.duration_s is not None:
                cmd += ["--duration", repr(float(self.duration_s))]
            pl = self.plan.get(f"node {n.name}") if self.plan is not None else None
            if pl is not None:
                cmd += ["--rt-priority", str(pl.priority or 0)]
                if pl.cpus:
                    cmd += ["--cpus", ",".join(map(str, pl.cpus))]
            with open(log, "ab") as lf:
                # unbuffered: the lines are read one at a time with select (a buffered reader would
                # swallow a second line and leave select waiting)
                proc = subprocess.Popen(cmd, env=child_env(), stdin=subprocess.PIPE if mode == "free" else subprocess.DEVNULL,
                                        stdout=subprocess.PIPE, stderr=lf, start_new_session=True, preexec_fn=_pdeathsig,
                                        bufsize=0)
            self._nodes.append(_EcuProcess(n.name, proc, out, log))
            self._monitor.watch(proc.pid, f"node {n.name}")
        deadline = time.monotonic() + can.startup_timeout_s
        for e in self._nodes:
            self._await_ready(e, "node", "node", deadline)
            if mode != "free":
                e.proc.stdout.close()

    def _ecu_phase(self, ps) -> int:
        """Free-running ECU tick phase [ns] after the run's t0: ``ecu_phase_ms`` when given, else
        ECU_PHASE of the period for an ECU as fast as the fastest group (its tick then falls where
        that group is idle, and the command it reads was sent in the same period), 0 otherwise
        (the ECU steps first in each period, as in lockstep)."""
        if ps.ecu_phase_ms:
            return round(ps.ecu_phase_ms * 1e6)
        fastest = min([t.period_ms for t in self.scenario.tasks] + [p.period_ms for p in self.scenario.plants])
        return round(ECU_PHASE * ps.period_ms * 1e6) if ps.period_ms <= fastest else 0

    def _start_ecus_on(self, t0_ns: int) -> None:
        for e in self._ecus:
            if e.proc.stdin is None:
                continue
            try:
                e.proc.stdin.write(f"start {t0_ns} {self._ecu_phase_ns.get(e.name, 0)}\n".encode())
                e.proc.stdin.close()
            except OSError:
                pass

    def on_ready(self) -> int | None:
        """The supervisor's groups are ready: wait until the free-running nodes' groups are
        (they configure meanwhile), then choose the common start time and send it to them and
        to the free-running ECUs (which move their tick grid onto it, plus their phase)."""
        nodes = [e for e in self._nodes if e.proc.stdin is not None]
        if not nodes:
            if not any(e.proc.stdin is not None for e in self._ecus):
                return None
            self.t0_ns = time.monotonic_ns() + round(self.can.node_start_margin_s * 1e9)
            self._start_ecus_on(self.t0_ns)
            return self.t0_ns
        deadline = time.monotonic() + self.can.startup_timeout_s
        for e in nodes:
            line = _readline_until(e.proc, deadline)
            if not line.startswith("groups ready"):
                tail = e.log_path.read_text(errors="replace").strip().splitlines()[-2:]
                raise RuntimeFault(f"node '{e.name}' did not get its groups ready (exit {e.proc.poll()}): {' | '.join(tail)}")
            e.proc.stdout.close()
        self.t0_ns = time.monotonic_ns() + self._node_margin_ns
        self._start_ecus_on(self.t0_ns)
        for e in nodes:
            try:
                e.proc.stdin.write(f"start {self.t0_ns}\n".encode())
                e.proc.stdin.close()
            except OSError:
                pass
        return self.t0_ns

    def ecu_pids(self) -> dict[str, int]:
        return {e.name: e.proc.pid for e in self._ecus}

    # -- shut-down -----------------------------------------------------------------------------
    def __exit__(self, *exc) -> None:
        if self._exited:
            return
        self._exited = True
        if self._watch_stop is not None:
            self._watch_stop.set()
        # nodes end with the run; after an interrupted or failed one they are stopped at once
        node_deadline = time.monotonic() + (15.0 if exc[0] is None and self._status == "completed" else 0.0)
        for e in self._nodes:
            try:
                e.proc.wait(timeout=max(0.01, node_deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                e.proc.send_signal(signal.SIGTERM)
        for e in self._nodes:
            try:
                e.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                e.proc.kill()
                e.proc.wait()
            e.exit_code = e.proc.returncode
            if e.proc.stdout and not e.proc.stdout.closed:
                e.proc.stdout.close()
        for e in self._ecus:
            if e.proc.poll() is None:
                e.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for e in self._ecus:
            try:
                e.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                e.proc.kill()
                e.proc.wait()
            e.exit_code = e.proc.returncode
            if e.proc.stdout and not e.proc.stdout.closed:
                e.proc.stdout.close()
        cpu = self._monitor.stop() if self._monitor is not None else {}
        for link in self._sim_links:
            link.close()
        hub_msg = ""
        if self._handle is not None:
            hub_msg = self._handle.stop()
            self.progress(f"bus down: {hub_msg}")
        try:
            self._write_report(cpu, hub_msg)
        except OSError:
            pass

    def _write_report(self, cpu: dict, hub_msg: str) -> None:
        ecus = {}
        for e in self._ecus:
            try:
                ecus[e.name] = json.loads(e.stats_path.read_text())
            except (OSError, ValueError):
                ecus[e.name] = {"error": "no statistics (the ECU process did not finish normally)"}
            ecus[e.name]["exit_code"] = e.exit_code
        for ecu in self._sim_ecus:
            ecus[ecu.name] = {**ecu.report(), "mode": "simulated time", "latency_kind": "queued -> received (simulated wire time)"}
        nodes = {e.name: {"exit_code": e.exit_code, "run_dir": str(e.stats_path), "log": str(e.log_path)} for e in self._nodes}
        report = {
            "bus": self.bus_note,
            "hub": hub_msg,
            "ecus": ecus,
            "nodes": nodes,
            "cpu": cpu,
            "ended_during_run": list(self._deaths),
            "cpu_plan": self.plan.as_dict() if self.plan is not None else None,
            "cpu_plan_line": self.plan.summary_line() if self.plan is not None else None,
        }
        if self._network is not None:
            report["simtime"] = {
                "bitrate": self._network.bitrate,
                "stuffing": self._network.stuffing,
                "total_load": self._network.total_load(),
                "frames": {f"0x{k:03X}": v for k, v in self._network.stats().items()},
                "max_tx_queue": {n.name: n.max_tx_queue for n in self._network.nodes},
            }
        tmp = self.can_dir / "can.json.tmp"
        tmp.write_text(json.dumps(report, indent=2, default=str))
        tmp.replace(self.can_dir / "can.json")
        rt = Path(self.run_dir) / "rt_os.json"
        if self.plan is not None and rt.is_file():  # the plan beside what each process was granted
            try:
                d = json.loads(rt.read_text())
                d["cpu_plan"] = self.plan.as_dict()
                d["cpu_plan_line"] = self.plan.summary_line()
                rt.write_text(json.dumps(d, indent=2, default=str))
            except (OSError, ValueError):
                pass


def _readline_until(proc: subprocess.Popen, deadline: float) -> str:
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    try:
        while time.monotonic() < deadline:
            if sel.select(timeout=min(0.2, max(0.0, deadline - time.monotonic()))):
                return proc.stdout.readline().decode(errors="replace")
            if proc.poll() is not None:
                return ""
        return ""
    finally:
        sel.close()
