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


class PGPESearch:
    """PGPE as ask/tell, one engagement at a time (the runtime's learning supervisor proposes
    one engagement per record; :func:`run_pgpe` drives the same object on the trial bench).

    ``ask()`` returns the next parameters to try: μ + ε, then (symmetric) μ − ε; ``tell(score)``
    records that engagement's score (``.log_reward``, ``.unsafe``); after the last sample of an
    update μ, σ and the baseline move. The draws from ``numpy.random.default_rng(seed)`` and
    the arithmetic are the batch loop's, in the same order: both paths agree bit for bit.
    """

    def __init__(self, cfg: PGPEConfig, seed: int, *, init: np.ndarray, log_floor: float,
                 sigma0: float | None = None):
        self.cfg = cfg
        self.log_floor = float(log_floor)
        self.rng = np.random.default_rng(seed)
        self.mu = to_unit(init).clip(0.0, 1.0)
        self.sigma = np.full(self.mu.size, float(sigma0 if sigma0 is not None else cfg.sigma0))
        self.result = PGPEResult()
        self.b = None
        self.m = -np.inf
        self.updates = 0
        self._eps = None
        self._told: list = []

    @property
    def done(self) -> bool:
        return self.updates >= int(self.cfg.updates)

    def ask(self) -> np.ndarray:
        if self._eps is None:
            self._eps = self.rng.normal(0.0, 1.0, self.mu.size) * self.sigma
        sign = -1.0 if self._told else 1.0  # symmetric: the pair's second sample is μ − ε
        return from_unit(self.mu + sign * self._eps)

    def tell(self, score) -> bool:
        """Record the score of the parameters ``ask()`` gave; True when it completed an update."""
        self._told.append(score)
        if self.cfg.symmetric and len(self._told) < 2:
            return False
        self._update(self._eps, self._told)
        self._eps, self._told = None, []
        return True

    def _update(self, eps: np.ndarray, told: list) -> None:
        cfg, res = self.cfg, self.result
        mu, sigma, b, m = self.mu, self.sigma, self.b, self.m
        if cfg.symmetric:
            sp, sm = told
            res.scores += [sp, sm]
            rp, rm = log_return(sp, self.log_floor), log_return(sm, self.log_floor)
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
            (s,) = told
            res.scores.append(s)
            r = log_return(s, self.log_floor)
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
        self.mu = mu.clip(0.0, 1.0)
        self.sigma = sigma.clip(cfg.sigma_min, cfg.sigma_max)
        self.b, self.m = b, m
        res.mu_per_update.append(from_unit(self.mu))
        res.sigma_per_update.append(self.sigma.copy())
        self.updates += 1


def run_pgpe(evaluate: Callable, cfg: PGPEConfig, seed: int, *, init: np.ndarray, log_floor: float,
             sigma0: float | None = None) -> PGPEResult:
    """``cfg.updates`` PGPE updates from μ = ``init`` (physical parameters)."""
    pg = PGPESearch(cfg, seed, init=init, log_floor=log_floor, sigma0=sigma0)
    while not pg.done:
        pg.tell(evaluate(pg.ask()))
    return pg.result
