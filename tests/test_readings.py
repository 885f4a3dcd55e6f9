"""The two readings of the set formulas, side by side (issue 12), and the sliver report.

* exact: the tunnel set holds the stored input u(t-1), so X_F(X, Nu, N2) is the feasible set
  of the Nu-move MPC;
* thesis: fig. 3.1's K_Nu(X, L_{N2-Nu}(X)) with lemma 3.2.1's free held input.

Second computations: held-input simulation of sampled states (an LP over the moves for LTI
systems, mode sequences and LPs for PWA systems, a brute-force input grid as a third),
the identity thesis(Nu, N2) = exact(Nu + 1, N2), and the lifted recursion of lemma 3.2.1
against the route through the exact sets.
"""

from __future__ import annotations

import numpy as np
import pytest

from plants.car_pwa import thesis_pwa_system
from rtctl.certify.algorithm10 import certify_io_model, io_constrained_system
from rtctl.certify.feasibility import Reading
from rtctl.certify.held_input import free_moves, lti_feasible, pwa_feasible, pwa_feasible_grid
from rtctl.certify.pwa import PWAFeasibilitySets
from rtctl.certify.sets import FeasibilitySets
from rtctl.certify.violation import SLIVER_RELATIVE_VOLUME, assess_violation
from rtctl.control.models.iomodel import IOModel
from rtctl.errors import ModelError
from rtctl.geometry import Polytope
from rtctl.reproduce.flight_certify import pitch_model

MSD = IOModel(A=[1.0, -1.902, 0.9264], B=[0.0, 0.0545], delay=1, Ts_s=0.01)


@pytest.fixture(scope="module")
def msd():
    sys, _ = io_constrained_system(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2))
    return sys, FeasibilitySets(sys), FeasibilitySets(sys, reading=Reading.THESIS, max_iter=200)


@pytest.fixture(scope="module")
def car():
    sys = thesis_pwa_system()
    fe = PWAFeasibilitySets(sys)
    return sys, fe, PWAFeasibilitySets(sys, reading="thesis", exact=fe)


def _boundary_distance(P: Polytope, X: np.ndarray) -> np.ndarray:
    return np.max(X @ P.A.T - P.b, axis=1)


@pytest.mark.parametrize("Nu,N2", [(1, 8), (2, 8), (1, 32)])
def test_thesis_reading_is_the_exact_set_with_one_more_move(msd, Nu, N2):
    _, Fe, Ft = msd
    assert Ft.feasibility(Nu, N2).equals(Fe.feasibility(Nu + 1, N2), 1e-6)
    # the readings differ once the tunnel part matters (at N2 = 8 both sets are C_inf)
    assert Ft.feasibility(Nu, N2).equals(Fe.feasibility(Nu, N2), 1e-6) == (N2 == 8)


def test_both_readings_agree_with_held_input_simulation(msd):
    sys, Fe, Ft = msd
    rng = np.random.default_rng(11)
    lo, hi = sys.X.bounding_box()
    X = rng.uniform(lo, hi, size=(300, sys.n))
    for F, reading in ((Fe, "exact"), (Ft, "thesis")):
        XF = F.feasibility(1, 8)
        q = free_moves(1, 8, reading)
        got = XF.contains(X, 1e-9)
        want = np.array([lti_feasible(sys.A, sys.B, sys.X, sys.U, x, q, 8, S=sys.u_memory) for x in X])
        bad = got != want
        assert np.all(np.abs(_boundary_distance(XF, X[bad])) < 1e-6), reading
        assert got.sum() > 30 and (~got).sum() > 30
    # the two readings differ on sampled states: the thesis set has the extra free move
    diff = Ft.feasibility(1, 8).contains(X, 1e-9) & ~Fe.feasibility(1, 8).contains(X, 1e-9)
    assert diff.sum() == 0  # X_F(1,8) is C_inf in both readings (the sets saturate) ...
    ext = Ft.feasibility(1, 32).contains(X, 1e-9) & ~Fe.feasibility(1, 32).contains(X, 1e-9)
    assert ext.sum() > 0  # ... but not at N2 = 32, where the tunnel part matters
    for x in X[ext][:10]:
        assert lti_feasible(sys.A, sys.B, sys.X, sys.U, x, 2, 32, S=sys.u_memory)
        assert not lti_feasible(sys.A, sys.B, sys.X, sys.U, x, 1, 32, S=sys.u_memory)


def test_thesis_tunnel_sets_by_the_lifted_recursion_and_by_one_move(msd):
    sys, Fe, Ft = msd
    via = FeasibilitySets(sys, reading="thesis", thesis_route="one_move", exact=Fe)
    for i in range(6):
        assert Ft.tunnel(i).equals(via.tunnel(i), 1e-6), i
    with pytest.raises(ModelError, match="lifted"):
        via.tunnel_sequence()


def test_thesis_reading_indices_and_certificates(msd):
    """The thesis reading's index is that of the lifted recursion; both readings certify the
    MSD at (1, 8), nominal and robust (section 3.5.1 says the tests are fulfilled)."""
    _, Fe, Ft = msd
    assert Ft.tunnel_sequence(200).index == 31 and Fe.tunnel_sequence(200).index == 30
    for gamma in (0.0, 0.2):
        for reading in Reading:
            res = certify_io_model(MSD, u_bounds=(-1, 1), y_bounds=(-2, 2), Nu=1, N2=8, gamma=gamma,
                                   compute_indices=False, reading=reading)
            assert res.certificate.certified and res.certificate.reading == reading.value
            assert res.certificate.violation is None and not res.certificate.fails_only_on_sliver


def test_pwa_thesis_reading_lifted_recursion_and_simulation(car):
    """Lemma 3.2.1 on the PWA system [x; u] (lifted) gives the same tunnel sets as the route
    through the exact sets, and X_F(1, 4) of both readings agrees with the simulation."""
    sys, fe, ft = car
    lifted = PWAFeasibilitySets(sys, reading="thesis", thesis_route="lifted")
    for i in range(4):
        assert lifted.tunnel(i).equals(ft.tunnel(i)), i
    rng = np.random.default_rng(2)
    lo, hi = sys.X.bounding_box()
    X = rng.uniform(lo, hi, size=(30, sys.n))
    for F, reading in ((fe, "exact"), (ft, "thesis")):
        XF = F.feasibility(1, 4)
        got = XF.contains(X, 1e-9)
        want = np.array([pwa_feasible(sys, x, free_moves(1, 4, reading), 4) for x in X])
        bad = got != want
        dist = np.array([min(float(np.max(P.A @ x - P.b)) for P in XF) for x in X[bad]])
        assert np.all(np.abs(dist) < 1e-6), reading
        assert got.sum() > 3 and (~got).sum() > 3
    assert ft.feasibility(1, 4).equals(fe.feasibility(2, 4))


def test_pwa_simulation_methods_agree(car):
    """Mode sequences + LPs against brute force on an input grid (one and two free moves)."""
    sys, _, _ = car
    rng = np.random.default_rng(5)
    lo, hi = sys.X.bounding_box()
    X = rng.uniform(lo, hi, size=(12, sys.n))
    for q, N, grid in ((1, 6, 4001), (2, 4, 121)):
        exact = np.array([pwa_feasible(sys, x, q, N) for x in X])
        brute = np.array([pwa_feasible_grid(sys, x, q, N, n_grid=grid) for x in X])
        assert np.all(brute <= exact)  # a grid can only miss feasible inputs
        relaxed = np.array([pwa_feasible_grid(sys, x, q, N, n_grid=grid, tol=0.05) for x in X])
        assert np.all(exact <= relaxed)  # ... and finds them once the constraints give a little
        assert exact.sum() > 2 and (~exact).sum() > 2


def test_failed_test_reports_its_violating_set_both_ways():
    """The flight test fails (both readings): the violating set's volume equals
    vol(lhs) − vol(lhs ∩ X_F), and its surviving counterexample is confirmed by simulation."""
    for reading in Reading:
        res = certify_io_model(pitch_model(), u_bounds=(-5, 5), y_bounds=(-0.1867, 0.1867), Nu=2, N2=12,
                               compute_indices=False, reading=reading)
        c, sys = res.certificate, res.system
        assert not c.certified and c.violation is not None and not c.fails_only_on_sliver
        v = c.violation
        inside = (c.lhs & c.feasibility_set).volume()
        assert v.volume == pytest.approx(c.lhs.volume() - inside, rel=1e-6, abs=1e-12)
        assert v.counterexample_survives and v.surviving_point is not None
        x = v.surviving_point
        q, qt = free_moves(2, 12, reading), free_moves(1, 11, reading)
        assert lti_feasible(sys.A, sys.B, sys.X, sys.U, x, qt, 11, S=sys.u_memory, tol=1e-6)
        assert not lti_feasible(sys.A, sys.B, sys.X, sys.U, x, q, 12, S=sys.u_memory, tol=1e-6)
        s = c.summary()
        assert s["reading"] == reading.value and s["fails_only_on_sliver"] is False
        assert s["violation"]["tolerances"]["relative_volume"] == SLIVER_RELATIVE_VOLUME


def test_sliver_flag_needs_small_size_and_no_simulated_counterexample():
    XF = Polytope.box([0, 0], [1, 1])
    thin = Polytope.box([1.0, 0.0], [1.0 + 5e-4, 1e-3])  # volume 5e-7, radius 2.5e-4
    wide = Polytope.box([1.0, 0.0], [1.2, 1.0])
    r_XF = XF.chebyshev_ball()[1]
    never = lambda x, ctx, tol: False  # noqa: E731
    always = lambda x, ctx, tol: True  # noqa: E731
    a = assess_violation([(thin, None)], XF.volume(), r_XF, never)
    assert a.negligible_size and a.surviving_counterexamples == 0 and a.fails_only_on_sliver
    b = assess_violation([(thin, None)], XF.volume(), r_XF, always)
    assert b.negligible_size and b.counterexample_survives and not b.fails_only_on_sliver
    c = assess_violation([(wide, None)], XF.volume(), r_XF, never)
    assert not c.negligible_size and not c.fails_only_on_sliver
    d = assess_violation([(thin, None)], XF.volume(), r_XF, None)  # no simulation check: no flag
    assert d.surviving_counterexamples is None and not d.fails_only_on_sliver
    assert a.volume == pytest.approx(thin.volume()) and a.max_chebyshev_radius == pytest.approx(thin.chebyshev_ball()[1])
