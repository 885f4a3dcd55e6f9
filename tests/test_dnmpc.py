"""Distributed NMPC (algorithm 9), its guarantees and the centralised baseline.

* theorem 6.2.1: the global cost never rises across an agent update, every fifth sample of a
  closed loop, re-evaluated by an independent integrator (scipy) from each agent's context;
* the same claim in the context shared by all agents (:class:`SharedCostMonitor`): its
  evaluation agrees with scipy, it finds the rare real rises of the shared cost, and a
  deliberately wrong agent update makes it fail;
* the freeze is what guarantees it: with a tiny penalty, undamped steps that would raise the
  cost do occur and are refused;
* lemma 6.2.1: iterating the exchange converges to CNMPC's optimum, and both agree with a
  direct bounded minimisation of the same cost;
* the box-constrained LM step against scipy's bounded least squares;
* communication loss: lost neighbours are detected from the sequence numbers, estimated,
  and the loop recovers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import lsq_linear, minimize

from plants.hydrostat import RAD_S_TO_RPM, Hydrostat, HydrostatParams

from rtctl.apps.hydrostat.reduced_model import HydrostatModel, reduced_rhs
from rtctl.control.distributed.cnmpc import CentralNEPSAC, CNMPCConfig
import rtctl.control.distributed.dnmpc as dnmpc_mod
from rtctl.apps.hydrostat.reduced_model import hydrostat_generic_model
from rtctl.control.distributed.dnmpc import DNMPCAgent, DNMPCConfig, Message, SequentialDNMPC, SharedCostMonitor, coordinate_step
from rtctl.control.linear.epsac import Horizons
from rtctl.control.distributed.plantwide import PlantwidePredictor, SampleContext, lm_step, references
from rtctl.errors import ModelError

P = HydrostatParams()


def _meas(o, pfx="hydro"):
    y = [o[f"{pfx}.w1[rpm]"], o[f"{pfx}.w2[rpm]"]]
    d = [o[f"{pfx}.load1_meas[Nm]"], o[f"{pfx}.load2_meas[Nm]"], o[f"{pfx}.p_lp[bar]"] * 1e5]
    return y, d


def _setpoints(k):
    return (105.0, 105.0) if k < 20 else ((130.0, 110.0) if k < 120 else (100.0, 120.0))


def _independent_cost(model: HydrostatModel, ctx: SampleContext, moves: np.ndarray, hz: Horizons) -> float:
    """V (6.11) of ``moves`` by solve_ivp on the reduced model's right-hand side."""
    U = np.empty((hz.N2, 2))
    U[: hz.Nu] = moves.T
    U[hz.Nu:] = moves[:, -1]
    x = ctx.x.copy()
    Y = []
    for k in range(hz.N2):
        sol = solve_ivp(lambda t, z: reduced_rhs(z, U[k], ctx.d, ctx.theta, model.c), (0.0, model.Ts_s), x,
                        rtol=1e-10, atol=1e-6, method="DOP853")
        x = sol.y[:, -1]
        Y.append(x[:2] * RAD_S_TO_RPM)
    Y = np.array(Y).T + ctx.noise
    E = ctx.R - Y[:, hz.N1 - 1:hz.N2]
    return float(np.sum(E * E))


def test_global_cost_never_rises_across_an_agent_update_at_every_sample():
    """Theorem 6.2.1, checked on every agent update of a 25 s closed loop with set-point
    changes, with V recomputed independently (scipy DOP853) before and after each update."""
    plant = Hydrostat(P, noise_seed=2)
    model = HydrostatModel(P)
    cfg = DNMPCConfig()
    dn = SequentialDNMPC(model, cfg, u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1))
    o = plant.output()
    checked = moved = confirmed = 0
    for k in range(250):
        y, d = _meas(o)
        w = _setpoints(k)
        # replay algorithm 9 agent by agent to capture each agent's context and moves
        for a in dn.order:
            ag = dn.agents[a]
            ag.receive(k, {j: m for j, m in dn.messages.items() if j != a})
            ctx = ag.observe(y[a], w, d)
            before = ag.moves.copy()
            res = ag.optimise()
            after = ag.moves.copy()
            dn.messages[a] = ag.commit()
            if k % 5 == 0:  # the independent integrator is slow: every 5th sample, both agents
                Vb = _independent_cost(model, ctx, before, cfg.horizons)
                Va = _independent_cost(model, ctx, after, cfg.horizons)
                # RK4 (4 steps per sample) and DOP853 (1e-10) predictions differ by < 1e-3 rpm, so
                # by the triangle inequality √V differs by less than √10·1e-3 rpm (10 terms)
                tol = 10 ** 0.5 * 1e-3
                assert math.sqrt(Va) <= math.sqrt(Vb) + tol
                assert math.sqrt(Vb) == pytest.approx(math.sqrt(res.own.V_before), abs=tol)
                assert math.sqrt(Va) == pytest.approx(math.sqrt(res.own.V_after), abs=tol)
                checked += 1
                confirmed += math.sqrt(Va) < math.sqrt(Vb) - tol  # a decrease the check resolves
            moved += bool(np.any(after != before))
        u = [dn.agents[0].u_cur[0], dn.agents[1].u_cur[1]]
        o = plant.step(0.1, {plant.in_stroke1: u[0], plant.in_stroke2: u[1], plant.in_load1: 20.0, plant.in_load2: 20.0})
    assert checked == 100 and moved > 300 and confirmed > 10
    y, _ = _meas(o)
    assert abs(y[0] - 100.0) < 3.0 and abs(y[1] - 120.0) < 3.0  # 13 s after the last change


def _shared_loop(samples: int, check_every: int = 0):
    """A closed loop of SequentialDNMPC with the shared-cost monitor beside it; optionally an
    independent (scipy) re-evaluation of the monitor's two costs every ``check_every`` samples."""
    model = HydrostatModel(P)
    cfg = DNMPCConfig()
    dn = SequentialDNMPC(model, cfg, u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1))
    mon = SharedCostMonitor(model, hydrostat_generic_model(HydrostatModel(P, n_substeps=16)), cfg, u_min=12.0,
                            u_max=100.0, u0=[40.0, 40.0])
    plant = Hydrostat(P, noise_seed=2)
    o = plant.output()
    scipy_checked = 0
    for k in range(samples):
        y, d = _meas(o)
        w = _setpoints(k)
        before = np.array([dn.messages[j].U for j in range(2)]) if k else None  # Nu = 1: the shift holds U
        r = dn.step(k, y, w, d)
        c = mon.check(k, dn.messages, w, d, frozen=sum(s.own.frozen for s in r.steps))
        if check_every and k % check_every == check_every // 2:
            # the shared context rebuilt from agent 2, who holds n1(t) and n2(t); V by scipy (DOP853)
            ag = dn.agents[1]
            assert np.allclose(mon.x, ag.x, rtol=0, atol=1e-9)  # the copies agree in nominal operation
            ctx = SampleContext(ag.x, np.asarray(d, float), ag.theta, np.repeat(ag.noise[:, None], 5, axis=1),
                                references(ag.yhat + ag.noise, np.asarray(w, float), cfg.horizons, 0.0))
            Vb = _independent_cost(model, ctx, before, cfg.horizons)
            Va = _independent_cost(model, ctx, ag.moves, cfg.horizons)
            tol = 10 ** 0.5 * 1e-3  # as in the test above: RK4 vs DOP853 predictions differ by < 1e-3 rpm
            assert math.sqrt(Vb) == pytest.approx(math.sqrt(c.tracking_before), abs=tol)
            assert math.sqrt(Va) == pytest.approx(math.sqrt(c.tracking_after), abs=tol)
            assert c.penalty == pytest.approx(cfg.lam * float(np.sum((ag.moves - before) ** 2)))
            scipy_checked += 1
        o = plant.step(0.1, {plant.in_stroke1: r.u[0], plant.in_stroke2: r.u[1], plant.in_load1: 20.0, plant.in_load2: 20.0})
    return mon, scipy_checked


def test_shared_cost_monitor_agrees_with_an_independent_integrator():
    mon, checked = _shared_loop(60, check_every=6)
    assert checked == 10
    assert all(c.tol < 1e-2 * max(c.V_before, 1.0) for c in mon.checks[20:])  # the resolution is fine enough


def test_shared_cost_rises_are_rare_and_small_with_correct_agents_and_caught_with_a_wrong_update(monkeypatch):
    """Theorem 6.2.1 in the shared context. With correct agents the shared cost can still rise
    — agent 1 optimised with n2(t−1) — but rarely and by little; an agent update in the wrong
    direction with the freeze bypassed makes the check fail at most samples."""
    good, _ = _shared_loop(300)
    s = good.summary()
    assert s["increases"] <= 0.05 * s["samples"]
    rises = [c.V_after - c.V_before for c in good.checks if c.increased]
    assert all(r_ < 0.05 * max(c.V_before, 1.0) for r_, c in zip(rises, [c for c in good.checks if c.increased]))

    real = dnmpc_mod.coordinate_step

    def wrong(pred, ctx, moves, j, cfg):
        cs = real(pred, ctx, moves.copy(), j, cfg)
        moves[j] -= cs.delta if np.any(cs.delta) else 0.5  # the opposite direction, never frozen
        return cs

    monkeypatch.setattr(dnmpc_mod, "coordinate_step", wrong)
    bad, _ = _shared_loop(100)
    assert bad.summary()["increases"] >= 30  # the check fails (once the strokes hit their stops the cost stalls)
    assert bad.summary()["increases"] > 10 * max(1, sum(c.increased for c in good.checks[:100]))


def test_the_freeze_refuses_the_cost_rises_an_undamped_step_would_cause():
    model = HydrostatModel(P)
    hz = Horizons(1, 5, 1)
    pred = PlantwidePredictor(model, hz, u_min=12.0, u_max=100.0)
    loose = DNMPCConfig(lam=1e-4)
    rng = np.random.default_rng(0)
    refused = accepted = 0
    for _ in range(40):
        moves = rng.uniform(20.0, 80.0, size=(2, 1))
        x = model.equilibrium(rng.uniform(20.0, 80.0, 2), model.d0, model.theta0)
        w = rng.uniform(60.0, 200.0, 2)
        ctx = SampleContext(x, model.d0, model.theta0, np.zeros((2, 5)), references(model.output(x), w, hz, 0.0))
        j = int(rng.integers(2))
        base, V0, G = pred.base_and_jacobian(ctx, moves, [j])
        delta, _ = lm_step(G, (ctx.R - base).ravel(), loose.lam, pred.u_min[[j]] - moves[j], pred.u_max[[j]] - moves[j])
        cand = moves.copy()
        cand[j] += delta
        rises = float(pred.cost(ctx, pred.predict(ctx, cand[None]))[0]) > V0 * (1 + 1e-9)
        m2 = moves.copy()
        cs = coordinate_step(pred, ctx, m2, j, loose)
        if rises:
            refused += 1
            assert cs.frozen and cs.V_after == cs.V_before and np.all(m2 == moves)
        else:
            accepted += 1
            assert not cs.frozen and cs.V_after <= cs.V_before
    assert refused >= 3 and accepted >= 3  # both branches were exercised


def test_lm_step_matches_bounded_least_squares():
    rng = np.random.default_rng(1)
    for n in (1, 2, 4):
        for _ in range(10):
            G = rng.normal(size=(10, n)) * rng.uniform(0.1, 3.0, n)
            e = rng.normal(size=10) * 5
            lam = 10 ** rng.uniform(-2, 1)
            lo, hi = -rng.uniform(0, 1, n), rng.uniform(0, 1, n)
            x, ok = lm_step(G, e, lam, lo, hi)
            A = np.vstack([G, math.sqrt(lam) * np.eye(n)])
            b = np.concatenate([e, np.zeros(n)])
            ref = lsq_linear(A, b, bounds=(lo, hi), tol=1e-12).x
            assert ok and np.allclose(x, ref, atol=1e-7)


def _fresh_controllers(sweeps: int):
    model = HydrostatModel(P)
    dn = SequentialDNMPC(model, DNMPCConfig(sweeps=sweeps, sweep_tol=1e-9), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    cn = CentralNEPSAC(model, CNMPCConfig(max_iter=3000, tol_u=1e-9), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    return model, dn, cn


@pytest.mark.parametrize("w", [(130.0, 110.0), (90.0, 125.0), (300.0, 60.0)])
def test_iterated_exchange_converges_to_the_centralised_optimum(w):
    """Lemma 6.2.1 at the first sample of a set-point change (the last case saturates)."""
    model, dn, cn = _fresh_controllers(sweeps=3000)
    y = model.output(model.x0)
    d = model.d0
    u_dn = dn.step(0, y, w, d).u
    res_cn = cn.step(0, y, w, d)
    assert res_cn.converged
    # equal up to the finite-difference Jacobians' fixed points (1e-4 relative steps)
    assert np.allclose(u_dn, res_cn.u, atol=1e-2)
    # a third computation: bounded minimisation of the same cost over (u1, u2) directly
    hz = Horizons(1, 5, 1)
    pred = PlantwidePredictor(model, hz, u_min=12.0, u_max=100.0)
    ctx = SampleContext(model.x0, d, model.theta0, np.zeros((2, 5)), references(y, np.array(w), hz, 0.0))
    f = lambda u: float(pred.cost(ctx, pred.predict(ctx, np.asarray(u).reshape(1, 2, 1)))[0])  # noqa: E731
    best = min((minimize(f, x0, bounds=[(12.0, 100.0)] * 2, method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-10})
                for x0 in ([40.0, 40.0], [20.0, 60.0], [60.0, 20.0])), key=lambda r: r.fun)
    assert f(res_cn.u) <= best.fun * (1 + 1e-6) + 1e-9
    assert np.allclose(res_cn.u, best.x, atol=5e-2)


def test_one_exchange_is_a_descent_step_towards_the_same_optimum():
    model, dn1, cn = _fresh_controllers(sweeps=1)
    _, dn3, _ = _fresh_controllers(sweeps=3)
    y, d, w = model.output(model.x0), model.d0, (130.0, 110.0)
    r1, r3, rc = dn1.step(0, y, w, d), dn3.step(0, y, w, d), cn.step(0, y, w, d)
    hz = Horizons(1, 5, 1)
    pred = PlantwidePredictor(model, hz, u_min=12.0, u_max=100.0)
    ctx = SampleContext(model.x0, d, model.theta0, np.zeros((2, 5)), references(y, np.array(w), hz, 0.0))
    V = lambda u: float(pred.cost(ctx, pred.predict(ctx, np.asarray(u).reshape(1, 2, 1)))[0])  # noqa: E731
    assert V([40.0, 40.0]) > V(r1.u) > V(r3.u) >= V(rc.u) * (1 - 1e-9)


def test_communication_loss_is_detected_estimated_and_recovered():
    plant = Hydrostat(P, noise_seed=3)
    ref = Hydrostat(P, noise_seed=3)
    model = HydrostatModel(P)
    lossy = SequentialDNMPC(model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    clean = SequentialDNMPC(model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    o, oref = plant.output(), ref.output()
    lost_flags, dev = [], []
    for k in range(400):
        w = _setpoints(k)
        drop = (0, 1) if 100 <= k < 120 else ()  # 2 s without any message
        ya, da = _meas(o)
        ra = lossy.step(k, ya, w, da, drop=drop)
        yb, db = _meas(oref)
        rb = clean.step(k, yb, w, db)
        lost_flags.append(bool(ra.steps[0].lost) or bool(ra.steps[1].lost))
        assert np.all((ra.u >= 12.0) & (ra.u <= 100.0))
        o = plant.step(0.1, {plant.in_stroke1: ra.u[0], plant.in_stroke2: ra.u[1], plant.in_load1: 20.0, plant.in_load2: 20.0})
        oref = ref.step(0.1, {ref.in_stroke1: rb.u[0], ref.in_stroke2: rb.u[1], ref.in_load1: 20.0, ref.in_load2: 20.0})
        dev.append(abs(o["hydro.w1_true[rpm]"] - oref["hydro.w1_true[rpm]"])
                   + abs(o["hydro.w2_true[rpm]"] - oref["hydro.w2_true[rpm]"]))
    flags = np.array(lost_flags)
    # agent 1 misses agent 2's message from the sample after the first drop, agent 2 misses
    # agent 1's at once; both resume when messages flow again
    assert flags[100:121].all() and not flags[:100].any() and not flags[122:].any()
    assert max(dev[100:140]) > 0.5  # the loss did change something
    assert max(dev) < 40.0  # bounded
    assert max(dev[-50:]) < 1.0  # and the loop returned to the loss-free trajectory


def test_message_sequence_numbers_classify_fresh_stale_and_startup():
    model = HydrostatModel(P)
    a1 = DNMPCAgent(0, [0, 1], model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    a2 = DNMPCAgent(1, [0, 1], model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    a1.receive(0, {1: Message.empty(1)})
    assert a1.status == {1: "startup"}  # agent 2 has not run yet at t = 0
    a2.receive(0, {0: Message(1, np.array([41.0]), 0.0, np.zeros(0))})
    assert a2.status == {0: "fresh"} and a2.moves[0, 0] == 41.0
    a1.observe(105.0, (105.0, 105.0), model.d0)
    a1.optimise()
    a1.commit()
    a1.receive(1, {1: Message(1, np.array([39.0]), 0.0, np.zeros(0))})  # agent 2's message of t = 0
    assert a1.status == {1: "fresh"} and a1.u_cur[1] == 39.0
    a1.observe(105.0, (105.0, 105.0), model.d0)
    a1.optimise()
    a1.commit()
    a1.receive(2, {1: Message(1, np.array([39.0]), 0.0, np.zeros(0))})  # the same old message again
    assert a1.status == {1: "lost"}
    with pytest.raises(ModelError, match="sample index must increase"):
        a1.receive(2, {})


def test_bad_configuration_is_rejected():
    model = HydrostatModel(P)
    with pytest.raises(ModelError, match="lam must be"):
        DNMPCConfig(lam=0.0)
    with pytest.raises(ModelError, match="sweeps"):
        DNMPCConfig(sweeps=0)
    with pytest.raises(ModelError, match="permutation"):
        DNMPCAgent(0, [0, 0], model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    with pytest.raises(ModelError, match="outside the input bounds"):
        DNMPCAgent(0, [0, 1], model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[5.0, 40.0])
    with pytest.raises(ModelError, match="max_iter"):
        CNMPCConfig(max_iter=0)


def test_cnmpc_cost_trace_is_monotone_and_inputs_stay_in_bounds():
    plant = Hydrostat(P, noise_seed=5)
    model = HydrostatModel(P)
    cn = CentralNEPSAC(model, CNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    o = plant.output()
    for k in range(100):
        y, d = _meas(o)
        res = cn.step(k, y, (400.0, 400.0) if k >= 10 else (105.0, 105.0), d)  # needs strokes < 12 %
        assert np.all(np.diff(res.cost_trace) <= 1e-9 * res.cost_trace[:-1])
        assert np.all((res.u >= 12.0 - 1e-12) & (res.u <= 100.0 + 1e-12))
        o = plant.step(0.1, {plant.in_stroke1: res.u[0], plant.in_stroke2: res.u[1], plant.in_load1: 20.0, plant.in_load2: 20.0})
    assert res.u == pytest.approx([12.0, 12.0])  # the bounds are active


def _sp_change_at_loss(k):
    return (105.0, 105.0) if k < 20 else ((130.0, 110.0) if k < 100 else (100.0, 120.0))


def _loss_run(rebase: bool, drop_window=(100, 120), n=400):
    """A set-point change at the start of the loss (k = 100), so the agents must act on estimates."""
    plant, ref = Hydrostat(P, noise_seed=3), Hydrostat(P, noise_seed=3)
    model = HydrostatModel(P)
    cfg = DNMPCConfig(rebase_disturbance=rebase)
    a = SequentialDNMPC(model, cfg, u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    b = SequentialDNMPC(model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    o, oref = plant.output(), ref.output()
    dev, ua = [], []
    for k in range(n):
        drop = (0, 1) if drop_window[0] <= k < drop_window[1] else ()
        y, d = _meas(o)
        ra = a.step(k, y, _sp_change_at_loss(k), d, drop=drop)
        y, d = _meas(oref)
        rb = b.step(k, y, _sp_change_at_loss(k), d)
        ua.append(ra.u.copy())
        o = plant.step(0.1, {plant.in_stroke1: ra.u[0], plant.in_stroke2: ra.u[1], plant.in_load1: 20.0, plant.in_load2: 20.0})
        oref = ref.step(0.1, {ref.in_stroke1: rb.u[0], ref.in_stroke2: rb.u[1], ref.in_load1: 20.0, ref.in_load2: 20.0})
        dev.append(abs(o["hydro.w1_true[rpm]"] - oref["hydro.w1_true[rpm]"])
                   + abs(o["hydro.w2_true[rpm]"] - oref["hydro.w2_true[rpm]"]))
    return np.array(dev), np.array(ua)


def test_rebasing_the_disturbance_changes_nothing_nominally_and_shortens_the_recovery():
    d_on, u_on = _loss_run(True, drop_window=(0, 0), n=150)
    d_off, u_off = _loss_run(False, drop_window=(0, 0), n=150)
    assert np.max(np.abs(u_on - u_off)) < 1e-9  # identical while the copies agree
    d_on, _ = _loss_run(True)
    d_off, _ = _loss_run(False)
    last = lambda dev: int(np.flatnonzero(dev > 1.0)[-1])  # noqa: E731  last sample > 1 rpm off
    assert last(d_on) < last(d_off) - 30 and d_on.max() < d_off.max()


def test_vectorised_references_equal_the_scalar_recursion_bit_for_bit():
    """plantwide.references (all outputs at once) is a fast path of epsac.reference_trajectory
    per output: the same operations in the same order, so equal to the last bit."""
    from rtctl.control.linear.epsac import reference_trajectory

    rng = np.random.default_rng(3)
    for hz in (Horizons(1, 5, 1), Horizons(3, 10, 2)):
        for alpha in (0.0, 0.3, 0.9):
            y = rng.uniform(50, 200, 7)
            w = rng.uniform(50, 200, 7)
            fast = references(y, w, hz, alpha)
            slow = np.vstack([reference_trajectory(float(y[i]), float(w[i]), hz, alpha) for i in range(7)])
            assert fast.shape == slow.shape and np.array_equal(fast, slow)
    with pytest.raises(ModelError):
        references(np.zeros(2), np.zeros(3), Horizons(1, 5, 1), 0.0)
