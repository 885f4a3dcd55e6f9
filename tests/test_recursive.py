"""Algorithm 6 (recursive feasibility) against second computations.

* synthetic PWA closed loops whose maximal positively invariant set is known in closed form
  (exact equality of sets), and one whose set recursion never terminates (iteration cap);
* the explicit EPSAC of the wet-clutch fill model (5.33) at a fixed set-point, where the
  invariant subset is strictly smaller than X_F: sampled states of O stay in O for 500 steps
  when the *table* (not the closed-loop pieces) drives the nominal model, and states the
  algorithm removed leave X_F within the number of iterations at which they were removed.
"""

import numpy as np
import pytest

from rtctl.certify.recursive import (
    AffineMap,
    ClosedLoopPiece,
    InvariantOptions,
    closed_loop_dynamics,
    invariant_subset,
    simulate_closed_loop,
)
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import PolytopeUnion

BOX = Polytope.box([-1.0, -1.0], [1.0, 1.0])


def _half(x1_le: bool, c: float) -> Polytope:
    a = np.array([[1.0, 0.0]]) if x1_le else np.array([[-1.0, 0.0]])
    return BOX & Polytope(a, [c if x1_le else -c])


def test_known_invariant_set_and_counterexamples():
    # x1 <= 0.8: contraction x -> 0.5 x;  x1 >= 0.8: pushed out of X by (0.5, 0).
    # Closed form: O_inf = X ∩ {x1 <= 0.8}; every removed state leaves X in one step.
    pieces = [
        ClosedLoopPiece(_half(True, 0.8), (AffineMap(0.5 * np.eye(2), np.zeros(2)),)),
        ClosedLoopPiece(_half(False, 0.8), (AffineMap(np.eye(2), [0.5, 0.0]),)),
    ]
    res = invariant_subset(pieces)
    assert res.converged and res.verified and res.certified
    assert res.union.equals(PolytopeUnion([_half(True, 0.8)]))
    # second computation: simulate sampled states of O and of the removed part
    rng = np.random.default_rng(0)
    inside = _half(True, 0.8).sample(500, rng)
    _, steps = simulate_closed_loop(res.regions, inside, 200)
    assert np.all(steps == 201)
    removed = np.vstack([P.sample(50, rng) for P, _ in res.removed])
    _, steps = simulate_closed_loop(pieces, removed, 5)
    assert np.all(steps == 1)


def test_two_region_loop_with_region_splits():
    # left half: rotation-contraction; right half: shift left by 0.3 while x2 grows by 1.3
    # (states with large |x2| leave X before they get back to the left half). O is not known
    # in closed form: it is checked by simulation from sampled states.
    R = 0.6 * np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    pieces = [
        ClosedLoopPiece(_half(True, 0.0), (AffineMap(R, np.zeros(2)),)),
        ClosedLoopPiece(_half(False, 0.0), (AffineMap(np.diag([1.0, 1.3]), [-0.3, 0.0]),)),
    ]
    res = invariant_subset(pieces)
    assert res.certified
    vol = res.volume()
    assert 0.0 < vol < BOX.volume()
    rng = np.random.default_rng(1)
    X = BOX.sample(20000, rng)
    inO = res.union.contains(X)
    # every sampled state of O stays in the partition of O for 300 steps
    _, steps = simulate_closed_loop(res.regions, X[inO], 300)
    assert np.all(steps == 301)
    # every removed state leaves X within the iteration at which it was removed
    for P, it in res.removed:
        pts = P.sample(20, rng)
        _, steps = simulate_closed_loop(pieces, pts, it + 1)
        assert np.all(steps <= it), (it, steps)
    # and sampled states outside O (but in X) all leave: O is the maximal invariant set here
    _, steps = simulate_closed_loop(pieces, X[~inO], 100)
    assert np.all(steps <= res.iterations)


def test_iteration_cap_reports_not_converged():
    # x1 >= 0: x1 -> 1.2 x1 - 0.1 (unstable fixed point 0.5); the removed sets shrink
    # geometrically towards x1 = 0.5 and never become empty: no finite convergence
    pieces = [
        ClosedLoopPiece(_half(True, 0.0), (AffineMap(0.5 * np.eye(2), np.zeros(2)),)),
        ClosedLoopPiece(_half(False, 0.0), (AffineMap(np.diag([1.2, 0.5]), [-0.1, 0.0]),)),
    ]
    res = invariant_subset(pieces, InvariantOptions(max_iter=8))
    assert not res.converged and not res.certified
    assert "not converged" in res.message
    # what was removed so far lies in x1 > 0.5 (the closed-form complement of O_inf)
    for P, _ in res.removed:
        lo, _ = P.bounding_box()
        assert lo[0] >= 0.5 - 1e-9


def test_multi_map_pieces_are_guarded_against_every_map():
    # one region, two candidate maps: one contracts, one pushes x1 up; only the part where
    # both successors stay in X can be kept (here x1 <= 0.5)
    P = BOX
    maps = (AffineMap(0.5 * np.eye(2), np.zeros(2)), AffineMap(np.eye(2), [0.5, 0.0]))
    res = invariant_subset([ClosedLoopPiece(P, maps)], InvariantOptions(max_iter=50))
    # x1 -> x1 + 0.5 must stay <= 1 and, iterated, the set {x1 <= 0.5} maps into itself
    # under the contraction but not under the shift: the invariant set is empty
    assert res.converged and res.regions == []


def test_bad_input():
    with pytest.raises(ModelError):
        invariant_subset([])
    with pytest.raises(ModelError):
        ClosedLoopPiece(BOX, ())
    with pytest.raises(ModelError):
        ClosedLoopPiece(BOX, (AffineMap(np.eye(3), np.zeros(3)),))
    unbounded = Polytope(np.array([[1.0, 0.0]]), [0.0])
    with pytest.raises(ModelError):
        invariant_subset([ClosedLoopPiece(unbounded, (AffineMap(np.eye(2), np.zeros(2)),))])
    with pytest.raises(ModelError):
        InvariantOptions(max_iter=0)


# ---------------------------------------------------------------------------------------
# an explicit EPSAC: the wet-clutch fill controller at w = 5 bar
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clutch():
    from rtctl.control.models.realisation import realise
    from rtctl.control.models.iomodel import IOModel
    from rtctl.apps.clutch.reproduce_fill_certify import MODEL, certify_at

    model = IOModel(**MODEL)
    table, inv, _, _ = certify_at(model, 5.0, lambda m: None)
    return model, realise(model, disturbance=False), table, inv


def test_closed_loop_pieces_match_the_table_law(clutch):
    _, real, table, _ = clutch
    laws = [(table.region(r), table.F[r], table.G[r]) for r in range(table.n_regions)]
    pieces = closed_loop_dynamics(real.A, real.B, laws, n_u=1)
    rng = np.random.default_rng(2)
    X = table.feasible_set.sample(300, rng)
    for x in X:
        r = table.evaluate(x)
        expect = real.A @ x + real.B[:, 0] * float(np.ravel(r.u)[0])
        pc = pieces[r.region]
        assert pc.label == r.region
        np.testing.assert_allclose(pc.maps[0](x), expect, atol=1e-12)


def _table_step(table, real, X):
    U, reg, _ = table.evaluate_batch(X)
    nxt = X @ real.A.T + U[:, :1] @ real.B.T
    return nxt, reg


def test_states_of_O_stay_in_O_under_the_table(clutch):
    _, real, table, inv = clutch
    assert inv.certified and inv.volume() < 0.99 * table.feasible_set.volume()
    rng = np.random.default_rng(3)
    regs = [pc.region for pc in inv.regions]
    vols = np.array([P.volume() for P in regs])
    pick = rng.choice(len(regs), size=400, p=vols / vols.sum())
    X = np.vstack([regs[i].sample(1, rng) for i in pick])
    O = inv.union
    for _ in range(500):
        X, reg = _table_step(table, real, X)
        assert np.all(reg >= 0)
        assert np.all(O.contains(X, 1e-7))


def test_removed_states_leave_the_feasible_set(clutch):
    _, real, table, inv = clutch
    assert inv.removed
    rng = np.random.default_rng(4)
    XF = table.feasible_set
    left = 0
    for P, it in inv.removed:
        if P.chebyshev_ball()[1] < 1e-6:
            continue
        X = P.sample(5, rng)
        alive = np.ones(len(X), dtype=bool)
        for _ in range(it):
            X, reg = _table_step(table, real, X)
            alive &= (reg >= 0) & XF.contains(X, 1e-9)
        # removed at iteration `it`: the trajectory exits X_F within `it` steps
        assert not alive.any(), (it, X[alive])
        left += len(X)
    assert left > 0
