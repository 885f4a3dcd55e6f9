"""Per-event hydrostat figures of a case (``kind = "hydrostat_events"``).

The same code as ``rtctl reproduce hydrostat-dnmpc``
(:func:`rtctl.apps.hydrostat.metrics.event_metrics`): at every event time (set-point
change or load step) the settling time of both speeds into each relative band (held until
the next event, at least ``hold_s`` before it, else ``inf``), the 10–90 % rise times, and
reduced to one row per case:

* ``settling_worst_<b>pct[s]`` per band (``bands``, fractions of the set-point: 0.02 → ``2pct``);
* ``not_settled_<b>pct[1]``: events that never settled in that band;
* ``rise_worst[s]``: the slowest 10–90 % rise (NaN if no set-point changed);
* with ``monitor`` (a ``hydro_dnmpc_monitor`` task): ``shared_cost_increases[1]``, the samples at
  which the shared-context global cost (6.8) rose beyond its evaluation's resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rtctl.campaign.metrics.kind import MetricKind


@dataclass(frozen=True)
class HydrostatEventsMetric:
    speeds: list[str] = field(default_factory=lambda: ["hydro.w1_true[rpm]", "hydro.w2_true[rpm]"])
    references: list[str] = field(default_factory=lambda: ["hydro.w1_ref[rpm]", "hydro.w2_ref[rpm]"])
    events_s: list[float] = field(default_factory=list)
    t_end_s: float | None = None  # end of the last event's window (default: the run's end)
    bands: list[float] = field(default_factory=lambda: [0.02, 0.05])
    hold_s: float = 2.0
    monitor: str | None = None


def _band_name(b: float) -> str:
    return f"{100.0 * b:g}pct".replace(".", "p")


def check_hydrostat(cfg: HydrostatEventsMetric, info) -> None:
    if len(cfg.speeds) != len(cfg.references) or not cfg.speeds:
        raise ValueError("hydrostat_events needs one reference per speed signal")
    for sig in (*cfg.speeds, *cfg.references):
        err = info.signal_error(sig)
        if err:
            raise ValueError(err)
    if not cfg.events_s or any(not math.isfinite(t) for t in cfg.events_s) or list(cfg.events_s) != sorted(cfg.events_s):
        raise ValueError(f"events_s must be a non-empty increasing list of times, got {cfg.events_s}")
    end = info.duration_s if cfg.t_end_s is None else cfg.t_end_s
    if cfg.events_s[-1] >= end or cfg.events_s[0] < 0:
        raise ValueError(f"events_s must lie inside [0, {end}) s, got {cfg.events_s}")
    if not cfg.bands or any(not 0 < b < 1 for b in cfg.bands):
        raise ValueError(f"bands must be fractions in (0, 1), got {cfg.bands}")
    if not (math.isfinite(cfg.hold_s) and cfg.hold_s >= 0):
        raise ValueError(f"hold_s must be >= 0, got {cfg.hold_s}")
    if cfg.monitor is not None:
        err = info.signal_error(f"{cfg.monitor}.V_before[rpm^2]")
        if err:
            raise ValueError(err)


def columns_hydrostat(cfg: HydrostatEventsMetric, info) -> list[str]:
    cols = [f"settling_worst_{_band_name(b)}[s]" for b in cfg.bands]
    cols += [f"not_settled_{_band_name(b)}[1]" for b in cfg.bands]
    cols.append("rise_worst[s]")
    if cfg.monitor is not None:
        cols.append("shared_cost_increases[1]")
    return cols


def extract_hydrostat(run, cfg: HydrostatEventsMetric) -> dict[str, float]:
    from rtctl.apps.hydrostat.metrics import event_metrics, shared_cost_increases

    t, y0 = run.signal(cfg.speeds[0])
    y = np.column_stack([y0] + [run.signal(s)[1] for s in cfg.speeds[1:]])
    r = []
    for s in cfg.references:
        tr, v = run.signal(s)
        idx = np.clip(np.searchsorted(tr, t + 1e-9, side="right") - 1, 0, len(tr) - 1)  # sample and hold
        r.append(v[idx])
    r = np.column_stack(r)
    t_end = float(t[-1]) + 1e-6 if cfg.t_end_s is None else cfg.t_end_s
    m = event_metrics(t, y, r, list(cfg.events_s), t_end, tuple(cfg.bands), cfg.hold_s)
    out = {}
    for b in cfg.bands:
        key = f"{b:g}"
        out[f"settling_worst_{_band_name(b)}[s]"] = float(m["settling_worst_s"][key])
        out[f"not_settled_{_band_name(b)}[1]"] = float(len(m["events_not_settled"][key]))
    out["rise_worst[s]"] = math.nan if m["rise_worst_s"] is None else float(m["rise_worst_s"])
    if cfg.monitor is not None:
        vb = run.signal(f"{cfg.monitor}.V_before[rpm^2]")[1]
        va = run.signal(f"{cfg.monitor}.V_after[rpm^2]")[1]
        tol = run.signal(f"{cfg.monitor}.tol[rpm^2]")[1]
        out["shared_cost_increases[1]"] = float(shared_cost_increases(vb, va, tol))
    return out


KIND = MetricKind(HydrostatEventsMetric, columns_hydrostat, extract_hydrostat, check_hydrostat, True,
                  "hydrostat per-event settling (2 %/5 % bands), rise, shared-cost increases")
