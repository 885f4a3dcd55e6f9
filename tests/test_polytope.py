"""Polytope library: every assertion checks one computation against a second one.

Second computations used: V-rep against H-rep, an LP membership oracle for conv(V),
support-function identities solved by independent LPs, closed forms (boxes, simplices,
determinants), and the thesis set recursions computed two ways (pre set by projection vs.
A^-1 (X ⊕ -B U), reach set by Minkowski sum vs. projection of the graph).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linprog
from scipy.spatial import Delaunay

from rtctl.geometry.polytope import TOL, Polytope, convex_hull

HYP = settings(max_examples=20, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------------------------------
# independent oracles
# ---------------------------------------------------------------------------------------


def in_hull_lp(V: np.ndarray, x: np.ndarray, tol: float = 1e-7) -> bool:
    """x in conv(V)? LP: min |V^T l - x|_1, l >= 0, sum l = 1 (independent of Polytope)."""
    k, n = V.shape
    # variables: l (k), s+ (n), s- (n)
    c = np.r_[np.zeros(k), np.ones(2 * n)]
    A_eq = np.vstack([np.hstack([V.T, np.eye(n), -np.eye(n)]), np.r_[np.ones(k), np.zeros(2 * n)][None, :]])
    b_eq = np.r_[x, 1.0]
    res = linprog(c, A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    assert res.status == 0
    return res.fun <= tol


def lp_max(A, b, d, Ae=None, be=None) -> float:
    """max d @ x over {A x <= b, Ae x = be} by HiGHS, +inf if unbounded, -inf if empty."""
    res = linprog(-np.asarray(d, float), A_ub=A, b_ub=b, A_eq=Ae, b_eq=be, bounds=(None, None), method="highs")
    if res.status == 3:
        return math.inf
    if res.status == 2:
        return -math.inf
    assert res.status == 0, res.message
    return -res.fun


def random_hpoly(rng: np.random.Generator, n: int, m: int) -> Polytope:
    """Random bounded polytope containing the origin: m random unit normals, offsets in [0.5, 1.5]."""
    while True:
        A = rng.normal(size=(m, n))
        b = rng.uniform(0.5, 1.5, size=m)
        P = Polytope(A, b)
        if P.is_bounded():
            return P


def random_directions(rng, n, k=40):
    D = rng.normal(size=(k, n))
    return D / np.linalg.norm(D, axis=1, keepdims=True)


def facet_is_supported(P: Polytope, i: int) -> bool:
    """Row i of a bounded full-dimensional P touches it in an (n-1)-dimensional face."""
    V = P.vertices
    act = V[np.abs(V @ P.A[i] - P.b[i]) <= 1e-7]
    if len(act) < P.dim:
        return False
    return np.linalg.matrix_rank(act - act[0], tol=1e-7) == P.dim - 1


seeds = st.integers(min_value=0, max_value=2**31 - 1)


# ---------------------------------------------------------------------------------------
# construction and representation conversion
# ---------------------------------------------------------------------------------------


class TestConstruction:
    @pytest.mark.parametrize("n", [1, 2, 3, 4])
    def test_box_closed_form(self, n):
        lo = -np.arange(1, n + 1, dtype=float)
        hi = np.arange(1, n + 1, dtype=float) * 0.5
        B = Polytope.box(lo, hi)
        corners = np.array(np.meshgrid(*[[l, h] for l, h in zip(lo, hi)])).reshape(n, -1).T
        assert len(B.vertices) == 2**n
        assert Polytope.from_vertices(corners) == B
        assert np.all(B.contains(corners))
        assert B.volume() == pytest.approx(np.prod(hi - lo))
        blo, bhi = B.bounding_box()
        np.testing.assert_allclose(blo, lo)
        np.testing.assert_allclose(bhi, hi)
        assert B.remove_redundancy().n_constraints == 2 * n

    def test_rows_are_normalised_and_readonly(self):
        P = Polytope([[3.0, 4.0], [-2.0, 0.0], [0.0, -7.0]], [5.0, 2.0, 7.0])
        np.testing.assert_allclose(np.linalg.norm(P.A, axis=1), 1.0)
        np.testing.assert_allclose(P.b, [1.0, 1.0, 1.0])
        with pytest.raises(ValueError):
            P.A[0, 0] = 1.0
        with pytest.raises(ValueError):
            P.b[0] = 1.0
        with pytest.raises(ValueError):
            P.vertices[0, 0] = 9.0  # the cached V-rep cannot be corrupted either

    def test_bad_arguments(self):
        with pytest.raises(ValueError):
            Polytope([[1.0, 0.0]], [1.0, 2.0])
        with pytest.raises(ValueError):
            Polytope([[np.nan, 0.0]], [1.0])
        with pytest.raises(ValueError):
            Polytope.box([0, 0], [1])
        with pytest.raises(ValueError):
            Polytope.box([0, 0], [1, 1]) & Polytope.box([0], [1])
        with pytest.raises(ValueError):
            Polytope.box([0, 0], [1, 1]).project([0, 0])
        with pytest.raises(ValueError):
            Polytope.box([0, 0], [1, 1]).contains([1.0, 2.0, 3.0])

    def test_infinite_offsets(self):
        P = Polytope([[1.0, 0.0], [-1.0, 0.0]], [np.inf, 1.0])
        assert P.n_constraints == 1 and not P.is_bounded()
        assert Polytope([[1.0, 0.0]], [-np.inf]).is_empty()
        assert Polytope.box([-np.inf, 0.0], [np.inf, 1.0]) == Polytope([[0.0, 1.0], [0.0, -1.0]], [1.0, 0.0])

    @HYP
    @given(seed=seeds, n=st.integers(1, 4))
    def test_h_to_v_against_lp_oracle(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n + 2)
        V = P.vertices
        # every vertex satisfies the H-rep, and every row is tight at some vertex or redundant
        assert np.all(P.contains(V, tol=1e-9))
        # random points: H-rep membership equals membership in conv(V) by an independent LP
        lo, hi = P.bounding_box()
        X = rng.uniform(lo - 0.2, hi + 0.2, size=(30, n))
        for x in X:
            margin = np.min(P.b - P.A @ x)
            if abs(margin) < 1e-6:
                continue  # too close to the boundary to be decided robustly
            assert bool(P.contains(x)) == in_hull_lp(V, x)

    @HYP
    @given(pts=arrays(np.float64, st.tuples(st.integers(4, 12), st.integers(2, 3)), elements=st.integers(-4, 4).map(float)))
    def test_v_to_h_integer_points(self, pts):
        """Integer points: duplicates, collinear and coplanar configurations on purpose."""
        P = Polytope.from_vertices(pts)
        n = pts.shape[1]
        assert np.all(P.contains(pts, tol=1e-9))
        # the extreme points are among the inputs
        for v in P.vertices:
            assert np.min(np.linalg.norm(pts - v, axis=1)) < 1e-9
        # dimension of the affine hull equals the rank of the point cloud
        rank = np.linalg.matrix_rank(pts - pts[0])
        assert P.affine_dim() == rank
        # H-rep vs. LP oracle on lattice points around the cloud (exact on or off)
        rng = np.random.default_rng(0)
        for x in rng.integers(-5, 6, size=(20, n)).astype(float):
            assert bool(P.contains(x)) == in_hull_lp(pts, x)
        if rank == n:
            assert all(facet_is_supported(P, i) for i in range(P.n_constraints))
            # volume vs. an independent Delaunay triangulation of the input points
            tri = Delaunay(pts)
            simp = pts[tri.simplices]
            vol = sum(abs(np.linalg.det(s[1:] - s[0])) for s in simp) / math.factorial(n)
            assert P.volume() == pytest.approx(vol, rel=1e-9)
        else:
            assert P.volume() == 0.0

    @HYP
    @given(seed=seeds, n=st.integers(2, 4))
    def test_roundtrip_h_v_h(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n)
        Q = Polytope.from_vertices(P.vertices)
        assert P == Q
        R = Polytope(Q.A, Q.b, Q.Ae, Q.be)  # forget the cached V-rep
        np.testing.assert_allclose(np.sort(R.vertices, axis=0), np.sort(P.vertices, axis=0), atol=1e-8)

    @HYP
    @given(seed=seeds, n=st.integers(2, 4))
    def test_noisy_coplanar_points_give_exact_facets(self, seed, n):
        """Points on the faces of a cube, perturbed by 1e-12: still exactly 2n facets."""
        rng = np.random.default_rng(seed)
        X = rng.uniform(-1, 1, size=(60 * n, n))
        face = rng.integers(0, n, size=len(X))
        X[np.arange(len(X)), face] = rng.choice([-1.0, 1.0], size=len(X))
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * n)).reshape(n, -1).T
        X = np.vstack([X, corners]) + rng.normal(scale=1e-12, size=(len(X) + len(corners), n))
        P = Polytope.from_vertices(X)
        assert P.n_constraints == 2 * n
        assert P == Polytope.box(-np.ones(n), np.ones(n))
        assert P.remove_redundancy(method="lp").n_constraints == 2 * n

    def test_degenerate_vertices_cross_polytope(self):
        # 4-D cross-polytope: 16 facets, 8 vertices, each vertex on 8 facets
        signs = np.array(np.meshgrid(*[[-1, 1]] * 4)).reshape(4, -1).T
        P = Polytope(signs, np.ones(16))
        assert len(P.vertices) == 8
        np.testing.assert_allclose(np.sort(np.abs(P.vertices).sum(axis=1)), np.ones(8))
        assert P.volume() == pytest.approx(2**4 / math.factorial(4))
        Q = Polytope.from_vertices(np.vstack([np.eye(4), -np.eye(4)]))
        assert Q == P and Q.n_constraints == 16


# ---------------------------------------------------------------------------------------
# redundancy removal
# ---------------------------------------------------------------------------------------


class TestRedundancy:
    @HYP
    @given(seed=seeds, n=st.integers(1, 4))
    def test_methods_agree_and_preserve_the_set(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n)
        irr = P.remove_redundancy(method="lp")
        # add redundant rows: duplicates, loosened copies, positive combinations loosened
        W = rng.uniform(0, 1, size=(5, irr.n_constraints))
        A = np.vstack([irr.A, irr.A[:2], irr.A, W @ irr.A])
        b = np.r_[irr.b, irr.b[:2], irr.b + 0.1, W @ irr.b + 1e-3]
        Q = Polytope(A, b)
        counts = {}
        for method in ("qhull", "lp", "cdd"):
            R = Q.remove_redundancy(method=method)
            assert R == P
            counts[method] = R.n_constraints
        assert len(set(counts.values())) == 1, counts
        assert counts["lp"] == irr.n_constraints
        R = Q.remove_redundancy()
        assert all(facet_is_supported(R, i) for i in range(R.n_constraints)) or n == 1

    def test_implicit_equalities_become_equalities(self):
        # square in the plane z = 0 of R^3, given by inequalities only
        A = np.vstack([np.eye(3), -np.eye(3)])
        b = np.array([1.0, 1.0, 0.0, 1.0, 1.0, 0.0])
        P = Polytope(A, b)
        assert P.affine_dim() == 2 and not P.is_full_dimensional()
        R = P.remove_redundancy()
        assert R.Ae.shape == (1, 3) and R.n_constraints == 4
        np.testing.assert_allclose(np.abs(R.Ae[0]), [0, 0, 1], atol=1e-12)
        assert R == P
        assert len(P.vertices) == 4 and P.volume() == 0.0


# ---------------------------------------------------------------------------------------
# degenerate sets: empty, lower-dimensional, unbounded, 1-D
# ---------------------------------------------------------------------------------------


class TestEmpty:
    def setup_method(self):
        self.E = Polytope([[1.0, 0.0], [-1.0, 0.0]], [0.0, -1.0])  # x <= 0 and x >= 1
        self.B = Polytope.box([-1, -1], [1, 1])

    def test_predicates(self):
        E = self.E
        assert E.is_empty() and E.is_bounded() and E.affine_dim() == -1
        assert not E.is_full_dimensional()
        assert E.volume() == 0.0
        assert E.vertices.shape == (0, 2)
        assert not np.any(E.contains(np.zeros((3, 2))))
        c, r = E.chebyshev_ball()
        assert r == -np.inf and np.all(np.isnan(c))
        lo, hi = E.bounding_box()
        assert np.all(lo == np.inf) and np.all(hi == -np.inf)
        assert E.support([1.0, 0.0]) == -np.inf
        assert Polytope.empty(3).is_empty()
        assert Polytope.from_vertices(np.zeros((0, 2))).is_empty()
        assert Polytope.box([1, 0], [0, 1]).is_empty()

    def test_operations(self):
        E, B = self.E, self.B
        assert (E & B).is_empty() and (B & Polytope.box([2, 2], [3, 3])).is_empty()
        assert (E + B).is_empty() and (B + E).is_empty()
        assert (E - B).is_empty()
        assert (B - E) == Polytope.full_space(2)  # {x | x + ∅ ⊆ B} is everything
        assert (np.eye(2) @ E).is_empty() and E.affine_map(np.ones((1, 2))).dim == 1
        assert E.project([1]).is_empty() and E.project([1]).dim == 1
        assert E.preimage(np.ones((2, 3))).is_empty()
        assert E <= B and not B <= E and E == Polytope.empty(2)
        assert convex_hull([E, B]) == B
        with pytest.raises(ValueError):
            E.sample(3)

    def test_nearly_empty_is_decided_by_tolerance(self):
        assert not Polytope([[1.0], [-1.0]], [0.0, 0.5 * TOL]).is_empty()
        assert Polytope([[1.0], [-1.0]], [0.0, -10 * TOL]).is_empty()


class TestLowerDimensional:
    def test_segment_two_ways(self):
        S1 = Polytope.from_vertices([[0.0, 0.0], [2.0, 1.0]])
        S2 = Polytope([[1, 0], [-1, 0], [1, -2], [-1, 2]], [2, 0, 0, 0])  # x in [0,2], x = 2y
        for S in (S1, S2):
            assert S.affine_dim() == 1 and not S.is_full_dimensional() and S.is_bounded()
            assert S.volume() == 0.0
            c, r = S.chebyshev_ball(relative=True)
            np.testing.assert_allclose(c, [1.0, 0.5], atol=1e-7)
            assert r == pytest.approx(math.hypot(2, 1) / 2)
            assert S.chebyshev_ball()[1] == 0.0
            np.testing.assert_allclose(np.sort(S.vertices, axis=0), [[0, 0], [2, 1]], atol=1e-9)
            assert S.contains([1.0, 0.5]) and not S.contains([1.0, 0.6])
        assert S1 == S2
        # a segment is in the box, the box is not in the segment
        B = Polytope.box([0, 0], [2, 1])
        assert S1 <= B and not B <= S1

    def test_point(self):
        P = Polytope.point([1.0, 2.0, 3.0])
        assert P.affine_dim() == 0 and P.volume() == 0.0
        assert P.contains([1, 2, 3]) and not P.contains([1, 2, 3.001])
        B = Polytope.box([0, 0, 0], [1, 1, 1])
        assert (B + P) == B.translate([1, 2, 3])
        assert (B - P) == B.translate([-1, -2, -3])
        np.testing.assert_allclose(P.sample(4, 0), np.tile([1.0, 2.0, 3.0], (4, 1)))

    def test_equality_constrained_cube_slice(self):
        # cube [-1,1]^3 cut by x+y+z = 0: a regular hexagon
        B = Polytope.box(-np.ones(3), np.ones(3))
        H = Polytope(B.A, B.b, [[1.0, 1.0, 1.0]], [0.0])
        assert H.affine_dim() == 2 and len(H.vertices) == 6
        np.testing.assert_allclose(H.vertices.sum(axis=1), 0.0, atol=1e-9)
        np.testing.assert_allclose(np.sort(np.abs(H.vertices), axis=1)[:, 0], 0.0, atol=1e-9)
        # area of a regular hexagon with side sqrt(2): (3 sqrt 3 / 2) * 2, projected onto (x, y)
        # the area shrinks by the cosine 1/sqrt(3) of the plane's tilt
        proj = H.project([0, 1])
        assert proj.volume() == pytest.approx(3 * math.sqrt(3) / math.sqrt(3))
        X = H.sample(50, 1)
        np.testing.assert_allclose(X.sum(axis=1), 0.0, atol=1e-9)
        assert np.all(B.contains(X))

    def test_thin_polytope_from_both_sides(self):
        # width far below tolerance: treated as lower-dimensional by both constructions
        T1 = Polytope([[0, 1], [0, -1], [1, 0], [-1, 0]], [1e-10, 0.0, 1.0, 1.0])
        T2 = Polytope.from_vertices([[-1, 0], [1, 0], [1, 1e-10], [-1, 1e-10]])
        assert T1.affine_dim() == 1 and T2.affine_dim() == 1
        assert T1 == T2 and T1.volume() == 0.0


class TestUnbounded:
    def test_halfspace(self):
        H = Polytope([[1.0, 1.0]], [1.0])
        assert not H.is_bounded() and H.is_full_dimensional() and H.volume() == np.inf
        assert len(H.lines) == 1 and len(H.rays) == 1
        np.testing.assert_allclose(abs(H.lines[0] @ [1, 1]), 0.0, atol=1e-12)
        assert H.support([1.0, 1.0]) == pytest.approx(1.0)
        assert H.support([1.0, 0.0]) == np.inf
        assert H.support([-1.0, -1.0]) == np.inf
        c, r = H.chebyshev_ball()
        assert r == np.inf and H.contains(c)
        lo, hi = H.bounding_box()
        assert np.all(np.isinf(lo)) and np.all(np.isinf(hi))
        with pytest.raises(ValueError):
            H.sample(2)

    def test_cone_generators_and_support_vs_lp(self):
        C = Polytope([[-1.0, 0.0], [1.0, -2.0]], [0.0, 0.0])  # x >= 0, x <= 2 y: apex at 0
        np.testing.assert_allclose(C.vertices, [[0.0, 0.0]], atol=1e-12)
        assert len(C.rays) == 2 and len(C.lines) == 0
        G = Polytope.from_vertices(C.vertices, rays=C.rays)
        assert G == C
        rng = np.random.default_rng(3)
        for d in random_directions(rng, 2, 20):
            assert C.support(d, method="vertex") == pytest.approx(lp_max(C.A, C.b, d), abs=1e-7)

    def test_slab_and_full_space(self):
        S = Polytope.box([-np.inf, -1.0], [np.inf, 1.0])
        assert not S.is_bounded() and len(S.lines) == 1 and len(S.rays) == 0
        assert S == Polytope.from_vertices([[0, -1], [0, 1]], lines=[[1, 0]])
        R = Polytope.full_space(2)
        assert R.contains(np.array([[1e6, -1e6]]))[0]
        assert S <= R and not R <= S and R == Polytope.from_vertices([[0, 0]], lines=np.eye(2))
        assert R.volume() == np.inf and R.affine_dim() == 2

    def test_operations_on_unbounded(self):
        H = Polytope([[0.0, 1.0]], [0.0])  # y <= 0
        B = Polytope.box([-1, -1], [1, 1])
        assert (H + B) == Polytope([[0.0, 1.0]], [1.0])
        assert (H - B) == Polytope([[0.0, 1.0]], [-1.0])
        assert (B - H).is_empty()  # an unbounded set never fits in a box
        assert (H & B) == Polytope.box([-1, -1], [1, 0])
        rot = np.array([[0.0, -1.0], [1.0, 0.0]])
        assert rot @ H == Polytope([[-1.0, 0.0]], [0.0])  # rotated by 90°: x >= 0
        img = np.array([[1.0, 1.0]]) @ H  # (x, y) -> x + y over y <= 0: all of R
        assert img == Polytope.full_space(1)
        # projection of an unbounded set: fourier and block agree
        Q = Polytope([[1, 1, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]], [1, 0, 0, 0]) & Polytope([[0, 0, 1]], [np.inf])
        W = Polytope([[1.0, 0.0, -1.0], [0.0, 1.0, 0.0]], [0.0, 1.0])  # x <= z, y <= 1
        for P in (Q, W):
            f = P.project([0, 1], method="fourier")
            k = P.project([0, 1], method="block")
            v = P.project([0, 1], method="vertex")
            assert f == k == v
        assert W.project([0, 1]) == Polytope([[0.0, 1.0]], [1.0])


class TestOneDimensional:
    def test_intervals(self):
        I = Polytope.box([-1.0], [2.0])
        J = Polytope.from_vertices([[0.5], [1.0], [0.7]])
        assert I.volume() == pytest.approx(3.0) and J.volume() == pytest.approx(0.5)
        assert (I + J) == Polytope.box([-0.5], [3.0])
        assert (I - J) == Polytope.box([-1.5], [1.0])
        assert (I & J) == J and J <= I and not I <= J
        assert (2.0 * I) == Polytope.box([-2.0], [4.0])
        assert (-I) == Polytope.box([-2.0], [1.0])
        assert Polytope.box([-1, 0], [2, 5]).project([0]) == I
        X = I.sample(200, 0)
        assert X.shape == (200, 1) and np.all(I.contains(X))
        assert abs(X.mean() - 0.5) < 0.25


# ---------------------------------------------------------------------------------------
# set operations against closed forms and identities
# ---------------------------------------------------------------------------------------


class TestIntersection:
    def test_boxes(self):
        A = Polytope.box([0, 0, -1], [2, 2, 1])
        B = Polytope.box([1, -1, 0], [3, 1, 4])
        assert (A & B) == Polytope.box([1, 0, 0], [2, 1, 1])

    @HYP
    @given(seed=seeds, n=st.integers(1, 3))
    def test_membership_is_conjunction(self, seed, n):
        rng = np.random.default_rng(seed)
        P, Q = random_hpoly(rng, n, 3 * n), random_hpoly(rng, n, 3 * n).translate(rng.normal(size=n) * 0.5)
        I = (P & Q).remove_redundancy()
        X = rng.uniform(-2, 2, size=(200, n))
        inside = I.contains(X)
        np.testing.assert_array_equal(inside, P.contains(X) & Q.contains(X))
        if not I.is_empty():
            assert np.all(P.contains(I.vertices)) and np.all(Q.contains(I.vertices))


class TestMinkowski:
    def test_boxes_sum_to_a_box(self):
        A = Polytope.box([-1, 0, 2], [1, 1, 3])
        B = Polytope.box([0, -2, -1], [0.5, 2, 1])
        assert (A + B) == Polytope.box([-1, -2, 1], [1.5, 3, 4])
        assert (A + B).volume() == pytest.approx(2.5 * 5 * 3)

    @HYP
    @given(seed=seeds, n=st.integers(2, 4))
    def test_support_is_additive(self, seed, n):
        rng = np.random.default_rng(seed)
        P, Q = random_hpoly(rng, n, 2 * n + 2), random_hpoly(rng, n, 2 * n + 2)
        S = P + Q
        for d in random_directions(rng, n, 10):
            want = lp_max(P.A, P.b, d) + lp_max(Q.A, Q.b, d)
            assert lp_max(S.A, S.b, d, S.Ae if len(S.Ae) else None, S.be if len(S.be) else None) == pytest.approx(want, abs=1e-7)

    def test_with_lower_dimensional_summand(self):
        # square ⊕ segment along x: a rectangle
        sq = Polytope.box([0, 0], [1, 1])
        seg = Polytope.from_vertices([[0, 0], [2, 0]])
        assert (sq + seg) == Polytope.box([0, 0], [3, 1])
        # two non-parallel segments: a parallelogram with |det| area
        seg2 = Polytope.from_vertices([[0, 0], [1, 3]])
        par = seg + seg2
        assert par.volume() == pytest.approx(abs(np.linalg.det([[2, 0], [1, 3]])))
        # two parallel segments: a segment
        assert (seg + seg).affine_dim() == 1 and (seg + seg) == Polytope.from_vertices([[0, 0], [4, 0]])

    def test_translation_operators(self):
        B = Polytope.box([0, 0], [1, 1])
        v = np.array([2.0, -1.0])
        assert (B + v) == (v + B) == Polytope.box([2, -1], [3, 0])
        assert (B - v) == Polytope.box([-2, 1], [-1, 2])
        assert (B + Polytope.point(v)) == (B + v)


class TestPontryagin:
    def test_boxes(self):
        A = Polytope.box([-3, -2], [3, 2])
        B = Polytope.box([-1, -0.5], [2, 0.5])
        assert (A - B) == Polytope.box([-2, -1.5], [1, 1.5])
        assert (B - A).is_empty()

    @HYP
    @given(seed=seeds, n=st.integers(2, 3))
    def test_identities(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n).affine_map(3.0)
        Q = random_hpoly(rng, n, 2 * n + 1)
        Q = Q.affine_map(0.5 / np.max(np.abs(np.r_[Q.bounding_box()])))  # fits in a 0.5-ball
        D = P - Q
        assert not D.is_empty()
        # (P ⊖ Q) ⊕ Q ⊆ P and (P ⊕ Q) ⊖ Q = P for convex P
        assert (D + Q) <= P
        assert ((P + Q) - Q) == P
        # membership: x in P ⊖ Q  <=>  x + vert(Q) ⊆ P, checked on samples
        for x in P.sample(20, rng):
            assert bool(D.contains(x)) == bool(np.all(P.contains(x + Q.vertices))) or abs(
                np.min(P.b[:, None] - P.A @ (x + Q.vertices).T)
            ) < 1e-6
        assert (P.pontryagin_difference(Q, method="lp")) == D

    def test_degenerate_subtrahends(self):
        B = Polytope.box([0, 0], [4, 2])
        seg = Polytope.from_vertices([[0, 0], [1, 0]])
        assert (B - seg) == Polytope.box([0, 0], [3, 2])
        assert (B - Polytope([[1.0, 0.0]], [0.0])).is_empty()
        # equality-constrained minuend: moving along the plane is fine, off it is not
        plane = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.ones(6), [[0, 0, 1]], [0.0])
        inplane = Polytope.from_vertices([[0, 0, 0], [0.5, 0, 0]])
        offplane = Polytope.from_vertices([[0, 0, 0], [0, 0, 0.5]])
        expect = Polytope.box([-1, -1, 0], [0.5, 1, 0])
        assert (plane - inplane) == expect
        assert (plane - offplane).is_empty()


class TestAffineMaps:
    def test_rotation_preserves_volume(self):
        th = 0.7
        Rz = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
        B = Polytope.box([-1, -2, 0], [1, 1, 3])
        img = Rz @ B
        assert img.volume() == pytest.approx(B.volume())
        np.testing.assert_allclose(np.sort(img.vertices, axis=0), np.sort(B.vertices @ Rz.T, axis=0), atol=1e-9)

    @HYP
    @given(seed=seeds, n=st.integers(2, 4))
    def test_determinant_scaling_and_both_paths(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n)
        M = rng.normal(size=(n, n))
        c = rng.normal(size=n)
        if abs(np.linalg.det(M)) < 0.05:
            M += np.eye(n)
        img = P.affine_map(M, c)  # H-rep path (invertible)
        via_v = Polytope.from_vertices(P.vertices @ M.T + c)  # V-rep path
        assert img == via_v
        assert img.volume() == pytest.approx(abs(np.linalg.det(M)) * P.volume(), rel=1e-7)
        # preimage undoes the image
        assert img.preimage(M, c) == P

    def test_singular_and_nonsquare_maps(self):
        B = Polytope.box([-1, -1, -1], [1, 1, 1])
        S = np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]])  # rank 2
        img = S @ B
        assert img.affine_dim() == 2 and img.volume() == 0.0 and not img.is_full_dimensional()
        assert np.all(img.contains(B.vertices @ S.T))
        assert img == Polytope.from_vertices(B.vertices @ S.T)
        lift = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # R^2 -> R^3
        sq = Polytope.box([0, 0], [1, 1])
        L = lift @ sq
        assert L.dim == 3 and L.affine_dim() == 2 and len(L.vertices) == 4
        # 1 x 3 map: the interval [min, max] of the linear form over the vertices
        f = np.array([[1.0, -2.0, 0.5]])
        J = f @ B
        vals = B.vertices @ f[0]
        assert J == Polytope.box([vals.min()], [vals.max()])
        assert (0.0 * sq).affine_dim() == 0

    @HYP
    @given(seed=seeds)
    def test_preimage_membership(self, seed):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, 3, 9)
        M = rng.normal(size=(3, 2))
        c = rng.normal(size=3) * 0.1
        pre = P.preimage(M, c)
        X = rng.uniform(-3, 3, size=(200, 2))
        np.testing.assert_array_equal(pre.contains(X), P.contains(X @ M.T + c))


class TestProjection:
    def test_box_projects_to_box(self):
        B = Polytope.box([-1, -2, -3, -4], [1, 2, 3, 4])
        for method in ("vertex", "fourier", "block"):
            assert B.project([3, 1], method=method) == Polytope.box([-4, -2], [4, 2])

    def test_simplex(self):
        n = 4
        S = Polytope.from_vertices(np.vstack([np.zeros(n), np.eye(n)]))
        assert S.volume() == pytest.approx(1 / math.factorial(n))
        T = Polytope.from_vertices(np.vstack([np.zeros(2), np.eye(2)]))
        for method in ("vertex", "fourier", "block"):
            assert S.project([0, 2], method=method) == T
            assert S.project([1], method=method) == Polytope.box([0], [1])

    @HYP
    @given(seed=seeds, n=st.integers(3, 5), k=st.integers(1, 2))
    def test_methods_agree_and_match_support(self, seed, n, k):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 4 * n)
        dims = sorted(rng.choice(n, size=n - k, replace=False).tolist())
        outs = {m: P.project(dims, method=m) for m in ("vertex", "fourier", "block")}
        assert outs["vertex"] == outs["fourier"] == outs["block"]
        # the projection's support in d equals P's support in the embedded direction (LP)
        V = outs["vertex"]
        for d in random_directions(rng, len(dims), 8):
            D = np.zeros(n)
            D[dims] = d
            assert V.support(d) == pytest.approx(lp_max(P.A, P.b, D), abs=1e-7)

    def test_order_of_dims(self):
        P = Polytope.from_vertices([[0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]])
        Q = P.project([2, 0])
        assert Q == Polytope.from_vertices([[0, 0], [0, 1], [3, 0]])

    def test_projection_of_lower_dimensional_and_equality_sets(self):
        # a triangle inside the plane x3 = x1 + x2 in R^3
        tri = Polytope.from_vertices([[0, 0, 0], [1, 0, 1], [0, 1, 1]])
        for method in ("vertex", "fourier", "block"):
            assert tri.project([0, 1], method=method) == Polytope.from_vertices([[0, 0], [1, 0], [0, 1]])
            seg = tri.project([2], method=method)
            assert seg == Polytope.box([0], [1])
        # equality-constrained box slice projected onto one coordinate
        B = Polytope.box(-np.ones(3), np.ones(3))
        H = Polytope(B.A, B.b, [[1.0, 1.0, 1.0]], [2.0])  # x+y+z = 2 within the cube
        for method in ("vertex", "fourier", "block"):
            assert H.project([0], method=method) == Polytope.box([0.0], [1.0])

    def test_random_4d_to_3d_methods_agree(self):
        rng = np.random.default_rng(0)
        P = random_hpoly(rng, 4, 30)
        ref = P.project([0, 1, 2], method="vertex")
        for method in ("fourier", "block"):
            assert P.project([0, 1, 2], method=method) == ref


# ---------------------------------------------------------------------------------------
# containment, equality, support, Chebyshev, volume, bounds, sampling
# ---------------------------------------------------------------------------------------


class TestContainment:
    @HYP
    @given(seed=seeds, n=st.integers(1, 4))
    def test_vertex_and_lp_methods_agree(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n)
        Q = P.affine_map(rng.uniform(0.7, 1.3)).translate(rng.normal(size=n) * 0.1)
        for a, b in ((P, Q), (Q, P), (P, P), (P & Q, P)):
            assert a.subset_of(b, method="vertex") == a.subset_of(b, method="lp")
        assert (P & Q) <= P and (P & Q) <= Q
        assert P <= P + Polytope.box(-0.01 * np.ones(n), 0.01 * np.ones(n))
        assert not (P + Polytope.box(-0.01 * np.ones(n), 0.01 * np.ones(n))) <= P

    def test_equality_ignores_representation(self):
        B = Polytope.box([0, 0], [1, 1])
        same = Polytope(5.0 * B.A[::-1], 5.0 * B.b[::-1])
        redundant = B & Polytope([[1.0, 1.0]], [2.0])
        assert B == same == redundant
        assert B != Polytope.box([0, 0], [1, 1 + 10 * TOL])
        assert B == Polytope.box([0, 0], [1, 1 + 0.1 * TOL])
        assert B != Polytope.box([0, 0, 0], [1, 1, 1])
        assert not (B == "not a polytope")

    def test_point_membership_vectorised(self):
        rng = np.random.default_rng(5)
        P = random_hpoly(rng, 3, 10)
        X = rng.uniform(-1.5, 1.5, size=(500, 3))
        vec = P.contains(X)
        loop = np.array([x in P for x in X])
        explicit = np.all(X @ P.A.T <= P.b + TOL, axis=1)
        np.testing.assert_array_equal(vec, loop)
        np.testing.assert_array_equal(vec, explicit)


class TestScalars:
    @HYP
    @given(seed=seeds, n=st.integers(1, 4))
    def test_support_methods_agree(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n)
        D = random_directions(rng, n, 15)
        np.testing.assert_allclose(P.support(D, method="vertex"), P.support(D, method="lp"), atol=1e-7)
        np.testing.assert_allclose(P.support(D), [lp_max(P.A, P.b, d) for d in D], atol=1e-7)

    def test_chebyshev_box_and_random(self):
        B = Polytope.box([0, 0, 0], [4, 2, 6])
        c, r = B.chebyshev_ball()
        assert r == pytest.approx(1.0) and c[1] == pytest.approx(1.0)
        rng = np.random.default_rng(2)
        P = random_hpoly(rng, 3, 12)
        c, r = P.chebyshev_ball()
        dist = P.b - P.A @ c  # distance to each facet (unit rows)
        assert np.min(dist) == pytest.approx(r, abs=1e-7)
        assert np.all(P.contains(c + r * random_directions(rng, 3, 100), tol=1e-7))

    @HYP
    @given(seed=seeds, n=st.integers(2, 4))
    def test_volume_vs_delaunay_of_vertices(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n)
        V = P.vertices
        tri = Delaunay(V)
        vol = sum(abs(np.linalg.det(V[s[1:]] - V[s[0]])) for s in tri.simplices) / math.factorial(n)
        assert P.volume() == pytest.approx(vol, rel=1e-9)

    def test_volume_monte_carlo(self):
        rng = np.random.default_rng(11)
        P = random_hpoly(rng, 3, 10)
        lo, hi = P.bounding_box()
        X = rng.uniform(lo, hi, size=(100_000, 3))
        est = P.contains(X).mean() * np.prod(hi - lo)
        assert P.volume() == pytest.approx(est, rel=0.03)

    @HYP
    @given(seed=seeds, n=st.integers(1, 4))
    def test_bounding_box_vs_vertices(self, seed, n):
        rng = np.random.default_rng(seed)
        P = random_hpoly(rng, n, 3 * n)
        lo, hi = P.bounding_box()
        np.testing.assert_allclose(lo, P.vertices.min(axis=0), atol=1e-9)
        np.testing.assert_allclose(hi, P.vertices.max(axis=0), atol=1e-9)
        E = np.eye(n)
        np.testing.assert_allclose(hi, [lp_max(P.A, P.b, e) for e in E], atol=1e-7)


class TestSampling:
    @pytest.mark.parametrize("method", ["rejection", "hit_and_run"])
    def test_inside_and_roughly_uniform(self, method):
        B = Polytope.box([0, 0], [2, 1])
        X = B.sample(3000, 0, method=method)
        assert X.shape == (3000, 2) and np.all(B.contains(X, tol=1e-12))
        np.testing.assert_allclose(X.mean(axis=0), [1.0, 0.5], atol=0.06)
        # a quarter of the mass in the left-bottom quarter
        frac = np.mean((X[:, 0] < 1) & (X[:, 1] < 0.5))
        assert abs(frac - 0.25) < 0.04

    def test_thin_simplex_uses_hit_and_run(self):
        S = Polytope.from_vertices([[0, 0, 0], [10, 0, 0], [0, 0.1, 0], [0, 0, 0.1]])
        X = S.sample(200, 3)
        assert np.all(S.contains(X, tol=1e-12))
        assert len(np.unique(X, axis=0)) == 200

    def test_reproducible(self):
        P = Polytope.from_vertices([[0, 0], [1, 0], [0, 1]])
        np.testing.assert_array_equal(P.sample(10, 7), P.sample(10, 7))


# ---------------------------------------------------------------------------------------
# the certification recursions of the thesis, computed two ways
# ---------------------------------------------------------------------------------------


class TestThesisSetRecursions:
    """App. A: Q(X) = A^-1 (X ⊕ -B U) is the projection of {(x,u) | A x + B u ∈ X, u ∈ U}."""

    def setup_method(self):
        self.Asys = np.array([[1.0, 0.1], [0.0, 1.0]])
        self.Bsys = np.array([[0.005], [0.1]])
        self.X = Polytope.box([-5, -2], [5, 2])
        self.U = Polytope.box([-1], [1])

    def test_pre_set_two_ways(self):
        Asys, Bsys, X, U = self.Asys, self.Bsys, self.X, self.U
        n, m = 2, 1
        # lifted set in (x, u): A x + B u ∈ X and u ∈ U
        lifted = X.preimage(np.hstack([Asys, Bsys])) & U.preimage(np.hstack([np.zeros((m, n)), np.eye(m)]))
        by_projection = {meth: lifted.project(range(n), method=meth) for meth in ("vertex", "fourier", "block")}
        by_formula = (X + (-(Bsys @ U))).preimage(Asys)  # A^-1 (X ⊕ -B U)
        for P in by_projection.values():
            assert P == by_formula

    def test_reach_set_two_ways(self):
        Asys, Bsys, X, U = self.Asys, self.Bsys, self.X, self.U
        reach = Asys @ X + Bsys @ U
        # graph {(x+, x, u) | x+ = A x + B u, x ∈ X, u ∈ U} projected on x+
        G = Polytope(
            np.vstack([np.hstack([np.zeros((4, 2)), X.A, np.zeros((4, 1))]), np.hstack([np.zeros((2, 4)), U.A])]),
            np.r_[X.b, U.b],
            np.hstack([np.eye(2), -Asys, -Bsys]),
            np.zeros(2),
        )
        for meth in ("vertex", "fourier", "block"):
            assert G.project([0, 1], method=meth) == reach

    def test_controllable_sets_are_nested_and_converge(self):
        Asys, Bsys, X, U = self.Asys, self.Bsys, self.X, self.U
        K = X
        vols = [K.volume()]
        for _ in range(40):
            lifted = K.preimage(np.hstack([Asys, Bsys])) & U.preimage(np.array([[0.0, 0.0, 1.0]]))
            K_next = (lifted.project([0, 1]) & X).remove_redundancy()
            assert K_next <= K  # C_{i+1} ⊆ C_i for the admissible sets C_i(X)
            vols.append(K_next.volume())
            if K_next == K:
                break
            K = K_next
        else:
            pytest.fail("maximal control invariant set not determined within 40 steps")
        # invariance (Theorem 3.2.2): K ⊆ Q(K)
        Q = (K + (-(Bsys @ U))).preimage(Asys)
        assert K <= Q
        assert np.all(np.diff(vols) <= 1e-9)


# ---------------------------------------------------------------------------------------
# plotting: the PNG is read back and its pixels checked
# ---------------------------------------------------------------------------------------


class TestPlot:
    @staticmethod
    def fraction_of_colour(png, rgb, tol=0.04):
        from matplotlib.image import imread

        img = imread(png)[..., :3]
        return float(np.mean(np.all(np.abs(img - np.asarray(rgb)) < tol, axis=-1)))

    def test_2d_fill_colour_and_area(self, tmp_path):
        from rtctl.certify.plot import plot_polytopes

        big, small = Polytope.box([0, 0], [4, 4]), Polytope.box([1, 1], [2, 2])
        out = plot_polytopes([big, small], ["feasible", "tunnel"], ["red", "cyan"], tmp_path / "a.png", "t", ["x", "y"])
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        red = self.fraction_of_colour(out, (1.0, 0.65, 0.65))
        # cyan with alpha 0.35 over the red fill
        over = 0.35 * np.array([0.0, 1.0, 1.0]) + 0.65 * np.array([1.0, 0.65, 0.65])
        mixed = self.fraction_of_colour(out, over)
        assert red > 0.2 and mixed > 0.01
        # the small box covers 1/16 of the big one: their pixel ratio says so (legend aside)
        assert mixed / (red + mixed) == pytest.approx(1 / 16, rel=0.35)

    def test_3d_projection_lower_dim_unbounded_union(self, tmp_path):
        from rtctl.certify.plot import plot_polytopes
        from rtctl.geometry.union import PolytopeUnion

        rng = np.random.default_rng(0)
        P4 = random_hpoly(rng, 4, 20)
        seg = Polytope.from_vertices([[0, 0, 0, 0], [0.5, 0.5, 0.5, 0]])
        half = Polytope([[1.0, 0, 0, 0]], [-0.5])
        U = PolytopeUnion([Polytope.box(-0.2 * np.ones(4), 0.2 * np.ones(4)), Polytope.point([0.5, 0.5, 0.5, 0.5])])
        out = plot_polytopes([P4, seg, half, U], ["P", "segment", "halfspace", "union"], ["red", "black", "green", "blue"],
                             tmp_path / "b.png", dims=[0, 1, 2])
        from matplotlib.image import imread

        img = imread(out)[..., :3]
        reddish = (img[..., 0] > 0.8) & (img[..., 0] - img[..., 1] > 0.25) & (img[..., 0] - img[..., 2] > 0.25)
        greenish = (img[..., 1] - img[..., 0] > 0.15) & (img[..., 1] - img[..., 2] > 0.15)
        assert reddish.mean() > 0.05 and greenish.mean() > 0.02  # stacked faces: several shades
        out2 = plot_polytopes(P4, path=tmp_path / "c.png")  # >3-D defaults to the first two coordinates
        assert out2.exists()
        out3 = plot_polytopes([Polytope.box([0], [1]), Polytope.point([2.0])], ["a", "b"], path=tmp_path / "d.png")
        assert out3.exists()

    def test_figure_without_path_and_bad_arguments(self):
        from matplotlib.figure import Figure

        from rtctl.certify.plot import plot_polytopes

        B = Polytope.box([0, 0], [1, 1])
        assert isinstance(plot_polytopes([B]), Figure)
        with pytest.raises(ValueError):
            plot_polytopes([B], labels=["a", "b"])
        with pytest.raises(ValueError):
            plot_polytopes([B, Polytope.box([0], [1])])
        with pytest.raises(ValueError):
            plot_polytopes([B], dims=[0, 1, 0, 1])


class TestDegenerateOperands:
    """The remaining operation × degenerate-operand combinations."""

    def test_intersection_with_lower_dimensional(self):
        seg = Polytope.from_vertices([[-1, -1], [3, 3]])
        B = Polytope.box([0, 0], [2, 2])
        I = seg & B
        assert I.affine_dim() == 1 and I == Polytope.from_vertices([[0, 0], [2, 2]])
        assert (seg & Polytope.box([5, 5], [6, 6])).is_empty()
        assert (seg & Polytope.point([1.0, 1.0])).affine_dim() == 0

    def test_image_of_lower_dimensional_and_unbounded(self):
        seg = Polytope.from_vertices([[0, 0], [1, 0]])
        rot = np.array([[0.0, -1.0], [1.0, 0.0]])
        assert rot @ seg == Polytope.from_vertices([[0, 0], [0, 1]])
        assert np.array([[1.0, 1.0], [1.0, 1.0]]) @ seg == Polytope.from_vertices([[0, 0], [1, 1]])
        cone = Polytope([[-1.0, 0.0], [0.0, -1.0]], [0.0, 0.0])  # first quadrant
        sheared = np.array([[1.0, 1.0], [0.0, 1.0]]) @ cone
        assert sheared == Polytope.from_vertices([[0, 0]], rays=[[1, 0], [1, 1]])
        flat = np.array([[1.0, 0.0], [0.0, 0.0]]) @ cone  # singular: the ray {x >= 0, y = 0}
        assert flat.affine_dim() == 1 and not flat.is_bounded()
        assert flat == Polytope([[-1.0, 0.0]], [0.0], [[0.0, 1.0]], [0.0])

    def test_preimage_degenerate(self):
        B = Polytope.box([-1, -1], [1, 1])
        M = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # only x1 matters: a slab in R^3
        slab = B.preimage(M)
        assert not slab.is_bounded() and slab == Polytope.box([-1, -np.inf, -np.inf], [1, np.inf, np.inf])
        assert B.preimage(M, c=[0.0, 5.0]).is_empty()  # second coordinate fixed outside
        seg = Polytope.from_vertices([[0, 0], [1, 1]])
        pre = seg.preimage(np.array([[1.0], [1.0]]))  # {t | (t, t) in seg}
        assert pre == Polytope.box([0], [1])
        assert seg.preimage(np.array([[1.0], [2.0]])) == Polytope.point([0.0])

    def test_redundancy_on_unbounded(self):
        A = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 2.0]])
        b = np.array([1.0, 2.0, 5.0, 1.0, 4.0])
        P = Polytope(A, b)  # only x <= 1 and y <= 1 matter
        assert Polytope(A[[0, 3]], b[[0, 3]]) & Polytope([[-1.0, 2.0]], [10.0]) != P  # not implied
        for method in ("lp", "cdd", "auto"):
            R = P.remove_redundancy(method=method)
            assert R.n_constraints == 2 and R == P
        with pytest.raises(ValueError):
            P.remove_redundancy(method="qhull")

    def test_pickle_roundtrip(self):
        import pickle

        for P in (Polytope.box([0, 0], [1, 2]), Polytope.from_vertices([[0, 0], [1, 1]]), Polytope.empty(2),
                  Polytope([[1.0, 0.0]], [0.0])):
            Q = pickle.loads(pickle.dumps(P))
            assert Q == P and Q.dim == P.dim


# ---------------------------------------------------------------------------------------
# regressions reported from the mp-QP work
# ---------------------------------------------------------------------------------------


def near_duplicate_facets(seed: int, n: int = 6):
    """Random bounded polytope P0 = {A0 x <= 1} and P = P0 with n extra rows that are copies
    of rows of A0 rotated by a random 1e-9..1e-5: P ⊆ P0 with almost the same volume, and P
    has clusters of nearly coincident vertices where the near-parallel facets meet."""
    rng = np.random.default_rng(seed)
    A0 = rng.normal(size=(3 * n, n))
    b0 = np.ones(3 * n)
    e = 10.0 ** rng.uniform(-9, -5)
    A = np.vstack([A0, A0[:n] + rng.normal(size=(n, n)) * e])
    b = np.r_[b0, b0[:n]]
    return Polytope(A, b), Polytope(A0, b0), A, b


def single_linkage_oracle(X: np.ndarray, tol: float) -> np.ndarray:
    """Smallest index of each connected component of {|x_i - x_j| <= tol}, by a dense
    distance matrix and breadth-first search (independent of the library's clustering)."""
    D = np.linalg.norm(X[:, None, :] - X[None, :, :], axis=2) <= tol
    label = -np.ones(len(X), dtype=int)
    for s in range(len(X)):
        if label[s] >= 0:
            continue
        label[s] = s
        stack = [s]
        while stack:
            i = stack.pop()
            for j in np.flatnonzero(D[i] & (label < 0)):
                label[j] = s
                stack.append(j)
    return np.unique(label)


class TestDuplicateRowClustering:
    """Facet merging clusters tens of thousands of Qhull facet rows (clutch-fill projection:
    26 000 rows in 35 clusters); the vectorised clustering must equal single linkage."""

    @HYP
    @given(seed=seeds, d=st.integers(1, 7), spread=st.sampled_from([0.0, 1e-6, 0.3, 0.7, 2.0]))
    def test_equals_single_linkage(self, seed, d, spread):
        from rtctl.geometry.rows import unique_rows as _unique_rows

        rng = np.random.default_rng(seed)
        tol = 10.0 ** rng.uniform(-12, -1)
        m = int(rng.integers(1, 90))
        centres = rng.normal(size=(int(rng.integers(1, m + 1)), d)) * rng.choice([tol, 3 * tol, 1.0, 1e6])
        X = centres[rng.integers(0, len(centres), m)] + rng.normal(size=(m, d)) * tol * spread
        if rng.random() < 0.3:
            X = np.round(X / tol) * tol  # points on the clustering grid's cell boundaries
        np.testing.assert_array_equal(_unique_rows(X, tol), single_linkage_oracle(X, tol))

    def test_chains_and_many_copies(self):
        from rtctl.geometry.rows import unique_rows as _unique_rows

        # a chain with steps just under tol is one cluster, just over tol is singletons
        t = np.arange(30.0)[:, None] * np.array([[0.6, 0.8]])
        np.testing.assert_array_equal(_unique_rows(t * 0.99e-3, 1e-3), [0])
        np.testing.assert_array_equal(_unique_rows(t * 1.01e-3, 1e-3), np.arange(30))
        # 35 hyperplanes, 800 noisy copies each, shuffled: one (the first) row per hyperplane
        rng = np.random.default_rng(1)
        H = rng.normal(size=(35, 7))
        lab = rng.permutation(np.repeat(np.arange(35), 800))
        X = H[lab] + rng.normal(size=(len(lab), 7)) * 1e-14
        got = _unique_rows(X, 1e-9)
        np.testing.assert_array_equal(got, np.sort([np.flatnonzero(lab == c)[0] for c in range(35)]))

    def test_clutch_fill_projection_methods_agree(self):
        """The set that took 42 s by the vertex method (EPSAC clutch fill, θ = 3 outputs,
        u(t-1), disturbance, set-point: a 7-D lifted set projected onto 6-D)."""
        from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons
        from rtctl.control.models.iomodel import IOModel
        from rtctl.control.models.realisation import realise, state_bounds
        from rtctl.control.linear.ssmpc import condense

        model = IOModel(A=[1, -2.736, 2.515, -0.7764], B=[0, 0.234], delay=1, Ts_s=0.001)
        cfg = EPSACConfig(horizons=Horizons(2, 10, 1), penalty="increment", lam=1e-3,
                          constraints=Constraints(u_min=0, u_max=0.8, y_min=0, y_max=14))
        real = realise(model, disturbance=True)
        q = condense(real, cfg, setpoint=None)
        lo, hi = state_bounds(real, y=(0, 14), u=(0, 0.8), n=(-1, 1))
        lo, hi = np.r_[lo, [0.0] * q.layout.u_prev_extra, 0.0], np.r_[hi, [0.8] * q.layout.u_prev_extra, 14.0]
        p, nu = q.Pi.shape[1], q.Xi.shape[1]
        Th = Polytope.box(lo, hi)
        A = np.vstack([np.hstack([-q.Pi, q.Xi]), np.hstack([Th.A, np.zeros((len(Th.b), nu))])])
        b = np.r_[q.f, Th.b]
        Xv = Polytope(A, b).project(range(p), method="vertex")
        Xf = Polytope(A, b).project(range(p), method="fourier")
        assert Xv == Xf
        assert Xv.n_constraints == Xf.n_constraints  # both irredundant: the same facets
        rng = np.random.default_rng(0)
        for d in random_directions(rng, p, 10):  # support by an LP on the lifted set
            assert Xv.support(d) == pytest.approx(lp_max(A, b, np.r_[d, np.zeros(nu)]), abs=1e-7)


class TestNearlyDegenerateVertexSets:
    """Clusters of nearly coincident vertices in 6-D make Qhull's merging give up
    (QH6271 / QH6347 "wide merge")."""

    def test_facets_of_clustered_vertices(self):
        """V -> H fell back to cddlib and crashed on its missing vertices (ValueError from
        ``Vext @ N.T``); cddlib's own completeness check had accepted a wrong result."""
        P, _, A, b = near_duplicate_facets(6)
        Q = Polytope.from_vertices(P.vertices)
        assert Q == P
        rng = np.random.default_rng(0)
        for d in random_directions(rng, 6, 20):
            assert Q.support(d) == pytest.approx(lp_max(A, b, d), abs=1e-6)
        # the cached V-rep of Q describes Q's own H-rep
        R = Polytope(Q.A, Q.b)
        D = random_directions(rng, 6, 40)
        np.testing.assert_allclose(R.support(D), Q.support(D), atol=1e-7)
        assert np.all(Q.contains(Q.vertices, tol=1e-7))

    def test_projection_when_qhull_refuses(self, monkeypatch):
        """The mp-QP feasible-set projection (5 inputs, 3 parameters, 30 rows) with Qhull's
        convex hull failing, as it did on that problem: the cddlib fallback must give the set."""
        import rtctl.geometry.representation as poly  # every Qhull call of the geometry layer
        from scipy.spatial import QhullError

        rng = np.random.default_rng(3)
        Xi, Pi, f = rng.normal(size=(30, 5)), rng.normal(size=(30, 3)), rng.uniform(0.5, 1.5, 30)
        box = Polytope.box(np.r_[-np.ones(3), np.full(5, -np.inf)], np.r_[np.ones(3), np.full(5, np.inf)])
        L = Polytope(np.hstack([-Pi, Xi]), f) & box
        Lv = Polytope(L.A, L.b)
        Lv.vertices  # H -> V by the halfspace intersection, before Qhull is switched off

        def refuse(*args, **kwargs):
            raise QhullError("QH6271 qhull topology error (qh_check_dupridge): wide merge")

        monkeypatch.setattr(poly, "ConvexHull", refuse)
        X = Lv.project([0, 1, 2], method="vertex")
        monkeypatch.undo()
        for d in random_directions(rng, 3, 30):
            assert X.support(d) == pytest.approx(lp_max(L.A, L.b, np.r_[d, np.zeros(5)]), abs=1e-7)
        assert X == Polytope(L.A, L.b).project([0, 1, 2], method="vertex")
        assert all(facet_is_supported(X, i) for i in range(X.n_constraints))

    @pytest.mark.parametrize("seed", [50, 1])  # QH6347 and QH6271 in Qhull's exact merging
    def test_volume_of_clustered_vertices(self, seed):
        """P ⊆ P0 and P0 \\ P is a sliver of relative volume ~1e-6: vol(P0), from a
        well-conditioned hull, brackets vol(P) (and Monte Carlo checks vol(P0))."""
        P, P0, _, _ = near_duplicate_facets(seed)
        v, v0 = P.volume(), P0.volume()
        assert v0 * (1 - 1e-5) <= v <= v0 * (1 + 1e-7)
        rng = np.random.default_rng(seed)
        lo, hi = P0.bounding_box()
        X = rng.uniform(lo, hi, size=(20000, 6))
        frac = np.mean(P0.contains(X))
        assert v0 == pytest.approx(frac * np.prod(hi - lo), rel=6 / np.sqrt(20000 * frac))

    def test_volume_raises_instead_of_guessing(self, monkeypatch):
        import rtctl.geometry.representation as poly  # every Qhull call of the geometry layer
        from scipy.spatial import QhullError

        from rtctl.errors import SolverError

        B = Polytope.box([0, 0, 0], [1, 2, 3])
        B.vertices

        def refuse(*args, **kwargs):
            raise QhullError("QH6347 qhull precision error (qh_mergefacet): wide merge")

        monkeypatch.setattr(poly, "ConvexHull", refuse)
        with pytest.raises(SolverError):
            B.volume()
        assert Polytope.from_vertices([[0, 0, 0], [1, 0, 0], [0, 1, 0]]).volume() == 0.0  # flat: no Qhull


class TestRedundancyIndices:
    @HYP
    @given(seed=seeds, n=st.integers(2, 4), method=st.sampled_from(["auto", "qhull", "lp", "cdd"]))
    def test_kept_rows_are_the_irredundant_ones(self, seed, n, method):
        rng = np.random.default_rng(seed)
        A = rng.normal(size=(4 * n, n))
        b = rng.uniform(0.5, 1.5, size=4 * n)
        A, b = np.vstack([A, 2.0 * A[:2]]), np.r_[b, 2.0 * b[:2] + 1.0]  # scaled, looser copies
        P = Polytope(A, b)
        if not P.is_bounded():
            return
        Q, idx = P.remove_redundancy(method=method, return_indices=True)
        np.testing.assert_allclose(Q.A, P.A[idx], atol=1e-12)
        np.testing.assert_allclose(Q.b, P.b[idx], atol=1e-12)
        assert Q == P and len(set(idx)) == len(idx)
        # independent LPs: a row is redundant iff max of its normal over the other rows is <= b_i
        for i in range(len(b)):
            others = np.delete(np.arange(len(b)), i)
            h = lp_max(P.A[others], P.b[others], P.A[i])
            if abs(h - P.b[i]) > 1e-6:  # else undecidable at the tolerance
                assert (i in idx) == (h > P.b[i]), (i, h, P.b[i])
        assert Q.remove_redundancy(return_indices=True)[1].tolist() == list(range(Q.n_constraints))

    def test_equalities_implicit_and_constant_rows(self):
        A = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1],
                      [1, 1, 0], [0, 0, 2]])
        b = np.array([1.0, 1, 0, 1, 1, 0, 5, 0])  # z <= 0, -z <= 0, 2z <= 0: implicit z = 0
        P = Polytope(A, b)
        Q, idx = P.remove_redundancy(return_indices=True)
        assert sorted(idx) == [0, 1, 3, 4] and Q == P and Q.affine_dim() == 2
        np.testing.assert_allclose(Q.A, P.A[idx], atol=1e-12)
        # explicit equality: rows are restricted to the affine hull {x = y}, rescaled
        E = Polytope([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], [1.0, 1.0, 3.0, 10.0], [[1.0, -1.0]], [0.0])
        R, jdx = E.remove_redundancy(return_indices=True)
        assert sorted(jdx) == [0, 1] and R == E
        hull_dir = np.array([1.0, 1.0]) / np.sqrt(2)
        for j, i in enumerate(jdx):  # same constraint along the hull direction, unit norm
            assert np.sign(R.A[j] @ hull_dir) == np.sign(E.A[i] @ hull_dir)
        for S in (Polytope.empty(2), Polytope.point([1.0, 2.0])):
            assert len(S.remove_redundancy(return_indices=True)[1]) == 0
        assert isinstance(P.remove_redundancy(), Polytope)  # the default return is unchanged
