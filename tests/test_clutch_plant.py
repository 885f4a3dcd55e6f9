"""Physics of the wet-clutch plant (plants/clutch.py): fill, drag, contact, lock-up,
temperature, load, sensors, bench reset, registry parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plants.clutch import (
    CONTACT_TRUE, I_CMD, LOAD_SCALE, LOCKED_TRUE, P, P_LINE_TRUE, PC_TRUE, RESET, TORQUE, W_IN, W_OUT, X_TRUE, ClutchParams, WetClutch,
    friction_coefficient, oil_viscosity_Pa_s,
)
from plants.registry import PLANT_TYPES
from rtctl.apps.clutch.identification import fill_operating_current, fill_reference_bar
from rtctl.errors import ModelError

DT = 1e-3


def engage(params: ClutchParams = ClutchParams(), *, p_wid=0.08, p_low=5.0, ramp_bar_s=3.0, t_end=2.5):
    """Open-loop engagement: the pressure reference (5.22) through the valve's static gain,
    then a ramp of ``ramp_bar_s`` from p_low. Returns per-step outputs and ground truth."""
    plant = WetClutch(params)
    rows = []
    for k in range(int(round(t_end / DT))):
        t = k * DT
        p_ref = fill_reference_bar(t, p_wid, p_low) + max(0.0, t - p_wid - 0.1) * ramp_bar_s
        out = plant.step(DT, {I_CMD: fill_operating_current(params, p_ref), RESET: 0.0})
        rows.append({**out, **plant.truth(), "t": t + DT})
    return plant, rows


def first_time(rows, key, threshold):
    for r in rows:
        if r[key] > threshold:
            return r["t"]
    return math.inf


def test_no_torque_before_contact_only_drag():
    plant, rows = engage()
    before = [r for r in rows if r[CONTACT_TRUE] == 0.0 and r["locked"] == 0.0]
    after = [r for r in rows if r[CONTACT_TRUE] == 1.0]
    assert before and after
    for r in before:
        assert r["normal_force_N"] == 0.0
        assert r["t_clutch_Nm"] == r["t_drag_Nm"]  # nothing but viscous drag is transmitted
    drag_max = plant.k_drag * plant.w_ref / plant.params.drag_film_min_m  # drag with the gaps closed
    assert max(r["t_clutch_Nm"] for r in before) <= drag_max
    assert max(r["t_clutch_Nm"] for r in after) > 1000.0  # friction torque after contact


def test_drag_rises_monotonically_as_the_piston_nears_the_plates():
    plant = WetClutch()
    p = plant.params
    dw = 800 * 2 * math.pi / 60
    pcs = np.linspace(0.0, p.contact_pressure_bar * 1e5 * (1 - 1e-9), 400)
    drag = np.array([plant.drag_torque_Nm(dw, pc) for pc in pcs])
    xs = np.array([plant.piston_position_m(pc) for pc in pcs])
    moving = xs > 0
    assert np.all(np.diff(drag[moving]) > 0) and np.all(np.diff(drag[~moving]) == 0)
    assert drag[0] == pytest.approx(p.drag_open_Nm)
    assert drag[-1] > 20 * drag[0]
    # along a slow fill (line pressure ramp 1.4 -> 3.5 bar in 2 s, then held), drag/slip-speed
    # never decreases before contact
    plant = WetClutch()
    for _ in range(500):  # settle at 1.4 bar, below the preload (a current step would overshoot)
        plant.step(DT, {I_CMD: fill_operating_current(p, 1.4), RESET: 0.0})
    ratio, contact = [], False
    for k in range(4000):
        p_line = 1.4 + 2.1 * min(k, 2000) / 2000
        plant.step(DT, {I_CMD: fill_operating_current(p, p_line), RESET: 0.0})
        tr = plant.truth()
        if tr["normal_force_N"] > 0:
            contact = True
            break
        ratio.append(plant.drag_torque_Nm(1.0))  # drag per rad/s of slip at the current piston position
    assert contact
    assert np.all(np.diff(ratio) >= 0) and ratio[-1] > 10 * ratio[0]
    assert ratio[-1] == pytest.approx(plant.k_drag / plant.params.drag_film_min_m, rel=0.1)


def test_lockup_is_switched_and_does_not_chatter():
    plant, rows = engage(t_end=3.0)
    locked = np.array([r[LOCKED_TRUE] for r in rows])
    assert locked[-1] == 1.0
    assert int(np.sum(np.abs(np.diff(locked)))) == 1  # exactly one switch, never released
    i_lock = int(np.argmax(locked))
    for r in rows[i_lock:]:
        assert r["w_in_rad_s"] == r["w_out_rad_s"]  # one body once locked
        cap = plant.fric_gain * plant.params.mu_static * r["normal_force_N"]
        assert abs(r["t_clutch_Nm"]) <= cap
    # the measured slip goes to zero (encoders: within one quantisation step of the speeds)
    w_in = np.array([r[W_IN] for r in rows[i_lock + 10 :]])
    w_out = np.array([r[W_OUT] for r in rows[i_lock + 10 :]])
    q_rpm = 60.0 / (plant.params.encoder_counts_per_rev * plant.params.speed_window_s)
    assert np.max(np.abs(w_in - w_out)) <= 3 * q_rpm
    # before lock-up the slip speed decreased to zero through positive values only
    dw = np.array([r["w_in_rad_s"] - r["w_out_rad_s"] for r in rows[:i_lock]])
    assert np.all(dw > 0)


def test_lockup_releases_when_pressure_is_removed():
    plant, rows = engage(t_end=2.0)
    assert plant.locked
    for _ in range(300):
        plant.step(DT, {I_CMD: 0.0, RESET: 0.0})
    assert not plant.locked and plant.normal_force_N() == 0.0


def test_hot_oil_fills_sooner():
    visc40, visc70 = oil_viscosity_Pa_s(40.0), oil_viscosity_Pa_s(70.0)
    assert 0.2 < visc70 / visc40 < 0.5  # ISO VG 46: ~46 cSt -> ~15 cSt
    _, nominal = engage()
    _, hot = engage(ClutchParams(temperature_C=70.0))
    t_c40, t_c70 = first_time(nominal, CONTACT_TRUE, 0.5), first_time(hot, CONTACT_TRUE, 0.5)
    assert t_c70 < t_c40 - 0.02
    # more piston travel after the same 50 ms of the fill pulse
    x40 = next(r["x_piston_m"] for r in nominal if r["t"] >= 0.05)
    x70 = next(r["x_piston_m"] for r in hot if r["t"] >= 0.05)
    assert x70 > 1.1 * x40


def test_heavy_load_engages_slower_under_the_same_current():
    _, nominal = engage()
    _, heavy = engage(ClutchParams(J_out_kgm2=28.6))
    assert first_time(nominal, CONTACT_TRUE, 0.5) == first_time(heavy, CONTACT_TRUE, 0.5)  # fill unaffected
    t_lock_n, t_lock_h = first_time(nominal, LOCKED_TRUE, 0.5), first_time(heavy, LOCKED_TRUE, 0.5)
    assert math.isfinite(t_lock_h) and t_lock_h > t_lock_n + 0.3
    # same torque history until the nominal one locks (friction depends on slip speed only mildly)
    w_n = next(r["w_out_rad_s"] for r in nominal if r["t"] >= 0.4)
    w_h = next(r["w_out_rad_s"] for r in heavy if r["t"] >= 0.4)
    assert w_h < 0.5 * w_n


def test_friction_coefficient_rises_with_slip_speed():
    p = ClutchParams()
    mus = [friction_coefficient(w, p) for w in np.linspace(0.0, 100.0, 50)]
    assert mus[0] == pytest.approx(p.mu_low) and np.all(np.diff(mus) > 0) and mus[-1] < p.mu_high


def test_supply_pressure_saturates_the_line():
    plant = WetClutch()
    p_sup = plant.params.supply_pressure_bar
    ps = []
    for _ in range(1500):
        ps.append(plant.step(DT, {I_CMD: 0.8, RESET: 0.0})[P])
        assert plant.truth()["p_line_bar"] <= p_sup
    # 0.8 A commands 62 bar; the line settles just below the supply once the piston rests on the plates
    assert plant.truth()["p_cmd_bar"] > 50.0
    assert 0.95 * p_sup < np.mean(ps[-100:]) <= p_sup + 0.1


def test_static_valve_gain_matches_the_calibrated_value_with_piston_on_its_stop():
    p = ClutchParams(p_noise_bar=0.0, p_resolution_bar=0.0)
    plant = WetClutch(p)
    for p_set in (0.5, 1.0):  # below the 1.5 bar preload: no flow in steady state
        for _ in range(500):
            plant.step(DT, {I_CMD: fill_operating_current(p, p_set), RESET: 0.0})
        assert plant.output()[P] == pytest.approx(p_set, abs=0.02)


def test_bench_reset_restores_the_initial_engagement_state():
    params = ClutchParams()
    plant, rows = engage(t_end=1.0)
    assert plant.pc > 0 and plant.w_out > 0
    out = plant.step(DT, {I_CMD: 0.0, RESET: 1.0})
    assert plant.truth()["p_cmd_bar"] < 0  # valve back at rest (pilot spring not overcome)
    assert plant.pc == 0.0 and plant.piston_position_m() == 0.0 and not plant.locked
    assert plant.w_out == params.w_out0_rpm * 2 * math.pi / 60
    for _ in range(10):
        out = plant.step(DT, {I_CMD: 0.0, RESET: 0.0})
    assert abs(out[W_OUT]) < 2.0 and out[X_TRUE] == 0.0 and out[CONTACT_TRUE] == 0.0
    # a second engagement after the reset behaves like the first
    t1 = first_time(rows, CONTACT_TRUE, 0.5)
    t2 = None
    for k in range(1000):
        t = k * DT
        o = plant.step(DT, {I_CMD: fill_operating_current(params, fill_reference_bar(t, 0.08, 5.0)), RESET: 0.0})
        if o[CONTACT_TRUE] > 0:
            t2 = t + DT
            break
    assert t2 == pytest.approx(t1, abs=2e-3)


def test_seeded_sensor_noise_is_repeatable():
    def record(seed, reset_between=False):
        plant = WetClutch(ClutchParams(noise_seed=seed))
        outs = []
        for k in range(400):
            if reset_between and k == 200:
                plant.reset()
            outs.append(plant.step(DT, {I_CMD: 0.3 if (k % 200) < 120 else 0.15, RESET: 0.0}))
        return outs

    a, b, c = record(5), record(5), record(6)
    keys = (P, W_IN, W_OUT, TORQUE)
    assert all(x[k] == y[k] for x, y in zip(a, b) for k in keys)
    assert any(x[P] != z[P] for x, z in zip(a, c))
    r = record(5, reset_between=True)
    assert all(r[k][P] == r[k + 200][P] for k in range(200))  # reset() restarts the noise stream
    plant = WetClutch(ClutchParams(noise_seed=5))
    plant.step(DT, {I_CMD: 0.2, RESET: 0.0})
    assert plant.output() == plant.output()  # reading twice does not draw noise


def test_pressure_sensor_noise_level_and_resolution():
    p = ClutchParams(noise_seed=2)
    plant = WetClutch(p)
    vals, true = [], []
    for _ in range(3000):
        out = plant.step(DT, {I_CMD: fill_operating_current(p, 1.0), RESET: 0.0})
        vals.append(out[P])
        true.append(plant.truth()["p_line_bar"])
    e = np.array(vals[500:]) - np.array(true[500:])
    assert abs(np.std(e) - p.p_noise_bar) < 0.15 * p.p_noise_bar
    steps = np.array(vals) / p.p_resolution_bar
    assert np.allclose(steps, np.round(steps), atol=1e-6)


def test_non_finite_current_is_the_amplifier_safe_state_and_counted():
    plant = WetClutch()
    plant.step(DT, {I_CMD: math.nan, RESET: 0.0})
    assert plant.nonfinite_inputs == 1
    assert all(math.isfinite(v) for v in plant.output().values())


def test_registry_params_are_typed_and_unknown_keys_rejected():
    build = PLANT_TYPES["wet_clutch"].build
    plant = build({"temperature_C": 70, "J_out_kgm2": 28.6, "noise_seed": 3, "valve_gain_scale": 1.1}, "clutch")
    assert plant.params.temperature_C == 70.0 and plant.params.noise_seed == 3
    assert plant.inputs == (I_CMD, RESET, LOAD_SCALE) and plant.input_defaults == {LOAD_SCALE: 1.0}
    assert {P, W_IN, W_OUT, TORQUE, X_TRUE, CONTACT_TRUE, LOCKED_TRUE, PC_TRUE, P_LINE_TRUE} == set(plant.outputs)
    with pytest.raises(ModelError, match="unknown parameter params.temprature_C"):
        build({"temprature_C": 70}, "clutch")
    with pytest.raises(ModelError, match="noise_seed must be an integer"):
        build({"noise_seed": 1.5}, "clutch")
    with pytest.raises(ModelError, match="J_out_kgm2 must be a number"):
        build({"J_out_kgm2": "heavy"}, "clutch")
    with pytest.raises(ModelError, match="J_out_kgm2 must be > 0"):
        build({"J_out_kgm2": 0.0}, "clutch")
    with pytest.raises(ModelError, match="temperature_C must be in"):
        build({"temperature_C": 400.0}, "clutch")


def _engagements_with_loads(plant: WetClutch, loads, switch_mid=None, n=1500):
    """Engagements of a 0.22 A step, each after a bench reset with load_scale = loads[e]
    (``switch_mid``: another load_scale commanded from sample 300 of each engagement on)."""
    rows = []
    for f in loads:
        plant.step(DT, {I_CMD: 0.0, RESET: 1.0, LOAD_SCALE: f})
        for k in range(n):
            g = f if switch_mid is None or k < 300 else switch_mid
            rows.append(plant.step(DT, {I_CMD: 0.22, RESET: 0.0, LOAD_SCALE: g}))
    return rows


def test_load_selection_at_a_reset_equals_a_plant_built_with_that_output_inertia():
    """The runtime's reduced-load pre-test (clutch.load_scale[1] at a bench reset) is the trial
    bench's (a plant with J_out x f, learn.bench.Conditions.reduced_load): bit for bit."""
    f = 0.5
    a = _engagements_with_loads(WetClutch(ClutchParams(J_out_kgm2=8.4, noise_seed=2)), [f])
    b = _engagements_with_loads(WetClutch(ClutchParams(J_out_kgm2=8.4 * f, noise_seed=2)), [1.0])
    assert a == b
    full = _engagements_with_loads(WetClutch(ClutchParams(J_out_kgm2=8.4, noise_seed=2)), [1.0])
    lock = [next(k for k, r in enumerate(rows) if r[LOCKED_TRUE] > 0.5) for rows in (a, full)]
    assert lock[0] < lock[1]  # half the output inertia locks up sooner on the same current


def test_load_selection_is_read_at_a_reset_only_and_a_missing_input_is_the_full_load():
    p = ClutchParams(noise_seed=4)
    ref = _engagements_with_loads(WetClutch(p), [0.5, 1.0])
    mid = _engagements_with_loads(WetClutch(p), [0.5, 1.0], switch_mid=0.25)  # changed mid-engagement: ignored
    assert mid == ref
    plain = WetClutch(p)  # no load input at all (callers of old): the full load
    rows = []
    plain.step(DT, {I_CMD: 0.0, RESET: 1.0})
    rows += [plain.step(DT, {I_CMD: 0.22, RESET: 0.0}) for _ in range(1500)]
    assert rows == _engagements_with_loads(WetClutch(p), [1.0])
    bad = WetClutch(p)
    for v in (math.nan, 0.0, -0.5, 1.5):
        bad.step(DT, {I_CMD: 0.0, RESET: 1.0, LOAD_SCALE: v})
        assert bad.truth()["J_out_kgm2"] == p.J_out_kgm2  # refused: the full load kept
    assert bad.invalid_load_commands == 4
