"""The optimised DNMPC / CNMPC code paths against the code before them (issue 21, cost item).

The oracle is ``tests/hydro_reference_impl.py``, the predictor, LM step, both controllers and
the controllers' scalar RK4 as they were, copied verbatim. Both are fed the same
measurements, sample by sample, and must give the same inputs, costs and iterations — to
rounding (in practice to the last bit). CNMPC's reuse of the accepted candidate as the next
iterate's base must change nothing but the number of simulated trajectories.
"""

from __future__ import annotations

import numpy as np
import pytest

import hydro_reference_impl as ref
from plants.hydrostat import BAR_TO_PA, Hydrostat, HydrostatParams
from plants.hydrostat_chain import ChainParams, chain_model
from rtctl.apps.hydrostat.reduced_model import HydrostatModel
from rtctl.apps.hydrostat.scaling import SimulationCounter
from rtctl.control.distributed.cnmpc import CentralNEPSAC, CNMPCConfig
from rtctl.control.distributed.dnmpc import DNMPCConfig, SequentialDNMPC
from rtctl.control.distributed.plantwide import lm_step

lm_step_reference = ref.lm_step  # the plain numpy form, before the fast paths

P = HydrostatParams()
TIGHT = dict(rtol=1e-12, atol=1e-12)
ROUNDING = dict(rtol=1e-9, atol=1e-9)  # CNMPC's 2×2 solve: Cramer's rule instead of LU, δ differs in the last bits


def _setpoints(k):
    return (105.0, 105.0) if k < 20 else ((130.0, 110.0) if k < 90 else (100.0, 300.0))  # the last saturates


def _drivetrain_loop(n, step_new, step_old):
    """One plant driven by the new controller; both controllers get its measurements."""
    plant = Hydrostat(P, noise_seed=11)
    o = plant.output()
    for k in range(n):
        y = [o["hydro.w1[rpm]"], o["hydro.w2[rpm]"]]
        d = [o["hydro.load1_meas[Nm]"], o["hydro.load2_meas[Nm]"], o["hydro.p_lp[bar]"] * BAR_TO_PA]
        u = step_new(k, y, _setpoints(k), d)
        step_old(k, y, _setpoints(k), d)
        load = 30.0 if k >= 60 else 20.0
        o = plant.step(0.1, {plant.in_stroke1: u[0], plant.in_stroke2: u[1], plant.in_load1: load, plant.in_load2: 20.0})


@pytest.mark.parametrize("drop_window", [(0, 0), (40, 50)])
def test_dnmpc_agents_equal_the_previous_implementation_sample_by_sample(drop_window):
    new = SequentialDNMPC(HydrostatModel(P), DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1))
    old = ref.SequentialDNMPC(ref.ReferenceHydrostatModel(P), ref.DNMPCConfig(), u_min=12.0, u_max=100.0,
                              u0=[40.0, 40.0], param_owner=(0, 1))
    rows = []

    def drop(k):
        return (0, 1) if drop_window[0] <= k < drop_window[1] else ()

    def step_new(k, y, w, d):
        r = new.step(k, y, w, d, drop=drop(k))
        rows.append([list(r.u), [(s.own.V_before, s.own.V_after, s.own.frozen) for s in r.steps]])
        return r.u

    def step_old(k, y, w, d):
        r = old.step(k, y, w, d, drop=drop(k))
        rows[-1] += [list(r.u), [(s.own.V_before, s.own.V_after, s.own.frozen) for s in r.steps]]

    _drivetrain_loop(150, step_new, step_old)
    u_new = np.array([r[0] for r in rows])
    u_old = np.array([r[2] for r in rows])
    np.testing.assert_allclose(u_new, u_old, **TIGHT)
    np.testing.assert_allclose(np.array([r[1] for r in rows], dtype=float), np.array([r[3] for r in rows], dtype=float),
                               **TIGHT)
    assert np.ptp(u_new[:, 0]) > 5.0  # the loop did move (set-point changes, a saturating one, a load step)


@pytest.mark.parametrize("max_iter", [1, 10])
def test_cnmpc_equals_the_previous_implementation_with_one_base_simulation_fewer_per_accepted_step(max_iter):
    model = HydrostatModel(P)
    cnt = SimulationCounter(model)
    new = CentralNEPSAC(model, CNMPCConfig(max_iter=max_iter), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    old_model = ref.ReferenceHydrostatModel(P)
    cnt_old = SimulationCounter(old_model)
    old = ref.CentralNEPSAC(old_model, ref.CNMPCConfig(max_iter=max_iter), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    res = []

    def step_new(k, y, w, d):
        r = new.step(k, y, w, d)
        res.append([r, cnt.take()[0]])
        return r.u

    def step_old(k, y, w, d):
        res[-1] += [old.step(k, y, w, d), cnt_old.take()[0]]

    _drivetrain_loop(120, step_new, step_old)
    saved = 0
    for rn, cn_new, ro, cn_old in res:
        np.testing.assert_allclose(rn.moves, ro.moves, **ROUNDING)
        np.testing.assert_allclose(rn.cost_trace, ro.cost_trace, **ROUNDING)
        assert (rn.iterations, rn.converged, rn.guard_fired) == (ro.iterations, ro.converged, ro.guard_fired)
        # every iterate after an accepted candidate skips its base: one trajectory × N2 × n_x fewer
        accepted_then_iterated = min(len(rn.cost_trace) - 1, rn.iterations - 1)
        assert cn_old - cn_new == accepted_then_iterated * 5 * 3
        saved += accepted_then_iterated
    if max_iter > 1:
        assert saved > 100  # the reuse was exercised
    else:
        assert saved == 0  # one iteration: there is no next iterate to reuse a candidate in


def test_cnmpc_reuse_switch_changes_nothing_but_the_work():
    """``reuse_candidate=False`` is the old loop inside the new code; both give the same steps."""
    a = CentralNEPSAC(HydrostatModel(P), CNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    b = CentralNEPSAC(HydrostatModel(P), CNMPCConfig(reuse_candidate=False), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    sims = [0, 0]

    def step_new(k, y, w, d):
        r = a.step(k, y, w, d)
        sims[0] += r.simulations
        step_new.last = r
        return r.u

    def step_old(k, y, w, d):
        r = b.step(k, y, w, d)
        sims[1] += r.simulations
        assert np.array_equal(r.moves, step_new.last.moves) and np.array_equal(r.cost_trace, step_new.last.cost_trace)

    _drivetrain_loop(60, step_new, step_old)
    assert sims[0] == sims[1]  # same number of batched simulations, smaller first batches


def test_chain_controllers_equal_the_previous_implementation():
    """The vectorised numpy model path (the scaling study's chain), both controllers."""
    M = 3
    p = ChainParams(M)
    mk = lambda: chain_model(p)  # noqa: E731
    plant = chain_model(p, n_substeps=16)
    dn_new = SequentialDNMPC(mk(), DNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    dn_old = ref.SequentialDNMPC(mk(), ref.DNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    cn_new = CentralNEPSAC(mk(), CNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    cn_old = ref.CentralNEPSAC(mk(), ref.CNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    x = plant.x0.copy()
    d = plant.d0
    y0 = plant.output(x)
    for k in range(25):
        y = plant.output(x)
        w = y0 + (np.array([10.0, -10.0, 10.0]) if k >= 3 else 0.0)
        a, b = dn_new.step(k, y, w, d), dn_old.step(k, y, w, d)
        np.testing.assert_allclose(a.u, b.u, **TIGHT)
        c, e = cn_new.step(k, y, w, d), cn_old.step(k, y, w, d)
        np.testing.assert_allclose(c.moves, e.moves, **ROUNDING)
        np.testing.assert_allclose(c.cost_trace, e.cost_trace, **ROUNDING)
        x = plant.advance(x, a.u, d)


def test_lm_step_fast_paths_equal_the_numpy_form():
    rng = np.random.default_rng(5)
    hits = {"inside": 0, "box": 0}
    for n in (1, 2):
        for _ in range(300):
            G = rng.normal(size=(10, n)) * rng.uniform(0.05, 30.0, n)
            e = rng.normal(size=10) * rng.uniform(0.1, 50.0)
            lam = 10 ** rng.uniform(-3, 2)
            lo, hi = -rng.uniform(0, 2, n), rng.uniform(0, 2, n)
            x, ok = lm_step(G, e, lam, lo, hi)
            xr, okr = lm_step_reference(G, e, lam, lo, hi)
            assert ok and okr
            np.testing.assert_allclose(x, xr, rtol=1e-9, atol=1e-10)
            hits["box" if np.any((xr <= lo + 1e-12) | (xr >= hi - 1e-12)) else "inside"] += 1
    assert min(hits.values()) > 50  # both the clipped/QP and the interior branches were compared


# ---------------------------------------------------------------------------------------
# issue 21, per-sample overhead (branch dnmpcfast21): the closed loops stay bit-identical
# ---------------------------------------------------------------------------------------

PROFILE_RPM = ((105.0, 105.0), (130.0, 110.0), (100.0, 120.0))  # measure_drivetrain's set-points


def _profile_setpoints(k):
    if k >= 270:
        return (100.0, 300.0)  # unreachable: the stroke saturates, the clipped LM step is exercised
    return PROFILE_RPM[(k // 100) % 3]


def _own_closed_loop(n, step, offset=0):
    """A controller on its own drivetrain (measure_drivetrain's plant and set-points from sample
    ``offset`` of its profile on, a load step at profile sample 150): applied inputs and true
    speeds, sample by sample."""
    plant = Hydrostat(P, noise_seed=7)
    o = plant.output()
    us, ws = [], []
    for k in range(n):
        y = [o["hydro.w1[rpm]"], o["hydro.w2[rpm]"]]
        d = [o["hydro.load1_meas[Nm]"], o["hydro.load2_meas[Nm]"], o["hydro.p_lp[bar]"] * BAR_TO_PA]
        u = [float(v) for v in step(k, y, _profile_setpoints(k + offset), d)]
        us.append(u)
        o = plant.step(0.1, {plant.in_stroke1: u[0], plant.in_stroke2: u[1], plant.in_load1: 30.0 if k + offset >= 150 else 20.0,
                             plant.in_load2: 20.0})
        ws.append([o["hydro.w1_true[rpm]"], o["hydro.w2_true[rpm]"]])
    return np.array(us), np.array(ws)


@pytest.mark.parametrize("drop_window", [(0, 0), (120, 135)])
def test_dnmpc_closed_loop_is_bit_identical_to_the_previous_implementation(drop_window):
    """Two drivetrains, one run by the current agents (measure_drivetrain's per-agent path,
    ``run_agent`` in order), one by the verbatim previous implementation (whose closed loop main
    at 89da1fa reproduced to the last bit): same inputs, speeds and agent costs, exactly."""
    new = SequentialDNMPC(HydrostatModel(P), DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1))
    old = ref.SequentialDNMPC(ref.ReferenceHydrostatModel(P), ref.DNMPCConfig(), u_min=12.0, u_max=100.0,
                              u0=[40.0, 40.0], param_owner=(0, 1))
    lost = drop_window[0] < drop_window[1]
    log = {"new": [], "old": []}

    def stepper(ctl, name):
        def step(k, y, w, d):
            if lost:  # the coordinator with dropped messages: every agent estimates the other
                r = ctl.step(k, y, w, d, drop=(0, 1) if drop_window[0] <= k < drop_window[1] else ())
                steps, u = r.steps, r.u
            else:
                steps = [ctl.run_agent(a, k, float(y[a]), w, d) for a in ctl.order]
                u = [ctl.agents[a].u_cur[a] for a in range(2)]
            log[name].append([(s.own.V_before, s.own.V_after, float(s.own.frozen), s.n, len(s.lost)) for s in steps])
            return u
        return step

    u_new, w_new = _own_closed_loop(300, stepper(new, "new"))
    u_old, w_old = _own_closed_loop(300, stepper(old, "old"))
    np.testing.assert_array_equal(u_new, u_old)
    np.testing.assert_array_equal(w_new, w_old)
    np.testing.assert_array_equal(np.array(log["new"]), np.array(log["old"]))
    # the comparison covered what the fast paths special-case
    assert np.any((u_new <= 12.0) | (u_new >= 100.0)) and np.ptp(u_new[:, 1]) > 10.0  # clipped steps, large moves
    assert (np.array(log["new"])[:, :, 4] > 0).any() == lost  # the estimates of lost neighbours ran


def _main_cnmpc(cfg):
    """CNMPC as main (89da1fa) computed it: the unchanged controller on main's predictor and the
    reference model (MIMOModel's public methods, the RK4 as it was)."""
    model = ref.ReferenceHydrostatModel(P)
    cn = CentralNEPSAC(model, cfg, u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    cn.pred = ref.MainPlantwidePredictor(model, cfg.horizons, u_min=12.0, u_max=100.0, fd_step=cfg.fd_step,
                                         fd_scale=cfg.fd_scale)
    return cn


@pytest.mark.parametrize("cfg,n,offset", [(CNMPCConfig(), 300, 0), (CNMPCConfig(max_iter=1), 300, 0),
                                          (CNMPCConfig(variant="thesis"), 60, 90)])  # across a set-point change
def test_cnmpc_closed_loop_is_bit_identical_to_main(monkeypatch, cfg, n, offset):
    """The shared primitives the DNMPC speed-up touched (model wrappers, held-move Jacobian,
    cost) leave CNMPC's closed loop as main computed it, to the last bit."""
    import rtctl.control.distributed.cnmpc as cnmpc_mod

    new, old = CentralNEPSAC(HydrostatModel(P), cfg, u_min=12.0, u_max=100.0, u0=[40.0, 40.0]), _main_cnmpc(cfg)
    log = {"new": [], "old": []}

    def stepper(ctl, name, refs):
        def step(k, y, w, d):
            with monkeypatch.context() as mp:
                mp.setattr(cnmpc_mod, "references", refs)
                r = ctl.step(k, y, w, d)
            log[name].append(np.concatenate([r.cost_trace, [r.iterations, r.simulations, r.converged, r.guard_fired]]))
            return r.u
        return step

    u_new, w_new = _own_closed_loop(n, stepper(new, "new", cnmpc_mod.references), offset)
    u_old, w_old = _own_closed_loop(n, stepper(old, "old", ref.references_main), offset)
    np.testing.assert_array_equal(u_new, u_old)
    np.testing.assert_array_equal(w_new, w_old)
    assert len(log["new"]) == len(log["old"]) == n
    for a, b in zip(log["new"], log["old"]):
        np.testing.assert_array_equal(a, b)
    assert np.ptp(u_new[:, 0]) > 10.0


@pytest.mark.parametrize("M", [4, 10])  # 10: CNMPC's Jacobian above HELD_SCALAR_INPUTS (the numpy steps)
def test_chain_controllers_are_bit_identical_to_main(M):
    """The vectorised numpy model (the scaling study's chain): DNMPC against the previous
    implementation, CNMPC against main's predictor, exactly."""
    from rtctl.control.distributed.plantwide import HELD_SCALAR_INPUTS

    assert (M > HELD_SCALAR_INPUTS) == (M == 10)
    p = ChainParams(M)
    plant = chain_model(p, n_substeps=16)
    dn = [SequentialDNMPC(chain_model(p), DNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0),
          ref.SequentialDNMPC(chain_model(p), ref.DNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)]
    cn_new = CentralNEPSAC(chain_model(p), CNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    cn_old = CentralNEPSAC(chain_model(p), CNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    cn_old.pred = ref.MainPlantwidePredictor(cn_old.model, CNMPCConfig().horizons, u_min=12.0, u_max=100.0)
    xs = [plant.x0.copy() for _ in range(4)]
    d = plant.d0
    y0 = plant.output(plant.x0)
    step_w = np.where(np.arange(M) % 2 == 0, 10.0, -10.0)
    for k in range(25):
        w = y0 + (step_w if k >= 3 else 0.0)
        us = [c.step(k, plant.output(xs[i]), w, d).u for i, c in enumerate(dn)]
        us += [cn_new.step(k, plant.output(xs[2]), w, d).u]
        import rtctl.control.distributed.cnmpc as cnmpc_mod
        real = cnmpc_mod.references
        cnmpc_mod.references = ref.references_main
        try:
            us.append(cn_old.step(k, plant.output(xs[3]), w, d).u)
        finally:
            cnmpc_mod.references = real
        np.testing.assert_array_equal(us[0], us[1])
        np.testing.assert_array_equal(us[2], us[3])
        xs = [plant.advance(x, u, d) for x, u in zip(xs, us)]
    assert np.ptp([x[0] for x in xs]) >= 0.0 and not np.array_equal(xs[0], plant.x0)
