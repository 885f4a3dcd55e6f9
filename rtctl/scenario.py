"""Scenario files (TOML): plants, drivers, tasks, rates, duration, output directory.

    [scenario]   name, duration_s, clock = "real" | "sim", tick_ms, output_dir
    [[plant]]    name, model (see plants.registry), driver = "inprocess", period_ms,
                 params = {...}, held_inputs = {signal = value}, [[plant.sensor_faults]]
    [[task]]     name, type (see rtctl.tasklib), period_ms, type-specific keys
    [[select]]   signal, mode, default, producers = [{mode = 1, task = "..."}, ...],
                 period_ms (optional: the selecting rate group; default the fastest consumer)
                 — one signal driven by different tasks in different modes
                 (``rtctl.runtime.scheduler.SignalSelect``; every switch is recorded)

``load_scenario(path)`` parses and validates everything that can be checked before a run
(keys, types, periods against the tick, plant steps, signal producers and consumers) and
raises ``ConfigError`` naming the file and key.
"""

from __future__ import annotations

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

DEFAULT_SCENARIO = "clutch_2l.toml"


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
class PlantSection:
    name: str
    model: str
    period_ms: float
    driver: str = "inprocess"
    params: dict[str, Any] = field(default_factory=dict)
    held_inputs: dict[str, Any] = field(default_factory=dict)
    sensor_faults: list[SensorFaultConfig] = field(default_factory=list)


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
    selects: list[SelectSection] = field(default_factory=list)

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


def load_scenario(path: str | Path) -> Scenario:
    data, file = read_toml(path, "scenario")
    return parse_scenario(data, file)


def parse_scenario(data: dict, file: str) -> Scenario:
    unknown = [k for k in data if k not in ("scenario", "plant", "task", "select")]
    if unknown:
        raise ConfigError("unknown top-level key (known: scenario, plant, task, select)", file=file, key=unknown[0])
    if "scenario" not in data:
        raise ConfigError("missing [scenario] table", file=file, key="scenario")
    sc = parse_section(ScenarioSection, data["scenario"], file=file, key="scenario")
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
        if ps.driver != "inprocess":
            raise ConfigError(f"unknown driver '{ps.driver}' (known: inprocess)", file=file, key=f"{key}.driver")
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
    scen = Scenario(file, sc, plants, tasks, selects)
    _check_names_and_signals(scen)
    return scen


def _check_period(period_ms: float, sc: ScenarioSection, file: str, key: str) -> None:
    try:
        period_to_ticks(period_ms, sc.tick_ms)
    except ValueError as exc:
        raise ConfigError(str(exc), file=file, key=key) from None


def build_plant(ps: PlantSection):
    """Construct the plant object (not yet reset/configured)."""
    return PLANT_TYPES[ps.model].build(dict(ps.params), ps.name)


def build_driver(ps: PlantSection):
    from drivers.inprocess import InProcessPlantDriver, SensorFault

    plant = build_plant(ps)
    faults = [SensorFault(f.signal, f.t_s, f.duration_s, f.value, f.kind) for f in ps.sensor_faults]
    return InProcessPlantDriver(ps.name, plant, ps.period_ms * 1e-3, held_inputs=ps.held_inputs, sensor_faults=faults)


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
            drv = build_driver(ps)
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key=key) from None
        for s in list(ps.held_inputs):
            if s not in drv.plant.inputs:
                raise ConfigError(f"plant '{ps.name}' has no input '{s}' (inputs: {', '.join(drv.plant.inputs)})", file=file, key=f"{key}.held_inputs")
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
