"""Timing figures of a task or a rate group (``timing.json``, see rtctl.runtime.timing).

Measured on the wall clock (execution times under the simulated clock are real
``perf_counter_ns`` durations), so they change from run to run: ``deterministic = False``.
Times are reported in microseconds, counts as plain numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

TIME_QUANTITIES = ("exec", "response", "jitter")
COUNT_QUANTITIES = ("deadline_misses", "overruns", "skipped", "late", "safe", "releases")
TIME_STATS = ("mean", "p50", "p99", "p999", "max", "min")


@dataclass(frozen=True)
class TimingMetric:
    task: str | None = None
    group: str | None = None
    quantity: str = "exec"
    stat: str = "max"


def check_timing(cfg: TimingMetric, info) -> None:
    if (cfg.task is None) == (cfg.group is None):
        raise ValueError("a timing metric needs exactly one of task or group")
    if cfg.task is not None and cfg.task not in info.tasks:
        raise ValueError(f"the scenario has no task '{cfg.task}' (tasks: {', '.join(info.tasks)})")
    if cfg.group is not None and cfg.group not in info.groups:
        raise ValueError(f"the scenario has no rate group '{cfg.group}' (groups: {', '.join(info.groups)})")
    if cfg.quantity not in TIME_QUANTITIES + COUNT_QUANTITIES:
        raise ValueError(f"unknown quantity '{cfg.quantity}' (known: {', '.join(TIME_QUANTITIES + COUNT_QUANTITIES)})")
    if cfg.quantity in TIME_QUANTITIES and cfg.stat not in TIME_STATS:
        raise ValueError(f"unknown stat '{cfg.stat}' (known: {', '.join(TIME_STATS)})")


def _suffix(cfg: TimingMetric) -> str:
    if cfg.quantity in TIME_QUANTITIES:
        return f"{cfg.quantity}_{cfg.stat}[us]"
    return f"{cfg.quantity}[1]"


def columns_timing(cfg: TimingMetric, info) -> list[str]:
    return [_suffix(cfg)]


def extract_timing(run, cfg: TimingMetric) -> dict[str, float]:
    stats = run.stats.tasks[cfg.task] if cfg.task is not None else run.stats.groups[cfg.group]
    if cfg.quantity in TIME_QUANTITIES:
        value = getattr(getattr(stats, cfg.quantity), cfg.stat) / 1e3
    else:
        value = float(getattr(stats, cfg.quantity))
    return {_suffix(cfg): float(value)}
