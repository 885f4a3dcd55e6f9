"""Metrics a campaign collects from every case's run directory (``[[metric]]`` tables).

Every ``[[metric]]`` table has ``name``, ``kind`` and ``worst = "high" | "low" | "none"``
(which direction is bad, used to rank the worst cases) plus the keys of its kind. A metric
yields one or more columns of the results table, named ``<name>.<figure>[<unit>]`` (units
travel with the numbers, as in signal names).

Kinds are registered in :data:`METRIC_KINDS`, one line each: a typed config dataclass, a
``columns(cfg, info)`` function (figure names with units), an ``extract(run, cfg)`` function
that reads a loaded run directory (:class:`rtctl.runtime.recorder.RunData`) and returns
``{column suffix: value}``, and a ``check(cfg, info)`` function that validates the config
against the campaign's base scenario before any case runs (``ValueError`` naming what is
wrong). ``deterministic = False`` marks figures measured on the wall clock (timing), which
differ between two runs of the same case; everything else is bit-for-bit repeatable.
A branch that adds a plant adds its own kinds here (``clutch_engagements``: per-engagement
wet-clutch figures, :mod:`rtctl.campaign.metrics.clutch`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from rtctl.campaign.metrics.basic import (
    ConstraintMetric,
    CounterMetric,
    SettlingMetric,
    SignalMetric,
    TrackingMetric,
    check_constraint,
    check_counter,
    check_settling,
    check_signal,
    check_tracking,
    columns_constraint,
    columns_counter,
    columns_settling,
    columns_signal,
    columns_tracking,
    extract_constraint,
    extract_counter,
    extract_settling,
    extract_signal,
    extract_tracking,
)
from rtctl.campaign.metrics.clutch import ClutchEngagementMetric, check_clutch, columns_clutch, extract_clutch
from rtctl.campaign.metrics.hydrostat import HydrostatEventsMetric, check_hydrostat, columns_hydrostat, extract_hydrostat
from rtctl.campaign.metrics.info import ScenarioInfo, scenario_info
from rtctl.campaign.metrics.timing import TimingMetric, check_timing, columns_timing, extract_timing

__all__ = ["MetricKind", "METRIC_KINDS", "MetricSpec", "ScenarioInfo", "scenario_info", "evaluate_metrics"]


@dataclass(frozen=True)
class MetricKind:
    config_cls: type
    columns: Callable[[Any, ScenarioInfo], list[str]]
    extract: Callable[[Any, Any], dict[str, float]]
    check: Callable[[Any, ScenarioInfo], None]
    deterministic: bool
    summary: str


METRIC_KINDS: dict[str, MetricKind] = {
    "signal": MetricKind(SignalMetric, columns_signal, extract_signal, check_signal, True,
                         "statistics of one signal over a time window (min, max, rms, final, ...)"),
    "tracking": MetricKind(TrackingMetric, columns_tracking, extract_tracking, check_tracking, True,
                           "error between a signal and a reference signal (rms, max |e|, IAE)"),
    "settling": MetricKind(SettlingMetric, columns_settling, extract_settling, check_settling, True,
                           "settling time and overshoot after a step"),
    "constraint": MetricKind(ConstraintMetric, columns_constraint, extract_constraint, check_constraint, True,
                             "samples of a signal outside [low, high] and the largest excursion"),
    "counter": MetricKind(CounterMetric, columns_counter, extract_counter, check_counter, True,
                          "task fault counters / driver health counters (sum over the ones named)"),
    "timing": MetricKind(TimingMetric, columns_timing, extract_timing, check_timing, False,
                         "execution/response time statistics and deadline figures of a task or group"),
    "clutch_engagements": MetricKind(ClutchEngagementMetric, columns_clutch, extract_clutch, check_clutch, True,
                                     "wet-clutch engagements: worst/last engagement time, jerk, torque; learned parameters; (5.34)/(5.36)"),
    "hydrostat_events": MetricKind(HydrostatEventsMetric, columns_hydrostat, extract_hydrostat, check_hydrostat, True,
                                   "hydrostat per-event settling (2 %/5 % bands), rise, shared-cost increases"),
}


@dataclass(frozen=True)
class MetricSpec:
    """One ``[[metric]]`` table: common keys + the kind's typed config."""

    name: str
    kind: str
    worst: str
    config: Any
    suffixes: tuple[str, ...]  # figure names with units, e.g. "max_abs[mm]"

    @property
    def columns(self) -> tuple[str, ...]:
        """Full column names of the results table."""
        return tuple(column_name(self.name, s) for s in self.suffixes)

    @property
    def deterministic(self) -> bool:
        return METRIC_KINDS[self.kind].deterministic


def column_name(metric: str, suffix: str) -> str:
    return f"{metric}.{suffix}" if suffix else metric


def evaluate_metrics(run, metrics: tuple[MetricSpec, ...] | list[MetricSpec]) -> tuple[dict[str, float], list[str]]:
    """Every metric column of ``run``; ``(values, errors)`` (a failing metric gives NaN + error)."""
    values: dict[str, float] = {}
    errors: list[str] = []
    for m in metrics:
        kind = METRIC_KINDS[m.kind]
        try:
            got = kind.extract(run, m.config)
        except (KeyError, ValueError, IndexError) as exc:
            errors.append(f"metric '{m.name}': {exc}")
            got = {}
        for suffix in m.suffixes:
            values[column_name(m.name, suffix)] = float(got.get(suffix, float("nan")))
    return values, errors
