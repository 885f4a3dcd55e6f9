"""GA, PGPE, the reward (B.5) and the trial bench: determinism per seed, search that works
on a known optimum, unsafe candidates scored and discarded, bad input refused."""

import math
from dataclasses import dataclass

import numpy as np
import pytest

from rtctl.apps.clutch.learn.bench import Conditions, run_trial
from rtctl.apps.clutch.learn.current_profile import HIGH, LOW, PROFILE_SPECS, CurrentProfile, I_MAX_A
from rtctl.apps.clutch.learn.evaluate import ProfileEvaluator
from rtctl.apps.clutch.learn.ga import GAConfig, run_ga
from rtctl.apps.clutch.learn.pgpe import PGPEConfig, run_pgpe
from rtctl.apps.clutch.learn.reward import RewardConfig
from rtctl.errors import ConfigError

TARGET = LOW + np.array([0.3, 0.7, 0.2, 0.5, 0.9]) * (HIGH - LOW)


@dataclass
class _S:
    fitness: float
    log_reward: float
    reward: float
    unsafe: bool = False


def _quadratic(theta):
    x = (np.asarray(theta) - TARGET) / (HIGH - LOW)
    lr = -50.0 * float(x @ x)
    return _S(math.exp(lr), lr, math.exp(lr))


def test_ga_finds_a_known_optimum_and_is_deterministic_per_seed():
    cfg = GAConfig(population=20, generations=25)
    a, b, c = run_ga(_quadratic, cfg, 1), run_ga(_quadratic, cfg, 1), run_ga(_quadratic, cfg, 2)
    assert np.array_equal(a.best_theta, b.best_theta)
    assert not np.array_equal(a.best_theta, c.best_theta)
    assert np.max(np.abs((a.best_theta - TARGET) / (HIGH - LOW))) < 0.08
    # elitism: the best-so-far never gets worse
    best = [_quadratic(t).fitness for t in a.best_per_generation]
    assert all(y >= x for x, y in zip(best, best[1:]))


@pytest.mark.parametrize("symmetric", [True, False])
def test_pgpe_climbs_to_a_known_optimum_and_is_deterministic(symmetric):
    cfg = PGPEConfig(updates=300, symmetric=symmetric)
    init = np.array([s.initial for s in PROFILE_SPECS])
    a = run_pgpe(_quadratic, cfg, 5, init=init, log_floor=-100.0)
    b = run_pgpe(_quadratic, cfg, 5, init=init, log_floor=-100.0)
    assert np.array_equal(a.final_theta, b.final_theta)
    err0 = np.max(np.abs((init - TARGET) / (HIGH - LOW)))
    err = np.max(np.abs((a.final_theta - TARGET) / (HIGH - LOW)))
    assert err < 0.35 * err0


def test_bad_search_settings_are_refused_with_their_key():
    with pytest.raises(ConfigError) as e:
        GAConfig(population=1)
    assert e.value.key == "ga.population"
    with pytest.raises(ConfigError) as e:
        PGPEConfig(alpha_mu=-0.1)
    assert e.value.key == "pgpe.alpha_mu"
    with pytest.raises(ConfigError, match="nan") as e:
        RewardConfig(gamma=-0.8)
    assert e.value.key == "reward.gamma"


def test_reward_is_b5_and_decreases_in_jerk_and_time():
    r = RewardConfig()
    # (B.5) with the jerk in rpm/s² = 800 x 1/s²: 0.8^1 e^(5 - 3.2)
    assert r.reward(4.0, 1.0) == pytest.approx(0.8 * math.exp(5 - 3.2))
    assert r.reward(5.0, 1.0) < r.reward(4.0, 1.0) and r.reward(4.0, 1.5) < r.reward(4.0, 1.0)
    assert r.log_reward(400.0, 1.0) == pytest.approx(math.log(0.8) + 5 - 320)
    assert math.isnan(r.reward(math.nan, 1.0))


def test_profile_is_clipped_to_5_34():
    t = np.arange(0, 2.0, 1e-3)
    i = CurrentProfile(0.1, 5.0, 0.1, -3.0, 0.2).current_A(t)
    assert i.min() >= 0.0 and i.max() <= I_MAX_A


def test_unsafe_candidate_is_scored_recorded_and_never_crashes():
    ev = ProfileEvaluator(Conditions(), RewardConfig(), pretest=True)
    # contact during a 0.10 A slope: (5.36) violated in the slip phase
    s = ev(np.array([0.20, 0.10, 0.50, 0.10, 0.10]))
    assert s.unsafe and s.fitness == 0.0 and ev.unsafe == 1
    # a NaN proposal is scored, not raised
    s2 = ev(np.array([np.nan, 0.2, 0.2, 0.2, 0.2]))
    assert np.all(np.isfinite(s2.theta))
    # a current that never locks the clutch: diverged (no lock-up within the window)
    tr = run_trial(np.zeros(100), Conditions(), t_max_s=0.5)
    assert tr.diverged and tr.unsafe


def test_trial_is_bit_for_bit_repeatable_and_seed_dependent():
    prof = CurrentProfile(0.05, 0.16, 0.3, 0.17, 0.2).current_A
    a, b = run_trial(prof, Conditions(noise_seed=3)), run_trial(prof, Conditions(noise_seed=3))
    c = run_trial(prof, Conditions(noise_seed=4))
    assert np.array_equal(a.slip, b.slip) and a.max_abs_jerk == b.max_abs_jerk
    assert not np.array_equal(a.slip, c.slip)
