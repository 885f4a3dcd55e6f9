"""Margins, bandwidth and frequency responses against dense sweeps and closed-form cases."""

import math

import numpy as np
import pytest
from scipy import signal as sps
from scipy.optimize import minimize_scalar

from rtctl.control.linear.diophantine import closed_loop
from rtctl.control.linear.epsac import EPSACConfig, Horizons
from rtctl.control.linear.frequency import analyse, bandwidth, frequency_grid, frequency_response, stability_margins
from rtctl.control.linear.frequency_plots import plot_closed_loop
from rtctl.control.models.iomodel import IOModel
from rtctl.control.models.polynomial import mul
from rtctl.errors import ModelError

MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, C=[1], D=[1, -1], Ts_s=0.01)


def _sweep(num, den, n=400_001):
    """L on a uniform grid of ω in (0, π] rad/sample (Ts = 1)."""
    w = np.linspace(1e-7, math.pi, n)
    return w, frequency_response(num, den, w, 1.0)


def _abs_one_plus_l_rounding(num, den, w):
    """Bound on the rounding of |1 + N/D| evaluated at ω by Horner in complex arithmetic:
    |ΔN| <= γ Σ|N_k|, |ΔD| <= γ Σ|D_k| with γ = 2(n + 2)ε (n = the degree, z^-k rounded too),
    so |Δ(1 + L)| <= (γ Σ|N| + |L| γ Σ|D|)/|D| + 2ε(1 + |L|). On the MSD loops (Σ|N| + Σ|D|
    ≈ 10^3 |D|) that is a few 1e-12: a bare 1e-12 was below it."""
    N, D = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    eps = np.finfo(float).eps
    gamma = 2.0 * (max(N.size, D.size) + 2) * eps
    z = np.exp(-1j * w)
    dv = abs(np.polyval(D[::-1], z))
    L = abs(np.polyval(N[::-1], z)) / dv
    return (gamma * np.abs(N).sum() + L * gamma * np.abs(D).sum()) / dv + 2 * eps * (1 + L)


def _sweep_margins(num, den):
    """Margins read off a dense sweep: sign changes interpolated linearly, minimum on the grid."""
    w, L = _sweep(num, den)
    ok = np.isfinite(L)
    w, L = w[ok], L[ok]
    # phase crossovers: Im L changes sign with Re L < 0
    gms = []
    s = np.sign(L.imag)
    for i in np.flatnonzero(s[:-1] * s[1:] < 0):
        f = L.imag[i] / (L.imag[i] - L.imag[i + 1])
        val = L[i] + f * (L[i + 1] - L[i])
        if val.real < 0:
            gms.append(1.0 / abs(val.real))
    if L.real[-1] < 0 and abs(L.imag[-1]) < 1e-9 * abs(L[-1]):  # ω = π is always real
        gms.append(1.0 / abs(L.real[-1]))
    up = [g for g in gms if g > 1]
    gm = min(up) if up else math.inf
    # gain crossovers: |L| - 1 changes sign
    pms = []
    mag = np.abs(L) - 1
    for i in np.flatnonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0):
        f = mag[i] / (mag[i] - mag[i + 1])
        ph = np.angle(L[i]) + f * (np.angle(L[i + 1]) - np.angle(L[i]))
        pm = (math.degrees(ph) + 180.0 + 180.0) % 360.0 - 180.0
        pms.append(pm)
    pm = min(pms, key=abs) if pms else math.inf
    mm = float(np.abs(1 + L).min())
    return gm, pm, mm


def _random_loops():
    """EPSAC loops on random models (with integrators, noise filters, delays) plus the MSD."""
    rng = np.random.default_rng(1)
    loops = []
    for pen, lam, hz in (("none", 0.0, (1, 8, 1)), ("increment", 0.1, (1, 8, 1)), ("increment", 0.01, (2, 15, 3))):
        loops.append(closed_loop(MSD, EPSACConfig(horizons=Horizons(*hz), penalty=pen, lam=lam)))
    while len(loops) < 10:
        na = int(rng.integers(1, 4))
        roots = rng.uniform(0.3, 0.95, na) * np.exp(1j * rng.uniform(0, np.pi, na))
        A = np.real(np.poly(np.concatenate([roots, np.conj(roots)])))
        B = np.concatenate([[0.0], rng.normal(size=int(rng.integers(1, 3)))])
        C = np.real(np.poly(rng.uniform(-0.7, 0.7, int(rng.integers(0, 3)))))
        D = mul([1, -1], np.real(np.poly(rng.uniform(-0.9, 0.9, int(rng.integers(0, 2))))))
        m = IOModel(A=A, B=B, C=C, D=D, delay=int(rng.integers(0, 3)), Ts_s=0.05)
        d = m.delay
        cfg = EPSACConfig(horizons=Horizons(d + 1, d + int(rng.integers(5, 20)), int(rng.integers(1, 3))),
                          penalty="increment", lam=float(10 ** rng.uniform(-2, 0)), ref_alpha=float(rng.uniform(0, 0.8)))
        cl = closed_loop(m, cfg)
        if cl.stable:
            loops.append(cl)
    return loops


LOOPS = _random_loops()


@pytest.mark.parametrize("i", range(len(LOOPS)))
def test_margins_equal_dense_sweep(i):
    cl = LOOPS[i]
    num, den = cl.loop
    m = stability_margins(num, den, 1.0)
    gm, pm, mm = _sweep_margins(num, den)
    if math.isfinite(gm):
        assert m.gain_margin == pytest.approx(gm, rel=1e-6)
    else:
        assert not math.isfinite(m.gain_margin)
    if math.isfinite(pm):
        assert m.phase_margin_deg == pytest.approx(pm, abs=1e-4)
    else:
        assert not math.isfinite(m.phase_margin_deg)
    assert m.modulus_margin == pytest.approx(mm, rel=1e-7)
    # the analytic minimum is never above the grid's, nor above a local refinement of the grid's
    # minimum on the exact function, beyond the rounding of the two evaluations of |1 + L|
    w, L = _sweep(num, den)
    w_grid = w[np.nanargmin(np.abs(1 + L))]
    w_mm = m.modulus_freq_rad_s
    tol = _abs_one_plus_l_rounding(num, den, w_mm) + _abs_one_plus_l_rounding(num, den, w_grid)
    assert m.modulus_margin <= mm + tol, (m.modulus_margin - mm, tol)
    f = lambda w: float(np.abs(1 + frequency_response(num, den, [w], 1.0))[0])  # noqa: E731
    step = math.pi / 400_000
    ref = minimize_scalar(f, bounds=(max(w_grid - step, 0.0), min(w_grid + step, math.pi)), method="bounded",
                          options={"xatol": 1e-14})
    tol = _abs_one_plus_l_rounding(num, den, w_mm) + _abs_one_plus_l_rounding(num, den, ref.x)
    assert m.modulus_margin <= min(ref.fun, f(w_grid)) + tol, (m.modulus_margin - ref.fun, tol)
    # modulus margin = 1 / max|S| with S = T_y/n = A I/φ_c (eq. 2.20), another transfer function
    w, S = _sweep(*cl.T_yn)
    assert m.modulus_margin == pytest.approx(1.0 / np.abs(S[np.isfinite(S)]).max(), rel=1e-7)


@pytest.mark.parametrize("i", range(len(LOOPS)))
def test_bandwidth_equals_dense_sweep(i):
    cl = LOOPS[i]
    for tf in (cl.T_yr, cl.T_yw):
        b = bandwidth(*tf, 1.0)
        w, T = _sweep(*tf)
        level = abs(frequency_response(*tf, [0.0], 1.0)[0]) / math.sqrt(2)
        below = np.flatnonzero(np.abs(T) < level)
        if below.size == 0:
            assert b == math.inf
            continue
        j = below[0]
        wf = np.linspace(w[j - 1], w[j], 10_001)  # refine the bracketing grid cell by a second sweep
        Tf = np.abs(frequency_response(*tf, wf, 1.0))
        i = np.flatnonzero(Tf < level)[0]
        f = (Tf[i - 1] - level) / (Tf[i - 1] - Tf[i])
        assert b == pytest.approx(wf[i - 1] + f * (wf[i] - wf[i - 1]), rel=1e-7)


def test_frequency_response_matches_scipy_freqz():
    rng = np.random.default_rng(3)
    num, den = rng.normal(size=4), np.concatenate([[1.0], 0.3 * rng.normal(size=3)])
    Ts = 0.02
    w = frequency_grid(Ts, 500)
    _, h = sps.freqz(num, den, worN=w * Ts)
    np.testing.assert_allclose(frequency_response(num, den, w, Ts), h, rtol=1e-12, atol=1e-12)


def test_closed_form_margins_of_a_gain_and_delay():
    """L = k q^-1: phase -ω, crossover at ω = π with GM = 1/k; |1 + L| >= 1 - k at ω = π."""
    for k in (0.3, 0.8):
        m = stability_margins([0.0, k], [1.0], 0.1)
        assert m.gain_margin == pytest.approx(1 / k, rel=1e-12)
        assert m.phase_crossover_rad_s == pytest.approx(math.pi / 0.1, rel=1e-12)
        assert m.modulus_margin == pytest.approx(1 - k, rel=1e-12)
        assert m.phase_margin_deg == math.inf  # |L| < 1 everywhere
    # L = 0.8 q^-1 / (1 - 0.5 q^-1): |L| = 1 where |1 - 0.5 e^{-jω}|² = 1.25 - cos ω = 0.64
    m = stability_margins([0.0, 0.8], [1.0, -0.5], 1.0)
    w_gc = math.acos(1.25 - 0.64)
    L = 0.8 * np.exp(-1j * w_gc) / (1 - 0.5 * np.exp(-1j * w_gc))
    assert abs(abs(L) - 1) < 1e-12
    assert m.gain_crossover_rad_s == pytest.approx(w_gc, rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(math.degrees(np.angle(L)) + 180, abs=1e-7)
    # phase crossover at ω = π: L(π) = -0.8/1.5
    assert m.gain_margin == pytest.approx(1.5 / 0.8, rel=1e-12)


def test_conditionally_stable_loop_reports_lower_gain_margin():
    # L = k (1 + 0.5 q^-1)^2 q^-1 / (1 - 1.5 q^-1 + 0.7 q^-2): two phase crossovers for a suitable k
    num, den = mul([0, 1.0], [1, 0.5], [1, 0.5]), np.array([1, -1.5, 0.7])
    m = stability_margins(num, den, 1.0)
    w, L = _sweep(num, den)
    s = np.sign(L.imag)
    idx = [i for i in np.flatnonzero(s[:-1] * s[1:] < 0) if L.real[i] < 0]
    gms = sorted(1 / abs(L.real[i]) for i in idx)
    assert len(m.phase_crossovers_rad_s) >= len(idx)
    lows = [g for g in gms if g < 1]
    if lows:
        assert m.gain_margin_lower == pytest.approx(max(lows), rel=1e-3)


def test_msd_default_controller_analysis_is_consistent():
    cfg = EPSACConfig(horizons=Horizons(1, 8, 1))
    cl = closed_loop(MSD, cfg)
    a = analyse(cl)
    assert a.stable and a.max_pole_modulus < 1
    assert a.margins.gain_margin > 1 and 0 < a.margins.phase_margin_deg < 180
    # |L(gain crossover)| = 1 and ∠L(phase crossover) = -180°
    Ts = MSD.Ts_s
    Lgc = frequency_response(*cl.loop, [a.margins.gain_crossover_rad_s], Ts)[0]
    Lpc = frequency_response(*cl.loop, [a.margins.phase_crossover_rad_s], Ts)[0]
    assert abs(abs(Lgc) - 1) < 1e-9 and abs(Lpc.imag) < 1e-9 and Lpc.real < 0
    # bandwidth: |T_y/r| = |T(1)|/√2 there
    T = frequency_response(*cl.T_yr, [a.bandwidth_rad_s, 0.0], Ts)
    assert abs(abs(T[0]) - abs(T[1]) / math.sqrt(2)) < 1e-9


def test_bad_input():
    with pytest.raises(ModelError, match="Ts_s"):
        stability_margins([0, 1], [1], 0.0)
    with pytest.raises(ModelError, match="num"):
        frequency_response([np.nan], [1], [1.0], 1.0)
    with pytest.raises(ModelError, match="zero"):
        stability_margins([0.0, 0.0], [1, -0.5], 1.0)
    with pytest.raises(ModelError, match="DC"):
        bandwidth([0, 1], [1, -1], 1.0)  # pole at z = 1
    with pytest.raises(ModelError, match="drop_db"):
        bandwidth([0, 1], [1, -0.5], 1.0, drop_db=0)


def test_plots_are_written(tmp_path):
    cl = closed_loop(MSD, EPSACConfig(horizons=Horizons(1, 8, 1), penalty="increment", lam=0.1))
    paths = plot_closed_loop(cl, tmp_path, "msd")
    assert [p.name for p in paths] == ["msd_bode.png", "msd_nyquist.png", "msd_sensitivity.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
