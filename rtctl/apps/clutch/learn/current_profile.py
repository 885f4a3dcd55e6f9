"""The parameterised valve current of fig. B.4 (thesis B.3.1), optimised by GA and PGPE.

Five tunable parameters, in this order (names with units, physical ranges in ``PROFILE_SPECS``):

1. ``d1[s]``: width of the fill pulse at the maximum current (moves the piston quickly);
2. ``h1[A]``: current at the start of the first slope (after the fixed deceleration step);
3. ``d2[s]``: duration of the first slope, from ``h1`` to ``h2``;
4. ``h2[A]``: current at the end of the first slope = start of the second;
5. ``h3[A]``: current at the end of the second slope (fixed duration ``T_SLOPE2_S``).

The pulse ("a step signal with maximum height") is ``I_PULSE_A`` = 0.25 A: the highest
current whose line pressure stays inside (5.34)'s 14 bar (static 12.6 bar ≈ the 12 bar of
(5.22); 0.8 A drives the line to the 18 bar supply, measured 14.75 bar: a (5.34) violation).
Fixed parts (the thesis's "fixed height and width" deceleration step and the final ramp of
"fixed slope and end height", then constant): after ``d1`` the current drops to
``I_DECEL_A`` for ``T_DECEL_S``; after the second slope it ramps at ``RAMP_A_PER_S`` to
``I_END_A`` and stays there. ``I_END_A`` = 0.25 A, the top of (5.36), so a profile whose
slopes stay inside (5.36) never leaves it in the slip phase.

Every sample is clipped to the actuator limits of (5.34), 0 .. 0.8 A, whatever the parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.apps.clutch.learning import ParamSpec
from rtctl.errors import ModelError

I_MAX_A = 0.8  # (5.34): the current amplifier's range 0 .. 0.8 A (the clip)
I_PULSE_A = 0.25  # the fill pulse: line pressure 12.6 bar static, inside (5.34)
I_MIN_A = 0.0
I_DECEL_A = 0.10  # fixed deceleration step: below the valve threshold, the chamber stops filling
T_DECEL_S = 0.02
T_SLOPE2_S = 0.30
RAMP_A_PER_S = 0.10
I_END_A = 0.25

PROFILE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("d1[s]", 0.02, 0.25, 0.15),
    ParamSpec("h1[A]", 0.10, 0.25, 0.20),
    ParamSpec("d2[s]", 0.02, 0.50, 0.20),
    ParamSpec("h2[A]", 0.10, 0.25, 0.20),
    ParamSpec("h3[A]", 0.10, 0.25, 0.22),
)
NAMES = tuple(s.name for s in PROFILE_SPECS)
LOW = np.array([s.low for s in PROFILE_SPECS])
HIGH = np.array([s.high for s in PROFILE_SPECS])


def ranges() -> dict[str, tuple[float, float]]:
    return {s.name: (s.low, s.high) for s in PROFILE_SPECS}


def to_unit(theta: np.ndarray) -> np.ndarray:
    """Parameters -> [0, 1]^5 (each by its physical range)."""
    return (np.asarray(theta, float) - LOW) / (HIGH - LOW)


def from_unit(x: np.ndarray) -> np.ndarray:
    """[0, 1]^5 -> parameters, clipped to the physical ranges."""
    return LOW + np.clip(np.asarray(x, float), 0.0, 1.0) * (HIGH - LOW)


def as_dict(theta) -> dict[str, float]:
    return {n: float(v) for n, v in zip(NAMES, theta)}


@dataclass(frozen=True)
class CurrentProfile:
    """Fig. B.4's current signal for one parameter vector (d1, h1, d2, h2, h3)."""

    d1_s: float
    h1_A: float
    d2_s: float
    h2_A: float
    h3_A: float

    @classmethod
    def from_vector(cls, theta) -> "CurrentProfile":
        th = np.asarray(theta, float)
        if th.shape != (5,) or not np.all(np.isfinite(th)):
            raise ModelError(f"current profile needs 5 finite parameters (d1, h1, d2, h2, h3), got {theta!r}")
        return cls(*map(float, th))

    def current_A(self, t_s: np.ndarray) -> np.ndarray:
        """i(t) [A] at times t [s] from the engagement command, clipped to (5.34)."""
        t = np.asarray(t_s, float)
        d1 = max(self.d1_s, 0.0)
        t1 = d1 + T_DECEL_S
        t2 = t1 + max(self.d2_s, 1e-9)
        t3 = t2 + T_SLOPE2_S
        i = np.where(t < d1, I_PULSE_A, I_DECEL_A)
        s1 = (t >= t1) & (t < t2)
        i = np.where(s1, self.h1_A + (self.h2_A - self.h1_A) * (t - t1) / (t2 - t1), i)
        s2 = (t >= t2) & (t < t3)
        i = np.where(s2, self.h2_A + (self.h3_A - self.h2_A) * (t - t2) / T_SLOPE2_S, i)
        tail = t >= t3
        ramp = self.h3_A + np.sign(I_END_A - self.h3_A) * RAMP_A_PER_S * (t - t3)
        ramp = np.minimum(ramp, I_END_A) if self.h3_A <= I_END_A else np.maximum(ramp, I_END_A)
        i = np.where(tail, ramp, i)
        i = np.where(t < 0.0, 0.0, i)
        return np.clip(i, I_MIN_A, I_MAX_A)
