"""Convex polyhedra for set-based MPC certification.

A :class:`Polytope` is an immutable closed convex polyhedron in H-representation

    P = {x in R^n | A x <= b, Ae x = be}

with rows always stored scaled to unit Euclidean norm, so that every tolerance is a
*distance*. The V-representation (vertices, rays, lines) and a canonical description
(affine hull, implicit equalities, boundedness) are computed lazily and cached.

Engines, chosen for robustness in floating point:

* bounded sets: Qhull (``scipy.spatial``) both ways. H -> V uses the halfspace
  intersection about the Chebyshev centre (which also yields the irredundant rows
  without an LP per row); V -> H uses the convex hull. Lower-dimensional sets are
  handled in coordinates of their affine hull, so Qhull always sees a full-dimensional
  problem. When Qhull's merging gives up on a nearly degenerate point set (clusters of
  almost coincident vertices, "wide merge"), V -> H falls back to Qhull with wide merges
  allowed and then to cddlib, each result checked against the points before it is used.
* unbounded sets: cddlib's double description (``cdd``, floating point), with every
  result checked against the other representation.
* LPs: HiGHS through :func:`scipy.optimize.linprog` with tightened feasibility tolerances.

The floating-point build of cddlib is used for unbounded sets, projection by block
elimination, and as a fallback for bounded sets only: its V -> H conversion of degenerate
point sets depends on the row order and can silently drop facets (and its own vertex
enumeration can then agree with the wrong facets), so a bounded result is accepted only
after an independent check (``_verified_hull``).

Nothing here performs I/O or keeps module-level mutable state; the constants below are
immutable defaults and every method that decides something numerically takes ``tol``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import cdd
import numpy as np
from scipy.optimize import linprog
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree

from rtctl.errors import SolverError

__all__ = [
    "TOL",
    "VREP_MAX_DIM",
    "Polytope",
    "convex_hull",
]

#: Default geometric tolerance (a distance: all rows are unit-norm).
TOL: float = 1e-7
#: "auto" methods enumerate vertices up to this ambient dimension, above it they use LPs.
VREP_MAX_DIM: int = 8

_LP_FEAS_TOL = 1e-9
_RANK_TOL = 1e-9
_ZERO_ROW = 1e-12

ArrayLike = np.ndarray | Sequence[float] | Sequence[Sequence[float]]


# ---------------------------------------------------------------------------------------
# small numerical helpers
# ---------------------------------------------------------------------------------------


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class _LPResult:
    status: Literal["optimal", "infeasible", "unbounded"]
    x: np.ndarray | None
    fun: float


def _lp(c, A_ub=None, b_ub=None, A_eq=None, b_eq=None, bounds=None) -> _LPResult:
    """Minimise c @ x; variables free unless ``bounds`` says otherwise.

    cddlib's dual simplex (C, ~50x cheaper per call than scipy's HiGHS wrapper) is tried
    first and its answer accepted only with a numerically checked optimality certificate
    (primal feasibility, dual feasibility, zero gap); anything else is decided by HiGHS.
    """
    c = np.asarray(c, dtype=float)
    if A_ub is not None and len(A_ub) == 0:
        A_ub = b_ub = None
    if A_eq is not None and len(A_eq) == 0:
        A_eq = b_eq = None
    quick = _lp_cdd_certified(c, A_ub, b_ub, A_eq, b_eq, bounds)
    if quick is not None:
        return quick
    # HiGHS' presolve can stop with "numerical difficulties" (status 4) on degenerate LPs
    # with many near-parallel rows (Chebyshev balls of flat region-difference pieces); the
    # same LP then solves without presolve, or by the interior-point method.
    for method, presolve in (("highs", True), ("highs-ds", False), ("highs-ipm", False)):
        res = linprog(
            c,
            A_ub=A_ub,
            b_ub=b_ub,
            A_eq=A_eq,
            b_eq=b_eq,
            bounds=bounds if bounds is not None else (None, None),
            method=method,
            options={
                "presolve": presolve,
                "primal_feasibility_tolerance": _LP_FEAS_TOL,
                "dual_feasibility_tolerance": _LP_FEAS_TOL,
            },
        )
        if res.status != 4:
            break
    if res.status == 0:
        return _LPResult("optimal", np.asarray(res.x), float(res.fun))
    if res.status == 2:
        return _LPResult("infeasible", None, np.inf)
    if res.status == 3:
        return _LPResult("unbounded", None, -np.inf)
    raise SolverError(f"HiGHS LP failed (status {res.status}): {res.message}")


def _lp_cdd_certified(c, A_ub, b_ub, A_eq, b_eq, bounds) -> _LPResult | None:
    """Optimal solution from cddlib if it comes with a valid certificate, else None."""
    nv = len(c)
    G = [np.zeros((0, nv))]
    h = [np.zeros(0)]
    if A_ub is not None:
        G.append(np.asarray(A_ub, dtype=float))
        h.append(np.asarray(b_ub, dtype=float))
    if A_eq is not None:
        Ae = np.asarray(A_eq, dtype=float)
        G += [Ae, -Ae]
        h += [np.asarray(b_eq, dtype=float), -np.asarray(b_eq, dtype=float)]
    if bounds is not None:
        bl = [bounds] * nv if isinstance(bounds, tuple) else list(bounds)
        eye = np.eye(nv)
        for j, (lo, hi) in enumerate(bl):
            if lo is not None and np.isfinite(lo):
                G.append(-eye[j : j + 1])
                h.append(np.array([-lo]))
            if hi is not None and np.isfinite(hi):
                G.append(eye[j : j + 1])
                h.append(np.array([hi]))
    G = np.vstack(G)
    h = np.concatenate(h)
    if len(G) == 0:
        return None
    arr = np.vstack([np.hstack([h[:, None], -G]), np.r_[0.0, -c][None, :]])
    try:
        lp = cdd.linprog_from_array(arr, obj_type=cdd.LPObjType.MAX)
        cdd.linprog_solve(lp)
    except (RuntimeError, ValueError):
        return None
    if lp.status != cdd.LPStatusType.OPTIMAL:
        return None
    x = np.array(lp.primal_solution, dtype=float)
    y = np.zeros(len(G))
    for i, v in lp.dual_solution:
        y[i] = v
    sh = 1.0 + np.abs(h).max(initial=0.0)
    sc = 1.0 + np.abs(c).max(initial=0.0)
    obj = float(c @ x)
    if (
        np.max(G @ x - h) > _LP_FEAS_TOL * sh
        or np.min(y) < -_LP_FEAS_TOL * sc
        or np.max(np.abs(G.T @ y + c)) > _LP_FEAS_TOL * sc
        or abs(h @ y + obj) > _LP_FEAS_TOL * sh * sc * (1.0 + abs(obj))
    ):
        return None
    return _LPResult("optimal", x, obj)


def _normalize_rows(A: np.ndarray, b: np.ndarray):
    """Scale rows to unit norm. Returns (A, b, zero_mask) with zero rows left untouched."""
    norms = np.linalg.norm(A, axis=1)
    zero = norms <= _ZERO_ROW
    scale = np.where(zero, 1.0, norms)
    return A / scale[:, None], b / scale, zero


def _unique_rows(X: np.ndarray, tol: float) -> np.ndarray:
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


def _affine_param(Ae: np.ndarray, be: np.ndarray, n: int, tol: float):
    """Parametrise {x | Ae x = be} as x0 + N z (N orthonormal). None if inconsistent.

    Returns (x0, N, W) with W an orthonormal basis of the row space of Ae.
    """
    if len(Ae) == 0:
        return np.zeros(n), np.eye(n), np.zeros((n, 0))
    U, s, Vt = np.linalg.svd(Ae, full_matrices=True)
    rank = int(np.sum(s > _RANK_TOL * max(1.0, s[0])))
    W = Vt[:rank].T
    N = Vt[rank:].T
    x0 = np.linalg.lstsq(Ae, be, rcond=None)[0]
    x0 = W @ (W.T @ x0)  # minimum-norm particular solution
    if np.max(np.abs(Ae @ x0 - be), initial=0.0) > 10 * tol:
        return None
    return x0, N, W


def _chebyshev_lp(Az: np.ndarray, bz: np.ndarray):
    """Largest ball in {z | Az z <= bz} (unit rows). Returns (centre, radius)."""
    k = Az.shape[1]
    if len(Az) == 0:
        return np.zeros(k), np.inf
    A_ub = np.hstack([Az, np.ones((len(Az), 1))])
    c = np.zeros(k + 1)
    c[-1] = -1.0
    res = _lp(c, A_ub, bz)
    if res.status == "unbounded":
        res = _lp(c, A_ub, bz, bounds=[(None, None)] * k + [(None, 1.0)])
        return res.x[:k], np.inf
    if res.status == "infeasible":  # cannot happen with a free radius; be defensive
        return None, -np.inf
    return res.x[:k], float(res.x[-1])


def _implicit_rows(Az: np.ndarray, bz: np.ndarray, tol: float) -> np.ndarray:
    """Indices of rows that hold with equality on all of {z | Az z <= bz + tol}."""
    m, k = Az.shape
    undecided = np.ones(m, dtype=bool)
    while undecided.any():
        idx = np.flatnonzero(undecided)
        # max sum of slacks of the undecided rows, slack in [0, 1]
        S = np.zeros((m, len(idx)))
        S[idx, np.arange(len(idx))] = 1.0
        A_ub = np.hstack([Az, S])
        c = np.r_[np.zeros(k), -np.ones(len(idx))]
        bounds = [(None, None)] * k + [(0.0, 1.0)] * len(idx)
        res = _lp(c, A_ub, bz + tol, bounds=bounds)
        if res.status != "optimal":
            raise SolverError(f"implicit-equality LP: {res.status}")
        strict = res.x[k:] > 4 * tol
        if not strict.any():
            break
        undecided[idx[strict]] = False
    return np.flatnonzero(undecided)


def _is_bounded_fulldim(Az: np.ndarray, tol: float) -> bool:
    """Whether a nonempty {z | Az z <= bz} (unit rows) is bounded: recession cone {0}.

    Equivalent to the origin lying strictly inside conv(rows of Az); tested with Qhull
    (LP-free), falling back to the LP max{-1 @ Az d | -1 <= Az d <= 0} = 0 on Qhull trouble.
    """
    m, k = Az.shape
    if k == 0:
        return True
    if m <= k or np.linalg.matrix_rank(Az, tol=_RANK_TOL) < k:
        return False
    if k == 1:
        return bool(np.any(Az[:, 0] > 0) and np.any(Az[:, 0] < 0))
    try:
        hull = ConvexHull(Az, qhull_options=_qhull_options(k))
        return bool(np.all(hull.equations[:, -1] < -1e-10))
    except QhullError:
        pass
    res = _lp(Az.sum(axis=0), np.vstack([Az, -Az]), np.r_[np.zeros(m), np.ones(m)])
    if res.status != "optimal":
        raise SolverError(f"boundedness LP: {res.status}")
    return res.fun > -tol


def _qhull_options(k: int) -> str | None:
    return "Qx" if k > 4 else None


def _hrep_to_vrep_bounded(Az, bz, centre, tol):
    """Vertices and irredundant rows of a bounded full-dimensional {z | Az z <= bz}."""
    k = Az.shape[1]
    if k == 1:
        a = Az[:, 0]
        up = np.flatnonzero(a > 0)
        lo = np.flatnonzero(a < 0)
        ub = bz[up] / a[up]
        lb = bz[lo] / a[lo]
        iu, il = up[np.argmin(ub)], lo[np.argmax(lb)]
        verts = np.array([[lb.max()], [ub.min()]])
        return verts, np.array(sorted({int(il), int(iu)}))
    hs = HalfspaceIntersection(np.hstack([Az, -bz[:, None]]), centre, qhull_options=_qhull_options(k))
    pts = hs.intersections
    if not np.all(np.isfinite(pts)):
        raise SolverError("Qhull halfspace intersection returned non-finite vertices")
    pts = pts[_unique_rows(pts, tol)]
    # hs.dual_vertices breaks on non-simplicial dual facets (ragged lists): use the facets
    keep = np.unique(np.concatenate([np.asarray(f, dtype=int) for f in hs.dual_facets]))
    return pts, keep


def _hrep_to_vrep_preconditioned(Az, bz, tol):
    """Vertices of a thin bounded full-dimensional {z | Az z <= bz} by Qhull after an affine
    change of coordinates that makes it round.

    Qhull's halfspace intersection works on the dual points a_i / (b_i - a_i c); for a thin
    set (Chebyshev radius 1e-3 against an extent of 10) they spread over many orders of
    magnitude and Qhull stops with a wide-merge error, while cddlib's floating-point double
    description can return an incomplete vertex list. The shape is estimated from the
    maximisers of LPs in the coordinate directions and a few fixed pseudo-random ones; with
    z = m + T y (T from their SVD, the thin direction stretched) the set {y | Az T y <= bz -
    Az m} is well-conditioned, and its vertices map back exactly (an affine bijection).
    """
    k = Az.shape[1]
    dirs = np.vstack([np.eye(k), -np.eye(k), np.random.default_rng(0).standard_normal((4 * k, k))])
    pts = []
    for d in dirs:
        res = _lp(-d, Az, bz)
        if res.status != "optimal":
            raise SolverError(f"preconditioning LP: {res.status}")
        pts.append(res.x)
    P = np.asarray(pts)
    m = P.mean(axis=0)
    _, s, Vt = np.linalg.svd(P - m, full_matrices=False)
    if s[0] <= 0:
        raise SolverError("preconditioning: the set has no extent")
    T = Vt.T * np.maximum(s, 1e-9 * s[0])
    Ay = Az @ T
    by = bz - Az @ m
    nrm = np.linalg.norm(Ay, axis=1)
    Ay, by = Ay / nrm[:, None], by / nrm
    centre, r = _chebyshev_lp(Ay, by)
    if centre is None or not r > 0:
        raise SolverError("preconditioning: no interior point")
    Vy, keep = _hrep_to_vrep_bounded(Ay, by, centre, tol * min(1.0, float(np.min(s[s > 0]))))
    V = m + Vy @ T.T
    scale = max(1.0, np.abs(V).max(initial=0.0))
    if np.max(Az @ V.T - bz[:, None], initial=0.0) > tol * scale:
        raise SolverError("preconditioned vertex enumeration returned points outside the set")
    return V[_unique_rows(V, tol)], keep


def _cdd_h_to_v(Az, bz, tol):
    """Generators (points, rays, lines) of {z | Az z <= bz} with cddlib."""
    k = Az.shape[1]
    rows = np.hstack([bz[:, None], -Az])
    if len(rows) == 0:
        rows = np.zeros((1, k + 1))
        rows[0, 0] = 1.0
    mat = cdd.matrix_from_array(rows, rep_type=cdd.RepType.INEQUALITY)
    try:
        gen = cdd.copy_generators(cdd.polyhedron_from_matrix(mat))
    except RuntimeError as exc:  # cddlib float numerical failure
        raise SolverError(f"cddlib vertex enumeration failed: {exc}") from exc
    G = np.array(gen.array, dtype=float).reshape(-1, k + 1)
    lin = np.zeros(len(G), dtype=bool)
    lin[list(gen.lin_set)] = True
    is_pt = ~lin & (np.abs(G[:, 0]) > _ZERO_ROW)
    pts = G[is_pt, 1:] / G[is_pt, :1]
    rays = G[~is_pt & ~lin, 1:]
    lines = G[lin, 1:]
    rays = rays[np.linalg.norm(rays, axis=1) > _ZERO_ROW]
    lines = lines[np.linalg.norm(lines, axis=1) > _ZERO_ROW]
    rays /= np.linalg.norm(rays, axis=1, keepdims=True) if len(rays) else 1.0
    lines /= np.linalg.norm(lines, axis=1, keepdims=True) if len(lines) else 1.0
    if len(pts) == 0:
        # cddlib leaves out the apex of a cone given homogeneously (all offsets zero)
        if np.all(bz >= -tol):
            pts = np.zeros((1, k))
        else:
            raise SolverError("cddlib returned no point for a nonempty polyhedron")
    scale = max(1.0, np.abs(pts).max(initial=0.0))
    bad = (
        np.max(Az @ pts.T - bz[:, None], initial=0.0) > tol * scale
        or np.max(Az @ rays.T, initial=0.0) > tol
        or np.max(np.abs(Az @ lines.T), initial=0.0) > tol
    )
    if bad:
        raise SolverError("cddlib vertex enumeration returned generators outside the set")
    return pts[_unique_rows(pts, tol)], rays, lines


def _hull_volume(V: np.ndarray) -> float | None:
    """Volume of the full-dimensional conv(V) (n >= 2); None if Qhull cannot triangulate it.

    Qhull with exact merging first (its hull must contain every point). When that merging
    gives up (QH6271/QH6347 "wide merge" on clusters of nearly coincident vertices, seen in
    5-D and up), Qhull triangulates joggled points ("QJ") and the volume is the sum of the
    cones from the centroid over that triangulation's facets, built from the *original*
    points: the joggle then only decides the combinatorics, and the value is off by folds
    of the joggle's size (relative 4e-8 or less on 40 random 6-D polytopes with near-parallel
    facet pairs), where Qhull's own volume of the joggled points was off by up to 3e-5. Options that allow wide merges
    (Q12) are not used: they returned volumes 1e-4 off with no outward sign of trouble.
    """
    n = V.shape[1]
    try:
        hull = ConvexHull(V, qhull_options=_qhull_options(n))
    except QhullError:
        hull = None
    if hull is not None:
        delta = 1e-9 * max(1.0, np.abs(V).max())
        if np.max(V @ hull.equations[:, :-1].T + hull.equations[:, -1]) <= delta:
            return float(hull.volume)
    try:
        hull = ConvexHull(V, qhull_options="QJ")
    except QhullError:
        return None
    return float(np.abs(np.linalg.det(V[hull.simplices] - V.mean(axis=0))).sum() / math.factorial(n))


def _merge_facets(eqs: np.ndarray, tol: float) -> np.ndarray:
    """Unique hyperplanes among Qhull's (normal, offset) rows."""
    return eqs[_unique_rows(eqs, tol)]


def _vrep_to_hrep_fulldim(Vz, Rz, Lz, tol):
    """H-rep (Az, bz) and extreme points of conv(Vz)+cone(Rz)+lin(Lz), full-dimensional in R^k.

    The extreme points (rows of Vz) are returned for bounded sets, None for unbounded ones;
    for bounded sets the rows are irredundant. Bounded sets go through Qhull with a centrum
    pre-merge; when Qhull gives up on a nearly degenerate point set (QH6271/QH6347 "wide
    merge", QH7088, ...), Qhull allowing wide merges (Q12, then Q14) and then cddlib are
    tried, each result accepted only after :func:`_verified_hull` has checked it against the
    points (the wide-merge hulls are often wrong: points 0.8 outside a facet were seen).
    """
    k = Vz.shape[1]
    if len(Rz) or len(Lz):
        Az, bz = _cdd_v_to_h(Vz, Rz, Lz, tol)
        return Az, bz, None
    if k == 1:
        lo, hi = Vz[:, 0].min(), Vz[:, 0].max()
        return np.array([[1.0], [-1.0]]), np.array([hi, -lo]), np.array([[lo], [hi]])
    # centrum pre-merge: points coplanar up to float noise give one facet, not a fan of
    # sliver facets with scattered normals
    merge = 1e-9 * max(1.0, np.abs(Vz).max())
    opts = f"{'Qx ' if k > 4 else ''}C{merge:.3g}"
    try:
        hull = ConvexHull(Vz, qhull_options=opts)
    except QhullError as exc:
        last: Exception = exc
    else:
        eqs = _merge_facets(hull.equations, tol * 1e-2)
        return eqs[:, :-1], -eqs[:, -1], Vz[np.sort(hull.vertices)]
    verify = lambda Az, bz: _verified_hull(Az, bz, Vz, tol)
    attempts = [lambda o=retry: verify(*_qhull_facets(Vz, o, tol)) for retry in (f"{opts} Q12", "Qx Q12 Q14")]
    attempts.append(lambda: _cdd_v_to_h(Vz, Rz, Lz, tol, verify))
    for attempt in attempts:
        try:
            return attempt()
        except (QhullError, SolverError) as exc:
            last = exc
    raise SolverError(f"facet enumeration failed on a nearly degenerate point set: {last}")


def _qhull_facets(Vz: np.ndarray, opts: str, tol: float):
    """Unverified (Az, bz) of conv(Vz) from Qhull with options ``opts``."""
    hull = ConvexHull(Vz, qhull_options=opts)
    eqs = _merge_facets(hull.equations, tol * 1e-2)
    return eqs[:, :-1], -eqs[:, -1]


def _verified_hull(Az: np.ndarray, bz: np.ndarray, Vz: np.ndarray, tol: float):
    """Check a candidate H-rep of the full-dimensional conv(Vz); return (Az, bz, Vext) with
    the rows reduced to facets and Vext the extreme points, or raise SolverError.

    Sound: every point satisfies every row (within tol * scale). Complete: every vertex of
    {Az z <= bz}, enumerated independently (Qhull's halfspace intersection about the
    centroid, cddlib if that fails), is an input point or lies in conv(Vz) (an LP; on
    degenerate input the enumeration can return spurious inner points), so no facet is
    missing. Vext are the input points at which the tight rows have rank k, and the rows
    kept are those on which Vext spans a hyperplane (the others are implied).
    """
    k = Vz.shape[1]
    scale = max(1.0, np.abs(Vz).max())
    Az, bz, zero = _normalize_rows(np.asarray(Az, dtype=float), np.asarray(bz, dtype=float))
    Az, bz = Az[~zero], bz[~zero]
    if len(bz) <= k or np.max(Az @ Vz.T - bz[:, None], initial=0.0) > tol * scale:
        raise SolverError("facets cut off generators")
    try:
        pts = _hrep_to_vrep_bounded(Az, bz, Vz.mean(axis=0), tol)[0]
    except (QhullError, SolverError):
        pts, rays, lines = _cdd_h_to_v(Az, bz, tol)
        if len(rays) or len(lines):
            raise SolverError("facets of a bounded point set describe an unbounded set") from None
    far = pts[cKDTree(Vz).query(pts)[0] > 1e3 * tol * scale]
    for x in far:
        if _dist_to_hull_l1(Vz, x) > 1e3 * tol * scale:
            raise SolverError("facets miss part of the generators' hull (a facet is missing)")
    tight = np.abs(Vz @ Az.T - bz) <= tol * scale
    is_vertex = np.zeros(len(Vz), dtype=bool)
    for i in np.flatnonzero(tight.sum(axis=1) >= k):
        is_vertex[i] = np.linalg.matrix_rank(Az[tight[i]]) == k
    Vext = Vz[is_vertex]
    rows = _facet_rows(Az, bz, Vext, tol * scale)
    if len(rows) <= k:
        raise SolverError("too few facets for a bounded full-dimensional set")
    return Az[rows], bz[rows], Vext


def _dist_to_hull_l1(V: np.ndarray, x: np.ndarray) -> float:
    """L1 distance of x to conv(V) (LP: min |V^T l - x|_1, l >= 0, sum l = 1)."""
    m, k = V.shape
    A_eq = np.vstack([np.hstack([V.T, np.eye(k), -np.eye(k)]), np.r_[np.ones(m), np.zeros(2 * k)][None, :]])
    # HiGHS directly: cddlib's simplex is slow on this wide LP (one column per point)
    res = linprog(np.r_[np.zeros(m), np.ones(2 * k)], A_eq=A_eq, b_eq=np.r_[x, 1.0], bounds=(0.0, None), method="highs")
    if res.status != 0:
        raise SolverError(f"hull-distance LP failed: {res.message}")
    return float(res.fun)


def _facet_rows(Az: np.ndarray, bz: np.ndarray, V: np.ndarray, tol: float) -> np.ndarray:
    """Rows of a valid H-rep of the full-dimensional conv(V) that are facets, one per
    hyperplane: the points on row i (within ``tol``) must span a hyperplane (affine rank
    k - 1). Any other row touches conv(V) in a lower-dimensional face and is redundant."""
    k = Az.shape[1]
    keep = np.zeros(len(bz), dtype=bool)
    tight = np.abs(V @ Az.T - bz) <= tol
    for i in np.flatnonzero(tight.sum(axis=0) >= k):
        T = V[tight[:, i]]
        keep[i] = np.linalg.matrix_rank(T[1:] - T[0], tol=tol) == k - 1
    rows = np.flatnonzero(keep)
    return rows[_unique_rows(np.hstack([Az[rows], bz[rows, None]]), tol)]


def _cdd_v_to_h(Vz, Rz, Lz, tol, verify=None):
    """Facets of conv(Vz)+cone(Rz)+lin(Lz) with cddlib, tried in several row orders.

    Each result is checked both ways: every generator satisfies every facet (nothing cut
    off), and, for pointed sets, the vertices and extreme rays of the facets' polyhedron are
    input generators (no facet missing; float cddlib can drop facets of degenerate inputs).
    ``verify`` (bounded point sets) replaces the completeness check: it is called with each
    sound (Az, bz), raises SolverError to reject it, and its result is returned.
    """
    k = Vz.shape[1]
    G = np.vstack(
        [
            np.hstack([np.ones((len(Vz), 1)), Vz]),
            np.hstack([np.zeros((len(Rz), 1)), Rz]),
            np.hstack([np.zeros((len(Lz), 1)), Lz]),
        ]
    )
    lin = set(range(len(Vz) + len(Rz), len(G)))
    scale = max(1.0, np.abs(Vz).max(initial=0.0))
    last: Exception | None = None
    for order in (None, cdd.RowOrderType.LEX_MIN, cdd.RowOrderType.MAX_INDEX, cdd.RowOrderType.RANDOM_ROW):
        try:
            mat = cdd.matrix_from_array(G, lin_set=lin, rep_type=cdd.RepType.GENERATOR)
            H = cdd.copy_inequalities(cdd.polyhedron_from_matrix(mat, row_order=order))
        except RuntimeError as exc:
            last = exc
            continue
        Hm = np.array(H.array, dtype=float).reshape(-1, k + 1)
        if H.lin_set:  # equalities in full-dimensional coordinates: split into pairs
            L = sorted(H.lin_set)
            Hm = np.vstack([Hm, -Hm[L]])
        bz, Az = Hm[:, 0], -Hm[:, 1:]
        Az, bz, zero = _normalize_rows(Az, bz)
        Az, bz = Az[~zero], bz[~zero]
        sound = (
            np.max(Az @ Vz.T - bz[:, None], initial=0.0) <= tol * scale
            and np.max(Az @ Rz.T, initial=0.0) <= tol
            and np.max(np.abs(Az @ Lz.T), initial=0.0) <= tol
        )
        if sound and verify is not None:
            try:
                return verify(Az, bz)
            except (QhullError, SolverError) as exc:
                last = exc
                continue
        if sound and len(Lz) == 0:
            try:
                pts, rays, _ = _cdd_h_to_v(Az, bz, tol)
            except SolverError as exc:
                last = exc
                continue
            near = lambda X, Y: len(Y) > 0 and np.all(cKDTree(Y).query(X)[0] <= 1e3 * tol * scale)
            sound = (len(pts) == 0 or near(pts, Vz)) and (len(rays) == 0 or near(rays, Rz / np.linalg.norm(Rz, axis=1, keepdims=True)))
        if sound:
            return Az, bz
        last = SolverError("cddlib facets do not match the generators")
    raise SolverError(f"cddlib facet enumeration failed: {last}")


# ---------------------------------------------------------------------------------------
# canonical description
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Canon:
    """Affine hull x0 + N z and the inequalities Az z <= bz that are strict somewhere."""

    empty: bool
    x0: np.ndarray | None = None
    N: np.ndarray | None = None  # n x k, orthonormal
    W: np.ndarray | None = None  # n x (n-k), orthonormal complement (equality normals)
    Az: np.ndarray | None = None
    bz: np.ndarray | None = None
    centre: np.ndarray | None = None  # relative Chebyshev centre (z coordinates), None: not computed
    radius: float | None = None  # relative Chebyshev radius, None: not computed
    bounded: bool = True
    rows: np.ndarray | None = None  # row of the polytope's A that each row of Az comes from

    @property
    def k(self) -> int:
        return -1 if self.empty else self.N.shape[1]


@dataclass(frozen=True)
class _VRep:
    vertices: np.ndarray
    rays: np.ndarray
    lines: np.ndarray
    keep: np.ndarray | None = None  # irredundant rows of canon.Az, when known

    def __post_init__(self):
        for name in ("vertices", "rays", "lines"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))


# ---------------------------------------------------------------------------------------
# the Polytope
# ---------------------------------------------------------------------------------------


class Polytope:
    """Closed convex polyhedron {x | A x <= b, Ae x = be} in R^n (immutable).

    Rows are stored scaled to unit norm; all-zero rows that hold are dropped, a violated
    one makes the set empty. "Polytope" is used loosely: unbounded sets, lower-dimensional
    sets and the empty set are all valid values. Operators:

    ``P & Q`` intersection, ``P + Q`` Minkowski sum, ``P + v`` translation, ``P - Q``
    Pontryagin difference, ``P - v`` translation, ``M @ P`` linear image, ``a * P``
    scaling, ``-P`` point reflection, ``P <= Q`` containment, ``P == Q`` set equality
    (within ``TOL``), ``x in P`` point membership, ``P | Q`` union (a PolytopeUnion).
    """

    __slots__ = ("_A", "_b", "_Ae", "_be", "_n", "_cache")
    __array_ufunc__ = None  # make ``ndarray @ Polytope`` call Polytope.__rmatmul__
    __hash__ = None  # equality is set equality with a tolerance

    def __init__(self, A: ArrayLike, b: ArrayLike, Ae: ArrayLike | None = None, be: ArrayLike | None = None):
        """Build {x | A x <= b, Ae x = be}; A is (m, n), b is (m,); rows of b = +inf are dropped."""
        A = np.atleast_2d(np.asarray(A, dtype=float))
        b = np.atleast_1d(np.asarray(b, dtype=float)).ravel()
        if A.ndim != 2 or A.shape[1] < 1:
            raise ValueError(f"A must be a 2-D array with at least one column, got shape {A.shape}")
        n = A.shape[1]
        if b.shape[0] != A.shape[0]:
            raise ValueError(f"A has {A.shape[0]} rows but b has {b.shape[0]} entries")
        if Ae is None:
            Ae, be = np.zeros((0, n)), np.zeros(0)
        else:
            Ae = np.asarray(Ae, dtype=float).reshape(-1, n)
            be = np.atleast_1d(np.asarray(be, dtype=float)).ravel()
            if be.shape[0] != Ae.shape[0]:
                raise ValueError(f"Ae has {Ae.shape[0]} rows but be has {be.shape[0]} entries")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(Ae)) and np.all(np.isfinite(be))):
            raise ValueError("A, Ae and be must be finite")
        if np.any(np.isnan(b)):
            raise ValueError("b must not contain NaN")
        empty = bool(np.any(b == -np.inf))
        keep = b < np.inf
        A, b = A[keep], b[keep]
        A, b, zero = _normalize_rows(A, np.where(np.isfinite(b), b, 0.0))
        empty |= bool(np.any(b[zero] < -TOL))
        A, b = A[~zero], b[~zero]
        Ae, be, zero_e = _normalize_rows(Ae, be)
        empty |= bool(np.any(np.abs(be[zero_e]) > TOL))
        Ae, be = Ae[~zero_e], be[~zero_e]
        if empty:
            A, b, Ae, be = _empty_rows(n)
        self._set(A, b, Ae, be)

    def _set(self, A, b, Ae, be, cache=None):
        self._A = _readonly(A)
        self._b = _readonly(b)
        self._Ae = _readonly(Ae)
        self._be = _readonly(be)
        self._n = self._A.shape[1]
        self._cache = dict(cache or {})

    @classmethod
    def _raw(cls, A, b, Ae, be, cache=None) -> Polytope:
        """Internal constructor for rows that are already unit-norm and nonzero."""
        P = cls.__new__(cls)
        n = np.shape(A)[1]
        P._set(
            np.reshape(A, (-1, n)),
            np.ravel(b),
            np.reshape(Ae, (-1, n)) if Ae is not None else np.zeros((0, n)),
            np.ravel(be) if be is not None else np.zeros(0),
            cache,
        )
        return P

    # -- constructors -------------------------------------------------------------------

    @classmethod
    def from_vertices(
        cls, vertices: ArrayLike, rays: ArrayLike | None = None, lines: ArrayLike | None = None, *, tol: float = TOL
    ) -> Polytope:
        """conv(vertices) + cone(rays) + span(lines); vertices is (k, n). No vertices: empty."""
        V = np.asarray(vertices, dtype=float)
        if V.ndim != 2:
            raise ValueError(f"vertices must be a (k, n) array, got shape {V.shape}")
        n = V.shape[1]
        R = np.zeros((0, n)) if rays is None else np.asarray(rays, dtype=float).reshape(-1, n)
        L = np.zeros((0, n)) if lines is None else np.asarray(lines, dtype=float).reshape(-1, n)
        if n < 1:
            raise ValueError("vertices must have at least one column")
        if not (np.all(np.isfinite(V)) and np.all(np.isfinite(R)) and np.all(np.isfinite(L))):
            raise ValueError("generators must be finite")
        return _from_generators(V, R, L, tol)

    @classmethod
    def box(cls, lower: ArrayLike, upper: ArrayLike) -> Polytope:
        """Axis-aligned box {lower <= x <= upper}; infinite bounds leave that side open."""
        lo = np.atleast_1d(np.asarray(lower, dtype=float)).ravel()
        hi = np.atleast_1d(np.asarray(upper, dtype=float)).ravel()
        if lo.shape != hi.shape or lo.size < 1:
            raise ValueError("lower and upper must be nonempty vectors of equal length")
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
            raise ValueError("box bounds must not be NaN")
        n = lo.size
        if np.any(lo > hi):
            return cls.empty(n)
        eye = np.eye(n)
        A = np.vstack([eye, -eye])
        b = np.r_[hi, -lo]
        fin = np.isfinite(b)
        return cls(A[fin], b[fin])

    @classmethod
    def full_space(cls, n: int) -> Polytope:
        """R^n (no constraints; unbounded)."""
        if int(n) < 1:
            raise ValueError("dimension must be >= 1")
        return cls._raw(np.zeros((0, int(n))), np.zeros(0), None, None)

    @classmethod
    def empty(cls, n: int) -> Polytope:
        """The empty subset of R^n."""
        if int(n) < 1:
            raise ValueError("dimension must be >= 1")
        return cls._raw(*_empty_rows(int(n)), cache={"canon": _Canon(empty=True)})

    @classmethod
    def point(cls, x: ArrayLike) -> Polytope:
        """The singleton {x}."""
        x = np.atleast_1d(np.asarray(x, dtype=float)).ravel()
        return cls.from_vertices(x[None, :])

    # -- plain data ---------------------------------------------------------------------

    @property
    def A(self) -> np.ndarray:
        """Inequality normals (m, n), unit rows (read-only)."""
        return self._A

    @property
    def b(self) -> np.ndarray:
        """Inequality offsets (m,) (read-only)."""
        return self._b

    @property
    def Ae(self) -> np.ndarray:
        """Equality normals (p, n), unit rows (read-only)."""
        return self._Ae

    @property
    def be(self) -> np.ndarray:
        """Equality offsets (p,) (read-only)."""
        return self._be

    @property
    def dim(self) -> int:
        """Ambient dimension n."""
        return self._n

    @property
    def n_constraints(self) -> int:
        """Number of stored inequality rows (not necessarily irredundant)."""
        return self._A.shape[0]

    def __repr__(self) -> str:
        return f"Polytope(dim={self._n}, inequalities={len(self._b)}, equalities={len(self._be)})"

    # -- canonical description (cached) ---------------------------------------------------

    def _canon(self) -> _Canon:
        c = self._cache.get("canon")
        if c is None:
            c = _compute_canon(self._A, self._b, self._Ae, self._be, TOL, self._cache.get("ambient_ball"))
            self._cache["canon"] = c
        return c

    def _ball(self) -> tuple[np.ndarray, float]:
        """Relative Chebyshev ball (z coordinates) of a nonempty set."""
        c = self._canon()
        if c.centre is not None:
            return c.centre, float(c.radius)
        ball = self._cache.get("ball")
        if ball is None:
            ball = _chebyshev_lp(c.Az, c.bz) if c.k > 0 else (np.zeros(0), 0.0)
            self._cache["ball"] = ball
        return ball

    def _vrep(self) -> _VRep:
        v = self._cache.get("vrep")
        if v is None:
            c = self._canon()
            centre = self._ball()[0] if (not c.empty and c.bounded and c.k >= 2) else None
            v = _compute_vrep(c, centre, self._n, TOL)
            self._cache["vrep"] = v
        return v

    # -- V-representation -----------------------------------------------------------------

    @property
    def vertices(self) -> np.ndarray:
        """Extreme points (k, n); for sets with lines, points of the minimal faces."""
        return self._vrep().vertices

    @property
    def rays(self) -> np.ndarray:
        """Extreme rays (r, n), unit norm; empty for bounded sets."""
        return self._vrep().rays

    @property
    def lines(self) -> np.ndarray:
        """Basis of the lineality space (l, n), unit norm."""
        return self._vrep().lines

    # -- predicates and scalar properties -------------------------------------------------

    def is_empty(self) -> bool:
        """True iff no point satisfies the constraints (up to ``TOL``)."""
        ball = self._cache.get("ambient_ball")
        if "canon" not in self._cache and ball is not None and ball[1] > TOL:
            return False
        return self._canon().empty

    def is_bounded(self) -> bool:
        """True iff the set is bounded (the empty set is bounded)."""
        return self._canon().bounded

    def affine_dim(self) -> int:
        """Dimension of the affine hull; -1 for the empty set."""
        return self._canon().k

    def affine_hull(self) -> tuple[np.ndarray, np.ndarray]:
        """(x0, N): the affine hull is {x0 + N z}, N an orthonormal (n, k) basis.

        Raises ValueError for the empty set.
        """
        c = self._canon()
        if c.empty:
            raise ValueError("the empty set has no affine hull")
        return c.x0.copy(), c.N.copy()

    def is_full_dimensional(self) -> bool:
        """True iff the set has nonempty interior in R^n (one Chebyshev LP when not cached)."""
        c = self._cache.get("canon")
        if c is not None:
            return c.k == self._n
        if len(self._Ae):
            return self._canon().k == self._n
        ball = self._cache.get("ambient_ball")
        if ball is None:
            ball = _chebyshev_lp(self._A, self._b)
            self._cache["ambient_ball"] = ball
        return ball[1] > TOL

    def overlaps(self, other: Polytope) -> bool:
        """True iff self ∩ other has nonempty interior.

        LP-free when both V-reps are cached and a facet of one has the other on its far
        side; otherwise one Chebyshev LP on the intersection.
        """
        _check_same_dim(self, other)
        for X, Y in ((self, other), (other, self)):
            if "vrep" in Y._cache and len(X._A):
                if Y._known_empty() or np.any(Y.support(-X._A, method="vertex") <= -X._b + TOL):
                    return False
        return self.intersect(other).is_full_dimensional()

    def chebyshev_ball(self, *, relative: bool = False) -> tuple[np.ndarray, float]:
        """(centre, radius) of the largest inscribed ball.

        The ball is in R^n (radius 0 for lower-dimensional sets) unless ``relative``, when
        it is the largest ball within the affine hull. Radius ``inf`` for sets containing
        balls of any size; empty set: (NaN vector, -inf).
        """
        c = self._canon()
        if c.empty:
            return np.full(self._n, np.nan), -np.inf
        if c.k == 0:
            return c.x0.copy(), 0.0
        z, r = self._ball()
        centre = c.x0 + c.N @ z
        if not relative and c.k < self._n:
            return centre, 0.0
        return centre, float(r)

    def volume(self) -> float:
        """n-dimensional volume: 0 for empty or lower-dimensional sets, inf if unbounded.

        Computed by Qhull from the vertices. On nearly degenerate vertex sets (clusters of
        vertices where facets are almost parallel), where Qhull's exact merging gives up
        with QH6271/QH6347 "wide merge", the volume is summed over a triangulation of
        joggled points evaluated at the true vertices (relative error of the joggle's order,
        ~1e-8; see ``_hull_volume``). Degenerate sets (no interior at ``TOL``: the canonical
        description finds their implicit equalities) have volume exactly 0 without Qhull. If
        Qhull cannot triangulate even the joggled points, :class:`~rtctl.errors.SolverError`
        is raised rather than a number from a failed triangulation.
        """
        c = self._canon()
        if c.empty or c.k < self._n:
            return 0.0
        if not c.bounded:
            return np.inf
        V = self.vertices
        if self._n == 1:
            return float(V.max() - V.min())
        vol = _hull_volume(V - c.x0)
        if vol is None:
            raise SolverError(f"volume: Qhull could not triangulate the {len(V)} vertices, even joggled")
        return vol

    # -- membership, support, containment -------------------------------------------------

    def contains(self, points: ArrayLike, tol: float = TOL) -> bool | np.ndarray:
        """Whether point(s) lie in the set within distance ``tol`` of every constraint.

        ``points`` of shape (n,) gives a bool, (k, n) gives a bool array (k,).
        """
        X = np.asarray(points, dtype=float)
        single = X.ndim == 1
        X = np.atleast_2d(X)
        if X.shape[1] != self._n:
            raise ValueError(f"points must have {self._n} columns, got shape {np.shape(points)}")
        if self._canon().empty:
            ok = np.zeros(len(X), dtype=bool)
        else:
            ok = np.all(X @ self._A.T <= self._b + tol, axis=1)
            if len(self._be):
                ok &= np.all(np.abs(X @ self._Ae.T - self._be) <= tol, axis=1)
        return bool(ok[0]) if single else ok

    def __contains__(self, point) -> bool:
        return bool(self.contains(np.asarray(point, dtype=float).ravel()))

    def _vrep_cheap(self) -> bool:
        return "vrep" in self._cache or self._n <= VREP_MAX_DIM

    def support(self, directions: ArrayLike, *, method: Literal["auto", "vertex", "lp"] = "auto") -> float | np.ndarray:
        """Support function h(d) = max{d @ x | x in P}: inf if unbounded, -inf if empty.

        ``directions`` of shape (n,) gives a float, (k, n) gives an array (k,). "vertex"
        uses the generators (LP-free), "lp" one HiGHS LP per direction.
        """
        D = np.asarray(directions, dtype=float)
        single = D.ndim == 1
        D = np.atleast_2d(D)
        if D.shape[1] != self._n:
            raise ValueError(f"directions must have {self._n} columns, got shape {np.shape(directions)}")
        if self.is_empty():
            h = np.full(len(D), -np.inf)
        else:
            if method == "auto":
                method = "vertex" if self._vrep_cheap() else "lp"
            if method == "vertex":
                h = self._support_vertex(D)
            elif method == "lp":
                h = np.array([self._support_lp(d) for d in D])
            else:
                raise ValueError(f"unknown support method {method!r}")
        return float(h[0]) if single else h

    def _support_vertex(self, D: np.ndarray) -> np.ndarray:
        v = self._vrep()
        h = np.max(D @ v.vertices.T, axis=1)
        scale = np.linalg.norm(D, axis=1)
        unb = np.zeros(len(D), dtype=bool)
        if len(v.rays):
            unb |= np.any(D @ v.rays.T > _RANK_TOL * np.maximum(scale, 1.0)[:, None], axis=1)
        if len(v.lines):
            unb |= np.any(np.abs(D @ v.lines.T) > _RANK_TOL * np.maximum(scale, 1.0)[:, None], axis=1)
        h[unb] = np.inf
        return h

    def _support_lp(self, d: np.ndarray) -> float:
        res = _lp(-d, self._A, self._b, self._Ae, self._be)
        if res.status == "unbounded":
            return np.inf
        if res.status == "infeasible":
            return -np.inf
        return -res.fun

    def subset_of(self, other: Polytope, tol: float = TOL, *, method: Literal["auto", "vertex", "lp"] = "auto") -> bool:
        """True iff self ⊆ other within ``tol``: every row of ``other`` bounds self's support."""
        _check_same_dim(self, other)
        if self.is_empty():
            return True
        if other.is_empty():
            return False
        D = np.vstack([other._A, other._Ae, -other._Ae])
        if len(D) == 0:
            return True
        rhs = np.r_[other._b, other._be, -other._be]
        h = self.support(D, method=method)
        return bool(np.all(h <= rhs + tol))

    def __le__(self, other: Polytope) -> bool:
        return self.subset_of(other)

    def __ge__(self, other: Polytope) -> bool:
        return other.subset_of(self)

    def equals(self, other: Polytope, tol: float = TOL) -> bool:
        """Set equality within ``tol`` (mutual containment)."""
        return self.subset_of(other, tol) and other.subset_of(self, tol)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Polytope):
            return NotImplemented
        if other._n != self._n:
            return False
        return self.equals(other)

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) coordinate bounds, ±inf where unbounded; empty set: (+inf, -inf)."""
        E = np.eye(self._n)
        h = self.support(np.vstack([E, -E]))
        return -h[self._n :], h[: self._n]

    # -- set operations ---------------------------------------------------------------------

    def intersect(self, other: Polytope) -> Polytope:
        """self ∩ other (rows stacked; call :meth:`remove_redundancy` to prune)."""
        _check_same_dim(self, other)
        if self._known_empty() or other._known_empty():
            return Polytope.empty(self._n)
        return Polytope._raw(
            np.vstack([self._A, other._A]),
            np.r_[self._b, other._b],
            np.vstack([self._Ae, other._Ae]),
            np.r_[self._be, other._be],
        )

    def __or__(self, other):
        """P | Q: the (generally non-convex) union, a :class:`~rtctl.certify.union.PolytopeUnion`."""
        from rtctl.certify.union import PolytopeUnion

        if isinstance(other, Polytope):
            return PolytopeUnion([self, other], dim=self._n)
        if isinstance(other, PolytopeUnion):
            return PolytopeUnion([self, *other.polytopes], dim=self._n)
        return NotImplemented

    def __and__(self, other: Polytope) -> Polytope:
        if not isinstance(other, Polytope):
            return NotImplemented
        return self.intersect(other)

    def _known_empty(self) -> bool:
        """Emptiness if already known (no LP); False when not yet computed."""
        c = self._cache.get("canon")
        return bool(c is not None and c.empty)

    def translate(self, v: ArrayLike) -> Polytope:
        """{x + v | x in P}."""
        v = _as_vector(v, self._n)
        cache = {}
        c = self._cache.get("canon")
        if c is not None:
            cache["canon"] = c if c.empty else _Canon(**{**c.__dict__, "x0": c.x0 + v})
        vr = self._cache.get("vrep")
        if vr is not None:
            cache["vrep"] = _VRep(vr.vertices + v, vr.rays, vr.lines, vr.keep)
        if "minimal" in self._cache:
            cache["minimal"] = self._cache["minimal"]
        if "ball" in self._cache:
            cache["ball"] = self._cache["ball"]
        if c is not None and c.empty:
            return Polytope.empty(self._n)
        return Polytope._raw(self._A, self._b + self._A @ v, self._Ae, self._be + self._Ae @ v, cache)

    def minkowski_sum(self, other: Polytope) -> Polytope:
        """self ⊕ other = {x + y | x in self, y in other}, via generators."""
        _check_same_dim(self, other)
        if self.is_empty() or other.is_empty():
            return Polytope.empty(self._n)
        if self.affine_dim() == 0:
            return other.translate(self.vertices[0])
        if other.affine_dim() == 0:
            return self.translate(other.vertices[0])
        p, q = self._vrep(), other._vrep()
        V = (p.vertices[:, None, :] + q.vertices[None, :, :]).reshape(-1, self._n)
        R = np.vstack([p.rays, q.rays])
        L = np.vstack([p.lines, q.lines])
        return _from_generators(V, R, L, TOL)

    def __add__(self, other) -> Polytope:
        if isinstance(other, Polytope):
            return self.minkowski_sum(other)
        if isinstance(other, (np.ndarray, list, tuple)):
            return self.translate(other)
        return NotImplemented

    def __radd__(self, other) -> Polytope:
        return self.__add__(other)

    def pontryagin_difference(self, other: Polytope, *, method: Literal["auto", "vertex", "lp"] = "auto") -> Polytope:
        """self ⊖ other = {x | x + other ⊆ self}: row i becomes a_i x <= b_i - h_other(a_i)."""
        _check_same_dim(self, other)
        if other.is_empty():
            return Polytope.full_space(self._n)
        if self.is_empty():
            return Polytope.empty(self._n)
        D = np.vstack([self._A, self._Ae, -self._Ae])
        if len(D) == 0:
            return Polytope.full_space(self._n)
        h = other.support(D, method=method)
        m, p = len(self._b), len(self._be)
        if np.any(~np.isfinite(h)):
            return Polytope.empty(self._n)
        hi, lo = h[m : m + p], -h[m + p :]
        if np.any(hi - lo > TOL):  # other is not flat along an equality normal of self
            return Polytope.empty(self._n)
        return Polytope(self._A, self._b - h[:m], self._Ae, self._be - hi)

    def __sub__(self, other) -> Polytope:
        if isinstance(other, Polytope):
            return self.pontryagin_difference(other)
        if isinstance(other, (np.ndarray, list, tuple)):
            return self.translate(-_as_vector(other, self._n))
        return NotImplemented

    def affine_map(self, M: ArrayLike, c: ArrayLike | None = None) -> Polytope:
        """Image {M x + c | x in P}; M is (p, n) of any rank or a scalar.

        Invertible square maps transform the H-rep directly; every other map goes through
        the generators (so singular maps give lower-dimensional images).
        """
        M = np.asarray(M, dtype=float)
        if M.ndim == 0:
            M = float(M) * np.eye(self._n)
        if M.ndim != 2 or M.shape[1] != self._n:
            raise ValueError(f"map must have {self._n} columns, got shape {M.shape}")
        p = M.shape[0]
        c = np.zeros(p) if c is None else _as_vector(c, p)
        if self.is_empty():
            return Polytope.empty(p)
        if p == self._n and np.linalg.cond(M) < 1e10:
            Minv = np.linalg.inv(M)
            A, Ae = self._A @ Minv, self._Ae @ Minv
            return Polytope(A, self._b + A @ c, Ae, self._be + Ae @ c)
        v = self._vrep()
        return _from_generators(v.vertices @ M.T + c, v.rays @ M.T, v.lines @ M.T, TOL)

    def __rmatmul__(self, M) -> Polytope:
        return self.affine_map(M)

    def __mul__(self, s) -> Polytope:
        if np.ndim(s) == 0:
            return self.affine_map(float(s))
        return NotImplemented

    __rmul__ = __mul__

    def __neg__(self) -> Polytope:
        return self.affine_map(-1.0)

    def preimage(self, M: ArrayLike, c: ArrayLike | None = None) -> Polytope:
        """{x in R^q | M x + c in P} for M of shape (n, q) (any rank)."""
        M = np.asarray(M, dtype=float)
        if M.ndim == 0:
            M = float(M) * np.eye(self._n)
        if M.ndim != 2 or M.shape[0] != self._n:
            raise ValueError(f"map must have {self._n} rows, got shape {M.shape}")
        c = np.zeros(self._n) if c is None else _as_vector(c, self._n)
        if self._known_empty():
            return Polytope.empty(M.shape[1])
        return Polytope(self._A @ M, self._b - self._A @ c, self._Ae @ M, self._be - self._Ae @ c)

    def project(
        self, dims: Iterable[int], *, method: Literal["auto", "vertex", "fourier", "block"] = "auto"
    ) -> Polytope:
        """Orthogonal projection onto coordinates ``dims`` (in that order).

        "vertex": project the generators and take the hull (Qhull when bounded);
        "fourier": substitute equalities, then Fourier-Motzkin with redundancy removal after
        every eliminated variable; "block": cddlib block elimination. "auto" is "vertex"
        for bounded sets and "fourier" otherwise. The result is irredundant.
        """
        dims = [int(d) for d in dims]
        if not dims or len(set(dims)) != len(dims) or min(dims) < 0 or max(dims) >= self._n:
            raise ValueError(f"dims must be distinct indices in [0, {self._n}), got {dims}")
        if self.is_empty():
            return Polytope.empty(len(dims))
        if dims == list(range(self._n)):
            return self.remove_redundancy()
        if method == "auto":
            method = "vertex" if self.is_bounded() else "fourier"
        if method == "vertex":
            v = self._vrep()
            return _from_generators(v.vertices[:, dims], v.rays[:, dims], v.lines[:, dims], TOL)
        if method == "fourier":
            return _project_fourier(self, dims)
        if method == "block":
            return _project_block(self, dims)
        raise ValueError(f"unknown projection method {method!r}")

    def remove_redundancy(
        self, *, method: Literal["auto", "qhull", "lp", "cdd"] = "auto", return_indices: bool = False
    ) -> Polytope | tuple[Polytope, np.ndarray]:
        """Same set with irredundant rows; implicit equalities become explicit equalities.

        Equalities come out as an orthonormal basis of the affine hull's normal space and
        inequalities as unit normals within the affine hull. "qhull" (bounded sets: from the
        halfspace intersection, LP-free; the default for bounded sets), "lp" (one certified
        LP per row; the default otherwise), "cdd" (cddlib's own floating-point redundancy
        LPs, uncertified; falls back to "lp" on a cddlib numerical failure).

        ``return_indices=True`` returns ``(P, idx)`` instead: ``P.A[j]``, ``P.b[j]`` is the
        kept inequality row ``idx[j]`` of ``self.A``, ``self.b`` (the same row when ``self``
        has no equalities, explicit or implicit; otherwise that row restricted to the affine
        hull and rescaled to unit norm). Rows that are redundant, implicit equalities, or
        constant on the affine hull are not in ``idx``; of several rows describing the same
        facet one is kept. The empty set and points give an empty ``idx``.
        """
        P, rows = self._irredundant(method)
        return (P, rows) if return_indices else P

    def _irredundant(self, method: str) -> tuple[Polytope, np.ndarray]:
        if self._cache.get("minimal") and method == "auto":
            return self, np.arange(len(self._b))
        c = self._canon()
        n = self._n
        none = np.zeros(0, dtype=int)
        if c.empty:
            return Polytope.empty(n), none
        if c.k == 0:
            P = Polytope._raw(np.zeros((0, n)), np.zeros(0), c.W.T, c.W.T @ c.x0,
                              {"canon": c, "minimal": True, **_vcache(self)})
            return P, none
        if method == "auto":
            method = "qhull" if c.bounded else "lp"
        if method == "qhull":
            if not c.bounded:
                raise ValueError("the 'qhull' redundancy method needs a bounded set")
            try:
                keep = self._vrep().keep
            except (QhullError, SolverError):  # no vertex enumeration succeeded: LPs need none
                keep = None
            if keep is None:  # V-rep came from the cddlib fallback (or failed)
                keep = _irredundant_lp(c.Az, c.bz, TOL)
        elif method == "lp":
            keep = _irredundant_lp(c.Az, c.bz, TOL)
        elif method == "cdd":
            try:
                keep = _irredundant_cdd(c.Az, c.bz)
            except RuntimeError:
                keep = _irredundant_lp(c.Az, c.bz, TOL)
        else:
            raise ValueError(f"unknown redundancy method {method!r}")
        keep = np.asarray(keep, dtype=int)
        Az, bz = c.Az[keep], c.bz[keep]
        A = Az @ c.N.T
        b = bz + A @ c.x0
        canon = _Canon(**{**c.__dict__, "Az": Az, "bz": bz, "rows": np.arange(len(keep))})
        cache = {"canon": canon, "minimal": True}
        vr = self._cache.get("vrep")
        if vr is not None:
            cache["vrep"] = _VRep(vr.vertices, vr.rays, vr.lines, np.arange(len(keep)))
        rows = c.rows[keep] if c.rows is not None else keep
        return Polytope._raw(A, b, c.W.T, c.W.T @ c.x0, cache), rows

    # -- sampling ---------------------------------------------------------------------------

    def sample(
        self,
        n_points: int,
        rng: np.random.Generator | int | None = None,
        *,
        method: Literal["auto", "hit_and_run", "rejection"] = "auto",
        thin: int | None = None,
    ) -> np.ndarray:
        """``n_points`` random points (n_points, n) of a nonempty bounded set.

        "rejection": exactly uniform, from the bounding box (full-dimensional sets only);
        "hit_and_run": asymptotically uniform Markov chain in the affine hull, started at
        the Chebyshev centre, keeping every ``thin``-th point. "auto" uses rejection when
        the set fills at least 5 % of its bounding box.
        """
        rng = np.random.default_rng(rng)
        c = self._canon()
        if c.empty:
            raise ValueError("cannot sample from an empty set")
        if not c.bounded:
            raise ValueError("cannot sample uniformly from an unbounded set")
        n_points = int(n_points)
        if c.k == 0:
            return np.repeat(c.x0[None, :], n_points, axis=0)
        if method == "auto":
            method = "hit_and_run"
            if c.k == self._n:
                lo, hi = self.bounding_box()
                if self.volume() >= 0.05 * np.prod(hi - lo):
                    method = "rejection"
        if method == "rejection":
            if c.k < self._n:
                raise ValueError("rejection sampling needs a full-dimensional set")
            lo, hi = self.bounding_box()
            out: list[np.ndarray] = []
            got = 0
            for _ in range(10_000):
                X = rng.uniform(lo, hi, size=(max(64, 2 * n_points), self._n))
                X = X[self.contains(X, tol=0.0)]
                out.append(X)
                got += len(X)
                if got >= n_points:
                    return np.vstack(out)[:n_points]
            raise SolverError("rejection sampling accepted too few points")
        if method == "hit_and_run":
            return _hit_and_run(c, self._ball()[0], n_points, rng, thin)
        raise ValueError(f"unknown sampling method {method!r}")


# ---------------------------------------------------------------------------------------
# module functions
# ---------------------------------------------------------------------------------------


def convex_hull(polytopes: Iterable[Polytope]) -> Polytope:
    """Convex hull of a finite union of polytopes (closure of the hull for unbounded ones)."""
    polys = list(polytopes)
    if not polys:
        raise ValueError("convex_hull needs at least one polytope")
    n = polys[0].dim
    for P in polys:
        _check_same_dim(polys[0], P)
    polys = [P for P in polys if not P.is_empty()]
    if not polys:
        return Polytope.empty(n)
    vr = [P._vrep() for P in polys]
    return _from_generators(
        np.vstack([v.vertices for v in vr]),
        np.vstack([v.rays for v in vr]),
        np.vstack([v.lines for v in vr]),
        TOL,
    )


# ---------------------------------------------------------------------------------------
# internals
# ---------------------------------------------------------------------------------------


def _empty_rows(n: int):
    A = np.zeros((2, n))
    A[0, 0], A[1, 0] = 1.0, -1.0
    return A, np.array([-1.0, -1.0]), np.zeros((0, n)), np.zeros(0)


def _check_same_dim(P: Polytope, Q: Polytope) -> None:
    if not isinstance(Q, Polytope):
        raise TypeError(f"expected a Polytope, got {type(Q).__name__}")
    if P.dim != Q.dim:
        raise ValueError(f"dimension mismatch: {P.dim} vs {Q.dim}")


def _as_vector(v, n: int) -> np.ndarray:
    v = np.asarray(v, dtype=float).ravel()
    if v.shape != (n,):
        raise ValueError(f"expected a vector of length {n}, got shape {v.shape}")
    return v


def _vcache(P: Polytope) -> dict:
    return {"vrep": P._cache["vrep"]} if "vrep" in P._cache else {}


def _compute_canon(A, b, Ae, be, tol, ball=None) -> _Canon:
    """Affine hull, implicit equalities, relative Chebyshev ball and boundedness.

    ``ball``: the ambient Chebyshev ball of {A x <= b}, when known and Ae is empty.
    """
    n = A.shape[1]
    if len(Ae):
        ball = None
    idx = np.arange(len(A))
    while True:
        par = _affine_param(Ae, be, n, tol)
        if par is None:
            return _Canon(empty=True)
        x0, N, W = par
        k = N.shape[1]
        Az = A @ N
        bz = b - A @ x0
        norms = np.linalg.norm(Az, axis=1)
        const = norms <= 1e-10
        if np.any(bz[const] < -tol):
            return _Canon(empty=True)
        live = ~const
        Az, bz = Az[live] / norms[live, None], bz[live] / norms[live]
        A_live, b_live, idx = A[live], b[live], idx[live]
        if k == 0:
            return _Canon(False, x0, N, W, Az, bz, np.zeros(0), 0.0, True, idx)
        if ball is not None and len(Az) == len(A):
            centre, r = ball
        else:
            centre, r = _chebyshev_lp(Az, bz)
        ball = None
        if r < -tol or centre is None:
            return _Canon(empty=True)
        if r > tol:
            bounded = r < np.inf and _is_bounded_fulldim(Az, tol)
            return _Canon(False, x0, N, W, Az, bz, centre, r, bounded, idx)
        imp = _implicit_rows(Az, bz, tol)
        if len(imp) == 0:  # thin but strictly feasible everywhere: keep as full-dimensional
            bounded = _is_bounded_fulldim(Az, tol)
            return _Canon(False, x0, N, W, Az, bz, centre, max(r, 0.0), bounded, idx)
        rest = np.setdiff1d(np.arange(len(bz)), imp)
        Ae = np.vstack([Ae, A_live[imp]])
        be = np.r_[be, b_live[imp]]
        A, b, idx = A_live[rest], b_live[rest], idx[rest]


def _compute_vrep(c: _Canon, centre: np.ndarray | None, n: int, tol: float) -> _VRep:
    if c.empty:
        return _VRep(np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, n)), np.zeros(0, dtype=int))
    k = c.k
    if k == 0:
        return _VRep(c.x0[None, :].copy(), np.zeros((0, n)), np.zeros((0, n)), np.zeros(0, dtype=int))
    if c.bounded:
        try:
            Vz, keep = _hrep_to_vrep_bounded(c.Az, c.bz, centre, tol)
        except (QhullError, SolverError):
            try:
                Vz, keep = _hrep_to_vrep_preconditioned(c.Az, c.bz, tol)
            except (QhullError, SolverError):
                Vz, keep = _cdd_h_to_v(c.Az, c.bz, tol)[0], None
        return _VRep(c.x0 + Vz @ c.N.T, np.zeros((0, n)), np.zeros((0, n)), keep)
    Vz, Rz, Lz = _cdd_h_to_v(c.Az, c.bz, tol)
    R = Rz @ c.N.T
    L = Lz @ c.N.T
    return _VRep(c.x0 + Vz @ c.N.T, R, L, None)


def _from_generators(V: np.ndarray, R: np.ndarray, L: np.ndarray, tol: float) -> Polytope:
    """Polytope conv(V)+cone(R)+span(L) with canonical H-rep (irredundant when bounded).

    The affine hull is found from the spread of the generators: a direction along which the
    points spread by at most ``tol`` and no ray or line moves is treated as flat.
    """
    n = V.shape[1]
    if len(V) == 0:
        return Polytope.empty(n)
    R = R.reshape(-1, n)
    L = L.reshape(-1, n)
    R = R[np.linalg.norm(R, axis=1) > _ZERO_ROW]
    L = L[np.linalg.norm(L, axis=1) > _ZERO_ROW]
    if len(R):
        R = R / np.linalg.norm(R, axis=1, keepdims=True)
    if len(L):
        L = L / np.linalg.norm(L, axis=1, keepdims=True)
    scale = max(1.0, np.abs(V).max())
    V = V[_unique_rows(V, tol * 1e-2 * scale)]
    x0 = V.mean(axis=0)
    D = np.vstack([V - x0, R, L])
    # right singular vectors of the tall D from its n x n QR triangle: a full SVD of D would
    # also build the (m x m) left factor (35 s for 25 000 projected vertices)
    _, _, Vt = np.linalg.svd(np.linalg.qr(D, mode="r") if len(D) > n else D, full_matrices=True)
    spread = np.ptp((V - x0) @ Vt.T, axis=0)
    moves = np.zeros(n, dtype=bool)
    if len(R) or len(L):
        moves = np.any(np.abs(np.vstack([R, L]) @ Vt.T) > _RANK_TOL, axis=0)
    live = (spread > tol) | moves
    N = Vt[live].T
    W = Vt[~live].T
    k = N.shape[1]
    Ae, be = W.T, W.T @ x0
    if k == 0:
        canon = _Canon(False, x0, N, W, np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0, True, np.zeros(0, dtype=int))
        vrep = _VRep(x0[None, :].copy(), np.zeros((0, n)), np.zeros((0, n)), np.zeros(0, dtype=int))
        return Polytope._raw(np.zeros((0, n)), np.zeros(0), Ae, be, {"canon": canon, "vrep": vrep, "minimal": True})
    Vz, Rz, Lz = (V - x0) @ N, R @ N, L @ N
    Az, bz, Vext = _vrep_to_hrep_fulldim(Vz, Rz, Lz, tol)
    A = Az @ N.T
    b = bz + A @ x0
    bounded = len(R) == 0 and len(L) == 0
    canon = _Canon(False, x0, N, W, Az, bz, None, None, bounded, np.arange(len(bz)))
    cache: dict = {"minimal": bounded, "canon": canon}
    if bounded:
        cache["vrep"] = _VRep(x0 + Vext @ N.T, np.zeros((0, n)), np.zeros((0, n)), np.arange(len(bz)))
    return Polytope._raw(A, b, Ae, be, cache)


def _irredundant_lp(Az: np.ndarray, bz: np.ndarray, tol: float) -> np.ndarray:
    """Rows of {Az z <= bz} (full-dimensional) that are not implied by the others (HiGHS)."""
    m = len(bz)
    keep = np.zeros(m, dtype=bool)
    # among (near-)identical normals only the smallest offset can matter
    order = np.argsort(bz, kind="stable")
    keep[order[_unique_rows(Az[order], 1e-12)]] = True
    for i in np.flatnonzero(keep):
        keep[i] = False
        others = np.flatnonzero(keep)
        A_ub = np.vstack([Az[others], Az[i]])
        b_ub = np.r_[bz[others], bz[i] + 1.0]
        res = _lp(-Az[i], A_ub, b_ub)
        if res.status != "optimal" or -res.fun > bz[i] + tol:
            keep[i] = True
    return np.flatnonzero(keep)


def _irredundant_cdd(Az: np.ndarray, bz: np.ndarray) -> np.ndarray:
    mat = cdd.matrix_from_array(np.hstack([bz[:, None], -Az]), rep_type=cdd.RepType.INEQUALITY)
    red = cdd.redundant_rows(mat)
    return np.array([i for i in range(len(bz)) if i not in red], dtype=int)


def _substitute_equalities(A, b, Ae, be, elim: list[int]):
    """Eliminate columns ``elim`` that some equality involves, by substitution.

    Returns (A, b, Ae, be, substituted): the substituted columns are zero in every
    returned row, and no returned equality involves a column of ``elim`` any more.
    """
    A, b, Ae, be = A.copy(), b.copy(), Ae.copy(), be.copy()
    left = list(elim)
    substituted: list[int] = []
    used = np.zeros(len(Ae), dtype=bool)
    while left:
        free = np.flatnonzero(~used)
        if len(free) == 0:
            break
        C = np.abs(Ae[np.ix_(free, left)])
        if C.size == 0 or C.max() <= 1e-9:
            break
        r_i, j_i = np.unravel_index(np.argmax(C), C.shape)
        r, j = free[r_i], left[j_i]
        used[r] = True
        piv, pb = Ae[r] / Ae[r, j], be[r] / Ae[r, j]  # x_j = pb - sum_{l != j} piv_l x_l
        b -= A[:, j] * pb
        A -= np.outer(A[:, j], piv)
        rest = np.flatnonzero(~used)
        be[rest] -= Ae[rest, j] * pb
        Ae[rest] -= np.outer(Ae[rest, j], piv)
        A[:, j] = 0.0
        Ae[:, j] = 0.0
        left.remove(j)
        substituted.append(j)
    Ae, be = Ae[~used], be[~used]
    if left:
        Ae[:, left] = 0.0  # coefficients below the pivot threshold
    return A, b, Ae, be, substituted


def _reorder(P: Polytope, kept_sorted: list[int], dims: list[int]) -> Polytope:
    perm = [kept_sorted.index(d) for d in dims]
    return Polytope(P.A[:, perm], P.b, P.Ae[:, perm], P.be)


def _project_fourier(P: Polytope, dims: list[int]) -> Polytope:
    """Fourier-Motzkin elimination, pruning after every step, in shrinking coordinates."""
    Q = P.remove_redundancy()
    A, b, Ae, be = Q.A, Q.b, Q.Ae, Q.be
    cols = list(range(P.dim))
    elim = [j for j in cols if j not in dims]
    while elim:
        pos = [cols.index(j) for j in elim]
        A, b, Ae, be, gone = _substitute_equalities(A, b, Ae, be, pos)
        if gone:
            keep = [i for i in range(len(cols)) if i not in gone]
            elim = [j for j in elim if cols.index(j) not in gone]
            cols = [cols[i] for i in keep]
            A, Ae = A[:, keep], Ae[:, keep]
        if not elim:
            break
        # eliminate the variable that creates the fewest rows
        pos = [cols.index(j) for j in elim]
        counts = [np.sum(A[:, p] > 1e-12) * np.sum(A[:, p] < -1e-12) for p in pos]
        p = pos[int(np.argmin(counts))]
        a = A[:, p]
        up, dn = a > 1e-12, a < -1e-12
        zero = ~(up | dn)
        Au, bu = A[up] / a[up][:, None], b[up] / a[up]
        Ad, bd = A[dn] / -a[dn][:, None], b[dn] / -a[dn]
        A2 = np.vstack([A[zero], (Au[:, None, :] + Ad[None, :, :]).reshape(-1, len(cols))])
        b2 = np.r_[b[zero], (bu[:, None] + bd[None, :]).ravel()]
        keep = [i for i in range(len(cols)) if i != p]
        elim.remove(cols[p])
        cols = [cols[i] for i in keep]
        cur = Polytope(A2[:, keep], b2, Ae[:, keep], be)
        if cur.is_empty():
            return Polytope.empty(len(dims))
        cur = cur.remove_redundancy()
        A, b, Ae, be = cur.A, cur.b, cur.Ae, cur.be
    return _reorder(Polytope(A, b, Ae, be), cols, dims).remove_redundancy()


def _project_block(P: Polytope, dims: list[int]) -> Polytope:
    n = P.dim
    elim = [j for j in range(n) if j not in dims]
    rows = np.vstack([np.hstack([P.b[:, None], -P.A]), np.hstack([P.be[:, None], -P.Ae])])
    lin = set(range(len(P.b), len(rows)))
    if len(rows) == 0:
        return Polytope.full_space(len(dims))
    mat = cdd.matrix_from_array(rows, lin_set=lin, rep_type=cdd.RepType.INEQUALITY)
    try:
        out = cdd.block_elimination(mat, {j + 1 for j in elim})
    except RuntimeError as exc:
        raise SolverError(f"cddlib block elimination failed: {exc}") from exc
    H = np.array(out.array, dtype=float).reshape(-1, len(dims) + 1)
    L = sorted(out.lin_set)
    ineq = np.setdiff1d(np.arange(len(H)), L)
    keep_cols = sorted(dims)
    sub = Polytope(-H[ineq, 1:], H[ineq, 0], -H[L, 1:], H[L, 0]) if len(H) else Polytope.full_space(len(dims))
    return _reorder(sub, keep_cols, dims).remove_redundancy()


def _hit_and_run(c: _Canon, centre: np.ndarray, n_points: int, rng: np.random.Generator, thin: int | None) -> np.ndarray:
    k = c.k
    thin = int(thin) if thin is not None else max(5, 2 * k)
    burn = 20 * k + 50
    z = np.array(centre, dtype=float)
    Az, bz = c.Az, c.bz
    out = np.empty((n_points, k))
    total = burn + n_points * thin
    got = 0
    for it in range(total):
        u = rng.normal(size=k)
        u /= np.linalg.norm(u)
        au = Az @ u
        slack = np.maximum(bz - Az @ z, 0.0)
        with np.errstate(divide="ignore"):
            t = slack / au
        tmax = np.min(t[au > 1e-14], initial=np.inf)
        tmin = np.max(t[au < -1e-14], initial=-np.inf)
        if not (np.isfinite(tmax) and np.isfinite(tmin)):
            raise SolverError("hit-and-run met an unbounded direction")
        z = z + rng.uniform(tmin, tmax) * u
        if it >= burn and (it - burn) % thin == thin - 1:
            out[got] = z
            got += 1
    return c.x0 + out[:got] @ c.N.T
