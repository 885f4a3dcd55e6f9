"""Run a scenario on the scheduler and summarise a run directory.

``run_scenario`` turns a validated :class:`~rtctl.scenario.Scenario` into rate groups (one
per distinct period; plants' drivers and tasks of that period, in file order), runs them on
the chosen clock and returns a :class:`ScenarioRun` whose ``summary_text()`` is what
``rtctl run`` prints. ``report_text`` is ``rtctl report``.
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rtctl.runtime.recorder import load_run
from rtctl.runtime.scheduler import RateGroup, RunResult, Scheduler, SchedulerConfig
from rtctl.runtime.timing import format_table
from rtctl.scenario import Scenario, build_driver, build_task


def build_groups(scen: Scenario) -> list[RateGroup]:
    """One rate group per period, named ``g<period>ms``, drivers before tasks."""
    by_ticks: dict[int, dict] = {}
    for ps in scen.plants:
        k = scen.period_ticks(ps.period_ms)
        by_ticks.setdefault(k, {"drivers": [], "tasks": [], "ms": ps.period_ms})["drivers"].append(build_driver(ps))
    for cfg in scen.tasks:
        k = scen.period_ticks(cfg.period_ms)
        by_ticks.setdefault(k, {"drivers": [], "tasks": [], "ms": cfg.period_ms})["tasks"].append(build_task(cfg))
    groups = []
    for k in sorted(by_ticks):
        g = by_ticks[k]
        name = f"g{g['ms']:g}ms".replace(".", "p")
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
) -> ScenarioRun:
    sc = scen.scenario
    clock = clock or sc.clock
    duration = duration_s if duration_s is not None else sc.duration_s
    if run_dir is None:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        run_dir = Path(output_dir or sc.output_dir) / f"{sc.name}-{stamp}"
    groups = build_groups(scen)
    selects = build_selects(scen, groups)
    config = SchedulerConfig(duration_s=duration, tick_ns=sc.tick_ns, clock=clock, spin_ns=round(sc.spin_us * 1e3))
    progress(
        f"running '{sc.name}' for {duration:g} s on the {clock} clock: "
        + ", ".join(f"{g.name} ({len(g.drivers)} driver(s), {len(g.tasks)} task(s))" for g in groups)
    )
    result = Scheduler(config, groups, selects).run(run_dir)
    (Path(result.run_dir) / "scenario.json").write_text(json.dumps({"file": scen.file, "name": sc.name}, indent=2))
    progress(f"run directory: {result.run_dir}")
    return ScenarioRun(scen, result)


def _constraint_lines(run) -> list[str]:
    """Closed-loop check of the EPSAC tasks' constraints against the recorded signals."""
    try:
        info = json.loads((Path(run.run_dir) / "scenario.json").read_text())
        from rtctl.scenario import load_scenario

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
    out = [f"run {run.run_dir}  status: {run.status}", format_table(run.stats)]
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
    from rtctl.clutch_metrics import engagement_lines

    out.extend(engagement_lines(run))
    return "\n".join(out)
