"""The appendix-B trial bench judges (5.34)'s pressure bound by the rule every clutch metric uses
(:func:`rtctl.apps.clutch.metrics.pressure_5_34`): on the plant's true line pressure, with the
readings beyond the noise band reported beside it. Fed the two cases where the old reading-based
rule of the bench gave the wrong verdict, and checked against the runtime's constraint_check."""

import dataclasses

import numpy as np
import pytest

from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.learn.bench import Conditions, run_trial, score_trial
from rtctl.apps.clutch.learn.current_profile import CurrentProfile
from rtctl.apps.clutch.metrics import BASIS_READING, BASIS_TRUTH, P_NOISE_BAND_BAR, constraint_check, pressure_5_34
from tests.test_clutch_control import run


SAFE_PROFILE = np.array([0.03, 0.15, 0.30, 0.20, 0.20])  # d1 [s], h1 [A], d2 [s], h2 [A], h3 [A] (clutch_pgpe.toml)


@pytest.fixture(scope="module")
def trial():
    r = run_trial(CurrentProfile.from_vector(SAFE_PROFILE).current_A, Conditions(noise_seed=4))
    assert not r.unsafe  # the cases below change only the pressure samples of a safe trial
    return r


def _rescore(r, **changes):
    r2 = dataclasses.replace(r, **changes)
    lock = np.flatnonzero(r2.locked_true > 0.5)
    score_trial(r2, int(lock[0]) if lock.size else None)
    return r2


def test_the_bench_records_the_true_line_pressure_and_counts_on_it(trial):
    assert trial.p_true_bar is not None and trial.p_true_bar.shape == trial.p_bar.shape
    dev = trial.p_bar - trial.p_true_bar  # the reading is the truth plus sensor noise
    assert 0.005 < np.std(dev) < 0.05 and abs(np.mean(dev)) < 0.01
    assert trial.violations["p_5_34"] == pressure_5_34(trial.p_bar, trial.p_true_bar)["count"] == 0


def test_a_true_pressure_above_14_bar_inside_the_readings_band_makes_the_trial_unsafe(trial):
    pt, p = trial.p_true_bar.copy(), trial.p_bar.copy()
    pt[30:34] = 14.04
    p[30:34] = 14.04  # a reading inside the band: the old bench rule (reading > 14 + band) passed it
    r = _rescore(trial, p_true_bar=pt, p_bar=p)
    assert r.violations["p_5_34"] == 4 and r.unsafe
    assert r.worst_excess["p_above_14_bar"] == pytest.approx(0.04)
    assert r.p_readings_beyond_band == 0


def test_a_noisy_reading_beyond_the_band_over_a_true_pressure_inside_is_reported_not_judged(trial):
    p = trial.p_bar.copy()
    p[40] = 14.0 + P_NOISE_BAND_BAR + 0.02  # the old bench rule made this trial unsafe
    p[41] = -P_NOISE_BAND_BAR - 0.02  # and a dip below 0 bar (the old rule did not look below)
    r = _rescore(trial, p_bar=p)
    assert r.violations["p_5_34"] == 0 and not r.unsafe
    assert r.p_readings_beyond_band == 2


def test_without_the_truth_the_reading_with_its_band_is_judged(trial):
    p = trial.p_bar.copy()
    p[40] = 14.0 + P_NOISE_BAND_BAR + 0.02
    r = _rescore(trial, p_bar=p, p_true_bar=None)
    assert r.violations["p_5_34"] == 1 and r.unsafe
    assert pressure_5_34(p)["basis"] == BASIS_READING and pressure_5_34(p, p)["basis"] == BASIS_TRUTH


def test_the_bench_and_constraint_check_count_the_same_samples_the_same_way(tmp_path):
    """The runtime's check and the bench's rule on one run's engagement samples, with the truth
    pushed over 14 bar and the reading pushed beyond its band at different samples."""
    data = run(tmp_path, "a", duration_s=2.5, n_engagements=1)
    g = next(g for g in data.signals.values() if cs.rec("count") in g.values)
    eng = (g[cs.PHASE] == cs.PH_FILL) | (g[cs.PHASE] == cs.PH_SLIP)
    k = np.flatnonzero(eng)
    g.values[cs.P_LINE_TRUE][k[5:8]] = 14.03
    g.values[cs.P][k[50]] = -0.2
    c = constraint_check(data)
    rule = pressure_5_34(g[cs.P], g[cs.P_LINE_TRUE], eng)
    assert (c["p_5_34"], c["p_5_34_measured"], c["p_5_34_strict"]) == (rule["count"], rule["measured"], rule["strict"])
    assert rule["count"] == 3 and rule["measured"] >= 1
