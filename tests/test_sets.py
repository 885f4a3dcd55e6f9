"""Invariant, controllable, tunnel and feasibility sets, each against a second computation.

Second computations: LP feasibility of sampled points (pre sets, robust pre sets with every
disturbance vertex as a separate constraint), support functions by independent HiGHS LPs over
the stacked (x, u_0..u_{i-1}) constraints (controllable sets), the MPC constraint polytope
{(x, U) : Ξ U <= f + Π x} of rtctl.control.linear.ssmpc (feasibility sets, definition 2.38), the
closed form (A.6) of the stacked constant-input constraints (tunnel sets, nominal and with the
disturbance tube written by support functions), LP redundancy of the stacked rows for the
determinedness index, and vertex LPs for control invariance.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from rtctl.certify.algorithm10 import io_constrained_system
from rtctl.certify.sets import (
    ConstrainedSystem,
    FeasibilitySets,
    NotFinitelyDetermined,
    admissible_set,
    controllable_set,
    controllable_sets,
    feasibility_set,
    is_control_invariant,
    max_control_invariant_set,
    output_admissible_set,
    positively_invariant_sets,
    pre_set,
    reach_set,
    tunnel_set,
    tunnel_set_free_input,
    tunnel_sets,
    tunnel_sets_free_input,
    with_input_memory,
)
from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons, Penalty
from rtctl.control.models.iomodel import IOModel
from rtctl.control.models.realisation import realise, state_bounds
from rtctl.control.linear.ssmpc import StateConstraints, condense
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope

MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, Ts_s=0.01)


def msd_system(w: float = 0.0) -> ConstrainedSystem:
    """(3.26) with |y| <= 2, |u| <= 1; optional state disturbance on y(t+1), |w| <= w."""
    sys, _ = io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))
    if w:
        return ConstrainedSystem(sys.A, sys.B, sys.X, sys.U, E=np.array([[1.0], [0], [0]]),
                                 W=Polytope.box([-w], [w]), u_memory=sys.u_memory)
    return sys


def lp(c, A_ub=None, b_ub=None, A_eq=None, b_eq=None, bounds=None):
    return linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
                   bounds=bounds if bounds is not None else (None, None), method="highs")


def box_rows(lo, hi):
    """H-rep rows of a box (finite sides only), independent of Polytope."""
    n = len(lo)
    rows, rhs = [], []
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1.0
        if np.isfinite(hi[i]):
            rows.append(e)
            rhs.append(hi[i])
        if np.isfinite(lo[i]):
            rows.append(-e)
            rhs.append(-lo[i])
    return np.array(rows), np.array(rhs)


def stacked_controllable(sys: ConstrainedSystem, T: Polytope, i: int, *, hold_last=False):
    """Rows G [x; u_0..u_{i-1}] <= g of K_i(X, T) written out over the horizon (no recursion)."""
    n, m = sys.n, sys.m
    nv = n + i * m
    rows, rhs = [], []
    Px = np.eye(n)
    Pu = np.zeros((n, i * m))
    for k in range(i + 1):
        S = sys.X if k < i else T
        rows.append(S.A @ np.hstack([Px, Pu]))
        rhs.append(S.b)
        if k < i:
            blk = np.zeros((len(sys.U.b), nv))
            blk[:, n + k * m:n + (k + 1) * m] = sys.U.A
            rows.append(blk)
            rhs.append(sys.U.b)
            Pu = sys.A @ Pu
            Pu[:, k * m:(k + 1) * m] += sys.B
            Px = sys.A @ Px
    return np.vstack(rows), np.concatenate(rhs)


def support_lp(G, g, d, n):
    """max d @ x over {(x, U) : G [x; U] <= g} (an LP in the lifted space)."""
    c = np.zeros(G.shape[1])
    c[:n] = -d
    res = lp(c, G, g)
    assert res.status == 0, res.message
    return -res.fun


def random_dirs(rng, n, k):
    D = rng.normal(size=(k, n))
    return D / np.linalg.norm(D, axis=1, keepdims=True)


# ---------------------------------------------------------------------------------------
# pre and reach sets
# ---------------------------------------------------------------------------------------


def _exists_u(sys, x, T, w_vertices=None, margin=0.0):
    """LP: max slack s.t. u ∈ U and A x + B u + E w ∈ T for every listed w (independent)."""
    m = sys.m
    Ws = [np.zeros(0)] if w_vertices is None else list(w_vertices)
    rows, rhs = [], []
    for w in Ws:
        shift = sys.A @ x + (sys.E @ w if len(w) else 0.0)
        rows.append(np.hstack([T.A @ sys.B, np.ones((len(T.b), 1))]))
        rhs.append(T.b - T.A @ shift)
    rows.append(np.hstack([sys.U.A, np.ones((len(sys.U.b), 1))]))
    rhs.append(sys.U.b)
    res = lp(np.r_[np.zeros(m), -1.0], np.vstack(rows), np.concatenate(rhs), bounds=[(None, None)] * m + [(None, 1.0)])
    return res.x[-1] if res.status == 0 else -np.inf


@pytest.mark.parametrize("w", [0.0, 0.02])
def test_pre_set_by_sampling(w):
    sys = msd_system(w)
    T = Polytope.box([-1.5, -1.8, -0.7], [1.2, 1.8, 0.9])
    Q = pre_set(sys, T, within=sys.X)
    Wv = None if w == 0 else sys.W.vertices
    rng = np.random.default_rng(1)
    pts = rng.uniform([-2, -2, -1], [2, 2, 1], size=(400, 3))
    checked = 0
    for x in pts:
        s = _exists_u(sys, x, T, Wv)
        if abs(s) < 1e-6:
            continue  # too close to the boundary to classify
        checked += 1
        assert Q.contains(x) == (s > 0), (x, s)
    assert checked > 300
    assert Q.contains(pts).any() and not Q.contains(pts).all()


def test_pre_set_unbounded_singular_A():
    """Without `within`, Q(T) is unbounded along the null space of the singular A (3.26a)."""
    sys = msd_system()
    T = Polytope.box([-1, -1, -1], [1, 1, 1])
    Q = pre_set(sys, T)
    assert not Q.is_bounded()
    null = np.array([0.0, 1.0, 0.9264 / 0.0545])  # A @ null = 0
    assert np.allclose(sys.A @ null, 0, atol=1e-12)
    x0 = np.array([0.5, 0.2, -0.3])
    assert _exists_u(sys, x0, T) > 0
    for t in (-50.0, 50.0):
        assert Q.contains(x0 + t * null)
        assert _exists_u(sys, x0 + t * null, T) > 0


@pytest.mark.parametrize("w", [0.0, 0.02])
def test_reach_set_support_function(w):
    sys = msd_system(w)
    S = Polytope.box([-1.5, -1.8, -0.7], [1.2, 1.8, 0.9])
    R = reach_set(sys, S)
    rng = np.random.default_rng(2)
    for d in random_dirs(rng, 3, 25):
        hS = -lp(-(sys.A.T @ d), S.A, S.b).fun
        hU = -lp(-(sys.B.T @ d), sys.U.A, sys.U.b).fun
        hW = 0.0 if w == 0 else -lp(-(sys.E.T @ d), sys.W.A, sys.W.b).fun
        assert R.support(d) == pytest.approx(hS + hU + hW, abs=1e-8)
    # sampled successors are inside
    X0 = S.sample(200, rng)
    U0 = rng.uniform(-1, 1, size=(200, 1))
    nxt = X0 @ sys.A.T + U0 @ sys.B.T
    if w:
        nxt = nxt + rng.choice([-w, w], size=(200, 1)) @ sys.E.T
    assert R.contains(nxt, tol=1e-9).all()


# ---------------------------------------------------------------------------------------
# controllable, admissible, invariant sets
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("i", [1, 2, 4])
def test_controllable_sets_vs_stacked_lp(i):
    sys = msd_system()
    T = Polytope.box([-0.5, -2, -1], [0.5, 2, 1])
    K = controllable_set(sys, T, i)
    G, g = stacked_controllable(sys, T, i)
    rng = np.random.default_rng(10 + i)
    for d in random_dirs(rng, 3, 20):
        assert K.support(d) == pytest.approx(support_lp(G, g, d, 3), abs=1e-7)
    # the recursion's sequence carries the same sets
    seq = controllable_sets(sys, T, max_iter=i, stop=i)
    assert seq.at(i).equals(K)


def test_admissible_and_max_control_invariant():
    sys = msd_system()
    seq = max_control_invariant_set(sys, 50)
    assert seq.converged and seq.index is not None
    C = seq.limit
    # C_i* = C_i*+1: a vertex LP shows C ⊆ Q(C) (independent of pre_set)
    for v in C.vertices:
        assert _exists_u(sys, v, C) > -1e-9
    assert is_control_invariant(sys, C)
    # admissible_set(i) = stacked i-step LP (target X)
    i = seq.index
    G, g = stacked_controllable(sys, sys.X, i)
    rng = np.random.default_rng(3)
    for d in random_dirs(rng, 3, 10):
        assert admissible_set(sys, i).support(d) == pytest.approx(support_lp(G, g, d, 3), abs=1e-7)
    # points of X outside C_inf admit no 3·i*-step admissible input sequence
    G, g = stacked_controllable(sys, sys.X, 3 * i)
    pts = rng.uniform([-2, -2, -1], [2, 2, 1], size=(300, 3))
    outside = pts[~C.contains(pts, tol=1e-3)]
    assert len(outside) > 20
    n = 3
    for x in outside[:40]:
        res = lp(np.zeros(G.shape[1] - n), G[:, n:], g - G[:, :n] @ x)
        assert res.status == 2  # infeasible


def test_positively_invariant_sets_closed_form():
    """(A.6): O_i = {x | Z A^k x <= z, k = 0..i} for an autonomous stable system."""
    A = np.array([[0.9, 0.4], [-0.3, 0.8]])
    X = Polytope.box([-1, -2], [1, 2])
    seq = positively_invariant_sets(A, X, 60)
    assert seq.converged
    Z, z = box_rows([-1, -2], [1, 2])
    for i in (1, 3, seq.index):
        rows = np.vstack([Z @ np.linalg.matrix_power(A, k) for k in range(i + 1)])
        assert seq.at(i).equals(Polytope(rows, np.tile(z, i + 1)))
    # the limit is positively invariant: A O ⊆ O
    O = seq.limit
    assert (A @ O).subset_of(O, 1e-9)


# ---------------------------------------------------------------------------------------
# tunnel sets
# ---------------------------------------------------------------------------------------


def _stacked_hold(sys, i):
    """L_i by (A.6) on the held-input dynamics, written out (rows Z A_h^k, plus u(t-1) ∈ U)."""
    Ah = sys.A + sys.B @ sys.u_memory
    lo, hi = state_bounds(realise(MSD, disturbance=False), y=(-2, 2), u=(-1, 1))
    Z, z = box_rows(lo, hi)
    rows = [Z @ np.linalg.matrix_power(Ah, k) for k in range(i + 1)]
    return np.vstack(rows), np.tile(z, i + 1), Z, z, Ah


@pytest.mark.parametrize("i", [0, 1, 7, 12])
def test_tunnel_set_is_stacked_constant_input(i):
    sys = msd_system()
    G, g, *_ = _stacked_hold(sys, i)
    assert tunnel_set(sys, i).equals(Polytope(G, g))


@pytest.mark.parametrize("i", [1, 4, 8])
def test_free_input_tunnel_set(i):
    """Lemma 3.2.1 literal (projection with a free held u) = projection of the stacked constant
    input constraints = K_1(X, L_{i-1}) = X_F(X, 1, i)."""
    sys = msd_system()
    L = tunnel_set_free_input(sys, i)
    # stacked: x(t+k) = A^k x + sum_{j<k} A^j B u, u held, k = 0..i; (x, u) ∈ R^4
    Z, z = box_rows(*state_bounds(realise(MSD, disturbance=False), y=(-2, 2), u=(-1, 1)))
    rows, rhs = [], []
    Px, Pu = np.eye(3), np.zeros((3, 1))
    for k in range(i + 1):
        rows.append(Z @ np.hstack([Px, Pu]))
        rhs.append(z)
        Pu = sys.A @ Pu + sys.B
        Px = sys.A @ Px
    rows += [np.array([[0, 0, 0, 1.0], [0, 0, 0, -1.0]])]
    rhs += [np.array([1.0, 1.0])]
    G, g = np.vstack(rows), np.concatenate(rhs)
    rng = np.random.default_rng(i)
    for d in random_dirs(rng, 3, 12):
        assert L.support(d) == pytest.approx(support_lp(G, g, d, 3), abs=1e-7)
    assert L.equals(feasibility_set(sys, 1, i))
    assert L.equals(controllable_set(sys, tunnel_set(sys, i - 1), 1))


def test_tunnel_determinedness_index_by_lp_redundancy():
    """i_L*: every stacked row beyond i_L* is redundant (up to 3 i_L*), and some row at
    step i_L* is not redundant for L_{i_L*-1} (so the index is the first one)."""
    sys = msd_system()
    seq = tunnel_sets(sys, 100)
    assert seq.converged
    iL = seq.index
    G, g, Z, z, Ah = _stacked_hold(sys, iL)
    worst = -np.inf
    for k in range(iL + 1, 3 * iL + 1, 3):
        for a, b in zip(Z @ np.linalg.matrix_power(Ah, k), z):
            res = lp(-a, G, g)
            worst = max(worst, -res.fun - b)
    assert worst < 1e-9
    Gm, gm, *_ = _stacked_hold(sys, iL - 1)
    viol = max(-lp(-a, Gm, gm).fun - b for a, b in zip(Z @ np.linalg.matrix_power(Ah, iL), z))
    assert viol > 1e-9
    # FeasibilitySets agrees with tunnel_sets and the literal lemma's index is one more
    F = FeasibilitySets(sys)
    assert F.tunnel_sequence(100).index == iL
    assert F.tunnel(iL + 5).equals(seq.limit)
    assert tunnel_sets_free_input(sys, 100).index == iL + 1


def test_robust_tunnel_set_closed_form_tube():
    """L̃_i = {x : Z A_h^k x <= z - sum_{j<k} h_W(E' A_h^j' Z')} (support functions of the box W)."""
    w = 0.02
    sys = msd_system(w)
    Ah = sys.A + sys.B @ sys.u_memory
    Z, z = box_rows(*state_bounds(realise(MSD, disturbance=False), y=(-2, 2), u=(-1, 1)))
    for i in (1, 5, 10):
        rows, rhs = [], []
        tube = np.zeros(len(z))
        for k in range(i + 1):
            rows.append(Z @ np.linalg.matrix_power(Ah, k))
            rhs.append(z - tube)
            tube = tube + w * np.abs(Z @ np.linalg.matrix_power(Ah, k) @ sys.E).ravel()
        assert tunnel_set(sys, i).equals(Polytope(np.vstack(rows), np.concatenate(rhs)))


# ---------------------------------------------------------------------------------------
# feasibility sets = projection of the MPC constraint polytope (2.38)
# ---------------------------------------------------------------------------------------


def _mpc_polytope(model, Nu, N2, y=(-2, 2), u=(-1, 1)):
    """{(x, U) : Ξ U <= f + Π x} from rtctl.control.linear.ssmpc (constraints on x(t..t+N2))."""
    real = realise(model, disturbance=False)
    lo, hi = state_bounds(real, y=y, u=u if "u" in real.blocks else None)
    cfg = EPSACConfig(horizons=Horizons(1, N2, Nu), penalty=Penalty.U, lam=1e-2,
                      constraints=Constraints(u_min=u[0], u_max=u[1]))
    q = condense(real, cfg, state_constraints=StateConstraints.box(lo, hi, k_min=0))
    n = real.n_states
    return np.hstack([-q.Pi[:, :n], q.Xi]), q.f, n


@pytest.mark.parametrize("Nu,N2", [(1, 8), (2, 6), (3, 5), (2, 2), (1, 1)])
def test_feasibility_set_is_projection_of_mpc_constraints(Nu, N2):
    sys = msd_system()
    XF = feasibility_set(sys, Nu, N2)
    G, g, n = _mpc_polytope(MSD, Nu, N2)
    rng = np.random.default_rng(100 * Nu + N2)
    for d in random_dirs(rng, n, 25):
        assert XF.support(d) == pytest.approx(support_lp(G, g, d, n), abs=1e-7)
    assert XF.equals(Polytope(G, g).project(range(n)))


def test_feasibility_set_without_input_memory():
    """First-order model: the state has no u(t-1); the augmented X_F = X_F(x) × U."""
    model = IOModel(A=[1, -0.7], B=[0, 0.5])
    sys, real = io_constrained_system(model, u_bounds=(-1, 1), y_bounds=(-1, 1))
    assert sys.n == 2 and real.n_states == 1
    for Nu, N2 in ((1, 4), (2, 5)):
        XF = feasibility_set(sys, Nu, N2)
        G, g, n = _mpc_polytope(model, Nu, N2, y=(-1, 1))
        XFx = Polytope(G, g).project(range(n))
        lo, hi = XFx.bounding_box()
        assert XF.equals(Polytope.box([lo[0], -1], [hi[0], 1]))


def test_feasibility_set_monotone_in_N2_and_cache():
    """Corollary 3.3.1's nesting and the memoised sets equal fresh computations."""
    sys = msd_system()
    F = FeasibilitySets(sys)
    prev = None
    for N2 in range(1, 12):
        cur = F.feasibility(1, N2)
        if prev is not None:
            assert cur.subset_of(prev)
        prev = cur
    assert F.feasibility(2, 9).equals(feasibility_set(sys, 2, 9))
    assert F.feasibility(0, 6).equals(tunnel_set(sys, 6))


def test_output_admissible_set_is_eq_3_26c():
    real = realise(MSD, disturbance=False)
    X = Polytope.box([-2, -2, -1], [2, 2, 1])
    Xg = output_admissible_set(X, real.C, Polytope.box([-2], [2]), Polytope.box([-0.2], [0.2]))
    assert Xg.equals(Polytope.box([-1.8, -2, -1], [1.8, 2, 1]))


# ---------------------------------------------------------------------------------------
# caps, errors
# ---------------------------------------------------------------------------------------


def test_not_finitely_determined_is_reported_not_looped():
    """A held input on a double integrator drifts: the tunnel sets shrink forever."""
    model = IOModel(A=[1, -2, 1], B=[0, 0.5, 0.5])
    sys, _ = io_constrained_system(model, u_bounds=(-1, 1), y_bounds=(-1, 1))
    seq = tunnel_sets(sys, 15)
    assert not seq.converged and seq.index is None
    assert "not finitely determined within 15 iterations" in seq.message
    assert len(seq.sets) == 16
    with pytest.raises(NotFinitelyDetermined, match="not finitely determined"):
        seq.limit
    with pytest.raises(IndexError):
        seq.at(40)
    # the volumes keep shrinking (second look at the same fact)
    v = [s.volume() for s in seq.sets[5:]]
    assert all(a > b for a, b in zip(v, v[1:]))


def test_with_input_memory_matches_realisation_memory():
    sys = msd_system()
    aug = with_input_memory(ConstrainedSystem(sys.A, sys.B, sys.X, sys.U))
    assert aug.n == 4
    # X_F of the augmented system is X_F × U (no rate constraints), for Nu >= 1
    XF = feasibility_set(sys, 1, 5)
    XFa = feasibility_set(aug, 1, 5)
    assert XFa.project([0, 1, 2]).equals(XF)
    product = Polytope(np.block([[XF.A, np.zeros((len(XF.b), 1))], [np.zeros((2, 3)), np.array([[1.0], [-1.0]])]]),
                       np.r_[XF.b, 1.0, 1.0])
    assert XFa.equals(product)


def test_bad_arguments_raise_model_error():
    sys = msd_system()
    with pytest.raises(ModelError, match="square"):
        ConstrainedSystem(np.ones((2, 3)), sys.B, sys.X, sys.U)
    with pytest.raises(ModelError, match="B must have"):
        ConstrainedSystem(sys.A, np.ones((2, 1)), sys.X, sys.U)
    with pytest.raises(ModelError, match="X must be"):
        ConstrainedSystem(sys.A, sys.B, Polytope.box([-1], [1]), sys.U)
    with pytest.raises(ModelError, match="both E and W"):
        ConstrainedSystem(sys.A, sys.B, sys.X, sys.U, E=np.ones((3, 1)))
    with pytest.raises(ModelError, match="bounded"):
        ConstrainedSystem(sys.A, sys.B, sys.X, sys.U, E=np.ones((3, 1)), W=Polytope.box([0], [np.inf]))
    bad = np.zeros((1, 3))
    bad[0, 0] = 1.0  # y(t) is not the last input
    with pytest.raises(ModelError, match="u_memory"):
        ConstrainedSystem(sys.A, sys.B, sys.X, sys.U, u_memory=bad)
    with pytest.raises(ModelError, match="u\\(t-1\\)"):
        tunnel_set(ConstrainedSystem(sys.A, sys.B, sys.X, sys.U), 3)
    with pytest.raises(ModelError, match="exceeds"):
        feasibility_set(sys, 3, 2)
    with pytest.raises(ModelError):
        tunnel_set(sys, -1)
