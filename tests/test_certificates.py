"""Persistent-feasibility certificates checked by closed-loop simulation (acceptance 2).

A certificate says that *any* feasible input selection keeps the MPC feasible. The closed
loops below use the MPC constraints written independently of rtctl.certify (the condensed
rows Ξ U <= f + Π x of rtctl.control.linear.ssmpc, or a disturbance tube written with support
functions), select inputs by the EPSAC QP (exact for Nu = 1: the clipped unconstrained
minimiser), uniformly at random or bang-bang among the feasible ones, and run 1,000 states of
the certified set for 500 steps (robust: disturbance at the vertices of its set). Rejected
certificates must come with a counterexample that really leads to an infeasible MPC, which is
checked by LP on the same independent constraints.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from rtctl.certify.algorithm10 import certify_io_model, io_constrained_system
from rtctl.certify.certificates import persistent_feasibility, subset_counterexample
from rtctl.certify.sets import ConstrainedSystem, FeasibilitySets, feasibility_set
from rtctl.certify.tuning import algorithm3, algorithm4, algorithm5
from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons, Penalty
from rtctl.control.models.zoh import zoh_iomodel
from rtctl.control.models.iomodel import IOModel
from rtctl.control.qp import OSQPBackend, QPStatus
from rtctl.control.models.realisation import realise, state_bounds
from rtctl.control.linear.ssmpc import StateConstraints, condense
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope

MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, Ts_s=0.01)
N_STATES, N_STEPS = 1000, 500
FEAS_TOL = 1e-8


def mpc_qp(model, Nu, N2, *, y=(-2.0, 2.0), u=(-1.0, 1.0), y_state=None, lam=1e-2):
    """The EPSAC regulation QP on the realisation, set-point as parameter θ = [x, w].

    ``y_state`` overrides the bound on the current-output entry (constraint tightening)."""
    real = realise(model, disturbance=False)
    lo, hi = state_bounds(real, y=y, u=u if "u" in real.blocks else None)
    if y_state is not None:
        lo[0], hi[0] = y_state
    cfg = EPSACConfig(horizons=Horizons(1, N2, Nu), penalty=Penalty.U, lam=lam,
                      constraints=Constraints(u_min=u[0], u_max=u[1]))
    return condense(real, cfg, setpoint=None, state_constraints=StateConstraints.box(lo, hi, k_min=0)), real


def interval_nu1(q, X, w):
    """Feasible input interval [lo, hi] of a Nu = 1 QP for many states at once, the zero-row
    (state-only) constraint slack, and the exact QP solution (clip of the unconstrained one)."""
    th = np.hstack([X, w[:, None]])
    rhs = q.f[None, :] + th @ q.Pi.T
    xi = q.Xi[:, 0]
    pos, neg, zero = xi > 1e-14, xi < -1e-14, np.abs(xi) <= 1e-14
    hi = np.min(rhs[:, pos] / xi[pos], axis=1)
    lo = np.max(rhs[:, neg] / xi[neg], axis=1) if neg.any() else np.full(len(X), -np.inf)
    slack0 = np.min(rhs[:, zero], axis=1) if zero.any() else np.full(len(X), np.inf)
    u_unc = -(th @ q.Omega.T + q.omega)[:, 0] / q.Phi[0, 0]
    return lo, hi, slack0, np.clip(u_unc, lo, hi)


def run_nu1(q, real, X0, rng, *, steps=N_STEPS, disturb=None, meas=None):
    """Closed loop of a Nu = 1 MPC from each row of X0 with mixed feasible selections.

    ``disturb(rng, K)`` adds E w to the state update, ``meas(rng, K)`` returns an output
    disturbance that shifts the EPSAC set-point (the selection depends on it). Returns the
    smallest feasibility margin seen and the visited states."""
    K = len(X0)
    X = X0.copy()
    strategy = np.arange(K) % 3  # 0: EPSAC QP, 1: uniform feasible, 2: bang-bang
    worst = np.inf
    visited = []
    w = rng.uniform(-2, 2, K)
    for t in range(steps):
        if t % 50 == 0:
            w = rng.uniform(-2, 2, K)
        n = meas(rng, K) if meas else np.zeros(K)
        lo, hi, slack0, u_qp = interval_nu1(q, X, w - n)
        worst = min(worst, float(np.min(hi - lo)), float(np.min(slack0)))
        hi = np.maximum(hi, lo)  # round-off at the boundary; a real gap fails through `worst`
        u = np.where(strategy == 0, u_qp, np.where(strategy == 1, rng.uniform(lo, hi), np.where(rng.random(K) < 0.5, lo, hi)))
        Xn = X @ real.A.T + u[:, None] @ real.B.T
        if disturb is not None:
            Xn = Xn + disturb(rng, K)
        X = Xn
        visited.append(X)
    return worst, np.vstack(visited)


def lp_margin(q, x, w=0.0, fix_u0=None):
    """Largest common slack of Ξ U <= f + Π θ (None: infeasible), by HiGHS (independent)."""
    _, _, M, N = q.qp_at(np.r_[x, w])
    Nu = M.shape[1]
    bounds = [(None, None)] * Nu + [(None, 1.0)]
    if fix_u0 is not None:
        bounds[0] = (fix_u0, fix_u0)
    res = linprog(np.r_[np.zeros(Nu), -1.0], A_ub=np.hstack([M, np.ones((len(N), 1))]), b_ub=N,
                  bounds=bounds, method="highs")
    return res.x[-1] if res.status == 0 else None


def initial_states(P: Polytope, rng, k=N_STATES):
    """k states of P: all its vertices (the hardest ones) and uniform samples."""
    V = P.vertices
    return np.vstack([V, P.sample(k - len(V), rng)])


# ---------------------------------------------------------------------------------------
# certified → simulation never infeasible
# ---------------------------------------------------------------------------------------


def test_msd_nominal_certificate_simulation():
    res = certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2), Nu=1, N2=8)
    cert = res.certificate
    assert cert.certified and cert.kind == "persistent" and cert.counterexample is None
    q, real = mpc_qp(MSD, 1, 8)
    rng = np.random.default_rng(0)
    X0 = initial_states(cert.certified_set, rng)
    lo, hi, s0, _ = interval_nu1(q, X0, np.zeros(len(X0)))
    assert np.all(hi - lo >= -FEAS_TOL) and np.all(s0 >= -FEAS_TOL)  # the set is feasible
    worst, visited = run_nu1(q, real, X0, rng)
    assert worst >= -FEAS_TOL
    assert np.all(np.abs(visited[:, :2]) <= 2 + 1e-9) and np.all(np.abs(visited[:, 2]) <= 1 + 1e-12)
    assert cert.certified_set.contains(visited, tol=1e-7).all()


def test_msd_robust_output_disturbance_simulation():
    """γ = 0.2 mm (3.26c): the tightened MPC stays feasible and |y + n| <= 2 with n = ±γ."""
    g = 0.2
    res = certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2), Nu=1, N2=8, gamma=g)
    cert = res.certificate
    assert cert.certified and cert.kind == "robust-persistent"
    q, real = mpc_qp(MSD, 1, 8, y_state=(-2 + g, 2 - g))
    # the tightened MPC's own feasible set is the certified set (support functions)
    G = np.hstack([-q.Pi[:, :3], q.Xi])
    for d in np.random.default_rng(5).normal(size=(10, 3)):
        r = linprog(np.r_[-d, 0.0], A_ub=G, b_ub=q.f, bounds=(None, None), method="highs")
        assert cert.certified_set.support(d) == pytest.approx(-r.fun, abs=1e-7)
    rng = np.random.default_rng(1)
    X0 = initial_states(cert.certified_set, rng)
    worst, visited = run_nu1(q, real, X0, rng, meas=lambda r, K: r.choice([-g, g], size=K))
    assert worst >= -FEAS_TOL
    n = rng.choice([-g, g], size=len(visited))
    assert np.all(np.abs(visited[:, 0] + n) <= 2 + 1e-9)


def _tube_rows(sys: ConstrainedSystem, N2: int, wmax: float):
    """Robust Nu = 1 MPC written out: x(t+k) = M_k x + N_k u + tube, Z x(t+k) <= z - tube_k."""
    Ah = sys.A + sys.B @ sys.u_memory
    Z, z = sys.X.A, sys.X.b  # the box rows (input data)
    M, Nm = np.eye(3), np.zeros((3, 1))
    tube = np.zeros(len(z))
    rows, rhs, Pi = [], [], []
    for k in range(N2 + 1):
        rows.append(Z @ Nm)
        rhs.append(z - tube)
        Pi.append(-Z @ M)
        step = sys.A if k == 0 else Ah
        tube = tube + wmax * np.abs(Z @ np.linalg.matrix_power(Ah, k) @ sys.E).ravel()
        M, Nm = step @ M, step @ Nm + (sys.B if k == 0 else 0.0)
    rows += [np.array([[1.0], [-1.0]])]
    rhs += [np.array([1.0, 1.0])]
    Pi += [np.zeros((2, 3))]
    return np.vstack(rows), np.concatenate(rhs), np.vstack(Pi)


def _msd_state_disturbed(w):
    sys, _ = io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))
    return ConstrainedSystem(sys.A, sys.B, sys.X, sys.U, E=np.array([[1.0], [0.0], [0.0]]),
                             W=Polytope.box([-w], [w]), u_memory=sys.u_memory)


def test_robust_state_disturbance_certificate_simulation():
    """x(t+1) = A x + B u + e1 w, |w| <= 0.02, w at ±0.02: the tube MPC never fails."""
    wmax = 0.02
    sys = _msd_state_disturbed(wmax)
    cert = persistent_feasibility(sys, 1, 8)
    assert cert.certified and cert.kind == "robust-persistent"
    Xi, f, Pi = _tube_rows(sys, 8, wmax)
    G = np.hstack([-Pi, Xi])
    rng = np.random.default_rng(2)
    for d in rng.normal(size=(10, 3)):  # the tube MPC's feasible set is the certified set
        r = linprog(np.r_[-d, 0.0], A_ub=G, b_ub=f, bounds=(None, None), method="highs")
        assert cert.certified_set.support(d) == pytest.approx(-r.fun, abs=1e-7)
    X = initial_states(cert.certified_set, rng)
    xi = Xi[:, 0]
    pos, neg, zero = xi > 1e-14, xi < -1e-14, np.abs(xi) <= 1e-14
    worst = np.inf
    for t in range(N_STEPS):
        rhs = f[None, :] + X @ Pi.T
        hi = np.min(rhs[:, pos] / xi[pos], axis=1)
        lo = np.max(rhs[:, neg] / xi[neg], axis=1)
        worst = min(worst, float(np.min(hi - lo)), float(np.min(rhs[:, zero])))
        hi = np.maximum(hi, lo)
        u = np.where(rng.random(len(X)) < 0.5, rng.uniform(lo, hi), np.where(rng.random(len(X)) < 0.5, lo, hi))
        X = X @ sys.A.T + u[:, None] @ sys.B.T + rng.choice([-wmax, wmax], size=(len(X), 1)) @ sys.E.T
        assert np.all(np.abs(X[:, 0]) <= 2 + 1e-9)
    assert worst >= -FEAS_TOL


# ---------------------------------------------------------------------------------------
# rejected → a counterexample that really leads to infeasibility
# ---------------------------------------------------------------------------------------


def _check_counterexample_nominal(cert, q, sys, x_dims=slice(None)):
    ce = cert.counterexample
    assert ce is not None and ce.violation > 0
    assert cert.feasibility_set.contains(ce.x, tol=1e-9)
    assert np.allclose(sys.A @ ce.x + sys.B @ ce.u, ce.x_next, atol=1e-9)
    assert not cert.feasibility_set.contains(ce.x_next)
    # independent: at x the MPC has a feasible sequence starting with u, at x_next none
    m_now = lp_margin(q, ce.x[x_dims], fix_u0=float(ce.u[0]))
    assert m_now is not None and m_now >= -1e-9
    assert lp_margin(q, ce.x_next[x_dims]) is None or lp_margin(q, ce.x_next[x_dims]) < -1e-7


def test_flight_pitch_rejected_counterexample():
    """Section 3.5.2 with θ'' = M / I_yy (I_yy = 1000), Ts = 0.05, |M| <= 5, |θ| <= 0.1867."""
    model = zoh_iomodel([[0, 1], [0, 0]], [0, 1e-3], [1, 0], 0.05)
    res = certify_io_model(model, u_bounds=(-5, 5), y_bounds=(-0.1867, 0.1867), Nu=2, N2=12, compute_indices=False)
    cert = res.certificate
    assert not cert.certified and "outside" in cert.reason
    q, _ = mpc_qp(model, 2, 12, y=(-0.1867, 0.1867), u=(-5, 5))
    _check_counterexample_nominal(cert, q, res.system)
    # and in closed loop: apply u at x, the next MPC problem (any set-point) is infeasible
    ce = cert.counterexample
    xn = res.realisation.A @ ce.x + res.realisation.B[:, 0] * ce.u[0]
    assert np.allclose(xn, ce.x_next)
    assert q.solve(np.r_[xn, 0.0], OSQPBackend()).status is QPStatus.INFEASIBLE


def test_unstable_model_not_certified_with_counterexample():
    """y = 0.1 q^-1 / (1 - 1.5 q^-1) u: X_F(1,5) reaches beyond what |u| <= 1 can hold."""
    model = IOModel(A=[1, -1.5], B=[0, 0.1])
    res = certify_io_model(model, u_bounds=(-1, 1), y_bounds=(-10, 10), Nu=1, N2=5)
    cert = res.certificate
    assert not cert.certified
    assert res.system.n == 2  # augmented with u(t-1)
    q, _ = mpc_qp(model, 1, 5, y=(-10, 10))
    _check_counterexample_nominal(cert, q, res.system, x_dims=slice(0, 1))


def test_simulation_detects_a_rejected_set():
    """The closed-loop harness can fail: from the rejected X_F(1,5) of the unstable model some
    feasible selections make the MPC infeasible."""
    model = IOModel(A=[1, -1.5], B=[0, 0.1])
    res = certify_io_model(model, u_bounds=(-1, 1), y_bounds=(-10, 10), Nu=1, N2=5, compute_indices=False)
    q, real = mpc_qp(model, 1, 5, y=(-10, 10))
    rng = np.random.default_rng(8)
    X0 = initial_states(res.certificate.feasibility_set, rng, 300)[:, :1]
    worst, _ = run_nu1(q, real, X0, rng, steps=30)
    assert worst < -1e-3


def test_robust_state_disturbance_rejected_counterexample():
    wmax = 0.02
    sys = _msd_state_disturbed(wmax)
    cert = persistent_feasibility(sys, 1, 12)
    assert not cert.certified
    ce = cert.counterexample
    assert ce.w is not None and abs(ce.w[0]) <= wmax + 1e-12
    assert np.allclose(sys.A @ ce.x + sys.B @ ce.u + sys.E @ ce.w, ce.x_next, atol=1e-9)
    Xi, f, Pi = _tube_rows(sys, 12, wmax)
    # at x the tube MPC accepts u; at x_next no u satisfies the tube constraints
    assert np.all(Xi[:, 0] * ce.u[0] <= f + Pi @ ce.x + 1e-9)
    r = linprog([0.0], A_ub=Xi, b_ub=f + Pi @ ce.x_next, bounds=(None, None), method="highs")
    assert r.status == 2


def test_subset_counterexample_basic():
    P = Polytope.box([0, 0], [2, 1])
    Q = Polytope.box([0, 0], [1, 1])
    pt, viol, _ = subset_counterexample(P, Q)
    assert P.contains(pt) and not Q.contains(pt) and viol > 0
    assert subset_counterexample(Q, P) is None


# ---------------------------------------------------------------------------------------
# bad input, algorithm 10, tuning
# ---------------------------------------------------------------------------------------


def test_bad_inputs_are_refused_or_named():
    c = certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=None, Nu=1, N2=8).certificate
    assert not c.certified and "unbounded" in c.reason
    c = certify_io_model(MSD, u_bounds=None, y_bounds=(-2, 2), Nu=1, N2=8).certificate
    assert not c.certified and "unbounded" in c.reason
    with pytest.raises(ModelError, match="low > high"):
        certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=(2, -2), Nu=1, N2=8)
    c = certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=(2.5, 3), Nu=1, N2=20).certificate
    assert not c.certified and "empty" in c.reason and c.certified_set is None
    with pytest.raises(ModelError, match="gamma"):
        certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2), Nu=1, N2=8, gamma=3.0)
    with pytest.raises(ModelError, match="horizons"):
        persistent_feasibility(io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))[0], 0, 8)
    # an empty state constraint set (polytope given directly)
    sys, _ = io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))
    empty = ConstrainedSystem(sys.A, sys.B, Polytope.empty(3), sys.U, u_memory=sys.u_memory)
    c = persistent_feasibility(empty, 1, 8)
    assert not c.certified and "empty" in c.reason


def test_empty_feasibility_set_is_really_infeasible():
    c = certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=(2.5, 3), Nu=1, N2=20).certificate
    q, _ = mpc_qp(MSD, 1, 20, y=(2.5, 3))
    rng = np.random.default_rng(4)
    for x in rng.uniform([2.5, 2.5, -1], [3, 3, 1], size=(30, 3)):
        assert lp_margin(q, x) is None or lp_margin(q, x) < 0
    assert c.feasibility_set.is_empty()


def test_algorithm10_matches_direct_construction():
    res = certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2), Nu=1, N2=8)
    real = realise(MSD, disturbance=False)
    lo, hi = state_bounds(real, y=(-2, 2), u=(-1, 1))
    sys = ConstrainedSystem(real.A, real.B, Polytope.box(lo, hi), Polytope.box([-1], [1]),
                            u_memory=np.array([[0.0, 0.0, 1.0]]))
    direct = persistent_feasibility(sys, 1, 8)
    assert direct.certified == res.certificate.certified
    assert direct.certified_set.equals(res.certificate.certified_set)
    assert res.certificate.indices["i_L"] is not None and res.certificate.summary()["certified"]


def test_tuned_horizons_pass_the_test_and_alg5_is_first_invariant():
    sys, _ = io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))
    F = FeasibilitySets(sys)
    a3, a4, a5 = algorithm3(sys, sets=F), algorithm4(sys, sets=F), algorithm5(sys, sets=F, max_N2=20)
    assert a3.Nu == 1 and a3.N2 == a3.i_L + 1
    assert a4.N2 == a4.i_L + a4.Nu
    for a in (a3, a4, a5):
        assert persistent_feasibility(sys, a.Nu, a.N2, sets=F).certified, a
    # algorithm 5: the chosen X_F is control invariant and no earlier pair is (vertex LPs)
    def invariant(P):
        for v in P.vertices:
            r = linprog([0.0], A_ub=np.vstack([P.A @ sys.B, sys.U.A]),
                        b_ub=np.r_[P.b - P.A @ (sys.A @ v) + 1e-9, sys.U.b], bounds=(None, None), method="highs")
            if r.status != 0:
                return False
        return True

    Nu_s, N2_s = a5.invariant_horizons
    assert invariant(F.feasibility(Nu_s, N2_s))
    for N2 in range(2, N2_s + 1):
        for Nu in range(1, N2 if N2 < N2_s else Nu_s):
            assert not invariant(F.feasibility(Nu, N2)), (Nu, N2)


def _run_osqp(q, real, X0, steps, rng):
    solver = OSQPBackend(eps=1e-9)
    for x in X0:
        x = x.copy()
        w = rng.uniform(-2, 2)
        for _t in range(steps):
            r = q.solve(np.r_[x, w], solver)
            if r.status is QPStatus.OPTIMAL:
                u0 = r.x[0]
            else:  # OSQP trouble at the boundary: fall back to an LP point, fail only if none
                m = lp_margin(q, x, w)
                assert m is not None and m >= -1e-8, (x, r.status)
                _, _, M, N = q.qp_at(np.r_[x, w])
                u0 = linprog(np.zeros(M.shape[1]), A_ub=M, b_ub=N + 1e-10, bounds=(None, None), method="highs").x[0]
            x = real.A @ x + real.B[:, 0] * u0


def test_msd_nu2_certificate_short_osqp_simulation():
    """Algorithm 5's Nu = 2 horizons: OSQP closed loops (short; the full run is marked slow)."""
    sys, _ = io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))
    a5 = algorithm5(sys, max_N2=20)
    cert = persistent_feasibility(sys, a5.Nu, a5.N2)
    assert cert.certified
    q, real = mpc_qp(MSD, a5.Nu, a5.N2)
    rng = np.random.default_rng(6)
    _run_osqp(q, real, initial_states(cert.certified_set, rng, 30), 60, rng)


@pytest.mark.slow
def test_msd_nu2_certificate_full_osqp_simulation():
    sys, _ = io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))
    a5 = algorithm5(sys, max_N2=20)
    cert = persistent_feasibility(sys, a5.Nu, a5.N2)
    q, real = mpc_qp(MSD, a5.Nu, a5.N2)
    rng = np.random.default_rng(7)
    _run_osqp(q, real, initial_states(cert.certified_set, rng, N_STATES), N_STEPS, rng)


@pytest.mark.slow
def test_reproductions_run():
    import tempfile
    from pathlib import Path

    from rtctl.reproduce import load_case

    with tempfile.TemporaryDirectory() as d:
        msd = load_case("msd-certify").run(Path(d), lambda _m: None)
        flight = load_case("flight-certify").run(Path(d), lambda _m: None)
    for k in ("i_L", "i_K", "volume_XF_1_8", "volume_XF_1_32", "persistent_1_8", "robust_persistent_1_8",
              "alg3", "alg4", "alg5"):
        assert k in msd
    assert msd["persistent_1_8"] and msd["robust_persistent_1_8"]
    assert msd["volume_XF_1_8"] == pytest.approx(feasibility_set(
        io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))[0], 1, 8).volume())
    assert set(flight) >= {"persistent_2_12", "volume_XF"}
