"""Reference profiles of the two-level wet-clutch controller (thesis section 5.7.2).

* :func:`pressure_reference` — the fill-phase pressure reference (5.22), parameterised by the
  duration of the high-pressure pulse p_wid and the end pressure p_low;
* :class:`BangBangSlip` — the slip reference (5.25)–(5.32): from s(0) = s_init, ṡ(0) = ṡ_init
  to s(ΔT) = ṡ(ΔT) = 0 with a bang-bang second derivative ("jerk", the thesis's comfort
  measure) of the smallest constant magnitude, switching once at T1.

Reading of (5.22). The printed third branch, 2.5 + (p_low − 2)(½ − ½cos(·)), ends at
p_low + 0.5 bar, while the text calls p_low "the end-pressure to which the pressure is
maintained at the end of the pressure control phase" and the first two branches meet at
12 − 9.5 = 2.5 bar (the text says the dip is "2 bar"). Here the profile is continuous and
ends at p_low: the rise is 2.5 + (p_low − 2.5)(½ − ½cos(·)), and p_ref = p_low after
p_wid + 0.1 s. ``P_DIP_BAR`` is the 2.5 bar of the formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.errors import ModelError

P_HIGH_BAR = 12.0  # the high-pressure pulse (5.22)
P_DIP_BAR = 2.5  # 12 - 9.5: bottom of the cosine dip (5.22)
T_DIP_S = 0.05  # duration of the dip and of the rise, 50 ms each (5.22)
T_SWITCH_AFTER_PWID_S = 0.10  # t_switch = p_wid + 100 ms (fig. 5.8)


def pressure_reference(t_s: float, p_wid_s: float, p_low_bar: float) -> float:
    """p_ref(t) of (5.22), t measured from the start of the engagement (0 before it)."""
    if t_s < 0.0:
        return 0.0
    if t_s <= p_wid_s:
        return P_HIGH_BAR
    tau = t_s - p_wid_s
    if tau <= T_DIP_S:
        return P_HIGH_BAR - (P_HIGH_BAR - P_DIP_BAR) * (0.5 - 0.5 * math.cos(tau / T_DIP_S * math.pi))
    if tau <= 2.0 * T_DIP_S:
        return P_DIP_BAR + (p_low_bar - P_DIP_BAR) * (0.5 - 0.5 * math.cos((tau - T_DIP_S) / T_DIP_S * math.pi))
    return p_low_bar


def t_switch(p_wid_s: float) -> float:
    """Start of slip control: p_wid + 100 ms (fig. 5.8)."""
    return p_wid_s + T_SWITCH_AFTER_PWID_S


def t_drag_ideal(p_wid_s: float) -> float:
    """Drag should reach its threshold at the end of the dip (section 5.7.2.1)."""
    return p_wid_s + T_DIP_S


def t_contact_ideal(p_wid_s: float) -> float:
    """Contact should happen 50 ms after the dip, i.e. at t_switch (section 5.7.2.1)."""
    return p_wid_s + 2.0 * T_DIP_S


@dataclass(frozen=True)
class BangBangSlip:
    """The minimum-|jerk| slip reference of (5.25)–(5.32).

    s̈ = −J on [0, T1], +J on (T1, ΔT], with J = ṡ_init / (2 T1 − ΔT) (5.32) and T1 a root of
    (5.30) in [0, ΔT] (5.31). When both roots qualify the one with the smaller |J| is taken
    (it is the minimum-|jerk| profile); ṡ_init = 0 makes (5.30) linear: T1 = ΔT/2 and, from
    (5.29), J = 4 s_init / ΔT². Times are measured from the start of the slip phase; after ΔT
    the reference stays at 0.
    """

    s_init: float
    s_dot_init: float
    dT_s: float = 1.0

    def __post_init__(self):
        for k in ("s_init", "s_dot_init", "dT_s"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ModelError(f"bang-bang slip reference: {k} must be finite, got {v!r}")
        if not self.dT_s > 0:
            raise ModelError(f"bang-bang slip reference: dT_s must be > 0, got {self.dT_s}")
        T1, J = self._solve()
        object.__setattr__(self, "T1", T1)
        object.__setattr__(self, "J", J)
        s1 = self.s_init + self.s_dot_init * T1 - J * T1 * T1 / 2.0
        v1 = self.s_dot_init - J * T1
        object.__setattr__(self, "_s1", s1)
        object.__setattr__(self, "_v1", v1)

    def _solve(self) -> tuple[float, float]:
        s0, v0, dT = float(self.s_init), float(self.s_dot_init), float(self.dT_s)
        scale = max(abs(s0), abs(v0) * dT, 1e-300)
        if abs(v0) * dT <= 1e-12 * scale:  # (5.30) degenerates to 4 s0 T1 = 2 s0 dT
            return dT / 2.0, 4.0 * s0 / (dT * dT)
        # (5.30): 2 v0 T1^2 + 4 s0 T1 - (2 s0 dT + v0 dT^2) = 0
        roots = np.roots([2.0 * v0, 4.0 * s0, -(2.0 * s0 * dT + v0 * dT * dT)])
        best = None
        for r in roots:
            if abs(r.imag) > 1e-12 * dT:
                continue
            T1 = float(r.real)
            if T1 < -1e-12 * dT or T1 > dT * (1.0 + 1e-12):
                continue
            T1 = min(max(T1, 0.0), dT)
            den = 2.0 * T1 - dT
            if abs(den) <= 1e-12 * dT:
                continue
            J = v0 / den
            if best is None or abs(J) < abs(best[1]):
                best = (T1, J)
        if best is None:  # not reached: the discriminant 8(v0 dT + s0)^2 + 8 s0^2 >= 0 and one root lies in [0, dT]
            raise ModelError(f"no switching time in [0, {dT}] for s_init = {s0}, s_dot_init = {v0}")
        return best

    @property
    def max_abs_jerk(self) -> float:
        """‖s̈_ref‖∞ = |J| (1/s²)."""
        return abs(self.J)

    def evaluate(self, t_s: float) -> tuple[float, float, float]:
        """(s, ṡ, s̈) at t (5.27)–(5.28); (0, 0, 0) after ΔT, (s_init, ṡ_init, 0) before 0."""
        if t_s < 0.0:
            return float(self.s_init), float(self.s_dot_init), 0.0
        if t_s >= self.dT_s:
            return 0.0, 0.0, 0.0
        J = self.J
        if t_s <= self.T1:
            return (self.s_init + self.s_dot_init * t_s - J * t_s * t_s / 2.0, self.s_dot_init - J * t_s, -J)
        d = t_s - self.T1
        return self._s1 + self._v1 * d + J * d * d / 2.0, self._v1 + J * d, J

    def slip(self, t_s: np.ndarray) -> np.ndarray:
        """s_ref at an array of times (vectorised (5.28))."""
        t = np.asarray(t_s, dtype=float)
        J = self.J
        d = t - self.T1
        a = self.s_init + self.s_dot_init * t - J * t * t / 2.0
        b = self._s1 + self._v1 * d + J * d * d / 2.0
        out = np.where(t <= self.T1, a, b)
        out = np.where(t < 0.0, self.s_init, out)
        return np.where(t >= self.dT_s, 0.0, out)
