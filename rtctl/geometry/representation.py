"""H- and V-representation conversions of polytopes, with Qhull and cddlib.

Bounded sets: Qhull both ways (halfspace intersection about the Chebyshev centre for
H -> V, which also gives the irredundant rows; convex hull for V -> H, with verified
fallbacks to Qhull allowing wide merges and to cddlib). Unbounded sets: cddlib's double
description, each result checked against the other representation. Every Qhull call of
the geometry layer is in this module. Redundancy removal by LP or by cddlib is here too.
"""

from __future__ import annotations

import math

import cdd
import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree

from rtctl.errors import SolverError
from rtctl.geometry.lp import chebyshev_lp, dist_to_hull_l1, solve_lp
from rtctl.geometry.rows import RANK_TOL, ZERO_ROW, normalize_rows, unique_rows

__all__ = [
    "cdd_h_to_v",
    "cdd_v_to_h",
    "facet_rows",
    "hrep_to_vrep_bounded",
    "hrep_to_vrep_preconditioned",
    "hull_volume",
    "irredundant_cdd",
    "irredundant_lp",
    "is_bounded_fulldim",
    "merge_facets",
    "qhull_facets",
    "qhull_options",
    "verified_hull",
    "vrep_to_hrep_fulldim",
]


def is_bounded_fulldim(Az: np.ndarray, tol: float) -> bool:
    """Whether a nonempty {z | Az z <= bz} (unit rows) is bounded: recession cone {0}.

    Equivalent to the origin lying strictly inside conv(rows of Az); tested with Qhull
    (LP-free), falling back to the LP max{-1 @ Az d | -1 <= Az d <= 0} = 0 on Qhull trouble.
    """
    m, k = Az.shape
    if k == 0:
        return True
    if m <= k or np.linalg.matrix_rank(Az, tol=RANK_TOL) < k:
        return False
    if k == 1:
        return bool(np.any(Az[:, 0] > 0) and np.any(Az[:, 0] < 0))
    try:
        hull = ConvexHull(Az, qhull_options=qhull_options(k))
        return bool(np.all(hull.equations[:, -1] < -1e-10))
    except QhullError:
        pass
    res = solve_lp(Az.sum(axis=0), np.vstack([Az, -Az]), np.r_[np.zeros(m), np.ones(m)])
    if res.status != "optimal":
        raise SolverError(f"boundedness LP: {res.status}")
    return res.fun > -tol


def qhull_options(k: int) -> str | None:
    return "Qx" if k > 4 else None


def hrep_to_vrep_bounded(Az, bz, centre, tol):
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
    hs = HalfspaceIntersection(np.hstack([Az, -bz[:, None]]), centre, qhull_options=qhull_options(k))
    pts = hs.intersections
    if not np.all(np.isfinite(pts)):
        raise SolverError("Qhull halfspace intersection returned non-finite vertices")
    pts = pts[unique_rows(pts, tol)]
    # hs.dual_vertices breaks on non-simplicial dual facets (ragged lists): use the facets
    keep = np.unique(np.concatenate([np.asarray(f, dtype=int) for f in hs.dual_facets]))
    return pts, keep


def hrep_to_vrep_preconditioned(Az, bz, tol):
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
        res = solve_lp(-d, Az, bz)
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
    centre, r = chebyshev_lp(Ay, by)
    if centre is None or not r > 0:
        raise SolverError("preconditioning: no interior point")
    Vy, keep = hrep_to_vrep_bounded(Ay, by, centre, tol * min(1.0, float(np.min(s[s > 0]))))
    V = m + Vy @ T.T
    scale = max(1.0, np.abs(V).max(initial=0.0))
    if np.max(Az @ V.T - bz[:, None], initial=0.0) > tol * scale:
        raise SolverError("preconditioned vertex enumeration returned points outside the set")
    return V[unique_rows(V, tol)], keep


def cdd_h_to_v(Az, bz, tol):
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
    is_pt = ~lin & (np.abs(G[:, 0]) > ZERO_ROW)
    pts = G[is_pt, 1:] / G[is_pt, :1]
    rays = G[~is_pt & ~lin, 1:]
    lines = G[lin, 1:]
    rays = rays[np.linalg.norm(rays, axis=1) > ZERO_ROW]
    lines = lines[np.linalg.norm(lines, axis=1) > ZERO_ROW]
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
    return pts[unique_rows(pts, tol)], rays, lines


def hull_volume(V: np.ndarray) -> float | None:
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
        hull = ConvexHull(V, qhull_options=qhull_options(n))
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


def merge_facets(eqs: np.ndarray, tol: float) -> np.ndarray:
    """Unique hyperplanes among Qhull's (normal, offset) rows."""
    return eqs[unique_rows(eqs, tol)]


def vrep_to_hrep_fulldim(Vz, Rz, Lz, tol):
    """H-rep (Az, bz) and extreme points of conv(Vz)+cone(Rz)+lin(Lz), full-dimensional in R^k.

    The extreme points (rows of Vz) are returned for bounded sets, None for unbounded ones;
    for bounded sets the rows are irredundant. Bounded sets go through Qhull with a centrum
    pre-merge; when Qhull gives up on a nearly degenerate point set (QH6271/QH6347 "wide
    merge", QH7088, ...), Qhull allowing wide merges (Q12, then Q14) and then cddlib are
    tried, each result accepted only after :func:`verified_hull` has checked it against the
    points (the wide-merge hulls are often wrong: points 0.8 outside a facet were seen).
    """
    k = Vz.shape[1]
    if len(Rz) or len(Lz):
        Az, bz = cdd_v_to_h(Vz, Rz, Lz, tol)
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
        eqs = merge_facets(hull.equations, tol * 1e-2)
        return eqs[:, :-1], -eqs[:, -1], Vz[np.sort(hull.vertices)]
    verify = lambda Az, bz: verified_hull(Az, bz, Vz, tol)
    attempts = [lambda o=retry: verify(*qhull_facets(Vz, o, tol)) for retry in (f"{opts} Q12", "Qx Q12 Q14")]
    attempts.append(lambda: cdd_v_to_h(Vz, Rz, Lz, tol, verify))
    for attempt in attempts:
        try:
            return attempt()
        except (QhullError, SolverError) as exc:
            last = exc
    raise SolverError(f"facet enumeration failed on a nearly degenerate point set: {last}")


def qhull_facets(Vz: np.ndarray, opts: str, tol: float):
    """Unverified (Az, bz) of conv(Vz) from Qhull with options ``opts``."""
    hull = ConvexHull(Vz, qhull_options=opts)
    eqs = merge_facets(hull.equations, tol * 1e-2)
    return eqs[:, :-1], -eqs[:, -1]


def verified_hull(Az: np.ndarray, bz: np.ndarray, Vz: np.ndarray, tol: float):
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
    Az, bz, zero = normalize_rows(np.asarray(Az, dtype=float), np.asarray(bz, dtype=float))
    Az, bz = Az[~zero], bz[~zero]
    if len(bz) <= k or np.max(Az @ Vz.T - bz[:, None], initial=0.0) > tol * scale:
        raise SolverError("facets cut off generators")
    try:
        pts = hrep_to_vrep_bounded(Az, bz, Vz.mean(axis=0), tol)[0]
    except (QhullError, SolverError):
        pts, rays, lines = cdd_h_to_v(Az, bz, tol)
        if len(rays) or len(lines):
            raise SolverError("facets of a bounded point set describe an unbounded set") from None
    far = pts[cKDTree(Vz).query(pts)[0] > 1e3 * tol * scale]
    for x in far:
        if dist_to_hull_l1(Vz, x) > 1e3 * tol * scale:
            raise SolverError("facets miss part of the generators' hull (a facet is missing)")
    tight = np.abs(Vz @ Az.T - bz) <= tol * scale
    is_vertex = np.zeros(len(Vz), dtype=bool)
    for i in np.flatnonzero(tight.sum(axis=1) >= k):
        is_vertex[i] = np.linalg.matrix_rank(Az[tight[i]]) == k
    Vext = Vz[is_vertex]
    rows = facet_rows(Az, bz, Vext, tol * scale)
    if len(rows) <= k:
        raise SolverError("too few facets for a bounded full-dimensional set")
    return Az[rows], bz[rows], Vext



def facet_rows(Az: np.ndarray, bz: np.ndarray, V: np.ndarray, tol: float) -> np.ndarray:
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
    return rows[unique_rows(np.hstack([Az[rows], bz[rows, None]]), tol)]


def cdd_v_to_h(Vz, Rz, Lz, tol, verify=None):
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
        Az, bz, zero = normalize_rows(Az, bz)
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
                pts, rays, _ = cdd_h_to_v(Az, bz, tol)
            except SolverError as exc:
                last = exc
                continue
            near = lambda X, Y: len(Y) > 0 and np.all(cKDTree(Y).query(X)[0] <= 1e3 * tol * scale)
            sound = (len(pts) == 0 or near(pts, Vz)) and (len(rays) == 0 or near(rays, Rz / np.linalg.norm(Rz, axis=1, keepdims=True)))
        if sound:
            return Az, bz
        last = SolverError("cddlib facets do not match the generators")
    raise SolverError(f"cddlib facet enumeration failed: {last}")



def irredundant_lp(Az: np.ndarray, bz: np.ndarray, tol: float) -> np.ndarray:
    """Rows of {Az z <= bz} (full-dimensional) that are not implied by the others (HiGHS)."""
    m = len(bz)
    keep = np.zeros(m, dtype=bool)
    # among (near-)identical normals only the smallest offset can matter
    order = np.argsort(bz, kind="stable")
    keep[order[unique_rows(Az[order], 1e-12)]] = True
    for i in np.flatnonzero(keep):
        keep[i] = False
        others = np.flatnonzero(keep)
        A_ub = np.vstack([Az[others], Az[i]])
        b_ub = np.r_[bz[others], bz[i] + 1.0]
        res = solve_lp(-Az[i], A_ub, b_ub)
        if res.status != "optimal" or -res.fun > bz[i] + tol:
            keep[i] = True
    return np.flatnonzero(keep)


def irredundant_cdd(Az: np.ndarray, bz: np.ndarray) -> np.ndarray:
    mat = cdd.matrix_from_array(np.hstack([bz[:, None], -Az]), rep_type=cdd.RepType.INEQUALITY)
    red = cdd.redundant_rows(mat)
    return np.array([i for i in range(len(bz)) if i not in red], dtype=int)

