"""The car on a piecewise-affine hill (thesis section 5.5, eq. 5.14–5.18).

A frictionless car of mass m moves horizontally along a road whose slope α depends on the
position y (eq. 5.14, 5.17):

    m ÿ(t) = u(t) − m g sin α(y)

    sector 1:        y ≥ −0.5 m   α = 0°
    sector 2:  −3 ≤ y ≤ −0.5 m    α = 10°
    sector 3:  −4 ≤ y ≤ −3 m      α = 0°
    sector 4:        y ≤ −4 m     α = −5°

with m = 1 kg, g = 9.81 m/s², the force |u| ≤ 3 N and −7 ≤ y ≤ 1 m. Points on a sector
boundary belong to the first sector listed (the thesis's closed sectors overlap there).

Three views of the same car:

* :class:`CarOnHill` — the physical plant (5.14) as a :class:`plants.base.Plant`: the slope
  follows the true position inside a sample (RK4 at ``dt_s`` = 1 ms, the input held by the
  caller's period).
* :func:`thesis_pwa_system` — the PWA model printed in the thesis (5.15)–(5.18), state
  x = [y(t), y(t−1), u(t−1)]:
  y(t+1) = 2 y(t) − y(t−1) + (Ts²/m) u(t−1) − g Ts² sin α(y(t)). At Ts = 0.5 s this is the
  printed 0.25 input gain and −2.45 sin α offset (g Ts² = 2.4525).
* :func:`zoh_pwa_system` — our own discretisation of (5.14) in the same state: the exact
  zero-order-hold map of the double integrator,
  y(t+1) = 2 y(t) − y(t−1) + (Ts²/2m)(u(t) + u(t−1)) − g Ts² sin α(y(t)),
  with the slope frozen at the sector of y(t) over both samples (the PWA approximation).

The two PWA models differ in where the input enters: ZOH splits Ts²/m between u(t) and
u(t−1) (0.125 each), the thesis puts all of it on u(t−1) (0.25, B = [0 0 1]ᵀ, an extra
sample of input delay). The static gain and the gravity offset agree. :func:`discretisation_check`
quantifies the difference against the physical plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from plants.base import Plant
from rtctl.geometry.polytope import Polytope
from rtctl.certify.pwa import PWAMode, PWASystem
from rtctl.errors import ModelError

__all__ = [
    "CarOnHill",
    "CarParams",
    "HillSector",
    "THESIS_SECTORS",
    "discretisation_check",
    "slope_deg",
    "thesis_pwa_system",
    "zoh_pwa_system",
]


@dataclass(frozen=True)
class HillSector:
    """A road sector y_lo ≤ y ≤ y_hi (±inf for open ends) with slope ``alpha_deg``."""

    y_lo: float
    y_hi: float
    alpha_deg: float

    def __post_init__(self):
        if not (self.y_lo <= self.y_hi):
            raise ModelError(f"hill sector needs y_lo <= y_hi, got [{self.y_lo}, {self.y_hi}]")
        if not math.isfinite(self.alpha_deg) or abs(self.alpha_deg) >= 90:
            raise ModelError(f"hill sector slope alpha_deg must be finite and |alpha| < 90, got {self.alpha_deg}")


#: Eq. 5.17 in the thesis's order (sector 1 first).
THESIS_SECTORS: tuple[HillSector, ...] = (
    HillSector(-0.5, math.inf, 0.0),
    HillSector(-3.0, -0.5, 10.0),
    HillSector(-4.0, -3.0, 0.0),
    HillSector(-math.inf, -4.0, -5.0),
)


@dataclass(frozen=True)
class CarParams:
    """Section 5.5: mass, gravity, sampling time, sectors and the constraints."""

    m_kg: float = 1.0
    g_m_s2: float = 9.81
    Ts_s: float = 0.5
    sectors: tuple[HillSector, ...] = THESIS_SECTORS
    y_min_m: float = -7.0
    y_max_m: float = 1.0
    u_max_N: float = 3.0

    def __post_init__(self):
        for k in ("m_kg", "g_m_s2", "Ts_s", "u_max_N"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ModelError(f"car parameter {k} must be finite and > 0, got {v}")
        if not self.y_min_m < self.y_max_m:
            raise ModelError(f"car constraints need y_min_m < y_max_m, got {self.y_min_m}, {self.y_max_m}")
        if not self.sectors:
            raise ModelError("car needs at least one hill sector")
        object.__setattr__(self, "sectors", tuple(self.sectors))


def slope_deg(y: float, params: CarParams = CarParams()) -> float:
    """Slope α(y) in degrees: the first sector (thesis order) containing y."""
    for s in params.sectors:
        if s.y_lo <= y <= s.y_hi:
            return s.alpha_deg
    raise ModelError(f"position y = {y} m lies in no hill sector")


class CarOnHill(Plant):
    """The physical car (5.14): state [y m, ẏ m/s], RK4 at ``dt_s`` with the true slope α(y).

    Input ``car.u[N]`` (the force, held over the caller's period), output ``car.y[m]``.
    """

    inputs = ("car.u[N]",)
    outputs = ("car.y[m]",)

    def __init__(self, params: CarParams = CarParams(), *, y0_m: float = 0.0, v0_m_s: float = 0.0, dt_s: float = 1e-3):
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ModelError(f"car dt_s must be > 0, got {dt_s}")
        self.params = params
        self.dt_s = float(dt_s)
        self._x0 = np.array([float(y0_m), float(v0_m_s)])
        self.reset()

    def reset(self) -> None:
        self.x = self._x0.copy()

    def output(self) -> dict[str, float]:
        return {"car.y[m]": float(self.x[0])}

    def _rhs(self, x: np.ndarray, u: float) -> np.ndarray:
        p = self.params
        a = (u - p.m_kg * p.g_m_s2 * math.sin(math.radians(slope_deg(x[0], p)))) / p.m_kg
        return np.array([x[1], a])

    def _advance(self, inputs: Mapping[str, float]) -> None:
        u = float(inputs["car.u[N]"])
        h = self.dt_s
        x = self.x
        k1 = self._rhs(x, u)
        k2 = self._rhs(x + 0.5 * h * k1, u)
        k3 = self._rhs(x + 0.5 * h * k2, u)
        k4 = self._rhs(x + h * k3, u)
        self.x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _sector_regions(params: CarParams, n: int, m: int) -> list[Polytope]:
    """χ_i in the state-input space [y, y(t-1), u(t-1), u(t)] from the y(t) bounds (5.18)."""
    regs = []
    for s in params.sectors:
        rows, rhs = [], []
        if math.isfinite(s.y_hi):
            r = np.zeros(n + m)
            r[0] = 1.0
            rows.append(r)
            rhs.append(s.y_hi)
        if math.isfinite(s.y_lo):
            r = np.zeros(n + m)
            r[0] = -1.0
            rows.append(r)
            rhs.append(-s.y_lo)
        regs.append(Polytope(np.array(rows).reshape(-1, n + m), np.array(rhs)) if rows else Polytope.full_space(n + m))
    return regs


def _constraint_sets(params: CarParams) -> tuple[Polytope, Polytope]:
    p = params
    X = Polytope.box([p.y_min_m, p.y_min_m, -p.u_max_N], [p.y_max_m, p.y_max_m, p.u_max_N])
    U = Polytope.box([-p.u_max_N], [p.u_max_N])
    return X, U


def _pwa(params: CarParams, a_u0: float, a_u1: float, kind: str) -> PWASystem:
    p = params
    n, m = 3, 1
    regs = _sector_regions(p, n, m)
    modes = []
    for i, (s, chi) in enumerate(zip(p.sectors, regs)):
        A = np.array([[2.0, -1.0, a_u1], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        B = np.array([[a_u0], [0.0], [1.0]])
        f = np.array([-p.g_m_s2 * p.Ts_s**2 * math.sin(math.radians(s.alpha_deg)), 0.0, 0.0])
        modes.append(PWAMode(A=A, B=B, f=f, C=np.array([[1.0, 0.0, 0.0]]), g=np.zeros(1), region=chi,
                             name=f"sector {i + 1} (alpha = {s.alpha_deg:g} deg)"))
    X, U = _constraint_sets(p)
    return PWASystem(modes=tuple(modes), X=X, U=U, u_memory=np.array([[0.0, 0.0, 1.0]]),
                     state_names=("y(t)", "y(t-1)", "u(t-1)"), kind=kind)


def thesis_pwa_system(params: CarParams = CarParams()) -> PWASystem:
    """The PWA model (5.15)–(5.18) as printed: input gain Ts²/m on u(t−1), none on u(t)."""
    p = params
    return _pwa(p, 0.0, p.Ts_s**2 / p.m_kg, "thesis (5.15): Ts^2/m on u(t-1)")


def zoh_pwa_system(params: CarParams = CarParams()) -> PWASystem:
    """Exact ZOH discretisation of (5.14) per sector: Ts²/2m on u(t) and on u(t−1)."""
    p = params
    h = p.Ts_s**2 / (2.0 * p.m_kg)
    return _pwa(p, h, h, "ZOH of (5.14): Ts^2/(2m) on u(t) and u(t-1)")


def discretisation_check(params: CarParams = CarParams(), *, n_steps: int = 8, seed: int = 0) -> dict:
    """Compare (5.15) with the ZOH discretisation of (5.14) and with the physical plant.

    Returns the two y(t+1) rows, their largest entry-wise difference, the offsets, and the
    largest one-step prediction error of each PWA model against :class:`CarOnHill` on a
    random input sequence inside a single sector (where ZOH must be exact to integration
    accuracy) — plus the same over the whole hill (where neither can be exact: the slope
    changes inside a sample).
    """
    p = params
    th, zo = thesis_pwa_system(p), zoh_pwa_system(p)
    row_th = np.r_[th.modes[0].A[0], th.modes[0].B[0]]
    row_zo = np.r_[zo.modes[0].A[0], zo.modes[0].B[0]]
    rng = np.random.default_rng(seed)

    def one_step_errors(y0: float, v0: float, u_seq: np.ndarray) -> dict:
        plant = CarOnHill(p, y0_m=y0, v0_m_s=v0)
        ys, us = [plant.output()["car.y[m]"]], []
        for u in u_seq:
            us.append(float(u))
            ys.append(plant.step(p.Ts_s, {"car.u[N]": float(u)})["car.y[m]"])
        err = {"thesis": 0.0, "zoh": 0.0}
        for t in range(1, len(u_seq)):
            x = np.array([ys[t], ys[t - 1], us[t - 1]])
            for name, sys in (("thesis", th), ("zoh", zo)):
                x1 = sys.step(x, np.array([us[t]]))
                err[name] = max(err[name], abs(x1[0] - ys[t + 1]))
        return err

    flat = one_step_errors(0.0, 0.0, rng.uniform(-0.02, 0.02, n_steps))  # stays in sector 1
    hill = one_step_errors(-2.0, 0.0, rng.uniform(-p.u_max_N, p.u_max_N, n_steps))
    return {
        "thesis_row_y(t+1)": [float(v) for v in row_th],
        "zoh_row_y(t+1)": [float(v) for v in row_zo],
        "row_layout": ["y(t)", "y(t-1)", "u(t-1)", "u(t)"],
        "max_row_difference": float(np.max(np.abs(row_th - row_zo))),
        "offset_per_sin_alpha": {"thesis_printed": -2.45, "g_Ts2": -p.g_m_s2 * p.Ts_s**2},
        "one_step_error_flat_m": flat,
        "one_step_error_hill_m": hill,
    }
