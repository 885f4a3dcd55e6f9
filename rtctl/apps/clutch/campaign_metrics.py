"""Per-engagement wet-clutch figures of a case (``kind = "clutch_engagements"``).

The engagements of the run are read with :mod:`rtctl.apps.clutch.metrics` (the definitions that
``rtctl run`` / ``rtctl report`` print and ``rtctl reproduce clutch-2l`` reports: engagement
time from the command to lock-up, slip-phase time from t_switch to lock-up, max |jerk| as the
zero-phase d²s/dt² estimate from the recorded slip, torque peak, the (5.34)/(5.36) check), and
reduced to one row per case:

* ``<f>_worst`` / ``<f>_last``: the worst (largest) value over the completed engagements (the
  first ``skip_first`` left out) and the value of the last completed engagement, for
  engagement time [s], slip-phase time [s], max |jerk| [1/s2] and torque peak [Nm]. An
  engagement that never locked up (aborted) has engagement and slip-phase time ``inf``, so it
  ranks worst; one that locked up during the fill (overfilled) has no slip phase and is left
  out of the slip-phase figures.
* ``<parameter>_end``: the learned parameters the supervisor (task ``learner``) published at
  the end of the run, i.e. after it learned from the last engagement (``p_wid_end[s]``, ...).
* counts over the whole run: completed ``engagements[1]``, ``aborted[1]`` (closed by a
  contact/lock-up time-out or a sensor fault), ``violations_5_34[1]`` (current outside
  [0, 0.8] A or pressure outside [0, 14] bar beyond the sensor's noise band, fill and slip
  phases), ``violations_5_36[1]`` (slip phase: current outside [0.15, 0.25] A or slip outside
  [0, 1] beyond one encoder band), ``uncertified_fill_steps[1]`` (fill-phase steps whose table
  parameter vector was outside the certified set; each was handled by the fill task's
  ``outside_policy``), ``nan_samples[1]`` (non-finite samples in any recorded signal but the
  clutch driver's sensor readings and the CAN latencies: a fault) and
  ``stale_sensor_samples[1]`` (sensor readings NaN because stale or faulty: handled by the
  sequencer's stale-input policy, :func:`rtctl.apps.clutch.metrics.constraint_check`).
* learning: ``engagements_to_converge[1]`` (:func:`rtctl.apps.clutch.convergence.engagements_to_converge`
  on the parameters the engagements ran with, ranges = the shipped scenario's learner bounds;
  NaN = not converged) and ``on_clamp_after_convergence[1]`` (how many parameters rest on a
  bound after it; NaN = not converged) — the same code as ``rtctl reproduce clutch-2l``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.apps.clutch.metrics import constraint_check, engagements, is_clutch_run, learner_ranges
from rtctl.apps.clutch.convergence import engagements_to_converge, parameters_on_clamp
from rtctl.campaign.metrics.kind import MetricKind
from rtctl.signals import parse_signal
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.sequencer import PARAM_NAMES

ABORT_FAULTS = ("contact_timeout", "lock_timeout", "sensor_fault")  # faults that close an engagement in ABORT
PER_ENGAGEMENT = (  # column stem, Engagement attribute, unit
    ("engagement_time", "engagement_time_s", "s"),
    ("slip_phase", "slip_phase_s", "s"),
    ("max_abs_jerk", "max_abs_jerk", "1/s2"),
    ("torque_peak", "torque_peak_Nm", "Nm"),
)
COUNTS = ("engagements", "aborted", "violations_5_34", "violations_5_36", "uncertified_fill_steps", "nan_samples",
          "stale_sensor_samples",
          "engagements_to_converge", "on_clamp_after_convergence")


@dataclass(frozen=True)
class ClutchEngagementMetric:
    learner: str = "learn"  # the learning supervisor task: its parameters are "<learner>.p_wid[s]", ...
    skip_first: int = 0  # engagements left out of the *_worst figures (a learning transient)


def _end_column(param: str) -> str:
    sig = parse_signal(param)  # "p_wid[s]" -> "p_wid_end[s]"
    return f"{sig.name}_end[{sig.unit}]"


def _learned(cfg: ClutchEngagementMetric) -> list[tuple[str, str]]:
    """(signal, column) of every learned parameter."""
    return [(cs.learned(cfg.learner, p), _end_column(p)) for p in PARAM_NAMES]


def check_clutch(cfg: ClutchEngagementMetric, info) -> None:
    if info.signal_error(cs.rec("count")):
        raise ValueError(f"clutch_engagements needs a clutch sequencer (a task of type clutch_sequencer publishing "
                         f"{cs.rec('count')}); the scenario has none")
    for sig, _ in _learned(cfg):
        if info.signal_error(sig):
            raise ValueError(f"learner '{cfg.learner}' publishes no '{sig}' (tasks: {', '.join(info.tasks)})")
    if cfg.skip_first < 0:
        raise ValueError(f"skip_first must be >= 0, got {cfg.skip_first}")


def columns_clutch(cfg: ClutchEngagementMetric, info) -> list[str]:
    cols = [f"{stem}_{which}[{unit}]" for stem, _, unit in PER_ENGAGEMENT for which in ("worst", "last")]
    cols += [col for _, col in _learned(cfg)]
    return cols + [f"{c}[1]" for c in COUNTS]


def _engagement_value(e, attr: str) -> float:
    """One engagement's figure; inf for the times of an engagement that never locked up."""
    if attr in ("engagement_time_s", "slip_phase_s") and not math.isfinite(e.engagement_time_s):
        return math.inf
    return float(getattr(e, attr))


def _worst(values: list[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return max(vals) if vals else math.nan


def extract_clutch(run, cfg: ClutchEngagementMetric) -> dict[str, float]:
    if not is_clutch_run(run):
        raise ValueError(f"the run records no clutch engagement record ({cs.rec('count')})")
    engs = engagements(run)
    out: dict[str, float] = {}
    ranked = engs[cfg.skip_first:]
    for stem, attr, unit in PER_ENGAGEMENT:
        out[f"{stem}_worst[{unit}]"] = _worst([_engagement_value(e, attr) for e in ranked])
        out[f"{stem}_last[{unit}]"] = _engagement_value(engs[-1], attr) if engs else math.nan
    for sig, col in _learned(cfg):
        _, v = run.signal(sig)
        out[col] = float(v[-1]) if len(v) else math.nan
    c = constraint_check(run)
    counts = {
        "engagements": len(engs),
        "aborted": sum(1 for e in engs if any(f in ABORT_FAULTS for f in e.faults)),
        "violations_5_34": c["i_5_34"] + c["p_5_34"],
        "violations_5_36": c["i_5_36"] + c["slip_5_36"],
        # -1 per engagement: the run records no fill.certified[1] (no certificate monitor)
        "uncertified_fill_steps": (math.nan if any(e.uncertified_fill_steps < 0 for e in engs)
                                   else sum(e.uncertified_fill_steps for e in engs)),
        "nan_samples": c["nan_samples"],
        "stale_sensor_samples": c["stale_sensor_samples"],
    }
    hist = [e.params for e in engs]
    rg = learner_ranges()
    k = engagements_to_converge(hist, rg) if len(hist) > 1 else None
    counts["engagements_to_converge"] = math.nan if k is None else k
    counts["on_clamp_after_convergence"] = math.nan if k is None else len(parameters_on_clamp(hist, rg, k))
    out.update({f"{k}[1]": float(v) for k, v in counts.items()})
    return out


KIND = MetricKind(ClutchEngagementMetric, columns_clutch, extract_clutch, check_clutch, True,
                  "wet-clutch engagements: worst/last engagement time, jerk, torque; learned parameters; (5.34)/(5.36)")
