"""Scenario files (TOML): plants, drivers, tasks, rates, duration, output directory.

    [scenario]   name, duration_s, clock = "real" | "sim", tick_ms, output_dir
    [can]        bus = "auto" | spec | "simtime", mode, bitrate, stuffing, ... (CanSection)
    [[plant]]    name, model (see plants.registry), driver = "inprocess" | "can", period_ms,
                 params = {...}, held_inputs = {signal = value}, [[plant.sensor_faults]],
                 dbc_quantise (inprocess), [[plant.can_faults]] and ecu_phase_ms (can)
    [[task]]     name, type (see rtctl.tasklib), period_ms, type-specific keys
    [[select]]   signal, mode, default, producers = [{mode = 1, task = "..."}, ...],
                 period_ms (optional: the selecting rate group; default the fastest consumer)
                 — one signal driven by different tasks in different modes
                 (``rtctl.runtime.scheduler.SignalSelect``; every switch is recorded)
    [[node]]     name, tasks, phase_ms: tasks that run as a separate process on the CAN bus

``load_scenario(path)`` parses and validates everything that can be checked before a run
(keys, types, periods against the tick, plant steps, signal producers and consumers) and
raises ``ConfigError`` naming the file and key.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from plants.registry import PLANT_TYPES
from rtctl.config import parse_section, read_toml
from rtctl.errors import ConfigError
from rtctl.signals import parse_signal
from rtctl.tasklib import TASK_TYPES

DEFAULT_SCENARIO = "msd_epsac.toml"  # the in-process reference scenario (tests, examples)
# what `rtctl run` runs without a file: the CAN rig (plant-ECU processes on a bus brought up
# for the run): clutch and hydrostat ECUs, the DNMPC agents as processes.
DEFAULT_RUN = "rig.toml"


@dataclass(frozen=True)
class ScenarioSection:
    name: str
    duration_s: float
    clock: str = "real"
    tick_ms: float = 1.0
    output_dir: str = "runs"
    spin_us: float = 80.0
    description: str = ""

    def __post_init__(self):
        if self.clock not in ("real", "sim"):
            raise ValueError(f"clock must be 'real' or 'sim', got {self.clock!r}")
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if not self.tick_ms > 0:
            raise ValueError(f"tick_ms must be > 0, got {self.tick_ms}")

    @property
    def tick_ns(self) -> int:
        return round(self.tick_ms * 1e6)


@dataclass(frozen=True)
class SensorFaultConfig:
    signal: str
    t_s: float
    duration_s: float
    value: float = math.nan
    kind: str = "value"  # "value": inject `value`; "freeze": hold the last reading

    def __post_init__(self):
        if self.kind not in ("value", "freeze"):
            raise ValueError(f"kind must be 'value' or 'freeze', got {self.kind!r}")


@dataclass(frozen=True)
class CanFaultConfig:
    """A transmit fault of a plant ECU (plants.ecu.EcuFault): drop, delay, duplicate, bad_crc,
    counter_jump, unknown_id; ``t_s`` is run time."""

    kind: str
    t_s: float
    frame: str = ""
    count: int = 1
    delay_ms: float = 0.0
    jump: int = 4
    frame_id: int = 0x6FF

    def __post_init__(self):
        self.fault()  # validates

    def fault(self):
        from plants.ecu import EcuFault

        return EcuFault(self.kind, self.t_s, self.frame, self.count, self.delay_ms, self.jump, self.frame_id)

    def cli(self) -> str:
        return (f"kind={self.kind},t={self.t_s!r},count={self.count},delay_ms={self.delay_ms!r},jump={self.jump},"
                f"id={self.frame_id}" + (f",frame={self.frame}" if self.frame else ""))


@dataclass(frozen=True)
class PlantSection:
    name: str
    model: str
    period_ms: float
    driver: str = "inprocess"
    params: dict[str, Any] = field(default_factory=dict)
    held_inputs: dict[str, Any] = field(default_factory=dict)
    sensor_faults: list[SensorFaultConfig] = field(default_factory=list)
    dbc_quantise: bool = False  # inprocess: apply the ECU frames' DBC scaling and cycles (the CAN path's values)
    can_faults: list[CanFaultConfig] = field(default_factory=list)  # can: faults the ECU injects when sending
    ecu_phase_ms: float = 0.0  # can on the simulated-time bus: the ECU's tick phase


@dataclass(frozen=True)
class CanSection:
    """[can]: how CAN plants are reached.

    ``bus``: "auto" (vcan0 if present or creatable, else a local hub started for the run and
    stopped after it), a bus spec (socketcan:IFACE, remote:ws://HOST:PORT/, virtual:NAME) or
    "simtime" (simulated-time CAN with in-process ECUs; sim clock only). ``mode``: "free"
    (ECU processes on the real clock) or "lockstep" (deterministic); default free on the real
    clock and lockstep on the simulated one.

    The processes that stand for hardware (the hub and the ECUs) run at SCHED_FIFO
    ``hub_rt_priority`` / ``ecu_rt_priority`` (0: normal scheduling) on ``emulator_cpus``:
    "auto" = every CPU but the last, which the scheduler gives the 1 ms group alone (with one
    CPU: no pinning and no real-time priority), "all", or a list like "0" / "0,1". Their
    default priorities are above the rate groups' (80 and below), which is harmless on CPUs
    the 1 ms group does not use and keeps a long slow-group computation from delaying the bus.
    """

    bus: str = "auto"
    transport: str = "auto"  # bus = "auto" without vcan0: "auto"/"unix" the hub-less unix bus, "hub" a python-can-remote hub
    mode: str = ""
    create_vcan: bool = True  # "auto": try `ip link add dev vcan0 type vcan` when vcan0 is missing
    bitrate: int = 500_000
    stuffing: str = "worst"
    startup_timeout_s: float = 20.0
    lockstep_timeout_s: float = 2.0
    ecu_rt_priority: int = 85
    hub_rt_priority: int = 86
    emulator_cpus: str = "auto"
    cpu_plan: str = "auto"  # "auto": rtctl.rig.cpu_plan places and prioritises every process; "manual": the keys above
    node_start_margin_s: float = 0.3  # free-running nodes: the common start time is this long after every group is ready

    def __post_init__(self):
        if self.mode not in ("", "free", "lockstep"):
            raise ValueError(f"mode must be 'free' or 'lockstep', got {self.mode!r}")
        if self.cpu_plan not in ("auto", "manual"):
            raise ValueError(f"cpu_plan must be 'auto' or 'manual', got {self.cpu_plan!r}")
        if self.transport not in ("auto", "unix", "hub"):
            raise ValueError(f"transport must be 'auto', 'unix' or 'hub', got {self.transport!r}")
        if self.stuffing not in ("worst", "exact", "none"):
            raise ValueError(f"stuffing must be 'worst', 'exact' or 'none', got {self.stuffing!r}")
        if self.bus not in ("auto", "simtime"):
            from drivers.canlink import parse_bus_spec

            parse_bus_spec(self.bus)
        for k in ("ecu_rt_priority", "hub_rt_priority"):
            if not 0 <= getattr(self, k) <= 99:
                raise ValueError(f"{k} must be 0..99, got {getattr(self, k)}")
        self.emulator_cpu_list()  # validates

    def emulator_cpu_list(self) -> list[int] | None:
        """CPUs for the hub and the ECUs (None: no pinning)."""
        from rtctl.platform.rt_os import available_cpus

        cpus = list(available_cpus())
        if self.emulator_cpus == "all":
            return None
        if self.emulator_cpus == "auto":
            return cpus[:-1] if len(cpus) >= 2 else None
        try:
            want = [int(c) for c in self.emulator_cpus.split(",")]
        except ValueError:
            raise ValueError(f"emulator_cpus must be 'auto', 'all' or a CPU list like '0,1', got {self.emulator_cpus!r}") from None
        bad = [c for c in want if c not in cpus]
        if bad:
            raise ValueError(f"emulator_cpus {want}: CPUs {bad} not available (available: {cpus})")
        return want

    def emulator_priorities(self) -> tuple[int, int]:
        """(hub, ecu) SCHED_FIFO priorities; 0 when the emulators would share the 1 ms group's CPU."""
        if self.emulator_cpus == "auto" and self.emulator_cpu_list() is None:
            return 0, 0
        return self.hub_rt_priority, self.ecu_rt_priority

    def resolved_mode(self, clock: str) -> str:
        return self.mode or ("lockstep" if clock == "sim" else "free")


@dataclass(frozen=True)
class SelectProducer:
    mode: int
    task: str


@dataclass(frozen=True)
class SelectSection:
    """[[select]]: ``signal`` comes from the task named for the current value of ``mode``,
    ``default`` for any other mode value."""

    signal: str
    mode: str
    producers: list[SelectProducer]
    default: float
    period_ms: float | None = None

    def __post_init__(self):
        if not self.producers:
            raise ValueError("producers must name at least one {mode = ..., task = ...}")
        modes = [p.mode for p in self.producers]
        if len(set(modes)) != len(modes):
            raise ValueError(f"mode values must be unique, got {modes}")

    def to_select(self, group: str | None):
        from rtctl.runtime.scheduler import SignalSelect

        return SignalSelect(self.signal, self.mode, {p.mode: p.task for p in self.producers}, self.default, group)


@dataclass
class Scenario:
    """A validated scenario. ``tasks``/``plants`` hold the typed configs, not live objects."""

    file: str
    scenario: ScenarioSection
    plants: list[PlantSection]
    tasks: list[Any]
    can: CanSection | None = None
    nodes: list[Any] = field(default_factory=list)  # rtctl.rig.nodes.NodeSection
    quantised_outputs: dict[str, list[str]] = field(default_factory=dict)  # task -> outputs published through their frame
    selects: list[SelectSection] = field(default_factory=list)

    @property
    def can_plants(self) -> list[PlantSection]:
        return [p for p in self.plants if p.driver == "can"]

    def period_ticks(self, period_ms: float) -> int:
        return period_to_ticks(period_ms, self.scenario.tick_ms)


def period_to_ticks(period_ms: float, tick_ms: float) -> int:
    k = round(period_ms / tick_ms)
    if k < 1 or abs(k * tick_ms - period_ms) > 1e-9 * max(period_ms, 1e-12):
        raise ValueError(f"period {period_ms} ms is not an integer multiple of the tick {tick_ms} ms")
    return k


def scenario_path(name: str) -> Path:
    """A scenario shipped with rtctl (rtctl/scenarios/<name>)."""
    return Path(str(resources.files("rtctl") / "scenarios" / name))


def default_scenario_path() -> Path:
    return scenario_path(DEFAULT_SCENARIO)


def default_run_path() -> Path:
    """The scenario `rtctl run` runs when given no file (the CAN rig)."""
    return Path(str(resources.files("rtctl") / "scenarios" / DEFAULT_RUN))


def load_scenario(path: str | Path) -> Scenario:
    data, file = read_toml(path, "scenario")
    return parse_scenario(data, file)


def parse_scenario(data: dict, file: str) -> Scenario:
    unknown = [k for k in data if k not in ("scenario", "can", "plant", "task", "node", "select")]
    if unknown:
        raise ConfigError("unknown top-level key (known: scenario, can, plant, task, node, select)", file=file, key=unknown[0])
    if "scenario" not in data:
        raise ConfigError("missing [scenario] table", file=file, key="scenario")
    sc = parse_section(ScenarioSection, data["scenario"], file=file, key="scenario")
    can = parse_section(CanSection, data["can"], file=file, key="can") if "can" in data else None
    if can is not None and can.bus == "simtime" and sc.clock != "sim":
        raise ConfigError("bus 'simtime' (simulated-time CAN) needs clock = \"sim\"", file=file, key="can.bus")
    if can is not None and sc.clock == "sim" and can.mode == "free" and can.bus != "simtime":
        raise ConfigError("free-running ECU processes need the real clock (use mode = \"lockstep\" or bus = \"simtime\")",
                          file=file, key="can.mode")
    plants_raw = data.get("plant", [])
    tasks_raw = data.get("task", [])
    if not isinstance(plants_raw, list) or not isinstance(tasks_raw, list):
        raise ConfigError("plant and task must be arrays of tables ([[plant]], [[task]])", file=file, key="plant" if not isinstance(plants_raw, list) else "task")
    plants = []
    for i, p in enumerate(plants_raw):
        key = f"plant[{i}]"
        ps = parse_section(PlantSection, p, file=file, key=key)
        if ps.model not in PLANT_TYPES:
            raise ConfigError(f"unknown plant model '{ps.model}' (known: {', '.join(sorted(PLANT_TYPES))})", file=file, key=f"{key}.model")
        if ps.driver not in ("inprocess", "can"):
            raise ConfigError(f"unknown driver '{ps.driver}' (known: inprocess, can)", file=file, key=f"{key}.driver")
        if ps.driver == "can" and ps.sensor_faults:
            raise ConfigError("sensor_faults are for the in-process driver; a CAN plant takes can_faults", file=file, key=f"{key}.sensor_faults")
        if ps.driver == "inprocess" and (ps.can_faults or ps.ecu_phase_ms):
            raise ConfigError("can_faults / ecu_phase_ms need driver = \"can\"", file=file, key=f"{key}.can_faults")
        _check_period(ps.period_ms, sc, file, f"{key}.period_ms")
        plants.append(ps)
    tasks = []
    for i, t in enumerate(tasks_raw):
        key = f"task[{i}]"
        if not isinstance(t, dict):
            raise ConfigError("must be a table", file=file, key=key)
        ttype = t.get("type")
        if ttype not in TASK_TYPES:
            raise ConfigError(f"unknown task type {ttype!r} (known: {', '.join(sorted(TASK_TYPES))})", file=file, key=f"{key}.type")
        cfg = parse_section(TASK_TYPES[ttype].config_cls, t, file=file, key=key)
        _check_period(cfg.period_ms, sc, file, f"{key}.period_ms")
        tasks.append(cfg)
    selects_raw = data.get("select", [])
    if not isinstance(selects_raw, list):
        raise ConfigError("select must be an array of tables ([[select]])", file=file, key="select")
    selects = []
    for i, t in enumerate(selects_raw):
        key = f"select[{i}]"
        sel = parse_section(SelectSection, t, file=file, key=key)
        if sel.period_ms is not None:
            _check_period(sel.period_ms, sc, file, f"{key}.period_ms")
        selects.append(sel)
    from rtctl.rig.nodes import NodeSection

    nodes_raw = data.get("node", [])
    if not isinstance(nodes_raw, list):
        raise ConfigError("node must be an array of tables ([[node]])", file=file, key="node")
    nodes = [parse_section(NodeSection, n, file=file, key=f"node[{i}]") for i, n in enumerate(nodes_raw)]
    if len({n.name for n in nodes}) != len(nodes):
        raise ConfigError("node names must be unique", file=file, key="node")
    plants = _hold_defaulted_inputs(plants, tasks)
    scen = Scenario(file, sc, plants, tasks, can=can, nodes=nodes, selects=selects)
    _check_names_and_signals(scen)
    if nodes:
        from rtctl.rig.nodes import plan_processes

        if not scen.can_plants:
            raise ConfigError("nodes talk over the CAN bus: the scenario needs a plant with driver = \"can\"", file=file, key="node")
        if can is not None and can.bus == "simtime":
            raise ConfigError("nodes are processes: they need a real bus, not \"simtime\"", file=file, key="can.bus")
        plan_processes(scen)  # validates the routing of every cross-process signal
    return scen


def _hold_defaulted_inputs(plants: list[PlantSection], tasks: list) -> list[PlantSection]:
    """A plant input with a default (``Plant.input_defaults``, e.g. the clutch's load selection
    ``clutch.load_scale[1]``) that no task produces is held at its default, as if the scenario
    had listed it under ``held_inputs``; one a task produces (or the scenario holds) is left alone.
    A plant or task that does not build is left to the signal check, which reports it by key."""
    defaults = {}
    for ps in plants:
        try:
            d = dict(getattr(build_plant(ps), "input_defaults", {}))
        except Exception:  # noqa: BLE001 - reported, keyed, by _check_names_and_signals
            d = {}
        defaults[ps.name] = {k: v for k, v in d.items() if k not in ps.held_inputs}
    if not any(defaults.values()):
        return plants
    produced: set[str] = set()
    for cfg in tasks:
        try:
            produced.update(build_task(cfg).outputs)
        except Exception:  # noqa: BLE001 - as above
            pass
    out = []
    for ps in plants:
        add = {k: v for k, v in defaults[ps.name].items() if k not in produced}
        out.append(dataclasses.replace(ps, held_inputs={**ps.held_inputs, **add}) if add else ps)
    return out


def _check_period(period_ms: float, sc: ScenarioSection, file: str, key: str) -> None:
    try:
        period_to_ticks(period_ms, sc.tick_ms)
    except ValueError as exc:
        raise ConfigError(str(exc), file=file, key=key) from None


def build_plant(ps: PlantSection):
    """Construct the plant object (not yet reset/configured)."""
    return PLANT_TYPES[ps.model].build(dict(ps.params), ps.name)


def plant_frames_of(ps: PlantSection, plant=None):
    """The ECU frames (drivers.frames.FrameSet) of a plant section."""
    from plants.registry import plant_frames

    plant = plant if plant is not None else build_plant(ps)
    return plant_frames(ps.model, plant.inputs, plant.outputs, ps.period_ms * 1e-3)


@dataclass(frozen=True)
class CanBinding:
    """How CAN drivers reach their ECUs in a run: a bus spec or a SimCanNetwork, and the mode."""

    bus: Any = "virtual:rtctl-validate"
    mode: str = "free"
    startup_timeout_s: float = 20.0
    lockstep_timeout_s: float = 2.0


def build_driver(ps: PlantSection, can: CanBinding | None = None, ecu_index: int = 0):
    """The driver of a plant section (not configured: no bus is opened here)."""
    from drivers.inprocess import InProcessPlantDriver, SensorFault

    plant = build_plant(ps)
    if ps.driver == "can":
        from drivers.can_driver import CanDriver

        can = can or CanBinding()
        frames = plant_frames_of(ps, plant)
        sensors = tuple(s for s in plant.outputs if s in frames.by_signal)
        actuators = tuple(s for s in plant.inputs if s not in ps.held_inputs)
        held = {k: float(v) for k, v in ps.held_inputs.items()}
        return CanDriver(ps.name, frames, sensors=sensors, actuators=actuators, period_s=ps.period_ms * 1e-3,
                         bus=can.bus, held_inputs=held, mode=can.mode, ecu_index=ecu_index,
                         startup_timeout_s=can.startup_timeout_s, lockstep_timeout_s=can.lockstep_timeout_s)
    faults = [SensorFault(f.signal, f.t_s, f.duration_s, f.value, f.kind) for f in ps.sensor_faults]
    frames = plant_frames_of(ps, plant) if ps.dbc_quantise else None
    return InProcessPlantDriver(ps.name, plant, ps.period_ms * 1e-3, held_inputs=ps.held_inputs, sensor_faults=faults,
                                frames=frames)


def build_task(cfg):
    return TASK_TYPES[cfg.type].build(cfg)


def _check_names_and_signals(scen: Scenario) -> None:
    file = scen.file
    names: dict[str, str] = {}
    producers: dict[str, str] = {}
    consumers: list[tuple[str, str, str]] = []
    selected: dict[str, tuple[SelectSection, str]] = {}
    for i, sel in enumerate(scen.selects):
        key = f"select[{i}]"
        try:
            sel.to_select(None)
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key=key) from None
        if sel.signal in selected:
            raise ConfigError(f"signal '{sel.signal}' is selected twice", file=file, key=f"{key}.signal")
        selected[sel.signal] = (sel, key)
    task_outputs: dict[str, tuple[str, ...]] = {}
    for i, ps in enumerate(scen.plants):
        key = f"plant[{i}]"
        if ps.name in names:
            raise ConfigError(f"name '{ps.name}' is used twice", file=file, key=f"{key}.name")
        names[ps.name] = key
        try:
            plant = build_plant(ps)
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key=key) from None
        for s in list(ps.held_inputs):
            if s not in plant.inputs:
                raise ConfigError(f"plant '{ps.name}' has no input '{s}' (inputs: {', '.join(plant.inputs)})", file=file, key=f"{key}.held_inputs")
            rng = getattr(plant, "input_ranges", {}).get(s)
            v = ps.held_inputs[s]
            if rng is not None and not (isinstance(v, (int, float)) and rng[0] <= v <= rng[1]):
                raise ConfigError(f"held input {s} = {v!r} is outside its range {rng[0]:g}..{rng[1]:g}", file=file, key=f"{key}.held_inputs")
        try:
            drv = build_driver(ps, CanBinding(mode=(scen.can or CanSection()).resolved_mode(scen.scenario.clock)))
            if ps.driver == "can":
                frames = drv.frames
                sent = {f.name for f in frames.frames_for(plant.outputs)}
                for f in ps.can_faults:
                    if f.kind != "unknown_id" and f.frame not in sent:
                        raise ConfigError(f"plant '{ps.name}': can_faults frame '{f.frame}' is not one its ECU sends "
                                          f"(it sends: {', '.join(sorted(sent))})", file=file, key=f"{key}.can_faults")
        except ConfigError as exc:
            if exc.file:
                raise
            raise ConfigError(str(exc), file=file, key=key) from None
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key=key) from None
        for f in ps.sensor_faults:
            if f.signal not in drv.sensors:
                raise ConfigError(f"plant '{ps.name}' has no sensor '{f.signal}' (sensors: {', '.join(drv.sensors)})", file=file, key=f"{key}.sensor_faults")
        for s in drv.sensors:
            producers[s] = f"plant '{ps.name}'"
        for s in drv.actuators:
            consumers.append((s, f"plant '{ps.name}'", key))
    for i, cfg in enumerate(scen.tasks):
        key = f"task[{i}]"
        if cfg.name in names:
            raise ConfigError(f"name '{cfg.name}' is used twice", file=file, key=f"{key}.name")
        names[cfg.name] = key
        try:
            task = build_task(cfg)
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key=key) from None
        task_outputs[cfg.name] = task.outputs
        for s in task.outputs:
            if s in selected:
                sel, skey = selected[s]
                if cfg.name not in {p.task for p in sel.producers}:
                    raise ConfigError(
                        f"signal '{s}' is selected by mode, but task '{cfg.name}' that produces it is not among "
                        f"its producers ({', '.join(p.task for p in sel.producers)})", file=file, key=key,
                    )
                producers[s] = f"selection {skey}"
                continue
            if s in producers:
                hint = " (declare a [[select]] to drive one signal from several tasks by mode)"
                raise ConfigError(f"signal '{s}' is produced twice ({producers[s]} and task '{cfg.name}'){hint}", file=file, key=key)
            producers[s] = f"task '{cfg.name}'"
        for s in task.inputs:
            consumers.append((s, f"task '{cfg.name}'", key))
    for sig, (sel, key) in selected.items():
        for j, p in enumerate(sel.producers):
            if p.task not in task_outputs:
                raise ConfigError(f"producer task '{p.task}' is not defined", file=file, key=f"{key}.producers[{j}].task")
            if sig not in task_outputs[p.task]:
                raise ConfigError(f"task '{p.task}' does not output '{sig}'", file=file, key=f"{key}.producers[{j}].task")
        consumers.append((sel.mode, f"selection of '{sig}'", f"{key}.mode"))
    for s, who, key in consumers:
        parse_signal(s)
        if s not in producers:
            hint = [p for p in producers if parse_signal(p).name == parse_signal(s).name]
            extra = f" (did you mean '{hint[0]}'? units differ)" if hint else ""
            raise ConfigError(f"{who} consumes signal '{s}' but nothing produces it{extra}", file=file, key=key)
