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

``pairs_per_update`` is (B.6)'s N, the epochs one update averages (symmetric: N pairs, 2N
engagements): each pair's step is computed as above and μ, σ move by the mean of the N steps;
the baseline moves towards the mean return of the update. N = 1 (default) is the single-pair
update above, bit for bit. N > 1 cuts the step's noise by √N at the same expected step.

``alpha_decay_updates`` τ (default 40; 0: the constant gain above, bit for bit): the μ gain of
update k (k = 0, 1, …) is α_μ / (1 + k/τ), a Robbins–Monro schedule (Σ α_k = ∞, Σ α_k² < ∞),
the project's choice (the thesis and Sehnke et al. give a constant gain). The returns are noisy
(the plant's sensor noise enters the jerk), and with a constant gain μ's steps stay at the noise
level. Measured on the trial bench at nominal conditions: the constant gain met the shared
convergence criterion on 5 of seeds 0-9 in 80 updates, and on none of seeds 8-13; τ = 40 on
10 of 10 (seeds 0-9) in 120 (median 62 updates); τ = 20 on 14 of 14 (seeds 0-13) in 80. The
price: μ stops nearer its start. Final μ (median over seeds 0-9): ln (B.5) −79.8, jerk 105.9
1/s² (τ = 40, 120 updates) against −66.8, 89.7 1/s² (constant gain, 80 updates).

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
    pairs_per_update: int = 1  # (B.6)'s N: epochs (symmetric: pairs) averaged per update
    alpha_decay_updates: float = 40.0  # τ of α_μ/(1 + k/τ) [updates]; 0: constant α_μ

    def __post_init__(self):
        for k in ("alpha_mu", "alpha_sigma", "baseline_rate"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"PGPE learning gain {k} must be a finite number >= 0, got {v}", key=f"pgpe.{k}")
        if int(self.pairs_per_update) != self.pairs_per_update or self.pairs_per_update < 1:
            raise ConfigError(f"PGPE pairs_per_update must be an integer >= 1, got {self.pairs_per_update}",
                              key="pgpe.pairs_per_update")
        v = self.alpha_decay_updates
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
            raise ConfigError(f"PGPE alpha_decay_updates must be a finite number >= 0 (0: no decay), got {v}",
                              key="pgpe.alpha_decay_updates")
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
        self._eps: list = []  # the ε of this update's epochs (physical draws in unit scale)
        self._told: list = []

    @property
    def done(self) -> bool:
        return self.updates >= int(self.cfg.updates)

    @property
    def samples_per_epoch(self) -> int:
        return 2 if self.cfg.symmetric else 1

    def ask(self) -> np.ndarray:
        per = self.samples_per_epoch
        if len(self._told) % per == 0 and len(self._eps) == len(self._told) // per:
            self._eps.append(self.rng.normal(0.0, 1.0, self.mu.size) * self.sigma)
        sign = -1.0 if len(self._told) % per else 1.0  # symmetric: the pair's second sample is μ − ε
        return from_unit(self.mu + sign * self._eps[-1])

    def tell(self, score) -> bool:
        """Record the score of the parameters ``ask()`` gave; True when it completed an update."""
        self._told.append(score)
        if len(self._told) < self.samples_per_epoch * int(self.cfg.pairs_per_update):
            return False
        self._update(self._eps, self._told)
        self._eps, self._told = [], []
        return True

    def _update(self, eps_list: list, told: list) -> None:
        """One update from N epochs: the mean of the N per-epoch steps (B.6)."""
        cfg, res = self.cfg, self.result
        mu, sigma, b, m = self.mu, self.sigma, self.b, self.m
        per = self.samples_per_epoch
        alpha_mu = cfg.alpha_mu / (1.0 + self.updates / cfg.alpha_decay_updates) if cfg.alpha_decay_updates > 0 \
            else cfg.alpha_mu
        d_mu, d_sigma, r_means = np.zeros_like(mu), np.zeros_like(sigma), []
        for n, eps in enumerate(eps_list):
            epoch = told[per * n: per * (n + 1)]
            res.scores += epoch
            rs = [log_return(sc, self.log_floor) for sc in epoch]
            res.rewards += rs
            m = max(m, *rs)
            r_mean = 0.5 * (rs[0] + rs[1]) if per == 2 else rs[0]
            r_means.append(r_mean)
            if b is None:
                b = r_mean
            if cfg.symmetric:
                rp, rm = rs
                den = 2.0 * m - rp - rm
                if den > 0:
                    d_mu = d_mu + alpha_mu * eps * (rp - rm) / den
                if m - b > 0:
                    d_sigma = d_sigma + cfg.alpha_sigma * (r_mean - b) / (m - b) * (eps * eps - sigma * sigma) / sigma
            elif m - b > 0:
                w = float(np.clip((r_mean - b) / (m - b), -1.0, 1.0))  # a far-worse sample must not fling μ
                d_mu = d_mu + alpha_mu * w * eps  # σ² ∇_μ log p (natural-gradient scaling)
                d_sigma = d_sigma + cfg.alpha_sigma * w * (eps * eps - sigma * sigma) / sigma
        n_ep = len(eps_list)
        mu = mu + d_mu / n_ep if n_ep > 1 else mu + d_mu
        sigma = sigma + d_sigma / n_ep if n_ep > 1 else sigma + d_sigma
        r_update = float(np.mean(r_means)) if n_ep > 1 else r_means[0]
        b = b + cfg.baseline_rate * (r_update - b)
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
