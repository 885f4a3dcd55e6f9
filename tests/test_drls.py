"""Distributed RLS (section 6.2.2): against batch weighted least squares, the distributed
sequence on a coupled regression, the windup/NaN guards and bad settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plants.hydrostat import HydrostatParams

from rtctl.apps.hydrostat.reduced_model import HydrostatModel
from rtctl.control.distributed.drls import RLS, DistributedRLS, RLSConfig, one_step_regressor
from rtctl.errors import ModelError


def test_rls_equals_weighted_batch_least_squares_with_its_prior():
    rng = np.random.default_rng(0)
    theta_true = np.array([0.7, -1.2])
    lam, P0 = 0.97, 10.0
    rls = RLS(np.zeros(2), RLSConfig(forgetting=lam, P0=P0, P_max=1e9))
    Phi, y = [], []
    for _ in range(60):
        phi = rng.normal(size=2)
        yk = phi @ theta_true + 0.05 * rng.normal()
        rls.update(phi, yk - phi @ rls.theta)
        Phi.append(phi)
        y.append(yk)
    # minimiser of Σ λ^(n−k) (y_k − φ_kᵀθ)² + λ^n θᵀθ / P0 (the prior the initial P encodes)
    n = len(y)
    wts = lam ** np.arange(n - 1, -1, -1)
    A = np.vstack([np.sqrt(wts)[:, None] * np.array(Phi), math.sqrt(lam**n / P0) * np.eye(2)])
    b = np.concatenate([np.sqrt(wts) * np.array(y), np.zeros(2)])
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    assert np.allclose(rls.theta, ref, atol=1e-9)
    assert np.allclose(rls.theta, theta_true, atol=0.05)


def test_distributed_sequence_converges_on_a_coupled_regression():
    """y_i = φ_iᵀ θ_i + φ_{i−}ᵀ θ_{i−} (6.14): each agent updates its block only."""
    rng = np.random.default_rng(1)
    theta_true = np.array([0.55, 0.55, 2.0])
    blocks = [slice(0, 1), slice(1, 3)]
    drls = DistributedRLS(blocks, [1.9, 1.9, 0.0], RLSConfig(forgetting=0.99, P0=10.0))
    for _ in range(400):
        Phi = rng.normal(size=(2, 3))
        y = Phi @ theta_true + 0.01 * rng.normal(size=2)
        drls.step(y, Phi)
    assert np.allclose(drls.theta, theta_true, atol=0.02)


def test_covariance_windup_is_capped_and_reported():
    rls = RLS([1.9], RLSConfig(forgetting=0.5, P0=1.0, P_max=50.0, theta_min=0.01, theta_max=20.0))
    for _ in range(100):  # no excitation: P would grow like 2^k
        st = rls.update([0.0], 0.3)
    assert st.cov_limited and np.trace(rls.P) <= 50.0 + 1e-9 and rls.counts["cov_limited"] >= 90
    assert rls.theta == pytest.approx([1.9])  # nothing learned from nothing
    # the next informative sample with a blown-up P makes a big jump: the projection bounds it
    st = rls.update([1.0], 1e6)
    assert st.projected and rls.theta[0] == 20.0 and np.all(np.isfinite(rls.P))


def test_non_finite_data_are_rejected_and_counted():
    rls = RLS([0.5])
    before = rls.theta.copy()
    assert rls.update([math.nan], 1.0).rejected
    assert rls.update([1.0], math.inf).rejected
    assert np.all(rls.theta == before) and rls.counts["rejected"] == 2


def test_bad_rls_settings_are_rejected():
    with pytest.raises(ModelError, match="forgetting factor must be in"):
        RLSConfig(forgetting=1.5)
    with pytest.raises(ModelError, match="forgetting factor must be in"):
        RLSConfig(forgetting=0.0)
    with pytest.raises(ModelError, match="P_max"):
        RLSConfig(P0=10.0, P_max=1.0)


def test_one_step_regressor_is_the_models_sensitivity_to_damping():
    m = HydrostatModel(HydrostatParams())
    z, u, d = m.x0, np.array([40.0, 40.0]), m.d0
    th = np.array([0.55, 0.55])
    yhat, phi = one_step_regressor(m, z, u, d, th, 0, [0, 1])
    assert yhat == pytest.approx(m.output(m.advance(z, u, d, th))[0])
    # central differences of the full model as a second computation
    for p in (0, 1):
        e = np.zeros(2)
        e[p] = 1e-4
        fd = (m.output(m.advance(z, u, d, th + e))[0] - m.output(m.advance(z, u, d, th - e))[0]) / 2e-4
        assert phi[p] == pytest.approx(fd, rel=1e-3)
    assert phi[0] < 0 and abs(phi[1]) < abs(phi[0])  # own damping slows its own motor most
