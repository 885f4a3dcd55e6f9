"""Learning laws (5.23), (5.24) and the slip initial-condition update, the learner interface,
the jerk estimators and the LET-delayed slip prediction model, against second computations."""

import math

import numpy as np
import pytest
from scipy import signal as sps

from rtctl.apps.clutch.reference import BangBangSlip
from rtctl.apps.clutch.engagement import JerkFilterConfig, SlipDifferentiator, jerk_offline
from rtctl.apps.clutch.learning import (
    FAULT_CONTACT_TIMEOUT,
    FAULT_SENSOR,
    EngagementRecord,
    Learner,
    ParamSpec,
    TwoLevelConfig,
    TwoLevelLearner,
)
from rtctl.apps.clutch.metrics import offline_jerk_filter
from rtctl.errors import ModelError

P0 = {"p_wid[s]": 0.10, "p_low[bar]": 5.0, "s_init[1]": 0.95, "s_dot_init[1/s]": -0.2}


def test_two_level_laws_are_5_23_5_24_and_the_ic_update():
    cfg = TwoLevelConfig(eta1=-0.3, eta2=-12.0, eta_slip=1.0)
    L = TwoLevelLearner(cfg)
    rec = EngagementRecord(0, P0, t_drag_s=0.13, t_contact_s=0.23, s_switch=0.97, s_dot_switch=-0.35)
    step = L.update(rec)
    # by hand: t_drag,ideal = p_wid + 50 ms, t_contact,ideal = p_wid + 100 ms (section 5.7.2.1)
    assert step.params["p_wid[s]"] == pytest.approx(0.10 - 0.3 * (0.15 - 0.13))
    assert step.params["p_low[bar]"] == pytest.approx(5.0 - 12.0 * (0.20 - 0.23))
    assert step.params["s_init[1]"] == pytest.approx(0.97) and step.params["s_dot_init[1/s]"] == pytest.approx(-0.35)
    assert step.clamped == []
    # drag too early -> p_wid shorter; contact too early -> p_low lower (eta < 0, thesis text) ...
    early = L.update(EngagementRecord(1, P0, t_drag_s=0.05, t_contact_s=0.17))
    assert early.params["p_wid[s]"] < P0["p_wid[s]"] and early.params["p_low[bar]"] < P0["p_low[bar]"]
    # no slip measurement: slip initial conditions kept
    assert early.params["s_init[1]"] == P0["s_init[1]"] and "kept" in early.note
    # ... but a contact before p_low enters (5.22) (p_wid + 50 ms) is p_wid's doing: p_low kept
    pulse = L.update(EngagementRecord(2, P0, t_drag_s=0.05, t_contact_s=0.08))
    assert pulse.params["p_low[bar]"] == P0["p_low[bar]"] and "p_low kept" in pulse.note
    ungated = TwoLevelLearner(TwoLevelConfig(eta1=-0.3, eta2=-12.0, p_low_gate=False))
    assert ungated.update(EngagementRecord(2, P0, t_drag_s=0.05, t_contact_s=0.08)).params["p_low[bar]"] == pytest.approx(
        5.0 - 12.0 * (0.20 - 0.08))


def test_a_late_drag_counts_at_most_the_limit_and_an_early_one_fully():
    L = TwoLevelLearner(TwoLevelConfig(eta1=-0.3, drag_error_limit_s=0.015))
    late = L.update(EngagementRecord(0, P0, t_drag_s=0.20, t_contact_s=0.21))  # 50 ms late
    assert late.params["p_wid[s]"] == pytest.approx(0.10 + 0.3 * 0.015) and "late drag" in late.note
    early = L.update(EngagementRecord(1, P0, t_drag_s=0.09, t_contact_s=0.21))  # 60 ms early: not limited
    assert early.params["p_wid[s]"] == pytest.approx(0.10 - 0.3 * 0.06)
    free = TwoLevelLearner(TwoLevelConfig(eta1=-0.3, drag_error_limit_s=0.0))
    assert free.update(EngagementRecord(0, P0, t_drag_s=0.20, t_contact_s=0.21)).params["p_wid[s]"] == pytest.approx(
        0.10 + 0.3 * 0.05)


def test_out_of_range_proposals_are_clamped_and_reported():
    L = TwoLevelLearner(TwoLevelConfig(eta2=-1000.0))
    step = L.update(EngagementRecord(0, P0, t_drag_s=0.15, t_contact_s=0.16, s_switch=0.2, s_dot_switch=-9.0))
    assert step.params["p_low[bar]"] == 3.0 and step.proposal["p_low[bar]"] < 3.0
    assert step.params["s_init[1]"] == 0.5 and step.params["s_dot_init[1/s]"] == -5.0
    assert set(step.clamped) == {"p_low[bar]", "s_init[1]", "s_dot_init[1/s]"} and L.clamp_count == 3


def test_missed_detections_are_censored_and_sensor_faults_keep_the_parameters():
    L = TwoLevelLearner(TwoLevelConfig(eta2=-10.0))
    # contact never detected within the time-out: censored at the end of observation (0.7 s)
    step = L.update(EngagementRecord(0, P0, t_drag_s=0.14, t_observed_s=0.7, faults=FAULT_CONTACT_TIMEOUT))
    assert step.params["p_low[bar]"] == pytest.approx(5.0 - 10.0 * (0.20 - 0.7))  # more pressure next time
    assert "censored" in step.note
    kept = L.update(EngagementRecord(1, P0, t_drag_s=0.01, t_contact_s=0.02, faults=FAULT_SENSOR))
    assert kept.params == P0 and "sensor fault" in kept.note


def test_learner_interface_checks_its_input():
    class Doubler(Learner):  # any law plugs in through _propose
        def _propose(self, record):
            return {"h1[A]": 2 * record.params["h1[A]"]}, ""

    d = Doubler((ParamSpec("h1[A]", 0.0, 0.8, 0.3),))
    assert d.update(EngagementRecord(0, {"h1[A]": 0.3})).params == {"h1[A]": 0.6}
    assert d.update(EngagementRecord(1, {"h1[A]": 0.6})).params == {"h1[A]": 0.8}
    with pytest.raises(ModelError, match="lacks finite parameter"):
        d.update(EngagementRecord(2, {"h1[A]": math.nan}))
    with pytest.raises(ModelError, match="outside"):
        ParamSpec("x[1]", 0.0, 1.0, 2.0)
    with pytest.raises(ModelError, match="negative"):
        TwoLevelConfig(eta1=0.1)


def test_causal_differentiator_is_the_butterworth_filter_and_finite_differences():
    cfg = JerkFilterConfig(10.0, 2, 1e-3)
    rng = np.random.default_rng(1)
    x = 0.8 + 0.01 * rng.standard_normal(400)
    d = SlipDifferentiator(cfg)
    d.reset(0.8)
    out = np.array([d.update(v) for v in x])
    y, _ = sps.sosfilt(cfg.sos(), x, zi=sps.sosfilt_zi(cfg.sos()) * 0.8)
    np.testing.assert_allclose(out[:, 0], y, atol=1e-12)
    np.testing.assert_allclose(out[1:, 1], np.diff(y) / 1e-3, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out[2:, 2], np.diff(y, 2) / 1e-6, rtol=1e-9, atol=1e-6)


def test_both_jerk_estimates_recover_the_bang_bang_jerk_from_noisy_encoder_slip():
    ref = BangBangSlip(0.99, -0.3, 1.0)
    t = np.arange(-0.3, 1.3, 1e-3)
    s = ref.slip(t)
    rng = np.random.default_rng(0)
    s_meas = np.round((s + 3e-4 * rng.standard_normal(t.size)) / 9.4e-4) * 9.4e-4  # encoder steps at 800 rpm
    on = JerkFilterConfig(10.0, 2, 1e-3)
    d = SlipDifferentiator(on)
    d.reset(s_meas[0])
    j_on = np.array([d.update(v)[2] for v in s_meas])
    _, _, j_off = jerk_offline(t, s_meas, offline_jerk_filter(1e-3, on))
    core = (t > 0.15) & (t < ref.T1 - 0.1)  # inside the first bang, away from the switches
    J = ref.max_abs_jerk
    assert abs(np.median(j_off[core]) + J) < 0.15 * J
    assert abs(np.median(j_on[core]) + J) < 0.15 * J
    # max |jerk| (away from the ds/dt step the synthetic profile has at t = 0): the zero-phase
    # estimate is close to |J|; the causal one carries about twice the encoder noise
    window = (t >= 0.1) & (t <= 1.1)
    m_on, m_off = np.max(np.abs(j_on[window])), np.max(np.abs(j_off[window]))
    assert 0.9 * J <= m_off <= 1.5 * J
    assert 0.9 * J <= m_on <= 2.5 * J


def test_let_delayed_slip_model_is_the_narx_with_the_input_one_sample_later():
    from pathlib import Path

    from rtctl.control.ident.poly_narx import PolyNARX
    from rtctl.apps.clutch.slip import slip_prediction_model

    narx = PolyNARX.from_json(Path(__file__).resolve().parent.parent / "specs" / "clutch_slip_model.json")
    model = slip_prediction_model(narx, let_delay=1)
    rng = np.random.default_rng(4)
    U = rng.uniform(0.15, 0.25, 12)
    u_flight, u_past = 0.19, [0.18, 0.2]  # current in flight (computed last release), applied before
    x0 = np.array([0.9, 0.905, u_flight, *u_past])
    y_model = model.simulate(0.0, x0, U)
    # second computation: the NARX driven by the applied currents [u_flight, U[0], U[1], ...]
    y_ref = narx.simulate([0.9, 0.905], u_past, np.r_[u_flight, U[:-1]])
    np.testing.assert_allclose(y_model, y_ref, rtol=1e-12, atol=1e-12)


def test_s_init_has_its_own_filter_fraction_when_set():
    rec = EngagementRecord(0, P0, t_drag_s=0.15, t_contact_s=0.20, s_switch=0.99, s_dot_switch=-1.2)
    both = TwoLevelLearner(TwoLevelConfig(eta_slip=0.25)).update(rec).params
    split = TwoLevelLearner(TwoLevelConfig(eta_slip=0.25, eta_s_init=0.75)).update(rec).params
    assert both["s_init[1]"] == pytest.approx(0.95 + 0.25 * 0.04)  # eta_s_init = 0: eta_slip for both
    assert split["s_init[1]"] == pytest.approx(0.95 + 0.75 * 0.04)
    assert split["s_dot_init[1/s]"] == both["s_dot_init[1/s]"] == pytest.approx(-0.2 + 0.25 * (-1.0))
    for bad in (-0.1, 1.5):
        with pytest.raises(ModelError, match="eta_s_init"):
            TwoLevelConfig(eta_s_init=bad)
