"""Genetic algorithm on the five-parameter current profile (thesis B.3.1, fig. B.3).

Real-coded simple GA, deterministic per seed (``numpy.random.default_rng(seed)``):

* initial population: ``population`` chromosomes drawn uniformly inside the parameter ranges
  ("an initial set of random solutions satisfying the boundary constraints");
* fitness: (B.5) of each chromosome's engagement (:class:`ProfileEvaluator`; unsafe → 0);
* next generation: i) reproduction — the ``elite`` fittest are copied unchanged; ii) selection
  of parents by tournament of ``tournament`` (the fitter one wins: fitter chromosomes have a
  higher probability of being selected, independent of the reward's scale, which spans
  hundreds of decades here), then crossover with probability ``crossover_rate`` (single
  point between genes, fig. B.3's operator on real genes); iii) mutation of each gene with
  probability ``mutation_rate`` by a Gaussian step of σ_g × its range, clipped to the range,
  σ_g = ``mutation_sigma`` · ``mutation_decay``^g (g the generation, floor ``mutation_sigma_min``):
  a mutation step that shrinks as the population closes in (non-uniform mutation, Michalewicz).
  Measured on the simulated clutch (seed 0, population 50): with a fixed σ = 0.1 and
  tournaments of 2 the best chromosome still moved by 3 % of h2's range per generation after
  15 generations; with decay 0.85 by 2.5 % of d2's after 27; with decay 0.7 and tournaments of
  3 (the defaults) it settled after 9 generations at a higher fitness at generation 24 (1.0e-5
  against 4.9e-6) and with half the unsafe trials (100 against 215 in 25 generations).

The GA's answer after each generation is its best-so-far chromosome; convergence (the shared
criterion) is judged on that per generation, and trials are generations × population.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rtctl.apps.clutch.learn.current_profile import HIGH, LOW
from rtctl.errors import ConfigError


@dataclass(frozen=True)
class GAConfig:
    population: int = 50
    generations: int = 20
    elite: int = 2
    tournament: int = 3
    crossover_rate: float = 0.8
    mutation_rate: float = 0.2
    mutation_sigma: float = 0.1  # fraction of each parameter's range, generation 0
    mutation_decay: float = 0.7  # σ_g = mutation_sigma · mutation_decay^g
    mutation_sigma_min: float = 0.005

    def __post_init__(self):
        if int(self.population) != self.population or self.population < 2:
            raise ConfigError(f"GA population must be an integer >= 2, got {self.population}", key="ga.population")
        if int(self.generations) != self.generations or self.generations < 1:
            raise ConfigError(f"GA generations must be an integer >= 1, got {self.generations}", key="ga.generations")
        if not 0 <= self.elite < self.population:
            raise ConfigError(f"GA elite must be in 0 .. population-1, got {self.elite}", key="ga.elite")
        if not 1 <= self.tournament <= self.population:
            raise ConfigError(f"GA tournament must be in 1 .. population, got {self.tournament}", key="ga.tournament")
        for k in ("crossover_rate", "mutation_rate"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise ConfigError(f"GA {k} must be in [0, 1], got {getattr(self, k)}", key=f"ga.{k}")
        if not self.mutation_sigma > 0:
            raise ConfigError(f"GA mutation_sigma must be > 0, got {self.mutation_sigma}", key="ga.mutation_sigma")
        if not 0 < self.mutation_decay <= 1:
            raise ConfigError(f"GA mutation_decay must be in (0, 1], got {self.mutation_decay}", key="ga.mutation_decay")
        if not 0 < self.mutation_sigma_min <= self.mutation_sigma:
            raise ConfigError(f"GA mutation_sigma_min must be in (0, mutation_sigma], got {self.mutation_sigma_min}",
                              key="ga.mutation_sigma_min")


@dataclass
class GAResult:
    best_theta: np.ndarray
    best_fitness: float
    best_per_generation: list = field(default_factory=list)  # best-so-far theta after each generation
    fitness_stats: list = field(default_factory=list)  # (min, median, max) per generation (fig. B.11)
    scores: list = field(default_factory=list)  # every trial, in order (ProfileScore)


class GASearch:
    """The GA as ask/tell, one chromosome at a time (the runtime's learning supervisor proposes
    one engagement per record; :func:`run_ga` drives the same object on the trial bench).

    ``ask()`` returns the next chromosome to try (the next untried member of the current
    population); ``tell(score)`` records its score (``.fitness``). When the whole population
    has been scored the generation is closed (best-so-far, fitness statistics) and the next
    one is bred — the same draws from ``numpy.random.default_rng(seed)``, in the same order,
    as the batch loop had, so both paths give the same search bit for bit.
    """

    def __init__(self, cfg: GAConfig, seed: int, *, init: np.ndarray | None = None, init_spread: float = 1.0):
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        n, d = int(cfg.population), LOW.size
        self.span = HIGH - LOW
        if init is None:
            pop = LOW + self.rng.random((n, d)) * self.span
        else:
            lo = np.maximum(LOW, np.asarray(init) - 0.5 * init_spread * self.span)
            hi = np.minimum(HIGH, np.asarray(init) + 0.5 * init_spread * self.span)
            pop = lo + self.rng.random((n, d)) * (hi - lo)
            pop[0] = np.clip(init, LOW, HIGH)
        self.pop = pop
        self.generation = 0
        self.result = GAResult(pop[0].copy(), -np.inf)
        self._gen_scores: list = []

    @property
    def done(self) -> bool:
        """All ``cfg.generations`` generations scored (``ask`` then keeps breeding on)."""
        return self.generation >= int(self.cfg.generations)

    def ask(self) -> np.ndarray:
        return self.pop[len(self._gen_scores)].copy()

    def tell(self, score) -> bool:
        """Record the score of the chromosome ``ask()`` gave; True when it closed a generation."""
        self._gen_scores.append(score)
        if len(self._gen_scores) < len(self.pop):
            return False
        self._close_generation()
        return True

    def _close_generation(self) -> None:
        cfg, rng, res, pop = self.cfg, self.rng, self.result, self.pop
        n, d = pop.shape
        span = self.span
        sigma = max(cfg.mutation_sigma * cfg.mutation_decay ** self.generation, cfg.mutation_sigma_min)
        scores, self._gen_scores = self._gen_scores, []
        res.scores.extend(scores)
        fit = np.array([s.fitness for s in scores])
        k = int(np.argmax(fit))
        if fit[k] > res.best_fitness:
            res.best_fitness, res.best_theta = float(fit[k]), pop[k].copy()
        res.best_per_generation.append(res.best_theta.copy())
        res.fitness_stats.append((float(fit.min()), float(np.median(fit)), float(fit.max())))
        order = np.argsort(-fit, kind="stable")
        nxt = [pop[i].copy() for i in order[: cfg.elite]]
        while len(nxt) < n:
            a, b = _tournament(rng, fit, cfg.tournament), _tournament(rng, fit, cfg.tournament)
            c1, c2 = pop[a].copy(), pop[b].copy()
            if rng.random() < cfg.crossover_rate:
                cut = int(rng.integers(1, d))
                c1[cut:], c2[cut:] = pop[b][cut:].copy(), pop[a][cut:].copy()
            for c in (c1, c2):
                m = rng.random(d) < cfg.mutation_rate
                c[m] += rng.normal(0.0, sigma, int(m.sum())) * span[m]
                np.clip(c, LOW, HIGH, out=c)
                if len(nxt) < n:
                    nxt.append(c)
        self.pop = np.array(nxt)
        self.generation += 1


def run_ga(evaluate: Callable, cfg: GAConfig, seed: int, *, init: np.ndarray | None = None,
           init_spread: float = 1.0) -> GAResult:
    """Evolve ``cfg.generations`` generations; ``evaluate(theta) -> score`` with ``.fitness``.

    ``init``/``init_spread``: draw the first population around ``init`` within ± spread/2 of each
    range (the thesis's hot start "narrows down the range of the parameter's value").
    """
    ga = GASearch(cfg, seed, init=init, init_spread=init_spread)
    while not ga.done:
        ga.tell(evaluate(ga.ask()))
    return ga.result


def _tournament(rng: np.random.Generator, fit: np.ndarray, size: int) -> int:
    idx = rng.choice(fit.size, size=size, replace=False)
    return int(idx[np.argmax(fit[idx])])
