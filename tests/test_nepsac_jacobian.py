"""NEPSAC with a held Jacobian (section 5.3: G "re-computed at certain operating points") and
the materiality threshold of the monotone-cost judgement (issue 12).

Checked against second computations: the refresh schedule against the configuration, the
held-G fixed point against the gradient of the true cost obtained by re-simulating the model,
and the monotone flag against a recount from the reported cost traces.
"""

from __future__ import annotations

import numpy as np
import pytest

from plants.aircraft import Aircraft, AircraftParams, aircraft_prediction_model
from plants.test_plants import Tank, TankParams, tank_prediction_model
from rtctl.control.linear.epsac import Constraints, Horizons
from rtctl.control.nonlinear.nepsac import NEPSAC, Damping, GUpdate, NEPSACConfig
from rtctl.errors import ModelError

HZ = Horizons(1, 10, 1)


def _tank_loop(cfg: NEPSACConfig, setpoints, h0_m: float = 0.05):
    params = TankParams()
    plant = Tank(params, dt_s=2.0, h0_m=h0_m)
    ctl = NEPSAC(tank_prediction_model(params, h0_m=h0_m), cfg)
    steps = []
    y = plant.output()["tank.h[cm]"]
    for w in setpoints:
        res = ctl.step(y, w)
        steps.append(res)
        y = plant.step(2.0, {"tank.u[V]": res.u})["tank.h[cm]"]
    return ctl, steps


def test_held_jacobian_follows_its_refresh_schedule():
    cfg = NEPSACConfig(horizons=HZ, lam=0.1, damping=Damping.IDENTITY, g_update=GUpdate.HELD, g_refresh_samples=5,
                       constraints=Constraints(u_min=0.0, u_max=10.0))
    ctl, steps = _tank_loop(cfg, [10.0] * 12)
    assert [s.G_refreshed for s in steps] == [k % 5 == 0 for k in range(12)]
    for k, s in enumerate(steps):  # between refreshes the very same G is used
        np.testing.assert_array_equal(s.G, steps[k - k % 5].G)
    assert not np.allclose(steps[0].G, steps[5].G)  # the operating point did move: G differs
    ctl.invalidate_jacobian()
    assert ctl.step(10.0, 10.0).G_refreshed


def test_held_jacobian_refreshes_when_the_input_moves():
    cfg = NEPSACConfig(horizons=HZ, lam=0.1, damping=Damping.IDENTITY, g_update=GUpdate.HELD, g_refresh_du=0.5,
                       constraints=Constraints(u_min=0.0, u_max=10.0))
    _, steps = _tank_loop(cfg, [10.0] * 15)
    u = np.array([s.U_init[0] for s in steps])  # u(t-1) at each sample (the warm start)
    u_G = u[0]
    for s, up in zip(steps[1:], u[1:]):
        assert s.G_refreshed == (abs(up - u_G) > 0.5)
        if s.G_refreshed:
            u_G = up
    assert any(s.G_refreshed for s in steps[1:])


def _true_gradient(ctl_model, x, t, res, hz, h: float = 1e-4) -> float:
    """dV/du of the true Nu = 1 cost V(u) = Σ (r − ŷ(u) − n)² by central differences."""
    def V(u):
        Y = ctl_model.simulate(t, x, np.full((1, hz.N2), u)).reshape(-1) + res.n
        e = res.r - Y[hz.N1 - 1:hz.N2]
        return float(e @ e)
    u = float(res.U[0])
    return (V(u + h) - V(u - h)) / (2 * h)


def test_held_jacobian_converges_to_its_own_stationary_point_not_the_optimum():
    """With Nu = 1, no constraints and δu → 0 at convergence, eq. 5.8 leaves G_heldᵀ(R − Ȳ) = 0
    at the held G; the gradient of the true cost there is not zero — while the per-iteration
    Jacobian converges to a true stationary point. Both gradients come from re-simulating."""
    base = dict(horizons=HZ, lam=0.1, damping=Damping.IDENTITY, tol_u=1e-9, max_iter=200, solver="unconstrained",
                adapt=False, guard=False)
    params = TankParams()
    plant = Tank(params, dt_s=2.0, h0_m=0.02)
    held = NEPSAC(tank_prediction_model(params, h0_m=0.02), NEPSACConfig(**base, g_update=GUpdate.HELD))
    y = plant.output()["tank.h[cm]"]
    for _ in range(25):  # G computed at 2 cm, then the level rises towards 15 cm
        res = held.step(y, 15.0)
        y = plant.step(2.0, {"tank.u[V]": res.u})["tank.h[cm]"]
    x, t = held.x.copy(), held.t
    res = held.step(y, 40.0)
    assert res.converged and not res.G_refreshed
    # the iteration's limit is its last iterate (the reported input is the cheapest iterate)
    u_fix = float(res.iterates[-1][0])
    y_fix = held.model.simulate(t, x, np.full((1, HZ.N2), u_fix)).reshape(-1)[HZ.N1 - 1:HZ.N2] + res.n
    stat = float(res.G[:, 0] @ (res.r - y_fix))
    scale = float(np.linalg.norm(res.G) * np.linalg.norm(res.r - y_fix))
    assert abs(stat) <= 1e-6 * scale
    fix = type(res)(**{**res.__dict__, "U": np.array([u_fix])})
    g_true = _true_gradient(held.model, x, t, fix, HZ)
    # the same sample with the Jacobian recomputed at every iterate: a true stationary point
    fresh = NEPSAC(tank_prediction_model(params, h0_m=0.02), NEPSACConfig(**base))
    fresh.x, fresh.t, fresh.u_prev, fresh.U_prev = x.copy(), t, held.u_prev, held.U_prev.copy()
    fresh._n[:], fresh._e[:] = held._n, held._e
    ref = fresh.step(y, 40.0)
    assert ref.converged
    g_ref = _true_gradient(fresh.model, x, t, ref, HZ)
    assert abs(g_ref) < 1e-3 * abs(g_true), (g_ref, g_true)
    assert abs(u_fix - float(ref.U[0])) > 1e-3


def test_monotone_flag_counts_only_material_rises():
    """Raw (unguarded, no adaptation) iterations with a held G on the aircraft: the reported
    monotone flag equals a recount from the cost trace, with and without the materiality
    threshold, and the threshold does forgive some rises (the test can fail both ways)."""
    params = AircraftParams(F_x_N=3000.0)
    flags = {}
    for rise_tol in (0.0, 0.05):
        cfg = NEPSACConfig(horizons=Horizons(1, 100, 1), lam=0.1, damping=Damping.IDENTITY, adapt=False, guard=False,
                           constraints=Constraints(u_min=-100.0, u_max=100.0), ref_alpha=0.99, tol_u=1e-4, max_iter=30,
                           g_update=GUpdate.HELD, rise_tol=rise_tol)
        p = Aircraft(params)
        for _ in range(160):  # take-off at M = 0 until 8 s
            p.step(0.05, {"aircraft.M[N*m]": 0.0, "aircraft.F_x[N]": params.F_x_N})
        ctl = NEPSAC(aircraft_prediction_model(params, 0.05, x0=p.state), cfg, t0_s=8.0)
        got, want = [], []
        for _ in range(40):
            res = ctl.step(p.output()["aircraft.z_e[m]"], 60.0)
            V = res.cost_trace  # unguarded: every trial is accepted, V[0] the initial base
            rises = [V[k + 1] > V[k] + max(cfg.cost_rtol * abs(V[k]), rise_tol * (V[0] - V[k])) for k in range(len(V) - 1)]
            got.append(res.monotone)
            want.append(not any(rises))
            p.step(0.05, {"aircraft.M[N*m]": res.u, "aircraft.F_x[N]": params.F_x_N})
        assert got == want
        flags[rise_tol] = np.array(got)
    assert np.all(flags[0.05] >= flags[0.0]) and flags[0.05].sum() > flags[0.0].sum()


def test_held_jacobian_options_are_validated():
    with pytest.raises(ModelError, match="only apply to g_update='held'"):
        NEPSACConfig(g_refresh_samples=5)
    with pytest.raises(ModelError, match="g_refresh_samples"):
        NEPSACConfig(g_update=GUpdate.HELD, g_refresh_samples=0)
    with pytest.raises(ModelError, match="g_refresh_du"):
        NEPSACConfig(g_update=GUpdate.HELD, g_refresh_du=-1.0)
    with pytest.raises(ModelError, match="rise_tol"):
        NEPSACConfig(rise_tol=-0.1)
    # the defaults are those of the other controllers using NEPSAC (backward compatible)
    cfg = NEPSACConfig()
    assert cfg.g_update is GUpdate.EVERY_ITERATION and cfg.damping is Damping.DIAG and cfg.rise_tol == 0.0
