"""Iterative optimisation on the wet clutch (thesis B.2.2, fig. B.2).

Before each engagement the low level solves (B.4) (:mod:`.io_ocp`) on 10 ms samples with the
current models and constraint parameters; the optimal current (ZOH to 1 ms, the slip part
clipped to (5.36), then a ramp to 0.25 A to hold the locked clutch) is applied open loop. After
the engagement the high level

* re-estimates the models recursively from the engagement's data (:class:`RLS`, forgetting
  ``forgetting``, combining the previous estimate with the new samples): the fill model
  p(k+1) = a_f p(k) + b_f u(k) + c_f on the samples before the detected contact, the slip model
  v(k+1) = a_s v(k) + b_s u(k) + c_s (v = ṡ from the zero-phase filtered slip, u_c = −c_s/b_s)
  on the samples between the switch and lock-up;
* rescales the first-principles piston model z̃ (which is not measured) by a rule like (5.21):
  g_z ← g_z · (K1 T_s / t_contact,est)^η_z (contact before the planned switch: the piston is
  faster than modelled);
* learns the transition constraints: p1 by a law like (5.24), p1 ← p1 − ``eta_p1`` (K1 T_s −
  t_contact,est) (contact early: the fill ends at a lower pressure); x_trans = (s, ṡ) a fraction
  ``eta_x`` towards the slip state measured at the planned switch (cubic fit at the switch:
  the state (B.4j) constrains), only from an engagement whose contact came at most
  ``x_trans_contact_tol_s`` before the switch. Earlier rules, measured: p1 towards the line
  pressure at contact is self-referential (that pressure is the plan's p1) and drifted to its
  bound; x_trans from a contact far before the switch (s 0.71, ṡ −4.5 1/s) made every later
  (B.4) infeasible, and ṡ read 20 ms after contact (inside the planned slip phase) cycled
  −0.85 ↔ −5 1/s. A step of (p1, x_trans) that makes (B.4) infeasible is undone;
* reports the models' prediction error on this engagement, before the update (fig. B.8): rms
  of the pressure over the fill [bar] and of the slip over the slip phase, each the model
  simulated on the applied input.

The learned parameters judged by the shared convergence criterion: p1, s_trans, v_trans and the
planned fill duration K1 T_s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sps

from rtctl.apps.clutch.learn.bench import TS_S, Conditions, run_trial
from rtctl.apps.clutch.learn.cues import trial_record
from rtctl.apps.clutch.learn.ilc_clutch import FILL_I_MAX_A, VALVE_BAR_PER_A, VALVE_THRESHOLD_A, slip_gain_per_A_s
from rtctl.apps.clutch.learn.io_ocp import OCPConstraints, OCPModels, simulate, solve_ocp
from rtctl.errors import ConfigError

IO_RANGES = {"p1[bar]": (3.0, 12.0), "s_trans[1]": (0.5, 1.0), "v_trans[1/s]": (-5.0, 0.5), "t_fill[s]": (0.02, 0.6)}


@dataclass(frozen=True)
class IOConfig:
    Ts_s: float = 0.02
    horizon_s: float = 1.4
    gamma: float = 0.5  # weight of j_max [1/s²] against K1 [samples] in (B.4a)
    k1_range_s: tuple = (0.03, 0.40)
    p_max_bar: float = 13.0  # (5.34)'s 14 bar with a margin for the model error
    forgetting: float = 0.9
    eta_z: float = 0.5
    eta_p1: float = 20.0  # bar/s, (5.24)-like law of p1 on the contact's offset to the planned switch
    eta_x: float = 0.25
    p1_bar: float = 5.0
    z_final: float = 1.0
    eps_z: float = 20.0
    g_z0: float = 1.0  # initial piston model: full stroke in 0.1 s at 10 bar above the preload
    p_pre_bar: float = 1.5
    tail_ramp_A_per_s: float = 0.5
    v_end_tol_per_s: float = 1.0  # (B.4m) relaxed: |ṡ| at the end of the horizon (see io_ocp)
    x_trans_contact_tol_s: float = 0.02  # x_trans learns only from a contact at most this before the switch

    def __post_init__(self):
        for k in ("eta_z", "eta_p1", "eta_x", "gamma"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"IO learning gain {k} must be >= 0, got {v}", key=f"io.{k}")
        if not 0 < self.forgetting <= 1:
            raise ConfigError(f"IO forgetting must be in (0, 1], got {self.forgetting}", key="io.forgetting")


class RLS:
    """Recursive least squares with exponential forgetting: θ, P updated sample by sample."""

    def __init__(self, theta0, p0: float = 1e3, lam: float = 0.9):
        self.theta = np.asarray(theta0, float).copy()
        self.P = np.eye(self.theta.size) * p0
        self.lam = lam

    def update(self, phi: np.ndarray, y: float) -> None:
        phi = np.asarray(phi, float)
        Pp = self.P @ phi
        k = Pp / (self.lam + phi @ Pp)
        self.theta = self.theta + k * (y - phi @ self.theta)
        self.P = (self.P - np.outer(k, Pp)) / self.lam

    def update_batch(self, Phi: np.ndarray, Y: np.ndarray, lam_per_sample: float) -> None:
        lam = self.lam
        self.lam = lam_per_sample
        for phi, y in zip(Phi, Y):
            self.update(phi, y)
        self.lam = lam


@dataclass
class IORun:
    params: list = field(default_factory=list)  # learned constraint parameters per engagement
    trials: list = field(default_factory=list)
    prediction_error: list = field(default_factory=list)  # (fill p rms [bar], slip s rms) per engagement
    models: list = field(default_factory=list)
    j_max_planned: list = field(default_factory=list)  # None: (B.4) infeasible, the previous input repeated
    undone_steps: int = 0  # high-level steps of (p1, x_trans) undone because they made (B.4) infeasible
    last_trial: object = None
    final_state: dict = field(default_factory=dict)


def _initial_models(cfg: IOConfig) -> OCPModels:
    a_f = math.exp(-cfg.Ts_s / 0.015)
    a_s = math.exp(-cfg.Ts_s / 0.03)
    k = slip_gain_per_A_s()
    return OCPModels(a_f=a_f, b_f=VALVE_BAR_PER_A * (1 - a_f), c_f=-VALVE_BAR_PER_A * VALVE_THRESHOLD_A * (1 - a_f),
                     a_s=a_s, b_s=-k * (1 - a_s), u_c=VALVE_THRESHOLD_A + 3.0 / VALVE_BAR_PER_A, g_z=cfg.g_z0,
                     p_pre_bar=cfg.p_pre_bar)


def _down(x: np.ndarray, n: int) -> np.ndarray:
    m = x.size // n
    return x[: m * n].reshape(m, n).mean(axis=1)


@dataclass
class IOTrialData:
    """What IO's high level learns from after an engagement: 20 ms (``Ts_s``) means of the measured
    pressure and of the zero-phase filtered slip over the whole trial, the torque cue's contact
    (NaN: not detected), the slip state at the planned switch (cubic fit, (B.4j)), the last
    sample's time and the engagement time. The trial bench computes it from its trial
    (:func:`io_trial_data`); the runtime's plan task computes it in the release that closes the
    engagement and sends it in the record."""

    p_m: np.ndarray
    s_m: np.ndarray
    t_contact_s: float
    s_switch: float
    s_dot_switch: float
    t_end_s: float
    engagement_time_s: float


def io_current_1ms(u: np.ndarray, Ts_s: float, tail_ramp_A_per_s: float) -> np.ndarray:
    """The applied current at 1 ms of plan ``u`` (samples of ``Ts_s``): the plan held (ZOH), then
    a ramp to 0.25 A for 1 s (holds the locked clutch)."""
    u1 = np.repeat(np.asarray(u, float), int(round(Ts_s / TS_S)))
    tail = np.minimum(u1[-1] + tail_ramp_A_per_s * TS_S * np.arange(1, 1001), 0.25)
    return np.r_[u1, tail]


def io_trial_data(tr, K1: int, cfg: IOConfig) -> IOTrialData:
    """:class:`IOTrialData` of trial ``tr`` (a :class:`~rtctl.apps.clutch.learn.bench.TrialResult`)
    run with the plan's switch at sample ``K1`` of ``cfg.Ts_s`` (only ``cfg.Ts_s`` is used)."""
    ds = int(round(cfg.Ts_s / TS_S))
    sos = sps.butter(2, 10.0, fs=1.0 / TS_S, output="sos")
    p_m = _down(np.where(np.isfinite(tr.p_bar), tr.p_bar, 0.0), ds)
    s_f = sps.sosfiltfilt(sos, np.where(np.isfinite(tr.slip), tr.slip, 0.0)) if tr.slip.size > 20 else tr.slip
    s_m = _down(s_f, ds)
    rec = trial_record(0, {}, tr, K1 * cfg.Ts_s, slope_anchor="switch")  # (B.4j): the state at the switch
    return IOTrialData(p_m, s_m, float(rec.t_contact_s), float(rec.s_switch), float(rec.s_dot_switch),
                       float(tr.t_s[-1]), float(tr.engagement_time_s))


class IOCore:
    """IO's two levels between engagements, one engagement at a time: :meth:`plan` solves (B.4)
    for the next engagement, :meth:`learn` takes that engagement's :class:`IOTrialData`
    (models, piston model, p1, x_trans; prediction error). :func:`run_io` drives it on the
    trial bench, :class:`rtctl.apps.clutch.plan_learners.IOLearner` in the runtime."""

    def __init__(self, cfg: IOConfig, start: dict | None = None):
        self.cfg = cfg
        self.out = IORun()
        st = start or {}
        self.m = OCPModels(**st["models"]) if "models" in st else _initial_models(cfg)
        m = self.m
        self.p1 = st.get("p1", cfg.p1_bar)
        self.x_trans = tuple(st.get("x_trans", (1.0, 0.0)))
        self.rls_f = RLS([m.a_f, m.b_f, m.c_f], p0=st.get("p0_f", 10.0), lam=cfg.forgetting)
        self.rls_s = RLS([m.a_s, m.b_s, -m.b_s * m.u_c], p0=st.get("p0_s", 10.0), lam=cfg.forgetting)
        if "P_f" in st:
            self.rls_f.P, self.rls_s.P = np.array(st["P_f"]), np.array(st["P_s"])
        self.N = int(round(cfg.horizon_s / cfg.Ts_s))
        self.ds = int(round(cfg.Ts_s / TS_S))
        self.k1s = range(int(round(cfg.k1_range_s[0] / cfg.Ts_s)), int(round(cfg.k1_range_s[1] / cfg.Ts_s)) + 1)
        self.prev = None
        self.feasible_cp = None  # the last constraint parameters (p1, x_trans) with which (B.4) was feasible

    def plan(self) -> tuple[np.ndarray, int]:
        """The next engagement's optimal input (``N`` samples of ``Ts_s``, the slip part clipped to
        (5.36)) and the switch sample K1."""
        cfg, out, m = self.cfg, self.out, self.m
        p1, x_trans, N = self.p1, self.x_trans, self.N
        c = OCPConstraints(N=N, Ts_s=cfg.Ts_s, gamma=cfg.gamma, u_fill=(0.0, FILL_I_MAX_A), u_slip=(0.15, 0.25),
                           p_bounds=(0.0, cfg.p_max_bar), p1_bar=p1, x_trans=x_trans, z_final=cfg.z_final,
                           eps_z=cfg.eps_z, s_trans=1.0, v_end_tol=cfg.v_end_tol_per_s)
        sol = solve_ocp(m, c, self.k1s)
        if sol is None and self.feasible_cp is not None and self.feasible_cp != (p1, x_trans):
            # the high level's last step of the constraint parameters made (B.4) infeasible on these
            # models: it is undone (the models keep their update), and the problem solved again
            p1, x_trans = self.feasible_cp
            self.p1, self.x_trans = p1, x_trans
            c = dataclasses.replace(c, p1_bar=p1, x_trans=x_trans)
            sol = solve_ocp(m, c, self.k1s)
            out.undone_steps += 1
        if sol is not None:
            self.feasible_cp = (p1, x_trans)
        if sol is None and self.prev is not None:  # infeasible with these models: the previous optimal input again
            u, K1 = self.prev[0].copy(), self.prev[1]
            out.j_max_planned.append(None)
        elif sol is None:  # infeasible from the start: the static inverse of a 0.1 s pulse, then u_c
            K1 = int(round(0.1 / cfg.Ts_s))
            u = np.r_[np.full(K1, 0.25), np.full(N - K1, m.u_c)]
            out.j_max_planned.append(None)
        else:
            u, K1 = sol.u.copy(), sol.K1
            self.prev = (u.copy(), K1)
            out.j_max_planned.append(sol.j_max)
        u[K1:] = np.clip(u[K1:], 0.15, 0.25)
        return u, int(K1)

    def current_1ms(self, u: np.ndarray, K1: int) -> np.ndarray:
        return io_current_1ms(u, self.cfg.Ts_s, self.cfg.tail_ramp_A_per_s)

    def param_dict(self, K1: int) -> dict:
        return {"p1[bar]": self.p1, "s_trans[1]": self.x_trans[0], "v_trans[1/s]": self.x_trans[1],
                "t_fill[s]": K1 * self.cfg.Ts_s}

    def model_dict(self) -> dict:
        return {k: float(getattr(self.m, k)) for k in ("a_f", "b_f", "c_f", "a_s", "b_s", "u_c", "g_z")}

    def learn(self, u: np.ndarray, K1: int, d: IOTrialData) -> tuple[float, float]:
        """The high level after the engagement run with (``u``, ``K1``): prediction error (fig. B.8),
        recursive re-estimation, piston model, p1 and x_trans. Returns the prediction error."""
        cfg, out, m = self.cfg, self.out, self.m
        N, rls_f, rls_s = self.N, self.rls_f, self.rls_s
        p1, x_trans = self.p1, self.x_trans
        p_m, s_m = d.p_m, d.s_m
        v_m = np.gradient(s_m, cfg.Ts_s)
        t_c = d.t_contact_s if math.isfinite(d.t_contact_s) else d.t_end_s
        kc = max(2, min(int(t_c / cfg.Ts_s), K1 + 20, p_m.size - 1))
        k_lock = int(d.engagement_time_s / cfg.Ts_s) if math.isfinite(d.engagement_time_s) else s_m.size - 1
        k_lock = min(k_lock, s_m.size - 1, N)
        # prediction error of the current models on this engagement (fig. B.8)
        p_pred, s_pred, _ = simulate(m, u[:N], K1, cfg.Ts_s, (s_m[K1], v_m[K1]) if K1 < s_m.size else x_trans)
        nf = min(K1, kc, p_m.size - 1)
        e_f = float(np.sqrt(np.mean((p_pred[1:nf + 1] - p_m[1:nf + 1]) ** 2))) if nf > 1 else math.nan
        ns = max(0, min(k_lock - K1, s_pred.size - 1))
        e_s = float(np.sqrt(np.mean((s_pred[:ns] - s_m[K1:K1 + ns]) ** 2))) if ns > 1 else math.nan
        out.prediction_error.append((e_f, e_s))
        # recursive re-estimation (one pass over this engagement's samples)
        if kc > 3:
            Phi = np.c_[p_m[:kc - 1], u[:kc - 1], np.ones(kc - 1)]
            rls_f.update_batch(Phi, p_m[1:kc], cfg.forgetting ** (1.0 / max(kc - 1, 1)))
        if k_lock - K1 > 3:
            j = np.arange(K1, k_lock - 1)
            Phi = np.c_[v_m[j], u[j], np.ones(j.size)]
            rls_s.update_batch(Phi, v_m[j + 1], cfg.forgetting ** (1.0 / max(j.size, 1)))
        a_f, b_f, c_f = rls_f.theta
        a_s, b_s, c_s = rls_s.theta
        if not (0 <= a_f < 1 and b_f > 0):  # an estimate without physical sense is not used
            a_f, b_f, c_f = m.a_f, m.b_f, m.c_f
        if not (0 <= a_s < 1 and b_s < 0):
            a_s, b_s, c_s = m.a_s, m.b_s, -m.b_s * m.u_c
        # high level: the piston model (5.21-like), p1, x_trans
        g_z = m.g_z * (K1 * cfg.Ts_s / max(t_c, 0.005)) ** cfg.eta_z
        self.m = OCPModels(a_f=float(a_f), b_f=float(b_f), c_f=float(c_f), a_s=float(a_s), b_s=float(b_s),
                           u_c=float(-c_s / b_s), g_z=float(np.clip(g_z, 0.05, 50.0)), p_pre_bar=cfg.p_pre_bar)
        # p1 by a rule like (5.24): contact before the planned switch lowers the pressure the fill
        # ends at, a late one (or none: censored at the end of the record) raises it
        self.p1 = float(np.clip(p1 - cfg.eta_p1 * (K1 * cfg.Ts_s - t_c), *IO_RANGES["p1[bar]"]))
        if (math.isfinite(d.s_switch) and math.isfinite(d.s_dot_switch) and math.isfinite(d.t_contact_s)
                and d.t_contact_s >= K1 * cfg.Ts_s - cfg.x_trans_contact_tol_s):
            # x_trans learns the slip state the planned switch produced; a contact well before the
            # switch (the fill overshot: the piston model's rescaling above acts on it) gives the
            # slip after an uncontrolled contact, not a transition (B.4j) can ask for
            self.x_trans = (
                float(np.clip(x_trans[0] + cfg.eta_x * (d.s_switch - x_trans[0]), *IO_RANGES["s_trans[1]"])),
                float(np.clip(x_trans[1] + cfg.eta_x * (d.s_dot_switch - x_trans[1]), *IO_RANGES["v_trans[1/s]"])))
        return e_f, e_s

    def final_state(self) -> dict:
        m = self.m
        return {"models": {k: float(getattr(m, k)) for k in ("a_f", "b_f", "c_f", "a_s", "b_s", "u_c", "g_z", "p_pre_bar")},
                "p1": self.p1, "x_trans": list(self.x_trans), "P_f": self.rls_f.P.tolist(), "P_s": self.rls_s.P.tolist()}


def run_io(cfg: IOConfig, cond: Conditions, n_trials: int, *, start: dict | None = None) -> IORun:
    """``n_trials`` engagements of IO at ``cond``; ``start``: a previous run's ``final_state``."""
    core = IOCore(cfg, start)
    out = core.out
    for _ in range(int(n_trials)):
        u, K1 = core.plan()
        tr = run_trial(core.current_1ms(u, K1), cond, slip_phase_start_s=K1 * cfg.Ts_s)
        out.last_trial = tr
        out.trials.append(tr.summary())
        out.params.append(core.param_dict(K1))
        out.models.append(core.model_dict())
        core.learn(u, K1, io_trial_data(tr, K1, cfg))
    out.final_state = core.final_state()
    return out
