"""Policy gradients with parameter-based exploration on the current profile (thesis B.3.2).

The policy is the open-loop profile of fig. B.4; its five parameters, scaled to [0, 1] by
their ranges, are drawn per epoch (one engagement) from N(μ, diag σ²), and the meta-
parameters (μ, σ) follow the Monte-Carlo gradient (B.6)

    ∇_α J ≈ (1/N) Σ_n ∇_α log p_α(a^n) (R^n − b),     b = running mean of the returns,

with ∇_μ log p = (a − μ)/σ², ∇_σ log p = ((a − μ)² − σ²)/σ³.

``symmetric = True`` (default): the symmetric-sampling variant of Sehnke et al. (2010), the
PGPE paper cited by the thesis [123]: per update, ε ~ N(0, σ²) and the pair μ ± ε (two
engagements); μ moves by α_μ ε (r⁺ − r⁻)/(2m − r⁺ − r⁻) and σ by
α_σ ((r⁺ + r⁻)/2 − b)/(m − b) · (ε² − σ²)/σ, m the best return seen (the paper's
normalisation, which makes the steps independent of the reward's scale). ``symmetric =
False``: plain (B.6) with N = 1 and the same normalisation by (m − b), the step weight
clipped to [−1, 1].

The return is ln r of (B.5) — a monotone transform, which the thesis allows ("the important
thing is just that this reward function monotonically decreases in the objective"): on this
plant the open-loop profiles start at |s̈| of 100-600 1/s², where r itself spans hundreds of
decades and the normalised steps vanish (measured: μ stalls within 40 updates). An unsafe
engagement returns ``log_floor`` (ln r at 1000 1/s² and 2.5 s: below every safe return that
occurs; it is discarded as a candidate, never better than a safe one).

Convergence (the shared criterion) is judged on μ after each update; trials are counted as
engagements (2 per symmetric update).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rtctl.apps.clutch.learn.current_profile import from_unit, to_unit
from rtctl.errors import ConfigError


@dataclass(frozen=True)
class PGPEConfig:
    updates: int = 60
    alpha_mu: float = 0.2
    alpha_sigma: float = 0.1
    sigma0: float = 0.15  # initial exploration, fraction of each range
    sigma_min: float = 0.01
    sigma_max: float = 0.5
    baseline_rate: float = 0.1  # b <- b + rate (r - b)
    symmetric: bool = True

    def __post_init__(self):
        for k in ("alpha_mu", "alpha_sigma", "baseline_rate"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"PGPE learning gain {k} must be a finite number >= 0, got {v}", key=f"pgpe.{k}")
        if int(self.updates) != self.updates or self.updates < 1:
            raise ConfigError(f"PGPE updates must be an integer >= 1, got {self.updates}", key="pgpe.updates")
        if not 0 < self.sigma_min <= self.sigma0 <= self.sigma_max:
            raise ConfigError(f"PGPE needs 0 < sigma_min <= sigma0 <= sigma_max, got {self.sigma_min}, {self.sigma0}, "
                              f"{self.sigma_max}", key="pgpe.sigma0")


@dataclass
class PGPEResult:
    mu_per_update: list = field(default_factory=list)  # parameters (physical) of μ after each update
    sigma_per_update: list = field(default_factory=list)
    scores: list = field(default_factory=list)  # every engagement, in order
    rewards: list = field(default_factory=list)  # per engagement (fig. B.12)

    @property
    def final_theta(self) -> np.ndarray:
        return self.mu_per_update[-1]


def log_return(score, log_floor: float) -> float:
    """ln (B.5) of a safe engagement (``score.log_reward``); ``log_floor`` for an unsafe one."""
    r = score.log_reward
    if score.unsafe or not np.isfinite(r):
        return float(log_floor)
    return max(float(r), float(log_floor))


def run_pgpe(evaluate: Callable, cfg: PGPEConfig, seed: int, *, init: np.ndarray, log_floor: float,
             sigma0: float | None = None) -> PGPEResult:
    """``cfg.updates`` PGPE updates from μ = ``init`` (physical parameters)."""
    rng = np.random.default_rng(seed)
    mu = to_unit(init).clip(0.0, 1.0)
    sigma = np.full(mu.size, float(sigma0 if sigma0 is not None else cfg.sigma0))
    res = PGPEResult()
    b = None
    m = -np.inf
    for _ in range(int(cfg.updates)):
        eps = rng.normal(0.0, 1.0, mu.size) * sigma
        if cfg.symmetric:
            sp, sm = evaluate(from_unit(mu + eps)), evaluate(from_unit(mu - eps))
            res.scores += [sp, sm]
            rp, rm = log_return(sp, log_floor), log_return(sm, log_floor)
            res.rewards += [rp, rm]
            r_mean = 0.5 * (rp + rm)
            m = max(m, rp, rm)
            if b is None:
                b = r_mean
            den = 2.0 * m - rp - rm
            if den > 0:
                mu = mu + cfg.alpha_mu * eps * (rp - rm) / den
            if m - b > 0:
                sigma = sigma + cfg.alpha_sigma * (r_mean - b) / (m - b) * (eps * eps - sigma * sigma) / sigma
        else:
            s = evaluate(from_unit(mu + eps))
            res.scores.append(s)
            r = log_return(s, log_floor)
            res.rewards.append(r)
            m = max(m, r)
            if b is None:
                b = r
            if m - b > 0:
                w = float(np.clip((r - b) / (m - b), -1.0, 1.0))  # a far-worse sample must not fling μ
                mu = mu + cfg.alpha_mu * w * eps  # σ² ∇_μ log p (natural-gradient scaling)
                sigma = sigma + cfg.alpha_sigma * w * (eps * eps - sigma * sigma) / sigma
            r_mean = r
        b = b + cfg.baseline_rate * (r_mean - b)
        mu = mu.clip(0.0, 1.0)
        sigma = sigma.clip(cfg.sigma_min, cfg.sigma_max)
        res.mu_per_update.append(from_unit(mu))
        res.sigma_per_update.append(sigma.copy())
    return res
