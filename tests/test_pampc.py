"""PAMPC (thesis chapter 4): constraint satisfaction in closed loop with the continuous 2-mass
MSD, monotone Λ within a sample (theorem 4.2.1), fixed Λ = the linear controller of eq. 4.7
(checked against the Diophantine module and against T_y/w), dead-beat rule (theorem 4.3.2),
tunnelling (theorem 4.3.1) and the bad-input errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal as sps

from plants.msd import TwoMassMSD, TwoMassParams
from rtctl.control.linear.diophantine import PolynomialController, closed_loop
from rtctl.control.linear.epsac import EPSACConfig, Horizons
from rtctl.control.models.zoh import zoh_iomodel
from rtctl.control.models.iomodel import IOModel
from rtctl.control.linear.pampc import (
    PAMPC, DisturbanceFilter, LimitRule, PAMPCConfig, PenaltyVariant, TunnelConfig, UnstableZeros,
    adapt_penalty, analyse_closed_loop, closed_loop_polynomial, controller_polynomials, deadbeat_horizons,
    input_disturbance_filter, offline_penalty, simulate_nominal, simulate_polynomial, step_matrix,
    with_disturbance_filter,
)
from rtctl.control.models.polynomial import DELTA, mul, roots_in_z
from rtctl.errors import ModelError

TS = 0.01
LO, HI = -1.82, 2.86
HZ = Horizons(N1=4, N2=28, Nu=5)


def msd2_model(params=TwoMassParams()) -> IOModel:
    Ac, Bc, Cc = params.state_space()
    return zoh_iomodel(Ac, Bc, Cc[1], TS, output_scale=100.0)  # y2 in cm


M0 = msd2_model()
M_INT = with_disturbance_filter(M0, DisturbanceFilter.INTEGRATOR)
M_IMP = with_disturbance_filter(M0, DisturbanceFilter.PLANT_INTEGRATOR)


def cfg(**kw) -> PAMPCConfig:
    return PAMPCConfig(horizons=kw.pop("horizons", HZ), u_min=LO, u_max=HI, tau=kw.pop("tau", 6), **kw)


def plant_loop(ctl, w, n=100, dist=None, params=TwoMassParams()):
    """Closed loop with the continuous plant (exact ZOH at 1 ms), y2 in cm."""
    plant = TwoMassMSD(params, dt_s=1e-3)
    d = np.zeros(n) if dist is None else dist
    y = np.zeros(n)
    u = np.zeros(n)
    steps = []
    yk = 0.0
    for k in range(n):
        y[k] = yk
        st = ctl.step(yk, w)
        steps.append(st)
        u[k] = st.u
        yk = plant.step(TS, {"msd2.u[V]": st.u, "msd2.d[V]": float(d[k])})["msd2.y2[mm]"] / 10.0
    return y, u, steps


def test_zoh_model_matches_continuous_plant():
    rng = np.random.default_rng(1)
    u = rng.normal(size=60)
    y_model, _, _ = M0.simulate(u)
    plant = TwoMassMSD(TwoMassParams(), dt_s=1e-3)
    y_plant = []
    for uk in u:
        y_plant.append(plant.output()["msd2.y2[mm]"] / 10.0)
        plant.step(TS, {"msd2.u[V]": uk, "msd2.d[V]": 0.0})
    assert np.max(np.abs(y_model - np.array(y_plant))) < 1e-10
    assert M0.na == 4 and M0.nb == 4 and M0.dead_time == 1  # n_A = 4, 3 zeros, d = 0
    assert M0.dc_gain() == pytest.approx(100 * 3.35 * 800 / TwoMassParams().char_poly()[-1], rel=1e-9)


# -- acceptance 3a: every input constraint holds in closed loop on the 2-mass MSD -------------
@pytest.mark.parametrize("variant", [PenaltyVariant.ONLINE, PenaltyVariant.OFFLINE])
@pytest.mark.parametrize("w", [0.1, 0.3, 0.5, -0.3])
def test_input_constraints_hold_on_continuous_plant(variant, w):
    y, u, steps = plant_loop(PAMPC(M_INT, cfg(variant=variant)), w)
    assert np.all(u <= HI + 1e-9) and np.all(u >= LO - 1e-9)
    assert all(st.converged and not st.clipped for st in steps)
    for st in steps:  # the whole planned sequence is admissible, not only the applied move
        U = (st.u - st.dU[0]) + np.cumsum(st.dU)
        assert np.all(U <= HI + 1e-9) and np.all(U >= LO - 1e-9)
    # the test can fail: the unadapted controller (Λ = Λ0 fixed) violates the same constraints
    lam0 = (cfg().lam_init,) * HZ.Nu
    _, u_free, _ = plant_loop(PAMPC(M_INT, cfg(variant=PenaltyVariant.FIXED, lam_fixed=lam0)), w)
    assert np.max(u_free) > HI + 0.1 or np.min(u_free) < LO - 0.1


# -- acceptance 3b: Λ non-decreasing within a sample (theorem 4.2.1) ---------------------------
@pytest.mark.parametrize("rule", [LimitRule.CONSISTENT, LimitRule.LITERAL])
def test_lambda_monotone_within_a_sample_and_solution_is_unconstrained_optimum(rule):
    rng = np.random.default_rng(7)
    G = step_matrix(M0, HZ)
    GtG = G.T @ G
    n_adapted = 0
    for _ in range(300):
        E = rng.normal(scale=rng.choice([0.05, 0.3, 1.0]), size=G.shape[0]) + rng.uniform(-0.5, 0.5)
        u_prev = rng.uniform(LO, HI)
        lam0 = np.full(HZ.Nu, 10.0 ** rng.uniform(-8, -2))
        ad = adapt_penalty(GtG, G.T @ E, lam0, u_prev, np.full(HZ.Nu, LO), np.full(HZ.Nu, HI), rule=rule,
                           max_iter=2000)
        assert ad.converged
        d = np.diff(ad.trace, axis=0)
        assert np.all(d >= -1e-9 * (1.0 + np.abs(ad.trace[1:]))), "Λ decreased within a sample"
        U = u_prev + np.cumsum(ad.dU)
        assert np.all(U <= HI + 1e-9) and np.all(U >= LO - 1e-9)
        if ad.iterations:
            n_adapted += 1
        if not ad.capped:  # eq. 4.2 holds with the adapted Λ (second computation: direct solve)
            direct = np.linalg.solve(GtG + np.diag(ad.lam), G.T @ E)
            assert np.allclose(direct, ad.dU, rtol=1e-6, atol=1e-8)
    assert n_adapted > 50  # the random problems do exercise the adaptation


def test_online_closed_loop_traces_are_monotone():
    _, _, steps = plant_loop(PAMPC(M_INT, cfg(variant=PenaltyVariant.ONLINE)), 0.4)
    assert sum(st.iterations for st in steps) > 0
    for st in steps:
        assert np.all(np.diff(st.lam_trace, axis=0) >= -1e-9 * (1.0 + np.abs(st.lam_trace[1:])))


# -- acceptance 3c: with Λ fixed the closed loop is the linear controller of eq. 4.7 ------------
def _moderate_lambda(rng):
    return 10.0 ** rng.uniform(-4, -1, size=HZ.Nu)


@pytest.mark.parametrize("model", [M_INT, M_IMP], ids=["integrator", "plant_integrator"])
def test_fixed_lambda_equals_diophantine_polynomial_controller(model):
    rng = np.random.default_rng(3)
    lam = _moderate_lambda(rng)
    alpha = np.exp(-1 / 6)
    w = np.concatenate([np.full(40, 0.3), np.full(40, -0.1), np.full(40, 0.2)])
    ctl = PAMPC(model, cfg(variant=PenaltyVariant.FIXED, lam_fixed=tuple(lam)))
    y_p, u_p, _ = simulate_nominal(model, ctl, w)
    cl = closed_loop(model, EPSACConfig(horizons=HZ, ref_alpha=alpha), Lambda=np.diag(lam))
    y_d, u_d, _ = simulate_nominal(model, _Wrap(PolynomialController(cl)), w)
    tol_u, tol_y = _rounding_of_the_two_loops(model, cl, lam, w, y_d, u_d, u_p)
    assert np.max(np.abs(u_p - u_d)) <= tol_u, (np.max(np.abs(u_p - u_d)), tol_u)
    assert np.max(np.abs(y_p - y_d)) <= tol_y, (np.max(np.abs(y_p - y_d)), tol_y)
    # and the closed-loop polynomial of eq. 4.7 is the one of the Diophantine module
    polys = controller_polynomials(model, HZ, lam, alpha)
    phi = closed_loop_polynomial(model, polys)
    assert np.allclose(np.pad(phi, (0, 60 - phi.size)), np.pad(cl.phi_c, (0, 60 - cl.phi_c.size)), atol=1e-9)
    assert np.allclose(polys.K, cl.K_setpoint[: polys.K.size], atol=1e-12)


def _l1_gain(num, den, n: int) -> float:
    """ℓ1 norm of the first n samples of the impulse response of num/den (an exact bound on
    the peak output over n samples per unit peak input)."""
    imp = np.zeros(n)
    imp[0] = 1.0
    return float(np.abs(sps.lfilter(num, den, imp)).sum())


def _rounding_of_the_two_loops(model, cl, lam, w, y_d, u_d, u_p):
    """Bounds on |u_p - u_d| and |y_p - y_d| from the rounding of the two closed loops.

    Per step, the polynomial law u = A C s - J y - I' u sums terms far larger than u (with
    D = Δ A, Σ|J| = 6e5: terms of 2e5 for |u| <= 7), so its rounding is n ε m_t with m_t the
    sum of the terms' magnitudes and n their number; PAMPC's solve with H = GᵀG + Λ adds
    Nu κ(H) ε |u|. Either error enters the loop at the input; it reaches u through the
    sensitivity A I/φ_c and y through the plant B̄/A (ℓ1 gains over the run's length), and
    each plant simulation rounds by ε (Σ|A_i||y| + Σ|B̄_i||u|) through 1/A."""
    eps = np.finfo(float).eps
    n = len(w)
    AC = mul(model.A, model.C)
    s = float(cl.kappa.sum()) * np.asarray(w)

    def past(x, k, t, first=0):
        return np.array([abs(x[t - i]) if t - i >= 0 else 0.0 for i in range(first, k)])

    m = max(np.abs(AC) @ past(s, AC.size, t) + np.abs(cl.J) @ past(y_d, cl.J.size, t)
            + np.abs(cl.I[1:]) @ past(u_d, cl.I.size, t, 1) for t in range(n))
    n_terms = AC.size + cl.J.size + cl.I.size - 1
    G = step_matrix(model, HZ)
    kappa_H = np.linalg.cond(G.T @ G + np.diag(lam))
    per_step = eps * (n_terms * m + HZ.Nu * kappa_H * np.max(np.abs(u_p)))
    tol_u = (1.0 + _l1_gain(*cl.T_yn, n)) * per_step
    plant = eps * max(np.abs(model.A) @ past(y_d, model.A.size, t) + np.abs(model.Bd) @ past(u_d, model.Bd.size, t)
                      for t in range(n))
    tol_y = _l1_gain(model.Bd, model.A, n) * tol_u + 2.0 * _l1_gain([1.0], model.A, n) * plant
    return tol_u, tol_y


class _Wrap:
    def __init__(self, pc):
        self.pc = pc

    def step(self, y, w):
        class S:
            pass

        s = S()
        s.u = self.pc.step(y, w)
        return s


def test_adapted_lambda_closed_loop_equals_eq_4_7_transfer_function():
    """Adapted Λ (with 'infinite' entries the Diophantine module rejects as ill-conditioned):
    PAMPC simulation vs the polynomial law and vs filtering w through T_y/w = q^-d B K/φ_c."""
    n = 120
    w = np.full(n, 0.3)
    off = offline_penalty(M_INT, cfg(variant=PenaltyVariant.OFFLINE), w)
    assert off.converged and np.max(off.lam) > 1e3  # adaptation did happen
    fixed = PAMPC(M_INT, cfg(variant=PenaltyVariant.FIXED, lam_fixed=tuple(off.lam)))
    y_p, u_p, steps = simulate_nominal(M_INT, fixed, w)
    assert all(st.converged for st in steps)  # the offline Λ meets the constraints every time
    polys = controller_polynomials(M_INT, HZ, off.lam, fixed.alpha)
    y_l, u_l = simulate_polynomial(M_INT, polys, w)
    assert np.max(np.abs(u_p - u_l)) <= 1e-9 * np.max(np.abs(u_p))
    phi = closed_loop_polynomial(M_INT, polys)
    y_tf = sps.lfilter(mul(M_INT.Bd, polys.K), phi, w)
    assert np.max(np.abs(y_p - y_tf)) <= 1e-9 * np.max(np.abs(y_p))
    an = analyse_closed_loop(M_INT, HZ, off.lam, fixed.alpha)
    assert an.stable == bool(np.all(np.abs(roots_in_z(phi)) < 1))
    # modulus margin vs a dense frequency sweep of L = q^-d B J/(A I)
    wn = np.linspace(1e-4, np.pi, 200001)
    _, L = sps.freqz(mul(M_INT.Bd, polys.J), mul(M_INT.A, polys.I), wn)
    assert an.modulus_margin == pytest.approx(np.min(np.abs(1 + L)), rel=1e-5)


# -- theorem 4.3.2: dead-beat ---------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_deadbeat_rule_reaches_reference_in_nb_samples(seed):
    rng = np.random.default_rng(seed)
    poles = rng.uniform(-0.8, 0.9, size=3)
    zeros = rng.uniform(-0.7, 0.7, size=1)
    A = np.real(np.poly(poles))
    B = np.concatenate([[0.0, 0.0], np.real(np.poly(zeros))])  # delay 2: q^-2 (1 - z q^-1)
    model = IOModel(A=A, B=B, Ts_s=1.0)
    hz = deadbeat_horizons(model)
    assert (hz.N1, hz.Nu, hz.N2) == (model.nb, model.na + 1, model.na + model.nb)
    ctl = PAMPC(model, PAMPCConfig(horizons=hz, u_min=-1e6, u_max=1e6, lam_init=1e-13, tau=0,
                                   variant=PenaltyVariant.FIXED, lam_fixed=(1e-13,) * hz.Nu))
    y, u, _ = simulate_nominal(model, ctl, np.ones(30))
    nbd = model.nb
    # y(t) computed with the first move at t = 0 reaches w = 1 at t = nb and stays there
    assert np.max(np.abs(y[nbd:] - 1.0)) < 1e-6
    assert np.max(np.abs(y[nbd - 1] - 1.0)) > 1e-3  # not earlier (it is the minimum time)
    with pytest.raises(ModelError, match="N2"):
        deadbeat_horizons(model, N2=model.na + model.nb - 1)


# -- section 4.3.1 filters and tunnelling -----------------------------------------------------
def test_disturbance_filters_have_the_designed_roots():
    m = with_disturbance_filter(M0, DisturbanceFilter.PLANT_INTEGRATOR, rho=0.6)
    assert np.allclose(np.sort_complex(roots_in_z(m.C)), np.full(M0.na, 0.6), atol=1e-3)
    assert np.allclose(m.D, mul(M0.A, DELTA))
    m2 = with_disturbance_filter(M0, DisturbanceFilter.INTEGRATOR)
    assert np.allclose(m2.D, DELTA) and np.allclose(m2.C, [1.0])
    with pytest.raises(ModelError, match="rho"):
        with_disturbance_filter(M0, DisturbanceFilter.PLANT_INTEGRATOR, rho=1.0)


def test_input_disturbance_estimate_exact_for_minimum_phase_model():
    model = IOModel(A=[1.0, -1.2, 0.5], B=[0.0, 0.4, 0.2], Ts_s=1.0)  # zero at -0.5
    model = with_disturbance_filter(model, DisturbanceFilter.PLANT_INTEGRATOR)
    ctl = PAMPC(model, PAMPCConfig(horizons=Horizons(1, 10, 3), u_min=-5, u_max=5, tau=2,
                                   tunnel=TunnelConfig(enabled=True)))
    d = np.where(np.arange(60) >= 20, 0.7, 0.0) + 0.1 * np.sin(np.arange(60) / 3.0)
    y = np.zeros(60)
    u = np.zeros(60)
    ud = np.zeros(60)
    for t in range(60):  # plant = model with an input disturbance
        y[t] = -model.A[1] * y[t - 1] - model.A[2] * y[t - 2] + model.B[1] * (u[t - 1] + d[t - 1]) + model.B[2] * (u[t - 2] + d[t - 2]) if t >= 2 else (model.B[1] * (u[0] + d[0]) if t == 1 else 0.0)
        st = ctl.step(y[t], 1.0)
        u[t], ud[t] = st.u, st.u_d
    # u_d(t) estimates d(t - δ), δ = 1
    assert np.max(np.abs(ud[2:] - d[1:-1])) < 1e-9


def test_tunnelling_keeps_plant_input_admissible_after_the_estimate_settles():
    n, k0 = 100, 15
    dist = np.where(np.arange(n) >= k0, (HI - LO) / 3, 0.0)
    w = 0.5  # u_ss = 2.54 V: the disturbance pushes the plant input over the upper bound
    base = cfg(variant=PenaltyVariant.OFFLINE)
    with_t = PAMPC(M_IMP, replace(base, tunnel=TunnelConfig(True, UnstableZeros.DC_GAIN)))
    _, u_w, st_w = plant_loop(with_t, w, n, dist)
    _, u_n, _ = plant_loop(PAMPC(M_IMP, base), w, n, dist)
    late = slice(k0 + 3, n)  # δ = 1 sample + 1 sample of the static-gain replacement of z = -9.6
    up_w, up_n = u_w + dist, u_n + dist
    assert np.all(up_w[late] <= HI + 1e-9) and np.all(up_w[late] >= LO - 1e-9)
    assert np.any(up_n[late] > HI + 1e-6)  # without tunnelling the plant input violates
    assert st_w[-1].u_d == pytest.approx((HI - LO) / 3, rel=1e-6)
    assert with_t.tunnel_filter.dropped_zeros.size == 1 and abs(with_t.tunnel_filter.dropped_zeros[0]) > 1


# -- bad input (acceptance 6) -------------------------------------------------------------------
def test_bad_input_names_the_parameter():
    with pytest.raises(ModelError, match="lam_init"):
        cfg(lam_init=0.0)
    with pytest.raises(ModelError, match="lam_init"):
        cfg(lam_init=-1.0)
    with pytest.raises(ModelError, match="lam_fixed"):
        cfg(variant=PenaltyVariant.FIXED, lam_fixed=(1.0, 0.0, 1.0, 1.0, 1.0))
    with pytest.raises(ModelError, match="Nu"):
        cfg(horizons=Horizons(N1=1, N2=4, Nu=5))
    with pytest.raises(ModelError, match="N1"):
        cfg(horizons=Horizons(N1=6, N2=5, Nu=1))
    with pytest.raises(ModelError, match="u_min"):
        PAMPCConfig(horizons=HZ, u_min=3.0, u_max=2.0)
    with pytest.raises(ModelError, match="B"):  # A/B unstable: the sampling zero at -9.6
        PAMPC(M0, cfg(tunnel=TunnelConfig(enabled=True)))
    with pytest.raises(ModelError, match="B has zeros"):
        input_disturbance_filter(M0, TunnelConfig(enabled=True, unstable_zeros=UnstableZeros.ERROR))


# -- issue 12: the literal rule by default, a frozen offline Λ refused ------------------------
def test_literal_penalty_limit_rule_is_the_default():
    assert cfg().rule is LimitRule.LITERAL
    G = step_matrix(M_INT, HZ)
    E = np.linspace(0.3, 0.5, HZ.n_pred)
    a = adapt_penalty(G.T @ G, G.T @ E, np.full(HZ.Nu, 1e-6), 0.0, np.full(HZ.Nu, LO), np.full(HZ.Nu, HI))
    b = adapt_penalty(G.T @ G, G.T @ E, np.full(HZ.Nu, 1e-6), 0.0, np.full(HZ.Nu, LO), np.full(HZ.Nu, HI),
                      rule=LimitRule.LITERAL)
    np.testing.assert_array_equal(a.lam, b.lam)


def test_offline_penalty_refuses_a_frozen_controller():
    """At w = 0.56 cm (u_ss = 2.84 V, just under u_max) the carried-over Λ of the first
    repetition has λ1 at the cap: the second repetition never moves the input and so needs
    no adaptation. That is a frozen controller, refused with the capped entries named."""
    n = 100
    w = np.full(n, 0.56)
    c = cfg(variant=PenaltyVariant.OFFLINE)
    off = offline_penalty(M_INT, c, w)
    assert not off.converged and off.frozen
    assert 1 in off.capped_entries and off.lam[0] >= c.lam_max
    assert "frozen" in off.reason and "λ1" in off.reason
    # second computation: the frozen Λ as a fixed controller really leaves u at 0 for ever
    _, u, _ = simulate_nominal(M_INT, PAMPC(M_INT, cfg(variant=PenaltyVariant.FIXED, lam_fixed=tuple(off.lam))), w)
    assert np.max(np.abs(u)) < 1e-6 * (HI - LO)
    # and a setting that moves is not refused
    ok = offline_penalty(M_INT, c, np.full(n, 0.3))
    assert ok.converged and not ok.frozen and ok.lam[0] < c.lam_max
