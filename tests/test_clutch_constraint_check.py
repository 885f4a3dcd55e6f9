"""(5.34)'s pressure count in :func:`constraint_check`: on the plant's noise-free line pressure where
the run recorded it, on the transducer reading with its 3-sigma band where it did not (a plant behind
CAN). Fed cases where the count must come out non-zero, and a sensor-noise dip that must not count."""

import dataclasses

import numpy as np
import pytest

from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.metrics import P_NOISE_BAND_BAR, constraint_check
from tests.test_clutch_control import run


@pytest.fixture(scope="module")
def one_engagement(tmp_path_factory):
    return run(tmp_path_factory.mktemp("p534"), "a", duration_s=2.5, n_engagements=1)


def _copy(data):
    groups = {k: dataclasses.replace(g, values={n: v.copy() for n, v in g.values.items()}) for k, g in data.signals.items()}
    return dataclasses.replace(data, signals=groups)


def _engagement_group(data):
    g = next(g for g in data.signals.values() if cs.rec("count") in g.values)
    eng = np.flatnonzero((g[cs.PHASE] == cs.PH_FILL) | (g[cs.PHASE] == cs.PH_SLIP))
    return g, eng


def test_the_in_process_run_records_the_true_line_pressure_and_counts_on_it(one_engagement):
    g, eng = _engagement_group(one_engagement)
    assert cs.P_LINE_TRUE in g.values and eng.size > 100
    c = constraint_check(one_engagement)
    assert c["p_5_34_basis"] == "plant truth" and c["p_5_34"] == 0
    # the reading is the truth plus noise: they differ by noise, not by a model offset
    dev = g[cs.P][eng] - g[cs.P_LINE_TRUE][eng]
    assert 0.005 < np.std(dev) < 0.05 and abs(np.mean(dev)) < 0.01
    assert c["p_true_max_bar"] == pytest.approx(np.max(g[cs.P_LINE_TRUE][eng]))


def test_a_noise_dip_of_the_reading_is_not_a_violation_but_is_reported(one_engagement):
    data = _copy(one_engagement)
    g, eng = _engagement_group(data)
    g.values[cs.P][eng[3]] = -(P_NOISE_BAND_BAR + 0.01)  # a reading 3.5 sigma below 0 bar
    c = constraint_check(data)
    assert c["p_5_34"] == 0 and c["violations"] == 0
    assert c["p_5_34_measured"] == 1 and c["p_5_34_strict"] >= 1


def test_a_true_pressure_above_14_bar_is_a_violation(one_engagement):
    data = _copy(one_engagement)
    g, eng = _engagement_group(data)
    g.values[cs.P_LINE_TRUE][eng[10:13]] = 14.05  # inside the reading's band, outside the bound
    c = constraint_check(data)
    assert c["p_5_34"] == 3 and c["violations"] == 3 and c["p_5_34_measured"] == 0


def test_without_the_truth_the_reading_with_its_band_counts(one_engagement):
    data = _copy(one_engagement)
    g, eng = _engagement_group(data)
    for grp in data.signals.values():
        grp.values.pop(cs.P_LINE_TRUE, None)
    g.values[cs.P][eng[5]] = 14.0 + P_NOISE_BAND_BAR + 0.02
    c = constraint_check(data)
    assert c["p_5_34_basis"] == "measurement, 3-sigma band"
    assert c["p_5_34"] == 1 == c["p_5_34_measured"] and c["violations"] == 1
