"""One engagement of the simulated wet clutch under a given current signal, scored.

The learning baselines of appendix B are trial-based: a current signal (open loop over the
whole engagement: the feedforward of the model-free profile, of the ILC, of the optimal
control problem) is applied, the engagement is measured, the learner updates. This module
steps the plant (:class:`plants.clutch.WetClutch`, 1 ms) on the simulated clock, without the
rate-group runtime (no feedback task runs during such a trial), and returns:

* the measured signals (pressure, encoder slip, torque) at 1 ms — what a learner may use;
* the score: max |jerk| (1/s², :func:`rtctl.apps.clutch.engagement.jerk_offline` with the
  offline filter of :mod:`rtctl.apps.clutch.metrics`, command .. lock-up + 0.1 s), engagement
  time (command to lock-up), the checks of (5.34) (0 ≤ i ≤ 0.8 A; 0 ≤ p ≤ 14 bar by the rule
  of every clutch metric, :func:`rtctl.apps.clutch.metrics.pressure_5_34`: on the plant's true
  line pressure, the readings beyond the noise band reported beside it) and (5.36) (0.15 ≤ i ≤ 0.25 A from contact to lock-up) with the worst excess,
  and divergence (non-finite signals, or no lock-up within ``t_max_s``). Contact and lock-up
  for the score come from the plant's ground truth (the evaluator, not the learner, sees them).

A trial that diverges or violates a constraint is ``unsafe``; the caller records and discards
it. Nothing here raises on a bad candidate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plants.clutch import (CONTACT_TRUE, I_CMD, LOAD_SCALE, LOCKED_TRUE, P, P_LINE_TRUE, RESET, TORQUE, W_IN, W_OUT,
                           ClutchParams, WetClutch)
from rtctl.apps.clutch.engagement import jerk_offline
from rtctl.apps.clutch.metrics import JERK_WINDOW_AFTER_LOCK_S, offline_jerk_filter, pressure_5_34

TS_S = 1e-3
T_MAX_S = 2.5  # an engagement that has not locked by then has failed (diverged)
T_PRE_S = 0.05  # samples run before the command (shaft speeds at rest)
W_IN_BASE_S = 0.02  # the input speed is averaged over this before the command (as the sequencer's w_in_base_ms)
SLIP_I_LOW_A, SLIP_I_HIGH_A = 0.15, 0.25  # (5.36)
I_LOW_A, I_HIGH_A = 0.0, 0.8  # (5.34)'s current bounds (its pressure bound: metrics.pressure_5_34)


@dataclass(frozen=True)
class Conditions:
    """Operating point of a trial: oil temperature, output inertia, sensor-noise seed."""

    temperature_C: float = 40.0
    J_out_kgm2: float = 8.4
    noise_seed: int = 0

    def params(self) -> ClutchParams:
        return ClutchParams(temperature_C=self.temperature_C, J_out_kgm2=self.J_out_kgm2, noise_seed=int(self.noise_seed))

    def reduced_load(self, factor: float = 0.5) -> "Conditions":
        """The same conditions with the output inertia scaled by ``factor`` (GA safety pre-test)."""
        return Conditions(self.temperature_C, self.J_out_kgm2 * factor, self.noise_seed)


@dataclass
class TrialResult:
    t_s: np.ndarray  # from the command
    i_A: np.ndarray  # applied current (after clipping to (5.34))
    p_bar: np.ndarray  # measured line pressure
    slip: np.ndarray  # measured (encoder) slip
    torque_Nm: np.ndarray  # measured torque
    contact_true: np.ndarray
    locked_true: np.ndarray
    w_in_rpm: np.ndarray = None  # measured input speed
    w_in_base_rpm: float = math.nan  # input speed over the W_IN_BASE_S before the command (the cues' reference)
    p_true_bar: np.ndarray | None = None  # the plant's noise-free line pressure (what (5.34) bounds); None: unknown
    max_abs_jerk: float = math.nan  # 1/s²
    engagement_time_s: float = math.nan
    t_contact_s: float = math.nan  # ground truth, for the score and the plots only
    diverged: bool = False
    violations: dict = field(default_factory=dict)
    worst_excess: dict = field(default_factory=dict)
    p_readings_beyond_band: int = 0  # (5.34): readings beyond the 3-sigma band (reported, not judged on)

    @property
    def unsafe(self) -> bool:
        return self.diverged or any(v > 0 for v in self.violations.values())

    def summary(self) -> dict:
        f = lambda x: float(x) if math.isfinite(x) else None  # noqa: E731
        return {"max_abs_jerk": f(self.max_abs_jerk), "engagement_time_s": f(self.engagement_time_s),
                "t_contact_s": f(self.t_contact_s), "diverged": self.diverged, "unsafe": self.unsafe,
                "violations": dict(self.violations), "worst_excess": dict(self.worst_excess),
                "p_readings_beyond_band": int(self.p_readings_beyond_band)}


def run_trial(current_A, cond: Conditions, *, t_max_s: float = T_MAX_S, plant: WetClutch | None = None,
              slip_phase_start_s: float | None = None, load_scale: float = 1.0) -> TrialResult:
    """Apply ``current_A`` (array at 1 ms from the command, or a callable i(t)) and score it.

    ``slip_phase_start_s``: where (5.36) starts to apply — a two-level method's t_switch (its
    slip controller's phase, as the 2L-NMPC's check uses the sequencer's phase); None (an
    open-loop profile has no phases): from the plant's true contact.

    The current is clipped to (5.34) sample by sample; after its last sample the last value
    is held. ``plant``: a plant to reuse (bench-reset at the start), else a new one.
    ``load_scale``: the plant's load selection at that reset (``clutch.load_scale[1]``: output
    inertia ``cond.J_out_kgm2`` × load_scale for this trial; the runtime's reduced-load pre-test
    on a plant that carries on across engagements). A fresh plant of ``cond.reduced_load(f)``
    gives the same trial bit for bit as ``load_scale = f`` on a fresh plant of ``cond``.
    """
    n = int(round(t_max_s / TS_S))
    t = np.arange(n) * TS_S
    u = applied_current(current_A, t_max_s)
    pl = plant or WetClutch(cond.params())
    n_pre = int(round(T_PRE_S / TS_S))
    w_pre = []
    for k in range(n_pre):
        w_pre.append(pl.step(TS_S, {I_CMD: 0.0, RESET: 1.0 if k == 0 else 0.0, LOAD_SCALE: load_scale})[W_IN])
    w_base = float(np.mean(w_pre[-int(round(W_IN_BASE_S / TS_S)):]))
    p = np.full(n, np.nan)
    pt = np.full(n, np.nan)
    s = np.full(n, np.nan)
    tq = np.full(n, np.nan)
    wi = np.full(n, np.nan)
    ct = np.zeros(n)
    lk = np.zeros(n)
    n_run = n
    lock_k = None
    for k in range(n):
        o = pl.step(TS_S, {I_CMD: float(u[k]), RESET: 0.0, LOAD_SCALE: load_scale})
        p[k], pt[k], tq[k], ct[k], lk[k] = o[P], o[P_LINE_TRUE], o[TORQUE], o[CONTACT_TRUE], o[LOCKED_TRUE]
        w_in = wi[k] = o[W_IN]
        s[k] = (w_in - o[W_OUT]) / w_in if w_in > 1.0 else math.nan
        if lock_k is None and lk[k] > 0.5:
            lock_k = k
        if trial_should_stop(k, lock_k):
            n_run = k + 1
            break
    r = TrialResult(t[:n_run], u[:n_run], p[:n_run], s[:n_run], tq[:n_run], ct[:n_run], lk[:n_run], wi[:n_run],
                    w_in_base_rpm=w_base, p_true_bar=pt[:n_run])
    score_trial(r, lock_k, slip_phase_start_s)
    return r


def applied_current(current_A, t_max_s: float = T_MAX_S) -> np.ndarray:
    """The current a trial applies at 1 ms from the command: ``current_A`` (array, or a callable
    i(t)), its last value held to ``t_max_s``, non-finite samples 0 A, clipped to (5.34)."""
    n = int(round(t_max_s / TS_S))
    t = np.arange(n) * TS_S
    if callable(current_A):
        u = np.asarray(current_A(t), float)
    else:
        u = np.asarray(current_A, float).ravel()
        u = np.concatenate([u, np.full(max(0, n - u.size), u[-1] if u.size else 0.0)])[:n]
    u = np.where(np.isfinite(u), u, 0.0)
    return np.clip(u, I_LOW_A, I_HIGH_A)


def trial_should_stop(k: int, lock_k: int | None) -> bool:
    """After sample ``k``: the trial has its last sample (lock-up + the jerk window + 5 ms)."""
    return lock_k is not None and k >= lock_k + int(round(JERK_WINDOW_AFTER_LOCK_S / TS_S)) + 5


def score_trial(r: TrialResult, lock_k: int | None, slip_start_s: float | None = None) -> None:
    """Fill in the score of ``r`` from its samples (jerk, engagement time, (5.34)/(5.36), divergence).

    The trial bench and the runtime's profile task (:mod:`rtctl.apps.clutch.profile_task`) both
    score through this function, on samples taken the same way."""
    finite = np.all(np.isfinite(r.p_bar)) and np.all(np.isfinite(r.slip))
    r.diverged = (not finite) or lock_k is None
    contact = np.flatnonzero(r.contact_true > 0.5)
    r.t_contact_s = float(r.t_s[contact[0]]) if contact.size else math.nan
    if lock_k is not None:
        r.engagement_time_s = float(r.t_s[lock_k])
    if finite and len(r.t_s) > 20:
        jf = offline_jerk_filter(TS_S)
        _, _, jerk = jerk_offline(r.t_s, r.slip, jf)
        end = r.engagement_time_s + JERK_WINDOW_AFTER_LOCK_S if lock_k is not None else r.t_s[-1]
        m = r.t_s <= end
        r.max_abs_jerk = float(np.max(np.abs(jerk[m])))
    slip_phase = np.zeros(r.t_s.size, bool)
    start_k = (int(round(slip_start_s / TS_S)) if slip_start_s is not None
               else (int(contact[0]) if contact.size else None))
    if start_k is not None:
        end_k = lock_k if lock_k is not None else r.t_s.size
        slip_phase[start_k:end_k] = True
    i = r.i_A
    p_rule = pressure_5_34(r.p_bar, r.p_true_bar)
    r.p_readings_beyond_band = p_rule["measured"]
    r.violations = {
        "i_5_34": int(np.sum((i < I_LOW_A) | (i > I_HIGH_A))),
        "p_5_34": p_rule["count"],
        "i_5_36": int(np.sum(slip_phase & ((i < SLIP_I_LOW_A - 1e-12) | (i > SLIP_I_HIGH_A + 1e-12)))),
    }
    r.worst_excess = {
        "p_above_14_bar": p_rule["worst_above_14_bar"],
        "i_outside_5_36_A": float(max(0.0, np.max(np.where(slip_phase, np.maximum(SLIP_I_LOW_A - i, i - SLIP_I_HIGH_A), 0.0))))
        if slip_phase.any() else 0.0,
    }
