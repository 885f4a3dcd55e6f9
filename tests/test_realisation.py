"""Acceptance 2: state-space realisations reproduce the polynomial model (max error <= 1e-9)."""

import numpy as np
import pytest

from rtctl.control.models.iomodel import IOModel, MIMOIOModel
from rtctl.control.models.realisation import realise, realise_mimo, state_bounds
from rtctl.errors import ModelError


def _random_monic(rng, n, radius=0.9):
    """Monic polynomial with random roots inside |z| < radius."""
    roots = []
    while len(roots) < n:
        if n - len(roots) >= 2 and rng.random() < 0.5:
            r, th = radius * rng.random(), np.pi * rng.random()
            roots += [r * np.exp(1j * th), r * np.exp(-1j * th)]
        else:
            roots.append(radius * (2 * rng.random() - 1))
    return np.real(np.poly(roots))


def _x0_for(real, e0):
    """State at t=0 for a run from rest whose first innovation is e(0)."""
    x0 = np.zeros(real.n_states)
    if "n" in real.blocks:
        x0[real.blocks["n"].start] = e0
    if "e" in real.blocks:
        x0[real.blocks["e"].start] = e0
    return x0


@pytest.mark.parametrize("seed", range(8))
def test_siso_with_noise_model_matches_polynomial_simulation(seed):
    rng = np.random.default_rng(seed)
    na, nb, nc, nd = rng.integers(1, 4, size=4)
    model = IOModel(
        A=_random_monic(rng, na), B=np.concatenate([[0.0], rng.normal(size=nb)]),
        C=_random_monic(rng, nc, 0.8), D=_random_monic(rng, nd, 0.95), delay=int(rng.integers(0, 3)),
    )
    real = realise(model)
    T = 300
    u, e = rng.normal(size=T), rng.normal(size=T)
    y, yhat, n = model.simulate(u, e)
    w = np.concatenate([e[1:], [0.0]])  # the state equation's noise input is e(t+1)
    y_ss, x = real.simulate(u, w, x0=_x0_for(real, e[0]))
    assert np.max(np.abs(y_ss[:, 0] - y)) <= 1e-9
    # the blocks hold what their names say
    assert np.max(np.abs(x[:, real.blocks["yhat"].start] - yhat)) <= 1e-9
    assert np.max(np.abs(x[:, real.blocks["n"].start] - n)) <= 1e-9


def test_integrating_disturbance_lemma_2_4_1():
    rng = np.random.default_rng(11)
    model = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, D=[1, -1])
    real = realise(model)
    assert "e" not in real.blocks and real.kind.startswith("autoregressive")
    u, e = rng.normal(size=200), 0.1 * rng.normal(size=200)
    y, _, _ = model.simulate(u, e)
    y_ss, _ = real.simulate(u, np.concatenate([e[1:], [0.0]]), x0=_x0_for(real, e[0]))
    assert np.max(np.abs(y_ss[:, 0] - y)) <= 1e-9


def test_nominal_msd_matches_thesis_eq_3_26():
    model = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1)
    real = realise(model, disturbance=False)
    np.testing.assert_array_equal(real.A, [[1.902, -0.9264, 0.0545], [1, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(real.B[:, 0], [0, 0, 1])
    lo, hi = state_bounds(real, y=(-2, 2), u=(-1, 1))
    np.testing.assert_array_equal(hi, [2, 2, 1])
    rng = np.random.default_rng(3)
    u = rng.normal(size=100)
    y_ss, _ = real.simulate(u)
    assert np.max(np.abs(y_ss[:, 0] - model.simulate(u)[0])) <= 1e-12


@pytest.mark.parametrize("seed", range(4))
def test_mimo_2x2_matches_direct_recursion(seed):
    rng = np.random.default_rng(100 + seed)
    ny = nu = 2
    na, nb, nc = 2, 3, 1
    AD = np.zeros((na + 1, ny, ny))
    AD[0] = np.eye(ny)
    AD[1] = 0.3 * rng.normal(size=(ny, ny))
    AD[2] = 0.1 * rng.normal(size=(ny, ny))
    B = np.zeros((nb + 1, ny, nu))
    B[1:] = rng.normal(size=(nb, ny, nu))
    C = np.zeros((nc + 1, ny, ny))
    C[0] = np.eye(ny)
    C[1] = 0.4 * rng.normal(size=(ny, ny))
    model = MIMOIOModel(AD=AD, B=B, C=C)
    real = realise_mimo(model)
    T = 150
    u, e = rng.normal(size=(T, nu)), rng.normal(size=(T, ny))
    y, _, _ = model.simulate(u, e)
    x0 = np.zeros(real.n_states)
    x0[real.blocks["n"].start : real.blocks["n"].start + ny] = e[0]
    x0[real.blocks["e"].start : real.blocks["e"].start + ny] = e[0]
    w = np.vstack([e[1:], np.zeros((1, ny))])
    y_ss, _ = real.simulate(u, w, x0=x0)
    scale = max(1.0, np.max(np.abs(y)))
    assert np.max(np.abs(y_ss - y)) <= 1e-9 * scale
    lo, hi = state_bounds(real, y=([-1, -2], [1, 2]), u=(-3, 3))
    np.testing.assert_array_equal(hi[real.blocks["yhat"]], [1, 2, 1, 2])


def test_bad_models_are_rejected_with_the_parameter_named():
    with pytest.raises(ModelError, match="B\\[0\\]"):
        IOModel(A=[1, -0.5], B=[1.0, 0.2])
    with pytest.raises(ModelError, match="monic"):
        IOModel(A=[2, -0.5], B=[0, 1])
    with pytest.raises(ModelError, match="delay"):
        IOModel(A=[1, -0.5], B=[0, 1], delay=-1)
    real = realise(IOModel(A=[1, -0.5], B=[0, 1]), disturbance=False)
    with pytest.raises(ModelError, match="'e' block"):
        state_bounds(real, e=(-1, 1))
