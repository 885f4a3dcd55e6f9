"""The controllers' model of the hydrostat (thesis 6.24 and 6.26 with the low line and the pump
speed measured or held): the 3-state reduced right-hand side, the set-point stroke solver and
:class:`HydrostatModel`, the plant-wide :class:`~rtctl.control.models.mimo_model.MIMOModel` the
DNMPC agents and the CNMPC predict with. The plant itself is :mod:`plants.hydrostat`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plants.hydrostat import BAR_TO_PA, RAD_S_TO_RPM, RPM_TO_RAD_S, HydrostatParams
from rtctl.control.models.mimo_model import ContinuousMIMOModel, MIMOModel
from rtctl.errors import ModelError


@dataclass(frozen=True)
class ReducedCoeffs:
    """Constants of the controllers' 3-state model (nominal temperature unless told)."""

    bV: float
    J: float
    k_s: float
    Qp: float
    Ci: float
    Ce: float
    cfS: float
    wf: float

    @classmethod
    def of(cls, p: HydrostatParams) -> "ReducedCoeffs":
        return cls(bV=p.beta_over_V0_Pa_per_m3, J=p.J_motor_kgm2, k_s=p.S_m_max_m3_per_rad / 100.0,
                   Qp=p.S_p_m3_per_rad * p.w_engine_rad_s, Ci=p.C_internal, Ce=p.C_external,
                   cfS=p.friction_coeff * p.S_m_max_m3_per_rad, wf=p.friction_speed_rad_s)


def reduced_rhs(x, u, d, th, c: ReducedCoeffs) -> tuple:
    """dx/dt of the controllers' model, x = (ω1, ω2, P1) [rad/s, rad/s, Pa], u = strokes [%],
    d = (T_l1, T_l2 [N·m], P2 [Pa]) measured and held, th = (B_m1, B_m2) [N·m·s/rad].

    Eq. 6.24 with the pump at its speed set-point and eq. 6.26 with the friction of 6.21: the
    plant of :class:`Hydrostat` without the charge circuit, relief valve, drive loop and servo
    lags (their effect reaches the controllers through the measured P2 and the disturbance
    estimate n(t)).
    """
    w1, w2, P1 = x
    S1 = c.k_s * u[0]
    S2 = c.k_s * u[1]
    P2 = d[2]
    dP = P1 - P2
    fr = c.cfS * (P1 + P2)
    return (
        (S1 * dP - th[0] * w1 - fr * math.tanh(w1 / c.wf) - d[0]) / c.J,
        (S2 * dP - th[1] * w2 - fr * math.tanh(w2 / c.wf) - d[1]) / c.J,
        c.bV * (c.Qp - c.Ci * dP - c.Ce * P1 - S1 * w1 - S2 * w2),
    )


@dataclass(frozen=True)
class SetpointCheck:
    """Strokes the reduced model needs to hold speeds (w1, w2) in steady state."""

    feasible: bool
    stroke1_pct: float
    stroke2_pct: float
    dP_Pa: float
    reason: str = ""


def setpoint_strokes(p: HydrostatParams, w1_rpm: float, w2_rpm: float, load1_Nm: float, load2_Nm: float,
                     P2_Pa: float, damping: tuple[float, float]) -> SetpointCheck:
    """Closed-form steady state of :func:`reduced_rhs` for given speeds (the low-leakage root).

    With ω̇_i = 0: S_i ΔP = B_i ω_i + c_f S_max (ΔP + 2 P2) tanh(ω_i/ω_f) + T_li; inserted in
    Ṗ1 = 0 this is the quadratic (C_i + C_e) ΔP² − (Q_p − C_e P2 − b) ΔP + a = 0 with
    a = Σ (B_i ω_i + T_li + 2 c_f S_max P2 th_i) ω_i, b = c_f S_max Σ th_i ω_i.
    No real root: the pump flow cannot feed these speeds. Strokes outside the stroke range:
    the speeds are not reachable (too fast for 12 %, too slow for 100 %).
    """
    c = ReducedCoeffs.of(p)
    w = (w1_rpm * RPM_TO_RAD_S, w2_rpm * RPM_TO_RAD_S)
    th = [math.tanh(wi / c.wf) for wi in w]
    loads = (load1_Nm, load2_Nm)
    a = sum((damping[i] * w[i] + loads[i] + 2.0 * c.cfS * P2_Pa * th[i]) * w[i] for i in range(2))
    b = c.cfS * sum(th[i] * w[i] for i in range(2))
    cc = c.Ci + c.Ce
    q = c.Qp - c.Ce * P2_Pa - b
    disc = q * q - 4.0 * cc * a
    if disc < 0 or q <= 0:
        return SetpointCheck(False, math.nan, math.nan, math.nan,
                             f"speeds {w1_rpm:.0f}/{w2_rpm:.0f} rpm need more oil than the pump delivers")
    dP = (q - math.sqrt(disc)) / (2.0 * cc) if a > 0 else q / cc
    if not dP > 0:
        return SetpointCheck(False, math.nan, math.nan, dP, "no positive pressure difference holds these speeds")
    s = []
    for i in range(2):
        S = (damping[i] * w[i] + loads[i] + c.cfS * (dP + 2.0 * P2_Pa) * th[i]) / dP
        s.append(S / c.k_s)
    lo, hi = p.stroke_min_pct, p.stroke_max_pct
    bad = [i for i in range(2) if not lo <= s[i] <= hi]
    if bad:
        i = bad[0]
        return SetpointCheck(False, s[0], s[1], dP,
                             f"speeds {w1_rpm:.0f}/{w2_rpm:.0f} rpm need stroke {i + 1} = {s[i]:.1f} % "
                             f"(range {lo:g}..{hi:g} %)")
    if dP + P2_Pa > p.relief_pressure_bar * BAR_TO_PA:
        return SetpointCheck(False, s[0], s[1], dP, f"speeds need {dP / 1e5:.0f} bar, above the relief setting")
    return SetpointCheck(True, s[0], s[1], dP)


class HydrostatModel(MIMOModel):
    """The controllers' plant-wide model (:func:`reduced_rhs`) as a :class:`MIMOModel`.

    State (ω1, ω2 [rad/s], P1 [Pa]); inputs the motor strokes [%]; outputs the motor speeds
    [rpm]; measured disturbances d = (T_l1, T_l2 [N·m], P2 [Pa]); parameters θ = (B_m1, B_m2)
    [N·m·s/rad] (what the distributed RLS learns). RK4 with ``n_substeps`` per sample, written
    in scalar ``math`` per batch member (for NEPSAC's batches of 2–3 trajectories several times
    faster than numpy on (3, B) arrays); :func:`hydrostat_generic_model` is the same model
    through the generic numpy integrator (the tests compare the two).
    """

    n_states = 3
    n_inputs = 2
    n_outputs = 2
    n_disturbances = 3
    n_params = 2
    input_units = ("%", "%")
    output_units = ("rpm", "rpm")
    numpy_arithmetic = False  # scalar math: the predictors skip numpy's error-state context

    def __init__(self, params: HydrostatParams = HydrostatParams(), Ts_s: float = 0.1, n_substeps: int = 4,
                 *, stroke_init_pct: tuple[float, float] = (40.0, 40.0), load_init_Nm: tuple[float, float] = (20.0, 20.0),
                 damping: tuple[float, float] | None = None):
        if not (math.isfinite(Ts_s) and Ts_s > 0):
            raise ModelError(f"Ts_s must be > 0, got {Ts_s}")
        if int(n_substeps) != n_substeps or n_substeps < 1:
            raise ModelError(f"n_substeps must be a positive integer, got {n_substeps}")
        self.params = params
        self.Ts_s = float(Ts_s)
        self.n_substeps = int(n_substeps)
        self.c = ReducedCoeffs.of(params)
        B = params.damping_Nms_per_rad
        self.theta0 = np.array(damping if damping is not None else (B, B), dtype=float)
        if self.theta0.shape != (2,) or not np.all(np.isfinite(self.theta0)):
            raise ModelError(f"damping must be two finite numbers, got {damping}")
        self.d0 = np.array([load_init_Nm[0], load_init_Nm[1], params.charge_pressure_bar * BAR_TO_PA])
        self.x0 = self.equilibrium(stroke_init_pct, self.d0, self.theta0)

    def equilibrium(self, strokes_pct, d, theta) -> np.ndarray:
        """The model state at rest for constant strokes, disturbances and parameters."""
        from scipy.optimize import root

        c = self.c
        s = np.asarray(strokes_pct, dtype=float)
        w_g = c.Qp / (c.k_s * float(s.sum()))
        dP_g = max((float(np.max(theta)) * w_g + float(max(d[0], d[1], 1.0))) / (c.k_s * float(s.min())), 1e4)

        def resid(z):
            x = (z[0] * w_g, z[1] * w_g, d[2] + z[2] * dP_g)
            r = reduced_rhs(x, s, d, theta, c)
            return [r[0] * c.J / (dP_g * c.k_s * s.min()), r[1] * c.J / (dP_g * c.k_s * s.min()), r[2] / (c.bV * c.Qp)]

        sol = root(resid, [1.0, 1.0, 1.0], method="hybr", options={"xtol": 1e-14})
        if np.max(np.abs(resid(sol.x))) > 1e-9:
            raise ModelError(f"hydrostat model: no equilibrium at strokes {s} % ({sol.message})")
        return np.array([sol.x[0] * w_g, sol.x[1] * w_g, d[2] + sol.x[2] * dP_g])

    def simulate(self, x, U, d=None, theta=None) -> np.ndarray:
        """:meth:`MIMOModel.simulate` with the same checks; one θ for all members goes to the
        kernel as one row per member directly, without a (B, 2) array (same values, less per-call
        work — the controllers call it 2–4 times per update)."""
        th = self.theta0 if theta is None else np.asarray(theta, dtype=float)
        if th.ndim == 2 and th.shape[0] != 1:
            return super().simulate(x, U, d, th)
        U = np.asarray(U, dtype=float)
        if U.ndim != 3 or U.shape[2] != 2:
            raise ModelError(f"U must have shape (B, N, 2), got {U.shape}")
        B, N, _ = U.shape
        x = np.asarray(x, dtype=float).reshape(3)
        d = self.d0 if d is None else np.asarray(d, dtype=float).reshape(3)
        out = self._rk4(x.tolist(), U.tolist(), d.tolist(), [th.reshape(2).tolist()] * B)
        return np.array(out).reshape(B, N, 2)

    def advance(self, x, u, d=None, theta=None) -> np.ndarray:
        """:meth:`MIMOModel.advance` (same checks): one sample of the kernel, its final state."""
        x = np.asarray(x, dtype=float).reshape(3)
        u = np.asarray(u, dtype=float).reshape(2)
        d = self.d0 if d is None else np.asarray(d, dtype=float).reshape(3)
        th = self.theta0 if theta is None else np.asarray(theta, dtype=float).reshape(2)
        self._rk4(x.tolist(), [[u.tolist()]], d.tolist(), [th.tolist()])
        return np.array(self._last_state)

    def output(self, x) -> np.ndarray:
        """:meth:`MIMOModel.output`: the speeds [rpm] of x (same product, no (3, 1) round trip)."""
        return np.asarray(x, dtype=float).reshape(3)[:2] * RAD_S_TO_RPM

    def _simulate(self, x, U, d, TH):
        B, N, _ = U.shape
        return np.array(self._rk4(x.tolist(), U.tolist(), d.tolist(), TH.tolist())).reshape(B, N, 2)

    def _rk4(self, xl: list, Ul: list, dl: list, THl: list) -> list:
        """The RK4 kernel on Python floats: x (3,), U (B, N, 2), d (3,) and θ (B, 2) as nested
        lists; returns y(t+1..t+N) [rpm] of every member, flat (B·N·2, member by member), and
        leaves the last member's final state in ``_last_state``."""
        c = self.c
        h = self.Ts_s / self.n_substeps
        h2, h6 = 0.5 * h, h / 6.0
        ks, bV, J, Qp, Ci, Ce, cfS, wf = c.k_s, c.bV, c.J, c.Qp, c.Ci, c.Ce, c.cfS, c.wf
        T1, T2, P2 = dl
        Q0 = Qp + Ci * P2  # loop invariants, hoisted out of the sample loop (same values)
        Cs = Ci + Ce
        tanh = math.tanh
        ns = self.n_substeps
        rpm = RAD_S_TO_RPM
        x0, x1, x2 = xl
        out = []
        push = out.append
        for b in range(len(Ul)):
            w1, w2, P1 = x0, x1, x2
            B1, B2 = THl[b]
            for uk in Ul[b]:
                S1 = ks * uk[0]
                S2 = ks * uk[1]
                for _ in range(ns):
                    # stage 1
                    fr = cfS * (P1 + P2)
                    dP = P1 - P2
                    a1 = (S1 * dP - B1 * w1 - fr * tanh(w1 / wf) - T1) / J
                    a2 = (S2 * dP - B2 * w2 - fr * tanh(w2 / wf) - T2) / J
                    a3 = bV * (Q0 - Cs * P1 - S1 * w1 - S2 * w2)
                    # stage 2
                    v1, v2, p = w1 + h2 * a1, w2 + h2 * a2, P1 + h2 * a3
                    fr = cfS * (p + P2)
                    dP = p - P2
                    b1 = (S1 * dP - B1 * v1 - fr * tanh(v1 / wf) - T1) / J
                    b2 = (S2 * dP - B2 * v2 - fr * tanh(v2 / wf) - T2) / J
                    b3 = bV * (Q0 - Cs * p - S1 * v1 - S2 * v2)
                    # stage 3
                    v1, v2, p = w1 + h2 * b1, w2 + h2 * b2, P1 + h2 * b3
                    fr = cfS * (p + P2)
                    dP = p - P2
                    c1 = (S1 * dP - B1 * v1 - fr * tanh(v1 / wf) - T1) / J
                    c2 = (S2 * dP - B2 * v2 - fr * tanh(v2 / wf) - T2) / J
                    c3 = bV * (Q0 - Cs * p - S1 * v1 - S2 * v2)
                    # stage 4
                    v1, v2, p = w1 + h * c1, w2 + h * c2, P1 + h * c3
                    fr = cfS * (p + P2)
                    dP = p - P2
                    e1 = (S1 * dP - B1 * v1 - fr * tanh(v1 / wf) - T1) / J
                    e2 = (S2 * dP - B2 * v2 - fr * tanh(v2 / wf) - T2) / J
                    e3 = bV * (Q0 - Cs * p - S1 * v1 - S2 * v2)
                    w1 += h6 * (a1 + 2.0 * (b1 + c1) + e1)
                    w2 += h6 * (a2 + 2.0 * (b2 + c2) + e2)
                    P1 += h6 * (a3 + 2.0 * (b3 + c3) + e3)
                push(w1 * rpm)
                push(w2 * rpm)
            self._last_state = (w1, w2, P1)
        return out

    def _advance(self, x, u, d, th):
        self._rk4(x.tolist(), [[u.tolist()]], d.tolist(), [th.tolist()])
        return np.array(self._last_state)

    def _output(self, X):
        return X[:2] * RAD_S_TO_RPM


def _generic_rhs(c: ReducedCoeffs):
    def rhs(X, U, D, TH):
        w1, w2, P1 = X[0], X[1], X[2]
        S1, S2 = c.k_s * U[0], c.k_s * U[1]
        P2 = D[2]
        dP = P1 - P2
        fr = c.cfS * (P1 + P2)
        out = np.empty_like(X)
        out[0] = (S1 * dP - TH[0] * w1 - fr * np.tanh(w1 / c.wf) - D[0]) / c.J
        out[1] = (S2 * dP - TH[1] * w2 - fr * np.tanh(w2 / c.wf) - D[1]) / c.J
        out[2] = c.bV * (c.Qp - c.Ci * dP - c.Ce * P1 - S1 * w1 - S2 * w2)
        return out

    return rhs


def hydrostat_generic_model(model: HydrostatModel) -> ContinuousMIMOModel:
    """The same model through :class:`ContinuousMIMOModel` (vectorised numpy RK4)."""
    return ContinuousMIMOModel(
        _generic_rhs(model.c), lambda X: X[:2] * RAD_S_TO_RPM, model.x0, model.Ts_s, 2, 2,
        theta0=model.theta0, d0=model.d0, n_substeps=model.n_substeps, input_units=("%", "%"),
        output_units=("rpm", "rpm"),
    )
