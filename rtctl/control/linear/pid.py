"""Relay auto-tuning and a discrete PID (thesis section 4.4.2, eq. 4.15–4.16).

* :func:`relay_experiment` — relay feedback u = bias ± r around the set-point on any plant
  given as ``plant_step(u) -> y`` (one call advances one relay period); measures the critical
  period T_c (mean of the last full oscillation periods, from interpolated upward crossings of
  the set-point) and the critical amplitude A_c (half the peak-to-peak output over those
  periods), and K_c = 4 r/(π A_c).
* :func:`relay_pid_gains` — eq. 4.16: K_p = 0.6 K_c, T_d = 0.125 T_c, T_i = 4 T_d (a
  Ziegler–Nichols-like rule; T_i = 4 T_d puts the two PID zeros on top of each other).
* :class:`DiscretePID` — ideal PID, u(k) = K_p [e(k) + Ts/T_i Σ e + T_d/Ts (e(k) - e(k-1))]
  (backward Euler), i.e. C(q^-1) = R/S with S = 1 - q^-1 (:func:`pid_polynomials`).
* :func:`pid_closed_loop` — φ = A S + q^-d B R of the discrete loop with an IOModel, its roots
  and margins; :func:`continuous_pid_closed_loop` — the s-plane loop s T_i den + K_p num
  (T_i T_d s² + T_i s + 1) for a continuous plant num/den (the root locus of fig. 4.4(a)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rtctl.control.linear.frequency import Margins, stability_margins
from rtctl.control.models.iomodel import IOModel
from rtctl.control.models.polynomial import DELTA, add, mul, roots_in_z
from rtctl.errors import ModelError


@dataclass(frozen=True)
class RelayConfig:
    amplitude: float  # r
    period_s: float  # relay update period (one plant_step call)
    duration_s: float
    setpoint: float = 0.0
    bias: float = 0.0
    hysteresis: float = 0.0
    n_periods: int = 4  # oscillation periods averaged at the end

    def __post_init__(self):
        if not (self.amplitude > 0):
            raise ModelError(f"relay amplitude must be > 0, got {self.amplitude}")
        if not (self.period_s > 0) or not (self.duration_s > self.period_s):
            raise ModelError(f"relay period_s ({self.period_s}) and duration_s ({self.duration_s}) must be > 0, duration > period")
        if self.hysteresis < 0:
            raise ModelError(f"relay hysteresis must be >= 0, got {self.hysteresis}")
        if int(self.n_periods) != self.n_periods or self.n_periods < 1:
            raise ModelError(f"relay n_periods must be a positive integer, got {self.n_periods}")


@dataclass
class RelayResult:
    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    critical_period_s: float
    critical_amplitude: float
    critical_gain: float  # 4 r / (π A_c)
    n_crossings: int


def relay_experiment(plant_step: Callable[[float], float], y0: float, config: RelayConfig) -> RelayResult:
    """Run the relay test of section 4.4.2 and measure T_c, A_c, K_c."""
    c = config
    n = int(round(c.duration_s / c.period_s))
    t = np.arange(n) * c.period_s
    y = np.zeros(n)
    u = np.zeros(n)
    yk = float(y0)
    state = 1.0
    for k in range(n):
        y[k] = yk
        e = c.setpoint - yk
        if e > c.hysteresis:
            state = 1.0
        elif e < -c.hysteresis:
            state = -1.0
        u[k] = c.bias + state * c.amplitude
        yk = float(plant_step(u[k]))
    x = y - c.setpoint
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    tc = t[up] + (0 - x[up]) / (x[up + 1] - x[up]) * c.period_s  # interpolated crossing times
    if tc.size < c.n_periods + 2:
        raise ModelError(
            f"relay test: only {tc.size} upward crossings in {c.duration_s} s — no sustained oscillation "
            "(increase duration_s or amplitude)"
        )
    last = tc[-(c.n_periods + 1):]
    Tc = float(np.mean(np.diff(last)))
    sel = (t >= last[0]) & (t <= last[-1])
    Ac = float((np.max(y[sel]) - np.min(y[sel])) / 2.0)
    return RelayResult(t, y, u, Tc, Ac, 4.0 * c.amplitude / (math.pi * Ac), int(tc.size))


@dataclass(frozen=True)
class PIDGains:
    Kp: float
    Ti_s: float
    Td_s: float

    def __post_init__(self):
        if not (self.Ti_s > 0) or self.Td_s < 0 or not math.isfinite(self.Kp):
            raise ModelError(f"PID needs Ti_s > 0, Td_s >= 0 and a finite Kp, got {self}")


def relay_pid_gains(result: RelayResult, kp_factor: float = 0.6, td_factor: float = 0.125,
                    ti_over_td: float = 4.0) -> PIDGains:
    """Eq. 4.16: K_p = 0.6 K_c, T_d = 0.125 T_c, T_i = 4 T_d."""
    return gains_from_critical(result.critical_gain, result.critical_period_s, kp_factor, td_factor, ti_over_td)


def gains_from_critical(Kc: float, Tc: float, kp_factor: float = 0.6, td_factor: float = 0.125,
                        ti_over_td: float = 4.0) -> PIDGains:
    Td = td_factor * Tc
    return PIDGains(Kp=kp_factor * Kc, Ti_s=ti_over_td * Td, Td_s=Td)


def pid_polynomials(gains: PIDGains, Ts_s: float) -> tuple[np.ndarray, np.ndarray]:
    """C(q^-1) = R/S of :class:`DiscretePID` (S = 1 - q^-1)."""
    if not (Ts_s > 0):
        raise ModelError(f"Ts_s must be > 0, got {Ts_s}")
    g = gains
    a = g.Td_s / Ts_s
    R = g.Kp * np.array([1.0 + Ts_s / g.Ti_s + a, -1.0 - 2.0 * a, a])
    return R, DELTA.copy()


@dataclass(frozen=True)
class PIDConfig:
    gains: PIDGains
    Ts_s: float
    u_min: float | None = None  # optional actuator clipping (no anti-windup: the thesis's PID)
    u_max: float | None = None


class DiscretePID:
    """Ideal discrete PID on the error, positional form. ``step(y, w)`` is real-time safe."""

    def __init__(self, config: PIDConfig):
        if not (config.Ts_s > 0):
            raise ModelError(f"PID Ts_s must be > 0, got {config.Ts_s}")
        self.config = config
        self.reset()

    def reset(self) -> None:
        self._sum = 0.0
        self._e_prev = 0.0

    def step(self, y: float, w: float) -> float:
        g, Ts = self.config.gains, self.config.Ts_s
        e = w - y
        self._sum += e
        u = g.Kp * (e + Ts / g.Ti_s * self._sum + g.Td_s / Ts * (e - self._e_prev))
        self._e_prev = e
        c = self.config
        if c.u_max is not None:
            u = min(u, c.u_max)
        if c.u_min is not None:
            u = max(u, c.u_min)
        return float(u)


@dataclass(frozen=True)
class PIDLoop:
    phi: np.ndarray
    poles: np.ndarray
    stable: bool
    max_pole_modulus: float
    margins: Margins | None


def pid_closed_loop(model: IOModel, gains: PIDGains) -> PIDLoop:
    """Discrete loop u = R/S (w - y), y = q^-d B/A u: φ = A S + q^-d B R."""
    R, S = pid_polynomials(gains, model.Ts_s)
    phi = add(mul(model.A, S), mul(model.Bd, R))
    poles = roots_in_z(phi)
    try:
        margins = stability_margins(mul(model.Bd, R), mul(model.A, S), model.Ts_s)
    except ModelError:
        margins = None
    r = float(np.max(np.abs(poles)))
    return PIDLoop(phi, poles, r < 1.0, r, margins)


def continuous_pid_closed_loop(num, den, gains: PIDGains) -> tuple[np.ndarray, bool]:
    """Roots of s T_i den(s) + K_p num(s) (T_i T_d s² + T_i s + 1) (highest power first)."""
    g = gains
    num = np.asarray(num, dtype=float)
    den = np.asarray(den, dtype=float)
    char = np.polyadd(g.Ti_s * np.polymul(den, [1.0, 0.0]), g.Kp * np.polymul(num, [g.Ti_s * g.Td_s, g.Ti_s, 1.0]))
    roots = np.roots(char)
    return roots, bool(np.all(roots.real < 0))
