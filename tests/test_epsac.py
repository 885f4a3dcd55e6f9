"""Acceptance 3: EPSAC predictions = simulation; OSQP = active set; closed-loop MSD constraints."""

import numpy as np
import pytest

from plants.msd import MSDDiscrete
from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Horizons, Penalty, build_qp, g_matrix
from rtctl.control.models.iomodel import IOModel
from rtctl.control.qp import ActiveSetQP, OSQPBackend, solve_unconstrained
from rtctl.errors import ModelError

MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, D=[1, -1], Ts_s=0.01, u_unit="N", y_unit="mm")
MSD_CONS = Constraints(u_min=-1, u_max=1, y_min=-2, y_max=2)


def _drive(ctrl: EPSAC, model: IOModel, u, e):
    """Feed EPSAC's memory with a model-generated history (u, e) up to the last sample."""
    y, _, _ = model.simulate(u, e)
    for t in range(len(u) - 1):
        yhat, n, e_hat = ctrl.disturbance_update(y[t])
        ctrl.commit(u[t], yhat, n, e_hat)
    return y


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("Nu", [1, 3])
def test_predictions_equal_direct_simulation(seed, Nu):
    rng = np.random.default_rng(seed)
    model = IOModel(A=[1, -1.4, 0.6], B=[0, 0.3, 0.2], C=[1, 0.5], D=[1, -0.8], delay=seed % 3)
    hz = Horizons(N1=1, N2=12, Nu=Nu)
    ctrl = EPSAC(model, EPSACConfig(horizons=hz, solver="unconstrained"))
    T = 60
    u, e = rng.normal(size=T), 0.2 * rng.normal(size=T)
    y = _drive(ctrl, model, u, e)
    t = T - 1
    yhat, n, e_hat = ctrl.disturbance_update(y[t])
    u_base = np.full(hz.N2, u[t - 1]) + rng.normal(size=hz.N2)
    y_base = ctrl.base_response(yhat, n, e_hat, u_base)
    dU = rng.normal(size=Nu)
    y_pred = y_base + g_matrix(model, Horizons(1, hz.N2, Nu)) @ dU
    # direct simulation: same past, future input u_base + δU (last move held), future e = 0
    u_future = u_base.copy()
    u_future[:Nu] += dU
    u_future[Nu:] += dU[-1]
    u_all = np.concatenate([u[:t], u_future, [0.0]])
    e_all = np.concatenate([e[: t + 1], np.zeros(hz.N2)])
    y_sim, _, _ = model.simulate(u_all, e_all)
    np.testing.assert_allclose(y_pred, y_sim[t + 1 : t + 1 + hz.N2], atol=1e-9, rtol=0)


def test_osqp_and_active_set_agree_on_1000_feasible_states():
    rng = np.random.default_rng(42)
    osqp_b, act = OSQPBackend(), ActiveSetQP()
    checked, worst, active_cases = 0, 0.0, 0
    configs = [
        EPSACConfig(horizons=Horizons(1, 8, Nu), penalty=pen, lam=lam, constraints=MSD_CONS)
        for Nu, pen, lam in ((1, "none", 0.0), (2, "increment", 0.05), (3, "u", 0.01), (3, "delta_u", 0.1))
    ]
    Gs = [g_matrix(MSD, c.horizons) for c in configs]
    while checked < 1000:
        i = checked % len(configs)
        cfg, G = configs[i], Gs[i]
        y_base = rng.uniform(-2.5, 2.5) + np.cumsum(rng.normal(0, 0.1, cfg.horizons.n_pred))
        u_prev = rng.uniform(-1, 1)
        u_base = np.full(cfg.horizons.Nu, u_prev)
        r = np.full(cfg.horizons.n_pred, rng.uniform(-3, 3))
        qp = build_qp(G, y_base, r, u_base, u_prev, cfg)
        a = act.solve(qp.H, qp.f, qp.M, qp.N)
        o = osqp_b.solve(qp.H, qp.f, qp.M, qp.N)
        assert a.ok == o.ok, (a.status, o.status)
        if not a.ok:
            continue
        checked += 1
        active_cases += a.active.size > 0
        worst = max(worst, float(np.max(np.abs(a.x - o.x))))
        assert np.all(qp.M @ a.x <= qp.N + 1e-9)
    assert worst <= 1e-6
    assert active_cases > 200  # the constraints matter in a good share of the cases


def test_unconstrained_closed_form_is_the_minimiser():
    rng = np.random.default_rng(5)
    cfg = EPSACConfig(horizons=Horizons(2, 10, 3), penalty="increment", lam=0.3)
    G = g_matrix(MSD, cfg.horizons)
    qp = build_qp(G, rng.normal(size=9), rng.normal(size=9), np.zeros(3), 0.2, cfg)
    x = solve_unconstrained(qp.H, qp.f)
    cost = lambda z: 0.5 * z @ qp.H @ z + qp.f @ z  # noqa: E731
    for _ in range(50):
        assert cost(x) <= cost(x + 1e-3 * rng.normal(size=3))


def _closed_loop(solver: str, steps: int = 600):
    cfg = EPSACConfig(horizons=Horizons(1, 8, 1), constraints=MSD_CONS, solver=solver)
    ctrl = EPSAC(MSD, cfg)
    plant = MSDDiscrete()
    ys, us = [], []
    y = plant.output()["msd.y[mm]"]
    for t in range(steps):
        w = 1.5 if (t // 150) % 2 == 0 else -1.5
        n = 0.2 if 300 <= t < 450 else 0.0
        u = ctrl.step(y, w).u
        y = plant.step(0.01, {"msd.u[N]": u, "msd.n[mm]": n})["msd.y[mm]"]
        ys.append(y)
        us.append(u)
    return np.array(ys), np.array(us)


@pytest.mark.parametrize("solver", ["osqp", "active_set"])
def test_closed_loop_msd_respects_constraints_and_tracks(solver):
    ys, us = _closed_loop(solver)
    assert np.max(np.abs(us)) <= 1 + 1e-9
    assert np.max(np.abs(ys)) <= 2 + 1e-9
    # offset-free (C/D = 1/Δ) tracking before each set-point change, disturbance rejected
    assert abs(ys[149] - 1.5) < 1e-3 and abs(ys[299] + 1.5) < 1e-3 and abs(ys[449] - 1.5) < 1e-3


def test_both_solvers_give_the_same_closed_loop():
    y1, u1 = _closed_loop("osqp", 300)
    y2, u2 = _closed_loop("active_set", 300)
    assert np.max(np.abs(u1 - u2)) <= 1e-6


def test_bad_parameters_name_themselves():
    with pytest.raises(ModelError, match="Nu"):
        Horizons(N1=1, N2=4, Nu=5)
    with pytest.raises(ModelError, match="N1"):
        Horizons(N1=5, N2=4, Nu=1)
    with pytest.raises(ModelError, match="lam"):
        EPSACConfig(lam=-1.0)
    with pytest.raises(ModelError, match="u_min"):
        Constraints(u_min=2, u_max=1)
    with pytest.raises(ModelError, match="rank deficient"):
        # dead time 5 > N2: the inputs cannot reach the predicted outputs
        EPSAC(IOModel(A=[1, -0.5], B=[0, 1], delay=5), EPSACConfig(horizons=Horizons(1, 4, 2)))


def test_infeasible_qp_relaxes_outputs_and_reports_it():
    cfg = EPSACConfig(horizons=Horizons(1, 8, 1), constraints=MSD_CONS)
    ctrl = EPSAC(MSD, cfg)
    # an output far outside |y| <= 2 cannot be brought back inside within one sample
    step = ctrl.step(10.0, 0.0)
    assert step.relaxed and step.status.value == "infeasible"
    assert abs(step.u) <= 1 + 1e-9


@pytest.mark.parametrize("capture", ["capsys", "capfd"])
def test_osqp_prints_nothing(capture, request):
    # osqp 1.x prints a polishing line per solve; the backend must keep stdout clean
    cap = request.getfixturevalue(capture)
    o = OSQPBackend()
    for f in (np.ones(2), -np.ones(2) * 50):  # unconstrained optimum / active constraints
        assert o.solve(np.eye(2), f, np.eye(2), np.ones(2) * 5).ok
    assert cap.readouterr().out == ""


def _closed_loop_traj(make, steps: int = 600):
    ctrl = make()
    plant = MSDDiscrete()
    y = plant.output()["msd.y[mm]"]
    us, ys, bound = [], [], 0
    for t in range(steps):  # fast set-point swings near the output bounds + disturbance steps
        w = 1.95 if (t // 60) % 2 == 0 else -1.95
        n = 0.4 if 200 <= t < 400 else 0.0
        s = ctrl.step(y, w)
        bound += bool(abs(abs(s.u) - 1.0) < 1e-9 or np.any(np.abs(np.abs(s.y_pred) - 2.0) < 1e-7))
        y = plant.step(0.01, {"msd.u[N]": s.u, "msd.n[mm]": n})["msd.y[mm]"]
        us.append(s.u)
        ys.append(y)
    return np.array(us), np.array(ys), bound


def test_closed_loop_msd_unchanged_within_1e9_whichever_backend():
    """Issue 11: DAQP (default), OSQP, the active set, and the filtering reference path
    (lfilter + one-off OSQP, as before the step map) give the same closed loop."""
    from rtctl.control.linear.epsac_reference import FilteringEPSAC

    cfg = lambda s: EPSACConfig(horizons=Horizons(1, 8, 1), constraints=MSD_CONS, solver=s)  # noqa: E731
    runs = {s: _closed_loop_traj(lambda s=s: EPSAC(MSD, cfg(s))) for s in ("daqp", "osqp", "active_set")}
    runs["filtering+osqp"] = _closed_loop_traj(lambda: FilteringEPSAC(MSD, cfg("osqp")))
    u0, y0, bound = runs["daqp"]
    assert bound > 50  # constraints are active in a good share of the steps
    for name, (u, y, _) in runs.items():
        print(f"\nclosed-loop MSD, {name} vs daqp ({bound} of 600 steps at a bound): "
              f"max|du| {np.max(np.abs(u - u0)):.3g}, max|dy| {np.max(np.abs(y - y0)):.3g}")
        assert np.max(np.abs(u - u0)) <= 1e-9, name
        assert np.max(np.abs(y - y0)) <= 1e-9, name


def test_default_solver_is_daqp_and_warm_up_leaves_no_trace():
    cfg = EPSACConfig(horizons=Horizons(1, 8, 1), constraints=MSD_CONS)
    assert cfg.solver.value == "daqp"
    warm, cold = EPSAC(MSD, cfg), EPSAC(MSD, cfg)
    warm.warm_up()
    np.testing.assert_array_equal(warm.mem.z, cold.mem.z)
    for y, w in ((0.0, 1.5), (0.3, 1.5), (1.9, -1.5), (10.0, 0.0)):
        a, b = warm.step(y, w), cold.step(y, w)
        assert abs(a.u - b.u) <= 1e-12 and a.relaxed == b.relaxed
