"""The reward / fitness of the model-free methods (thesis eq. B.5), shared by GA and PGPE.

    r = γ^ent · exp(k1 (1 − jerk / k2)),   k1 = 5, k2 = 5000, γ = 0.8   (B.5: e^(5 − jerk/1000))

``ent`` is the engagement time [s]. Units: the thesis calls k2 = 5000 "a typical value for
the jerk during an engagement", while its table B.1 lists jerks of 2.9-3.9 and a bang-bang
slip from s = 1 to 0 in ΔT = 1 s has |s̈| = 4 1/s². Table B.1 thus appears to be in rtctl's
unit (1/s² of the normalised slip) and (B.5) in the slip *speed*'s unit, rpm/s²: jerk_B5 =
|s̈| · ω_in,ref = |s̈| · 800 rpm (k2 = 5000 rpm/s² ≈ 6.25 1/s²). ``jerk_scale`` holds that
factor. An unsafe trial keeps its score in the record but is discarded by the search
(:data:`UNSAFE_REWARD`, below every safe reward since r > 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.errors import ConfigError

UNSAFE_REWARD = 0.0
PROBE_JERK_PER_S2 = (0.0, 1.0, 4.0, 30.0, 300.0)
PROBE_ENT_S = (0.3, 1.0, 2.5)


@dataclass(frozen=True)
class RewardConfig:
    gamma: float = 0.8  # discount per second of engagement
    k1: float = 5.0  # steepness
    k2: float = 5000.0  # typical jerk, in the unit of jerk_scale
    jerk_scale: float = 800.0  # rpm per unit slip: 1/s² -> rpm/s² (ω_in,ref)

    def __post_init__(self):
        for key in ("gamma", "k1", "k2", "jerk_scale"):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"reward: {key} must be a finite number, got {v!r}", key=f"reward.{key}")
        if self.k2 == 0:
            raise ConfigError("reward: k2 must not be 0", key="reward.k2")
        # evaluate on a probe grid: a reward that is NaN (e.g. a negative γ to a fractional
        # power) or not positive anywhere there is refused before any trial runs
        for jerk in PROBE_JERK_PER_S2:
            for ent in PROBE_ENT_S:
                r = self._raw(jerk, ent)
                if not math.isfinite(r) and not (r == 0.0):
                    raise ConfigError(f"reward (B.5) evaluates to {r} at jerk {jerk} 1/s², engagement {ent} s "
                                      f"(gamma={self.gamma}, k1={self.k1}, k2={self.k2})", key="reward.gamma"
                                      if self.gamma < 0 else "reward")

    def _raw(self, jerk_per_s2: float, ent_s: float) -> float:
        try:
            g = float(self.gamma) ** float(ent_s)
        except (ValueError, ZeroDivisionError):
            return math.nan
        if isinstance(g, complex):
            return math.nan
        x = self.k1 * (1.0 - jerk_per_s2 * self.jerk_scale / self.k2)
        return g * math.exp(min(x, 700.0))

    def log_reward(self, jerk_per_s2: float, ent_s: float) -> float:
        """ln r of (B.5) computed directly (no underflow at high jerk): ent ln γ + k1 (1 − jerk/k2)."""
        if not (math.isfinite(jerk_per_s2) and math.isfinite(ent_s)) or self.gamma <= 0:
            return math.nan
        return ent_s * math.log(self.gamma) + self.k1 * (1.0 - jerk_per_s2 * self.jerk_scale / self.k2)

    def reward(self, jerk_per_s2: float, ent_s: float) -> float:
        """(B.5) for one engagement; NaN inputs (a diverged trial) give NaN: the caller marks
        such a trial unsafe and uses :data:`UNSAFE_REWARD`."""
        if not (math.isfinite(jerk_per_s2) and math.isfinite(ent_s)):
            return math.nan
        return self._raw(jerk_per_s2, ent_s)
