"""Row and point helpers for polytopes: unit-norm rows, clustering of near-duplicates,
affine parametrisation of equality constraints (no LPs, no Qhull)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["RANK_TOL", "ZERO_ROW", "affine_param", "normalize_rows", "readonly", "unique_rows"]

#: Relative singular-value threshold for ranks.
RANK_TOL: float = 1e-9
#: Rows with a smaller norm count as zero rows.
ZERO_ROW: float = 1e-12

ArrayLike = np.ndarray | Sequence[float] | Sequence[Sequence[float]]


def readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.flags.writeable = False
    return a



def normalize_rows(A: np.ndarray, b: np.ndarray):
    """Scale rows to unit norm. Returns (A, b, zero_mask) with zero rows left untouched."""
    norms = np.linalg.norm(A, axis=1)
    zero = norms <= ZERO_ROW
    scale = np.where(zero, 1.0, norms)
    return A / scale[:, None], b / scale, zero


def unique_rows(X: np.ndarray, tol: float) -> np.ndarray:
    """Indices (ascending) of one representative per cluster of rows closer than ``tol``.

    Clusters are the connected components of the graph "distance <= tol" (single linkage),
    each represented by its smallest index. Vectorised, without enumerating the pairs inside
    a cluster (which is quadratic: Qhull returns tens of thousands of copies of a few
    facets in 6-D): exact duplicates are collapsed with ``np.unique``, the rest is snapped to
    grid cells of diameter tol/2 (whose members are all linked), and only cells whose
    representatives lie within 2 tol are compared point by point.
    """
    m = len(X)
    if m <= 1:
        return np.arange(m)
    U, first, inv = np.unique(X, axis=0, return_index=True, return_inverse=True)
    inv = np.ravel(inv)
    if len(U) == 1 or not tol > 0:
        return np.sort(first)
    d = X.shape[1]
    keys = np.floor((U - U.min(axis=0)) * (2.0 * np.sqrt(d) / tol))
    _, cfirst, cell = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    cell = np.ravel(cell).copy()
    # members must lie within tol/2 of their cell's representative (pairwise within tol);
    # the float grid can break that for huge coordinates: such points get their own cell
    far = np.linalg.norm(U - U[cfirst[cell]], axis=1) > 0.5 * tol
    if far.any():
        cell[far] = len(cfirst) + np.arange(int(far.sum()))
        cfirst = np.r_[cfirst, np.flatnonzero(far)]
    nc = len(cfirst)
    R = U[cfirst]
    pairs = cKDTree(R).query_pairs(r=2.0 * tol, output_type="ndarray") if nc > 1 else np.zeros((0, 2), int)
    if len(pairs):
        linked = np.linalg.norm(R[pairs[:, 0]] - R[pairs[:, 1]], axis=1) <= tol
        size = np.bincount(cell, minlength=nc)
        check = np.flatnonzero(~linked & ((size[pairs[:, 0]] > 1) | (size[pairs[:, 1]] > 1)))
        if len(check):
            order = np.argsort(cell, kind="stable")
            start = np.r_[0, np.cumsum(size)]
            for k in check:
                i, j = pairs[k]
                Xi = U[order[start[i] : start[i + 1]]]
                Xj = U[order[start[j] : start[j + 1]]]
                linked[k] = cKDTree(Xi).count_neighbors(cKDTree(Xj), tol) > 0
        pairs = pairs[linked]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(nc, nc))
    n_comp, comp = connected_components(graph, directed=False)
    rep = np.full(n_comp, m)
    np.minimum.at(rep, comp[cell[inv]], np.arange(m))
    return np.sort(rep)


def affine_param(Ae: np.ndarray, be: np.ndarray, n: int, tol: float):
    """Parametrise {x | Ae x = be} as x0 + N z (N orthonormal). None if inconsistent.

    Returns (x0, N, W) with W an orthonormal basis of the row space of Ae.
    """
    if len(Ae) == 0:
        return np.zeros(n), np.eye(n), np.zeros((n, 0))
    U, s, Vt = np.linalg.svd(Ae, full_matrices=True)
    rank = int(np.sum(s > RANK_TOL * max(1.0, s[0])))
    W = Vt[:rank].T
    N = Vt[rank:].T
    x0 = np.linalg.lstsq(Ae, be, rcond=None)[0]
    x0 = W @ (W.T @ x0)  # minimum-norm particular solution
    if np.max(np.abs(Ae @ x0 - be), initial=0.0) > 10 * tol:
        return None
    return x0, N, W

