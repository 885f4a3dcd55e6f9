"""Theorem 2.4.2: the condensed state-space QP (2.37) has exactly the EPSAC solution.

EPSAC (rtctl.control.linear.epsac) optimises δU = U − U_base over impulse/step responses and a
filtered disturbance prediction; ssmpc optimises U over the non-minimal realisation. On
random histories with C/D ≠ 1 both must give the same U (to 1e-9), the same QP data after the
change of variable, and the same predictions.
"""

import zlib

import numpy as np
import pytest

from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Horizons, build_qp, reference_trajectory
from rtctl.control.models.iomodel import IOModel
from rtctl.control.qp import ActiveSetQP, QPStatus, solve_unconstrained
from rtctl.control.models.realisation import realise, state_bounds
from rtctl.control.linear.ssmpc import StateConstraints, condense, prediction_matrices
from rtctl.errors import ModelError

MODELS = {
    "C/D general": IOModel(A=[1, -1.5, 0.7], B=[0, 0.5, 0.3], C=[1, 0.4, -0.2], D=[1, -0.8], delay=1),
    "integrating 1/(1-q^-1)": IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], D=[1, -1], delay=1),
    "C/D, long C": IOModel(A=[1, -0.9], B=[0, 0.2, 0.1, 0.05], C=[1, 0.5, 0.3, 0.1], D=[1, -1.2, 0.36], delay=2),
}
PENALTIES = [("none", 0.0), ("u", 0.05), ("delta_u", 0.2), ("increment", 0.1)]


def _random_history(ctrl: EPSAC, rng) -> None:
    """Fill EPSAC's memory with arbitrary past values (not necessarily a model trajectory)."""
    m = ctrl.mem
    m.u[:] = rng.uniform(-1, 1, m.u.size)
    m.yhat[:] = rng.uniform(-2, 2, m.yhat.size)
    m.n[:] = rng.uniform(-0.5, 0.5, m.n.size)
    m.e[:] = rng.uniform(-0.3, 0.3, m.e.size)


def _state_from_epsac(ctrl: EPSAC, real, y: float) -> np.ndarray:
    """x(t) of theorem 2.4.1 from EPSAC's memory and the measured y(t)."""
    yhat, n, e = ctrl.disturbance_update(y)
    x = np.zeros(real.n_states)
    cur = {"yhat": yhat, "n": n, "e": e}
    for name, sl in real.blocks.items():
        k = len(range(real.n_states)[sl])
        if name == "u":
            x[sl] = ctrl.mem.u[:k]
        else:
            past = {"yhat": ctrl.mem.yhat, "n": ctrl.mem.n, "e": ctrl.mem.e}[name]
            x[sl] = np.concatenate([[cur[name]], past[: k - 1]])
    return x


@pytest.mark.parametrize("model_name", list(MODELS))
@pytest.mark.parametrize("pen,lam", PENALTIES)
@pytest.mark.parametrize("Nu", [1, 3])
def test_state_space_qp_equals_epsac(model_name, pen, lam, Nu):
    model = MODELS[model_name]
    rng = np.random.default_rng(zlib.crc32(f"{model_name}{pen}{Nu}".encode()))
    cons = Constraints(u_min=-1.0, u_max=1.0, du_min=-0.4, du_max=0.4, y_min=-3.0, y_max=3.0)
    cfg = EPSACConfig(
        horizons=Horizons(N1=2, N2=10, Nu=Nu), penalty=pen, lam=lam, ref_alpha=0.6,
        constraints=cons, solver="active_set",
    )
    real = realise(model, disturbance=True)
    cqp = condense(real, cfg, setpoint=None)
    ctrl = EPSAC(model, cfg)
    solver = ActiveSetQP()
    n_cmp, n_active = 0, 0
    for _ in range(200):
        if n_cmp >= 30:
            break
        _random_history(ctrl, rng)
        y = float(rng.uniform(-2, 2))
        w = float(rng.uniform(-2, 2))
        x = _state_from_epsac(ctrl, real, y)
        # y(t) = C x(t): the state reproduces the measurement
        assert abs((real.C @ x)[0] - y) < 1e-12
        theta = cqp.layout.theta(x, w=w)
        # the QP data agree after the change of variable U = U_base + δU
        yhat, n, e = ctrl.disturbance_update(y)
        u_base = np.full(cfg.horizons.N2, ctrl.mem.u[0])
        y_base = ctrl.base_response(yhat, n, e, u_base)[cfg.horizons.N1 - 1 :]
        r = reference_trajectory(y, w, cfg.horizons, cfg.ref_alpha)
        eq = build_qp(ctrl.G, y_base, r, u_base[:Nu], ctrl.mem.u[0], cfg)
        H, q, M, N = cqp.qp_at(theta)
        Ub = u_base[:Nu]
        np.testing.assert_allclose(eq.H, H, atol=1e-10)
        np.testing.assert_allclose(eq.f, H @ Ub + q, atol=1e-10)
        np.testing.assert_allclose(eq.M, M, atol=1e-10)
        np.testing.assert_allclose(eq.N, N - M @ Ub, atol=1e-10)
        np.testing.assert_allclose(y_base, cqp.Yth @ theta + cqp.Gss @ Ub, atol=1e-10)
        # the solutions agree
        step = ctrl.step(y, w)
        if step.relaxed or step.held or step.status is not QPStatus.OPTIMAL:
            continue
        res = cqp.solve(theta, solver)
        assert res.ok
        U_epsac = step.u_base + step.dU
        np.testing.assert_allclose(res.x, U_epsac, atol=1e-9, rtol=0)
        assert abs(res.x[0] - step.u) < 1e-9
        n_cmp += 1
        n_active += int(np.any(M @ res.x >= N - 1e-9))
    assert n_cmp == 30
    assert n_active >= 3  # constrained solutions were compared, not only interior ones


def test_unconstrained_closed_form_equals_epsac():
    model = MODELS["C/D general"]
    cfg = EPSACConfig(horizons=Horizons(1, 12, 2), penalty="increment", lam=0.3, solver="unconstrained")
    real = realise(model, disturbance=True)
    cqp = condense(real, cfg, setpoint=1.5)
    ctrl = EPSAC(model, cfg)
    rng = np.random.default_rng(3)
    for _ in range(20):
        _random_history(ctrl, rng)
        y = float(rng.normal())
        x = _state_from_epsac(ctrl, real, y)
        theta = cqp.layout.theta(x)
        H, q, _, _ = cqp.qp_at(theta)
        U = solve_unconstrained(H, q)
        step = ctrl.step(y, 1.5)
        np.testing.assert_allclose(U, step.u_base + step.dU, atol=1e-9)
        # the kept constant terms make V(U) the EPSAC cost (2.5): Σ(r - y)² + λ ΣΔu²
        y_pred = step.y_pred
        du = np.diff(np.concatenate([[ctrl.mem.u[1]], U]))
        V = np.sum((step.r - y_pred) ** 2) + 0.3 * np.sum(du**2)
        assert abs(cqp.cost(U, theta) - V) < 1e-9 * max(1.0, V)


def test_predictions_match_realisation_simulation():
    model = MODELS["C/D, long C"]
    real = realise(model, disturbance=True)
    N2, Nu = 9, 3
    Px, Pu = prediction_matrices(real, N2, Nu)
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=real.n_states)
    U = rng.normal(size=Nu)
    u_seq = np.concatenate([U, np.full(N2 + 1 - Nu, U[-1])])
    _, xs = real.simulate(u_seq[:, None], x0=x0)
    for k in range(N2 + 1):
        np.testing.assert_allclose(Px[k] @ x0 + Pu[k] @ U, xs[k], atol=1e-10)


def test_state_constraints_rows_and_theta_rows():
    """x(t+k) ∈ X rows equal direct prediction; k = 0 rows involve θ only."""
    msd = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, Ts_s=0.01)
    real = realise(msd, disturbance=False)
    lo, hi = state_bounds(real, y=(-2, 2), u=(-1, 1))
    sc = StateConstraints.box(lo, hi, k_min=0)
    cfg = EPSACConfig(horizons=Horizons(1, 8, 2), penalty="u", lam=0.1, constraints=Constraints(u_min=-1, u_max=1))
    cqp = condense(real, cfg, state_constraints=sc)
    th = cqp.theta_rows
    labels = [cqp.row_labels[i] for i in th]
    # x(t) ∈ X (6 rows) and y(t+1) (2 rows: u(t) reaches y only at t+2)
    assert sum(lab.startswith("x[k=0]") for lab in labels) == 6
    assert sum(lab.startswith("x[k=1]") for lab in labels) == 4  # y(t+1), y(t) rows
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform(lo, hi)
        U = rng.uniform(-1, 1, 2)
        slack = cqp.f + cqp.Pi @ x - cqp.Xi @ U
        u_seq = np.concatenate([U, np.full(7, U[-1])])
        _, xs = real.simulate(u_seq[:, None], x0=x)  # xs[k] = x(t+k), k = 0..8
        xs = np.vstack([xs, real.A @ xs[-1] + real.B[:, 0] * u_seq[-1]])
        direct = np.concatenate([sc.h - sc.H @ xs[k] for k in range(9)])
        np.testing.assert_allclose(slack[4:], direct, atol=1e-12)
        np.testing.assert_allclose(slack[:4], [1 - U[0], 1 - U[1], 1 + U[0], 1 + U[1]], atol=1e-15)
    # a violated θ-only row makes the problem infeasible for both OSQP and the check
    x_bad = np.array([2.5, 0.0, 0.0])
    assert cqp.solve(x_bad).status is QPStatus.INFEASIBLE


def test_bad_arguments_are_named():
    msd = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1)
    real = realise(msd, disturbance=False)
    cfg = EPSACConfig(horizons=Horizons(1, 8, 1))
    with pytest.raises(ModelError, match="lo > hi"):
        StateConstraints.box([1, 0, 0], [0, 1, 1])
    with pytest.raises(ModelError, match="finite"):
        StateConstraints(np.ones((1, 3)), [np.inf])
    cqp = condense(real, cfg, setpoint=None)
    with pytest.raises(ModelError, match="set-point"):
        cqp.layout.theta(np.zeros(3))
    with pytest.raises(ModelError, match="θ has"):
        cqp.qp_at(np.zeros(3))
    with pytest.raises(ModelError, match="singular"):
        condense(real, EPSACConfig(horizons=Horizons(1, 2, 2)))
