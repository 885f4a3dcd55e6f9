"""Polynomials in the backward shift q^-1 (thesis eq. 2.2).

A polynomial P = p0 + p1 q^-1 + ... + pn q^-n is a 1-D float array ``[p0, p1, ..., pn]``.
Polynomial matrices (eq. 2.24) are 3-D arrays of shape ``(n+1, rows, cols)``.
"""

from __future__ import annotations

import numpy as np

from rtctl.errors import ModelError


def as_poly(coeffs, name: str, *, monic: bool = False) -> np.ndarray:
    """Return ``coeffs`` as a float array, checking it is finite (and monic if asked)."""
    p = np.atleast_1d(np.asarray(coeffs, dtype=float))
    if p.ndim != 1 or p.size == 0:
        raise ModelError(f"polynomial {name} must be a non-empty 1-D list of coefficients in q^-1")
    if not np.all(np.isfinite(p)):
        raise ModelError(f"polynomial {name} has non-finite coefficients: {p.tolist()}")
    if monic and p[0] != 1.0:
        raise ModelError(f"polynomial {name} must be monic ({name}[0] = 1), got {name}[0] = {p[0]}")
    return p


def trim(p: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Drop trailing (highest-power) coefficients with |c| <= tol, keeping at least one."""
    p = np.asarray(p, dtype=float)
    nz = np.flatnonzero(np.abs(p) > tol)
    return p[: nz[-1] + 1] if nz.size else p[:1] * 0.0


def mul(*polys: np.ndarray) -> np.ndarray:
    """Product of polynomials in q^-1."""
    out = np.array([1.0])
    for p in polys:
        out = np.convolve(out, np.asarray(p, dtype=float))
    return out


def add(*polys: np.ndarray) -> np.ndarray:
    """Sum of polynomials in q^-1 (any lengths)."""
    n = max(len(p) for p in polys)
    out = np.zeros(n)
    for p in polys:
        out[: len(p)] += p
    return out


def shift(p: np.ndarray, k: int) -> np.ndarray:
    """q^-k * P (k >= 0)."""
    if k < 0:
        raise ValueError("shift only multiplies by q^-k with k >= 0")
    return np.concatenate([np.zeros(k), np.asarray(p, dtype=float)])


DELTA = np.array([1.0, -1.0])  # Δ = 1 - q^-1


def roots_in_z(p: np.ndarray) -> np.ndarray:
    """Roots in z of P(z^-1) = 0, i.e. the roots of z^n P(z^-1) (poles/zeros in the z plane)."""
    p = trim(np.asarray(p, dtype=float))
    if p.size <= 1:
        return np.array([], dtype=complex)
    # z^n P(z^-1) = p0 z^n + p1 z^(n-1) + ... + pn  -> numpy roots takes highest power first
    return np.roots(p)


def is_schur_stable(p: np.ndarray, margin: float = 0.0) -> bool:
    """True if all roots of P(z^-1) lie strictly inside the circle of radius 1 - margin."""
    r = roots_in_z(p)
    return bool(np.all(np.abs(r) < 1.0 - margin)) if r.size else True


def poly_div_long(num: np.ndarray, den: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Long division in q^-1: num/den = E + q^-k F/den with deg E = k-1 (Diophantine eq. 2.10).

    Returns (E, F). ``den`` must have den[0] != 0.
    """
    num = np.asarray(num, dtype=float)
    den = np.asarray(den, dtype=float)
    if den[0] == 0:
        raise ModelError("division by a polynomial with zero leading coefficient")
    n = max(len(num), len(den) + k)
    rem = np.zeros(n)
    rem[: len(num)] = num
    E = np.zeros(k)
    for i in range(k):
        E[i] = rem[i] / den[0]
        rem[i : i + len(den)] -= E[i] * den
    F = rem[k:]
    return E, trim(F, 1e-300) if F.size else np.zeros(1)


def clean_trailing(p: np.ndarray, rel: float = 1e-13) -> np.ndarray:
    """Drop trailing coefficients below rel * max|p| (round-off of exact cancellations)."""
    p = np.asarray(p, dtype=float)
    scale = np.abs(p).max() if p.size else 0.0
    return trim(p, rel * scale) if scale > 0 else p[:1] * 0.0
