"""Polynomial matrices in q^-1 (eq. 2.23-2.24): 3-D arrays (degree+1, rows, cols), with the
product, sum, shift, scalar-polynomial scaling, determinant and adjugate the multivariable
Diophantine recursion needs (:mod:`rtctl.control.linear.diophantine_mimo`)."""

from __future__ import annotations

import numpy as np

from rtctl.control.models.polynomial import clean_trailing


def _pm(p) -> np.ndarray:
    return np.asarray(p, dtype=float)


def pm_mul(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Product of polynomial matrices (deg+1, r, m) x (deg+1, m, c)."""
    P, Q = _pm(P), _pm(Q)
    out = np.zeros((P.shape[0] + Q.shape[0] - 1, P.shape[1], Q.shape[2]))
    for i in range(P.shape[0]):
        for j in range(Q.shape[0]):
            out[i + j] += P[i] @ Q[j]
    return out


def pm_add(*Ps: np.ndarray) -> np.ndarray:
    n = max(P.shape[0] for P in Ps)
    out = np.zeros((n,) + Ps[0].shape[1:])
    for P in Ps:
        out[: P.shape[0]] += P
    return out


def pm_shift(P: np.ndarray, k: int) -> np.ndarray:
    """q^-k P."""
    P = _pm(P)
    return np.concatenate([np.zeros((k,) + P.shape[1:]), P])


def pm_scale(p: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Scalar polynomial p times polynomial matrix P."""
    p = np.asarray(p, dtype=float)
    out = np.zeros((p.size + P.shape[0] - 1,) + P.shape[1:])
    for i in range(p.size):
        out[i : i + P.shape[0]] += p[i] * P
    return out


def pm_det(P: np.ndarray) -> np.ndarray:
    """Determinant of a square polynomial matrix (scalar polynomial in q^-1).

    Evaluated at roots of unity and interpolated (the degree is bounded by the sum of the row
    degrees), which is exact up to round-off.
    """
    P = _pm(P)
    n = P.shape[1]
    if n == 0:
        return np.array([1.0])
    row_deg = [max((i for i in range(P.shape[0]) if np.any(P[i, r] != 0)), default=0) for r in range(n)]
    deg = int(sum(row_deg))
    M = deg + 1
    x = np.exp(-2j * np.pi * np.arange(M) / M)
    vals = np.array([np.linalg.det(np.tensordot(xm ** np.arange(P.shape[0]), P, axes=(0, 0))) for xm in x])
    coeffs = np.fft.ifft(vals)
    return clean_trailing(np.real(coeffs))


def pm_adjugate(P: np.ndarray) -> np.ndarray:
    """Adjugate of a square polynomial matrix: adj(P) P = P adj(P) = det(P) I."""
    P = _pm(P)
    n = P.shape[1]
    if n == 1:
        return np.ones((1, 1, 1))
    cof = []
    for i in range(n):
        row = []
        for j in range(n):
            minor = np.delete(np.delete(P, j, axis=1), i, axis=2)  # adj[i, j] = (-1)^(i+j) det M_ji
            row.append(((-1) ** (i + j)) * pm_det(minor))
        cof.append(row)
    deg = max(len(c) for r in cof for c in r)
    out = np.zeros((deg, n, n))
    for i in range(n):
        for j in range(n):
            out[: cof[i][j].size, i, j] = cof[i][j]
    return out
