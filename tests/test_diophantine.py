"""Acceptance 1 (issue 4): the Diophantine closed form of EPSAC (thesis section 2.3).

Each result is checked against an independent computation:
* Diophantine identities by polynomial multiplication, E/G against impulse/step responses;
* the predictor (eq. 2.15) against EPSAC's base/optimise split and against simulation;
* the closed-form law (eq. 2.17–2.18) against EPSAC(solver="unconstrained") in closed loop;
* φ_c (eq. 2.21) against the eigenvalues of the closed loop built on the realisation;
* the MIMO polynomial-matrix law against stacked predictions from MIMOIOModel simulation.
"""

import numpy as np
import pytest
from scipy import signal as sps

from rtctl.control.linear.diophantine import (
    PolynomialController,
    closed_loop,
    match_poles,
    model_diophantine,
    noise_diophantine,
    predictor,
    state_space_closed_loop,
)
from rtctl.control.linear.diophantine_mimo import MIMOPolynomialController, mimo_closed_loop, mimo_diophantine
from rtctl.control.models.polynomial_matrix import pm_add, pm_det, pm_mul, pm_shift
from rtctl.control.linear.epsac import EPSAC, EPSACConfig, Horizons, Penalty, g_matrix
from rtctl.control.models.iomodel import IOModel, MIMOIOModel
from rtctl.control.models.polynomial import DELTA, add, mul, roots_in_z, shift
from rtctl.control.models.realisation import realise_mimo
from rtctl.errors import ModelError

MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, C=[1], D=[1, -1], Ts_s=0.01)


# ---------------------------------------------------------------------------------------------
# random models
# ---------------------------------------------------------------------------------------------
def _poly_from_roots(roots) -> np.ndarray:
    return np.real(np.poly(roots)) if len(roots) else np.array([1.0])


def _random_roots(rng, n, rmin, rmax):
    roots = []
    while len(roots) < n:
        r = rng.uniform(rmin, rmax)
        if n - len(roots) >= 2 and rng.random() < 0.5:
            th = rng.uniform(0.1, np.pi - 0.1)
            roots += [r * np.exp(1j * th), r * np.exp(-1j * th)]
        else:
            roots.append(r * rng.choice([-1.0, 1.0]))
    return roots


def _random_model(rng, unstable: bool = False) -> IOModel:
    na, nb, nc, nd = (int(v) for v in rng.integers(1, 4, size=4))
    if unstable and na >= 2 and rng.random() < 0.5:  # an unstable complex pair
        r, th = 1.0 + rng.uniform(0.005, 0.02), rng.uniform(0.1, np.pi - 0.1)
        roots = [r * np.exp(1j * th), r * np.exp(-1j * th)] + _random_roots(rng, na - 2, 0.2, 0.95)
    elif unstable:  # an unstable real root
        roots = [1.0 + rng.uniform(0.005, 0.02)] + _random_roots(rng, na - 1, 0.2, 0.95)
    else:
        roots = _random_roots(rng, na, 0.2, 0.95)
    A = _poly_from_roots(roots)
    B = np.concatenate([[0.0], rng.normal(size=nb)])
    C = _poly_from_roots(_random_roots(rng, nc, 0.0, 0.8))
    D = _poly_from_roots(_random_roots(rng, nd - 1, 0.0, 0.95) + [1.0])  # an integrator in D
    if rng.random() < 0.3:
        D = mul(D, A)  # the section 4.3.1 choice: A as a factor of D
    return IOModel(A=A, B=B, C=C, D=D, delay=int(rng.integers(0, 3)), Ts_s=0.01)


def _random_config(rng, model: IOModel, penalty=None) -> EPSACConfig:
    d = model.delay
    N2 = int(rng.integers(d + 4, d + 16))
    N1 = int(rng.integers(1, d + 2))
    Nu = int(rng.integers(1, min(4, N2 - N1 + 1) + 1))
    pen = penalty or rng.choice(["none", "increment", "delta_u", "u"])
    lam = 0.0 if pen == "none" else float(10 ** rng.uniform(-3, 0))
    alpha = float(rng.choice([0.0, rng.uniform(0.0, 0.9)]))
    return EPSACConfig(horizons=Horizons(N1, N2, Nu), penalty=pen, lam=lam, ref_alpha=alpha, solver="unconstrained")


class _Plant:
    """y(t) = q^-d B/A u(t) + C/D e(t), stepped one sample at a time (direct recursion)."""

    def __init__(self, model: IOModel, e: np.ndarray):
        self.m = model
        self.n = sps.lfilter(model.C, model.D, e)
        self.yhat = np.zeros(len(e))
        self.u = np.zeros(len(e))

    def output(self, t: int) -> float:
        a, b = self.m.A, self.m.Bd
        acc = 0.0
        for i in range(1, len(a)):
            if t - i >= 0:
                acc -= a[i] * self.yhat[t - i]
        for i in range(1, len(b)):
            if t - i >= 0:
                acc += b[i] * self.u[t - i]
        self.yhat[t] = acc
        return acc + self.n[t]


def _closed_loop_run(model, cfg, rng, T=300, preview=False):
    """EPSAC(unconstrained) and the polynomial law side by side on the same plant."""
    e = 0.1 * rng.normal(size=T)
    w = np.repeat(rng.normal(size=T // 25 + 2), 25)[: T + cfg.horizons.N2 + 1]
    plant = _Plant(model, e)
    ep = EPSAC(model, cfg)
    pc = PolynomialController(closed_loop(model, cfg))
    u_ep, u_cf = np.zeros(T), np.zeros(T)
    for t in range(T):
        y = plant.output(t)
        ref = w[t + 1 : t + 1 + cfg.horizons.N2] if preview else w[t]
        u_ep[t] = ep.step(y, ref).u
        u_cf[t] = pc.step(y, ref)
        pc.commit_applied(u_ep[t])  # same past for both: compare the control law, not two loops
        plant.u[t] = u_ep[t]
    return u_ep, u_cf


# ---------------------------------------------------------------------------------------------
# Diophantine identities (eq. 2.10, 2.14)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_noise_diophantine_identity_and_impulse_response(seed):
    rng = np.random.default_rng(seed)
    m = _random_model(rng)
    for k in (1, 2, 5, 9):
        E, F = noise_diophantine(m.C, m.D, k)
        assert E.size == k and F.size == max(m.nd - 1, m.nc - k, 0) + 1
        lhs = m.C
        rhs = add(mul(m.D, E), shift(F, k))
        n = max(lhs.size, rhs.size)
        np.testing.assert_allclose(np.pad(lhs, (0, n - lhs.size)), np.pad(rhs, (0, n - rhs.size)), atol=1e-10)
        imp = np.zeros(k)
        imp[0] = 1.0
        np.testing.assert_allclose(E, sps.lfilter(m.C, m.D, imp), atol=1e-10)  # E_k = first k samples of C/D


@pytest.mark.parametrize("seed", range(6))
def test_model_diophantine_identity_and_step_response(seed):
    rng = np.random.default_rng(10 + seed)
    m = _random_model(rng)
    AD = mul(m.A, DELTA)
    for k in range(1, 10):
        G, H = model_diophantine(m, k)
        j = k - m.delay + 1
        if j <= 0:
            assert G.size == 0
            np.testing.assert_allclose(H, shift(m.B, -j))
            continue
        assert G.size == j and H.size == max(m.na, m.B.size - 1 - j, 0) + 1
        rhs = add(mul(AD, G), shift(H, j))
        n = max(rhs.size, m.B.size)
        np.testing.assert_allclose(np.pad(m.B, (0, n - m.B.size)), np.pad(rhs, (0, n - rhs.size)), atol=1e-10)
        step = sps.lfilter(m.B, m.A, np.ones(j))
        np.testing.assert_allclose(G, step, atol=1e-10)  # G_j = step response of B/A


# ---------------------------------------------------------------------------------------------
# predictor (eq. 2.15) = EPSAC's base/optimise split
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(8))
def test_predictor_equals_epsac_base_and_optimise_split(seed):
    rng = np.random.default_rng(20 + seed)
    m = _random_model(rng)
    cfg = _random_config(rng, m, penalty="increment")
    hz = cfg.horizons
    T = 60
    u, e = rng.normal(size=T), 0.3 * rng.normal(size=T)
    y, _, _ = m.simulate(u, e)
    ep = EPSAC(m, cfg)
    t = T - 1
    for s in range(t):  # EPSAC memory fed with the same history
        yh, n, eh = ep.disturbance_update(y[s])
        ep.commit(u[s], yh, n, eh)
    yh, n, eh = ep.disturbance_update(y[t])
    u_base = np.full(hz.N2, u[t - 1])
    yb_epsac = ep.base_response(yh, n, eh, u_base)
    pred = predictor(m, hz.N2)
    yb_dioph = pred.base_response(u[:t], y[: t + 1])
    np.testing.assert_allclose(yb_dioph, yb_epsac, atol=1e-9 * max(1, np.abs(yb_epsac).max()))
    # optimising part: G_{k-d+1} Δu(t+k-d) (increments) = EPSAC's G δU with δU = L ΔU
    dU_inc = rng.normal(size=hz.Nu)
    dU_delta = np.cumsum(dU_inc)  # δu(t+j) = u(t+j) - u(t-1) = Δu(t) + .. + Δu(t+j)
    np.testing.assert_allclose(pred.step_matrix(hz) @ dU_inc, g_matrix(m, hz) @ dU_delta, atol=1e-10)
    # and both equal a direct simulation of the future
    u_f = np.concatenate([u[:t], u[t - 1] + np.concatenate([dU_delta, np.full(hz.N2 + 1 - hz.Nu, dU_delta[-1])])])
    y_sim, _, _ = m.simulate(u_f, np.concatenate([e[: t + 1], np.zeros(hz.N2)]))
    y_pred = yb_dioph[hz.N1 - 1 :] + pred.step_matrix(hz) @ dU_inc
    np.testing.assert_allclose(y_pred, y_sim[t + hz.N1 : t + hz.N2 + 1], atol=1e-9 * max(1, np.abs(y_sim).max()))


# ---------------------------------------------------------------------------------------------
# closed form = EPSAC in closed loop (acceptance 1: ≤ 1e-9)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(16))
def test_closed_form_equals_epsac_in_closed_loop_stable_models(seed):
    rng = np.random.default_rng(100 + seed)
    m = _random_model(rng)
    cfg = _random_config(rng, m)
    u_ep, u_cf = _closed_loop_run(m, cfg, rng, T=300, preview=bool(seed % 2))
    scale = max(1.0, np.abs(u_ep).max())
    assert np.abs(u_ep - u_cf).max() <= 1e-9 * scale, (cfg, np.abs(u_ep - u_cf).max(), scale)


@pytest.mark.parametrize("seed", range(8))
def test_closed_form_equals_epsac_in_closed_loop_unstable_models(seed):
    """Open-loop unstable A (|root| up to 1.02): EPSAC's independent model diverges inside
    the controller (the hidden A factor of φ_c), but the applied inputs still agree."""
    rng = np.random.default_rng(200 + seed)
    m = _random_model(rng, unstable=True)
    assert not np.all(np.abs(roots_in_z(m.A)) < 1)
    cfg = _random_config(rng, m)
    u_ep, u_cf = _closed_loop_run(m, cfg, rng, T=300, preview=bool(seed % 2))
    scale = max(1.0, np.abs(u_ep).max())
    assert np.abs(u_ep - u_cf).max() <= 1e-9 * scale


@pytest.mark.parametrize("penalty,lam", [("none", 0.0), ("increment", 0.1), ("delta_u", 0.1), ("u", 0.01)])
def test_msd_closed_form_equals_epsac(penalty, lam):
    rng = np.random.default_rng(7)
    cfg = EPSACConfig(horizons=Horizons(1, 8, 2 if penalty != "none" else 1), penalty=penalty, lam=lam,
                      ref_alpha=0.5, solver="unconstrained")
    u_ep, u_cf = _closed_loop_run(MSD, cfg, rng, T=400)
    assert np.abs(u_ep - u_cf).max() <= 1e-9 * max(1.0, np.abs(u_ep).max())


def test_explicit_lambda_equals_increment_penalty():
    cfg_inc = EPSACConfig(horizons=Horizons(2, 12, 3), penalty="increment", lam=0.3)
    cfg_lam = EPSACConfig(horizons=Horizons(2, 12, 3))
    a = closed_loop(MSD, cfg_inc)
    b = closed_loop(MSD, cfg_lam, Lambda=[0.3, 0.3, 0.3])
    np.testing.assert_allclose(a.gamma, b.gamma, atol=1e-12)
    np.testing.assert_allclose(a.phi_c, b.phi_c, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# closed-loop poles = state-space eigenvalues
# ---------------------------------------------------------------------------------------------
def _charpoly_matches(M: np.ndarray, p: np.ndarray, radius: float = 1.7) -> float:
    """max relative |det(zI - M) - z^(n - deg p) z^deg p P(1/z)| on a circle (no eigenvalue solve)."""
    n = M.shape[0]
    deg = p.size - 1
    worst = 0.0
    for th in np.linspace(0.3, 2 * np.pi, 7):
        z = radius * np.exp(1j * th)
        lhs = np.linalg.det(z * np.eye(n) - M)
        rhs = z ** (n - deg) * np.polyval(p, z)  # z^deg P(z^-1) = Σ p_i z^(deg-i)
        worst = max(worst, abs(lhs - rhs) / max(abs(lhs), abs(rhs)))
    return worst


def _pole_errors(M: np.ndarray, p: np.ndarray, poles: np.ndarray) -> tuple[float, float, float]:
    """Eigenvalues of M against the roots of φ_c = p.

    Returns (coefficient error of Π(z - λ_i) against z^m z^deg P(1/z), relative to the largest
    coefficient; max |pole - eigenvalue| over the well-separated poles (distance >= 0.05 to
    every other pole and to 0); max |pole - eigenvalue| over all poles). Repeated roots and the
    Jordan blocks at 0 of the shift registers are perturbed by ~eps^(1/multiplicity) in any
    eigenvalue solver, so only the separated poles are held to a tight bound; the
    coefficient comparison covers the rest.
    """
    eigs = np.linalg.eigvals(M)
    ref = np.concatenate([p, np.zeros(M.shape[0] - p.size + 1)])
    coef = np.real(np.poly(eigs))
    coef_err = float(np.abs(coef - ref).max() / np.abs(ref).max())
    err_all, _, _ = match_poles(poles, eigs)
    sep = []
    for i, z in enumerate(poles):
        others = np.delete(poles, i)
        if abs(z) >= 0.05 and (others.size == 0 or np.abs(others - z).min() >= 0.05):
            sep.append(z)
    err_sep = 0.0
    for z in sep:
        err_sep = max(err_sep, float(np.abs(eigs - z).min()))
    return coef_err, err_sep, err_all


@pytest.mark.parametrize("seed", range(12))
def test_phi_c_roots_equal_state_space_closed_loop(seed):
    rng = np.random.default_rng(300 + seed)
    m = _random_model(rng, unstable=seed >= 8)
    cfg = _random_config(rng, m)
    cl = closed_loop(m, cfg)
    ss = state_space_closed_loop(m, cfg)
    # φ_c = A C Ψ (the structure stated in the docstring)
    prod = mul(m.A, m.C, cl.psi)
    n = max(prod.size, cl.phi_c.size)
    np.testing.assert_allclose(np.pad(cl.phi_c, (0, n - cl.phi_c.size)), np.pad(prod, (0, n - prod.size)),
                               atol=1e-9 * np.abs(prod).max())
    # EPSAC as implemented (plant + internal model copy + D/C filter): eig = roots(φ_c) ∪ {0}
    assert _charpoly_matches(ss.M_output, cl.phi_c) <= 1e-9
    coef_err, err_sep, _ = _pole_errors(ss.M_output, cl.phi_c, cl.poles)
    assert coef_err <= 1e-9 and err_sep <= 1e-7
    # state feedback on the realisation (ŷ, n measured): eig = roots(Ψ) ∪ roots(D) ∪ {0}
    assert _charpoly_matches(ss.M_feedback, mul(cl.psi, m.D)) <= 1e-9
    assert cl.stable == bool(np.all(np.abs(np.linalg.eigvals(ss.M_output)) < 1))


def test_hidden_modes_when_d_contains_a():
    cfg = EPSACConfig(horizons=Horizons(1, 8, 1), penalty="increment", lam=0.1)
    m = IOModel(A=MSD.A, B=MSD.B, delay=1, D=mul(MSD.A, DELTA), Ts_s=0.01)
    cl = closed_loop(m, cfg)
    np.testing.assert_allclose(np.sort_complex(cl.hidden_poles), np.sort_complex(roots_in_z(MSD.A)), atol=1e-9)
    # φ_c_min = φ_c / A
    np.testing.assert_allclose(mul(cl.phi_c_min, MSD.A)[: cl.phi_c.size], cl.phi_c, atol=1e-9)
    # with an integrator-only D the A factor is not cancelled
    assert closed_loop(MSD, cfg).hidden_poles.size == 0


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------
def test_bad_input_names_the_parameter():
    with pytest.raises(ModelError, match="Nu"):
        closed_loop(MSD, EPSACConfig(horizons=Horizons(1, 5, 6)))
    with pytest.raises(ModelError, match="N1"):
        closed_loop(MSD, EPSACConfig(horizons=Horizons(6, 5, 1)))
    with pytest.raises(ModelError, match="lam"):
        closed_loop(MSD, EPSACConfig(horizons=Horizons(1, 5, 1), penalty="increment", lam=-0.1))
    with pytest.raises(ModelError, match="config"):
        closed_loop(MSD, {"N2": 5})
    with pytest.raises(ModelError, match="Lambda"):
        closed_loop(MSD, EPSACConfig(horizons=Horizons(1, 8, 2)), Lambda=[1.0])
    with pytest.raises(ModelError, match="Lambda"):
        closed_loop(MSD, EPSACConfig(horizons=Horizons(1, 8, 2)), Lambda=[1.0, -1.0])
    with pytest.raises(ModelError, match="either"):
        closed_loop(MSD, EPSACConfig(horizons=Horizons(1, 8, 2), penalty="u", lam=1.0), Lambda=[1.0, 1.0])
    # rank-deficient G: 3 moves but only the first reaches y(t+1..t+3) (delay 1, B = b1 q^-1)
    with pytest.raises(ModelError, match="singular"):
        closed_loop(MSD, EPSACConfig(horizons=Horizons(1, 3, 3)))
    with pytest.raises(ModelError, match="N2"):
        mimo_closed_loop(_random_mimo(np.random.default_rng(0)), EPSACConfig(horizons=Horizons(1, 3, 4)))


# ---------------------------------------------------------------------------------------------
# MIMO (eq. 2.23–2.24)
# ---------------------------------------------------------------------------------------------
def _random_mimo(rng, ny=2, nu=2, na=2, nb=3, nc=1) -> MIMOIOModel:
    AD = np.zeros((na + 1, ny, ny))
    AD[0] = np.eye(ny)
    AD[1] = np.diag(rng.uniform(-1.3, -0.5, ny)) + 0.1 * rng.normal(size=(ny, ny))
    AD[2] = np.diag(rng.uniform(0.1, 0.4, ny)) + 0.05 * rng.normal(size=(ny, ny))
    B = np.zeros((nb + 1, ny, nu))
    B[1:] = rng.normal(size=(nb, ny, nu))
    C = np.zeros((nc + 1, ny, ny))
    C[0] = np.eye(ny)
    C[1:] = 0.3 * rng.normal(size=(nc, ny, ny))
    return MIMOIOModel(AD=AD, B=B, C=C, Ts_s=0.1)


def _pm_close(P, Q, atol=1e-10):
    n = max(P.shape[0], Q.shape[0])
    pad = lambda X: np.concatenate([X, np.zeros((n - X.shape[0],) + X.shape[1:])])  # noqa: E731
    np.testing.assert_allclose(pad(P), pad(Q), atol=atol)


@pytest.mark.parametrize("seed", range(3))
def test_mimo_diophantine_identities(seed):
    rng = np.random.default_rng(400 + seed)
    m = _random_mimo(rng)
    eye = np.eye(m.ny)[None]
    for k in (1, 3, 7):
        d = mimo_diophantine(m, k)
        _pm_close(eye, pm_add(pm_mul(d.E, m.AD), pm_shift(d.F, k)))
        EC = pm_mul(d.E, m.C)
        _pm_close(EC, pm_add(np.concatenate([EC[:k], np.zeros((max(EC.shape[0] - k, 0),) + EC.shape[1:])]),
                             pm_shift(d.Fbar, k)))
        GD = pm_add(d.G, -pm_shift(d.G, 1))
        _pm_close(pm_mul(d.E, m.B), pm_add(GD, pm_shift(d.H, k + 1)))
        # G_k = step response of AD^-1 B up to lag k (from simulation with a unit step per input)
        for j in range(m.nu):
            u = np.zeros((k + 1, m.nu))
            u[:, j] = 1.0
            y, _, _ = m.simulate(u)
            np.testing.assert_allclose(d.G[:, :, j], y, atol=1e-10)


def _direct_stacked_law(m: MIMOIOModel, cfg: EPSACConfig, u_past, e_past, w):
    """Δu(t) from predictions obtained by simulating MIMOIOModel (true past noise, future e = 0)."""
    hz = cfg.horizons
    t = u_past.shape[0]
    held = np.repeat(u_past[-1:], hz.N2 + 1, axis=0) if t else np.zeros((hz.N2 + 1, m.nu))
    e_f = np.concatenate([e_past, np.zeros((hz.N2, m.ny))])
    y_base, _, _ = m.simulate(np.concatenate([u_past, held]), e_f)
    y_base = y_base[t + hz.N1 : t + hz.N2 + 1]
    y_now = m.simulate(np.concatenate([u_past, held[:1]]), e_past)[0][t]
    S = np.zeros((hz.n_pred * m.ny, hz.Nu * m.nu))  # step responses by simulation, ΔU interleaved
    for j in range(hz.Nu):
        for i in range(m.nu):
            u = np.zeros((hz.N2 + 1, m.nu))
            u[j:, i] = 1.0
            y, _, _ = m.simulate(u)
            S[:, j * m.nu + i] = y[hz.N1 : hz.N2 + 1].reshape(-1)
    alpha = cfg.ref_alpha
    r = np.zeros((hz.N2, m.ny))
    prev = y_now
    for k in range(hz.N2):
        prev = alpha * prev + (1 - alpha) * w
        r[k] = prev
    err = (r[hz.N1 - 1 :] - y_base).reshape(-1)
    lam = cfg.lam if cfg.penalty is Penalty.INCREMENT else 0.0
    # least squares on the stacked system [S; √λ I] ΔU ≈ [err; 0] (a different solver path)
    Aug = np.vstack([S, np.sqrt(lam) * np.eye(S.shape[1])])
    rhs = np.concatenate([err, np.zeros(S.shape[1])])
    dU = np.linalg.lstsq(Aug, rhs, rcond=None)[0]
    return dU[: m.nu], y_now


@pytest.mark.parametrize("seed,ny,nu", [(0, 2, 2), (1, 2, 1), (2, 1, 2), (3, 3, 2)])
def test_mimo_law_equals_direct_stacked_prediction_in_closed_loop(seed, ny, nu):
    rng = np.random.default_rng(500 + seed)
    m = _random_mimo(rng, ny=ny, nu=nu)
    cfg = EPSACConfig(horizons=Horizons(1, 10, 3), penalty="increment", lam=0.2, ref_alpha=0.3 * seed)
    cl = mimo_closed_loop(m, cfg)
    ctrl = MIMOPolynomialController(cl)
    T = 80
    e = 0.1 * rng.normal(size=(T, m.ny))
    w = np.repeat(rng.normal(size=(T // 20 + 1, m.ny)), 20, axis=0)
    u = np.zeros((T, m.nu))
    worst = 0.0
    for t in range(T):
        du, y_now = _direct_stacked_law(m, cfg, u[:t], e[: t + 1], w[t])
        u_direct = (u[t - 1] if t else 0.0) + du
        u[t] = ctrl.step(y_now, w[t])
        worst = max(worst, float(np.abs(u[t] - u_direct).max()))
    assert worst <= 1e-9 * max(1.0, np.abs(u).max())


@pytest.mark.parametrize("seed,ny,nu", [(0, 2, 2), (1, 2, 1), (2, 3, 3)])
def test_mimo_phi_c_equals_state_space_eigenvalues(seed, ny, nu):
    rng = np.random.default_rng(600 + seed)
    m = _random_mimo(rng, ny=ny, nu=nu)
    cfg = EPSACConfig(horizons=Horizons(1, 8, 2), penalty="increment", lam=0.1)
    cl = mimo_closed_loop(m, cfg)
    # plant: nominal realisation of AD^-1 B; controller: companion form of I u = -J y
    P = realise_mimo(m, disturbance=False)
    nJ, nI = cl.J.shape[0], cl.I.shape[0] - 1
    ny, nu, npl = m.ny, m.nu, P.n_states
    n = npl + (nJ - 1) * ny + nI * nu
    sy, su = npl, npl + (nJ - 1) * ny  # blocks y(t-1..t-nJ+1), u(t-1..t-nI)
    # u(t) = -J0 y(t) - Σ J_i y(t-i) - Σ I_i u(t-i), y(t) = C x_p(t)
    Urow = np.zeros((nu, n))
    Urow[:, :npl] = -cl.J[0] @ P.C
    for i in range(1, nJ):
        Urow[:, sy + (i - 1) * ny : sy + i * ny] -= cl.J[i]
    for i in range(1, nI + 1):
        Urow[:, su + (i - 1) * nu : su + i * nu] -= cl.I[i]
    M = np.zeros((n, n))
    M[:npl, :npl] = P.A
    M[:npl] += P.B @ Urow
    if nJ > 1:
        M[sy : sy + ny, :npl] = P.C
        for i in range(1, nJ - 1):
            M[sy + i * ny : sy + (i + 1) * ny, sy + (i - 1) * ny : sy + i * ny] = np.eye(ny)
    if nI:
        M[su : su + nu] = Urow
        for i in range(1, nI):
            M[su + i * nu : su + (i + 1) * nu, su + (i - 1) * nu : su + i * nu] = np.eye(nu)
    assert _charpoly_matches(M, cl.phi_c) <= 1e-8
    coef_err, err_sep, _ = _pole_errors(M, cl.phi_c, cl.poles)
    # det C multiplies every row of [J I], so φ_c has near-repeated observer roots (clusters
    # ~1e-4 apart) that make nearby eigenvalues ill-conditioned: a looser root bound here
    assert coef_err <= 1e-9 and err_sep <= 1e-5
    assert cl.stable == bool(np.all(np.abs(np.linalg.eigvals(M)) < 1))


def test_mimo_law_with_one_channel_equals_siso_epsac():
    """A SISO model written as AD y = B u + C e (AD = A D, B = q^-d B D, C = A C) gives EPSAC's u."""
    rng = np.random.default_rng(700)
    m = _random_model(rng)
    cfg = EPSACConfig(horizons=Horizons(m.delay + 1, m.delay + 9, 2), penalty="increment", lam=0.05,
                      solver="unconstrained")
    AD = mul(m.A, m.D)
    Bm = mul(m.Bd, m.D)
    Cm = mul(m.A, m.C)
    mm = MIMOIOModel(AD=AD[:, None, None], B=Bm[:, None, None], C=Cm[:, None, None], Ts_s=m.Ts_s)
    ctrl = MIMOPolynomialController(mimo_closed_loop(mm, cfg))
    T = 200
    e = 0.1 * rng.normal(size=T)
    w = np.repeat(rng.normal(size=T // 25 + 1), 25)
    plant = _Plant(m, e)
    ep = EPSAC(m, cfg)
    worst = 0.0
    for t in range(T):
        y = plant.output(t)
        u1 = ep.step(y, w[t]).u
        u2 = float(ctrl.step([y], [w[t]])[0])
        ctrl.commit_applied([u1])
        worst = max(worst, abs(u1 - u2))
        plant.u[t] = u1
    assert worst <= 1e-9 * max(1.0, np.abs(plant.u).max())
    assert pm_det(np.eye(2)[None]).tolist() == [1.0]
