"""mp-QP (theorem 2.4.3 + exploration): the explicit law equals an online QP solver.

Second computations used: the active-set QP solver of rtctl.control.qp at sampled
parameters (law, cost, feasibility), LP feasibility of the lifted set, the PWA law's
continuity across facets (theorem 3.4.2), facets sampled and located in neighbouring regions,
pairwise-disjoint region interiors, and Σ vol(regions) = vol(X_F) with X_F obtained by a
different projection method than the solver's.
"""

import numpy as np
import pytest
from scipy.optimize import linprog

from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons
from rtctl.control.models.iomodel import IOModel
from rtctl.control.explicit.mpqp import (
    MPQPError,
    MPQPOptions,
    MPQPProblem,
    ParameterSetError,
    RegionBudgetExceeded,
    solve_mpqp,
)
from rtctl.control.qp import ActiveSetQP
from rtctl.control.models.realisation import realise, state_bounds
from rtctl.control.linear.ssmpc import StateConstraints, condense
from rtctl.errors import ModelError, SolverError
from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import regiondiff

MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, Ts_s=0.01)


def random_problem(seed: int, degenerate: bool) -> MPQPProblem:
    rng = np.random.default_rng(seed)
    nu, p, m = int(rng.integers(1, 4)), int(rng.integers(2, 4)), int(rng.integers(5, 12))
    L = rng.normal(size=(nu, nu))
    Phi = L @ L.T + 0.5 * np.eye(nu)
    Om, om = rng.normal(size=(nu, p)), 0.3 * rng.normal(size=nu)
    Xi, f, Pi = rng.normal(size=(m, nu)), rng.uniform(0.5, 2, m), 0.5 * rng.normal(size=(m, p))
    if degenerate:
        # weakly active: a row that is the sum of two others (in Ξ, f and Π)
        Xi, f, Pi = np.vstack([Xi, Xi[0] + Xi[1]]), np.r_[f, f[0] + f[1]], np.vstack([Pi, Pi[0] + Pi[1]])
        # same Ξ row with a different Π, and an exact (scaled) duplicate
        Xi, f, Pi = np.vstack([Xi, Xi[2]]), np.r_[f, f[2]], np.vstack([Pi, 0.5 * Pi[2]])
        Xi, f, Pi = np.vstack([Xi, 2 * Xi[3]]), np.r_[f, 2 * f[3]], np.vstack([Pi, 2 * Pi[3]])
    return MPQPProblem(Phi, Om, om, Xi, f, Pi, Polytope.box(-np.ones(p), np.ones(p)))


def lifted_margin(prob: MPQPProblem, theta: np.ndarray) -> float:
    """max s s.t. ΞU + s ≤ f + Πθ (LP): > 0 strictly feasible, < 0 infeasible."""
    m, nu = prob.Xi.shape
    res = linprog(
        np.r_[np.zeros(nu), -1.0], A_ub=np.hstack([prob.Xi, np.ones((m, 1))]), b_ub=prob.f + prob.Pi @ theta,
        bounds=[(None, None)] * nu + [(None, 1.0)], method="highs",
    )
    return -res.fun


def locate(sol, theta, tol=1e-9):
    return [i for i, r in enumerate(sol.regions) if np.all(r.A @ theta <= r.b + tol)]


def check_against_qp(prob, sol, n_points, seed):
    rng = np.random.default_rng(seed)
    qp = ActiveSetQP(tol=1e-12)
    lo, hi = prob.theta_set.bounding_box()
    worst, n_feas, n_infeas = 0.0, 0, 0
    for th in rng.uniform(lo, hi, size=(n_points, prob.n_theta)):
        marg = lifted_margin(prob, th)
        if abs(marg) < 1e-7:
            continue
        hits = locate(sol, th)
        if marg < 0:
            n_infeas += 1
            assert not hits, f"infeasible θ={th} located in region {hits}"
            continue
        n_feas += 1
        assert hits, f"feasible θ={th} not covered by any region"
        res = qp.solve(prob.Phi, prob.Omega @ th + prob.omega, prob.Xi, prob.f + prob.Pi @ th)
        assert res.ok
        for i in hits:
            r = sol.regions[i]
            worst = max(worst, float(np.abs(r.F @ th + r.G - res.x).max()))
            # optimal value J*(θ) from the region's quadratic = cost at the QP solution
            J_qp = 0.5 * res.x @ prob.Phi @ res.x + res.x @ (prob.Omega @ th + prob.omega)
            assert abs(th @ r.Q @ th + r.q @ th + r.r - J_qp) <= 1e-8 * max(1.0, abs(J_qp))
    return worst, n_feas, n_infeas


# seeds 0, 1 (each with and without degenerate rows) in the default run; 2..7 behind -m slow
@pytest.mark.parametrize("seed", [0, 1] + [pytest.param(s, marks=pytest.mark.slow) for s in range(2, 8)])
@pytest.mark.parametrize("degenerate", [False, True])
def test_random_mpqp_equals_active_set_qp(seed, degenerate):
    prob = random_problem(seed, degenerate)
    sol = solve_mpqp(prob)
    worst, n_feas, _ = check_against_qp(prob, sol, 300, seed + 100)
    assert n_feas > 20
    assert worst <= 1e-8
    # volumes: X_F by Fourier-Motzkin here (the solver projects through the vertices)
    p, nu = prob.n_theta, prob.n_u
    lifted = Polytope(
        np.vstack([np.hstack([-prob.Pi, prob.Xi]), np.hstack([prob.theta_set.A, np.zeros((len(prob.theta_set.b), nu))])]),
        np.r_[prob.f, prob.theta_set.b],
    )
    XF = lifted.project(range(p), method="fourier")
    vol = sum(Polytope(r.A, r.b).volume() for r in sol.regions)
    assert abs(vol - XF.volume()) <= 1e-7 * XF.volume()
    # the exploration alone (no volume check / repair) finds the same partition
    quick = solve_mpqp(prob, MPQPOptions(verify=False))
    assert sorted(r.active for r in quick.regions) == sorted(r.active for r in sol.regions)


def test_degenerate_licq_failure_resolved():
    """Three constraints active at once in R² (LICQ fails on a full-dimensional set)."""
    # the unconstrained optimum Φ⁻¹(θ1·1 + ω') pushes both inputs up against U_i ≤ θ2, where
    # U1 + U2 ≤ 2 θ2 is active too (implied by the other two): 3 active rows in R²
    Phi = np.diag([1.0, 3.0])
    Omega = -np.array([[1.0, 0.0], [1.0, 0.0]])
    omega = -np.array([1.0, 0.5])
    Xi = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    f = np.array([0.0, 0.0, 0.0, 2.0, 2.0])
    Pi = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 2.0], [0.0, 0.0], [0.0, 0.0]])
    prob = MPQPProblem(Phi, Omega, omega, Xi, f, Pi, Polytope.box([-1.0, -1.0], [1.0, 1.0]))
    sol = solve_mpqp(prob)
    worst, n_feas, _ = check_against_qp(prob, sol, 400, 7)
    assert n_feas > 100 and worst <= 1e-9
    # a point deep in the degenerate zone: all three upper rows active
    th = np.array([0.9, -0.5])
    hits = locate(sol, th)
    assert hits and np.allclose(sol.regions[hits[0]].F @ th + sol.regions[hits[0]].G, [-0.5, -0.5])


def _msd_problem(Nu, setpoint):
    real = realise(MSD, disturbance=False)
    lo, hi = state_bounds(real, y=(-2, 2), u=(-1, 1))
    cfg = EPSACConfig(horizons=Horizons(1, 8, Nu), penalty="u", lam=0.1, constraints=Constraints(u_min=-1, u_max=1))
    cqp = condense(real, cfg, setpoint=None if setpoint else 0.0, state_constraints=StateConstraints.box(lo, hi))
    Th = Polytope.box(np.r_[lo, -1.5], np.r_[hi, 1.5]) if setpoint else Polytope.box(lo, hi)
    return MPQPProblem.from_condensed(cqp, Th)


@pytest.mark.parametrize("Nu,setpoint", [(1, False), (3, False), (2, True)])
def test_msd_partition_facets_continuity_disjointness(Nu, setpoint):
    prob = _msd_problem(Nu, setpoint)
    events = []
    sol = solve_mpqp(prob, progress=events.append)
    assert events[-1].phase == "done" and events[-1].regions == sol.n_regions
    assert [e.regions for e in events if e.phase == "explore"] == list(range(1, sol.n_regions + 1))
    regs = [Polytope(r.A, r.b) for r in sol.regions]
    XF = sol.feasible_set
    # interiors pairwise disjoint
    for i in range(len(regs)):
        for j in range(i + 1, len(regs)):
            _, rad = (regs[i] & regs[j]).chebyshev_ball()
            assert rad <= 1e-9, f"regions {i} and {j} overlap (inscribed radius {rad})"
    # every facet not on ∂X_F is covered by facets of neighbours, and the law is continuous there
    rng = np.random.default_rng(0)
    n_checked = 0
    for i, r in enumerate(sol.regions):
        for j in range(len(r.b)):
            a, beta = r.A[j], r.b[j]
            if XF.support(a) <= beta + 1e-9:
                continue  # on the boundary of X_F
            others = np.delete(np.arange(len(r.b)), j)
            facet = Polytope(r.A[others], r.b[others], a[None, :], [beta])
            for th in facet.sample(20, rng):
                nbs = [k for k in locate(sol, th, 1e-7) if k != i]
                assert nbs, f"facet {j} of region {i} has no neighbour at θ={th}"
                for k in nbs:
                    nb = sol.regions[k]
                    assert np.allclose(nb.F @ th + nb.G, r.F @ th + r.G, atol=1e-7)
                n_checked += 1
    assert n_checked > 0
    assert abs(sol.stats["volume_regions"] - XF.volume()) <= 1e-7 * XF.volume()
    # no gaps: X_F minus the union of the regions (region difference) is empty
    rest = regiondiff(XF, regs)
    assert rest.volume() <= 1e-9 * XF.volume(), f"{len(rest)} uncovered pieces, volume {rest.volume():.3g}"


def test_region_budget_raises():
    prob = _msd_problem(3, False)
    with pytest.raises(RegionBudgetExceeded, match="max_regions = 4"):
        solve_mpqp(prob, MPQPOptions(max_regions=4))
    assert issubclass(RegionBudgetExceeded, MPQPError) and issubclass(MPQPError, SolverError)


def test_bad_parameter_sets_raise():
    prob = random_problem(1, False)
    p = prob.n_theta
    kw = dict(Phi=prob.Phi, Omega=prob.Omega, omega=prob.omega, Xi=prob.Xi, f=prob.f, Pi=prob.Pi)
    with pytest.raises(ParameterSetError, match="unbounded"):
        solve_mpqp(MPQPProblem(**kw, theta_set=Polytope(np.eye(p)[:1], [1.0])))
    with pytest.raises(ParameterSetError, match="empty"):
        solve_mpqp(MPQPProblem(**kw, theta_set=Polytope.box(np.ones(p), -np.ones(p))))
    with pytest.raises(ParameterSetError, match="no interior"):
        lo, hi = -np.ones(p), np.ones(p)
        lo[0] = hi[0] = 0.5
        solve_mpqp(MPQPProblem(**kw, theta_set=Polytope.box(lo, hi)))
    # contradictory inputs: U ≤ -1 and U ≥ 1 → X_F empty
    nu = prob.n_u
    e = np.zeros((1, nu))
    e[0, 0] = 1.0
    bad = MPQPProblem(prob.Phi, prob.Omega, prob.omega, np.vstack([e, -e]), [-1.0, -1.0], np.zeros((2, p)), Polytope.box(-np.ones(p), np.ones(p)))
    with pytest.raises(ParameterSetError, match="X_F is empty"):
        solve_mpqp(bad)
    # constraints on θ alone that exclude Θ
    bad2 = MPQPProblem(prob.Phi, prob.Omega, prob.omega, np.zeros((1, nu)), [-5.0], np.ones((1, p)), Polytope.box(-np.ones(p), np.ones(p)))
    with pytest.raises(ParameterSetError, match="parameters alone"):
        solve_mpqp(bad2)
    assert issubclass(ParameterSetError, ModelError) and issubclass(ParameterSetError, ValueError)
    with pytest.raises(ModelError, match="max_regions"):
        MPQPOptions(max_regions=0)
