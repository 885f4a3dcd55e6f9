"""Linear identification numerics (rtctl.control.ident.sysid): each estimator against a known
system and against the others."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal as sps

from rtctl.control.ident import sysid
from rtctl.control.models.iomodel import IOModel
from rtctl.errors import ModelError

TRUE = IOModel(A=[1.0, -2.736, 2.515, -0.7764], B=[0.0, 0.234], delay=1, Ts_s=1e-3)  # (5.33)
TRUE2 = IOModel(A=[1.0, -1.5, 0.7], B=[0.0, 0.5, 0.25], delay=2, Ts_s=0.01)  # nb = 2, nk = 3


def coeffs(m: IOModel, nb: int, nk: int) -> np.ndarray:
    return np.r_[m.A[1:], m.Bd[nk : nk + nb]]


def test_multisine_is_periodic_with_energy_on_the_chosen_bins_only():
    N = 512
    bins = sysid.excited_bins(N, 1e-3, 2.0, 100.0)
    u = sysid.multisine(N, bins, 0.3, n_periods=3, seed=4)
    assert u.size == 3 * N and np.allclose(u[:N], u[N : 2 * N]) and np.allclose(u[:N], u[2 * N :])
    assert np.sqrt(np.mean(u**2)) == pytest.approx(0.3)
    U = np.abs(np.fft.rfft(u[:N]))
    off = np.ones(U.size, bool)
    off[bins] = False
    assert np.max(U[off]) < 1e-9 * np.max(U) and np.allclose(U[bins], U[bins][0])
    assert np.array_equal(u, sysid.multisine(N, bins, 0.3, n_periods=3, seed=4))
    with pytest.raises(ModelError, match="Nyquist"):
        sysid.excited_bins(N, 1e-3, 1.0, 600.0)


@pytest.mark.parametrize("model,nb,nk", [(TRUE, 1, 2), (TRUE2, 2, 3)])
def test_arx_least_squares_recovers_a_known_arx_system_exactly(model, nb, nk):
    rng = np.random.default_rng(0)
    u = rng.normal(size=3000)
    y = sps.lfilter(model.Bd, model.A, u)
    fit = sysid.arx_fit(u, y, model.na, nb, nk, Ts_s=model.Ts_s)
    assert np.max(np.abs(coeffs(fit.model, nb, nk) - coeffs(model, nb, nk))) < 1e-9
    assert fit.model.delay == model.delay and fit.residual_rms < 1e-9
    # second computation: Levy's frequency-domain fit on the exact FRF, and the output-error fit
    w = np.linspace(0.01, 3.0, 200)
    G = sysid.model_frf(model, w)
    lev = sysid.levy_fit(G, w, model.na, nb, nk, Ts_s=model.Ts_s)
    assert np.max(np.abs(coeffs(lev, nb, nk) - coeffs(model, nb, nk))) < 1e-9
    start = IOModel(A=model.A * np.r_[1.0, np.full(model.na, 0.999)], B=model.B * 1.05, delay=model.delay, Ts_s=model.Ts_s)
    oe = sysid.oe_frf_fit(G, w, model.na, nb, nk, Ts_s=model.Ts_s, init=start)
    assert np.max(np.abs(coeffs(oe, nb, nk) - coeffs(model, nb, nk))) < 1e-8


def test_periodic_arx_on_cleaned_lines_equals_levy_on_noisy_data():
    """Parseval: time-domain LS on the excited lines only = frequency-domain LS (Levy)."""
    N = 1024
    bins = sysid.excited_bins(N, 1e-3, 1.0, 120.0)
    u = sysid.multisine(N, bins, 0.01, n_periods=5, seed=2)
    y = sps.lfilter(TRUE.Bd, TRUE.A, u) + np.random.default_rng(3).normal(0, 0.02, u.size)
    ua, _ = sysid.period_average(u, N, 1)
    ya, noise = sysid.period_average(y, N, 1)
    assert noise == pytest.approx(0.02, rel=0.1)
    yc = sysid.clean_periodic(ya, bins)
    arx = sysid.arx_fit(ua - ua.mean(), yc - yc.mean(), 3, 1, 2, Ts_s=1e-3, periodic=True)  # DC line removed too
    lev = sysid.levy_fit(sysid.frf_periodic(ua, ya, bins), 2 * np.pi * bins / N, 3, 1, 2, Ts_s=1e-3)
    assert np.max(np.abs(coeffs(arx.model, 1, 2) - coeffs(lev, 1, 2))) < 1e-9
    # and the FRF at the excited bins of noise-free periodic data is the model's
    yf = sps.lfilter(TRUE.Bd, TRUE.A, u)
    G = sysid.frf_periodic(sysid.period_average(u, N, 2)[0], sysid.period_average(yf, N, 2)[0], bins)
    assert np.max(np.abs(G - sysid.model_frf(TRUE, 2 * np.pi * bins / N))) < 1e-6 * np.max(np.abs(G))


def test_compare_models_matches_poles_and_reports_relative_errors():
    same = sysid.compare_models(TRUE, TRUE)
    assert same.max_pole_rel_err_z == 0.0 and same.dc_gain_rel_err == 0.0
    assert same.ref_dc_gain == pytest.approx(0.234 / (1 - 2.736 + 2.515 - 0.7764))
    p = np.roots(TRUE.A)
    moved = p * np.array([1.01 if abs(x.imag) < 1e-12 else 1.0 for x in p])
    other = IOModel(A=np.real(np.poly(moved)), B=TRUE.B, delay=1, Ts_s=1e-3)
    c = sysid.compare_models(other, TRUE)
    real = int(np.argmin(np.abs(c.ref_poles.imag)))
    assert c.pole_rel_err_z[real] == pytest.approx(0.01, rel=1e-6)
    assert np.allclose(np.delete(c.pole_rel_err_z, real), 0.0, atol=1e-9)
    s_ref = np.log(c.ref_poles[real]) / 1e-3
    assert c.pole_rel_err_s[real] == pytest.approx(abs(np.log(1.01) / 1e-3) / abs(s_ref), rel=1e-6)
    with pytest.raises(ModelError, match="compare like with like"):
        sysid.compare_models(TRUE2, TRUE)


def test_fit_figures():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert sysid.nrmse(y, y) == 0.0 and sysid.vaf(y, y) == 100.0
    assert sysid.nrmse(y, np.full(4, y.mean())) == pytest.approx(1.0)
    assert sysid.vaf(y, y + 1.0) == pytest.approx(100.0)  # VAF ignores an offset, NRMSE does not
    assert sysid.nrmse(y, y + 1.0) > 0.5


def test_bad_input_is_named():
    with pytest.raises(ModelError, match="same length"):
        sysid.arx_fit(np.zeros(10), np.zeros(11), 1, 1, 1, Ts_s=1.0)
    with pytest.raises(ModelError, match="finite"):
        sysid.arx_fit(np.r_[np.nan, np.zeros(99)], np.zeros(100), 1, 1, 1, Ts_s=1.0)
    with pytest.raises(ModelError, match="nk must be"):
        sysid.arx_fit(np.zeros(100), np.zeros(100), 1, 1, 0, Ts_s=1.0)
