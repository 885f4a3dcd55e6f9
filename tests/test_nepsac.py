"""Acceptance 2 (NEPSAC) and 6 (bad input), plus the nonlinear models and plants it runs on.

Every check is against a second computation: linear EPSAC, closed-form plant behaviour, an
independent ODE solver on the earth-axis form of the aircraft, or a direct re-simulation of
the cost NEPSAC reports.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plants.aircraft import (
    Aircraft,
    AircraftParams,
    aircraft_generic_model,
    aircraft_prediction_model,
)
from plants.test_plants import Tank, TankParams, tank_prediction_model
from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Horizons, reference_trajectory
from rtctl.control.models.iomodel import IOModel
from rtctl.control.nonlinear.nepsac import NEPSAC, CountingClock, DisturbanceModel, NEPSACConfig
from rtctl.control.models.nonlinear_model import ContinuousModel, DiscreteModel, from_iomodel, narx_model
from rtctl.errors import ModelError

F_X = {"aircraft.F_x[N]": 3000.0}


def _plant_output(model: IOModel, u_hist, e_hist):
    y, _, _ = model.simulate(np.asarray(u_hist + [0.0]), np.asarray(e_hist))
    return float(y[len(u_hist)])


def _apply(ep: EPSAC, u: float, u_hist: list) -> None:
    """The plant gets NEPSAC's u; EPSAC's memory is told the same applied input, so a 1e-12
    difference cannot circulate through the (possibly unstable) controller's internal loop."""
    ep.mem.u[0] = u
    u_hist.append(u)


def _random_model(rng, delay):
    # a stable 2nd-order plant with an ARIMA-type noise model C/D
    p = rng.uniform(0.3, 0.9, size=2) * rng.choice([-1, 1], size=2)
    A = np.poly(p)
    return IOModel(A=A, B=[0, rng.uniform(0.2, 1.0), rng.uniform(-0.3, 0.3)], C=[1, rng.uniform(-0.5, 0.5)],
                   D=[1, -1], delay=delay)


# -- acceptance 2: linear model ------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("Nu,cons", [(1, None), (3, None), (3, Constraints(u_min=-0.6, u_max=0.8, du_min=-0.3, du_max=0.3))])
def test_linear_model_one_iteration_equals_epsac(seed, Nu, cons):
    """Superposition holds exactly on a linear model: NEPSAC stops after one LM step, which is
    EPSAC with the δu penalty λ (the LM damping is the control penalty, eq. 5.7)."""
    rng = np.random.default_rng(seed)
    model = _random_model(rng, delay=seed % 2)
    hz = Horizons(1, 15, Nu)
    lam = 0.05
    cons = cons or Constraints()
    solver = "active_set" if cons.any else "unconstrained"
    ep = EPSAC(model, EPSACConfig(horizons=hz, penalty="delta_u", lam=lam, constraints=cons, solver=solver))
    ne = NEPSAC(from_iomodel(model), NEPSACConfig(
        horizons=hz, lam=lam, damping="identity", termination="superposition", warm_start="hold",
        constraints=cons, solver="active_set", disturbance=DisturbanceModel(model.C, model.D), fd_step=1e-3,
    ))
    u_hist, e_hist, worst = [], [], 0.0
    e = 0.05 * rng.normal(size=40)
    for t in range(40):
        e_hist.append(e[t])
        y = _plant_output(model, u_hist, e_hist) + 0.2  # plus an output offset
        w = 1.0 if t < 20 else -0.5
        a, b = ep.step(y, w), ne.step(y, w)
        assert b.iterations == 1 and b.converged
        worst = max(worst, abs(a.u - b.u), float(np.max(np.abs(a.u_base + a.dU - b.U))))
        _apply(ep, b.u, u_hist)
    assert worst <= 1e-9, worst


@pytest.mark.parametrize("lam", [1e-3, 0.1, 2.0])
def test_diag_damping_is_lemma_5_2_1(lam):
    """One LM step with Λ = λ·diag(GᵀG) equals the closed form (GᵀG + Λ)⁻¹ Gᵀ(R − Ȳ) built
    from EPSAC's own G and base response."""
    rng = np.random.default_rng(11)
    model = _random_model(rng, delay=1)
    hz = Horizons(1, 10, 3)
    ep = EPSAC(model, EPSACConfig(horizons=hz, solver="unconstrained"))
    ne = NEPSAC(from_iomodel(model), NEPSACConfig(
        horizons=hz, lam=lam, damping="diag", termination="superposition", warm_start="hold",
        solver="unconstrained", disturbance=DisturbanceModel(model.C, model.D), fd_step=1e-3,
    ))
    a, b = ep.step(0.3, 1.0), ne.step(0.3, 1.0)
    G = ep.G
    H = G.T @ G
    dU = np.linalg.solve(H + lam * np.diag(np.diag(H)), G.T @ (a.r - a.y_base))
    np.testing.assert_allclose(b.U, a.u_base + dU, atol=1e-10)
    assert b.iterations == 1


@pytest.mark.parametrize("penalty,rho", [("none", 0.0), ("increment", 0.3)])
def test_linear_model_step_termination_converges_to_epsac_optimum(penalty, rho):
    """Iterated to a stationary point, the LM damping vanishes: the result is EPSAC's optimum
    of the undamped cost (with the genuine penalty of eq. 2.6, if any)."""
    rng = np.random.default_rng(7)
    model = _random_model(rng, delay=1)
    hz = Horizons(1, 12, 3)
    ep = EPSAC(model, EPSACConfig(horizons=hz, penalty=penalty, lam=rho, solver="unconstrained"))
    ne = NEPSAC(from_iomodel(model), NEPSACConfig(
        horizons=hz, lam=0.1, lam_down=10.0, penalty=penalty, rho=rho, termination="step", tol_u=1e-13,
        max_iter=60, warm_start="hold", solver="unconstrained",
        disturbance=DisturbanceModel(model.C, model.D), fd_step=1e-3,
    ))
    u_hist, e_hist, worst, its = [], [], 0.0, []
    for t in range(25):
        e_hist.append(0.03 * math.sin(t))
        y = _plant_output(model, u_hist, e_hist)
        a, b = ep.step(y, 1.0), ne.step(y, 1.0)
        assert b.converged and not b.iteration_cap_hit
        assert np.all(np.diff(b.cost_trace) <= 1e-9 * b.cost_trace[:-1])
        its.append(b.iterations)
        worst = max(worst, abs(a.u - b.u))
        _apply(ep, b.u, u_hist)
    assert worst <= 1e-9, worst
    assert max(its) > 1  # damping makes it iterate; the first step alone is not the optimum


# -- acceptance 2: monotone cost with the guard on nonlinear plants -------------------------
def _check_step(res, ctl_model, x, t, cfg, u_prev=None):
    """Every accepted cost ≤ the previous one (to the cost's resolution); the reported cost
    re-simulates."""
    assert math.isfinite(res.u)
    assert np.all(np.diff(res.cost_trace) <= cfg.cost_rtol * res.cost_trace[:-1])
    hz = cfg.horizons
    U = np.empty(hz.N2)
    U[: hz.Nu] = res.U
    U[hz.Nu :] = res.U[-1]
    y = ctl_model.simulate(t, x, U) + res.n  # C/D = 1/(1 − q⁻¹): n̂(t+k) = n(t)
    V = float(np.sum((res.r - y[hz.N1 - 1 : hz.N2]) ** 2))
    assert V == pytest.approx(res.cost, rel=1e-9, abs=1e-12)
    # rejected candidates really were worse than the base they were tried from
    if res.guard_fired:
        assert res.trial_costs[-1] > res.cost_trace[-1]


def _aircraft_after_takeoff(seconds=8.0):
    plant = Aircraft()
    for _ in range(int(round(seconds / 0.05))):
        plant.step(0.05, {"aircraft.M[N*m]": 0.0, **F_X})
    return plant


@pytest.mark.parametrize("ref_alpha,lam", [(0.99, 0.001), (0.99, 0.1), (0.0, 0.1)])
def test_aircraft_guarded_iterations_never_raise_the_cost(ref_alpha, lam):
    plant = _aircraft_after_takeoff()
    model = aircraft_prediction_model(x0=plant.state)
    cfg = NEPSACConfig(horizons=Horizons(1, 100, 1), lam=lam, adapt=False, guard=True, ref_alpha=ref_alpha,
                       constraints=Constraints(u_min=-100, u_max=100), tol_u=1e-4, max_iter=30)
    ctl = NEPSAC(model, cfg, t0_s=8.0)
    y = plant.output()["aircraft.z_e[m]"]
    fired = 0
    for _ in range(60 if ref_alpha else 200):
        x, t = ctl.x.copy(), ctl.t
        res = ctl.step(y, 60.0)
        _check_step(res, model, x, t, cfg)
        assert abs(res.u) <= 100.0
        fired += res.guard_fired
        y = plant.step(0.05, {"aircraft.M[N*m]": res.u, **F_X})["aircraft.z_e[m]"]
    if ref_alpha == 0.0:
        assert fired > 0  # the bang-bang regime: the guard was needed and held the cost down


def test_tank_guarded_iterations_and_offset_free_against_closed_form():
    """Tank with a 10 % larger outlet than modelled: NEPSAC is offset free and ends at the
    plant's closed-form steady-state input u_ss = a √(2 g h) / k_p."""
    model_p, plant_p = TankParams(), TankParams(orifice_m2=2.2e-5)
    h0 = 0.2
    plant = Tank(plant_p, h0_m=h0)
    model = tank_prediction_model(model_p, Ts_s=4.0, n_substeps=2, h0_m=h0)
    cfg = NEPSACConfig(horizons=Horizons(1, 20, 2), lam=0.01, constraints=Constraints(u_min=0, u_max=10),
                       tol_u=1e-7, ref_alpha=0.5)
    ctl = NEPSAC(model, cfg, u0=model_p.steady_state_input_V(h0))
    y = plant.output()["tank.h[cm]"]
    for _ in range(110):
        x, t = ctl.x.copy(), ctl.t
        res = ctl.step(y, 40.0)
        _check_step(res, model, x, t, cfg)
        assert 0.0 <= res.u <= 10.0
        y = plant.step(4.0, {"tank.u[V]": res.u})["tank.h[cm]"]
    assert y == pytest.approx(40.0, abs=0.05)
    assert res.u == pytest.approx(plant_p.steady_state_input_V(0.40), rel=2e-3)


def _wild_narx():
    # y(t+1) = 0.5 y(t) + 2 sin(3 u(t)): Gauss–Newton steps overshoot the nearest minimum
    return narx_model(lambda y, u, p: 0.5 * y[0] + 2.0 * np.sin(3.0 * u[0]), 1, 1, 1.0, vectorized=True)


def _run_wild(cfg, steps=40, seed=0):
    rng = np.random.default_rng(seed)
    ctl = NEPSAC(_wild_narx(), cfg)
    out = []
    for k in range(steps):
        y = ctl.model.output(ctl.t, ctl.x) + 0.1 * rng.normal()
        x, t = ctl.x.copy(), ctl.t
        out.append((ctl.step(y, rng.uniform(-3.0, 3.0)), x, t))  # jumping set-points
    return ctl, out


def test_guard_holds_cost_where_unguarded_iteration_rises():
    hz = Horizons(1, 6, 2)
    raw = NEPSACConfig(horizons=hz, lam=1e-4, damping="identity", adapt=False, guard=False, max_iter=8)
    _, out_raw = _run_wild(raw)
    assert any(np.any(np.diff(r.cost_trace) > 0) for r, _, _ in out_raw)  # unguarded: rises happen
    guarded = NEPSACConfig(horizons=hz, lam=1e-4, damping="identity", adapt=False, guard=True, max_iter=8)
    ctl, out = _run_wild(guarded)
    assert any(r.guard_fired for r, _, _ in out)
    for r, x, t in out:
        _check_step(r, ctl.model, x, t, guarded)
    adaptive = NEPSACConfig(horizons=hz, lam=1e-4, damping="identity", adapt=True, guard=True, max_iter=25)
    ctl, out = _run_wild(adaptive)
    raised = [r for r, _, _ in out if not r.monotone]
    assert raised and all(np.max(r.lam_trace) > 1e-4 for r in raised)  # remark 5.2.1: λ ×10
    for r, x, t in out:
        _check_step(r, ctl.model, x, t, adaptive)


def test_budget_stops_with_best_iterate_and_flag():
    plant = _aircraft_after_takeoff()
    cfg = NEPSACConfig(horizons=Horizons(1, 100, 1), lam=0.1, adapt=False, constraints=Constraints(-100, 100),
                       tol_u=1e-9, ref_alpha=0.99, budget_ns=5_000_000)
    clock = CountingClock(tick_ns=1_000_000)  # every clock read costs 1 ms
    ctl = NEPSAC(aircraft_prediction_model(x0=plant.state), cfg, t0_s=8.0, clock_ns=clock)
    res = ctl.step(plant.output()["aircraft.z_e[m]"], 60.0)
    assert res.budget_exhausted and not res.converged
    assert res.elapsed_ns is not None and res.elapsed_ns <= cfg.budget_ns + 2 * clock.tick_ns
    assert math.isfinite(res.u) and res.cost == min(res.cost_trace) <= res.cost_trace[0]
    # without the budget the same sample needs more iterations
    free = NEPSAC(aircraft_prediction_model(x0=plant.state),
                  NEPSACConfig(**{**cfg.__dict__, "budget_ns": None}), t0_s=8.0)
    assert free.step(plant.output()["aircraft.z_e[m]"], 60.0).iterations > res.iterations


def test_iteration_cap_is_reported_not_hidden():
    plant = _aircraft_after_takeoff()
    cfg = NEPSACConfig(horizons=Horizons(1, 100, 1), lam=0.1, constraints=Constraints(-100, 100), tol_u=1e-9,
                       ref_alpha=0.99, max_iter=2)
    ctl = NEPSAC(aircraft_prediction_model(x0=plant.state), cfg, t0_s=8.0)
    res = ctl.step(plant.output()["aircraft.z_e[m]"], 60.0)
    assert res.iteration_cap_hit and not res.converged and res.iterations == 2


# -- never NaN -----------------------------------------------------------------------------
def test_never_returns_nan():
    hz = Horizons(1, 8, 2)
    cfg = NEPSACConfig(horizons=hz, lam=0.01, constraints=Constraints(u_min=-2, u_max=2))

    def fy_sqrt(y, u, p):  # NaN for negative inputs, inf beyond 1.5
        v = 0.7 * y[0] + np.sqrt(u[0] + 0.05)
        return np.where(u[0] > 1.5, np.inf, v)

    ctl = NEPSAC(narx_model(fy_sqrt, 1, 1, 1.0, vectorized=True, u0=0.5, y0=1.0), cfg, u0=0.5)
    for w in (-5.0, 50.0, 1.0, float("nan")):
        res = ctl.step(1.0, w if math.isfinite(w) else 0.0)
        assert math.isfinite(res.u) and -2 <= res.u <= 2
    res = ctl.step(float("nan"), 1.0)
    assert res.bad_measurement and math.isfinite(res.u)
    res = ctl.step(float("inf"), 1.0)
    assert res.bad_measurement and math.isfinite(res.u)

    class Boom:
        calls = 0

    def fy_raise(y, u, p):
        Boom.calls += 1
        if Boom.calls > 3:
            raise RuntimeError("solver blew up")
        return 0.9 * y[0] + u[0]

    ctl = NEPSAC(narx_model(fy_raise, 1, 1, 1.0, vectorized=True), NEPSACConfig(horizons=Horizons(1, 2, 1)), u0=0.3)
    res = ctl.step(0.0, 1.0)
    assert res.model_failed and res.u == 0.3 and "blew up" in res.error


# -- acceptance 6: bad input ---------------------------------------------------------------
def _lin():
    return from_iomodel(IOModel(A=[1, -0.8], B=[0, 1.0]))


@pytest.mark.parametrize("kwargs,name", [
    ({"lam": 0.0}, "lam"), ({"lam": -1.0}, "lam"), ({"lam": float("nan")}, "lam"),
    ({"max_iter": 0}, "max_iter"), ({"tol_u": 0.0}, "tol_u"), ({"penalty": "delta_u", "rho": 1.0}, "delta_u"),
    ({"penalty": "u"}, "rho"), ({"lam_up": 1.0}, "lam_up"), ({"budget_ns": -5}, "budget_ns"),
    ({"damping": "bogus"}, "damping"),
])
def test_bad_config_names_the_parameter(kwargs, name):
    with pytest.raises(ModelError, match=name):
        NEPSACConfig(**kwargs)


@pytest.mark.parametrize("kw,name", [({"N1": 5, "N2": 3}, "N1"), ({"Nu": 6, "N2": 5}, "Nu"), ({"N2": 0}, "N2")])
def test_bad_horizons_name_the_parameter(kw, name):
    with pytest.raises(ModelError, match=name):
        NEPSACConfig(horizons=Horizons(**kw))


def test_rank_deficient_g_is_an_error_at_configure_and_flagged_at_run_time():
    dead = narx_model(lambda y, u, p: 0.5 * y[0] + 0.0 * u[0], 1, 1, 1.0, vectorized=True)
    with pytest.raises(ModelError, match="G matrix is rank deficient"):
        NEPSAC(dead, NEPSACConfig(horizons=Horizons(1, 5, 1)))
    # delay 3 and N2 = 3: only the first of Nu = 2 moves reaches the window
    delayed = from_iomodel(IOModel(A=[1, -0.5], B=[0, 1.0], delay=2))
    with pytest.raises(ModelError, match="rank 1 < Nu = 2"):
        NEPSAC(delayed, NEPSACConfig(horizons=Horizons(1, 3, 2)))
    # input acts only while y < 1: above it G vanishes; NEPSAC flags it and stays finite
    gated = narx_model(lambda y, u, p: 0.9 * y[0] + np.where(y[0] < 1.0, u[0], 0.0), 1, 1, 1.0, vectorized=True)
    ctl = NEPSAC(gated, NEPSACConfig(horizons=Horizons(1, 4, 1), constraints=Constraints(-1, 1)))
    ctl.set_state([3.0])
    res = ctl.step(3.0, 0.0)
    assert res.rank_deficient and math.isfinite(res.u)


def test_budget_needs_a_clock_and_models_need_no_feedthrough():
    with pytest.raises(ModelError, match="clock_ns"):
        NEPSAC(_lin(), NEPSACConfig(budget_ns=1_000_000))
    with pytest.raises(ModelError, match="feedthrough"):
        DiscreteModel(lambda t, x, u, p: x, lambda t, x, u, p: x[0] + u[0], [0.0], 1.0)


# -- the models and plants -----------------------------------------------------------------
def test_from_iomodel_and_narx_match_polynomial_simulation():
    m = IOModel(A=[1, -1.4, 0.6], B=[0, 0.3, 0.2], delay=2)
    nm = from_iomodel(m)
    u = np.random.default_rng(3).normal(size=30)
    y_ref, _, _ = m.simulate(np.concatenate([u, [0.0]]))
    np.testing.assert_allclose(nm.simulate(0.0, nm.x0, u), y_ref[1:], atol=1e-13)
    # the same model written as a non-vectorised NARX callable gives the same numbers
    a, b = m.A[1:], m.Bd[1:]
    nm2 = narx_model(lambda y, uu, p: -a @ y + b @ uu, 2, len(b), 1.0)
    np.testing.assert_allclose(nm2.simulate(0.0, nm2.x0, np.vstack([u, -u])), np.vstack([y_ref[1:], -y_ref[1:]]),
                               atol=1e-13)


def test_continuous_model_rk4_matches_exact_zoh():
    # ẋ = −2x + u: exact ZOH x(k+1) = e^{−2T} x + (1 − e^{−2T})/2 u; RK4 is 4th order
    u = np.sin(np.arange(50) * 0.3)
    a = math.exp(-0.2)
    x, ref = 1.0, []
    for v in u:
        x = a * x + (1 - a) / 2 * v
        ref.append(x)
    errs = []
    for n in (2, 4, 8):
        m = ContinuousModel(lambda t, x, u, p: -2.0 * x + u, lambda t, x, u, p: x[0], [1.0], 0.1, n_substeps=n)
        errs.append(float(np.max(np.abs(m.simulate(0.0, m.x0, u) - ref))))
    assert errs[1] < 5e-8
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(12 < r < 20 for r in ratios), ratios  # halving h divides the error by 2⁴


def test_aircraft_takeoff_matches_closed_form():
    """M = 0, θ = 0: ẍ_b = F_x/m, z̈_e = (F_z − mg)/m with F_z the saturated lift ramp."""
    p = AircraftParams()
    plant = _aircraft_after_takeoff(8.0)
    t1 = p.m_kg * p.g_m_s2 / p.F_x_N  # lift exceeds the weight
    t2 = p.lift_max_N / p.F_x_N  # lift saturates
    a_max = (p.lift_max_N - p.m_kg * p.g_m_s2) / p.m_kg
    T = 8.0
    # z = ∫∫ (F_x t − mg)/m on [t1, t2], then a_max
    v2 = p.F_x_N / (2 * p.m_kg) * (t2 - t1) ** 2
    z2 = p.F_x_N / (6 * p.m_kg) * (t2 - t1) ** 3
    z_T = z2 + v2 * (T - t2) + 0.5 * a_max * (T - t2) ** 2
    out = plant.output()
    assert out["aircraft.z_e[m]"] == pytest.approx(z_T, rel=1e-4)  # the kink at t1 costs O(h²) locally
    assert out["aircraft.xb_dot[m/s]"] == pytest.approx(p.F_x_N / p.m_kg * T, rel=1e-12)
    assert out["aircraft.zb_dot[m/s]"] == pytest.approx(v2 + a_max * (T - t2), rel=1e-4)


def test_aircraft_body_axes_equal_earth_axis_form():
    """Integrating the earth-axis reduction z̈_e = (F_z cos θ − F_x sin θ)/m − g,
    ẍ_e = (F_x cos θ + F_z sin θ)/m with scipy's DOP853 gives the plant's trajectory."""
    p = AircraftParams()
    plant = _aircraft_after_takeoff(8.0)
    ub, wb, th, q, Tl, xe, ze = plant.state
    c, s = math.cos(th), math.sin(th)
    y = np.array([xe, ze, ub * c + wb * s, wb * c - ub * s, th, q])
    Fz = min(max(Tl, 0), p.lift_max_N)  # saturated after the take-off
    moments = 60.0 * np.sin(0.7 * 0.05 * np.arange(100))  # 5 s, M held over each 50 ms
    z_plant, z_ref = [], []
    for M in moments:
        z_plant.append(plant.step(0.05, {"aircraft.M[N*m]": float(M), **F_X})["aircraft.z_e[m]"])

        def rhs(t, y, M=M):
            th = y[4]
            return [y[2], y[3], (p.F_x_N * math.cos(th) + Fz * math.sin(th)) / p.m_kg,
                    (Fz * math.cos(th) - p.F_x_N * math.sin(th)) / p.m_kg - p.g_m_s2, y[5], M / p.Iyy_kg_m2]

        y = solve_ivp(rhs, (0.0, 0.05), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        z_ref.append(y[1])
    np.testing.assert_allclose(z_plant, z_ref, atol=1e-7)
    assert abs(z_plant[-1] - z_plant[0]) > 10.0  # the check is not vacuous: it climbed


def test_aircraft_prediction_models_agree_with_plant():
    plant = _aircraft_after_takeoff(8.0)
    x = plant.state
    U = np.vstack([np.full(100, 37.0), np.linspace(-100, 100, 100)])
    fast = aircraft_prediction_model().simulate(8.0, x, U)
    generic = aircraft_generic_model().simulate(8.0, x, U)
    np.testing.assert_allclose(fast, generic, atol=1e-9)
    z = [plant.step(0.05, {"aircraft.M[N*m]": 37.0, **F_X})["aircraft.z_e[m]"] for _ in range(100)]
    np.testing.assert_allclose(fast[0], z, atol=1e-5)  # one RK4 step per 50 ms vs ten of 5 ms


def test_tank_known_steady_state_and_time_constant():
    p = TankParams()
    h0 = 0.3
    u0 = p.steady_state_input_V(h0)
    plant = Tank(p, h0_m=h0)
    assert plant.step(100.0, {"tank.u[V]": u0})["tank.h[cm]"] == pytest.approx(30.0, rel=1e-9)
    du = 0.01 * u0  # small step: first-order lag with τ and gain of the linearisation
    tau, K = p.time_constant_s(h0), p.linear_gain_m_per_V(h0)
    h_tau = plant.step(round(tau / 0.05) * 0.05, {"tank.u[V]": u0 + du})["tank.h[cm]"] / 100
    assert h_tau - h0 == pytest.approx(K * du * (1 - math.exp(-1)), rel=0.02)
    h_inf = plant.step(20 * round(tau), {"tank.u[V]": u0 + du})["tank.h[cm]"] / 100
    assert h_inf == pytest.approx(p.steady_state_level_m(u0 + du), rel=1e-6)


def test_reference_trajectory_is_epsacs():
    r = reference_trajectory(0.0, 1.0, Horizons(1, 5, 1), 0.5)
    np.testing.assert_allclose(r, 1 - 0.5 ** np.arange(1, 6))
