"""PWA systems (thesis section 5.4–5.5) against second computations.

* pre set Q^PWA(T) vs one LP per mode and target piece at sampled points;
* X_F^PWA(X, 1, N) by the set recursion vs simulating every input of a fine grid held;
* the explicit PWA MPC (mode-sequence enumeration + overlap resolution) vs brute force:
  every one of the 4^N2 mode sequences solved at sampled states, in closed form (scalar u)
  and with the active-set QP, taking the least cost;
* its feasible set vs X_F^PWA(X, 1, N2) of the set recursion;
* the persistent-test counterexample re-checked by simulation;
* closed-loop runs of the car from 1,000 random states of the certified set O^PWA for 500
  steps never become infeasible (acceptance 2) and removed states do.
"""

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from plants.car_pwa import CarOnHill, CarParams, discretisation_check, slope_deg, thesis_pwa_system, zoh_pwa_system
from rtctl.certify.pwa import (
    PWAFeasibilitySets,
    PWAMode,
    PWAMPCConfig,
    PWASystem,
    explicit_pwa_mpc,
    persistent_feasibility,
    pre_set,
    pwa_invariant_subset,
    reach_sets_by_mode,
    sequence_qp,
)
from rtctl.control.qp import ActiveSetQP
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope
from rtctl.reproduce.car_pwa import held_input_feasible, held_input_feasible_fixed


@pytest.fixture(scope="module")
def car():
    return thesis_pwa_system()


@pytest.fixture(scope="module")
def sets(car):
    return PWAFeasibilitySets(car)


def _lp_pre(sys, target_pieces, x) -> bool:
    """x ∈ Q^PWA(T) ∩ X by LPs: some mode i and piece T_j with a u ∈ U, (x, u) ∈ χ_i, f_i(x, u) ∈ T_j."""
    if not sys.X.contains(x, 1e-9):
        return False
    for md in sys.modes:
        if not md.region.contains(np.r_[x, 0.0], 1e-9):  # the car's regions depend on y(t) only
            continue
        for T in target_pieces:
            # T.A (A x + B u + f) <= T.b,  u in U
            A_ub = np.vstack([T.A @ md.B, sys.U.A])
            b_ub = np.r_[T.b - T.A @ (md.A @ x + md.f), sys.U.b]
            res = linprog([0.0], A_ub=A_ub, b_ub=b_ub + 1e-9, bounds=[(None, None)], method="highs")
            if res.status == 0:
                return True
    return False


def test_pre_set_against_lp_per_mode(car, sets):
    T = sets.tunnel(3)
    Q = pre_set(car, T, within=car.X)
    rng = np.random.default_rng(0)
    X = rng.uniform([-7, -7, -3], [1, 1, 3], size=(400, 3))
    got = Q.contains(X, 1e-9)
    want = np.array([_lp_pre(car, list(T), x) for x in X])
    # the two agree except possibly within round-off of a boundary
    dist = np.array([min(np.max(P.A @ x - P.b) for P in Q) for x in X])
    disagree = got != want
    assert np.all(np.abs(dist[disagree]) < 1e-6)
    assert want.sum() > 50 and (~want).sum() > 50


def test_feasible_set_against_held_input_simulation(car, sets):
    XF = sets.feasibility(1, 6)
    rng = np.random.default_rng(1)
    X = rng.uniform([-7, -7, -3], [1, 1, 3], size=(250, 3))
    got = XF.contains(X, 1e-9)
    want = np.array([held_input_feasible(car, x, 6, n_grid=20001) for x in X])
    dist = np.array([min(np.max(P.A @ x - P.b) for P in XF) for x in X])
    disagree = got != want
    # the input grid has spacing 3e-4: only states within that of the boundary may disagree
    assert np.all(np.abs(dist[disagree]) < 1e-3), dist[disagree]
    assert got.sum() > 30 and (~got).sum() > 30
    # the tunnel set by the same method (holding the stored input, no grid)
    L = sets.tunnel(5)
    got = L.contains(X, 1e-9)
    want = np.array([held_input_feasible_fixed(car, x, 5) for x in X])
    assert np.array_equal(got, want)


def _brute_force(sys, cfg, x, data):
    """Least cost over all mode sequences at x (scalar u): interval of feasible u per
    sequence, clipped unconstrained minimiser, cross-checked with the active-set QP."""
    best = (np.inf, None)
    qp = ActiveSetQP()
    for seq, p in data:
        N = p.f + p.Pi @ x
        a = p.Xi[:, 0]
        zero = np.abs(a) < 1e-14
        if np.any(N[zero] < -1e-12):
            continue
        up, dn = a > 1e-14, a < -1e-14
        hi = np.min(N[up] / a[up]) if up.any() else np.inf
        lo = np.max(N[dn] / a[dn]) if dn.any() else -np.inf
        if lo > hi + 1e-12:
            continue
        q = p.Omega[0] @ x + p.omega[0]
        u = min(max(-q / p.Phi[0, 0], lo), hi)
        res = qp.solve(p.Phi, np.array([q]), p.Xi[~zero], N[~zero])
        assert res.ok and abs(res.x[0] - u) < 1e-8
        J = 0.5 * p.Phi[0, 0] * u * u + q * u + x @ p.Psi @ x + p.psi @ x + p.c
        if J < best[0] - 1e-12:
            best = (J, u)
    return best


@pytest.fixture(scope="module")
def explicit3(car):
    cfg = PWAMPCConfig(N2=3, Nu=1, lam=1.0)
    return cfg, explicit_pwa_mpc(car, cfg)


def test_explicit_pwa_law_equals_brute_force(car, explicit3):
    cfg, ctrl = explicit3
    assert ctrl.n_multi > 0  # overlaps with quadric boundaries are exercised
    data = [(s, sequence_qp(car, cfg, s)) for s in itertools.product(range(4), repeat=cfg.N2)]
    rng = np.random.default_rng(2)
    X = rng.uniform([-7, -7, -3], [1, 1, 3], size=(3000, 3))
    U, J, cand = ctrl.evaluate(X)
    n_in = 0
    worst = 0.0
    for i in range(1500):
        Jb, ub = _brute_force(car, cfg, X[i], data)
        if ub is None:
            assert cand[i] < 0, X[i]
            continue
        assert cand[i] >= 0, X[i]
        n_in += 1
        worst = max(worst, abs(U[i, 0] - ub))
        assert abs(J[i] - Jb) <= 1e-7 * max(1.0, abs(Jb))
    assert n_in > 300
    assert worst <= 1e-6, worst


def test_explicit_feasible_set_equals_set_recursion(car, sets, explicit3):
    _, ctrl = explicit3
    XF = sets.feasibility(1, 3)
    v_sets = sum(P.volume() for P in XF)
    v_cells = sum(c.region.volume() for c in ctrl.cells)
    assert abs(v_sets - v_cells) <= 1e-6 * v_sets
    assert ctrl.feasible_set.covers(XF) and XF.covers(ctrl.feasible_set)


def test_persistent_counterexample_is_real(car, sets):
    # N2 = 3 fails, N2 = 4 passes (and N2 = 10, the thesis's case, fails: see the reproduction)
    cert = persistent_feasibility(car, 1, 3, sets=sets)
    assert not cert.certified and cert.counterexample is not None
    cx = cert.counterexample
    # second method: simulation with held inputs on a fine grid
    assert held_input_feasible(car, cx.x, 3)
    assert np.allclose(car.step(cx.x, cx.u), cx.x_next, atol=1e-9)
    assert held_input_feasible_fixed(car, cx.x_next, 2)  # x_next ∈ L_2
    assert not held_input_feasible(car, cx.x_next, 3)  # ... but ∉ X_F(X, 1, 3)
    ok = persistent_feasibility(car, 1, 4, sets=sets)
    assert ok.certified and ok.counterexample is None


def test_reach_sets_contain_simulated_successors(car, sets):
    XF = sets.feasibility(1, 4)
    R = reach_sets_by_mode(car, XF)
    rng = np.random.default_rng(5)
    X = np.vstack([P.sample(30, rng) for P in XF])
    u = rng.uniform(-3, 3, size=(len(X), 1))
    Y = car.step(X, u)
    modes = car.mode_of(X, u)
    for i in range(4):
        sel = modes == i
        assert np.all(R[i].contains(Y[sel], 1e-7))


@pytest.fixture(scope="module")
def certified2(car):
    ctrl = explicit_pwa_mpc(car, PWAMPCConfig(N2=2, Nu=1, lam=1.0))
    return ctrl, pwa_invariant_subset(ctrl)


def _simulate(ctrl, sys, X, n_steps):
    """Closed loop of the explicit PWA MPC on the PWA plant; returns the first infeasible step."""
    first_bad = np.full(len(X), n_steps + 1)
    alive = np.ones(len(X), dtype=bool)
    for k in range(n_steps + 1):
        U, _, cand = ctrl.evaluate(X[alive])
        idx = np.flatnonzero(alive)
        bad = cand < 0
        first_bad[idx[bad]] = k
        alive[idx[bad]] = False
        if k == n_steps or not alive.any():
            break
        X[idx[~bad]] = sys.step(X[idx[~bad]], U[~bad, :1])
    return first_bad


def test_closed_loop_from_the_certified_set_never_infeasible(car, certified2):
    ctrl, inv = certified2
    assert inv.certified
    rng = np.random.default_rng(6)
    regs = [pc.region for pc in inv.regions]
    vols = np.array([P.volume() for P in regs])
    pick = rng.choice(len(regs), size=1000, p=vols / vols.sum())
    X = np.vstack([regs[i].sample(1, rng) for i in pick])
    first_bad = _simulate(ctrl, car, X, 500)
    assert np.all(first_bad == 501)


def test_removed_states_become_infeasible(car, certified2):
    ctrl, inv = certified2
    XF_vol = sum(c.region.volume() for c in ctrl.cells)
    assert inv.volume() < XF_vol * (1 - 1e-3)  # strictly smaller
    rng = np.random.default_rng(7)
    found = 0
    for P, it in inv.removed:
        if P.chebyshev_ball()[1] < 1e-4:
            continue
        X = P.sample(5, rng)
        first_bad = _simulate(ctrl, car, X, it)
        assert np.all(first_bad <= it)
        found += len(X)
    assert found > 0


def test_car_plant_and_discretisations():
    p = CarParams()
    assert slope_deg(-0.5, p) == 0.0 and slope_deg(-0.51, p) == 10.0 and slope_deg(-4.0, p) == 0.0
    assert slope_deg(-4.01, p) == -5.0
    chk = discretisation_check(p)
    # ZOH is exact on one sector (RK4 error only); the thesis's (5.15) puts Ts^2/m = 0.25 on
    # u(t-1) instead of 0.125 on u(t) and u(t-1) and is off by 0.125 |u(t) - u(t-1)|
    assert chk["one_step_error_flat_m"]["zoh"] < 1e-9
    assert chk["one_step_error_flat_m"]["thesis"] > 1e-3
    assert chk["max_row_difference"] == pytest.approx(0.125)
    th = thesis_pwa_system(p)
    assert th.modes[1].f[0] == pytest.approx(-9.81 * 0.25 * np.sin(np.radians(10.0)))
    assert np.allclose(th.modes[0].A[0], [2.0, -1.0, 0.25]) and np.allclose(th.modes[0].B[:, 0], [0, 0, 1])
    # the physical plant free-falls down the 10-degree slope exactly like g sin(alpha)
    car = CarOnHill(p, y0_m=-1.0)
    y = car.step(0.5, {"car.u[N]": 0.0})["car.y[m]"]
    assert y == pytest.approx(-1.0 - 0.5 * 9.81 * np.sin(np.radians(10.0)) * 0.25, abs=1e-9)
    z = zoh_pwa_system(p)
    assert np.allclose(z.modes[0].A[0], [2.0, -1.0, 0.125]) and z.modes[0].B[0, 0] == pytest.approx(0.125)


def test_bad_input(car):
    X, U = car.X, car.U
    m0 = car.modes[0]
    overlapping = PWAMode(m0.A, m0.B, m0.f, m0.C, m0.g, Polytope.full_space(4))
    with pytest.raises(ModelError, match="overlap"):
        PWASystem(modes=(m0, overlapping), X=X, U=U)
    with pytest.raises(ModelError, match="u_memory"):
        PWASystem(modes=car.modes, X=X, U=U, u_memory=np.array([[1.0, 0.0, 0.0]]))
    with pytest.raises(ModelError):
        PWAMPCConfig(N2=3, lam=0.0)
    with pytest.raises(ModelError):
        PWAMPCConfig(N2=2, Nu=3)
    with pytest.raises(ModelError):
        PWAMode(m0.A, m0.B, m0.f, m0.C, m0.g, Polytope.full_space(3))
    with pytest.raises(ModelError, match="no mode"):
        PWASystem(modes=(car.modes[0],), X=X, U=U).step(np.array([-5.0, 0.0, 0.0]), np.array([0.0]))
    # empty and unbounded constraint sets give "not certified" with the reason
    empty = PWASystem(modes=car.modes, X=Polytope.empty(3), U=U, u_memory=car.u_memory)
    cert = persistent_feasibility(empty, 1, 3)
    assert not cert.certified and "empty" in cert.reason
    unb = PWASystem(modes=car.modes, X=Polytope.box([-7, -7, -3], [1, np.inf, 3]), U=U, u_memory=car.u_memory)
    cert = persistent_feasibility(unb, 1, 3)
    assert not cert.certified and "unbounded" in cert.reason


@pytest.mark.slow
def test_closed_loop_acceptance_for_the_reproduced_controller(car):
    """Acceptance 2 on the controller of the reproduction (Nu = 1, N2 = 4)."""
    ctrl = explicit_pwa_mpc(car, PWAMPCConfig(N2=4, Nu=1, lam=1.0))
    inv = pwa_invariant_subset(ctrl)
    assert inv.certified
    rng = np.random.default_rng(8)
    regs = [pc.region for pc in inv.regions]
    vols = np.array([P.volume() for P in regs])
    pick = rng.choice(len(regs), size=1000, p=vols / vols.sum())
    X = np.vstack([regs[i].sample(1, rng) for i in pick])
    assert np.all(_simulate(ctrl, car, X, 500) == 501)
