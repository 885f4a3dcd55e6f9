"""What a run returns: its result, the error a failed group raises, and the run directory written at the end."""

from __future__ import annotations

import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from rtctl.errors import RuntimeFault
from rtctl.platform.clock import release_time_s
from rtctl.runtime.layout import RunLayout
from rtctl.runtime.mcap_writer import MCAP_FILE
from rtctl.runtime.recorder import GroupLog, write_run_dir
from rtctl.runtime.recording import RunRecording
from rtctl.runtime.timing import TimingStats, compute_stats, stats_to_dict

__all__ = ["RunResult", "GroupError", "group_failure", "finish_run"]


@dataclass
class RunResult:
    """What a run returns (everything is also in ``run_dir``, see :func:`load_run`).

    ``status``: "completed", "interrupted" (Ctrl-C; what was recorded is kept) or "failed"
    (then :class:`GroupError` is raised and carries this result).
    ``counters``: ``Task.counters`` per task name; ``errors``: per failed group.
    """

    run_dir: Path
    status: str
    stats: TimingStats
    counters: dict[str, dict]
    driver_health: dict[str, dict]
    rt_os: dict
    errors: dict[str, dict] = field(default_factory=dict)
    switches: list[dict] = field(default_factory=list)  # source changes of selected signals, by tick


class GroupError(RuntimeFault):
    """A rate group failed (driver exception, configure() error, crashed or hung process).

    Raised after the run directory has been written; ``result`` holds what was recorded.
    """

    def __init__(self, message: str, *, group: str, phase: str, detail: str, result: RunResult | None = None):
        super().__init__(message)
        self.group = group
        self.phase = phase
        self.detail = detail
        self.result = result


def group_failure(phase: str, exc: BaseException, tick: int) -> dict:
    """The ``errors`` entry of a group that raised ``exc`` (call it in the ``except`` block)."""
    return {
        "phase": phase,
        "error": f"{type(exc).__name__}: {exc}",
        "traceback": traceback.format_exc(),
        "tick": tick,
    }


def finish_run(
    layout: RunLayout,
    run_dir: Path,
    logs: Mapping[str, GroupLog],
    status: str,
    t0_ns: int | None,
    rt_os: dict,
    reports: Mapping[str, dict],
    errors: Mapping[str, dict],
    started: float,
    recording: RunRecording,
) -> RunResult:
    """Write the run directory and the recording's final record from the logs and the groups' reports.

    Returns the :class:`RunResult`; raises :class:`GroupError` carrying it if any group failed.
    """
    cfg = layout.config
    raws = {
        g.name: logs[g.name].timing_raw(
            period_ticks=g.period_ticks, tick_ns=cfg.tick_ns, deadline_ns=layout.deadline_ns(g)
        )
        for g in layout.groups
    }
    signals = {g.name: logs[g.name].signals_data(cfg.tick_ns) for g in layout.groups}
    stats = compute_stats(raws, clock=cfg.clock, tick_ns=cfg.tick_ns)
    counters: dict[str, dict] = {}
    health: dict[str, dict] = {}
    switches = sorted(
        (sw for g in layout.groups for sw in (reports.get(g.name) or {}).get("switches", [])),
        key=lambda sw: (sw["tick"], sw["signal"]),
    )
    for sw in switches:
        sw["t_s"] = release_time_s(sw["tick"], cfg.tick_ns)
    for g in layout.groups:
        rep = reports.get(g.name) or {}
        for t in g.tasks:
            counters[t.name] = rep.get("counters", {}).get(t.name, {"unavailable": "the group process ended without reporting"})
        for d in g.drivers:
            health[d.name] = rep.get("driver_health", {}).get(d.name, {"ok": False, "message": "unavailable: the group process ended without reporting"})
    meta = layout.meta(status, t0_ns, errors, started)
    if layout.plan.selects:
        meta["signal_switches"] = switches
    recording.finish(
        {
            "status": status,
            "errors": dict(errors),
            "wall_time_s": meta["wall_time_s"],
            "t0_monotonic_ns": t0_ns,
            "timing_stats": stats_to_dict(stats),
            "task_counters": counters,
            "driver_health": health,
            "rt_os": rt_os,
        }
    )
    meta["recording"] = {"mcap": MCAP_FILE if cfg.record_mcap else None, **recording.summary()}
    write_run_dir(
        run_dir,
        meta=meta,
        signals=signals,
        raws=raws,
        stats=stats,
        rt_os=rt_os,
        task_counters=counters,
        driver_health=health,
    )
    result = RunResult(
        run_dir=run_dir,
        status=status,
        stats=stats,
        counters=counters,
        driver_health=health,
        rt_os=rt_os,
        errors=dict(errors),
        switches=switches,
    )
    if errors:
        first = next(iter(errors))
        e = errors[first]
        others = f" (also failed: {', '.join(list(errors)[1:])})" if len(errors) > 1 else ""
        raise GroupError(
            f"rate group '{first}' failed during {e['phase']}"
            + (f" at tick {e['tick']}" if e.get("tick", -1) >= 0 else "")
            + f": {e['error']}{others}; run directory {run_dir}",
            group=first,
            phase=e["phase"],
            detail=e.get("traceback", e["error"]),
            result=result,
        )
    return result
