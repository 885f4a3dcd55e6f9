"""The slip initial conditions at t_switch (thesis 5.7.2.2: "set equal to the measured values of
the slip and its derivative"): the least-squares window estimator against a second
computation, against the clutch plant's ground-truth slip derivative, and inside the
sequencer (its captured values against the estimator applied offline to the recorded slip)."""

import math

import numpy as np
import pytest
from scipy import signal as sps

from plants.clutch import ClutchParams, WetClutch
from rtctl.apps.clutch.engagement import JerkFilterConfig, SlipDifferentiator, WindowPolyEstimator
from rtctl.errors import ModelError
from rtctl.apps.clutch.sequencer import ClutchSequencerConfig


def test_window_estimator_is_the_least_squares_polynomial():
    est = WindowPolyEstimator(before=10, after=10, order=3, Ts_s=1e-3, delay_samples=2)
    x = np.arange(-10, 11) * 1e-3
    # exact on a cubic
    c = [0.9, -0.4, 3.0, -50.0]  # value, slope, ...
    v, d = est.estimate(list(np.polyval(c[::-1], x)))
    assert v == pytest.approx(c[0], abs=1e-12) and d == pytest.approx(c[1], abs=1e-9)
    # on noisy data: numpy's polyfit (a second computation)
    rng = np.random.default_rng(1)
    y = np.cos(30 * x) + 1e-3 * rng.standard_normal(x.size)
    p = np.polyfit(x, y, 3)
    v, d = est.estimate(list(y))
    assert v == pytest.approx(np.polyval(p, 0.0), abs=1e-12)
    assert d == pytest.approx(np.polyval(np.polyder(p), 0.0), abs=1e-9)
    assert est.n_samples == 21 and est.lag_samples == 12
    with pytest.raises(ModelError, match="too few"):
        WindowPolyEstimator(before=1, after=1, order=2, Ts_s=1e-3)
    with pytest.raises(ModelError, match="need 21 samples"):
        est.estimate([0.0] * 20)
    with pytest.raises(ModelError, match="ic_window_before_ms must be >= 0"):
        ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0, ic_window_before_ms=-1.0)


def _open_loop_engagement(seed: int):
    """High-current pulse, then a constant current: contact near 0.29 s, then slipping."""
    plant = WetClutch(ClutchParams(noise_seed=seed))
    s_meas, s_true = [], []
    for k in range(900):
        t = k * 1e-3
        i = 0.0 if t < 0.1 else (0.3 if t < 0.17 else 0.155)
        o = plant.step(1e-3, {"clutch.i_cmd[A]": i, "clutch.bench_reset[1]": 0.0})
        tr = plant.truth()
        s_meas.append((o["clutch.w_in[rpm]"] - o["clutch.w_out[rpm]"]) / o["clutch.w_in[rpm]"])
        s_true.append((tr["w_in_rad_s"] - tr["w_out_rad_s"]) / tr["w_in_rad_s"])
    return np.array(s_meas), np.array(s_true)


def test_estimator_tracks_the_true_slip_derivative_and_beats_the_filtered_difference():
    """Ground truth: the plant's noise-free shaft speeds. Instants from 20 ms before to 60 ms
    after contact (the switch happens there once p_low has converged) and in the slip."""
    cfg = ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0)
    est = cfg.ic_estimator()
    jf = JerkFilterConfig(cfg.jerk_cutoff_Hz, cfg.jerk_order, 1e-3)
    b, a = sps.sos2tf(jf.sos())
    k_tau = round(float(sps.group_delay((b, a), w=[1e-4])[1][0]))  # the former zero-lag capture
    err_new, err_old, true = [], [], []
    for seed in (1, 2, 3):
        s_meas, s_true = _open_loop_engagement(seed)
        sd_true = np.gradient(s_true, 1e-3)
        diff = SlipDifferentiator(jf)
        diff.reset(s_meas[0])
        sd_filt = np.array([diff.update(v)[1] for v in s_meas])
        # the measured speed at step k is the encoder count over the last 4 ms: truth of step k-1 .. k-4
        kc = int(np.argmax(np.abs(sd_true) > 0.2))  # contact onset
        for j in list(range(kc - 20, kc + 61, 4)) + list(range(kc + 100, kc + 400, 25)):
            j_truth = j - 1  # the plant's output at step j reports the state after step j - 1
            w = s_meas[j - est.before + est.lag_samples - est.after: j + est.lag_samples + 1]
            v, d = est.estimate(list(w))
            err_new.append(d - sd_true[j_truth])
            err_old.append(sd_filt[j + k_tau] - sd_true[j_truth])
            true.append(sd_true[j_truth])
            assert abs(v - s_true[j_truth]) < 2e-3  # the slip itself: about two encoder steps
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    spread = float(np.ptp(true))

    assert spread > 1.0  # the instants do cover the contact onset (ds/dt from ~0 to ~-1.3 1/s)
    assert rms(err_new) < 0.06 * spread
    assert abs(np.mean(err_new)) < 0.02 * spread  # unbiased
    assert rms(err_new) < 0.5 * rms(err_old)  # the filtered difference lags at the contact onset


def _engagement_with_cue(seed: int, t_end_pulse: float, cfg):
    """Open-loop engagement (pulse to ``t_end_pulse``, then a constant current) with the
    sequencer's torque cue run on the measured input speed: measured slip, true slip, true
    contact sample, t_contact,est (samples from the start of the record)."""
    plant = WetClutch(ClutchParams(noise_seed=seed))
    cues = cfg.torque_cues()
    s_meas, s_true, contact = [], [], []
    for k in range(700):
        t = k * 1e-3
        i = 0.0 if t < 0.1 else (0.3 if t < t_end_pulse else 0.155)
        o = plant.step(1e-3, {"clutch.i_cmd[A]": i, "clutch.bench_reset[1]": 0.0})
        tr = plant.truth()
        if k == 99:
            cues.reset(o["clutch.w_in[rpm]"])
        elif k >= 100 and math.isnan(cues.t_contact):
            cues.update((k - 100) * 1e-3, o["clutch.w_in[rpm]"])
        s_meas.append((o["clutch.w_in[rpm]"] - o["clutch.w_out[rpm]"]) / o["clutch.w_in[rpm]"])
        s_true.append((tr["w_in_rad_s"] - tr["w_out_rad_s"]) / tr["w_in_rad_s"])
        contact.append(o["clutch.contact_true[1]"])
    return np.array(s_meas), np.array(s_true), int(np.argmax(np.array(contact) > 0.5)), 100 + round(cues.t_contact / 1e-3)


def test_contact_anchored_slip_rate_is_well_defined_where_the_switch_one_is_not():
    """ic_slope_anchor = "contact": ds/dt at max(t_switch, t_contact,est + 20 ms). Ground truth:
    the plant's noise-free slip. Contact is moved across a fixed switch instant (pulse end
    ±5 ms: contact about 20 ms before to 20 ms after it), as contact jitter does around t_switch
    when (5.24) has driven it there. The switch-anchored ds/dt jumps between the pre-contact
    drag slope and the post-contact slope (the kink); the contact-anchored one stays put and
    matches the truth at its own instant."""
    cfg = ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0, ic_slope_anchor="contact")
    sl, ic = cfg.slope_estimator(), cfg.ic_estimator()
    n_after = round(cfg.ic_slope_after_contact_ms)

    def at(est, s, j):  # the estimate at sample j (its window's newest sample is j + lag)
        return est.estimate(list(s[j - est.before + est.lag_samples - est.after: j + est.lag_samples + 1]))[1]

    k_switch = 290
    for seed in (1, 2):
        d_switch, d_contact, offsets = [], [], []
        for t_end in (0.165, 0.168, 0.170, 0.172, 0.175):
            s_meas, s_true, kc, kce = _engagement_with_cue(seed, t_end, cfg)
            sd_true = np.gradient(s_true, 1e-3)
            assert abs(kce - kc) <= 10  # the cue finds this contact
            ka = max(k_switch, kce + n_after)
            d_switch.append(at(ic, s_meas, k_switch))
            d_contact.append(at(sl, s_meas, ka))
            offsets.append(kc - k_switch)
            # against the truth at the anchor (the plant's output at j reports the state after j - 1)
            assert abs(d_contact[-1] - sd_true[ka - 1]) < 0.06, (seed, t_end, d_contact[-1], sd_true[ka - 1])
        assert min(offsets) < -10 and max(offsets) > 10  # contact did cross the switch instant
        assert np.ptp(d_switch) > 1.0  # read at the kink: the contact offset decides the value
        # well defined: spread over the contact offsets < 2 % of ṡ_init's range [-5, 0.5] x 2
        assert np.ptp(d_contact) < 0.22 and np.ptp(d_contact) < 0.2 * np.ptp(d_switch)
        assert max(d_contact) < -1.0  # the post-contact slip rate, not the drag slope


def test_learning_converges_on_a_short_run_and_the_capture_is_the_estimator(tmp_path):
    """12 engagements from a milder poor start (p_wid 0.12 s: still overfilled, contact in the
    high-pressure pulse; the reproduction starts at 0.20 s): p_wid and s_init settle (< 2 % of
    their range per engagement over the last three, rtctl.apps.clutch.convergence), the jerk falls well below the first engagement's, and every captured
    (s, ds/dt) at t_switch is the window estimator applied to the recorded 1 ms slip."""
    import dataclasses
    from pathlib import Path

    from rtctl.apps.clutch.metrics import engagements
    from rtctl.apps.clutch.scenarios import clutch_scenario
    from rtctl.rig.run import run_scenario
    from rtctl.runtime.recorder import load_run
    from rtctl.apps.clutch import signals as cs

    table = Path(__file__).resolve().parent.parent / "tables" / "clutch_fill_runtime.npz"
    scen = clutch_scenario(clock="sim", n_engagements=12, table=str(table), output_dir=str(tmp_path),
                           learner={"p_wid_s": [0.02, 0.60, 0.12]})
    scen.scenario = dataclasses.replace(scen.scenario, duration_s=20.5)
    r = run_scenario(scen, run_dir=tmp_path / "short")
    assert r.ok
    data = load_run(r.result.run_dir)
    engs = engagements(data)
    assert len(engs) == 12 and not any(e.faults for e in engs)
    from rtctl.apps.clutch.metrics import learner_ranges
    from rtctl.apps.clutch.convergence import settled_changes

    rg = learner_ranges()
    for name in ("p_wid[s]", "s_init[1]"):  # the shared criterion: < 2 % of the range per engagement
        v = [e.params for e in engs[-4:]]
        assert all(settled_changes(v, {name: rg[name]})), (name, [x[name] for x in v])
    assert engs[-1].max_abs_jerk < 0.3 * engs[0].max_abs_jerk
    g = data.signals["g1ms"]
    seq_cfg = ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0)
    seq_task = next(t for t in scen.tasks if t.name == "seq")
    assert seq_task.ic_slope_anchor == "contact"
    est, sl = seq_cfg.ic_estimator(), seq_cfg.slope_estimator()
    s, count = g[cs.SLIP], g[cs.rec("count")]
    checked = 0
    for e in engs[1:]:
        k0 = int(np.searchsorted(g.t_s, e.t_start_s - 1e-9))
        ks = round((e.params["p_wid[s]"] + 0.1) / 1e-3)
        j = k0 + ks + est.lag_samples  # release of the capture
        v, _ = est.estimate(list(s[j - est.n_samples + 1: j + 1]))
        # ṡ_init (the scenario's ic_slope_anchor = "contact"): at max(t_switch, t_contact,est + 20 ms)
        ka = max(ks, round(e.t_contact_s / 1e-3) + round(seq_cfg.ic_slope_after_contact_ms))
        j = k0 + ka + sl.lag_samples
        _, d = sl.estimate(list(s[j - sl.n_samples + 1: j + 1]))
        jj = int(np.argmax(count >= e.index + 1))  # the record of this engagement
        if g[cs.rec("s_switch")][jj] == cs.NOT_OBSERVED:
            continue  # locked up in the fill (no switch)
        assert g[cs.rec("s_switch")][jj] == pytest.approx(v, abs=1e-12)
        assert g[cs.rec("s_dot_switch")][jj] == pytest.approx(d, abs=1e-9)
        checked += 1
    assert checked >= 8
