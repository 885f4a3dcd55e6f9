"""The hydrostat figures shared by ``rtctl reproduce hydrostat-dnmpc`` and the campaign kind
``hydrostat_events``: each one fed a case where it must come out false, infinite or out of
range, and one where the right answer is known by construction."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from rtctl.campaign.metrics import METRIC_KINDS
from rtctl.apps.hydrostat.campaign_metrics import HydrostatEventsMetric, check_hydrostat, extract_hydrostat
from rtctl.apps.hydrostat.metrics import (event_metrics, rise_time, settling_time, shared_cost_increases,
                                               time_to_band)

T = np.arange(0.0, 40.0, 0.1)


def _first_order(tau: float, r0: float, r1: float, t0: float) -> np.ndarray:
    return np.where(T < t0, r0, r1 + (r0 - r1) * np.exp(-(T - t0) / tau))


def test_settling_of_a_first_order_step_is_its_analytic_band_time_in_each_band():
    # y = r1 + (r0 − r1) e^{−t/τ} enters |y − r1| ≤ b r1 at t = τ ln(|r0 − r1| / (b r1))
    tau, r0, r1 = 2.0, 100.0, 130.0
    y = np.column_stack([_first_order(tau, r0, r1, 10.0)] * 2)
    r = np.column_stack([np.where(T < 10.0, r0, r1)] * 2)
    for band in (0.02, 0.05):
        exact = tau * math.log(30.0 / (band * r1))
        got = settling_time(T, y, r, 10.0, 40.0, band, 2.0)
        assert exact <= got <= exact + 0.1 + 1e-9  # the first sample inside, 100 ms grid
    assert settling_time(T, y, r, 10.0, 40.0, 0.02, 2.0) > settling_time(T, y, r, 10.0, 40.0, 0.05, 2.0)


def test_settling_is_infinite_when_the_response_never_settles_or_settles_too_late():
    r = np.full((T.size, 2), 100.0)
    osc = np.column_stack([100.0 + 5.0 * np.sin(T), np.full(T.size, 100.0)])  # ±5 % sustained oscillation
    assert math.isinf(settling_time(T, osc, r, 10.0, 40.0, 0.02, 2.0))
    late = np.column_stack([np.where(T < 39.0, 90.0, 100.0), np.full(T.size, 100.0)])  # inside only 1 s before t1
    assert math.isinf(settling_time(T, late, r, 10.0, 40.0, 0.02, 2.0))
    nan = np.column_stack([np.where(T > 30.0, np.nan, 100.0), np.full(T.size, 100.0)])  # NaN never counts as inside
    assert math.isinf(settling_time(T, nan, r, 10.0, 40.0, 0.02, 2.0))
    with pytest.raises(ValueError):
        settling_time(T, r, r, 10.0, 40.0, 0.0, 2.0)


def test_event_metrics_pick_the_worst_event_and_name_the_unsettled_ones():
    r = np.column_stack([np.where(T < 10.0, 100.0, np.where(T < 25.0, 130.0, 110.0))] * 2)
    y = np.column_stack([np.where(T < 25.0, _first_order(1.0, 100.0, 130.0, 10.0),
                                  110.0 + 4.0 * np.sin(3.0 * T))] * 2)  # second event: ±3.6 % oscillation
    m = event_metrics(T, y, r, [10.0, 25.0], 40.0, (0.02, 0.05), 2.0)
    assert m["worst_event_s"]["0.02"] == 25.0 and math.isinf(m["settling_worst_s"]["0.02"])
    assert m["events_not_settled"]["0.02"] == [25.0]
    assert m["events_not_settled"]["0.05"] == [] and m["settling_worst_s"]["0.05"] < 5.0
    assert rise_time(T, y, r, 10.0, 25.0, 0) == pytest.approx(math.log(9.0), abs=0.11)  # 10 → 90 %: τ ln 9
    assert rise_time(T, y, r, 10.0, 25.0, 0) < math.inf
    flat = np.full_like(y, 100.0)
    assert math.isinf(rise_time(T, flat, r, 10.0, 25.0, 0))  # never rose


def test_shared_cost_increases_count_rises_beyond_the_resolution_and_non_finite_costs():
    vb = np.array([1.0, 1.0, 1.0, 1.0, 1.0])
    va = np.array([0.5, 1.0005, 1.01, np.nan, np.inf])
    tol = np.full(5, 1e-3)
    assert shared_cost_increases(vb, va, tol) == 3  # 1.01, NaN, inf; 1.0005 is within the resolution
    assert shared_cost_increases(vb, vb * 0.9, tol) == 0


def test_time_to_band_is_none_when_an_estimate_leaves_the_band_at_the_end():
    true = np.full(T.size, 0.55)
    est = np.column_stack([np.full(T.size, 0.55), np.where(T > 39.5, 0.7, 0.55)])
    assert time_to_band(T, est, true) is None
    est[:, 1] = np.where(T < 5.0, 1.9, 0.56)
    assert time_to_band(T, est, true) == pytest.approx(5.0)


class _Run:
    def __init__(self, signals: dict[str, tuple[np.ndarray, np.ndarray]]):
        self._s = signals

    def signal(self, name):
        return self._s[name]


def test_campaign_kind_computes_the_same_figures_as_the_reproduction_and_rejects_bad_configs():
    assert METRIC_KINDS["hydrostat_events"].extract is extract_hydrostat
    r = np.where(T < 10.0, 100.0, 130.0)
    y = _first_order(2.0, 100.0, 130.0, 10.0)
    run = _Run({"h.w1_true[rpm]": (T, y), "h.w2_true[rpm]": (T, y), "sp.w1[rpm]": (np.array([0.0, 10.0]), np.array([100.0, 130.0])),
                "sp.w2[rpm]": (np.array([0.0, 10.0]), np.array([100.0, 130.0])),
                "mon.V_before[rpm^2]": (T, np.ones(T.size)), "mon.V_after[rpm^2]": (T, np.where(T > 20, 2.0, 0.5)),
                "mon.tol[rpm^2]": (T, np.zeros(T.size))})
    cfg = HydrostatEventsMetric(speeds=["h.w1_true[rpm]", "h.w2_true[rpm]"], references=["sp.w1[rpm]", "sp.w2[rpm]"],
                                events_s=[10.0], monitor="mon")
    got = extract_hydrostat(run, cfg)
    ref = event_metrics(T, np.column_stack([y, y]), np.column_stack([r, r]), [10.0], T[-1] + 1e-6, (0.02, 0.05), 2.0)
    assert got["settling_worst_2pct[s]"] == ref["settling_worst_s"]["0.02"]
    assert got["settling_worst_5pct[s]"] == ref["settling_worst_s"]["0.05"]
    assert got["not_settled_2pct[1]"] == 0.0
    assert got["shared_cost_increases[1]"] == float(np.sum(T > 20))
    info = SimpleNamespace(duration_s=40.0, signal_error=lambda s: None if s in run._s else f"no signal '{s}'")
    check_hydrostat(cfg, info)
    for bad, word in (({"events_s": []}, "events_s"), ({"events_s": [50.0]}, "events_s"), ({"bands": [2.0]}, "bands"),
                      ({"speeds": ["nope[rpm]", "h.w2_true[rpm]"]}, "nope"), ({"monitor": "nomon"}, "nomon")):
        with pytest.raises(ValueError, match=word):
            check_hydrostat(HydrostatEventsMetric(**{**cfg.__dict__, **bad}), info)
