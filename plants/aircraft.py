"""Longitudinal flight dynamics of a fixed-wing aircraft (thesis eq. 3.31–3.36, section 3.5.2).

    m ẍ_b = F_x + m g sin θ − m ż_b θ̇                      (3.31)
    m z̈_b = F_z − m g cos θ + m ẋ_b θ̇                      (3.32)
    I_yy θ̈ = M                                              (3.33)
    Ṫ_l = F_x,   F_z = max(sat(T_l), m g)                   (3.34)
    ẋ_e = ẋ_b cos θ + ż_b sin θ                              (3.35)
    ż_e = ż_b cos θ − ẋ_b sin θ                              (3.36)

with m = 1000 kg, I_yy = 1000 kg m², g = 9.81 m/s², sat(·) clipping the take-off lift T_l to
[0, 11000] N, net thrust F_x (3000 N at full throttle) and the pitching moment M the
controller's input. The state is ``x = [ẋ_b, ż_b, θ, θ̇, T_l, x_e, z_e]`` (m/s, m/s, rad,
rad/s, N, m, m); the body-axis displacements x_b, z_b are not states, since nothing depends on
them. z_e is the height (positive up) and a negative θ pitches the nose up (θ < 0 makes ż_e
grow through −ẋ_b sin θ), as in section 3.5.2's take-off with θ_r = −0.1867 rad.

Eliminating the rotating-frame terms gives the earth-axis form used as an independent check
in the tests: z̈_e = (F_z cos θ − F_x sin θ)/m − g, ẍ_e = (F_x cos θ + F_z sin θ)/m.

:class:`Aircraft` is the plant (fixed-step RK4 at ``dt_s`` = 5 ms);
:func:`aircraft_prediction_model` wraps the same right-hand side as a NEPSAC prediction model
(input M, output z_e), integrated by RK4 at the controller's sampling time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import math

import numpy as np

from plants.base import Plant
from rtctl.control.models.nonlinear_model import ContinuousModel, NonlinearModel
from rtctl.errors import ModelError

STATE_NAMES = ("xb_dot", "zb_dot", "theta", "theta_dot", "T_l", "x_e", "z_e")
IX_UB, IX_WB, IX_TH, IX_Q, IX_TL, IX_XE, IX_ZE = range(7)


@dataclass(frozen=True)
class AircraftParams:
    """Section 3.5.2."""

    m_kg: float = 1000.0
    Iyy_kg_m2: float = 1000.0
    g_m_s2: float = 9.81
    lift_max_N: float = 11000.0  # upper saturation of the take-off lift T_l
    F_x_N: float = 3000.0  # net thrust (full throttle); the prediction model's known input

    def __post_init__(self):
        for k in ("m_kg", "Iyy_kg_m2", "g_m_s2", "lift_max_N"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0):
                raise ModelError(f"aircraft parameter {k} must be finite and > 0, got {v}")
        if not np.isfinite(self.F_x_N):
            raise ModelError(f"aircraft parameter F_x_N must be finite, got {self.F_x_N}")


def lift(T_l, p: AircraftParams):
    """F_z = max(sat(T_l), m g), sat clipping to [0, lift_max] (3.34)."""
    return np.maximum(np.clip(T_l, 0.0, p.lift_max_N), p.m_kg * p.g_m_s2)


def aircraft_rhs(x, M, F_x, p: AircraftParams):
    """dx/dt of eq. 3.31–3.36; ``x`` of shape (7,) or (7, B), ``M``/``F_x`` scalars or (B,)."""
    ub, wb, th, q, Tl = x[IX_UB], x[IX_WB], x[IX_TH], x[IX_Q], x[IX_TL]
    s, c = np.sin(th), np.cos(th)
    g, m = p.g_m_s2, p.m_kg
    Fz = lift(Tl, p)
    dx = np.empty(np.shape(x))
    dx[IX_UB] = F_x / m + g * s - wb * q
    dx[IX_WB] = Fz / m - g * c + ub * q
    dx[IX_TH] = q
    dx[IX_Q] = M / p.Iyy_kg_m2
    dx[IX_TL] = F_x
    dx[IX_XE] = ub * c + wb * s
    dx[IX_ZE] = wb * c - ub * s
    return dx


def rk4_step(x: np.ndarray, M: float, F_x: float, p: AircraftParams, h: float) -> np.ndarray:
    k1 = aircraft_rhs(x, M, F_x, p)
    k2 = aircraft_rhs(x + 0.5 * h * k1, M, F_x, p)
    k3 = aircraft_rhs(x + 0.5 * h * k2, M, F_x, p)
    k4 = aircraft_rhs(x + h * k3, M, F_x, p)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class Aircraft(Plant):
    """The longitudinal aircraft as a plant: inputs moment M and thrust F_x, RK4 at 5 ms."""

    inputs = ("aircraft.M[N*m]", "aircraft.F_x[N]")
    outputs = (
        "aircraft.z_e[m]",
        "aircraft.x_e[m]",
        "aircraft.theta[rad]",
        "aircraft.theta_dot[rad/s]",
        "aircraft.xb_dot[m/s]",
        "aircraft.zb_dot[m/s]",
        "aircraft.F_z[N]",
    )

    def __init__(self, params: AircraftParams = AircraftParams(), dt_s: float = 5e-3, x0=None):
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ModelError(f"dt_s must be > 0, got {dt_s}")
        self.params = params
        self.dt_s = float(dt_s)
        self._x0 = np.zeros(7) if x0 is None else np.asarray(x0, dtype=float).reshape(7)
        self.reset()

    def reset(self) -> None:
        self.x = self._x0.copy()

    @property
    def state(self) -> np.ndarray:
        return self.x.copy()

    def output(self) -> dict[str, float]:
        x = self.x
        return {
            "aircraft.z_e[m]": float(x[IX_ZE]),
            "aircraft.x_e[m]": float(x[IX_XE]),
            "aircraft.theta[rad]": float(x[IX_TH]),
            "aircraft.theta_dot[rad/s]": float(x[IX_Q]),
            "aircraft.xb_dot[m/s]": float(x[IX_UB]),
            "aircraft.zb_dot[m/s]": float(x[IX_WB]),
            "aircraft.F_z[N]": float(lift(x[IX_TL], self.params)),
        }

    def _advance(self, inputs: Mapping[str, float]) -> None:
        M = float(inputs["aircraft.M[N*m]"])
        F_x = float(inputs["aircraft.F_x[N]"])
        self.x = rk4_step(self.x, M, F_x, self.params, self.dt_s)


def _model_update(t, x, u, p: AircraftParams):
    return aircraft_rhs(x, u[0], p.F_x_N, p)


def _model_output(t, x, u, p: AircraftParams):
    return x[IX_ZE]


def aircraft_generic_model(
    params: AircraftParams = AircraftParams(), Ts_s: float = 0.05, n_substeps: int = 1, x0=None
) -> ContinuousModel:
    """The prediction model through the generic :class:`ContinuousModel` (vectorised numpy
    RK4). Same numbers as :class:`AircraftModel`, slower for the small batches NEPSAC uses."""
    x0 = np.zeros(7) if x0 is None else np.asarray(x0, dtype=float).reshape(7)
    return ContinuousModel(
        _model_update, _model_output, x0, Ts_s, params=params, n_substeps=n_substeps,
        vectorized=True, u_unit="N*m", y_unit="m", name="aircraft",
    )


class AircraftModel(NonlinearModel):
    """NEPSAC prediction model of eq. 3.31–3.36: input M [N·m], output z_e [m].

    The thrust ``params.F_x_N`` is a known constant input. RK4 with ``n_substeps`` steps per
    sample of ``Ts_s`` on the same right-hand side as :class:`Aircraft`, written with scalar
    ``math`` per batch member: for the batches of 2–5 sequences NEPSAC simulates this is about
    ten times faster than numpy on (7, B) arrays.
    """

    n_states = 7

    def __init__(self, params: AircraftParams = AircraftParams(), Ts_s: float = 0.05, n_substeps: int = 1, x0=None):
        if not (math.isfinite(Ts_s) and Ts_s > 0):
            raise ModelError(f"Ts_s must be > 0, got {Ts_s}")
        if int(n_substeps) != n_substeps or n_substeps < 1:
            raise ModelError(f"n_substeps must be a positive integer, got {n_substeps}")
        self.params = params
        self.Ts_s = float(Ts_s)
        self.n_substeps = int(n_substeps)
        self.x0 = np.zeros(7) if x0 is None else np.asarray(x0, dtype=float).reshape(7)
        self.vectorized = True
        self.u_unit, self.y_unit, self.name = "N*m", "m", "aircraft"

    def _integrate(self, x: list, u_seq, out: np.ndarray | None) -> list:
        p = self.params
        m, g, I, Lmax = p.m_kg, p.g_m_s2, p.Iyy_kg_m2, p.lift_max_N
        mg = m * g
        Fx = p.F_x_N
        ax = Fx / m
        sin, cos = math.sin, math.cos
        h = self.Ts_s / self.n_substeps
        h2, h6 = 0.5 * h, h / 6.0
        ub, wb, th, q, Tl, xe, ze = x

        def f(ub, wb, th, q, Tl):
            s, c = sin(th), cos(th)
            Fz = min(max(Tl, 0.0), Lmax)
            if Fz < mg:
                Fz = mg
            return ax + g * s - wb * q, Fz / m - g * c + ub * q, ub * c + wb * s, wb * c - ub * s

        for k, M in enumerate(u_seq):
            dq = M / I
            for _ in range(self.n_substeps):
                a1, b1, e1, z1 = f(ub, wb, th, q, Tl)
                a2, b2, e2, z2 = f(ub + h2 * a1, wb + h2 * b1, th + h2 * q, q + h2 * dq, Tl + h2 * Fx)
                q2 = q + h2 * dq
                a3, b3, e3, z3 = f(ub + h2 * a2, wb + h2 * b2, th + h2 * q2, q2, Tl + h2 * Fx)
                a4, b4, e4, z4 = f(ub + h * a3, wb + h * b3, th + h * q2, q + h * dq, Tl + h * Fx)
                ub += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                wb += h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                xe += h6 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
                ze += h6 * (z1 + 2.0 * z2 + 2.0 * z3 + z4)
                th += h * (q + h2 * dq)  # exact for θ̈ = M/I constant: RK4 gives the same
                q += h * dq
                Tl += h * Fx
            if out is not None:
                out[k] = ze
        return [ub, wb, th, q, Tl, xe, ze]

    def _step_batch(self, t: float, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = np.empty_like(X)
        for b in range(X.shape[1]):
            out[:, b] = self._integrate([float(v) for v in X[:, b]], (float(u[b]),), None)
        return out

    def _output_batch(self, t: float, X: np.ndarray) -> np.ndarray:
        return np.asarray(X[IX_ZE], dtype=float).reshape(X.shape[1])

    def simulate(self, t0: float, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        U = np.asarray(U, dtype=float)
        single = U.ndim == 1
        U2 = U[None, :] if single else U
        x = [float(v) for v in np.asarray(x0, dtype=float).reshape(7)]
        Y = np.empty(U2.shape)
        for b in range(U2.shape[0]):
            self._integrate(list(x), U2[b].tolist(), Y[b])
        return Y[0] if single else Y


def aircraft_prediction_model(
    params: AircraftParams = AircraftParams(), Ts_s: float = 0.05, n_substeps: int = 1, x0=None
) -> AircraftModel:
    """NEPSAC prediction model of the aircraft (input M, output z_e), see :class:`AircraftModel`."""
    return AircraftModel(params, Ts_s, n_substeps, x0)
