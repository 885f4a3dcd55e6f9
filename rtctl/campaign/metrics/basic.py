"""Metric kinds that read recorded signals and counters (bit-for-bit repeatable figures).

Signals are the recorded samples of the producing group, one per executed release, at the
ideal release times ``t`` (``RunData.signal``). A window ``[t_from_s, t_to_s]`` selects the
samples with ``t_from_s <= t <= t_to_s`` (``t_to_s`` defaults to the end of the run). Two
signals of different rate groups are aligned by holding the reference's latest sample
(zero-order hold), which is what a consumer task sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rtctl.signals import parse_signal

SIGNAL_STATS = ("min", "max", "mean", "rms", "std", "max_abs", "final", "iae", "nan_count")
TRACKING_STATS = ("rms_error", "max_abs_error", "iae", "mean_error")


# -- helpers ------------------------------------------------------------------------------
def _window(t: np.ndarray, t_from: float, t_to: float | None) -> np.ndarray:
    hi = np.inf if t_to is None else t_to
    return (t >= t_from - 1e-12) & (t <= hi + 1e-12)


def _windowed(run, signal: str, t_from: float, t_to: float | None) -> tuple[np.ndarray, np.ndarray]:
    t, v = run.signal(signal)
    m = _window(t, t_from, t_to)
    if not np.any(m):
        raise ValueError(f"no sample of '{signal}' in the window [{t_from}, {t_to if t_to is not None else 'end'}] s")
    return t[m], v[m]


def _hold(t_ref: np.ndarray, v_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Reference value held from its latest sample at or before each t (first sample before)."""
    i = np.searchsorted(t_ref, t + 1e-12, side="right") - 1
    return v_ref[np.clip(i, 0, len(v_ref) - 1)]


def _integral(t: np.ndarray, x: np.ndarray) -> float:
    """Sum of x over held sample intervals (each sample held until the next one)."""
    if len(t) < 2:
        return 0.0
    return float(np.sum(x[:-1] * np.diff(t)))


def _check_window(t_from: float, t_to: float | None) -> None:
    if t_from < 0 or (t_to is not None and t_to < t_from):
        raise ValueError(f"window [t_from_s = {t_from}, t_to_s = {t_to}] is empty or negative")


def _check_stats(stats: list[str], known: tuple[str, ...]) -> None:
    if not stats:
        raise ValueError(f"stats must name at least one of {', '.join(known)}")
    bad = [s for s in stats if s not in known]
    if bad:
        raise ValueError(f"unknown stat '{bad[0]}' (known: {', '.join(known)})")
    if len(set(stats)) != len(stats):
        raise ValueError("stats lists a figure twice")


def _unit(signal: str) -> str:
    return parse_signal(signal).unit


# -- signal ------------------------------------------------------------------------------
@dataclass(frozen=True)
class SignalMetric:
    signal: str
    stats: list[str] = field(default_factory=lambda: ["min", "max"])
    t_from_s: float = 0.0
    t_to_s: float | None = None


def check_signal(cfg: SignalMetric, info) -> None:
    err = info.signal_error(cfg.signal)
    if err:
        raise ValueError(err)
    _check_stats(cfg.stats, SIGNAL_STATS)
    _check_window(cfg.t_from_s, cfg.t_to_s)


def _stat_unit(stat: str, unit: str) -> str:
    if stat == "nan_count":
        return "1"
    if stat == "iae":
        return f"{unit}*s"
    return unit


def columns_signal(cfg: SignalMetric, info) -> list[str]:
    u = _unit(cfg.signal)
    return [f"{s}[{_stat_unit(s, u)}]" for s in cfg.stats]


def extract_signal(run, cfg: SignalMetric) -> dict[str, float]:
    t, v = _windowed(run, cfg.signal, cfg.t_from_s, cfg.t_to_s)
    u = _unit(cfg.signal)
    fin = v[np.isfinite(v)]
    out = {}
    for s in cfg.stats:
        if s == "nan_count":
            x = float(np.sum(~np.isfinite(v)))
        elif fin.size == 0:
            x = math.nan
        elif s == "min":
            x = float(fin.min())
        elif s == "max":
            x = float(fin.max())
        elif s == "mean":
            x = float(fin.mean())
        elif s == "rms":
            x = float(np.sqrt(np.mean(fin**2)))
        elif s == "std":
            x = float(fin.std())
        elif s == "max_abs":
            x = float(np.abs(fin).max())
        elif s == "final":
            x = float(v[-1])
        else:  # iae
            x = _integral(t, np.abs(np.nan_to_num(v)))
        out[f"{s}[{_stat_unit(s, u)}]"] = x
    return out


# -- tracking ----------------------------------------------------------------------------
@dataclass(frozen=True)
class TrackingMetric:
    signal: str
    reference: str
    stats: list[str] = field(default_factory=lambda: ["rms_error", "max_abs_error"])
    t_from_s: float = 0.0
    t_to_s: float | None = None


def check_tracking(cfg: TrackingMetric, info) -> None:
    for s in (cfg.signal, cfg.reference):
        err = info.signal_error(s)
        if err:
            raise ValueError(err)
    if _unit(cfg.signal) != _unit(cfg.reference):
        raise ValueError(f"signal '{cfg.signal}' and reference '{cfg.reference}' have different units")
    _check_stats(cfg.stats, TRACKING_STATS)
    _check_window(cfg.t_from_s, cfg.t_to_s)


def columns_tracking(cfg: TrackingMetric, info) -> list[str]:
    u = _unit(cfg.signal)
    return [f"{s}[{u + '*s' if s == 'iae' else u}]" for s in cfg.stats]


def extract_tracking(run, cfg: TrackingMetric) -> dict[str, float]:
    t, y = _windowed(run, cfg.signal, cfg.t_from_s, cfg.t_to_s)
    tr, r = run.signal(cfg.reference)
    e = y - _hold(tr, r, t)
    u = _unit(cfg.signal)
    out = {}
    for s in cfg.stats:
        if s == "rms_error":
            x = float(np.sqrt(np.mean(e**2)))
        elif s == "max_abs_error":
            x = float(np.abs(e).max())
        elif s == "mean_error":
            x = float(e.mean())
        else:
            x = _integral(t, np.abs(e))
        out[f"{s}[{u + '*s' if s == 'iae' else u}]"] = x
    return out


# -- settling ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SettlingMetric:
    """Settling after a step at ``t_step_s`` towards ``target`` (a value) or ``reference``
    (a signal; its value at ``t_step_s``, i.e. the set-point the step goes to). The band is ``band`` (signal unit) or
    ``band_rel`` times the step size |target - y(t_step)|. Settling time: from ``t_step_s``
    to the first sample after which the signal stays inside the band until the window ends
    (``inf`` if the last sample is outside). Overshoot: largest excursion beyond the target
    in the step's direction, relative to the step size (0 if none)."""

    signal: str
    t_step_s: float
    t_end_s: float | None = None
    target: float | None = None
    reference: str | None = None
    band: float | None = None
    band_rel: float | None = None


def check_settling(cfg: SettlingMetric, info) -> None:
    err = info.signal_error(cfg.signal)
    if err:
        raise ValueError(err)
    if (cfg.target is None) == (cfg.reference is None):
        raise ValueError("settling needs exactly one of target (a value) or reference (a signal)")
    if cfg.reference is not None:
        err = info.signal_error(cfg.reference)
        if err:
            raise ValueError(err)
    if (cfg.band is None) == (cfg.band_rel is None):
        raise ValueError("settling needs exactly one of band (absolute) or band_rel (fraction of the step)")
    b = cfg.band if cfg.band is not None else cfg.band_rel
    if not b > 0:
        raise ValueError(f"the settling band must be > 0, got {b}")
    _check_window(cfg.t_step_s, cfg.t_end_s)
    if cfg.t_step_s >= info.duration_s:
        raise ValueError(f"t_step_s = {cfg.t_step_s} s is not inside the run (duration {info.duration_s} s)")


def columns_settling(cfg: SettlingMetric, info) -> list[str]:
    return ["settling_time[s]", "overshoot[1]"]


def extract_settling(run, cfg: SettlingMetric) -> dict[str, float]:
    t_all, y_all = run.signal(cfg.signal)
    before = t_all <= cfg.t_step_s + 1e-12
    if not np.any(before):
        raise ValueError(f"no sample of '{cfg.signal}' at or before t_step_s = {cfg.t_step_s} s")
    y0 = float(y_all[before][-1])
    t, y = _windowed(run, cfg.signal, cfg.t_step_s, cfg.t_end_s)
    if cfg.target is not None:
        target = float(cfg.target)
    else:
        tr, r = run.signal(cfg.reference)
        target = float(_hold(tr, r, np.array([cfg.t_step_s]))[0])
    step = target - y0
    band = cfg.band if cfg.band is not None else cfg.band_rel * abs(step)
    outside = ~(np.abs(y - target) <= band)  # NaN counts as outside
    if not np.any(outside):
        ts = 0.0
    elif outside[-1]:
        ts = math.inf
    else:
        last = int(np.nonzero(outside)[0][-1])
        ts = float(t[last + 1] - cfg.t_step_s)
    if step == 0.0:
        over = 0.0
    else:
        beyond = (y[np.isfinite(y)] - target) * math.copysign(1.0, step)
        over = max(0.0, float(beyond.max()) / abs(step)) if beyond.size else math.nan
    return {"settling_time[s]": ts, "overshoot[1]": over}


# -- constraint ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ConstraintMetric:
    signal: str
    low: float | None = None
    high: float | None = None
    tol: float = 1e-9
    t_from_s: float = 0.0
    t_to_s: float | None = None


def check_constraint(cfg: ConstraintMetric, info) -> None:
    err = info.signal_error(cfg.signal)
    if err:
        raise ValueError(err)
    if cfg.low is None and cfg.high is None:
        raise ValueError("a constraint needs low, high or both")
    if cfg.low is not None and cfg.high is not None and not cfg.low <= cfg.high:
        raise ValueError(f"empty constraint: low = {cfg.low} > high = {cfg.high}")
    if cfg.tol < 0:
        raise ValueError(f"tol must be >= 0, got {cfg.tol}")
    _check_window(cfg.t_from_s, cfg.t_to_s)


def columns_constraint(cfg: ConstraintMetric, info) -> list[str]:
    return ["violations[1]", f"max_violation[{_unit(cfg.signal)}]"]


def extract_constraint(run, cfg: ConstraintMetric) -> dict[str, float]:
    _, v = _windowed(run, cfg.signal, cfg.t_from_s, cfg.t_to_s)
    lo = -np.inf if cfg.low is None else cfg.low
    hi = np.inf if cfg.high is None else cfg.high
    excess = np.maximum(lo - v, v - hi)  # > 0 outside; NaN samples count as violations
    bad = ~(excess <= cfg.tol)
    worst = float(np.nanmax(np.maximum(excess, 0.0))) if np.any(np.isfinite(excess)) else math.nan
    return {"violations[1]": float(np.sum(bad)), f"max_violation[{_unit(cfg.signal)}]": worst}


# -- counters -----------------------------------------------------------------------------
@dataclass(frozen=True)
class CounterMetric:
    """Sum of integer counters: ``task`` (a task name or "*") reads task_counters.json,
    ``driver`` (a plant name or "*") reads the counters in driver_health.json; ``counter``
    names one counter or "*" for all of them."""

    task: str | None = None
    driver: str | None = None
    counter: str = "*"


def check_counter(cfg: CounterMetric, info) -> None:
    if (cfg.task is None) == (cfg.driver is None):
        raise ValueError("a counter metric needs exactly one of task or driver")
    if cfg.task is not None and cfg.task != "*" and cfg.task not in info.tasks:
        raise ValueError(f"the scenario has no task '{cfg.task}' (tasks: {', '.join(info.tasks)})")
    if cfg.driver is not None and cfg.driver != "*" and cfg.driver not in info.drivers:
        raise ValueError(f"the scenario has no plant/driver '{cfg.driver}' (drivers: {', '.join(info.drivers)})")


def columns_counter(cfg: CounterMetric, info) -> list[str]:
    return ["count[1]"]


def extract_counter(run, cfg: CounterMetric) -> dict[str, float]:
    if cfg.task is not None:
        tables = {k: v for k, v in run.task_counters.items() if cfg.task in ("*", k)}
    else:
        tables = {k: (v.get("counters", {}) if isinstance(v, dict) else {}) for k, v in run.driver_health.items() if cfg.driver in ("*", k)}
    if not tables:
        raise ValueError(f"the run directory holds no counters of {cfg.task or cfg.driver!r}")
    total = 0
    seen = False
    for name, c in tables.items():
        if not isinstance(c, dict) or "unavailable" in c:
            raise ValueError(f"counters of '{name}' are unavailable: {c.get('unavailable') if isinstance(c, dict) else c}")
        for k, v in c.items():
            if cfg.counter in ("*", k) and isinstance(v, int) and not isinstance(v, bool):
                total += v
                seen = True
    if not seen and cfg.counter != "*":
        raise ValueError(f"no counter '{cfg.counter}' in {', '.join(tables)}")
    return {"count[1]": float(total)}
