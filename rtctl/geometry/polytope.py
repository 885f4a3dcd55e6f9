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
after an independent check (:func:`~rtctl.geometry.representation.verified_hull`).

Nothing here performs I/O or keeps module-level mutable state; the constants below are
immutable defaults and every method that decides something numerically takes ``tol``.

The numerical engines are in sibling modules: :mod:`rtctl.geometry.lp` (LPs),
:mod:`rtctl.geometry.representation` (Qhull/cddlib conversions),
:mod:`rtctl.geometry.canonical` (affine hull, generators, sampling) and
:mod:`rtctl.geometry.rows`. The union ``P | Q`` is a :class:`~rtctl.geometry.union.PolytopeUnion`.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

import cdd
import numpy as np
from scipy.spatial import QhullError

from rtctl.errors import SolverError
from rtctl.geometry.canonical import Canon, VRep, compute_canon, compute_vrep, hit_and_run
from rtctl.geometry.lp import chebyshev_lp, solve_lp
from rtctl.geometry.representation import hull_volume, irredundant_cdd, irredundant_lp, vrep_to_hrep_fulldim
from rtctl.geometry.rows import RANK_TOL, ZERO_ROW, ArrayLike, normalize_rows, readonly, unique_rows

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
        A, b, zero = normalize_rows(A, np.where(np.isfinite(b), b, 0.0))
        empty |= bool(np.any(b[zero] < -TOL))
        A, b = A[~zero], b[~zero]
        Ae, be, zero_e = normalize_rows(Ae, be)
        empty |= bool(np.any(np.abs(be[zero_e]) > TOL))
        Ae, be = Ae[~zero_e], be[~zero_e]
        if empty:
            A, b, Ae, be = _empty_rows(n)
        self._set(A, b, Ae, be)

    def _set(self, A, b, Ae, be, cache=None):
        self._A = readonly(A)
        self._b = readonly(b)
        self._Ae = readonly(Ae)
        self._be = readonly(be)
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
        return cls._raw(*_empty_rows(int(n)), cache={"canon": Canon(empty=True)})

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

    def _canon(self) -> Canon:
        c = self._cache.get("canon")
        if c is None:
            c = compute_canon(self._A, self._b, self._Ae, self._be, TOL, self._cache.get("ambient_ball"))
            self._cache["canon"] = c
        return c

    def _ball(self) -> tuple[np.ndarray, float]:
        """Relative Chebyshev ball (z coordinates) of a nonempty set."""
        c = self._canon()
        if c.centre is not None:
            return c.centre, float(c.radius)
        ball = self._cache.get("ball")
        if ball is None:
            ball = chebyshev_lp(c.Az, c.bz) if c.k > 0 else (np.zeros(0), 0.0)
            self._cache["ball"] = ball
        return ball

    def _vrep(self) -> VRep:
        v = self._cache.get("vrep")
        if v is None:
            c = self._canon()
            centre = self._ball()[0] if (not c.empty and c.bounded and c.k >= 2) else None
            v = compute_vrep(c, centre, self._n, TOL)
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
            ball = chebyshev_lp(self._A, self._b)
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
        ~1e-8; see ``hull_volume``). Degenerate sets (no interior at ``TOL``: the canonical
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
        vol = hull_volume(V - c.x0)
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
            unb |= np.any(D @ v.rays.T > RANK_TOL * np.maximum(scale, 1.0)[:, None], axis=1)
        if len(v.lines):
            unb |= np.any(np.abs(D @ v.lines.T) > RANK_TOL * np.maximum(scale, 1.0)[:, None], axis=1)
        h[unb] = np.inf
        return h

    def _support_lp(self, d: np.ndarray) -> float:
        res = solve_lp(-d, self._A, self._b, self._Ae, self._be)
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
        """P | Q: the (generally non-convex) union, a :class:`~rtctl.geometry.union.PolytopeUnion`.

        The union type is built on this class, so the operator is installed by
        :mod:`rtctl.geometry.union` (which the ``rtctl.geometry`` package always imports):
        the two modules do not import each other.
        """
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
            cache["canon"] = c if c.empty else Canon(**{**c.__dict__, "x0": c.x0 + v})
        vr = self._cache.get("vrep")
        if vr is not None:
            cache["vrep"] = VRep(vr.vertices + v, vr.rays, vr.lines, vr.keep)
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
                keep = irredundant_lp(c.Az, c.bz, TOL)
        elif method == "lp":
            keep = irredundant_lp(c.Az, c.bz, TOL)
        elif method == "cdd":
            try:
                keep = irredundant_cdd(c.Az, c.bz)
            except RuntimeError:
                keep = irredundant_lp(c.Az, c.bz, TOL)
        else:
            raise ValueError(f"unknown redundancy method {method!r}")
        keep = np.asarray(keep, dtype=int)
        Az, bz = c.Az[keep], c.bz[keep]
        A = Az @ c.N.T
        b = bz + A @ c.x0
        canon = Canon(**{**c.__dict__, "Az": Az, "bz": bz, "rows": np.arange(len(keep))})
        cache = {"canon": canon, "minimal": True}
        vr = self._cache.get("vrep")
        if vr is not None:
            cache["vrep"] = VRep(vr.vertices, vr.rays, vr.lines, np.arange(len(keep)))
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
            return hit_and_run(c, self._ball()[0], n_points, rng, thin)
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
    R = R[np.linalg.norm(R, axis=1) > ZERO_ROW]
    L = L[np.linalg.norm(L, axis=1) > ZERO_ROW]
    if len(R):
        R = R / np.linalg.norm(R, axis=1, keepdims=True)
    if len(L):
        L = L / np.linalg.norm(L, axis=1, keepdims=True)
    scale = max(1.0, np.abs(V).max())
    V = V[unique_rows(V, tol * 1e-2 * scale)]
    x0 = V.mean(axis=0)
    D = np.vstack([V - x0, R, L])
    # right singular vectors of the tall D from its n x n QR triangle: a full SVD of D would
    # also build the (m x m) left factor (35 s for 25 000 projected vertices)
    _, _, Vt = np.linalg.svd(np.linalg.qr(D, mode="r") if len(D) > n else D, full_matrices=True)
    spread = np.ptp((V - x0) @ Vt.T, axis=0)
    moves = np.zeros(n, dtype=bool)
    if len(R) or len(L):
        moves = np.any(np.abs(np.vstack([R, L]) @ Vt.T) > RANK_TOL, axis=0)
    live = (spread > tol) | moves
    N = Vt[live].T
    W = Vt[~live].T
    k = N.shape[1]
    Ae, be = W.T, W.T @ x0
    if k == 0:
        canon = Canon(False, x0, N, W, np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0, True, np.zeros(0, dtype=int))
        vrep = VRep(x0[None, :].copy(), np.zeros((0, n)), np.zeros((0, n)), np.zeros(0, dtype=int))
        return Polytope._raw(np.zeros((0, n)), np.zeros(0), Ae, be, {"canon": canon, "vrep": vrep, "minimal": True})
    Vz, Rz, Lz = (V - x0) @ N, R @ N, L @ N
    Az, bz, Vext = vrep_to_hrep_fulldim(Vz, Rz, Lz, tol)
    A = Az @ N.T
    b = bz + A @ x0
    bounded = len(R) == 0 and len(L) == 0
    canon = Canon(False, x0, N, W, Az, bz, None, None, bounded, np.arange(len(bz)))
    cache: dict = {"minimal": bounded, "canon": canon}
    if bounded:
        cache["vrep"] = VRep(x0 + Vext @ N.T, np.zeros((0, n)), np.zeros((0, n)), np.arange(len(bz)))
    return Polytope._raw(A, b, Ae, be, cache)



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
