"""Linear system identification from sampled data (thesis section 5.7.3): pure numerics.

* :func:`multisine` — random-phase multisine, flat amplitude on chosen DFT bins, periodic.
* :func:`period_average` — average of the steady-state periods and the noise level.
* :func:`arx_fit` — ARX least squares y(t) + a1 y(t-1) + .. = b1 u(t-nk) + .. (time domain,
  ``numpy.linalg.lstsq``), optionally on one periodic record (lags wrap around).
* :func:`frf_periodic` — the FRF Y(k)/U(k) at the excited bins of periodic data.
* :func:`levy_fit` — the same model structure fitted in the frequency domain by Levy's
  linearised least squares, A(e^{-jω}) G(ω) − B(e^{-jω}) e^{-jω nk} ≈ 0: an independent second
  estimator; both are exact on noise-free data of an ARX system.
* :func:`oe_frf_fit` — output-error fit in the frequency domain, min Σ w_k |G_k − B/A(ω_k)|²
  by Levenberg–Marquardt (``scipy.optimize.least_squares``), started from Levy: a different
  criterion (no |A|² weighting), the cross-check of the equation-error estimates.
* :func:`clean_periodic` — keep only the excited DFT lines (and DC) of a periodic record:
  removes the noise on the non-excited lines (periodic-excitation practice).
* :func:`compare_models` — poles (matched by assignment) and DC gains of two models, relative
  errors in the z-plane and of the continuous equivalents s = ln z / Ts.
* :func:`nrmse`, :func:`vaf` — fit figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from rtctl.control.models.iomodel import IOModel
from rtctl.errors import ModelError

__all__ = [
    "excited_bins", "multisine", "period_average", "arx_fit", "ARXFit", "frf_periodic", "levy_fit",
    "model_frf", "oe_frf_fit", "clean_periodic", "compare_models", "ModelComparison", "nrmse", "vaf",
]


def excited_bins(n_period: int, Ts_s: float, f_min_Hz: float, f_max_Hz: float) -> np.ndarray:
    """DFT bin indices k (f = k / (n_period Ts)) with f_min <= f <= f_max, DC excluded."""
    if int(n_period) != n_period or n_period < 4:
        raise ModelError(f"n_period must be an integer >= 4, got {n_period}")
    if not (0 < f_min_Hz <= f_max_Hz < 0.5 / Ts_s):
        raise ModelError(f"need 0 < f_min_Hz <= f_max_Hz < Nyquist {0.5 / Ts_s} Hz, got {f_min_Hz}, {f_max_Hz}")
    df = 1.0 / (n_period * Ts_s)
    k = np.arange(max(1, math.ceil(f_min_Hz / df - 1e-9)), math.floor(f_max_Hz / df + 1e-9) + 1)
    if k.size == 0:
        raise ModelError(f"no DFT bin between {f_min_Hz} and {f_max_Hz} Hz (resolution {df} Hz)")
    return k


def multisine(n_period: int, bins: np.ndarray, rms: float, *, n_periods: int = 1, seed: int = 0) -> np.ndarray:
    """Zero-mean random-phase multisine with equal amplitudes on ``bins``, scaled to ``rms``.

    The phases are uniform on [0, 2π) from ``numpy.random.default_rng(seed)``; the signal is
    exactly periodic with period ``n_period`` and repeated ``n_periods`` times.
    """
    bins = np.asarray(bins, dtype=int)
    if bins.size == 0 or bins.min() < 1 or bins.max() >= n_period // 2 + (n_period % 2):
        raise ModelError(f"bins must lie in 1..{(n_period - 1) // 2} for n_period = {n_period}")
    if not rms > 0:
        raise ModelError(f"rms must be > 0, got {rms}")
    rng = np.random.default_rng(seed)
    U = np.zeros(n_period // 2 + 1, dtype=complex)
    U[bins] = np.exp(1j * rng.uniform(0.0, 2.0 * np.pi, bins.size))
    u = np.fft.irfft(U, n_period)
    u *= rms / np.sqrt(np.mean(u**2))
    return np.tile(u, int(n_periods))


def period_average(x: np.ndarray, n_period: int, skip_periods: int = 1) -> tuple[np.ndarray, float]:
    """Mean of the periods after ``skip_periods`` and the per-sample noise std (from their spread)."""
    x = np.asarray(x, dtype=float)
    P = x.size // n_period - skip_periods
    if P < 1:
        raise ModelError(f"record of {x.size} samples holds no period of {n_period} after skipping {skip_periods}")
    X = x[skip_periods * n_period : (skip_periods + P) * n_period].reshape(P, n_period)
    noise = float(np.std(X - X.mean(axis=0), ddof=1) * math.sqrt(P / (P - 1))) if P > 1 else math.nan
    return X.mean(axis=0), noise


def _regressors(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int, periodic: bool):
    N = y.size
    lags_y = range(1, na + 1)
    lags_u = range(nk, nk + nb)
    if periodic:
        t = np.arange(N)
        Phi = np.column_stack([-y[(t - i) % N] for i in lags_y] + [u[(t - j) % N] for j in lags_u])
        return Phi, y
    n0 = max(na, nk + nb - 1)
    t = np.arange(n0, N)
    Phi = np.column_stack([-y[t - i] for i in lags_y] + [u[t - j] for j in lags_u])
    return Phi, y[n0:]


@dataclass(frozen=True)
class ARXFit:
    model: IOModel
    theta: np.ndarray  # [a1..a_na, b_nk..b_{nk+nb-1}]
    residual_rms: float
    n_samples: int
    condition: float


def _check_orders(na: int, nb: int, nk: int) -> None:
    for k, v, lo in (("na", na, 1), ("nb", nb, 1), ("nk", nk, 1)):
        if int(v) != v or v < lo:
            raise ModelError(f"{k} must be an integer >= {lo}, got {v}")


def _iomodel(a: np.ndarray, b: np.ndarray, nk: int, Ts_s: float, u_unit: str, y_unit: str) -> IOModel:
    # q^-nk (b0 + b1 q^-1 ..) = q^-(nk-1) (0 + b0 q^-1 + ..): delay nk-1, B[0] = 0
    return IOModel(A=np.r_[1.0, a], B=np.r_[0.0, b], delay=nk - 1, Ts_s=Ts_s, u_unit=u_unit, y_unit=y_unit)


def arx_fit(
    u, y, na: int, nb: int, nk: int, *, Ts_s: float, periodic: bool = False, u_unit: str = "1", y_unit: str = "1",
) -> ARXFit:
    """ARX least squares: y(t) = −Σ a_i y(t−i) + Σ b_j u(t−nk−j) + e(t), j = 0..nb−1.

    ``periodic=True`` treats the record as one period of a periodic steady state (lags wrap),
    which uses every sample and has no transient. Returns the model with its delay nk − 1 and
    B = [0, b_0, ..] (the :class:`IOModel` convention).
    """
    _check_orders(na, nb, nk)
    u = np.asarray(u, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if u.shape != y.shape:
        raise ModelError(f"u and y must have the same length, got {u.size} and {y.size}")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise ModelError("u and y must be finite")
    Phi, target = _regressors(u, y, na, nb, nk, periodic)
    if Phi.shape[0] < 2 * Phi.shape[1]:
        raise ModelError(f"too few samples ({Phi.shape[0]}) for {Phi.shape[1]} ARX parameters")
    theta, *_ = np.linalg.lstsq(Phi, target, rcond=None)
    res = target - Phi @ theta
    return ARXFit(
        model=_iomodel(theta[:na], theta[na:], nk, Ts_s, u_unit, y_unit), theta=theta,
        residual_rms=float(np.sqrt(np.mean(res**2))), n_samples=int(target.size),
        condition=float(np.linalg.cond(Phi)),
    )


def frf_periodic(u_period, y_period, bins) -> np.ndarray:
    """G(ω_k) = Y(k)/U(k) at the excited ``bins`` of one (averaged) steady-state period."""
    U = np.fft.rfft(np.asarray(u_period, dtype=float))
    Y = np.fft.rfft(np.asarray(y_period, dtype=float))
    bins = np.asarray(bins, dtype=int)
    if np.any(np.abs(U[bins]) < 1e-12 * np.max(np.abs(U))):
        raise ModelError("the input has (almost) no energy at some of the requested bins")
    return Y[bins] / U[bins]


def model_frf(model: IOModel, omega_rad_per_sample) -> np.ndarray:
    """q^-d B/A on the unit circle q = e^{jω}."""
    zinv = np.exp(-1j * np.asarray(omega_rad_per_sample, dtype=float))
    return np.polyval(model.Bd[::-1], zinv) / np.polyval(model.A[::-1], zinv)


def levy_fit(
    G, omega_rad_per_sample, na: int, nb: int, nk: int, *, Ts_s: float, weights=None,
    u_unit: str = "1", y_unit: str = "1",
) -> IOModel:
    """Levy's frequency-domain least squares for B/A of the ARX structure (na, nb, nk).

    Minimises Σ w_k |A(e^{-jω_k}) G_k − e^{-jω_k nk} B_0(e^{-jω_k})|² over the coefficients
    (real and imaginary parts stacked; ``scipy``-free, ``numpy.linalg.lstsq``).
    """
    _check_orders(na, nb, nk)
    G = np.asarray(G, dtype=complex).ravel()
    w = np.asarray(omega_rad_per_sample, dtype=float).ravel()
    if G.shape != w.shape:
        raise ModelError("G and omega must have the same length")
    W = np.ones_like(w) if weights is None else np.sqrt(np.asarray(weights, dtype=float).ravel())
    zinv = np.exp(-1j * w)
    cols = [-(zinv**i) * G for i in range(1, na + 1)] + [zinv ** (nk + j) for j in range(nb)]
    M = np.column_stack(cols) * W[:, None]
    rhs = G * W
    Mr = np.vstack([M.real, M.imag])
    rr = np.concatenate([rhs.real, rhs.imag])
    if Mr.shape[0] < Mr.shape[1]:
        raise ModelError(f"too few frequencies ({w.size}) for {na + nb} parameters")
    theta, *_ = np.linalg.lstsq(Mr, rr, rcond=None)
    return _iomodel(theta[:na], theta[na:], nk, Ts_s, u_unit, y_unit)


def clean_periodic(x_period, bins) -> np.ndarray:
    """One period with every DFT line except DC and ``bins`` set to zero."""
    x = np.asarray(x_period, dtype=float)
    X = np.fft.rfft(x)
    keep = np.zeros(X.size, dtype=bool)
    keep[np.asarray(bins, dtype=int)] = True
    keep[0] = True
    return np.fft.irfft(np.where(keep, X, 0.0), x.size)


def oe_frf_fit(
    G, omega_rad_per_sample, na: int, nb: int, nk: int, *, Ts_s: float, init: IOModel | None = None,
    weights=None, u_unit: str = "1", y_unit: str = "1",
) -> IOModel:
    """Output-error FRF fit: min Σ w_k |G_k − q^-nk B_0/A (e^{jω_k})|², Levenberg–Marquardt.

    Started from ``init`` (default: :func:`levy_fit`). The residual is linear in B and
    rational in A; the Jacobian is analytic.
    """
    from scipy.optimize import least_squares

    _check_orders(na, nb, nk)
    G = np.asarray(G, dtype=complex).ravel()
    w = np.asarray(omega_rad_per_sample, dtype=float).ravel()
    W = np.ones_like(w) if weights is None else np.sqrt(np.asarray(weights, dtype=float).ravel())
    if init is None:
        init = levy_fit(G, w, na, nb, nk, Ts_s=Ts_s, weights=weights)
    if init.na != na:
        raise ModelError(f"init has {init.na} poles, the structure {na}")
    theta0 = np.r_[init.A[1:], init.Bd[nk : nk + nb]]
    zinv = np.exp(-1j * w)
    Za = np.column_stack([zinv**i for i in range(1, na + 1)])
    Zb = np.column_stack([zinv ** (nk + j) for j in range(nb)])

    def parts(th):
        A = 1.0 + Za @ th[:na]
        Bq = Zb @ th[na:]
        return A, Bq

    def fun(th):
        A, Bq = parts(th)
        r = W * (G - Bq / A)
        return np.concatenate([r.real, r.imag])

    def jac(th):
        A, Bq = parts(th)
        Ja = (W * Bq / A**2)[:, None] * Za  # d(−B/A)/da_i = B z^-i / A²
        Jb = -(W / A)[:, None] * Zb
        J = np.hstack([Ja, Jb])
        return np.vstack([J.real, J.imag])

    res = least_squares(fun, theta0, jac=jac, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    if not np.all(np.isfinite(res.x)):
        raise ModelError("output-error FRF fit diverged")
    return _iomodel(res.x[:na], res.x[na:], nk, Ts_s, u_unit, y_unit)


@dataclass(frozen=True)
class ModelComparison:
    poles: np.ndarray  # of the model, matched to ``ref_poles`` order
    ref_poles: np.ndarray
    pole_rel_err_z: np.ndarray  # |p − p_ref| / |p_ref|
    s_poles: np.ndarray  # ln(p)/Ts
    ref_s_poles: np.ndarray
    pole_rel_err_s: np.ndarray  # |s − s_ref| / |s_ref|
    dc_gain: float
    ref_dc_gain: float
    dc_gain_rel_err: float

    @property
    def max_pole_rel_err_z(self) -> float:
        return float(np.max(self.pole_rel_err_z))

    @property
    def max_pole_rel_err_s(self) -> float:
        return float(np.max(self.pole_rel_err_s))

    def as_dict(self) -> dict:
        c = lambda z: [[float(np.real(v)), float(np.imag(v))] for v in z]  # noqa: E731
        return {
            "poles_z": c(self.poles), "ref_poles_z": c(self.ref_poles),
            "pole_rel_err_z": [float(v) for v in self.pole_rel_err_z],
            "poles_s_rad_s": c(self.s_poles), "ref_poles_s_rad_s": c(self.ref_s_poles),
            "pole_rel_err_s": [float(v) for v in self.pole_rel_err_s],
            "dc_gain": self.dc_gain, "ref_dc_gain": self.ref_dc_gain, "dc_gain_rel_err": self.dc_gain_rel_err,
        }


def compare_models(model: IOModel, reference: IOModel) -> ModelComparison:
    """Poles and DC gain of ``model`` against ``reference`` (same number of poles)."""
    p = np.roots(model.A).astype(complex)
    r = np.roots(reference.A).astype(complex)
    if p.size != r.size:
        raise ModelError(f"models have {p.size} and {r.size} poles: compare like with like")
    cost = np.abs(p[:, None] - r[None, :])
    rows, cols = linear_sum_assignment(cost)
    order = np.empty(r.size, dtype=int)
    order[cols] = rows
    p = p[order]
    if model.Ts_s != reference.Ts_s:
        raise ModelError(f"sampling times differ: {model.Ts_s} vs {reference.Ts_s}")
    s_p = np.log(p) / model.Ts_s
    s_r = np.log(r) / reference.Ts_s
    g, g_r = model.dc_gain(), reference.dc_gain()
    return ModelComparison(
        poles=p, ref_poles=r, pole_rel_err_z=np.abs(p - r) / np.abs(r), s_poles=s_p, ref_s_poles=s_r,
        pole_rel_err_s=np.abs(s_p - s_r) / np.abs(s_r), dc_gain=float(g), ref_dc_gain=float(g_r),
        dc_gain_rel_err=float(abs(g - g_r) / abs(g_r)),
    )


def nrmse(y, y_hat) -> float:
    """‖y − ŷ‖ / ‖y − mean(y)‖ (0 = perfect; 1 = no better than the mean)."""
    y = np.asarray(y, dtype=float)
    e = y - np.asarray(y_hat, dtype=float)
    den = np.linalg.norm(y - y.mean())
    return float(np.linalg.norm(e) / den) if den > 0 else math.inf


def vaf(y, y_hat) -> float:
    """Variance accounted for, percent: 100 (1 − var(y − ŷ)/var(y))."""
    y = np.asarray(y, dtype=float)
    v = np.var(y)
    return float(100.0 * (1.0 - np.var(y - np.asarray(y_hat, dtype=float)) / v)) if v > 0 else -math.inf
