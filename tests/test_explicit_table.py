"""Acceptance 1 and 6 for explicit tables: table = online OSQP, outside X_F = infeasible for
both, the two point-location methods agree, the file's hash is checked on load."""

import json

import numpy as np
import pytest
from scipy.optimize import linprog

from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons
from rtctl.control.explicit.build import build_table, table_from_solution
from rtctl.control.explicit.table import ExplicitTable, TableFileError, TableHashMismatch
from rtctl.control.models.iomodel import IOModel
from rtctl.control.explicit.mpqp import MPQPOptions, RegionBudgetExceeded
from rtctl.control.qp import OSQPBackend, QPStatus
from rtctl.control.models.realisation import realise, state_bounds
from rtctl.control.linear.ssmpc import StateConstraints, condense
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope

MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, Ts_s=0.01, u_unit="N", y_unit="mm")
REAL = realise(MSD, disturbance=False)  # x = [y(t), y(t-1), u(t-1)] (3.26)
LO, HI = state_bounds(REAL, y=(-2, 2), u=(-1, 1))
W_RANGE = (-1.5, 1.5)
N_POINTS = 10_000


def _case(Nu: int, setpoint: bool):
    cfg = EPSACConfig(horizons=Horizons(1, 8, Nu), penalty="u", lam=0.1, constraints=Constraints(u_min=-1, u_max=1))
    sc = StateConstraints.box(LO, HI, k_min=0)
    if setpoint:
        Th = Polytope.box(np.r_[LO, W_RANGE[0]], np.r_[HI, W_RANGE[1]])
    else:
        Th = Polytope.box(LO, HI)
    sp = None if setpoint else 0.0
    table = build_table(MSD, cfg, Th, setpoint=sp, state_constraints=sc)
    cqp = condense(REAL, cfg, setpoint=sp, state_constraints=sc)
    return table, cqp


CASES = [(1, False), (2, False), (3, False), (1, True), (2, True), (3, True)]


@pytest.fixture(scope="module")
def tables():
    return {c: _case(*c) for c in CASES}


def _margin(cqp, theta) -> float:
    """LP: largest s with ΞU + s ≤ f + Πθ for some U (> 0: strictly feasible, < 0: infeasible)."""
    m, nu = cqp.Xi.shape
    res = linprog(
        np.r_[np.zeros(nu), -1.0], A_ub=np.hstack([cqp.Xi, np.ones((m, 1))]), b_ub=cqp.f + cqp.Pi @ theta,
        bounds=[(None, None)] * nu + [(None, 1.0)], method="highs",
    )
    return -res.fun


@pytest.mark.parametrize("case", CASES, ids=[f"Nu{n}-{'setpoint' if s else 'regulation'}" for n, s in CASES])
def test_table_equals_osqp_inside_feasible_set(tables, case):
    table, cqp = tables[case]
    rng = np.random.default_rng(sum(case) + 10 * case[0])
    n_points = N_POINTS if case in ((1, False), (2, False), (3, False), (2, True)) else 3000
    pts = table.feasible_set.sample(n_points, rng)
    u, reg, _ = table.evaluate_batch(pts)
    assert np.all(reg >= 0), "points of X_F reported outside the table"
    osqp = OSQPBackend()
    worst = 0.0
    for th, ut in zip(pts, u):
        res = cqp.solve(th, osqp)
        assert res.status is QPStatus.OPTIMAL, f"OSQP failed at θ={th}: {res.status}"
        worst = max(worst, abs(res.x[0] - ut[0]))
    assert worst <= 1e-6, f"max |table - OSQP| = {worst:.3g} over {n_points} points"
    # the single-point path and the batch path agree
    for th, ut in zip(pts[:200], u[:200]):
        assert abs(table.evaluate(th).u[0] - ut[0]) <= 1e-12


@pytest.mark.parametrize("case", [(2, False), (2, True)], ids=["Nu2-regulation", "Nu2-setpoint"])
def test_outside_feasible_set_infeasible_for_both(tables, case):
    table, cqp = tables[case]
    rng = np.random.default_rng(5)
    n_state = 3
    lo, hi = 1.3 * LO, 1.3 * HI
    osqp = OSQPBackend()
    n_out = n_in = 0
    for _ in range(800):
        x = rng.uniform(lo, hi)
        th = np.r_[x, rng.uniform(*W_RANGE)] if case[1] else x
        marg = _margin(cqp, th)
        if abs(marg) < 1e-6:
            continue
        res = cqp.solve(th, osqp)
        r = table.evaluate(th)
        r_tree = table.evaluate(th, method="tree")
        if marg < 0:
            n_out += 1
            assert res.status is QPStatus.INFEASIBLE, f"OSQP says {res.status} at infeasible θ={th}"
            assert r.region == -1 and r_tree.region == -1 and np.all(np.isnan(r.u)) and not r.inside_certified
        else:
            n_in += 1
            assert res.ok and r.region >= 0 and r_tree.region >= 0
            assert abs(res.x[0] - r.u[0]) <= 1e-6
    assert n_out > 100 and n_in > 30
    assert n_state == cqp.layout.n_states


@pytest.mark.parametrize("case", [(3, False), (3, True)], ids=["Nu3-regulation", "Nu3-setpoint"])
def test_tree_and_vector_point_location_agree(tables, case):
    table, _ = tables[case]
    rng = np.random.default_rng(11)
    lo, hi = table.parameter_set.bounding_box()
    c = 0.5 * (lo + hi)
    pts = c + 1.2 * (rng.uniform(lo, hi, size=(N_POINTS, len(lo))) - c)
    u_v, r_v, _ = table.evaluate_batch(pts, "vector")
    u_t, r_t, _ = table.evaluate_batch(pts, "tree")
    assert np.array_equal(r_v >= 0, r_t >= 0)
    inside = r_v >= 0
    assert 0.1 * N_POINTS < inside.sum() < 0.95 * N_POINTS
    assert np.max(np.abs(u_v[inside] - u_t[inside])) <= 1e-9
    # the located region really contains the point (independent membership test)
    for th, r in zip(pts[inside][:300], r_t[inside][:300]):
        assert table.region(r).contains(th, tol=1e-8)
    # and outside points are outside X_F
    assert not np.any(table.feasible_set.contains(pts[~inside], tol=-1e-9))


def test_save_load_roundtrip_and_hash(tables, tmp_path):
    table, cqp = tables[(2, True)]
    path = tmp_path / "msd.table"
    table.save(path)
    loaded = ExplicitTable.load(path)
    assert loaded.content_sha256 == table.content_sha256
    meta = loaded.metadata
    assert meta["horizons"] == {"N1": 1, "N2": 8, "Nu": 2}
    assert meta["model"]["A"] == [1.0, -1.902, 0.9264] and meta["realisation"]["kind"].startswith("nominal")
    assert meta["parameters"] == ["y(t)", "y(t-1)", "u(t-1)", "w"]
    assert meta["certificate"]["kind"] == "none" and meta["certificate"]["certified"] is False
    assert meta["n_regions"] == table.n_regions == meta["mpqp"]["n_regions"]
    rng = np.random.default_rng(1)
    pts = table.feasible_set.sample(500, rng)
    np.testing.assert_array_equal(loaded.evaluate_batch(pts)[0], table.evaluate_batch(pts)[0])
    # θ from the runtime's state and set-point
    th = loaded.theta([0.1, 0.05, -0.2], w=0.5)
    np.testing.assert_array_equal(th, [0.1, 0.05, -0.2, 0.5])
    # the online QP rebuilt from the provenance alone is the one the table was compiled from
    q2 = loaded.condensed_qp()
    for k in ("Phi", "Omega", "omega", "Xi", "f", "Pi"):
        np.testing.assert_array_equal(getattr(q2, k), getattr(cqp, k))

    # tampering with an array is detected, naming the file
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["G"][0, 0] += 1e-3
    bad = tmp_path / "tampered.table"
    with open(bad, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(TableHashMismatch, match="tampered.table"):
        ExplicitTable.load(bad)
    # tampering with the metadata is detected too
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k].copy() for k in z.files}
    m = json.loads(arrays["__metadata__"].tobytes().decode())
    m["lam"] = 0.2
    arrays["__metadata__"] = np.frombuffer(json.dumps(m).encode(), dtype=np.uint8)
    bad2 = tmp_path / "meta.table"
    with open(bad2, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(TableHashMismatch, match="meta.table"):
        ExplicitTable.load(bad2)
    assert issubclass(TableHashMismatch, ValueError)
    # not a table at all
    junk = tmp_path / "junk.table"
    junk.write_bytes(b"definitely not an npz")
    with pytest.raises(TableFileError, match="junk.table"):
        ExplicitTable.load(junk)
    with pytest.raises(FileNotFoundError):
        ExplicitTable.load(tmp_path / "missing.table")


def test_certificate_field_and_inside_certified(tables, tmp_path):
    table, _ = tables[(1, False)]
    assert not table.evaluate(np.zeros(3)).inside_certified  # nothing certified yet
    cert_set = Polytope.box([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])
    cert = table.with_certificate("recursive", True, "positively invariant subset found", [cert_set], {"regions": 1})
    assert cert.content_sha256 != table.content_sha256
    path = tmp_path / "cert.table"
    cert.save(path)
    loaded = ExplicitTable.load(path)
    assert loaded.certificate["kind"] == "recursive" and loaded.certificate["certified"]
    rng = np.random.default_rng(2)
    pts = loaded.feasible_set.sample(2000, rng)
    _, reg, inside = loaded.evaluate_batch(pts)
    expect = cert_set.contains(pts, tol=0.0)
    margin = np.min(np.abs(np.abs(pts) - 0.5), axis=1) > 1e-6
    assert np.array_equal(inside[margin], expect[margin])
    assert expect.sum() > 10
    for th in pts[:100]:
        assert loaded.evaluate(th).inside_certified == bool(cert_set.contains(th, tol=1e-8))
    with pytest.raises(ModelError, match="certificate kind"):
        table.with_certificate("trust me", True, "")


def test_bad_queries_and_budget(tables):
    table, _ = tables[(1, False)]
    r = table.evaluate([np.nan, 0.0, 0.0])
    assert r.region == -1 and np.isnan(r.u[0]) and not r.inside_certified
    with pytest.raises(ModelError, match="θ has 2 entries"):
        table.evaluate([0.0, 0.0])
    with pytest.raises(ModelError, match="method"):
        table.evaluate(np.zeros(3), method="magic")
    cfg = EPSACConfig(horizons=Horizons(1, 8, 3), penalty="u", lam=0.1, constraints=Constraints(u_min=-1, u_max=1))
    with pytest.raises(RegionBudgetExceeded):
        build_table(MSD, cfg, Polytope.box(LO, HI), state_constraints=StateConstraints.box(LO, HI),
                    options=MPQPOptions(max_regions=3))


def test_tree_agrees_on_a_table_with_hundreds_of_regions():
    """A random mp-QP with ~200 regions: the BSP tree must find the same regions as the
    exhaustive vectorised search, inside and outside X_F."""
    from rtctl.control.explicit.mpqp import MPQPProblem, solve_mpqp

    rng = np.random.default_rng(3)
    nu, p, m = 4, 3, 16
    L = rng.normal(size=(nu, nu))
    prob = MPQPProblem(
        L @ L.T + 0.5 * np.eye(nu), rng.normal(size=(nu, p)), 0.3 * rng.normal(size=nu),
        rng.normal(size=(m, nu)), rng.uniform(0.5, 2, m), 0.8 * rng.normal(size=(m, p)),
        Polytope.box(-np.ones(p), np.ones(p)),
    )
    sol = solve_mpqp(prob)
    assert sol.n_regions > 100
    table = table_from_solution(sol, {"note": "random mp-QP"}, n_inputs=nu)
    pts = rng.uniform(-1.1, 1.1, size=(5000, p))
    u_v, r_v, _ = table.evaluate_batch(pts, "vector")
    u_t, r_t, _ = table.evaluate_batch(pts, "tree")
    assert np.array_equal(r_v >= 0, r_t >= 0)
    inside = r_v >= 0
    assert inside.sum() > 1000
    assert np.max(np.abs(u_v[inside] - u_t[inside])) <= 1e-9
    n_nodes = len(table.arrays["tree_b"])
    assert n_nodes < 20 * sol.n_regions  # the tree stays compact
