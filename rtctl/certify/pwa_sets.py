"""Sets of piecewise-affine systems (thesis definition 5.4.1, corollary 5.4.1, eq. 5.11–5.12).

Sets are :class:`~rtctl.geometry.union.PolytopeUnion` objects, computed mode by mode and
piece by piece:

* pre set Q^PWA(T) = ∪_i ∪_j proj_x {(x, u) ∈ χ_i, mode constraints, u ∈ U :
  A_i x + B_i u + f_i ∈ T_j} (5.11);
* reach set of mode i, R_i(S) = {A_i x + B_i u + f_i : (x, u) ∈ χ_i ∩ (S × U), mode
  constraints} (the left side of (5.13); the thesis prints A_i((χ_i ∩ X_F) ⊕ B_i U ⊕ f_i),
  which applies A_i to the input and offset terms too — we use the map itself);
* controllable sets K_i^PWA(X, T) by algorithm 1 with Q^PWA, tunnel sets L_i^PWA(X) and
  X_F^PWA(X, Nu, N2) = K_Nu^PWA(X, L_{N2-Nu}^PWA(X)) (5.12), by the recursions of
  :mod:`rtctl.certify.feasibility` shared with LTI systems.

The tunnel set follows the convention of :mod:`rtctl.certify.sets`: in the ``exact`` reading
the state stores the last applied input u(t-1) = S x (``u_memory``) and L_i holds it, so
X_F^PWA(X, Nu, N2) is exactly the feasible set of problem (5.10) with Nu free moves, the last
held to N2, and x(t..t+N2) ∈ X; X_F^PWA(X, 0, N) = L_N^PWA(X) (remark 5.4.2). The ``thesis``
reading holds a free input (lemma 3.2.1 on the PWA system [x; u]).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rtctl.certify.feasibility import FeasibilityRecursion, HoldDynamics, HoldPiece, Reading
from rtctl.certify.pwa_system import PWASystem, as_union, full_dimensional, lift_input, lift_state
from rtctl.certify.recursive import _bbox_touch, _vbox, merge_disjoint
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import PolytopeUnion, regiondiff

__all__ = [
    "MAX_ITER",
    "PWAFeasibilitySets",
    "UnionSequence",
    "controllable_sets",
    "disjoint_pieces",
    "pre_set",
    "reach_set",
    "reach_sets_by_mode",
    "simplify",
    "volume_disjoint",
]

Progress = Callable[[str], None]

#: Cap on set recursions (tunnel/controllable sets).
MAX_ITER: int = 100


def _quiet(_msg: str) -> None:
    return None


def disjoint_pieces(S: PolytopeUnion) -> list[Polytope]:
    """Full-dimensional members made pairwise interior-disjoint (P_k minus P_1..P_{k-1})."""
    polys = [P.remove_redundancy() for P in S if full_dimensional(P)]
    polys.sort(key=lambda P: -P.volume())
    out: list[Polytope] = []
    boxes: list = []
    for P in polys:
        bp = _vbox(P)
        near = [Q for Q, bq in zip(out, boxes) if _bbox_touch(bp, bq)]
        if not near:
            out.append(P)
            boxes.append(bp)
            continue
        if any(P.subset_of(Q) for Q in near):
            continue
        for piece in regiondiff(P, near):
            if full_dimensional(piece):
                piece = piece.remove_redundancy()
                out.append(piece)
                boxes.append(_vbox(piece))
    return out


def simplify(S: PolytopeUnion, *, merge: bool = True, disjoint: bool = False) -> PolytopeUnion:
    """The same set as interior-disjoint members, merged where a pairwise union is convex.

    ``disjoint=True`` promises that the members already are interior-disjoint (skips the
    region differences).
    """
    if disjoint:
        polys = [P.remove_redundancy() for P in S if full_dimensional(P)]
    else:
        polys = disjoint_pieces(S)
    if merge:
        polys = merge_disjoint(polys)
    return PolytopeUnion(polys, dim=S.dim)


def volume_disjoint(S: PolytopeUnion) -> float:
    return float(sum(P.volume() for P in S))


# ---------------------------------------------------------------------------------------
# one-step operators
# ---------------------------------------------------------------------------------------


def pre_set(
    sys: PWASystem,
    target: Polytope | PolytopeUnion,
    *,
    within: Polytope | None = None,
    merge: bool = True,
) -> PolytopeUnion:
    """Q^PWA(T) (definition 5.4.1), intersected with ``within`` (e.g. X) if given."""
    n, m = sys.n, sys.m
    T = as_union(target, n)
    out: list[Polytope] = []
    W = None if within is None else lift_state(within, m)
    for i, md in enumerate(sys.modes):
        D = sys.domain(i) if W is None else sys.domain(i) & W
        if not full_dimensional(D):
            continue
        AB = np.hstack([md.A, md.B])
        for Tj in T:
            L = D & Tj.preimage(AB, md.f)
            if not full_dimensional(L):
                continue
            out.append(L.project(range(n)))
    return simplify(PolytopeUnion(out, dim=n), merge=merge)


def reach_sets_by_mode(sys: PWASystem, S: Polytope | PolytopeUnion) -> list[PolytopeUnion]:
    """R_i(S) = {A_i x + B_i u + f_i | (x, u) ∈ D_i, x ∈ S} for each mode i (LHS of 5.13)."""
    n, m = sys.n, sys.m
    Su = as_union(S, n)
    out = []
    for i, md in enumerate(sys.modes):
        AB = np.hstack([md.A, md.B])
        pieces = []
        for Sj in Su:
            L = sys.domain(i) & lift_state(Sj, m)
            if L.is_empty():
                continue
            pieces.append(L.affine_map(AB, md.f))
        out.append(PolytopeUnion(pieces, dim=n))
    return out


def reach_set(sys: PWASystem, S: Polytope | PolytopeUnion) -> PolytopeUnion:
    """R^PWA(S) = ∪_i R_i(S)."""
    pieces = [P for R in reach_sets_by_mode(sys, S) for P in R]
    return PolytopeUnion(pieces, dim=sys.n)


# ---------------------------------------------------------------------------------------
# set sequences
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UnionSequence:
    """S_0, S_1, ... of a PWA set recursion (unions), stopped at convergence or the cap."""

    name: str
    sets: tuple[PolytopeUnion, ...]
    converged: bool
    index: int | None
    max_iter: int

    @property
    def message(self) -> str:
        if self.converged:
            return f"{self.name} finitely determined: index {self.index}"
        return f"{self.name} not finitely determined within {self.max_iter} iterations"

    def at(self, i: int) -> PolytopeUnion:
        if i < len(self.sets):
            return self.sets[i]
        if self.converged:
            return self.sets[self.index]
        raise IndexError(f"{self.name}: only S_0..S_{len(self.sets) - 1} were computed")



class PWAFeasibilitySets(FeasibilityRecursion[PolytopeUnion]):
    """Cached tunnel sets L_i^PWA and feasibility sets X_F^PWA(X, Nu, N2) of a PWA system.

    The recursions are :class:`~rtctl.certify.feasibility.FeasibilityRecursion`'s (shared
    with LTI systems), with one held-input piece per mode. ``reading``: ``"exact"`` holds the
    stored input u(t-1) (needs ``u_memory``), ``"thesis"`` a free input held constant. The
    thesis reading's tunnel sets come by default (``thesis_route="one_move"``) from the exact
    reading's, L_i = K_1^PWA(X, L_{i-1}) (sharing the cache ``exact`` when given): lemma 3.2.1
    on the PWA system [x; u] (``"lifted"``) gives the same sets (a test checks it) but its
    projections of many lifted pieces are slow.
    """

    kind = "PWA sets"

    def __init__(self, sys: PWASystem, *, progress: Progress | None = None, max_iter: int = MAX_ITER,
                 reading: Reading | str = Reading.EXACT, thesis_route: str = "one_move",
                 exact: PWAFeasibilitySets | None = None):
        super().__init__(reading=reading, progress=progress, max_iter=max_iter, thesis_route=thesis_route,
                         exact=exact)
        if exact is not None and exact.sys is not sys:
            raise ModelError("the exact-reading cache belongs to another system")
        self.sys = sys
        use_memory = self.reading is Reading.EXACT or thesis_route == "one_move"
        self.S = sys._memory() if use_memory else sys.u_memory

    def _exact_companion(self) -> PWAFeasibilitySets:
        return PWAFeasibilitySets(self.sys, progress=self._progress, max_iter=self.max_iter)

    def _state_set(self) -> PolytopeUnion:
        return self._collect([self.sys.X], self.sys.n, disjoint=True)

    def _hold_dynamics(self, reading: Reading) -> HoldDynamics:
        sys = self.sys
        n, m = sys.n, sys.m
        if reading is Reading.EXACT:
            S = self.S
            E = np.vstack([np.eye(n), S])  # x -> (x, S x)
            base = (sys.X & sys.U.preimage(S)).remove_redundancy()
            pieces = []
            for i, md in enumerate(sys.modes):
                Hx = sys.domain(i).preimage(E) & base
                if full_dimensional(Hx):
                    pieces.append(HoldPiece(Hx.remove_redundancy(), md.A + md.B @ S, md.f))
            return HoldDynamics(base, tuple(pieces), None, None)
        # lemma 3.2.1: z = [x; u], z+ = [A_i x + B_i u + f_i; u] on D_i ∩ (X × U)
        base = (lift_state(sys.X, m) & lift_input(sys.U, n)).remove_redundancy()
        pieces = []
        for i, md in enumerate(sys.modes):
            D = sys.domain(i) & base
            if full_dimensional(D):
                M = np.block([[md.A, md.B], [np.zeros((m, n)), np.eye(m)]])
                pieces.append(HoldPiece(D.remove_redundancy(), M, np.r_[md.f, np.zeros(m)]))
        return HoldDynamics(base, tuple(pieces), None, tuple(range(n)))

    def _collect(self, pieces: list[Polytope], dim: int, *, disjoint: bool) -> PolytopeUnion:
        return simplify(PolytopeUnion(pieces, dim=dim), disjoint=disjoint)

    def _members(self, s: PolytopeUnion) -> tuple[Polytope, ...]:
        return s.polytopes

    def _same(self, new: PolytopeUnion, old: PolytopeUnion, *, nested: bool) -> bool:
        if not nested:
            return new.equals(old)
        # nested (new ⊆ old): equal iff equal volume, confirmed by covers
        return volume_disjoint(new) >= volume_disjoint(old) * (1.0 - 1e-9) and new.covers(old)

    def _pre(self, target: PolytopeUnion) -> PolytopeUnion:
        return pre_set(self.sys, target, within=self.sys.X)

    def _keep(self, P: Polytope) -> bool:
        return full_dimensional(P)

    def _describe(self, s: PolytopeUnion) -> str:
        return f"{len(s)} polytopes, volume {volume_disjoint(s):.6g}"

    def _sequence(self, name, sets, converged, index, cap) -> UnionSequence:
        return UnionSequence("PWA " + name, sets, converged, index, cap)



def controllable_sets(
    sys: PWASystem,
    target: Polytope | PolytopeUnion,
    max_iter: int = MAX_ITER,
    *,
    stop: int | None = None,
    progress: Progress | None = None,
) -> UnionSequence:
    """K_i^PWA(X, T), i = 0, 1, ... (algorithm 1 with Q^PWA): K_0 = T, K_{i+1} = Q^PWA(K_i) ∩ X."""
    progress = progress or _quiet
    sets = [simplify(as_union(target, sys.n))]
    limit = max_iter if stop is None else min(max_iter, stop)
    for i in range(limit):
        nxt = pre_set(sys, sets[-1], within=sys.X)
        if nxt.equals(sets[-1]):
            return UnionSequence("PWA controllable sets K_i(X, T)", tuple(sets), True, i, max_iter)
        sets.append(nxt)
        progress(f"PWA controllable set K_{i + 1}: {len(nxt)} polytopes")
    return UnionSequence("PWA controllable sets K_i(X, T)", tuple(sets), False, None, max_iter)
