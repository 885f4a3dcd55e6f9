"""Finite unions of polytopes: PWA partitions and non-convex sets.

Set differences follow MPT3's ``regiondiff`` (Baotić): P minus Q_1 ∪ ... ∪ Q_r is built by
walking the facets of Q_1, splitting P into the pieces P ∩ {a_i x >= b_i} ∩ {a_j x <= b_j, j < i}
and recursing on Q_2 ... Q_r. Pieces have disjoint interiors.

Differences are closures and are taken *relative to the affine hull* of the set being cut:
pieces of lower dimension than that set (measure zero there) are dropped, and so are
regions that meet it only in a lower-dimensional set. For closed polytopes this makes
``covers`` and ``is_convex`` exact up to the tolerance: a nonempty relatively open part of
a k-dimensional convex set always has positive k-dimensional measure.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from rtctl.geometry.polytope import TOL, Polytope, convex_hull

__all__ = ["PolytopeUnion", "regiondiff"]


class PolytopeUnion:
    """Immutable finite union P_1 ∪ ... ∪ P_r of polytopes in R^n (empty members dropped)."""

    __slots__ = ("_polys", "_n")
    __hash__ = None

    def __init__(self, polytopes: Iterable[Polytope], dim: int | None = None):
        """Union of ``polytopes``; ``dim`` is required when there are none."""
        polys = list(polytopes)
        for P in polys:
            if not isinstance(P, Polytope):
                raise TypeError(f"PolytopeUnion members must be Polytope, got {type(P).__name__}")
        if dim is None:
            if not polys:
                raise ValueError("an empty PolytopeUnion needs its dimension")
            dim = polys[0].dim
        for P in polys:
            if P.dim != dim:
                raise ValueError(f"dimension mismatch: member of dimension {P.dim} in a union in R^{dim}")
        self._n = int(dim)
        self._polys = tuple(P for P in polys if not P.is_empty())

    # -- plain data ---------------------------------------------------------------------

    @property
    def polytopes(self) -> tuple[Polytope, ...]:
        """The nonempty members."""
        return self._polys

    @property
    def dim(self) -> int:
        """Ambient dimension n."""
        return self._n

    def __len__(self) -> int:
        return len(self._polys)

    def __iter__(self) -> Iterator[Polytope]:
        return iter(self._polys)

    def __getitem__(self, i: int) -> Polytope:
        return self._polys[i]

    def __repr__(self) -> str:
        return f"PolytopeUnion(dim={self._n}, members={len(self._polys)})"

    def __or__(self, other) -> PolytopeUnion:
        if isinstance(other, Polytope):
            return PolytopeUnion([*self._polys, other], dim=self._n)
        if isinstance(other, PolytopeUnion):
            return PolytopeUnion([*self._polys, *other._polys], dim=self._n)
        return NotImplemented

    __ror__ = __or__

    # -- points -------------------------------------------------------------------------

    def is_empty(self) -> bool:
        """True iff there is no (nonempty) member."""
        return not self._polys

    def contains(self, points, tol: float = TOL) -> bool | np.ndarray:
        """Whether point(s) lie in some member; (n,) gives a bool, (k, n) a bool array."""
        X = np.asarray(points, dtype=float)
        single = X.ndim == 1
        X = np.atleast_2d(X)
        if X.shape[1] != self._n:
            raise ValueError(f"points must have {self._n} columns, got shape {np.shape(points)}")
        ok = np.zeros(len(X), dtype=bool)
        for P in self._polys:
            ok |= P.contains(X, tol)
        return bool(ok[0]) if single else ok

    def __contains__(self, point) -> bool:
        return bool(self.contains(np.asarray(point, dtype=float).ravel()))

    def locate(self, points, tol: float = TOL) -> int | np.ndarray:
        """Index of the first member containing each point, -1 where none does (point location)."""
        X = np.asarray(points, dtype=float)
        single = X.ndim == 1
        X = np.atleast_2d(X)
        idx = np.full(len(X), -1, dtype=int)
        for i, P in enumerate(self._polys):
            todo = idx < 0
            if not todo.any():
                break
            hit = P.contains(X[todo], tol)
            idx[np.flatnonzero(todo)[hit]] = i
        return int(idx[0]) if single else idx

    # -- convexity and hull ---------------------------------------------------------------

    def hull(self) -> Polytope:
        """Convex hull of the union."""
        if not self._polys:
            return Polytope.empty(self._n)
        return convex_hull(self._polys)

    def is_convex(self) -> bool:
        """True iff the union equals its convex hull (hull minus union is empty)."""
        if len(self._polys) <= 1:
            return True
        return regiondiff(self.hull(), self._polys).is_empty()

    def merge(self) -> PolytopeUnion:
        """Same set with fewer members: the hull if the union is convex, else greedy pairwise
        merging of members whose pairwise union is convex."""
        if len(self._polys) <= 1:
            return self
        if self.is_convex():
            return PolytopeUnion([self.hull().remove_redundancy()], dim=self._n)
        polys = list(self._polys)
        merged = True
        while merged:
            merged = False
            for i in range(len(polys)):
                for j in range(i + 1, len(polys)):
                    H = convex_hull([polys[i], polys[j]])
                    if regiondiff(H, [polys[i], polys[j]]).is_empty():
                        polys[i] = H.remove_redundancy()
                        del polys[j]
                        merged = True
                        break
                if merged:
                    break
        return PolytopeUnion(polys, dim=self._n)

    # -- measures -----------------------------------------------------------------------

    def is_bounded(self) -> bool:
        """True iff every member is bounded."""
        return all(P.is_bounded() for P in self._polys)

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) over all members; empty union: (+inf, -inf)."""
        lo = np.full(self._n, np.inf)
        hi = np.full(self._n, -np.inf)
        for P in self._polys:
            l, h = P.bounding_box()
            lo, hi = np.minimum(lo, l), np.maximum(hi, h)
        return lo, hi

    def is_disjoint(self) -> bool:
        """True iff no two members overlap in a full-dimensional set (interiors disjoint)."""
        for i, P in enumerate(self._polys):
            for Q in self._polys[i + 1 :]:
                if P.overlaps(Q):
                    return False
        return True

    def volume(self) -> float:
        """Volume of the union (overlaps counted once).

        Disjoint members are summed directly; otherwise member i contributes the volume of
        P_i minus P_0 ∪ ... ∪ P_{i-1}, computed with :func:`regiondiff`.
        """
        full = [P for P in self._polys if P.is_full_dimensional()]
        if any(not P.is_bounded() for P in full):
            return np.inf
        if PolytopeUnion(full, dim=self._n).is_disjoint():
            return float(sum(P.volume() for P in full))
        total = 0.0
        for i, P in enumerate(full):
            total += sum(piece.volume() for piece in regiondiff(P, full[:i]))
        return float(total)

    # -- set operations -------------------------------------------------------------------

    def intersect(self, other: Polytope | PolytopeUnion) -> PolytopeUnion:
        """Union of the pairwise intersections with a polytope or another union."""
        others = _members(other, self._n)
        return PolytopeUnion([P & Q for P in self._polys for Q in others], dim=self._n)

    def __and__(self, other) -> PolytopeUnion:
        if isinstance(other, (Polytope, PolytopeUnion)):
            return self.intersect(other)
        return NotImplemented

    def difference(self, other: Polytope | PolytopeUnion) -> PolytopeUnion:
        """Closure of self minus other, as a union of polytopes (regiondiff per member)."""
        others = _members(other, self._n)
        pieces: list[Polytope] = []
        for P in self._polys:
            pieces.extend(regiondiff(P, others))
        return PolytopeUnion(pieces, dim=self._n)

    def __sub__(self, other) -> PolytopeUnion:
        if isinstance(other, (Polytope, PolytopeUnion)):
            return self.difference(other)
        return NotImplemented

    def subset_of(self, other: Polytope | PolytopeUnion, tol: float = TOL) -> bool:
        """True iff the union is contained in ``other`` (a polytope, or a union: via covers)."""
        if isinstance(other, Polytope):
            _check_dim(other, self._n)
            return all(P.subset_of(other, tol) for P in self._polys)
        if isinstance(other, PolytopeUnion):
            return all(other.covers(P) for P in self._polys)
        raise TypeError(f"expected Polytope or PolytopeUnion, got {type(other).__name__}")

    def __le__(self, other) -> bool:
        return self.subset_of(other)

    def covers(self, other: Polytope | PolytopeUnion) -> bool:
        """True iff ``other`` ⊆ this union (its region difference with the union is empty)."""
        return all(regiondiff(P, self._polys).is_empty() for P in _members(other, self._n))

    def equals(self, other: Polytope | PolytopeUnion) -> bool:
        """Set equality: each side covers the other."""
        other_u = other if isinstance(other, PolytopeUnion) else PolytopeUnion([other], dim=self._n)
        return self.covers(other_u) and other_u.covers(self)

    def __eq__(self, other) -> bool:
        if not isinstance(other, (Polytope, PolytopeUnion)):
            return NotImplemented
        if other.dim != self._n:
            return False
        return self.equals(other)


def regiondiff(P: Polytope, regions: Iterable[Polytope]) -> PolytopeUnion:
    """Closure of P minus the union of ``regions``: pieces with disjoint relative interiors.

    Works within the affine hull of P (lower-dimensional P are cut in coordinates of their
    affine hull); pieces thinner than ``TOL`` there are dropped.
    """
    regs = list(regions)
    n = P.dim
    for Q in regs:
        _check_dim(Q, n)
    if P.is_empty():
        return PolytopeUnion([], dim=n)
    k = P.affine_dim()
    if k == n:
        return PolytopeUnion(_regiondiff_full(P, regs), dim=n)
    x0, N = P.affine_hull()
    if k == 0:
        covered = any(bool(Q.contains(x0)) for Q in regs)
        return PolytopeUnion([] if covered else [P], dim=n)
    Pz = P.preimage(N, x0)
    Rz = [Q.preimage(N, x0) for Q in regs]
    return PolytopeUnion([piece.affine_map(N, x0) for piece in _regiondiff_full(Pz, Rz)], dim=n)


def _regiondiff_full(P: Polytope, regions: Sequence[Polytope]) -> list[Polytope]:
    """regiondiff for a full-dimensional P: keep only regions overlapping P in a full-dim set."""
    live = [Q for Q in regions if P.overlaps(Q)]
    if not live:
        return [P.remove_redundancy()]
    Q = live[0].remove_redundancy()
    rest = live[1:]
    pieces: list[Polytope] = []
    cur = P
    for a, b in zip(Q.A, Q.b):
        outside = cur & Polytope(-a[None, :], [-b])
        if outside.is_full_dimensional():
            pieces.extend(_regiondiff_full(outside.remove_redundancy(), rest))
        cur = cur & Polytope(a[None, :], [b])
        if not cur.is_full_dimensional():
            break
    return pieces


def _members(other, n: int) -> tuple[Polytope, ...]:
    if isinstance(other, Polytope):
        _check_dim(other, n)
        return (other,)
    if isinstance(other, PolytopeUnion):
        if other.dim != n:
            raise ValueError(f"dimension mismatch: {other.dim} vs {n}")
        return other.polytopes
    raise TypeError(f"expected Polytope or PolytopeUnion, got {type(other).__name__}")


def _check_dim(P: Polytope, n: int) -> None:
    if not isinstance(P, Polytope):
        raise TypeError(f"expected a Polytope, got {type(P).__name__}")
    if P.dim != n:
        raise ValueError(f"dimension mismatch: {P.dim} vs {n}")


def _polytope_or(P: Polytope, other):
    """``P | Q`` for a Polytope P: the union with a polytope or a union."""
    if isinstance(other, Polytope):
        return PolytopeUnion([P, other], dim=P.dim)
    if isinstance(other, PolytopeUnion):
        return PolytopeUnion([P, *other.polytopes], dim=P.dim)
    return NotImplemented


# the union operator of Polytope lives with the union type (see Polytope.__or__)
Polytope.__or__ = _polytope_or
