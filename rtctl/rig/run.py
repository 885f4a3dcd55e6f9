"""Run a scenario on the scheduler and summarise a run directory.

``run_scenario`` turns a validated :class:`~rtctl.rig.scenario.Scenario` into rate groups (one
per distinct period; plants' drivers and tasks of that period, in file order), runs them on
the chosen clock and returns a :class:`ScenarioRun` whose ``summary_text()`` is what
``rtctl run`` prints. ``report_text`` is ``rtctl report``.
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from rtctl.runtime.recorder import load_run
from rtctl.runtime.recording import RecordingSink
from rtctl.runtime.scheduler import RateGroup, RunResult, Scheduler, SchedulerConfig
from rtctl.runtime.timing import format_table
from rtctl.rig.scenario import CanBinding, Scenario, build_driver, build_task


def build_groups(scen: Scenario, can: CanBinding | None = None, process: str = "main") -> list[RateGroup]:
    """One rate group per period, named ``g<period>ms``, drivers before tasks.

    ``can``: how the CAN plants' drivers reach their ECUs (from :class:`~rtctl.rig.can_rig.CanRig`).
    ``process``: with ``[[node]]`` sections, the process whose tasks and CAN drivers to build
    ("main": the supervisor's; or a node's name), see :mod:`rtctl.rig.nodes`.
    """
    by_ticks: dict[int, dict] = {}

    def add(period_ms: float, kind: str, obj) -> None:
        k = scen.period_ticks(period_ms)
        by_ticks.setdefault(k, {"drivers": [], "tasks": [], "ms": period_ms})[kind].append(obj)

    if scen.nodes:
        from rtctl.rig.nodes import build_can_driver, plan_processes

        plan = plan_processes(scen)
        binding = can or CanBinding()
        if process == "main":
            for ps in scen.plants:
                if ps.driver != "can":
                    add(ps.period_ms, "drivers", build_driver(ps))
        for spec in plan.drivers[process]:
            add(spec.period_ms, "drivers", build_can_driver(spec, binding))
        cfgs = [cfg for cfg in scen.tasks if plan.task_process[cfg.name] == process]
    else:
        can_index = {ps.name: i for i, ps in enumerate(scen.can_plants)}
        for ps in scen.plants:
            add(ps.period_ms, "drivers", build_driver(ps, can, can_index.get(ps.name, 0)))
        cfgs = list(scen.tasks)
    quantise = None
    if scen.quantised_outputs:
        from rtctl.rig.nodes import exchange_frames, quantise_outputs

        quantise = exchange_frames()
    for cfg in cfgs:
        task = build_task(cfg)
        if quantise is not None and cfg.name in scen.quantised_outputs:
            task = quantise_outputs(task, scen.quantised_outputs[cfg.name], quantise)
        add(cfg.period_ms, "tasks", task)
    groups = []
    for k in sorted(by_ticks):
        g = by_ticks[k]
        name = f"g{g['ms']:g}ms".replace(".", "p")
        if process != "main":
            name = f"{process}-{name}"  # a node's groups (process names, reports)
        groups.append(RateGroup(name=name, period_ticks=k, tasks=g["tasks"], drivers=g["drivers"]))
    return groups


def build_selects(scen: Scenario, groups: list[RateGroup]):
    """The scenario's [[select]] declarations, each bound to its rate group by period."""
    by_ticks = {g.period_ticks: g.name for g in groups}
    out = []
    for sel in scen.selects:
        group = None
        if sel.period_ms is not None:
            k = scen.period_ticks(sel.period_ms)
            if k not in by_ticks:
                from rtctl.errors import ConfigError

                raise ConfigError(f"no rate group runs at period_ms = {sel.period_ms}", file=scen.file, key="select.period_ms")
            group = by_ticks[k]
        out.append(sel.to_select(group))
    return out


@dataclass
class ScenarioRun:
    scenario: Scenario
    result: RunResult

    @property
    def ok(self) -> bool:
        return self.result.status == "completed"

    def summary_text(self) -> str:
        return report_text(self.result.run_dir)


def run_scenario(
    scen: Scenario,
    *,
    clock: str | None = None,
    duration_s: float | None = None,
    output_dir: str | None = None,
    run_dir: Path | None = None,
    progress: Callable[[str], None] = lambda msg: None,
    sinks: Sequence[RecordingSink] = (),
) -> ScenarioRun:
    """Run ``scen``; ``run_dir`` (default: a timestamped folder under the output directory)
    gets the run directory and ``run.mcap``; ``sinks`` get the recording live too."""
    sc = scen.scenario
    clock = clock or sc.clock
    duration = duration_s if duration_s is not None else sc.duration_s
    if run_dir is None:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        run_dir = Path(output_dir or sc.output_dir) / f"{sc.name}-{stamp}"
    config = SchedulerConfig(duration_s=duration, tick_ns=sc.tick_ns, clock=clock, spin_ns=round(sc.spin_us * 1e3))
    run_dir = Path(run_dir)
    if scen.can_plants:
        from rtctl.rig.can_rig import CanRig

        with CanRig(scen, clock=clock, run_dir=run_dir, progress=progress, duration_s=duration) as rig:
            groups = build_groups(scen, rig.binding)
            prios, cpus = rig.group_schedule()
            if prios is not None:
                import dataclasses

                config = dataclasses.replace(config, priorities=prios, cpu_affinity=cpus or "auto")
            rig.run_starts()
            result = _run_groups(scen, config, groups, run_dir, progress, clock, duration, sinks, on_ready=rig.on_ready)
            rig.run_finished(result.status)
    else:
        result = _run_groups(scen, config, build_groups(scen), run_dir, progress, clock, duration, sinks)
    progress(f"run directory: {result.run_dir}")
    return ScenarioRun(scen, result)


def _run_groups(scen: Scenario, config: SchedulerConfig, groups, run_dir: Path, progress, clock: str, duration: float,
                sinks: Sequence[RecordingSink] = (), on_ready=None) -> RunResult:
    progress(
        f"running '{scen.scenario.name}' for {duration:g} s on the {clock} clock: "
        + ", ".join(f"{g.name} ({len(g.drivers)} driver(s), {len(g.tasks)} task(s))" for g in groups)
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "scenario.json").write_text(json.dumps({"file": scen.file, "name": scen.scenario.name}, indent=2))
    selects = build_selects(scen, groups)
    return Scheduler(config, groups, selects).run(run_dir, sinks=sinks, metadata={"scenario": scenario_metadata(scen)},
                                                  on_ready=on_ready)


def scenario_metadata(scen: Scenario) -> dict:
    """What the recording keeps about the scenario: file, name, description and its text."""
    try:
        text = Path(scen.file).read_text()
    except OSError:
        text = None
    sc = scen.scenario
    return {
        "file": str(scen.file), "name": sc.name, "description": sc.description, "toml": text,
        "config": {"scenario": asdict(sc), "plants": [asdict(p) for p in scen.plants], "tasks": [asdict(t) for t in scen.tasks],
                   "selects": [asdict(s) for s in scen.selects]},
    }


def _constraint_lines(run) -> list[str]:
    """Closed-loop check of the EPSAC tasks' constraints against the recorded signals."""
    try:
        info = json.loads((Path(run.run_dir) / "scenario.json").read_text())
        from rtctl.rig.scenario import load_scenario

        scen = load_scenario(info["file"])
    except (OSError, ValueError, KeyError):
        return []
    lines = []
    for cfg in scen.tasks:
        if cfg.type != "epsac":
            continue
        c = cfg.constraints
        for sig, lo, hi in ((cfg.output, c.u_min, c.u_max), (cfg.measurement, c.y_min, c.y_max)):
            try:
                _, v = run.signal(sig)
            except KeyError:
                continue
            v = v[np.isfinite(v)]
            if v.size == 0:
                continue
            tol = 1e-9
            viol = int(np.sum((v < (lo if lo is not None else -np.inf) - tol) | (v > (hi if hi is not None else np.inf) + tol)))
            rng = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
            lines.append(f"  {sig:24s} min {v.min():+9.4f}  max {v.max():+9.4f}  bound {rng:16s} violations {viol}")
    return ["closed-loop constraints (task '" + "', '".join(t.name for t in scen.tasks if t.type == "epsac") + "'):", *lines] if lines else []


def report_text(run_dir: Path) -> str:
    run = load_run(run_dir)
    out = [f"run {run.run_dir}  status: {run.status}"]
    from rtctl.rig.verdict import verdict_lines

    out.extend(verdict_lines(run))  # the verdict first: each item against its budget
    out.append(format_table(run.stats))
    from rtctl.rig.can_report import can_report_lines

    out.extend(can_report_lines(run))  # the bus's timing next to the groups'; the engagement metrics last
    faults = []
    for task, c in sorted(run.task_counters.items()):
        nz = {k: v for k, v in c.items() if v and k != "last_fault"}
        if nz:
            faults.append(f"  {task}: " + ", ".join(f"{k}={v}" for k, v in nz.items()) + (f"  (last: {c.get('last_fault')})" if c.get("last_fault") else ""))
    out.append("fault counters:" if faults else "fault counters: none")
    out.extend(faults)
    for drv, h in sorted(run.driver_health.items()):
        counters = h.get("counters", {}) if isinstance(h, dict) else {}
        nz = {k: v for k, v in counters.items() if v}
        if nz:
            out.append(f"  driver {drv}: " + ", ".join(f"{k}={v}" for k, v in nz.items()))
    out.extend(_constraint_lines(run))
    from rtctl.registry import run_reviews

    for review in run_reviews(run):  # an application's own table (the clutch's engagements)
        out.extend(review.summary_lines(run))
    return "\n".join(out)
