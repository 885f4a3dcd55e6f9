"""Recursive feasibility: closed loop of an explicit controller and its invariant subset.

Thesis section 3.4. An explicit MPC law U*(x) = F_r x + G_r on a polyhedral partition
{P_r} of the feasible set X_F (theorem 3.4.2) closes the loop into the PWA autonomous system
(eq. 3.21)

    x(t+1) = (A + B F_r) x(t) + B G_r       if H_r x(t) <= K_r,

and a positively invariant subset O(X_F) of it certifies recursive feasibility and practical
stability (lemma 3.4.1). :func:`invariant_subset` is algorithm 6: with the transition
matrix V(s, v) = 1 iff some x ∈ P_s is mapped into P_v (eq. 3.22) and the modification
vector M(r) = 1 iff P_r changed in the last iteration (eq. 3.23), every start region is cut
down to the points whose successor stays in the partition,

    S_{s,v}^{i+1} = {x ∈ P_s^i | f_s(x) ∈ P_v^i},        P_s^{i+1} = ∪_v S_{s,v}^{i+1},

recomputing S_{s,v} only when P_v was modified (the M(v) = 0 shortcut of step 2). A new
P_s that is convex replaces P_s (step 3a); a non-convex one is split into its pieces
S_{s,v}, which become regions of their own with the transitions they already know (step
3b). The iteration stops when no region was modified (step 4) or at ``max_iter``, when the
result says "not converged" and no set is certified.

Implementation notes (beyond the printed algorithm):

* A region may carry several candidate maps (a PWA controller whose multiplicity was not
  resolved to a single law on that piece, see :mod:`rtctl.certify.pwa`). The state then
  follows one of them, which one depends on x; the algorithm keeps only the points whose
  successor under *every* candidate stays in the partition (sound, possibly conservative).
  The keys of the S-pieces are then tuples (v_1, ..., v_L), one target region per map.
* "P_s unchanged" is decided by region difference (the pieces cover P_s within the
  polytope tolerance), not by volume alone; pieces whose Chebyshev radius is below
  ``InvariantOptions.min_radius`` are dropped as measure-zero (this only removes points).
* After convergence the result is verified independently: every final region's image under
  each of its maps must be covered by the union of the final regions (``verified``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import QhullError

from rtctl.errors import ModelError, SolverError
from rtctl.geometry.polytope import Polytope, convex_hull
from rtctl.geometry.union import PolytopeUnion, regiondiff

__all__ = [
    "AffineMap",
    "ClosedLoopPiece",
    "InvariantOptions",
    "InvariantSubsetResult",
    "closed_loop_dynamics",
    "invariant_subset",
    "simulate_closed_loop",
]

Progress = Callable[[str], None]


def _quiet(_msg: str) -> None:
    return None


@dataclass(frozen=True)
class AffineMap:
    """x ↦ A x + c."""

    A: np.ndarray
    c: np.ndarray

    def __post_init__(self):
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        c = np.asarray(self.c, dtype=float).ravel()
        if A.shape[0] != c.shape[0]:
            raise ModelError(f"affine map: A has {A.shape[0]} rows, c has {c.shape[0]} entries")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(c))):
            raise ModelError("affine map A, c must be finite")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "c", c)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return x @ self.A.T + self.c


@dataclass(frozen=True)
class ClosedLoopPiece:
    """One region of a closed-loop PWA system: x(t+1) = maps[k](x) for x in ``region``.

    ``maps`` has one entry for an ordinary region. Several entries mean the successor is one
    of them (unresolved multiplicity); the invariant subset then guards against all.
    ``label`` names the controller region the piece came from.
    """

    region: Polytope
    maps: tuple[AffineMap, ...]
    label: int = -1

    def __post_init__(self):
        if not isinstance(self.region, Polytope):
            raise ModelError("closed-loop piece region must be a Polytope")
        maps = tuple(self.maps)
        if not maps:
            raise ModelError("closed-loop piece needs at least one map")
        n = self.region.dim
        for M in maps:
            if M.A.shape != (n, n):
                raise ModelError(f"closed-loop map must be {n}x{n}, got {M.A.shape}")
        object.__setattr__(self, "maps", maps)


def closed_loop_dynamics(
    A: np.ndarray,
    B: np.ndarray,
    laws: Sequence[tuple[Polytope, np.ndarray, np.ndarray]],
    *,
    f: np.ndarray | None = None,
    n_u: int | None = None,
    parameter: np.ndarray | None = None,
    n_held: int = 0,
) -> list[ClosedLoopPiece]:
    """Eq. 3.21: the closed loop of x(t+1) = A x + B u (+ f) under an explicit law.

    ``laws`` are (region, F, G) with U*(θ) = F θ + G on the region; only the first ``n_u``
    rows (default: B's input count) of U* — the applied move u(t) — enter the loop. θ is

    * the state x;
    * [x; p] with a fixed extra parameter ``parameter`` = p (e.g. a set-point): regions are
      sliced at that p and the law's p-part moves into the offset (empty slices dropped);
    * [x; p] with ``n_held`` = dim p trailing parameters held constant, p(t+1) = p(t): the
      closed loop lives in θ-space (an invariant set then certifies every p it contains).
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    m = B.shape[1] if n_u is None else int(n_u)
    f = np.zeros(n) if f is None else np.asarray(f, dtype=float).ravel()
    p = np.zeros(0) if parameter is None else np.asarray(parameter, dtype=float).ravel()
    out: list[ClosedLoopPiece] = []
    if n_held:
        if p.size:
            raise ModelError("give either a fixed parameter or n_held, not both")
        for r, (P, F, G) in enumerate(laws):
            F = np.atleast_2d(np.asarray(F, dtype=float))
            G = np.asarray(G, dtype=float).ravel()
            if F.shape[1] != n + n_held or P.dim != n + n_held:
                raise ModelError(f"law {r}: expected parameters of dimension {n + n_held}, got F {F.shape}")
            Acl = np.zeros((n + n_held, n + n_held))
            Acl[:n, :n] = A
            Acl[:n] += B @ F[:m]
            Acl[n:, n:] = np.eye(n_held)
            c = np.r_[B @ G[:m] + f, np.zeros(n_held)]
            out.append(ClosedLoopPiece(P, (AffineMap(Acl, c),), r))
        return out
    for r, (P, F, G) in enumerate(laws):
        F = np.atleast_2d(np.asarray(F, dtype=float))
        G = np.asarray(G, dtype=float).ravel()
        if F.shape[1] != n + p.size or P.dim != n + p.size:
            raise ModelError(
                f"law {r}: expected parameters of dimension {n + p.size} (state {n} + {p.size} fixed), "
                f"got F {F.shape} on a region in R^{P.dim}"
            )
        Fx, Fp = F[:m, :n], F[:m, n:]
        g = G[:m] + Fp @ p
        if p.size:
            E = np.vstack([np.eye(n), np.zeros((p.size, n))])
            region = P.preimage(E, np.r_[np.zeros(n), p])
        else:
            region = P
        if region.is_empty() or not region.is_full_dimensional():
            continue
        out.append(ClosedLoopPiece(region, (AffineMap(A + B @ Fx, B @ g + f),), r))
    if p.size and laws and not out:
        raise ModelError(
            f"no region of the explicit law has a full-dimensional slice at the fixed parameter p = "
            f"{p.tolist()} (it lies outside the law's parameter set)"
        )
    return out


@dataclass(frozen=True)
class InvariantOptions:
    """Iteration cap and tolerances of algorithm 6."""

    max_iter: int = 200
    min_radius: float = 0.0  # S-pieces with a smaller Chebyshev radius (relative to the set size) are dropped
    record_removed: bool = True  # keep the removed pieces with their iteration number
    verify: bool = True  # check f(P_s) ⊆ ∪ P_v for the final partition
    merge_convex: bool = True  # step 3a: a convex union of pieces becomes one region
    max_regions: int = 100_000

    def __post_init__(self):
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ModelError(f"max_iter must be a positive integer, got {self.max_iter}")
        if not (self.min_radius >= 0 and math.isfinite(self.min_radius)):
            raise ModelError(f"min_radius must be >= 0, got {self.min_radius}")
        if int(self.max_regions) != self.max_regions or self.max_regions < 1:
            raise ModelError(f"max_regions must be a positive integer, got {self.max_regions}")


@dataclass
class InvariantSubsetResult:
    """Outcome of algorithm 6.

    ``regions`` is the final partition of O(X_F) (each with the maps and label of the piece it
    came from) when ``converged``; otherwise the partition at the cap, which is *not*
    invariant. ``removed`` lists (polytope, iteration) for the parts cut away.
    """

    converged: bool
    iterations: int
    message: str
    regions: list[ClosedLoopPiece]
    verified: bool | None
    removed: list[tuple[Polytope, int]] = field(default_factory=list)
    volume_history: list[float] = field(default_factory=list)
    initial_regions: int = 0
    n_transitions: int = 0
    elapsed_s: float = 0.0
    max_violation: float | None = None

    @property
    def n_regions(self) -> int:
        return len(self.regions)

    @property
    def union(self) -> PolytopeUnion:
        if not self.regions:
            return PolytopeUnion([], dim=self._dim)
        return PolytopeUnion([p.region for p in self.regions])

    @property
    def certified(self) -> bool:
        """Converged, nonempty and (when checked) verified invariant."""
        return bool(self.converged and self.regions and self.verified is not False)

    _dim: int = 0

    def volume(self) -> float:
        return float(sum(_safe_volume(p.region) for p in self.regions))

    def locate(self, X: np.ndarray) -> np.ndarray:
        """Index of the final region containing each point (-1: outside O)."""
        return _locate([p.region for p in self.regions], np.atleast_2d(X))

    def merged(self) -> list[ClosedLoopPiece]:
        """The partition with neighbouring regions of the same controller piece (label and
        maps) merged wherever their union is convex (greedy, pairwise)."""
        groups: dict = {}
        for pc in self.regions:
            groups.setdefault((pc.label, id(pc.maps)), []).append(pc)
        out = []
        for grp in groups.values():
            for P in merge_disjoint([pc.region for pc in grp]):
                out.append(ClosedLoopPiece(P, grp[0].maps, grp[0].label))
        return out

    def summary(self) -> dict:
        return {
            "converged": self.converged,
            "certified": self.certified,
            "verified": self.verified,
            "iterations": self.iterations,
            "regions": self.n_regions,
            "initial_regions": self.initial_regions,
            "volume": self.volume() if self.regions else 0.0,
            "message": self.message,
            "elapsed_s": round(self.elapsed_s, 3),
        }


def _locate(polys: Sequence[Polytope], X: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    idx = np.full(len(X), -1, dtype=int)
    for i, P in enumerate(polys):
        todo = idx < 0
        if not todo.any():
            break
        hit = P.contains(X[todo], tol)
        idx[np.flatnonzero(todo)[hit]] = i
    return idx


# ---------------------------------------------------------------------------------------
# merging regions of a partition
# ---------------------------------------------------------------------------------------


def _bbox_touch(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], tol: float = 1e-9) -> bool:
    return bool(np.all(a[0] <= b[1] + tol) and np.all(b[0] <= a[1] + tol))


def _vbox(P: Polytope) -> tuple[np.ndarray, np.ndarray]:
    V = P.vertices
    return V.min(axis=0), V.max(axis=0)


def _neighbour_pairs(polys: Sequence[Polytope], decimals: int = 6) -> set[tuple[int, int]]:
    """Pairs (i, j) of polytopes with a common facet hyperplane on opposite sides."""
    index: dict[tuple, list[int]] = {}
    keys = []
    for i, P in enumerate(polys):
        ks = [tuple(np.round(np.r_[a, beta], decimals)) for a, beta in zip(P.A, P.b)]
        keys.append(ks)
        for k in ks:
            index.setdefault(k, []).append(i)
    pairs = set()
    for i, ks in enumerate(keys):
        for k in ks:
            opp = tuple(-v if v != 0 else 0.0 for v in k)
            for j in index.get(opp, ()):
                if j != i:
                    pairs.add((min(i, j), max(i, j)))
    return pairs


def merge_disjoint(polys: Sequence[Polytope], rtol: float = 1e-9) -> list[Polytope]:
    """Greedy pairwise merging of interior-disjoint polytopes whose union is convex.

    Only neighbours (a common facet hyperplane, opposite sides) are tried. The union of
    disjoint P and Q is convex iff vol(conv(P ∪ Q)) = vol(P) + vol(Q) (the hull minus the
    union is then of measure zero, and both are closed).
    """
    items = [P.remove_redundancy() for P in polys]
    vols = [P.volume() for P in items]
    boxes = [_vbox(P) for P in items]
    tried: set[tuple[int, int]] = set()
    while len(items) > 1:
        ids = [id(P) for P in items]
        used: set[int] = set()
        new_items: list[tuple[Polytope, float, tuple]] = []
        for i, j in sorted(_neighbour_pairs(items)):
            if i in used or j in used:
                continue
            key = (ids[i], ids[j])
            if key in tried or not _bbox_touch(boxes[i], boxes[j]):
                continue
            tried.add(key)
            H = convex_hull([items[i], items[j]])
            vh = H.volume()
            if vh <= (vols[i] + vols[j]) * (1.0 + rtol):
                H = H.remove_redundancy()
                used.update((i, j))
                new_items.append((H, vh, _vbox(H)))
        if not new_items:
            break
        keep = [k for k in range(len(items)) if k not in used]
        items = [items[k] for k in keep] + [h for h, _, _ in new_items]
        vols = [vols[k] for k in keep] + [v for _, v, _ in new_items]
        boxes = [boxes[k] for k in keep] + [b for _, _, b in new_items]
    return items


# ---------------------------------------------------------------------------------------
# algorithm 6
# ---------------------------------------------------------------------------------------


@dataclass
class _Region:
    poly: Polytope
    maps: tuple[AffineMap, ...]
    label: int
    lo: np.ndarray
    hi: np.ndarray
    pieces: list  # [(key: target ids, one per map; S-piece Polytope)]
    alive: bool = True
    removed_at: int | None = None


def _preimage(P: Polytope, M: AffineMap, tol: float = 1e-9) -> Polytope:
    """{x | M(x) ∈ P}, with rows that the map annihilates up to round-off made exactly zero.

    A singular closed-loop map (an active output constraint makes a predicted coordinate
    constant) sends a row a of P to a A ≈ 0 with round-off entries; normalising such a row
    would turn it into an arbitrary hyperplane. Rows with |a A| <= tol·|A| are constant on the
    whole space: kept when a c <= b + tol (always satisfied) and otherwise the set is empty.
    """
    scale = max(1.0, float(np.abs(M.A).max()))
    rows, rhs = P.A @ M.A, P.b - P.A @ M.c
    small = np.linalg.norm(rows, axis=1) <= tol * scale
    if np.any(rhs[small] < -tol * max(1.0, float(np.abs(P.b).max(initial=0.0)))):
        return Polytope.empty(M.A.shape[1])
    erows, erhs = P.Ae @ M.A, P.be - P.Ae @ M.c
    esmall = np.linalg.norm(erows, axis=1) <= tol * scale
    if np.any(np.abs(erhs[esmall]) > tol * max(1.0, float(np.abs(P.be).max(initial=0.0)))):
        return Polytope.empty(M.A.shape[1])
    n = M.A.shape[1]
    return Polytope(rows[~small].reshape(-1, n), rhs[~small], erows[~esmall].reshape(-1, n), erhs[~esmall])


def _is_convex(U: PolytopeUnion) -> bool:
    """Convexity of a union of S-pieces; False when the hull cannot be computed numerically
    (the pieces then stay separate regions, step 3b: the same set, more regions)."""
    try:
        return U.is_convex()
    except (QhullError, SolverError):
        return False


def _safe_volume(P: Polytope) -> float:
    """Volume, NaN when the hull computation fails numerically (callers must not rely on it)."""
    try:
        return float(P.volume())
    except (QhullError, SolverError, ValueError):
        return math.nan


def _box(P: Polytope) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box from the vertices, or by 2n LPs when no vertex enumeration succeeds
    (thin pieces bounded by fans of nearly parallel facets)."""
    try:
        V = P.vertices
    except (QhullError, SolverError):
        E = np.eye(P.dim)
        h = P.support(np.vstack([E, -E]), method="lp")
        return -h[P.dim :], h[: P.dim]
    return V.min(axis=0), V.max(axis=0)


def _image_box(P: Polytope, M: AffineMap) -> tuple[np.ndarray, np.ndarray]:
    try:
        Y = M(P.vertices)
    except (QhullError, SolverError):
        D = np.vstack([M.A, -M.A])
        h = P.support(D, method="lp")
        n = M.A.shape[0]
        return -h[n:] + M.c, h[:n] + M.c
    return Y.min(axis=0), Y.max(axis=0)


class _Alg6:
    def __init__(self, pieces: Sequence[ClosedLoopPiece], opt: InvariantOptions, progress: Progress):
        self.opt = opt
        self.progress = progress
        self.regions: list[_Region] = []
        self.n = pieces[0].region.dim
        self.removed: list[tuple[Polytope, int]] = []
        self.n_transitions = 0
        lo_all = np.full(self.n, np.inf)
        hi_all = np.full(self.n, -np.inf)
        for pc in pieces:
            if pc.region.dim != self.n:
                raise ModelError("closed-loop pieces must all live in the same space")
            P = pc.region.remove_redundancy()
            if P.is_empty() or not P.is_full_dimensional():
                continue
            if not P.is_bounded():
                raise ModelError("algorithm 6 needs bounded regions (the feasible set must be compact)")
            lo, hi = _box(P)
            lo_all, hi_all = np.minimum(lo_all, lo), np.maximum(hi_all, hi)
            self.regions.append(_Region(P, pc.maps, pc.label, lo, hi, []))
        if not self.regions:
            raise ModelError("no full-dimensional region to compute an invariant subset of")
        self.n0 = len(self.regions)
        self.scale = float(np.max(hi_all - lo_all))
        self.box_tol = 1e-9 * max(1.0, self.scale)

    # -- geometry helpers ---------------------------------------------------------------
    def _thin(self, S: Polytope) -> bool:
        if S.is_empty() or not S.is_full_dimensional():
            return True
        _, r = S.chebyshev_ball()
        return r <= self.opt.min_radius * max(1.0, self.scale)

    def _candidates(self, S: Polytope, M: AffineMap, among: Sequence[int]) -> list[int]:
        lo, hi = _image_box(S, M)
        out = []
        for v in among:
            R = self.regions[v]
            if not R.alive:
                continue
            if np.all(lo <= R.hi + self.box_tol) and np.all(hi >= R.lo - self.box_tol):
                out.append(v)
        return out

    def _split(self, S: Polytope, maps: Sequence[AffineMap], targets: Sequence[Sequence[int]]) -> list:
        """[(v_1..v_L), S ∩ ∩_l f_l^-1(P_{v_l})] over the candidate targets, thin pieces dropped.

        For a singular map the preimages of two regions that share a face can overlap in a
        full-dimensional set (the image lies in the common face); the later piece then gets
        the part not already assigned, so the pieces stay interior-disjoint.
        """
        acc: list[tuple[tuple[int, ...], Polytope]] = [((), S)]
        for M, cand in zip(maps, targets):
            singular = np.linalg.matrix_rank(M.A) < self.n
            nxt = []
            for key, piece in acc:
                done: list[Polytope] = []
                for v in self._candidates(piece, M, cand):
                    Pv = self.regions[v].poly
                    S2 = piece & _preimage(Pv, M)
                    if self._thin(S2):
                        continue
                    S2 = S2.remove_redundancy()
                    parts = [S2]
                    if singular and done:
                        parts = [P for P in regiondiff(S2, done) if not self._thin(P)]
                    for P in parts:
                        P = P.remove_redundancy()
                        nxt.append(((*key, v), P))
                        done.append(P)
            acc = nxt
            if not acc:
                break
        return acc

    def _covers(self, P: Polytope, pieces: Sequence[Polytope]) -> bool:
        vol = _safe_volume(P)
        tot = sum(_safe_volume(S) for S in pieces)
        if math.isfinite(vol) and math.isfinite(tot) and tot < vol * (1.0 - 1e-9) - 1e-15:
            return False  # quick exit; equality is always confirmed by region difference
        return regiondiff(P, pieces).is_empty()

    # -- the iteration ---------------------------------------------------------------------
    def run(self) -> InvariantSubsetResult:
        t0 = time.perf_counter()
        opt = self.opt
        n0 = len(self.regions)
        all_ids = list(range(n0))
        # step 1: transitions V and the first S-pieces (everything counts as modified, M = 1)
        for s, R in enumerate(self.regions):
            R.pieces = self._split(R.poly, R.maps, [all_ids] * len(R.maps))
        self.n_transitions = sum(len({k for k, _ in R.pieces}) for R in self.regions)
        self.progress(f"algorithm 6: {n0} regions, {self.n_transitions} transitions (V)")
        replaced: dict[int, list[int]] = {}
        modified = self._apply(set(range(n0)), 1, replaced)
        history = [self._volume()]
        it = 1
        while modified:
            if it >= opt.max_iter:
                return self._result(False, it, f"not converged within {opt.max_iter} iterations "
                                    f"({len(modified)} regions still modified)", history, n0, t0)
            if sum(R.alive for R in self.regions) > opt.max_regions:
                return self._result(False, it, f"not converged: more than {opt.max_regions} regions", history, n0, t0)
            it += 1
            changed_ids = set(modified) | set(replaced)
            dirty: set[int] = set()
            for s, R in enumerate(self.regions):
                if not R.alive:
                    continue
                new_pieces: list = []
                touched = False
                for key, S in R.pieces:
                    if not any(v in changed_ids for v in key):
                        new_pieces.append((key, S))
                        continue
                    touched = True
                    # the pieces of a modified target: itself (shrunk) or its children (split)
                    targets = [replaced.get(v, [v]) for v in key]
                    new_pieces.extend(self._split(S, R.maps, targets))
                if touched:
                    R.pieces = new_pieces
                    dirty.add(s)
            replaced = {}
            modified = self._apply(dirty, it, replaced)
            history.append(self._volume())
            alive = sum(R.alive for R in self.regions)
            self.progress(f"algorithm 6 iteration {it}: {len(modified)} regions modified, {alive} regions, "
                          f"volume {history[-1]:.6g}")
        return self._result(True, it, f"converged after {it} iterations", history, n0, t0)

    def _apply(self, dirty: set[int], it: int, replaced: dict[int, list[int]]) -> set[int]:
        """Step 3 for the regions whose pieces changed; returns the set M of modified regions."""
        modified: set[int] = set()
        for s in sorted(dirty):
            R = self.regions[s]
            pieces = [S for _, S in R.pieces]
            if pieces and self._covers(R.poly, pieces):
                continue  # M(s) = 0: P_s^{i+1} = P_s^i (pieces refined, set unchanged)
            modified.add(s)
            if self.opt.record_removed:
                gone = regiondiff(R.poly, pieces) if pieces else PolytopeUnion([R.poly])
                self.removed.extend((g, it) for g in gone)
            if not pieces:
                R.alive = False
                R.removed_at = it
                replaced[s] = []
                continue
            if len(pieces) == 1:
                R.poly = pieces[0]
                R.lo, R.hi = _box(R.poly)
                continue
            U = PolytopeUnion(pieces)
            if self.opt.merge_convex and _is_convex(U):  # step 3a
                R.poly = U.hull().remove_redundancy()
                R.lo, R.hi = _box(R.poly)
                continue
            # step 3b: the pieces become regions of their own
            R.alive = False
            kids = []
            for key, S in R.pieces:
                lo, hi = _box(S)
                self.regions.append(_Region(S, R.maps, R.label, lo, hi, [(key, S)]))
                kids.append(len(self.regions) - 1)
            replaced[s] = kids
        return modified

    def _volume(self) -> float:
        return float(sum(_safe_volume(R.poly) for R in self.regions if R.alive))

    def _result(self, converged, it, msg, history, n0, t0) -> InvariantSubsetResult:
        final = [R for R in self.regions if R.alive]
        regions = [ClosedLoopPiece(R.poly, R.maps, R.label) for R in final]
        verified = None
        viol = None
        if converged and self.opt.verify and regions:
            verified, viol = _verify(regions)
            if not verified:
                msg += "; verification FAILED: some image leaves the partition"
        elif converged and not regions:
            msg += "; the invariant subset is empty"
        res = InvariantSubsetResult(
            converged=converged, iterations=it, message=msg, regions=regions, verified=verified,
            removed=self.removed, volume_history=history, initial_regions=n0,
            n_transitions=self.n_transitions, elapsed_s=time.perf_counter() - t0, max_violation=viol,
        )
        res._dim = self.n
        return res


def _verify(regions: Sequence[ClosedLoopPiece]) -> tuple[bool, float]:
    """Independent check that every region maps into the union: P_s ⊆ ∪_v f^-1(P_v).

    Done in the domain (full-dimensional region differences, so singular maps whose image
    is flat need no special care), from scratch for every region and map. Returns (ok,
    largest Chebyshev radius of an uncovered piece).
    """
    polys = [pc.region for pc in regions]
    boxes = [_box(P) for P in polys]
    worst = 0.0
    ok = True
    for pc in regions:
        for M in pc.maps:
            lo, hi = _image_box(pc.region, M)
            pre = []
            for P, (l, h) in zip(polys, boxes):
                if np.all(lo <= h + 1e-9) and np.all(hi >= l - 1e-9):
                    pre.append(pc.region & _preimage(P, M))
            rest = regiondiff(pc.region, pre)
            if not rest.is_empty():
                ok = False
                for piece in rest:
                    worst = max(worst, float(piece.chebyshev_ball()[1]))
    return ok, worst


def invariant_subset(
    pieces: Sequence[ClosedLoopPiece],
    options: InvariantOptions | None = None,
    *,
    progress: Progress | None = None,
) -> InvariantSubsetResult:
    """Algorithm 6: a positively invariant subset O(X_F) of the closed-loop PWA system.

    ``pieces`` is the closed loop on a partition of X_F (from :func:`closed_loop_dynamics`
    or a PWA controller). Returns the final partition, the number of iterations and whether
    the iteration converged and the result was verified invariant.
    """
    if not pieces:
        raise ModelError("invariant_subset needs at least one closed-loop piece")
    alg = _Alg6(list(pieces), options or InvariantOptions(), progress or _quiet)
    t0 = time.perf_counter()
    try:
        return alg.run()
    except (QhullError, SolverError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        res = InvariantSubsetResult(
            converged=False, iterations=-1, verified=None, regions=[], removed=alg.removed,
            message=f"not converged: numerical failure in a polytope operation ({first})",
            initial_regions=alg.n0, elapsed_s=time.perf_counter() - t0,
        )
        res._dim = alg.n
        return res


def simulate_closed_loop(
    pieces: Sequence[ClosedLoopPiece], x0: np.ndarray, n_steps: int, *, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """Iterate the closed-loop PWA map from each row of ``x0`` (vectorised over rows).

    Returns (X, steps): X[k] is the state after k steps (NaN once a trajectory left the
    partition) and steps[j] the first k at which trajectory j is outside the partition
    (n_steps + 1: x(0..n_steps) all inside). Each piece must have a single map.
    """
    X0 = np.atleast_2d(np.asarray(x0, dtype=float))
    polys = [pc.region for pc in pieces]
    for pc in pieces:
        if len(pc.maps) != 1:
            raise ModelError("simulate_closed_loop needs single-map pieces")
    traj = np.full((n_steps + 1, *X0.shape), np.nan)
    steps = np.full(len(X0), n_steps + 1, dtype=int)
    alive = np.ones(len(X0), dtype=bool)
    x = X0.copy()
    for k in range(n_steps + 1):
        idx = _locate(polys, x, tol)
        out = alive & (idx < 0)
        steps[out] = k
        alive &= ~out
        traj[k] = np.where(alive[:, None], x, np.nan)
        if k == n_steps or not alive.any():
            break
        nxt = np.full_like(x, np.nan)
        for r in np.unique(idx[alive]):
            sel = alive & (idx == r)
            nxt[sel] = pieces[r].maps[0](x[sel])
        x = nxt
    return traj, steps
