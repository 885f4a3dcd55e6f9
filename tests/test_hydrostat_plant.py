"""The hydrostat plant (eq. 6.24–6.27): energy and volume balance, an independent stiff
solver, the integrator's stability margin, steady states by two methods, temperature,
actuator stops, the controllers' model, the registry and bad parameters."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plants.hydrostat import IP1, IP2, N_STATES, RAD_S_TO_RPM, Hydrostat, HydrostatParams, _Coeffs, flows, hydrostat_rhs, steady_state

from rtctl.apps.hydrostat.reduced_model import HydrostatModel, hydrostat_generic_model, setpoint_strokes
from plants.hydrostat_chain import ChainParams, chain_model
from rtctl.errors import ConfigError, ModelError

QUIET = replace(HydrostatParams(), speed_noise_rpm=0.0, pressure_noise_bar=0.0, torque_noise_Nm=0.0)


def _profile(t):
    """Strokes and loads of the balance tests: steps in both, the relief valve stays shut."""
    s1 = 40.0 if t < 2 else (60.0 if t < 6 else 25.0)
    s2 = 40.0 if t < 4 else 30.0
    T1 = 20.0 if t < 5 else 30.0
    T2 = 20.0 if t < 7 else 10.0
    return s1, s2, T1, T2


def _drive(plant: Hydrostat, t_end: float, dt: float = 0.1):
    for k in range(int(round(t_end / dt))):
        s1, s2, T1, T2 = _profile(k * dt)
        plant.step(dt, {plant.in_stroke1: s1, plant.in_stroke2: s2, plant.in_load1: T1, plant.in_load2: T2})


def test_energy_balance_closes_over_steps_of_strokes_and_loads():
    plant = Hydrostat(QUIET, track_balance=True)
    _drive(plant, 10.0)
    e = plant.energy
    throughput = e["drive"] + abs(e["charge"])
    assert throughput > 5e3  # ~10 kJ moved (≈ 1 kW for 10 s): a real test, not an idle plant
    # stored + delivered + dissipated = supplied, to the integrator's accuracy
    assert abs(plant.energy_residual_J()) < 1e-6 * throughput
    # every loss term is dissipative and the loads absorbed work
    assert e["loss"] > 0 and e["load"] > 0


def test_energy_balance_detects_a_wrong_integrator_step():
    """The same check with a 20x coarser RK4 step leaves a residual orders of magnitude larger:
    the balance measures integration error, it does not hold by construction."""
    fine = Hydrostat(QUIET, track_balance=True)
    coarse = Hydrostat(QUIET, track_balance=True, dt_s=0.01)
    _drive(fine, 10.0)
    _drive(coarse, 10.0)
    assert abs(coarse.energy_residual_J()) > 100 * abs(fine.energy_residual_J())


def test_volume_balance_of_each_line():
    plant = Hydrostat(QUIET, track_balance=True)
    P0 = list(plant.x)
    _drive(plant, 10.0)
    v = plant.volume
    c = plant._c
    hp = v["pump"] - v["motors"] - v["internal"] - v["ext_hp"] - v["relief"]
    lp = v["motors"] - v["pump"] + v["internal"] - v["ext_lp"] + v["charge"] + v["relief"]
    assert (plant.x[IP1] - P0[IP1]) / c.bV == pytest.approx(hp, rel=1e-6, abs=1e-12)
    assert (plant.x[IP2] - P0[IP2]) / c.bV == pytest.approx(lp, rel=1e-6, abs=1e-12)
    # what the pump displaced went through the motors, save leakage and compressibility
    assert v["pump"] == pytest.approx(v["motors"] + v["internal"] + v["ext_hp"] + (plant.x[IP1] - P0[IP1]) / c.bV
                                      + v["relief"], rel=1e-9)


def test_rk4_plant_agrees_with_an_independent_stiff_solver():
    plant = Hydrostat(QUIET)
    x0 = np.array(plant.x)
    c = plant._c
    _drive(plant, 8.0)

    def f(t, x):
        s1, s2, T1, T2 = _profile(math.floor(t / 0.1 + 1e-9) * 0.1)
        return hydrostat_rhs(x, s1, s2, T1, T2, c)

    x = x0
    for k in range(80):  # piecewise-constant inputs: integrate sample by sample
        sol = solve_ivp(f, (k * 0.1, (k + 1) * 0.1), x, method="Radau", rtol=1e-10, atol=1e-8)
        x = sol.y[:, -1]
    scale = np.maximum(np.abs(x), 1.0)
    assert np.max(np.abs(np.array(plant.x) - x) / scale) < 1e-6


def test_integration_step_is_well_inside_rk4_stability_region():
    c = _Coeffs.of(QUIET)
    h = Hydrostat(QUIET).dt_s

    def jac(x, u):
        f0 = np.array(hydrostat_rhs(x, *u, c))
        J = np.zeros((N_STATES, N_STATES))
        for j in range(N_STATES):
            dx = 1e-6 * max(1.0, abs(x[j]))
            xp = list(x)
            xp[j] += dx
            J[:, j] = (np.array(hydrostat_rhs(xp, *u, c)) - f0) / dx
        return J

    worst = 0.0
    for s in ((12.0, 12.0), (40.0, 40.0), (100.0, 100.0), (20.0, 80.0)):
        x = steady_state(QUIET, *s, 20.0, 20.0)
        z = h * np.linalg.eigvals(jac(x, (*s, 20.0, 20.0)))
        R = np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)  # RK4 stability function
        assert np.all(R < 1.0 + 1e-9)
        worst = max(worst, float(np.max(np.abs(z))))
    assert worst < 0.5  # |hλ| ≤ 0.5: an order of magnitude inside the region (2.78)


def test_steady_state_balances_flow_and_torque():
    p = QUIET
    x = steady_state(p, 35.0, 55.0, 25.0, 15.0)
    c = _Coeffs.of(p)
    assert np.max(np.abs(np.array(hydrostat_rhs(x, 35.0, 55.0, 25.0, 15.0, c))[:6])) < 1e-6
    fl = flows(x, c)
    # eq. 6.24 at rest: pump flow = motor flows + leakage (independent expressions)
    assert fl.Q_pump == pytest.approx(fl.Q_motors + fl.Q_internal + fl.Q_ext_hp + fl.Q_relief, rel=1e-9)
    # the plant stays at rest when started there
    plant = Hydrostat(p, stroke1_init_pct=35.0, stroke2_init_pct=55.0, load1_init_Nm=25.0, load2_init_Nm=15.0)
    o = plant.step(1.0, {plant.in_stroke1: 35.0, plant.in_stroke2: 55.0, plant.in_load1: 25.0, plant.in_load2: 15.0})
    assert o["hydro.w1[rpm]"] == pytest.approx(x[0] * RAD_S_TO_RPM, abs=1e-6)


def test_setpoint_closed_form_inverts_the_models_equilibrium():
    """setpoint_strokes (closed-form quadratic) vs HydrostatModel.equilibrium (root finding)."""
    p = QUIET
    m = HydrostatModel(p)
    d = np.array([22.0, 18.0, 20e5])
    th = np.array([0.55, 0.7])
    for s in ((35.0, 45.0), (15.0, 20.0), (80.0, 60.0)):
        w = m.output(m.equilibrium(s, d, th))
        chk = setpoint_strokes(p, w[0], w[1], d[0], d[1], d[2], tuple(th))
        assert chk.feasible
        assert (chk.stroke1_pct, chk.stroke2_pct) == pytest.approx(s, abs=1e-6)


def test_unreachable_setpoints_are_named():
    p = QUIET
    fast = setpoint_strokes(p, 800.0, 800.0, 20.0, 20.0, 20e5, (0.55, 0.55))
    slow = setpoint_strokes(p, 20.0, 20.0, 20.0, 20.0, 20e5, (0.55, 0.55))
    assert not fast.feasible and ("pump" in fast.reason or "stroke 1" in fast.reason)
    assert not slow.feasible and "stroke" in slow.reason and "100" in slow.reason


def test_damping_and_leakage_follow_oil_temperature():
    cold, hot = replace(QUIET, temperature_C=30.0), replace(QUIET, temperature_C=70.0)
    k = QUIET.visc_temp_coeff_per_K
    assert cold.damping_Nms_per_rad == pytest.approx(0.55 * math.exp(20 * k))
    assert hot.damping_Nms_per_rad == pytest.approx(0.55 * math.exp(-20 * k))
    assert hot.C_internal > QUIET.C_internal > cold.C_internal
    o = Hydrostat(hot).output()
    assert o["hydro.damping_true[Nm*s/rad]"] == pytest.approx(hot.damping_Nms_per_rad)
    # thinner oil: less damping torque, so more pressure goes to... the same loads at less
    # pressure, but more leakage: the motors turn slower for the same strokes
    assert Hydrostat(hot).output()["hydro.w1[rpm]"] < Hydrostat(cold).output()["hydro.w1[rpm]"]


def test_stroke_commands_beyond_the_stops_are_clipped_and_reported():
    plant = Hydrostat(QUIET)
    o = plant.step(2.0, {plant.in_stroke1: 150.0, plant.in_stroke2: 5.0, plant.in_load1: 20.0, plant.in_load2: 20.0})
    assert o["hydro.stroke_clipped[1]"] == 1.0
    assert o["hydro.stroke1_true[%]"] <= 100.0 + 1e-9 and o["hydro.stroke1_true[%]"] > 99.0
    assert o["hydro.stroke2_true[%]"] >= 12.0 - 1e-9 and o["hydro.stroke2_true[%]"] < 13.0
    o = plant.step(0.1, {plant.in_stroke1: 50.0, plant.in_stroke2: 50.0, plant.in_load1: 20.0, plant.in_load2: 20.0})
    assert o["hydro.stroke_clipped[1]"] == 0.0
    with pytest.raises(ModelError, match="not finite"):
        plant.step(0.1, {plant.in_stroke1: math.nan, plant.in_stroke2: 50.0, plant.in_load1: 20.0, plant.in_load2: 20.0})


def test_sensor_noise_is_seeded_and_drawn_once_per_step():
    a, b = Hydrostat(HydrostatParams(), noise_seed=4), Hydrostat(HydrostatParams(), noise_seed=4)
    u = {a.in_stroke1: 40.0, a.in_stroke2: 40.0, a.in_load1: 20.0, a.in_load2: 20.0}
    oa, ob = a.step(0.1, u), b.step(0.1, u)
    assert oa == ob and a.output() == oa  # repeated reads agree
    assert oa["hydro.w1[rpm]"] != oa["hydro.w1_true[rpm]"]


def test_controllers_scalar_model_equals_the_generic_numpy_model():
    m = HydrostatModel(QUIET)
    g = hydrostat_generic_model(m)
    U = np.array([[[40.0, 40.0]] * 5, [[55.0, 30.0], [50.0, 35.0], [45.0, 40.0], [45.0, 40.0], [45.0, 40.0]]])
    d = np.array([25.0, 15.0, 21e5])
    th = np.array([[0.55, 0.6], [1.9, 0.3]])
    assert np.allclose(m.simulate(m.x0, U, d, th), g.simulate(m.x0, U, d, th), rtol=1e-12, atol=1e-9)
    assert np.allclose(m.advance(m.x0, [50.0, 30.0], d), g.advance(m.x0, [50.0, 30.0], d), rtol=1e-12)


def test_controllers_model_predicts_the_plant():
    """Same strokes on the plant and on the reduced model (no drive loop, servo lags, charge
    dynamics): the transients differ by a fraction of the speed swing, the steady states agree."""
    plant = Hydrostat(QUIET)
    m = HydrostatModel(QUIET)
    x = m.x0
    d = np.array([20.0, 20.0, plant.x[IP2]])
    w0 = m.output(x)
    err, swing, ends = [], [], []
    for k in range(200):
        u = (45.0, 35.0) if k < 100 else (35.0, 40.0)
        o = plant.step(0.1, {plant.in_stroke1: u[0], plant.in_stroke2: u[1], plant.in_load1: 20.0, plant.in_load2: 20.0})
        x = m.advance(x, u, d)
        e = np.abs(m.output(x) - [o["hydro.w1_true[rpm]"], o["hydro.w2_true[rpm]"]])
        err.append(float(e.max()))
        swing.append(float(np.max(np.abs(m.output(x) - w0))))
        if k in (99, 199):
            ends.append(float(e.max()))
    assert max(swing) > 30.0
    assert max(err) < 0.15 * max(swing)
    assert max(ends) < 0.5


def test_chain_model_rests_at_its_symmetric_equilibrium():
    for M in (2, 5):
        m = chain_model(ChainParams(M))
        X = m.x0.reshape(-1, 1)
        dx = m.rhs(X, np.full((M, 1), 40.0), m.d0.reshape(-1, 1), m.theta0.reshape(-1, 1))
        assert np.max(np.abs(dx[M:])) < 1e-9 and np.max(np.abs(dx[:M])) / QUIET.beta_over_V0_Pa_per_m3 < 1e-15
        assert m.output(m.x0) == pytest.approx(np.full(M, m.output(m.x0)[0]))


def test_registry_builds_and_rejects_bad_parameters():
    from rtctl.rig.scenario import parse_scenario

    def scen(params, held=None):
        return {"scenario": {"name": "h", "duration_s": 0.2, "clock": "sim", "tick_ms": 100.0},
                "plant": [{"name": "hydro", "model": "hydrostat", "period_ms": 100.0, "params": params,
                           "held_inputs": held or {"hydro.stroke1[%]": 40.0, "hydro.stroke2[%]": 40.0,
                                                   "hydro.load1[Nm]": 20.0, "hydro.load2[Nm]": 20.0}}]}

    parse_scenario(scen({"temperature_C": 70.0, "noise_seed": 3, "signal_prefix": "hydro"}), "ok.toml")
    with pytest.raises(ConfigError, match="params.temperatur"):
        parse_scenario(scen({"temperatur": 70.0}), "bad.toml")
    with pytest.raises(ConfigError, match="noise_seed must be an integer"):
        parse_scenario(scen({"noise_seed": 1.5}), "bad.toml")
    with pytest.raises(ConfigError, match="stroke1_init_pct = 150.0 % is outside the motor stroke range 12..100"):
        parse_scenario(scen({"stroke1_init_pct": 150.0}), "bad.toml")
    with pytest.raises(ConfigError, match=r"held input hydro.stroke2\[%\] = 5.0 is outside its range 12..100"):
        parse_scenario(scen({}, {"hydro.stroke1[%]": 40.0, "hydro.stroke2[%]": 5.0, "hydro.load1[Nm]": 20.0,
                                 "hydro.load2[Nm]": 20.0}), "bad.toml")
    with pytest.raises(ModelError, match="temperature_C must be in"):
        HydrostatParams(temperature_C=500.0)
