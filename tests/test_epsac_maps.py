"""EPSAC's precomputed step map = the filtering computation (issue 11, acceptance 3).

The free response as a linear map of the stored past is checked against ``lfilter`` from the
same memory, the affine QP data against ``build_qp``, and a whole EPSAC step (map + prepared
solver) against ``FilteringEPSAC`` (lfilter + build_qp + one-off solve) over random runs.
"""

import numpy as np
import pytest

from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Horizons, build_qp, g_matrix, reference_trajectory
from rtctl.control.linear.epsac_maps import qp_vector_map, reference_map
from rtctl.control.linear.epsac_reference import FilteringEPSAC, filtered_base_response
from rtctl.control.models.iomodel import IOModel

MODELS = [
    IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, D=[1, -1], Ts_s=0.01),  # default MSD controller
    IOModel(A=[1, -1.4, 0.6], B=[0, 0.3, 0.2], C=[1, 0.5], D=[1, -0.8], delay=2),
    IOModel(A=[1, -2.736, 2.515, -0.7764], B=[0, 0.234], delay=1, D=[1, -1], Ts_s=0.001),  # clutch fill (5.33)
    IOModel(A=[1, -0.5], B=[0, 1.0, -0.4], C=[1, 0.2, 0.1], delay=0),
    IOModel(A=[1, -0.9], B=[0, 0.5], delay=3),  # no noise model
]


@pytest.mark.parametrize("mi", range(len(MODELS)))
def test_free_response_map_equals_lfilter(mi):
    model = MODELS[mi]
    rng = np.random.default_rng(mi)
    ctrl = EPSAC(model, EPSACConfig(horizons=Horizons(1, 15, 2), solver="unconstrained"))
    for _ in range(40):  # random (not model-consistent) histories and inputs
        ctrl.mem.z[:] = rng.normal(scale=3.0, size=ctrl.mem.z.size)
        y = rng.normal()
        yhat, n, e = ctrl.disturbance_update(y)
        u_base = rng.normal(size=15)
        got = ctrl.base_response(yhat, n, e, u_base)
        ref = filtered_base_response(model, ctrl.mem, 15, n, e, u_base)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11 * (1 + np.abs(ref).max()))


@pytest.mark.parametrize("penalty,lam", [("none", 0.0), ("u", 0.2), ("delta_u", 0.1), ("increment", 0.05)])
@pytest.mark.parametrize("Nu", [1, 3])
def test_qp_vector_map_equals_build_qp(penalty, lam, Nu):
    rng = np.random.default_rng(Nu + 7 * len(penalty))
    cons = Constraints(u_min=-1, u_max=1.5, du_min=-0.3, du_max=0.2, y_min=-2, y_max=2)
    cfg = EPSACConfig(horizons=Horizons(2, 9, Nu), penalty=penalty, lam=lam, constraints=cons)
    G = g_matrix(MODELS[1], cfg.horizons)
    qv = qp_vector_map(G, cfg)
    for _ in range(20):
        yb, r = rng.normal(size=8), rng.normal(size=8)
        ub, up = rng.normal(size=Nu), rng.normal()
        ref = build_qp(G, yb, r, ub, up, cfg)
        f = qv.F_yb @ yb + qv.F_r @ r + qv.F_ub @ ub + qv.f_up * up
        N = qv.N_yb @ yb + qv.N_ub @ ub + qv.n_up * up + qv.n_0
        np.testing.assert_allclose(qv.H, ref.H, atol=1e-12)
        np.testing.assert_allclose(qv.M, ref.M, atol=0)
        np.testing.assert_allclose(f, ref.f, atol=1e-12)
        np.testing.assert_allclose(N, ref.N, atol=1e-12)
        assert qv.n_output_rows == ref.n_output_rows


def test_reference_map_equals_recursion():
    rng = np.random.default_rng(1)
    hz = Horizons(3, 11, 2)
    r_y, R_w = reference_map(hz.N1, hz.N2, 0.7)
    for _ in range(10):
        y, w = rng.normal(), rng.normal(size=hz.N2)
        np.testing.assert_allclose(r_y * y + R_w @ w, reference_trajectory(y, w, hz, 0.7), atol=1e-13)


@pytest.mark.parametrize("solver", ["daqp", "osqp", "active_set"])
@pytest.mark.parametrize("mi", [0, 2])
def test_step_map_equals_filtering_epsac(solver, mi):
    """Whole steps on random measurements (constraints active), scalar and preview set-points,
    default and given u_base: the map-based step and the filtering step agree."""
    model = MODELS[mi]
    rng = np.random.default_rng(10 + mi)
    cons = Constraints(u_min=0.0, u_max=0.8, y_min=0.0, y_max=14.0) if mi == 2 else Constraints(u_min=-1, u_max=1, y_min=-2, y_max=2)
    cfg = EPSACConfig(horizons=Horizons(1, 10, 2), penalty="increment", lam=0.01, ref_alpha=0.3, constraints=cons, solver=solver)
    a, b = EPSAC(model, cfg), FilteringEPSAC(model, cfg)
    hi = cons.y_max
    active = 0
    for k in range(150):
        y = rng.uniform(cons.y_min - 0.1 * hi, 1.1 * hi)
        w = rng.uniform(cons.y_min, hi, size=10) if k % 3 == 0 else float(rng.uniform(cons.y_min, hi))
        u_base = rng.uniform(cons.u_min, cons.u_max, size=10) if k % 5 == 0 else None
        sa, sb = a.step(y, w, u_base), b.step(y, w, u_base)
        assert (sa.relaxed, sa.held, sa.status) == (sb.relaxed, sb.held, sb.status)
        assert abs(sa.u - sb.u) <= 1e-7, (k, sa.u, sb.u)  # solver tolerance (OSQP) dominates
        np.testing.assert_allclose(sa.y_base, sb.y_base, atol=1e-9 * (1 + np.abs(sb.y_base).max()))
        np.testing.assert_allclose(sa.r, sb.r, atol=1e-12)
        assert abs(sa.yhat - sb.yhat) <= 1e-9 and abs(sa.n - sb.n) <= 1e-9
        U = sa.u_base + sa.dU
        active += bool(sa.relaxed or np.any(np.isclose(U, cons.u_min, atol=1e-7))
                       or np.any(np.isclose(U, cons.u_max, atol=1e-7))
                       or np.any(np.isclose(sa.y_pred, cons.y_min, atol=1e-7)) or np.any(np.isclose(sa.y_pred, cons.y_max, atol=1e-7)))
        b.mem.z[:] = a.mem.z  # continue both from the same memory (no drift from solver tolerance)
    assert active > 30  # the constraints mattered in a good share of the steps
