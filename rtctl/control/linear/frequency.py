"""Frequency-domain analysis of discrete-time loops (pure numerics, no plotting).

Transfer functions are fractions (num, den) of polynomials in q^-1 (``rtctl.control.models.polynomial``)
evaluated on the unit circle q = e^{jωTs}. Margins and bandwidth are computed analytically:
on the unit circle |P(e^{-jω})|², Re and Im of P(e^{-jω}) Q(e^{jω}) are cosine/sine series in ω,
i.e. Chebyshev series in x = cos ω, so crossovers and stationary points are the real roots in
[-1, 1] of Chebyshev polynomials (``numpy.polynomial.chebyshev.chebroots``), polished by
bracketing on the exact function. The tests check every figure against a dense sweep.

* :func:`frequency_response` — values of num/den on a frequency grid.
* :func:`stability_margins` — gain margin (phase crossovers), phase margin (gain
  crossovers), modulus margin min_ω |1 + L| and where they occur.
* :func:`bandwidth` — the first frequency where |T| drops ``drop_db`` below |T(1)|.
* :func:`analyse` — all of the above for a :class:`rtctl.control.linear.diophantine.ClosedLoop`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as cheb
from scipy.optimize import brentq

from rtctl.control.models.polynomial import add
from rtctl.errors import ModelError

__all__ = [
    "frequency_response",
    "frequency_grid",
    "Margins",
    "stability_margins",
    "bandwidth",
    "HALF_POWER_DB",
    "LoopAnalysis",
    "analyse",
]


def _check_ts(Ts_s: float) -> float:
    if not (isinstance(Ts_s, (int, float)) and Ts_s > 0 and math.isfinite(Ts_s)):
        raise ModelError(f"Ts_s must be a positive finite sampling time, got {Ts_s}")
    return float(Ts_s)


def _poly(p, name: str) -> np.ndarray:
    p = np.atleast_1d(np.asarray(p, dtype=float))
    if p.ndim != 1 or p.size == 0 or not np.all(np.isfinite(p)):
        raise ModelError(f"{name} must be a non-empty finite 1-D coefficient array in q^-1")
    return p


def _eval(p: np.ndarray, w: np.ndarray) -> np.ndarray:
    """P(e^{-jω}) for ω in rad/sample."""
    zinv = np.exp(-1j * np.asarray(w, dtype=float))
    return np.polyval(p[::-1], zinv)


def frequency_response(num, den, omega_rad_s, Ts_s: float) -> np.ndarray:
    """num/den at q = e^{jωTs} for each ω in ``omega_rad_s`` (complex array; inf at poles)."""
    Ts = _check_ts(Ts_s)
    num, den = _poly(num, "num"), _poly(den, "den")
    w = np.asarray(omega_rad_s, dtype=float) * Ts
    N, D = _eval(num, w), _eval(den, w)
    with np.errstate(divide="ignore", invalid="ignore"):
        return N / D


def frequency_grid(Ts_s: float, n: int = 2000, decades: float = 4.0) -> np.ndarray:
    """Log-spaced grid in rad/s from Nyquist·10^-decades to the Nyquist frequency π/Ts."""
    Ts = _check_ts(Ts_s)
    if n < 2:
        raise ModelError(f"n must be >= 2 grid points, got {n}")
    wN = math.pi / Ts
    return np.logspace(math.log10(wN) - decades, math.log10(wN), n)


# --- Chebyshev (x = cos ω) series of unit-circle quantities --------------------------------
def _corr(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, int]:
    """c_m = Σ_i a_i b_{i-m}, m = -(nb)..na: a(e^{-jω}) conj(b(e^{-jω})) = Σ_m c_m e^{-jmω}."""
    c = np.correlate(a, b, mode="full")  # index l -> m = l - (len(b) - 1)
    return c, len(b) - 1


def _cos_series(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Chebyshev-T coefficients of Re[a(e^{-jω}) conj b(e^{-jω})] in x = cos ω."""
    c, off = _corr(a, b)
    mmax = max(len(a), len(b)) - 1
    out = np.zeros(mmax + 1)
    for l, v in enumerate(c):
        out[abs(l - off)] += v
    # cos(mω) = T_m(x); c_m + c_-m for m > 0, c_0 once
    return out


def _sin_series_over_sin(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Chebyshev-T coefficients of Im[a conj b] / (-sin ω) = Σ_{m>0} (c_m - c_-m) U_{m-1}(x)."""
    c, off = _corr(a, b)
    mmax = max(len(a), len(b)) - 1
    s = np.zeros(mmax + 1)  # s_m = c_m - c_{-m}
    for l, v in enumerate(c):
        m = l - off
        if m > 0:
            s[m] += v
        elif m < 0:
            s[-m] -= v
    return _u_to_t({m - 1: s[m] for m in range(1, mmax + 1)}, mmax)


def _u_to_t(u_coeffs: dict, size: int) -> np.ndarray:
    """Σ_n a_n U_n(x) as Chebyshev-T coefficients (U_n = 2Σ_{j≡n mod 2, 0<j<=n} T_j + [n even])."""
    out = np.zeros(max(size, 1))
    for n, a in u_coeffs.items():
        if a == 0.0:
            continue
        for j in range(n % 2, n + 1, 2):
            out[j] += a * (1.0 if j == 0 else 2.0)
    return out


def _deriv_over_sin(p_t: np.ndarray) -> np.ndarray:
    """For P(ω) = Σ p_m T_m(cos ω): dP/dω = -sin ω Σ m p_m U_{m-1}(x); returns that Σ in T basis."""
    return _u_to_t({m - 1: m * p_t[m] for m in range(1, p_t.size)}, p_t.size)


def _roots_in_unit_interval(c_t: np.ndarray, imag_tol: float = 1e-6) -> np.ndarray:
    """Real roots in [-1, 1] of a Chebyshev-T series (as ω = arccos x in [0, π])."""
    c_t = np.asarray(c_t, dtype=float)
    scale = np.abs(c_t).max(initial=0.0)
    if scale == 0.0:
        return np.zeros(0)
    c_t = cheb.chebtrim(c_t / scale, 1e-13)
    if c_t.size <= 1:
        return np.zeros(0)
    r = cheb.chebroots(c_t)
    keep = r[(np.abs(r.imag) <= imag_tol) & (np.abs(r.real) <= 1.0 + 1e-9)].real
    return np.sort(np.arccos(np.clip(keep, -1.0, 1.0)))


def _polish(f, w: float, width: float = 1e-4) -> float:
    """Refine a root of the real function f(ω) near w by bracketing (keep w if no sign change)."""
    lo, hi = max(w - width, 0.0), min(w + width, math.pi)
    try:
        flo, fhi = f(lo), f(hi)
        if np.isfinite(flo) and np.isfinite(fhi) and flo * fhi < 0:
            return float(brentq(f, lo, hi, xtol=1e-14, rtol=1e-14, maxiter=200))
    except (ValueError, RuntimeError):
        pass
    return float(w)


@dataclass(frozen=True)
class Margins:
    """Stability margins of a loop L = num/den under unit negative feedback.

    ``gain_margin``: smallest gain factor > 1 at a phase crossover (∞ if none), with
    ``phase_crossover_rad_s``; ``gain_margin_lower``: largest factor < 1 (a conditionally
    stable loop destabilises when the gain drops below it; 0 if none).
    ``phase_margin_deg``: 180° + ∠L at the gain crossover with the smallest |margin|
    (∞ if |L| never crosses 1). ``modulus_margin``: min_ω |1 + L(e^{jωTs})| (the distance of
    the Nyquist curve to -1), at ``modulus_freq_rad_s``. All crossovers are listed.
    """

    gain_margin: float
    gain_margin_db: float
    phase_crossover_rad_s: float
    gain_margin_lower: float
    phase_margin_deg: float
    gain_crossover_rad_s: float
    modulus_margin: float
    modulus_freq_rad_s: float
    phase_crossovers_rad_s: tuple
    gain_crossovers_rad_s: tuple

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def stability_margins(num, den, Ts_s: float) -> Margins:
    """Gain, phase and modulus margins of the discrete loop L = num/den (q^-1 polynomials)."""
    Ts = _check_ts(Ts_s)
    N, D = _poly(num, "num"), _poly(den, "den")
    if not np.any(N != 0):
        raise ModelError("loop numerator is identically zero: no margins to compute")

    def L(w):
        with np.errstate(divide="ignore", invalid="ignore"):
            return _eval(N, np.atleast_1d(w)) / _eval(D, np.atleast_1d(w))

    # phase crossovers: Im(N conj D) = 0 with Re(N conj D) < 0; sin ω = 0 gives ω = 0, π
    im_t = _sin_series_over_sin(N, D)
    im_f = lambda w: float(np.imag(_eval(N, [w]) * np.conj(_eval(D, [w])))[0])  # noqa: E731
    cand = [0.0, math.pi] + [_polish(im_f, w) for w in _roots_in_unit_interval(im_t)]
    pcs = []
    for w in cand:
        val = L(w)[0]
        if np.isfinite(val) and val.real < 0 and abs(val.imag) <= 1e-6 * max(abs(val), 1e-300):
            pcs.append((w, 1.0 / abs(val)))
    pcs = sorted(set(pcs))
    up = [(g, w) for w, g in pcs if g > 1.0]
    low = [(g, w) for w, g in pcs if g < 1.0]
    gm, w_pc = min(up) if up else (math.inf, math.nan)
    gm_low = max(low)[0] if low else 0.0
    # gain crossovers: |N|² - |D|² = 0
    mag_t = add(_cos_series(N, N), -_cos_series(D, D))
    mag_f = lambda w: float(abs(_eval(N, [w])[0]) ** 2 - abs(_eval(D, [w])[0]) ** 2)  # noqa: E731
    gcs = sorted({_polish(mag_f, w) for w in _roots_in_unit_interval(mag_t)})
    pms = []
    for w in gcs:
        val = L(w)[0]
        if np.isfinite(val) and abs(abs(val) - 1.0) < 1e-6:
            pm = math.degrees(np.angle(val)) + 180.0
            pm = (pm + 180.0) % 360.0 - 180.0  # wrap to [-180, 180)
            pms.append((abs(pm), pm, w))
    if pms:
        _, pm, w_gc = min(pms)
    else:
        pm, w_gc = math.inf, math.nan
    # modulus margin: stationary points of |N + D|²/|D|²
    P = _cos_series(add(N, D), add(N, D))
    Q = _cos_series(D, D)
    n = max(P.size, Q.size)
    P, Q = np.pad(P, (0, n - P.size)), np.pad(Q, (0, n - Q.size))
    stat = cheb.chebsub(cheb.chebmul(_deriv_over_sin(P), Q), cheb.chebmul(P, _deriv_over_sin(Q)))
    # the Chebyshev roots carry the companion matrix's error (1e-6 rad on the MSD loops): polish
    # each on the exact dF/dω of F = |1 + L|², 2 Re(conj(1 + L) L'), L' = (N'D - N D')/D²
    kN, kD = np.arange(N.size), np.arange(D.size)

    def dF(w):
        z = np.exp(-1j * w)
        n_, d_ = np.polyval(N[::-1], z), np.polyval(D[::-1], z)
        dn, dd = np.polyval((-1j * kN * N)[::-1], z), np.polyval((-1j * kD * D)[::-1], z)
        return float(2.0 * np.real(np.conj(1.0 + n_ / d_) * (dn * d_ - n_ * dd) / d_**2))

    cands = [0.0, math.pi] + [_polish(dF, w) for w in _roots_in_unit_interval(stat, imag_tol=1e-5)]
    vals = []
    for w in cands:
        val = L(w)[0]
        if np.isfinite(val):
            vals.append((abs(1.0 + val), w))
    # guard against a missed root: also a coarse grid (cheap) — the analytic candidates win ties
    grid = np.linspace(0.0, math.pi, 4097)
    Lg = L(grid)
    ok = np.isfinite(Lg)
    if np.any(ok):
        i = int(np.argmin(np.abs(1.0 + Lg[ok])))
        w0 = grid[ok][i]
        vals.append((float(np.abs(1.0 + Lg[ok][i])), float(w0)))
    mm, w_mm = min(vals) if vals else (math.nan, math.nan)
    if vals and not any(abs(w - w_mm) < 1e-9 for w in cands):
        # the grid found a smaller value than every analytic candidate: refine it locally
        from scipy.optimize import minimize_scalar

        res = minimize_scalar(
            lambda w: abs(1.0 + L(w)[0]), bounds=(max(w_mm - 1e-3, 0.0), min(w_mm + 1e-3, math.pi)),
            method="bounded", options={"xatol": 1e-13},
        )
        if res.fun < mm:
            mm, w_mm = float(res.fun), float(res.x)
    return Margins(
        gain_margin=float(gm),
        gain_margin_db=20.0 * math.log10(gm) if math.isfinite(gm) else math.inf,
        phase_crossover_rad_s=float(w_pc) / Ts,
        gain_margin_lower=float(gm_low),
        phase_margin_deg=float(pm),
        gain_crossover_rad_s=float(w_gc) / Ts,
        modulus_margin=float(mm),
        modulus_freq_rad_s=float(w_mm) / Ts,
        phase_crossovers_rad_s=tuple(float(w) / Ts for w, _ in pcs),
        gain_crossovers_rad_s=tuple(float(w) / Ts for w in gcs),
    )


HALF_POWER_DB = 10.0 * math.log10(2.0)  # 3.0103 dB: |T| = |T(1)|/√2, the usual "-3 dB"


def bandwidth(num, den, Ts_s: float, drop_db: float = HALF_POWER_DB) -> float:
    """First frequency (rad/s) where |T| falls ``drop_db`` below its DC value |T(1)|.

    The default is the half-power point |T| = |T(1)|/√2 (the "-3 dB" bandwidth).

    ∞ if |T| stays above that level up to the Nyquist frequency. Raises ModelError when T has
    a pole at z = 1 or a zero DC gain (no reference level).
    """
    Ts = _check_ts(Ts_s)
    N, D = _poly(num, "num"), _poly(den, "den")
    if not drop_db > 0:
        raise ModelError(f"drop_db must be > 0, got {drop_db}")
    dn, dd = float(N.sum()), float(D.sum())
    if abs(dd) < 1e-14 * np.abs(D).sum() or abs(dn) < 1e-14 * np.abs(N).sum():
        raise ModelError("bandwidth needs a finite, non-zero DC gain T(1)")
    level2 = (dn / dd) ** 2 * 10.0 ** (-drop_db / 10.0)
    f_t = add(_cos_series(N, N), -level2 * _cos_series(D, D))
    f = lambda w: float(abs(_eval(N, [w])[0]) ** 2 - level2 * abs(_eval(D, [w])[0]) ** 2)  # noqa: E731
    roots = [_polish(f, w) for w in _roots_in_unit_interval(f_t)]
    for w in sorted(roots):
        if w <= 0.0:
            continue
        # a true crossing from above to below (a tangency from above does not count)
        if f(max(w - 1e-6, 0.0)) > 0 and f(min(w + 1e-6, math.pi)) <= 0:
            return float(w) / Ts
    return math.inf


@dataclass(frozen=True)
class LoopAnalysis:
    """Margins, bandwidths and closed-loop poles of a :class:`ClosedLoop`."""

    margins: Margins
    bandwidth_rad_s: float  # of T_y/r (eq. 2.19, set-point preview)
    bandwidth_hz: float
    bandwidth_setpoint_rad_s: float  # of T_y/w (set-point held over the horizon)
    bandwidth_setpoint_hz: float
    poles: np.ndarray
    stable: bool
    hidden_poles: np.ndarray
    stable_min: bool
    max_pole_modulus: float

    def as_dict(self) -> dict:
        return {
            "margins": self.margins.as_dict(),
            "bandwidth_rad_s": self.bandwidth_rad_s,
            "bandwidth_hz": self.bandwidth_hz,
            "bandwidth_setpoint_rad_s": self.bandwidth_setpoint_rad_s,
            "bandwidth_setpoint_hz": self.bandwidth_setpoint_hz,
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "stable": self.stable,
            "hidden_poles": [[float(p.real), float(p.imag)] for p in self.hidden_poles],
            "stable_min": self.stable_min,
            "max_pole_modulus": self.max_pole_modulus,
        }


def analyse(cl) -> LoopAnalysis:
    """Margins of L = J q^-d B/(I A), bandwidth of T_y/r and T_y/w, poles of φ_c."""
    Ts = cl.model.Ts_s
    m = stability_margins(*cl.loop, Ts)

    def bw(tf):
        try:
            return bandwidth(*tf, Ts)
        except ModelError:
            return math.nan

    b_r, b_w = bw(cl.T_yr), bw(cl.T_yw)
    poles = np.asarray(cl.poles)
    return LoopAnalysis(
        margins=m, bandwidth_rad_s=b_r, bandwidth_hz=b_r / (2 * math.pi),
        bandwidth_setpoint_rad_s=b_w, bandwidth_setpoint_hz=b_w / (2 * math.pi), poles=poles,
        stable=cl.stable, hidden_poles=np.asarray(cl.hidden_poles), stable_min=cl.stable_min,
        max_pole_modulus=float(np.abs(poles).max(initial=0.0)),
    )
