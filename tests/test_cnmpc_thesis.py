"""The thesis-reading CNMPC (``CNMPCConfig(variant="thesis")``, issue 21 hydrostat item 5).

Section 6.2.1: multivariable NEPSAC iterates (6.10) within the sample "until δu converges to
0", each step under constraints a QP. Checked here:

* the QP step (DAQP and OSQP) equals the closed form (scalar division / Cramer) where no bound
  is active, and satisfies the KKT conditions of the box QP where one is;
* the variant's converged solution at a sample equals two other computations of the same
  fixed point: the existing LM CNMPC iterated to convergence (no iteration cap in effect), and
  an independent bounded minimisation of the nonlinear cost V(U) (6.11) by L-BFGS-B;
* its stopping rule: |δ| ≤ tol_u when converged, ``cap_hit`` when the safety cap stopped it;
* bad options are refused naming the key.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from plants.hydrostat import BAR_TO_PA, Hydrostat, HydrostatParams
from rtctl.apps.hydrostat.reduced_model import HydrostatModel
from rtctl.control.distributed.cnmpc import CentralNEPSAC, CNMPCConfig
from rtctl.control.distributed.plantwide import SampleContext, lm_step, references
from rtctl.control.distributed.qp_step import qp_lm_step
from rtctl.errors import ModelError

P = HydrostatParams()
U_MIN, U_MAX = 12.0, 100.0


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_qp_step_equals_the_closed_form_where_no_bound_is_active(solver, n):
    rng = np.random.default_rng(100 + n)
    for _ in range(20):
        G = rng.normal(size=(10, n)) * rng.uniform(0.1, 5.0)
        e = rng.normal(size=10) * 3.0
        lam = float(rng.uniform(0.1, 20.0))
        x_free = np.linalg.solve(G.T @ G + lam * np.eye(n), G.T @ e)
        lo, hi = x_free - 1.0 - np.abs(x_free), x_free + 1.0 + np.abs(x_free)  # the box is inactive
        closed, ok_c = lm_step(G, e, lam, lo, hi)
        qp, ok_q = qp_lm_step(G, e, lam, lo, hi, solver)
        assert ok_c and ok_q
        np.testing.assert_allclose(qp, closed, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_qp_step_satisfies_the_box_kkt_conditions_where_a_bound_is_active(solver):
    rng = np.random.default_rng(7)
    active_seen = 0
    for _ in range(30):
        G = rng.normal(size=(10, 2))
        e = rng.normal(size=10) * 5.0
        lam = 1.0
        x_free = np.linalg.solve(G.T @ G + lam * np.eye(2), G.T @ e)
        lo, hi = -0.3 * np.abs(x_free), 0.3 * np.abs(x_free) + 1e-3  # the free optimum is outside
        x, ok = qp_lm_step(G, e, lam, lo, hi, solver)
        assert ok and np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        grad = 2.0 * ((G.T @ G + lam * np.eye(2)) @ x - G.T @ e)  # of ‖e − Gδ‖² + λ‖δ‖²
        at_lo, at_hi = np.isclose(x, lo, atol=1e-7), np.isclose(x, hi, atol=1e-7)
        active_seen += int(np.any(at_lo | at_hi))
        scale = 1e-5 * (1.0 + np.abs(G.T @ e).max())
        assert np.all(np.abs(grad[~(at_lo | at_hi)]) <= scale)
        assert np.all(grad[at_lo] >= -scale) and np.all(grad[at_hi] <= scale)
    assert active_seen == 30


def _measurements(plant):
    o = plant.output()
    y = [o["hydro.w1[rpm]"], o["hydro.w2[rpm]"]]
    d = [o["hydro.load1_meas[Nm]"], o["hydro.load2_meas[Nm]"], o["hydro.p_lp[bar]"] * BAR_TO_PA]
    return y, d


def _one_sample(cfg: CNMPCConfig, w):
    """A fresh controller's first sample at the plant's initial state, set-points ``w``."""
    plant = Hydrostat(P, noise_seed=3)
    y, d = _measurements(plant)
    cn = CentralNEPSAC(HydrostatModel(P), cfg, u_min=U_MIN, u_max=U_MAX, u0=[40.0, 40.0])
    return cn, cn.step(0, y, w, d), y, d


def _lbfgsb_minimum(cn: CentralNEPSAC, y, w, d, x_start) -> np.ndarray:
    """argmin V(U) over the stroke box by L-BFGS-B, V evaluated on the controller's model in the
    context of its first sample (the same disturbance estimate and references)."""
    yhat = cn.model.output(cn.x0)
    noise = np.asarray(y) - yhat
    hz = cn.cfg.horizons
    ctx = SampleContext(cn.x0.copy(), np.asarray(d, float), cn.theta0.copy(), np.repeat(noise[:, None], hz.N2, axis=1),
                        references(yhat + noise, np.asarray(w, float), hz, 0.0))

    def V(u):
        return float(cn.pred.cost(ctx, cn.pred.predict(ctx, u.reshape(1, 2, 1)))[0])

    res = minimize(V, x_start, method="L-BFGS-B", bounds=[(U_MIN, U_MAX)] * 2,
                   options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 2000})
    return res.x


@pytest.mark.parametrize("w", [(130.0, 110.0), (100.0, 300.0)])  # the second asks for more than the box allows
def test_converged_thesis_cnmpc_equals_the_fixed_point_of_the_iterated_lm_cnmpc(w):
    tol = 1e-6
    _, th, y, d = _one_sample(CNMPCConfig(variant="thesis", tol_u=tol, thesis_max_iter=20000), w)
    cn_lm, lm, _, _ = _one_sample(CNMPCConfig(variant="lm", tol_u=tol, max_iter=20000), w)
    assert th.converged and not th.cap_hit and not th.guard_fired
    assert lm.converged and lm.iterations < 20000
    assert th.iterations > 10  # the cap of the headline CNMPC would have stopped it
    np.testing.assert_allclose(th.moves, lm.moves, atol=1e-3)
    # an independent computation of the same fixed point: bounded minimisation of V(U)
    x_bfgs = _lbfgsb_minimum(cn_lm, y, w, d, np.array([40.0, 40.0]))
    np.testing.assert_allclose(th.moves[:, 0], x_bfgs, atol=2e-3)
    assert np.all(th.moves >= U_MIN) and np.all(th.moves <= U_MAX)
    if w[1] == 300.0:
        assert np.isclose(th.moves.min(), U_MIN) or np.isclose(th.moves.max(), U_MAX)  # a bound is active


def test_safety_cap_is_reported_when_it_stops_the_recursion():
    _, r, _, _ = _one_sample(CNMPCConfig(variant="thesis", thesis_max_iter=3), (130.0, 110.0))
    assert r.iterations == 3 and r.cap_hit and not r.converged
    _, r, _, _ = _one_sample(CNMPCConfig(variant="thesis", tol_u=1e-3), (130.0, 110.0))
    assert r.converged and not r.cap_hit and r.iterations < 1000
    # the lm variant reports its cap the same way
    _, r, _, _ = _one_sample(CNMPCConfig(), (130.0, 110.0))
    assert r.iterations == 10 and r.cap_hit


def test_thesis_cnmpc_tracks_in_closed_loop_without_hitting_its_cap():
    plant = Hydrostat(P, noise_seed=5)
    cn = CentralNEPSAC(HydrostatModel(P), CNMPCConfig(variant="thesis"), u_min=U_MIN, u_max=U_MAX, u0=[40.0, 40.0])
    w = (130.0, 110.0)
    for k in range(80):
        y, d = _measurements(plant)
        r = cn.step(k, y, w, d)
        assert not r.cap_hit and r.qp_failures == 0
        assert np.all(np.diff(r.cost_trace) <= 1e-9 * abs(r.cost_trace[0]))
        plant.step(0.1, {plant.in_stroke1: r.u[0], plant.in_stroke2: r.u[1], plant.in_load1: 20.0, plant.in_load2: 20.0})
    y, _ = _measurements(plant)
    assert np.max(np.abs(np.asarray(y) - w)) < 0.02 * 130.0


@pytest.mark.parametrize("key,value", [("variant", "exact"), ("qp_solver", "quadprog"), ("thesis_max_iter", 0)])
def test_bad_options_are_refused_naming_the_key(key, value):
    with pytest.raises(ModelError, match=key):
        CNMPCConfig(**{key: value})


def _cnmpc_scenario(**task_kw) -> dict:
    sp = [{"name": f"sp{i}", "type": "profile", "period_ms": 100.0, "output": f"sp.w{i}[rpm]", "times_s": [0.0, 1.0],
           "values": [105.0, v]} for i, v in ((1, 130.0), (2, 110.0))]
    loads = [{"name": f"l{i}", "type": "profile", "period_ms": 100.0, "output": f"hq.load{i}[Nm]", "times_s": [0.0],
              "values": [20.0]} for i in (1, 2)]
    task = {"name": "cq", "type": "hydro_cnmpc", "period_ms": 100.0, "plant": "hq",
            "setpoints": ["sp.w1[rpm]", "sp.w2[rpm]"], **task_kw}
    return {"scenario": {"name": "t", "duration_s": 4.0, "clock": "sim", "tick_ms": 100.0},
            "plant": [{"name": "hq", "model": "hydrostat", "period_ms": 100.0,
                       "params": {"signal_prefix": "hq", "noise_seed": 1}}],
            "task": [*sp, *loads, task]}


def test_thesis_cnmpc_task_runs_and_records_iterations_and_cap_hits(tmp_path):
    from rtctl.rig.run import run_scenario
    from rtctl.rig.scenario import parse_scenario
    from rtctl.runtime.recorder import load_run

    res = run_scenario(parse_scenario(_cnmpc_scenario(cnmpc_variant="thesis", thesis_max_iter=12), "t.toml"), clock="sim",
                       run_dir=tmp_path / "run")
    assert res.ok
    data = load_run(res.result.run_dir)
    its = data.signal("cq.iterations[1]")[1]
    cap = data.signal("cq.cap_hit[1]")[1]
    conv = data.signal("cq.converged[1]")[1]
    assert np.all(its <= 12) and its.max() == 12
    assert np.array_equal(cap == 1, (its == 12) & (conv == 0))  # a cap hit is exactly a stop at the cap unconverged


@pytest.mark.parametrize("key,value", [("cnmpc_variant", "exact"), ("qp_solver", "quadprog")])
def test_bad_thesis_cnmpc_task_settings_are_config_errors_naming_the_key(key, value):
    from rtctl.errors import ConfigError
    from rtctl.rig.scenario import parse_scenario

    with pytest.raises(ConfigError, match=key):
        parse_scenario(_cnmpc_scenario(**{key: value}), "bad.toml")
