"""PolytopeUnion and regiondiff, each checked against a second computation.

Second computations: closed-form areas (inclusion-exclusion of boxes), sums of disjoint
triangle areas vs. hull volume (convexity of unions of Delaunay triangles), Monte-Carlo
membership of random points, hyperplane-arrangement partitions of a box.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, Delaunay

from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import PolytopeUnion, regiondiff

HYP = settings(max_examples=15, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
seeds = st.integers(min_value=0, max_value=2**31 - 1)


def box(lo, hi):
    return Polytope.box(lo, hi)


def tri_area(T):
    return abs(np.linalg.det(T[1:] - T[0])) / 2.0


def random_triangulation(rng, k=8):
    pts = rng.uniform(-1, 1, size=(k, 2))
    tri = Delaunay(pts)
    return [pts[s] for s in tri.simplices], pts


def arrangement_cells(rng, n_planes, lo, hi):
    """Cells of a random hyperplane arrangement inside a box: a partition of the box."""
    n = len(lo)
    H = rng.normal(size=(n_planes, n))
    c = rng.uniform(lo, hi, size=(n_planes, n))
    off = np.sum(H * c, axis=1)
    B = box(lo, hi)
    cells = []
    for signs in itertools.product([1.0, -1.0], repeat=n_planes):
        s = np.array(signs)
        cell = B & Polytope(s[:, None] * H, s * off)
        if cell.is_full_dimensional():
            cells.append(cell)
    return cells


class TestBasics:
    def test_members_and_membership(self):
        A, B = box([0, 0], [1, 1]), box([2, 0], [3, 1])
        E = Polytope.empty(2)
        U = PolytopeUnion([A, E, B])
        assert len(U) == 2 and U.dim == 2 and not U.is_empty()
        X = np.array([[0.5, 0.5], [2.5, 0.5], [1.5, 0.5], [5.0, 5.0]])
        np.testing.assert_array_equal(U.contains(X), A.contains(X) | B.contains(X))
        np.testing.assert_array_equal(U.locate(X), [0, 1, -1, -1])
        assert [0.5, 0.5] in U and [1.5, 0.5] not in U
        assert (A | B).polytopes == U.polytopes
        lo, hi = U.bounding_box()
        np.testing.assert_allclose(lo, [0, 0])
        np.testing.assert_allclose(hi, [3, 1])

    def test_empty_union(self):
        U = PolytopeUnion([], dim=3)
        assert U.is_empty() and U.volume() == 0.0 and U.hull().is_empty()
        assert U.is_convex() and U.subset_of(box([0, 0, 0], [1, 1, 1]))
        assert not U.covers(box([0, 0, 0], [1, 1, 1]))
        assert U.covers(Polytope.empty(3))
        with pytest.raises(ValueError):
            PolytopeUnion([])
        with pytest.raises(ValueError):
            PolytopeUnion([box([0], [1]), box([0, 0], [1, 1])])
        with pytest.raises(TypeError):
            PolytopeUnion([np.eye(2)])


class TestConvexity:
    def test_closed_forms(self):
        A, B = box([0, 0], [1, 1]), box([1, 0], [2, 1])
        assert (A | B).is_convex()  # adjacent squares: a rectangle
        assert (A | box([0.5, 0], [3, 1])).is_convex()  # overlapping
        assert not (A | box([0, 1], [1, 2]) | box([1, 1], [2, 2])).is_convex()  # L-shape
        assert not (A | box([1.001, 0], [2, 1])).is_convex()  # thin gap
        assert not (A | Polytope.point([3.0, 3.0])).is_convex()  # isolated point
        assert (A | Polytope.point([0.5, 0.5])).is_convex()  # point inside

    @HYP
    @given(seed=seeds)
    def test_delaunay_subsets_against_area_sums(self, seed):
        """Union of triangles is convex iff the sum of their areas equals the hull's area."""
        rng = np.random.default_rng(seed)
        tris, pts = random_triangulation(rng)
        full = PolytopeUnion([Polytope.from_vertices(T) for T in tris])
        assert full.is_convex()
        assert full.volume() == pytest.approx(ConvexHull(pts).volume)
        keep = rng.random(len(tris)) < 0.6
        if not keep.any():
            keep[0] = True
        sub = [T for T, k in zip(tris, keep) if k]
        U = PolytopeUnion([Polytope.from_vertices(T) for T in sub])
        area = sum(tri_area(T) for T in sub)
        hull_area = ConvexHull(np.vstack(sub)).volume
        assert U.volume() == pytest.approx(area, rel=1e-9)  # disjoint interiors
        assert U.is_convex() == bool(abs(area - hull_area) < 1e-9)
        # merge keeps the set and never increases the member count
        M = U.merge()
        assert len(M) <= len(U) and M.equals(U)
        if U.is_convex():
            assert len(M) == 1 and M[0] == U.hull()

    def test_lower_dimensional_and_unbounded(self):
        s1 = Polytope.from_vertices([[0, 0], [2, 0]])
        s2 = Polytope.from_vertices([[1, 0], [3, 0]])
        s3 = Polytope.from_vertices([[2.5, 0], [4, 0]])
        assert (s1 | s2).is_convex() and (s1 | s2 | s3).is_convex()
        assert not (s1 | s3).is_convex()
        left, right = Polytope([[1.0, 0.0]], [0.0]), Polytope([[-1.0, 0.0]], [0.0])
        assert (left | right).is_convex()
        assert (left | right).covers(Polytope.full_space(2))
        assert not (left | Polytope([[-1.0, 0.0]], [-1.0])).is_convex()  # x<=0 or x>=1


class TestVolume:
    def test_inclusion_exclusion(self):
        A, B, C = box([0, 0], [2, 2]), box([1, 1], [3, 3]), box([1.5, 0], [4, 1.5])
        vol = lambda P: P.volume()
        want = (
            vol(A) + vol(B) + vol(C)
            - vol(A & B) - vol(A & C) - vol(B & C)
            + vol(A & B & C)
        )
        U = PolytopeUnion([A, B, C])
        assert not U.is_disjoint()
        assert U.volume() == pytest.approx(want)
        assert PolytopeUnion([A, box([2, 0], [3, 1])]).is_disjoint()

    def test_monte_carlo(self):
        rng = np.random.default_rng(4)
        polys = [Polytope.from_vertices(rng.uniform(-1, 1, size=(6, 3)) + rng.uniform(-0.5, 0.5, 3)) for _ in range(4)]
        U = PolytopeUnion(polys)
        lo, hi = U.bounding_box()
        X = rng.uniform(lo, hi, size=(60_000, 3))
        est = U.contains(X).mean() * np.prod(hi - lo)
        assert U.volume() == pytest.approx(est, rel=0.04)

    def test_unbounded_and_lower_dimensional_members(self):
        assert PolytopeUnion([box([0, 0], [1, 1]), Polytope([[1.0, 0.0]], [0.0])]).volume() == np.inf
        seg = Polytope.from_vertices([[0, 0], [5, 5]])
        assert PolytopeUnion([box([0, 0], [1, 1]), seg]).volume() == pytest.approx(1.0)


class TestRegionDiff:
    @HYP
    @given(seed=seeds, n=st.integers(2, 3))
    def test_pieces_against_sampling(self, seed, n):
        rng = np.random.default_rng(seed)
        P = box(-np.ones(n), np.ones(n))
        regions = [
            Polytope.from_vertices(rng.uniform(-1.2, 1.2, size=(n + 2, n))) for _ in range(3)
        ]
        regions = [R for R in regions if R.is_full_dimensional()]
        D = regiondiff(P, regions)
        # pieces lie in P, have disjoint interiors and do not overlap any region
        for piece in D:
            assert piece <= P
            for R in regions:
                assert not (piece & R).is_full_dimensional()
        assert D.is_disjoint()
        # membership of random points: in a piece  <=>  not in any region (off the boundaries)
        X = P.sample(400, rng)
        in_regions = PolytopeUnion(regions, dim=n).contains(X, tol=-1e-6) if regions else np.zeros(len(X), bool)
        out_regions = ~PolytopeUnion(regions, dim=n).contains(X, tol=1e-6) if regions else np.ones(len(X), bool)
        in_pieces = D.contains(X)
        assert not np.any(in_pieces & in_regions)
        assert np.all(in_pieces[out_regions])
        # volumes add up
        covered = PolytopeUnion(regions, dim=n).intersect(P).volume() if regions else 0.0
        assert D.volume() == pytest.approx(P.volume() - covered, rel=1e-7, abs=1e-9)

    def test_closed_form_frame(self):
        outer, inner = box([0, 0], [3, 3]), box([1, 1], [2, 2])
        D = regiondiff(outer, [inner])
        assert len(D) == 4 and D.volume() == pytest.approx(8.0)
        assert D.covers(box([0, 0], [3, 1])) and not D.covers(box([0.5, 0.5], [1.5, 1.5]))
        assert regiondiff(inner, [outer]).is_empty()
        assert regiondiff(outer, []).polytopes[0] == outer
        assert regiondiff(Polytope.empty(2), [inner]).is_empty()

    def test_lower_dimensional_cut(self):
        seg = Polytope.from_vertices([[0, 0.5], [3, 0.5]])
        D = regiondiff(seg, [box([1, 0], [2, 1])])
        assert len(D) == 2
        assert D.equals(PolytopeUnion([Polytope.from_vertices([[0, 0.5], [1, 0.5]]), Polytope.from_vertices([[2, 0.5], [3, 0.5]])]))
        pt = Polytope.point([1.5, 0.5])
        assert regiondiff(pt, [box([1, 0], [2, 1])]).is_empty()
        assert len(regiondiff(pt, [box([5, 0], [6, 1])])) == 1
        # a region touching the segment only at one end removes nothing of positive length
        D2 = regiondiff(seg, [box([3, 0], [4, 1])])
        assert D2.volume() == 0.0 and len(D2) == 1 and D2[0] == seg


class TestCoversSubsetDifference:
    def test_partition_of_a_box(self):
        rng = np.random.default_rng(7)
        lo, hi = np.array([-2.0, -1.0, 0.0]), np.array([2.0, 1.0, 1.0])
        cells = arrangement_cells(rng, 4, lo, hi)
        U = PolytopeUnion(cells)
        B = box(lo, hi)
        assert U.is_disjoint()
        assert U.volume() == pytest.approx(B.volume())  # closed form
        assert U.covers(B) and U.subset_of(B) and U.is_convex()
        # drop one cell: no longer covers, the missing cell is exactly the difference
        V = PolytopeUnion(cells[1:])
        assert not V.covers(B)
        gap = PolytopeUnion([B]).difference(V)
        assert gap.volume() == pytest.approx(cells[0].volume())
        assert gap.equals(cells[0])
        # point location agrees with membership tests
        X = B.sample(300, 1)
        idx = U.locate(X)
        assert np.all(idx >= 0)
        for x, i in zip(X[:50], idx[:50]):
            assert cells[i].contains(x)

    def test_covers_with_gaps_and_shared_boundaries(self):
        A, B = box([0, 0], [1, 1]), box([1, 0], [2, 1])
        assert (A | B).covers(box([0.5, 0.2], [1.5, 0.8]))
        assert not (A | box([1 + 1e-4, 0], [2, 1])).covers(box([0.5, 0.2], [1.5, 0.8]))
        # a segment on the shared edge and one across it
        assert (A | B).covers(Polytope.from_vertices([[1, 0], [1, 1]]))
        assert (A | B).covers(Polytope.from_vertices([[0, 0.5], [2, 0.5]]))
        assert not (A | B).covers(Polytope.from_vertices([[0, 0.5], [2.5, 0.5]]))

    def test_subset_of_union(self):
        A, B, C = box([0, 0], [1, 1]), box([1, 0], [2, 1]), box([0, 0], [2, 1])
        assert PolytopeUnion([box([0.2, 0.2], [1.8, 0.8])]).subset_of(A | B)
        assert (A | B).subset_of(C) and (A | B) <= C
        assert not (A | box([0, 0], [2.1, 1])).subset_of(C)
        assert (A | B) == C and (A | B) == PolytopeUnion([C])

    def test_difference_identity(self):
        rng = np.random.default_rng(9)
        U = PolytopeUnion([Polytope.from_vertices(rng.uniform(-1, 1, size=(5, 2))) for _ in range(3)])
        V = PolytopeUnion([Polytope.from_vertices(rng.uniform(-1, 1, size=(5, 2))) for _ in range(2)])
        # vol(U \ V) + vol(U ∩ V) = vol(U); (U \ V) ∩ V has no area
        assert (U - V).volume() + (U & V).volume() == pytest.approx(U.volume())
        assert ((U - V) & V).volume() == pytest.approx(0.0, abs=1e-9)
        assert ((U - V) | (U & V)).equals(U)

    def test_intersect(self):
        U = box([0, 0], [1, 1]) | box([2, 0], [3, 1])
        I = U.intersect(box([0.5, 0], [2.5, 0.5]))
        assert len(I) == 2 and I.volume() == pytest.approx(0.5)
        assert U.intersect(box([1.2, 0], [1.8, 1])).is_empty()

    def test_merge_l_shape(self):
        L = PolytopeUnion([box([0, 0], [1, 1]), box([1, 0], [2, 1]), box([0, 1], [1, 2])])
        M = L.merge()
        assert len(M) == 2 and M.equals(L) and M.volume() == pytest.approx(3.0)
