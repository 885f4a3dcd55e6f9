"""The high-level cues of one trial from its measured signals (section 5.7.2, as the
sequencer computes them online), for the trial-based learners (2L-ILC, IO).

* t_drag: the slip first falls below 1 − ``drag_slip`` (drag accelerates the output shaft;
  zero-phase 10 Hz low-pass of the encoder slip, offline between trials);
* t_contact: the 4 ms mean of the input speed first dips ``contact_dip_rpm`` below its level
  over the first 20 ms (the speed-controlled input shaft gives way under the plate torque);
* s and ṡ at t_switch: a least-squares cubic through the raw slip within ±10 ms of t_switch,
  shifted by the encoder's 2 ms delay (the sequencer's :class:`WindowPolyEstimator` setting).

Returned as an :class:`EngagementRecord` so that the learning laws of
:class:`rtctl.apps.clutch.learning.TwoLevelLearner` apply unchanged.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal as sps

from rtctl.apps.clutch.learn.bench import TS_S, TrialResult
from rtctl.apps.clutch.learning import EngagementRecord

DRAG_SLIP = 0.0015
CONTACT_DIP_RPM = 4.0
CONTACT_AVG_MS = 4
W_IN_BASE_MS = 20
IC_HALF_WINDOW_MS = 10
SPEED_DELAY_MS = 2


def _first(mask: np.ndarray, t: np.ndarray) -> float:
    k = np.flatnonzero(mask)
    return float(t[k[0]]) if k.size else math.nan


def trial_record(index: int, params: dict, tr: TrialResult, t_switch_s: float) -> EngagementRecord:
    t = tr.t_s
    s = np.where(np.isfinite(tr.slip), tr.slip, 1.0)
    sos = sps.butter(2, 10.0, fs=1.0 / TS_S, output="sos")
    sf = sps.sosfiltfilt(sos, s) if s.size > 20 else s
    t_drag = _first(sf < 1.0 - DRAG_SLIP, t)
    w = tr.w_in_rpm
    base = float(np.mean(w[:W_IN_BASE_MS]))
    w_avg = np.convolve(w, np.ones(CONTACT_AVG_MS) / CONTACT_AVG_MS, mode="full")[: w.size]
    t_contact = _first((t >= W_IN_BASE_MS * TS_S) & (w_avg < base - CONTACT_DIP_RPM), t)
    k0 = int(round(t_switch_s / TS_S)) + SPEED_DELAY_MS
    lo, hi = k0 - IC_HALF_WINDOW_MS, k0 + IC_HALF_WINDOW_MS + 1
    s_sw = sd_sw = math.nan
    if lo >= 0 and hi <= s.size:
        tt = (np.arange(lo, hi) - k0) * TS_S
        c = np.polyfit(tt, tr.slip[lo:hi], 3)
        s_sw, sd_sw = float(c[-1]), float(c[-2])
    lock = tr.engagement_time_s
    return EngagementRecord(index=index, params=dict(params), t_drag_s=t_drag, t_contact_s=t_contact,
                            t_switch_s=t_switch_s, t_lock_s=lock, s_switch=s_sw, s_dot_switch=sd_sw,
                            max_abs_jerk=tr.max_abs_jerk, engagement_time_s=lock, t_observed_s=float(t[-1]))
