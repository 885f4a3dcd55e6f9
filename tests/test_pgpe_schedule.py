"""PGPE's two noise options (rtctl/apps/clutch/learn/pgpe.py): (B.6)'s N epochs per update
(``pairs_per_update``) and the Robbins–Monro gain α_μ/(1 + k/τ) (``alpha_decay_updates``).
Each is checked against an update computed here from the samples the search asked for, and
the decay against the shared convergence criterion on a noisy return."""

import math
from dataclasses import dataclass

import numpy as np
import pytest

from rtctl.apps.clutch import convergence
from rtctl.apps.clutch.learn.current_profile import HIGH, LOW, PROFILE_SPECS, as_dict, ranges, to_unit
from rtctl.apps.clutch.learn.pgpe import PGPEConfig, PGPESearch, run_pgpe
from rtctl.errors import ConfigError

INIT = np.array([s.initial for s in PROFILE_SPECS])
TARGET = LOW + np.array([0.3, 0.7, 0.2, 0.5, 0.9]) * (HIGH - LOW)


@dataclass
class _S:
    log_reward: float
    unsafe: bool = False


def _drive(cfg, seed, returns):
    """Run a search on a fixed sequence of returns (independent of the parameters asked)."""
    pg = PGPESearch(cfg, seed, init=INIT, log_floor=-1e3)
    asked, mus = [], [pg.mu.copy()]
    for r in returns:
        asked.append(to_unit(pg.ask()))
        if pg.tell(_S(float(r))):
            mus.append(pg.mu.copy())
    return pg, asked, mus


def test_decayed_gain_scales_every_mu_step_by_one_over_one_plus_k_over_tau():
    returns = np.random.default_rng(3).normal(-50.0, 5.0, 2 * 30)
    base = dict(alpha_mu=0.02, alpha_sigma=0.05, updates=30, alpha_decay_updates=0.0)  # small: μ stays inside [0, 1] (no clipping)
    _, _, mu_c = _drive(PGPEConfig(**base), 7, returns)
    _, _, mu_d = _drive(PGPEConfig(**{**base, "alpha_decay_updates": 4.0}), 7, returns)
    for k in range(30):
        step_c, step_d = mu_c[k + 1] - mu_c[k], mu_d[k + 1] - mu_d[k]
        assert np.abs(step_c).max() > 0
        np.testing.assert_allclose(step_d, step_c / (1.0 + k / 4.0), rtol=1e-9, atol=1e-15)


def test_pairs_per_update_moves_mu_and_sigma_by_the_mean_of_the_pairs_steps():
    cfg = PGPEConfig(alpha_mu=0.1, alpha_sigma=0.1, pairs_per_update=3, updates=1, sigma0=0.02, alpha_decay_updates=0.0)  # μ ± ε inside the ranges
    returns = np.array([-40.0, -55.0, -61.0, -48.0, -50.0, -50.5])
    pg, asked, mus = _drive(cfg, 11, returns)
    mu0, sigma0 = mus[0], np.full(5, cfg.sigma0)
    eps = [asked[2 * n] - mu0 for n in range(3)]
    for n in range(3):  # symmetric: the pair's second sample is μ − ε
        np.testing.assert_allclose(asked[2 * n + 1], mu0 - eps[n], atol=1e-12)
    # (B.6) with the symmetric normalisation, pair by pair; m and b as the search keeps them
    m, b, d_mu, d_sigma = -np.inf, None, 0.0, 0.0
    for n in range(3):
        rp, rm = returns[2 * n], returns[2 * n + 1]
        m = max(m, rp, rm)
        b = 0.5 * (rp + rm) if b is None else b
        d_mu = d_mu + 0.1 * eps[n] * (rp - rm) / (2 * m - rp - rm)
        if m - b > 0:
            d_sigma = d_sigma + 0.1 * (0.5 * (rp + rm) - b) / (m - b) * (eps[n] ** 2 - sigma0 ** 2) / sigma0
    np.testing.assert_allclose(mus[1], np.clip(mu0 + d_mu / 3, 0, 1), atol=1e-12)
    np.testing.assert_allclose(pg.sigma, np.clip(sigma0 + d_sigma / 3, cfg.sigma_min, cfg.sigma_max), atol=1e-12)
    assert len(pg.result.scores) == 6 and pg.updates == 1


def _noisy_quadratic(seed, noise):
    rng = np.random.default_rng(seed)

    def f(theta):
        x = (np.asarray(theta) - TARGET) / (HIGH - LOW)
        return _S(-50.0 * float(x @ x) + float(rng.normal(0.0, noise)))
    return f


def _updates_to_converge(tau, seed, noise=5.0):
    res = run_pgpe(_noisy_quadratic(seed, noise), PGPEConfig(updates=150, alpha_decay_updates=tau), 5,
                   init=INIT, log_floor=-100.0)
    k = convergence.engagements_to_converge([as_dict(t) for t in res.mu_per_update], ranges())
    return k, _loss(res.final_theta)


def _loss(theta):
    """The noise-free quadratic's loss (its return is −loss)."""
    x = (np.asarray(theta) - TARGET) / (HIGH - LOW)
    return 50.0 * float(x @ x)


def test_on_a_noisy_return_the_decayed_gain_meets_the_shared_criterion_sooner():
    """A return with noise (σ = 5 on a quadratic of depth 50): with α_μ/(1 + k/τ) μ's steps fall
    below the 2 %-of-range criterion on every seed, sooner than with a constant α_μ, and μ still
    approaches the optimum (its noise-free loss falls below half the start's; the price of the shrinking step is a
    less exact optimum than the constant gain reaches, as on the clutch)."""
    loss0 = _loss(INIT)
    k_const, k_decay = [], []
    for seed in (1, 2, 3):
        kc, _ = _updates_to_converge(0.0, seed)
        kd, loss_d = _updates_to_converge(20.0, seed)
        assert kd is not None and loss_d < 0.5 * loss0
        k_const.append(150 if kc is None else kc)
        k_decay.append(kd)
    assert np.median(k_decay) < np.median(k_const)


@pytest.mark.parametrize("key,value", [("pairs_per_update", 0), ("pairs_per_update", 1.5),
                                       ("alpha_decay_updates", -1.0), ("alpha_decay_updates", math.nan)])
def test_bad_noise_options_are_refused_with_their_key(key, value):
    with pytest.raises(ConfigError) as e:
        PGPEConfig(**{key: value})
    assert e.value.key == f"pgpe.{key}"
