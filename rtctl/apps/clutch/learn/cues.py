"""The high-level cues of one trial from its measured signals (section 5.7.2), for the
trial-based learners (2L-ILC, IO), computed as the 2L-NMPC's sequencer computes them online
(its defaults and the clutch-2l scenario's settings), so that the learning laws of
:class:`rtctl.apps.clutch.learning.TwoLevelLearner` see the same cues whatever the low level:

* t_drag, t_contact (``cues = "torque"``, the sequencer's default): the clutch torque estimated
  from the speed-controlled input shaft (:class:`rtctl.apps.clutch.cues.TorqueCues`, the
  sequencer's thresholds: contact confirmed at 300 N m and dated back to the last sample at
  150 N m, drag at 60 N m over 15 ms), referenced to the input speed over the 20 ms before the
  command. ``cues = "legacy"``: the earlier cues (drag: zero-phase 10 Hz low-pass of the slip
  below 1 − ``DRAG_SLIP``; contact: the 4 ms input-speed mean ``CONTACT_DIP_RPM`` below its
  level over the first 20 ms), kept for comparison;
* s at t_switch: a least-squares cubic through the raw slip within ±10 ms of t_switch, shifted
  by the encoder's 2 ms delay (the sequencer's :class:`WindowPolyEstimator` setting);
* ṡ (``slope_anchor = "contact"``, the clutch-2l scenario's ``ic_slope_anchor``): an LS line
  over 20 ms centred at max(t_switch, t_contact,est + 20 ms) — the slip rate the slip phase
  starts from once the torque has built up; ``"switch"``: the cubic's slope at t_switch.

Returned as an :class:`EngagementRecord`.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal as sps

from rtctl.apps.clutch.cues import CueConfig, InputTorqueConfig, TorqueCues
from rtctl.apps.clutch.engagement import WindowPolyEstimator
from rtctl.apps.clutch.learn.bench import TS_S, TrialResult
from rtctl.apps.clutch.learning import EngagementRecord

DRAG_SLIP = 0.0015
CONTACT_DIP_RPM = 4.0
CONTACT_AVG_MS = 4
W_IN_BASE_MS = 20
IC_HALF_WINDOW_MS = 10
SPEED_DELAY_MS = 2
SLOPE_AFTER_CONTACT_MS = 20
SLOPE_WINDOW_MS = 20


def _first(mask: np.ndarray, t: np.ndarray) -> float:
    k = np.flatnonzero(mask)
    return float(t[k[0]]) if k.size else math.nan


def _legacy(tr: TrialResult) -> tuple[float, float]:
    t = tr.t_s
    s = np.where(np.isfinite(tr.slip), tr.slip, 1.0)
    sos = sps.butter(2, 10.0, fs=1.0 / TS_S, output="sos")
    sf = sps.sosfiltfilt(sos, s) if s.size > 20 else s
    t_drag = _first(sf < 1.0 - DRAG_SLIP, t)
    w = tr.w_in_rpm
    base = float(np.mean(w[:W_IN_BASE_MS]))
    w_avg = np.convolve(w, np.ones(CONTACT_AVG_MS) / CONTACT_AVG_MS, mode="full")[: w.size]
    t_contact = _first((t >= W_IN_BASE_MS * TS_S) & (w_avg < base - CONTACT_DIP_RPM), t)
    return t_drag, t_contact


def _torque(tr: TrialResult) -> tuple[float, float]:
    cues = TorqueCues(InputTorqueConfig(Ts_s=TS_S), CueConfig(speed_delay_ms=SPEED_DELAY_MS, Ts_s=TS_S))
    base = tr.w_in_base_rpm if math.isfinite(tr.w_in_base_rpm) else float(tr.w_in_rpm[0])
    cues.reset(base)
    for t, w in zip(tr.t_s, tr.w_in_rpm):
        cues.update(float(t), float(w) if math.isfinite(w) else base)
        if math.isfinite(cues.t_contact):
            break
    return cues.t_drag, cues.t_contact


def _fit(tr: TrialResult, est: WindowPolyEstimator, k_at: int) -> tuple[float, float]:
    lo = k_at - est.before + est.delay
    hi = lo + est.n_samples
    if lo < 0 or hi > tr.slip.size or not np.all(np.isfinite(tr.slip[lo:hi])):
        return math.nan, math.nan
    return est.estimate(tr.slip[lo:hi])


def trial_record(index: int, params: dict, tr: TrialResult, t_switch_s: float, *, cues: str = "torque",
                 slope_anchor: str = "contact") -> EngagementRecord:
    t_drag, t_contact = _torque(tr) if cues == "torque" else _legacy(tr)
    n = IC_HALF_WINDOW_MS
    k_sw = int(round(t_switch_s / TS_S))
    s_sw, sd_sw = _fit(tr, WindowPolyEstimator(before=n, after=n, order=3, Ts_s=TS_S, delay_samples=SPEED_DELAY_MS), k_sw)
    if slope_anchor == "contact" and math.isfinite(s_sw):
        if math.isfinite(t_contact):
            k_at = max(k_sw, int(round(t_contact / TS_S)) + SLOPE_AFTER_CONTACT_MS)
            h = SLOPE_WINDOW_MS // 2
            sd_sw = _fit(tr, WindowPolyEstimator(before=h, after=h, order=1, Ts_s=TS_S, delay_samples=SPEED_DELAY_MS),
                         k_at)[1]
        else:
            sd_sw = math.nan  # as the sequencer: no contact measured, no slope after it
    lock = tr.engagement_time_s
    return EngagementRecord(index=index, params=dict(params), t_drag_s=t_drag, t_contact_s=t_contact,
                            t_switch_s=t_switch_s, t_lock_s=lock, s_switch=s_sw, s_dot_switch=sd_sw,
                            max_abs_jerk=tr.max_abs_jerk, engagement_time_s=lock, t_observed_s=float(t[-1])
                            if (t := tr.t_s).size else math.nan)
