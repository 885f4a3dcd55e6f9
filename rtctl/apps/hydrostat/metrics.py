"""Hydrostat closed-loop figures, one definition for reproductions and campaigns.

``rtctl reproduce hydrostat-dnmpc`` and the campaign metric kind ``hydrostat_events``
(:mod:`rtctl.apps.hydrostat.campaign_metrics`) both call these functions, so a figure in a
reproduction and the same figure in a campaign table are computed by the same code.

* :func:`settling_time` — per event: seconds after the event from which every speed stays
  within ``band``·|r| of its set-point until the next event, held for at least ``hold_s``
  before it (else ``inf``: not settled);
* :func:`rise_time` — 10–90 % rise of one speed whose set-point changed;
* :func:`event_metrics` — both per event, the worst event, and the events that never settled;
* :func:`shared_cost_increases` — samples at which the shared-context global cost (6.8) rose
  beyond its evaluation's resolution (:class:`rtctl.control.distributed.dnmpc.SharedCostMonitor`'s
  recorded signals ``<monitor>.V_before``, ``V_after``, ``tol``);
* :func:`time_to_band` — when estimates enter a relative band for good (the DRLS).
"""

from __future__ import annotations

import math

import numpy as np


def settling_time(t, y, r, t0: float, t1: float, band: float, hold_s: float) -> float:
    """Seconds after t0 from which |y_i − r_i| ≤ band·|r_i| for all i until t1 (inf if not
    settled at least ``hold_s`` before t1; NaN counts as outside)."""
    if not band > 0:
        raise ValueError(f"settling band must be > 0, got {band}")
    t, y, r = np.asarray(t, float), np.asarray(y, float), np.asarray(r, float)
    sel = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
    ts = t[sel]
    if ts.size == 0:
        raise ValueError(f"no samples between {t0} s and {t1} s")
    out = np.any(~(np.abs(y[sel] - r[sel]) <= band * np.abs(r[sel])), axis=1)
    if not out.any():
        return 0.0
    last = int(np.flatnonzero(out)[-1])
    if last + 1 >= ts.size or ts[last + 1] > t1 - hold_s:
        return math.inf
    return float(ts[last + 1] - t0)


def rise_time(t, y, r, t0: float, t1: float, i: int) -> float | None:
    """10–90 % rise time of output i after a set-point change at t0 (None if it did not change
    by at least 1 unit; inf if it never reached 90 % before t1)."""
    t, y, r = np.asarray(t, float), np.asarray(y, float), np.asarray(r, float)
    k0 = int(np.searchsorted(t, t0 - 1e-9))
    if k0 == 0:
        return None
    r0, r1 = r[k0 - 1, i], r[k0, i]
    if abs(r1 - r0) < 1.0:
        return None
    sel = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
    f = (y[sel, i] - r0) / (r1 - r0)
    ts = t[sel]
    a = np.flatnonzero(f >= 0.1)
    b = np.flatnonzero(f >= 0.9)
    if a.size == 0 or b.size == 0:
        return math.inf
    return float(ts[b[0]] - ts[a[0]])


def window_stats(t, y, r, t1: float, last_s: float = 5.0) -> dict:
    """Mean and peak-to-peak error over the last ``last_s`` before t1, per output."""
    sel = (t >= t1 - last_s - 1e-9) & (t < t1 - 1e-9)
    e = y[sel] - r[sel]
    return {"mean_error_rpm": np.mean(e, axis=0).tolist(), "peak_to_peak_error_rpm": np.ptp(e, axis=0).tolist()}


def event_metrics(t, y, r, events_s, t_end_s: float, bands=(0.02, 0.05), hold_s: float = 2.0) -> dict:
    """Per event (set-point change or load step at ``events_s``) the settling time in every
    band, the rise times and the error statistics of its last 5 s; and the worst event.

    Keys: ``events`` (list), ``settling_worst_s`` {band: s}, ``worst_event_s`` {band: event
    time}, ``events_not_settled`` {band: [event times]}, ``rise_worst_s``.
    """
    ends = (*events_s[1:], t_end_s)
    events = []
    for t0, t1 in zip(events_s, ends):
        ev = {"t_s": float(t0), "settling_s": {f"{b:g}": settling_time(t, y, r, t0, t1, b, hold_s) for b in bands},
              "rise_s": [rise_time(t, y, r, t0, t1, i) for i in range(y.shape[1])], **window_stats(t, y, r, t1)}
        events.append(ev)
    worst, at, never = {}, {}, {}
    for b in bands:
        key = f"{b:g}"
        s = [e["settling_s"][key] for e in events]
        j = int(np.argmax(s))
        worst[key], at[key] = s[j], events[j]["t_s"]
        never[key] = [e["t_s"] for e in events if math.isinf(e["settling_s"][key])]
    rises = [x for e in events for x in e["rise_s"] if x is not None]
    return {"events": events, "settling_worst_s": worst, "worst_event_s": at, "events_not_settled": never,
            "rise_worst_s": max(rises) if rises else None}


def shared_cost_increases(V_before, V_after, tol) -> int:
    """Samples at which the shared cost rose beyond the evaluation's resolution ``tol``
    (:attr:`rtctl.control.distributed.dnmpc.SharedCostCheck.increased`); a non-finite cost counts as a rise."""
    vb, va, tl = (np.asarray(v, dtype=float) for v in (V_before, V_after, tol))
    rise = ~(va <= vb + tl)
    return int(np.sum(rise))


def time_to_band(t, est: np.ndarray, true: np.ndarray, band: float = 0.05) -> float | None:
    """First time after which every estimate stays within ±band of the true value (None: never)."""
    out = np.any(~(np.abs(est - true[:, None]) <= band * np.abs(true[:, None])), axis=1)
    if not out.any():
        return 0.0
    last = int(np.flatnonzero(out)[-1])
    return None if last + 1 >= t.size else float(t[last + 1])
