"""Drag and contact cues (rtctl.apps.clutch.cues) against the plant's ground truth
``clutch.contact_true[1]`` at 40/70 C and 8.4/28.6 kg m², with p_low and p_wid such that
contact falls in the pulse, in the dip and in the rise.

Measured with the defaults (issue 21 item 1; 162 engagements, 3 per setting): contact bias
+1.5..+2.7 ms, spread (1 sigma) <= 1 ms, the same at both inertias. The bounds below are
tighter than the legacy input-speed dip (bias +1.6..+2.4 ms, spread 1.4..1.8 ms, max 7.5 ms)
and fail for a cue that depends on the inertia by more than a millisecond.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.apps.clutch.metrics import engagements
from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.apps.clutch.cues import CueConfig, InputTorqueConfig, InputTorqueEstimator, TorqueCues
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run

HOLD = {"eta1": -1e-9, "eta2": -1e-9, "eta_slip": 1e-9}  # the learner holds the parameters


def _contact_errors(tmp_path, temp, J, p_wid, p_low, n=2):
    init = {"p_wid[s]": p_wid, "p_low[bar]": p_low, "s_init[1]": 0.99, "s_dot_init[1/s]": -0.3}
    scen = clutch_scenario(clock="sim", n_engagements=n, plant={"temperature_C": temp, "J_out_kgm2": J}, initial=init,
                           learner=HOLD, output_dir=str(tmp_path))
    r = run_scenario(scen, run_dir=tmp_path / f"T{temp}_J{J}_{p_wid}_{p_low}")
    assert r.ok
    d = load_run(r.result.run_dir)
    g = d.signals["g1ms"]
    t, contact = g.t_s, g["clutch.contact_true[1]"] > 0.5
    out = []
    for e in engagements(d):
        k = np.flatnonzero(contact & (t >= e.t_start_s))
        assert k.size and math.isfinite(e.t_contact_s)
        t_true = t[k[0]] - e.t_start_s
        assert math.isfinite(e.t_drag_s) and e.t_drag_s <= e.t_contact_s
        out.append(e.t_contact_s - t_true)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("temp", [40.0, 70.0])
def test_contact_cue_bias_and_spread_do_not_depend_on_the_load(tmp_path, temp):
    # contact late in the rise (low p_low, short p_wid) and in the pulse
    settings = [(0.045, 3.05), (0.045, 6.0), (0.12, 4.0)]
    errs = {J: [e for pw, pl in settings for e in _contact_errors(tmp_path, temp, J, pw, pl)] for J in (8.4, 28.6)}
    for J, e in errs.items():
        e = np.asarray(e) * 1e3
        assert abs(e.mean()) <= 3.5, (temp, J, e)
        assert np.abs(e).max() <= 6.0, (temp, J, e)
        assert e.std() <= 1.5, (temp, J, e)
    assert abs(np.mean(errs[8.4]) - np.mean(errs[28.6])) <= 1e-3, errs


def _ramp_speed(T_of_t, n=400, cfg=InputTorqueConfig()):
    """Input speed of the bench's PI-held shaft under a clutch torque T(t) (Euler, 0.1 ms)."""
    RPM = 2 * math.pi / 60
    w, integ, h = 800 * RPM, 0.0, 1e-4
    out = []
    for k in range(n * 10):
        e = 800 * RPM - w
        tm = cfg.kp_Nm_s_per_rad * e + integ
        integ += h * cfg.kp_Nm_s_per_rad / cfg.ti_s * e
        w += h * (tm - T_of_t(k * h)) / cfg.J_in_kgm2
        if k % 10 == 9:
            out.append(w / RPM)
    return np.array(out)


def test_torque_estimate_inverts_the_speed_loop():
    T = lambda t: 0.0 if t < 0.1 else 2000.0 * (t - 0.1)  # noqa: E731  ramp 2 N m/ms from 0.1 s
    w = _ramp_speed(T)
    est = InputTorqueEstimator(InputTorqueConfig())
    est.reset(800.0)
    vals = [est.update(x) for x in w]
    n = est.n
    for k in (150, 200, 300):  # estimate at the window centre (k - n)
        assert vals[k] == pytest.approx(T((k - n) * 1e-3 + 1e-3), abs=8.0)


def test_onset_is_dated_back_independently_of_the_build_up_rate():
    cues_cfg = CueConfig(speed_delay_ms=0.0)
    got, level = [], []
    for rate in (20.0, 100.0, 2000.0):  # N m per ms after a step to the drag level at contact
        T = lambda t, r=rate: 0.0 if t < 0.1 else 100.0 + r * 1e3 * (t - 0.1)  # noqa: E731
        w = _ramp_speed(T)
        c = TorqueCues(InputTorqueConfig(), cues_cfg)
        c.reset(800.0)
        for k, x in enumerate(w):
            c.update(k * 1e-3, x)
        got.append(c.t_contact)
        level.append(0.1 + max(cues_cfg.high_Nm - 100.0, 0.0) / (rate * 1e3))  # when T crosses high_Nm
    # a fixed torque level is crossed 10 ms later at 20 N m/ms than at 2000; the dated-back onset
    # is dated from low_Nm (2.5 ms up the slowest ramp) plus the averaging: less than that spread
    assert max(got) - min(got) < 0.8 * (max(level) - min(level)), (got, level)
    assert all(abs(g - 0.1) <= 0.009 for g in got), got


def test_cue_config_is_checked():
    with pytest.raises(Exception):
        CueConfig(low_Nm=300.0, high_Nm=200.0)
    with pytest.raises(Exception):
        InputTorqueConfig(J_in_kgm2=0.0)


def _touch_then_recontact(t):
    """Clutch torque of a hot-oil engagement whose pulse is a little long: drag, a brief touch in
    the dip (0.100-0.108 s, 600 N m), the piston back at the drag level, contact again in the
    rise at 0.140 s (the onset the slip phase starts from)."""
    if t < 0.08:
        return 0.0
    if t < 0.100:
        return 30.0
    if t < 0.108:
        return 600.0
    if t < 0.140:
        return 30.0
    return 30.0 + 60e3 * (t - 0.140)  # 60 N m/ms


def _cue_contact(rearm: bool, w):
    c = TorqueCues(InputTorqueConfig(), CueConfig(speed_delay_ms=0.0, rearm=rearm))
    c.reset(800.0)
    for k, x in enumerate(w):
        c.update(k * 1e-3, x)
    return c


def test_a_released_touch_is_not_the_contact_with_rearm_and_is_without():
    w = _ramp_speed(_touch_then_recontact)
    old, new = _cue_contact(False, w), _cue_contact(True, w)
    # without re-arming the cue reports the touch in the dip, 40 ms before the contact the slip
    # phase starts from: the case the re-arming is for
    assert abs(old.t_contact - 0.100) <= 0.006 and old.releases == 0, old.t_contact
    assert abs(new.t_contact - 0.140) <= 0.006, new.t_contact
    assert new.releases == 1 and abs(new.t_first_contact - 0.100) <= 0.006
    assert new.t_drag <= new.t_first_contact  # the drag cue is not moved by the re-arming


def test_a_held_contact_is_not_released():
    T = lambda t: 0.0 if t < 0.1 else min(30.0 + 40e3 * (t - 0.1), 2500.0)  # noqa: E731  held until the end
    w = _ramp_speed(T)
    c, ref = _cue_contact(True, w), _cue_contact(False, w)
    assert c.releases == 0 and c.t_contact == ref.t_contact and abs(c.t_contact - 0.1) <= 0.010, c.t_contact


def test_rearm_must_be_a_bool():
    with pytest.raises(Exception, match="rearm"):
        CueConfig(rearm="yes")


def _held_contact_s(t, contact, t0, t_switch):
    """Start of the plant's true contact that is still held at t_switch (s from t0; NaN: none)."""
    k = int(np.searchsorted(t, t0 + t_switch - 1e-9))
    if not contact[k]:
        return math.nan
    while contact[k - 1]:
        k -= 1
    return t[k] - t0


@pytest.mark.parametrize("rearm", [False, True])
def test_hot_touch_in_the_dip_the_contact_of_the_slip_phase(tmp_path, rearm):
    # 70 C, the pulse of the hot run's 3rd engagement (p_wid 55.2 ms): the piston touches the
    # plates in the dip (~0.098 s), backs off and is pressed on again in the rise (~0.14 s)
    init = {"p_wid[s]": 0.0552, "p_low[bar]": 5.16, "s_init[1]": 0.95, "s_dot_init[1/s]": -2.5}
    scen = clutch_scenario(clock="sim", n_engagements=2, plant={"temperature_C": 70.0}, initial=init, learner=HOLD,
                           sequencer={"cue_contact_rearm": rearm}, output_dir=str(tmp_path))
    r = run_scenario(scen, run_dir=tmp_path / "run")
    assert r.ok
    d = load_run(r.result.run_dir)
    g = d.signals["g1ms"]
    t, contact = g.t_s, g["clutch.contact_true[1]"] > 0.5
    for e in engagements(d):
        first = t[np.flatnonzero(contact & (t >= e.t_start_s))[0]] - e.t_start_s
        held = _held_contact_s(t, contact, e.t_start_s, e.params["p_wid[s]"] + 0.1)
        assert held - first >= 0.02, (first, held)  # the case: a released touch, then the held contact
        if rearm:
            assert abs(e.t_contact_s - held) <= 0.006, (e.t_contact_s, held)
        else:  # without re-arming the cue reports the touch: 20+ ms before the slip phase's contact
            assert abs(e.t_contact_s - first) <= 0.006, (e.t_contact_s, first)
    assert (d.task_counters["seq"]["contact_releases"] >= 2) == rearm
