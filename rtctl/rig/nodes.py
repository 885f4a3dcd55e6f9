"""Tasks as separate processes on the CAN bus ("nodes"), e.g. the two DNMPC agents.

    [[node]]
    name = "dnmpc2"          # a separate process (`rtctl node FILE --name dnmpc2 ...`, started by `rtctl run`)
    tasks = ["dnmpc2"]       # the scenario's tasks that run there (one period)
    phase_ms = 50.0          # free-running: its releases lag the supervisor's by this much

Every signal that one process produces and another consumes travels as a CAN frame: the
plant ECUs' frames (drivers/dbc/*_ecu.dbc) or the exchange frames (drivers/dbc/dnmpc_agents.dbc).
A frame is sent by the process that produces its signals (all of them: a ConfigError names a
frame whose signals come from two processes) and received by every process that consumes one
of them; the supervisor ("main") receives every frame, so its run directory records all of it.

Order within a step (what makes a lockstep run equal to the in-process one): ECUs, then main,
then the nodes in declaration order; a node's tasks must come after every main task of their
period in the task list, as in the in-process scenario. A lockstep receiver at step k waits for
a frame's transmission of step k (its producer runs before it) or k - 1 (after it): exactly
what tasks of one rate group see in-process (outputs of earlier tasks of this release, of later
tasks of the previous one). In lockstep the ECU steps once main's STEP(k) and every command
frame due at step k (from any process) have arrived.

:func:`inprocess_reference` rewrites a scenario into the single-process run with the same
quantisation: CAN plants in-process with ``dbc_quantise``, nodes merged into main, and every
output that crosses processes in an exchange frame published through that frame's encode/decode.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from rtctl.errors import ConfigError

MAIN = "main"


@dataclass(frozen=True)
class NodeSection:
    name: str
    tasks: list[str]
    phase_ms: float = 0.0

    def __post_init__(self):
        if not self.tasks:
            raise ValueError("a node needs at least one task (tasks = [...])")
        if not self.name.replace("_", "").replace("-", "").isalnum() or self.name == MAIN:
            raise ValueError(f"node name {self.name!r} must be letters, digits, '_' or '-' (and not 'main')")


@dataclass(frozen=True)
class CanDriverSpec:
    """One CAN driver of one process."""

    name: str
    plant: str | None  # the CAN plant whose frames it handles (None: exchange frames)
    frames: object  # FrameSet
    sensors: tuple[str, ...]
    actuators: tuple[str, ...]
    held: dict
    period_ms: float
    ecu_index: int
    ecu_owner: bool  # resets/steps the ECU in lockstep (main's plant drivers)
    rx_lag: dict  # frame id -> 0 | 1 (lockstep: which step's transmission a read waits for)


@dataclass
class ProcessPlan:
    order: tuple[str, ...]
    task_process: dict[str, str]
    producer: dict[str, str]  # signal -> process | "ecu:<plant>"
    drivers: dict[str, list[CanDriverSpec]] = field(default_factory=dict)
    node_period_ms: float | None = None
    exchange_signals: dict[str, str] = field(default_factory=dict)  # signal -> exchange frame name

    def rank(self, who: str) -> int:
        return -1 if who.startswith("ecu:") else self.order.index(who)


# The scenario's sections are used duck-typed here (rtctl.rig.scenario imports this module to
# validate [[node]] sections, so this one builds plants, tasks and frames from the registries).
def _build_plant(ps):
    from plants.registry import PLANT_TYPES

    return PLANT_TYPES[ps.model].build(dict(ps.params), ps.name)


def _build_task(cfg):
    from rtctl.tasklib import TASK_TYPES

    return TASK_TYPES[cfg.type].build(cfg)


def _plant_frames(ps, plant):
    from plants.registry import plant_frames

    return plant_frames(ps.model, plant.inputs, plant.outputs, ps.period_ms * 1e-3)


def exchange_frames():
    """Frames that are not a plant ECU's: drivers/dbc files other than *_ecu.dbc and the lockstep one."""
    from drivers.frames import DBC_DIR, LOCKSTEP_DBC, load_dbc
    from plants.registry import plant_dbc_files

    fs = None
    for p in sorted(DBC_DIR.glob("*.dbc")):
        if p.name in plant_dbc_files() or p.name == LOCKSTEP_DBC:
            continue
        f = load_dbc(p)
        fs = f if fs is None else fs + f
    return fs


def plan_processes(scen) -> ProcessPlan:
    """Assign tasks to processes and route every cross-process signal through a frame."""
    file = scen.file
    nodes = list(scen.nodes)
    order = (MAIN, *(n.name for n in nodes))
    task_cfg = {cfg.name: cfg for cfg in scen.tasks}
    task_process = {name: MAIN for name in task_cfg}
    for i, n in enumerate(nodes):
        key = f"node[{i}]"
        if n.name in task_cfg or n.name in {p.name for p in scen.plants}:
            raise ConfigError(f"node name '{n.name}' is also a task or plant name", file=file, key=f"{key}.name")
        for t in n.tasks:
            if t not in task_cfg:
                raise ConfigError(f"node '{n.name}' names task '{t}', which the scenario does not have", file=file, key=f"{key}.tasks")
            if task_process[t] != MAIN:
                raise ConfigError(f"task '{t}' is in two nodes ('{task_process[t]}' and '{n.name}')", file=file, key=f"{key}.tasks")
            task_process[t] = n.name
        periods = {task_cfg[t].period_ms for t in n.tasks}
        if len(periods) != 1:
            raise ConfigError(f"node '{n.name}': its tasks must share one period, got {sorted(periods)} ms", file=file, key=f"{key}.tasks")
    node_periods = {task_cfg[n.tasks[0]].period_ms for n in nodes}
    if len(node_periods) > 1:
        raise ConfigError(f"all nodes must run at one period, got {sorted(node_periods)} ms", file=file, key="node")
    node_period = next(iter(node_periods)) if node_periods else None
    # task order per period: main tasks, then node 1's, node 2's, ... (in-process equivalence)
    last_rank: dict[float, int] = {}
    for i, cfg in enumerate(scen.tasks):
        r = order.index(task_process[cfg.name])
        if r < last_rank.get(cfg.period_ms, 0):
            raise ConfigError(f"task '{cfg.name}' ({task_process[cfg.name]}) comes after a task of a later node in the "
                              f"{cfg.period_ms:g} ms group; list main's tasks first, then each node's, in node order",
                              file=file, key=f"task[{i}]")
        last_rank[cfg.period_ms] = r

    producer: dict[str, str] = {}
    consumers: dict[str, set[str]] = {}
    tasks = {cfg.name: _build_task(cfg) for cfg in scen.tasks}
    for name, t in tasks.items():
        for s in t.outputs:
            producer[s] = task_process[name]
        for s in t.inputs:
            consumers.setdefault(s, set()).add(task_process[name])
    plant_frames = {}
    plants = {}
    for ps in scen.plants:
        plant = _build_plant(ps)
        plants[ps.name] = plant
        who = f"ecu:{ps.name}" if ps.driver == "can" else MAIN
        for s in plant.outputs:
            producer[s] = who
        for s in plant.inputs:
            if s in ps.held_inputs:
                producer[s] = MAIN
            consumers.setdefault(s, set()).add(who)
        if ps.driver == "can":
            plant_frames[ps.name] = _plant_frames(ps, plant)
    xf = exchange_frames()
    plan = ProcessPlan(order=order, task_process=task_process, producer=producer, node_period_ms=node_period)
    # every cross-process signal needs a frame
    carried = {}
    for pname, fs in plant_frames.items():
        for s in fs.signals:
            carried[s] = ("plant", pname)
    for s in (xf.signals if xf else ()):
        carried.setdefault(s, ("exchange", None))
    for s, who in producer.items():
        for c in consumers.get(s, ()):
            if c != who and s not in carried:
                raise ConfigError(f"signal '{s}' goes from {_desc(who)} to {_desc(c)} but no frame carries it "
                                  f"(add it to a DBC in drivers/dbc, or keep both in one process)", file=file, key="node")
    frames_all = [*(f for fs in plant_frames.values() for f in fs.frames), *(xf.frames if xf else ())]
    for f in frames_all:
        prods = {producer[s.name] for s in f.signals if s.name in producer}
        if len(prods) > 1:
            raise ConfigError(f"frame {f.name} carries signals from {', '.join(sorted(map(_desc, prods)))}; "
                              f"a frame has one sender", file=file, key="node")
    plan.exchange_signals = {s.name: f.name for f in (xf.frames if xf else ()) for s in f.signals}

    can_index = {ps.name: i for i, ps in enumerate(scen.can_plants)}
    for proc in order:
        specs = []
        for ps in scen.can_plants:
            fs = plant_frames[ps.name]
            plant = plants[ps.name]
            tx = tuple(s for s in plant.inputs if producer.get(s) == proc and s not in ps.held_inputs)
            held = {k: float(v) for k, v in ps.held_inputs.items()} if proc == MAIN else {}
            rx = tuple(s for s in fs.signals if producer.get(s, proc) != proc
                       and s in producer and (proc == MAIN or proc in consumers.get(s, ())))
            if proc != MAIN and not tx and not rx:
                continue
            period = ps.period_ms if proc == MAIN else node_period
            specs.append(CanDriverSpec(
                name=ps.name, plant=ps.name, frames=fs, sensors=rx, actuators=tx, held=held, period_ms=period,
                ecu_index=can_index[ps.name], ecu_owner=proc == MAIN,
                rx_lag={f.frame_id: _lag(plan, proc, f, producer) for f in fs.frames_for(rx)},
            ))
        if xf is not None and nodes:
            tx = tuple(s for s in xf.signals if producer.get(s) == proc)
            rx = tuple(s for s in xf.signals if s in producer and producer[s] != proc
                       and (proc == MAIN or proc in consumers.get(s, ())))
            if tx or rx:
                specs.append(CanDriverSpec(
                    name="bus" if proc == MAIN else f"{proc}_bus", plant=None, frames=xf.subset(xf.frames_for((*tx, *rx))),
                    sensors=rx, actuators=tx, held={}, period_ms=node_period, ecu_index=0, ecu_owner=False,
                    rx_lag={f.frame_id: _lag(plan, proc, f, producer) for f in xf.frames_for(rx)},
                ))
        plan.drivers[proc] = _merge_by_period(specs, proc)
    return plan


def _merge_by_period(specs: list[CanDriverSpec], proc: str) -> list[CanDriverSpec]:
    """One driver (one bus connection) per period: fewer hub clients, each frame copied fewer
    times. A period with two ECU owners keeps them apart (each resets and steps its ECU)."""
    from drivers.frames import FrameSet

    out = []
    by_period: dict[float, list[CanDriverSpec]] = {}
    for sp in specs:
        by_period.setdefault(sp.period_ms, []).append(sp)
    for period, group in by_period.items():
        owners = [sp for sp in group if sp.ecu_owner]
        if len(group) == 1 or len(owners) > 1:
            out.extend(group)
            continue
        head = owners[0] if owners else group[0]
        name = head.name if owners else (f"{proc}_can" if proc != MAIN else "can")
        out.append(CanDriverSpec(
            name=name, plant=head.plant, frames=FrameSet([f for sp in group for f in sp.frames.frames]),
            sensors=tuple(s for sp in group for s in sp.sensors), actuators=tuple(s for sp in group for s in sp.actuators),
            held={k: v for sp in group for k, v in sp.held.items()}, period_ms=period, ecu_index=head.ecu_index,
            ecu_owner=bool(owners), rx_lag={k: v for sp in group for k, v in sp.rx_lag.items()},
        ))
    return out


def _desc(who: str) -> str:
    return f"the ECU of plant '{who[4:]}'" if who.startswith("ecu:") else ("the supervisor (main)" if who == MAIN else f"node '{who}'")


def _lag(plan: ProcessPlan, proc: str, frame, producer: Mapping[str, str]) -> int:
    prod = next(producer[s.name] for s in frame.signals if s.name in producer)
    return 1 if plan.rank(prod) > plan.rank(proc) else 0


def build_can_driver(spec: CanDriverSpec, binding):
    from drivers.can_driver import CanDriver

    return CanDriver(spec.name, spec.frames, sensors=spec.sensors, actuators=spec.actuators,
                     period_s=spec.period_ms * 1e-3, bus=binding.bus, held_inputs=spec.held, mode=binding.mode,
                     ecu_index=spec.ecu_index, startup_timeout_s=binding.startup_timeout_s,
                     lockstep_timeout_s=binding.lockstep_timeout_s, ecu_owner=spec.ecu_owner, rx_lag=spec.rx_lag)


# -- the in-process reference ------------------------------------------------------------------


def inprocess_reference(scen):
    """The same scenario in one process with the CAN path's quantisation (module docstring)."""
    plan = plan_processes(scen) if scen.nodes else None
    plants = [dataclasses.replace(p, driver="inprocess", dbc_quantise=True, can_faults=[], ecu_phase_ms=0.0)
              if p.driver == "can" else p for p in scen.plants]
    quantised = {}
    if plan is not None:
        for s, fname in plan.exchange_signals.items():
            who = plan.producer.get(s)
            if who in plan.order and any(c != who for c in _consumer_processes(scen, plan, s)):
                task = next(cfg.name for cfg in scen.tasks if s in _outputs_of(cfg))
                quantised.setdefault(task, []).append(s)
    return dataclasses.replace(scen, plants=plants, can=None, nodes=[], quantised_outputs=quantised)


def _outputs_of(cfg) -> tuple[str, ...]:
    return _build_task(cfg).outputs


def _consumer_processes(scen, plan, signal) -> set[str]:
    return {plan.task_process[cfg.name] for cfg in scen.tasks if signal in _build_task(cfg).inputs}


def quantise_outputs(task, signals, frames):
    """Publish ``signals`` of ``task``'s outputs through their frame's encode/decode (what a
    receiver in another process gets). Wraps the instance's ``update``; returns the task."""
    by_frame: dict[int, list[str]] = {}
    for s in signals:
        by_frame.setdefault(frames.by_signal[s].frame_id, []).append(s)
    groups = [(frames.by_id[fid], tuple(sig)) for fid, sig in by_frame.items()]
    original = task.update

    def update(t_s, inputs):
        out = original(t_s, inputs)
        for f, sig in groups:
            q = frames.quantise(f, out)
            for s in sig:
                out[s] = q[s]
        return out

    task.update = update
    return task


def node_run_dir(run_dir: Path, node: str) -> Path:
    return Path(run_dir) / "nodes" / node
