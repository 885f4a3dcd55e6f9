"""Recursive certificate of a table with the set-point as a parameter (set-point held in the
closed loop), and the two polytope numerics it needed (degenerate LPs, thin 6-D polytopes).

Second computations: closed-loop runs of the *table* (point location + law) on the nominal
model from sampled parameters of the certified set with the set-point held constant; LP
optima against the vertices found; a direct HiGHS interior-point solve.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from rtctl.certify.pipeline import certify
from rtctl.certify.recursive import closed_loop_dynamics
from rtctl.certify.spec import load_spec
from rtctl.control.models.realisation import realise
from rtctl.errors import ModelError
from rtctl.geometry import lp as glp
from rtctl.geometry import Polytope

ROOT = Path(__file__).resolve().parent.parent
DATA = np.load(Path(__file__).resolve().parent / "data" / "degenerate_polytopes.npz")

# the MSD of section 3.5.1 with a short horizon: the persistent test is skipped
# (kind = "recursive") and algorithm 6 has to cut X_F x W down over several iterations
MSD_SETPOINT_RANGE = (ROOT / "specs" / "msd.toml").read_text().replace(
    "setpoint = 0.0", "setpoint_min = -1.5\nsetpoint_max = 1.5").replace("N2 = 8", "N2 = 3") + (
    '\n[certificate]\nkind = "recursive"\n')


@pytest.fixture(scope="module")
def certified_msd(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "msd_w.toml"
    p.write_text(MSD_SETPOINT_RANGE)
    spec = load_spec(p)
    return spec, certify(spec, want_table=True, progress=lambda m: None)


def test_setpoint_parameter_table_is_certified_for_every_constant_setpoint(certified_msd):
    spec, out = certified_msd
    assert out.certified and out.kind == "recursive", out.reason
    assert "[-1.5, 1.5]" in out.reason
    table = out.table
    assert table.certificate["certified"] and table.certificate["sets"]
    assert table.parameter_names[-1] == "w"
    # algorithm 6 had work to do: the certified set is strictly smaller than X_F x W
    assert out.recursive["iterations"] > 1 and out.recursive["regions"] > out.recursive["initial_regions"]

    # second computation: the table drives the nominal model from sampled certified (x, w),
    # w held; every state stays certified and within the constraints for 300 steps
    real = realise(spec.io_model(), disturbance=False)
    rng = np.random.default_rng(3)
    regions = out.sets["invariant_subset"].polytopes
    vols = np.array([P.volume() for P in regions])
    pick = rng.choice(len(regions), size=300, p=vols / vols.sum())
    theta = np.vstack([regions[i].sample(1, rng) for i in pick])
    n = real.n_states
    x, w = theta[:, :n].copy(), theta[:, n:].copy()
    c = spec.constraints
    for _ in range(300):
        th = np.hstack([x, w])
        u, reg, cert = table.evaluate_batch(th)
        assert np.all(reg >= 0) and np.all(cert)
        assert np.all((u >= c.u_min - 1e-9) & (u <= c.u_max + 1e-9))
        x = x @ real.A.T + u[:, :1] @ real.B.T
        y = x @ real.C.T
        assert np.all((y >= c.y_min - 1e-7) & (y <= c.y_max + 1e-7))
    # the loop tracks: after 300 steps y is at the held set-point wherever it is feasible
    assert np.median(np.abs(y - w)) < 1e-3


def test_points_outside_the_setpoint_range_are_not_certified(certified_msd):
    _, out = certified_msd
    table = out.table
    x0 = np.zeros(table.n_params - 1)
    assert table.in_certified(np.r_[x0, 0.5])
    assert not table.in_certified(np.r_[x0, 1.6])  # beyond setpoint_max


def test_a_fixed_parameter_outside_the_law_names_the_cause():
    box = Polytope.box([-1.0, 2.0], [1.0, 12.0])  # (x, w) with w in [2, 12]
    law = [(box, np.array([[-0.5, 0.1]]), np.array([0.0]))]
    with pytest.raises(ModelError, match=r"fixed parameter p = \[0.0\].*outside"):
        closed_loop_dynamics(np.array([[0.9]]), np.array([[1.0]]), law, parameter=np.array([0.0]))
    pieces = closed_loop_dynamics(np.array([[0.9]]), np.array([[1.0]]), law, n_held=1)
    assert len(pieces) == 1 and np.allclose(pieces[0].maps[0].A, [[0.4, 0.1], [0.0, 1.0]])


def test_degenerate_chebyshev_lp_is_solved_when_presolve_gives_up():
    # a Chebyshev-ball LP of a flat region-difference piece (u(t-1) pinned at 0.8 A) from
    # algorithm 6 on the clutch fill table; HiGHS with presolve reported status 4 on it
    c, A, b = DATA["cheb_c"], DATA["cheb_A"], DATA["cheb_b"]
    res = glp.solve_lp(c, A, b)
    ref = linprog(c, A_ub=A, b_ub=b, bounds=(None, None), method="highs-ipm")
    assert res.status == "optimal" and ref.status == 0
    assert abs(res.fun - ref.fun) < 1e-7
    assert np.max(A @ res.x - b) < 1e-7


def test_lp_retries_without_presolve_on_numerical_difficulties(monkeypatch):
    calls = []
    real_linprog = glp.linprog

    def flaky(*args, method, options, **kw):
        calls.append((method, options["presolve"]))
        if options["presolve"]:
            class R:  # what scipy returns for HiGHS "numerical difficulties"
                status, message, x, fun = 4, "numerical difficulties", None, None
            return R()
        return real_linprog(*args, method=method, options=options, **kw)

    monkeypatch.setattr(glp, "linprog", flaky)
    monkeypatch.setattr(glp, "_lp_cdd_certified", lambda *a: None)
    res = glp.solve_lp(np.array([1.0, 1.0]), np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-1.0, -2.0]))
    assert res.status == "optimal" and abs(res.fun - 3.0) < 1e-9
    assert calls[0] == ("highs", True) and calls[1][1] is False


def test_thin_six_dimensional_polytope_gets_all_its_vertices():
    # Chebyshev radius ~1e-3 in 6-D (algorithm 6 on the clutch table with the disturbance
    # parameter): Qhull's halfspace intersection reports a wide merge, and cddlib's float
    # double description either fails or (for some row orders) misses vertices. Check the
    # vertices by LPs in random directions: max over the polytope (HiGHS) = max over them.
    A, b = DATA["thin_A"], DATA["thin_b"]
    P = Polytope(A, b)
    V = P.vertices
    assert np.max(A @ V.T - b[:, None]) < 1e-6
    rng = np.random.default_rng(0)
    for d in rng.standard_normal((50, A.shape[1])):
        lp = linprog(-d, A_ub=A, b_ub=b, bounds=(None, None), method="highs")
        assert lp.status == 0
        assert abs(-lp.fun - np.max(V @ d)) < 1e-6 * max(1.0, abs(lp.fun))
    # the rows kept with the vertices describe the same set: Q (a subset of the rows, so
    # Q ⊇ P) has its vertices in P; rows dropped are at most weakly redundant (duplicates)
    Q = P.remove_redundancy()
    assert np.max(A @ Q.vertices.T - b[:, None]) < 1e-6
    assert abs(Q.volume() - P.volume()) < 1e-6 * P.volume()


def test_per_region_certificate_answer_is_the_union_test_off_the_region_facets(certified_msd):
    """evaluate() answers with the located region's own pieces (the statement algorithm 6
    proves); the plain union of all pieces, computed here from the certificate, agrees on
    random parameters, and on region facets the own-piece answer is never certified where
    the union says no (conservative there)."""
    from rtctl.control.explicit.check import boundary_points

    _, out = certified_msd
    table = out.table
    assert all("region" in s for s in table.certificate["sets"]) and table.per_region_certificate
    pieces = [(np.asarray(s["A"]), np.asarray(s["b"])) for s in table.certificate["sets"]]

    def union(th):
        return any(np.all(A @ th - b <= table.point_tol) for A, b in pieces)

    rng = np.random.default_rng(5)
    lo, hi = table.parameter_set.bounding_box()
    theta = lo + (hi - lo) * rng.random((2000, table.n_params))
    _, reg, cert_batch = table.evaluate_batch(theta)
    one = np.array([table.evaluate(th).inside_certified for th in theta])
    full = np.array([r >= 0 and union(th) for th, r in zip(theta, reg)])
    assert np.array_equal(one, cert_batch) and np.array_equal(one, full) and 0 < full.sum() < len(theta)
    assert all(table.in_certified(th) == union(th) for th in theta[:300])
    edge = boundary_points(table, 1000, 6)
    own = np.array([table.evaluate(th).inside_certified for th in edge])
    full = np.array([table.evaluate(th).region >= 0 and union(th) for th in edge])
    assert not np.any(own & ~full)
    assert np.array_equal(own, [table.certified_in_region(th, table.locate(th)) for th in edge])
    print(f"\nfacet points: own-piece answer certified {own.sum()}, union {full.sum()} of {len(edge)}")
