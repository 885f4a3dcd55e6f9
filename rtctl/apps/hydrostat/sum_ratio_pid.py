"""Decoupled PID pair of the hydrostat baseline (thesis section 6.3.4, eq. 6.28–6.31).

Neglecting leakage and compressibility the flow balance (6.28) gives
d(ω1 + ω2)/d(S1 + S2) < 0 (6.29), and the equal pressure across both motors gives
d(ω1/ω2)/d(S1/S2) > 0 (6.31). So two independent PIDs are designed: one on the error of the
*sum* of the motor speeds acting on the sum of the strokes, one on the error of the *ratio* of
the speeds acting on the ratio of the strokes. Their outputs are re-mapped to strokes through
exponentials, which roughly neutralise the hyperbolic stroke–speed relation (ω ∝ 1/S):

    S1 + S2 = Σ0 · exp(−v_Σ),     S1 / S2 = ρ0 · exp(v_ρ),

    S1 = (S1 + S2) ρ / (1 + ρ),   S2 = (S1 + S2) / (1 + ρ),   clipped to the stroke range.

Σ0, ρ0 are the strokes' sum and ratio at the initial operating point. Each PID is the ideal
positional discrete PID of :class:`rtctl.control.linear.pid.DiscretePID` (no anti-windup, as the
thesis's); its output v is dimensionless (the log of the stroke sum/ratio change).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.control.linear.pid import DiscretePID, PIDConfig, PIDGains
from rtctl.errors import ModelError


@dataclass(frozen=True)
class SumRatioPIDConfig:
    sum_gains: PIDGains  # on e_Σ = (w1 + w2) − (y1 + y2) [rpm] -> v_Σ [1]
    ratio_gains: PIDGains  # on e_ρ = w1/w2 − y1/y2 [1] -> v_ρ [1]
    Ts_s: float
    stroke_init_pct: tuple[float, float] = (40.0, 40.0)
    stroke_min_pct: float = 12.0
    stroke_max_pct: float = 100.0

    def __post_init__(self):
        if not self.stroke_min_pct < self.stroke_max_pct:
            raise ModelError(f"stroke range {self.stroke_min_pct}..{self.stroke_max_pct} % is empty")
        for s in self.stroke_init_pct:
            if not self.stroke_min_pct <= s <= self.stroke_max_pct:
                raise ModelError(f"initial stroke {s} % outside {self.stroke_min_pct}..{self.stroke_max_pct} %")


@dataclass
class SumRatioStep:
    strokes: tuple[float, float]
    v_sum: float
    v_ratio: float
    e_sum: float
    e_ratio: float
    clipped: bool


class SumRatioPID:
    """``step(y1, y2, w1, w2) -> SumRatioStep``. Real-time safe."""

    def __init__(self, config: SumRatioPIDConfig):
        self.cfg = config
        self.pid_sum = DiscretePID(PIDConfig(config.sum_gains, config.Ts_s))
        self.pid_ratio = DiscretePID(PIDConfig(config.ratio_gains, config.Ts_s))
        s1, s2 = config.stroke_init_pct
        self.sum0 = s1 + s2
        self.ratio0 = s1 / s2

    def reset(self) -> None:
        self.pid_sum.reset()
        self.pid_ratio.reset()

    def strokes(self, v_sum: float, v_ratio: float) -> tuple[tuple[float, float], bool]:
        """The exponential re-mapping, clipped to the stroke range."""
        c = self.cfg
        total = self.sum0 * math.exp(-max(min(v_sum, 50.0), -50.0))
        rho = self.ratio0 * math.exp(max(min(v_ratio, 50.0), -50.0))
        s1 = total * rho / (1.0 + rho)
        s2 = total / (1.0 + rho)
        c1 = min(max(s1, c.stroke_min_pct), c.stroke_max_pct)
        c2 = min(max(s2, c.stroke_min_pct), c.stroke_max_pct)
        return (c1, c2), (c1 != s1 or c2 != s2)

    def step(self, y1: float, y2: float, w1: float, w2: float) -> SumRatioStep:
        if abs(y2) < 1e-9 or abs(w2) < 1e-9:
            raise ModelError(f"speed ratio undefined (y2 = {y2}, w2 = {w2} rpm)")
        e_sum = (w1 + w2) - (y1 + y2)
        e_ratio = w1 / w2 - y1 / y2
        v_sum = self.pid_sum.step(-e_sum, 0.0)  # DiscretePID acts on (w − y); here the error is given
        v_ratio = self.pid_ratio.step(-e_ratio, 0.0)
        (s1, s2), clipped = self.strokes(v_sum, v_ratio)
        return SumRatioStep((s1, s2), v_sum, v_ratio, e_sum, e_ratio, clipped)
