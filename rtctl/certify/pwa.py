"""Piecewise-affine systems: feasibility sets, persistent test and explicit PWA MPC.

Thesis section 5.4. A PWA system (5.9)

    x(t+1) = A_i x(t) + B_i u(t) + f_i,   y(t) = C_i x(t) + g_i,
    M_xi x(t) + M_ui u(t) <= M_i,          if [x(t); u(t)] ∈ χ_i,   i ∈ I

is a :class:`PWASystem` of :class:`PWAMode` objects, with the global constraints x ∈ X,
u ∈ U. Mode regions χ_i live in the state-input space R^(n+m); a state-input pair belongs to
the first mode (in order) whose region contains it, so closed regions that share a boundary
are fine.

Sets (definition 5.4.1, corollary 5.4.1) are :class:`~rtctl.geometry.union.PolytopeUnion`
objects, computed mode by mode and piece by piece:

* pre set Q^PWA(T) = ∪_i ∪_j proj_x {(x, u) ∈ χ_i, mode constraints, u ∈ U :
  A_i x + B_i u + f_i ∈ T_j} (5.11);
* reach set of mode i, R_i(S) = {A_i x + B_i u + f_i : (x, u) ∈ χ_i ∩ (S × U), mode
  constraints} (the left side of (5.13); the thesis prints A_i((χ_i ∩ X_F) ⊕ B_i U ⊕ f_i),
  which applies A_i to the input and offset terms too — we use the map itself);
* controllable sets K_i^PWA(X, T) by algorithm 1 with Q^PWA, tunnel sets L_i^PWA(X) and
  X_F^PWA(X, Nu, N2) = K_Nu^PWA(X, L_{N2-Nu}^PWA(X)) (5.12).

The tunnel set follows the convention of :mod:`rtctl.certify.sets`: the state stores the last
applied input u(t-1) = S x (``u_memory``) and L_i holds it, so X_F^PWA(X, Nu, N2) is exactly
the feasible set of problem (5.10) with Nu free moves, the last held to N2, and x(t..t+N2) ∈ X;
X_F^PWA(X, 0, N) = L_N^PWA(X) (remark 5.4.2).

Persistent feasibility (corollary 5.4.2, eq. 5.13): for every mode i,
R_i(X_F^PWA(X, Nu, N2)) ∩ X_F^PWA(X, Nu-1, N2-1) ⊆ X_F^PWA(X, Nu, N2).

Explicit PWA MPC (algorithm 7). What is implemented is *mode-sequence enumeration*, not the
dynamic programming recursion of [86] (Borrelli, Baotić, Bemporad, Morari 2005):

1. enumerate, depth first, the mode sequences σ = (σ_0 .. σ_{N2-1}) for which the set of
   (x, U) with every predicted state-input pair [x(t+k); u(t+k)] ∈ χ_{σ_k}, the mode
   constraints, x(t+k) ∈ X (k = 0..N2) and u ∈ U is full-dimensional (prefixes that are
   already infeasible are pruned with one LP each);
2. for each sequence solve one mp-QP (theorem 2.4.3, :func:`rtctl.control.mpqp.solve_mpqp`)
   in θ = x(t) for the cost of (5.10) along that sequence, with the region constraints;
3. merge: where critical regions of different sequences overlap, the optimum is the one of
   least cost. The cost difference of two candidates is a quadratic function of x, so the
   exact partition has quadric boundaries in general. Overlaps are resolved exactly where the
   difference is affine (one hyperplane split) or of one sign on the overlap (exact min/max of
   the quadratic over the polytope by face enumeration); elsewhere the overlap is split along
   tangent planes of the quadric {ΔJ = 0} up to ``resolve_depth`` times. Pieces still
   undecided after that keep all their candidates: the table evaluates their costs online and
   applies the cheapest, which is exact (this is how [86] stores multiple laws per region).

The DP of [86] goes backwards over the *control* horizon and its cost-to-go needs a free move
at every stage; with Nu < N2 (held input) the tail is not an independent optimal control
problem, and for Nu = 1 the DP has a single stage whose cost-to-go is exactly the
enumeration over the held-input tail done here. Both give the same optimal law; the
enumeration is simply explicit about the sequences.

The invariant subset O^PWA(X_F^PWA) of corollary 5.4.3 is algorithm 6
(:func:`rtctl.certify.recursive.invariant_subset`) on the closed loop of the explicit law;
pieces with several candidate laws must stay in the set under all of them (sound, possibly
conservative).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from rtctl.geometry.polytope import Polytope
from rtctl.certify.recursive import (
    AffineMap,
    ClosedLoopPiece,
    InvariantOptions,
    InvariantSubsetResult,
    _bbox_touch,
    _vbox,
    invariant_subset,
    merge_disjoint,
)
from rtctl.geometry.union import PolytopeUnion, regiondiff
from rtctl.errors import ModelError, SolverError

__all__ = [
    "ExplicitPWAController",
    "PWACandidate",
    "PWACell",
    "PWACertificate",
    "PWAFeasibilitySets",
    "PWAMPCConfig",
    "PWAMode",
    "PWASystem",
    "UnionSequence",
    "enumerate_mode_sequences",
    "explicit_pwa_mpc",
    "pre_set",
    "pwa_invariant_subset",
    "persistent_feasibility",
    "reach_set",
    "reach_sets_by_mode",
    "sequence_qp",
]

Progress = Callable[[str], None]

#: Cap on set recursions (tunnel/controllable sets).
MAX_ITER: int = 100


def _quiet(_msg: str) -> None:
    return None


# ---------------------------------------------------------------------------------------
# the system
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PWAMode:
    """One mode of (5.9): dynamics, output map, region χ_i ⊂ R^(n+m) and mode constraints.

    ``constraints`` (the rows M_xi x + M_ui u <= M_i of (5.9c)) is a polytope in R^(n+m) or
    None (no mode-specific constraints).
    """

    A: np.ndarray
    B: np.ndarray
    f: np.ndarray
    C: np.ndarray
    g: np.ndarray
    region: Polytope
    constraints: Polytope | None = None
    name: str = ""

    def __post_init__(self):
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        if A.shape[0] != A.shape[1]:
            raise ModelError(f"mode {self.name!r}: A must be square, got {A.shape}")
        n = A.shape[0]
        B = np.asarray(self.B, dtype=float).reshape(n, -1)
        m = B.shape[1]
        f = np.asarray(self.f, dtype=float).ravel()
        C = np.atleast_2d(np.asarray(self.C, dtype=float))
        g = np.asarray(self.g, dtype=float).ravel()
        if f.shape != (n,):
            raise ModelError(f"mode {self.name!r}: f must have {n} entries, got {f.shape}")
        if C.shape[1] != n or g.shape != (C.shape[0],):
            raise ModelError(f"mode {self.name!r}: C must be (p, {n}) and g (p,), got {C.shape}, {g.shape}")
        for k, v in (("A", A), ("B", B), ("f", f), ("C", C), ("g", g)):
            if not np.all(np.isfinite(v)):
                raise ModelError(f"mode {self.name!r}: {k} must be finite")
        if not isinstance(self.region, Polytope) or self.region.dim != n + m:
            raise ModelError(f"mode {self.name!r}: region χ must be a Polytope in R^{n + m} (state-input space)")
        if self.constraints is not None and (
            not isinstance(self.constraints, Polytope) or self.constraints.dim != n + m
        ):
            raise ModelError(f"mode {self.name!r}: constraints must be a Polytope in R^{n + m}")
        for k, v in (("A", A), ("B", B), ("f", f), ("C", C), ("g", g)):
            object.__setattr__(self, k, v)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    def __call__(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x @ self.A.T + u @ self.B.T + self.f


@dataclass(frozen=True)
class PWASystem:
    """A PWA system (5.9) with global constraints x ∈ X, u ∈ U.

    ``u_memory`` (m, n) selects u(t-1) from the state, as the non-minimal input-output state
    [y(t), y(t-1), .., u(t-1), ..] does; tunnel and feasibility sets need it.
    """

    modes: tuple[PWAMode, ...]
    X: Polytope
    U: Polytope
    u_memory: np.ndarray | None = None
    state_names: tuple[str, ...] = ()
    kind: str = ""
    _domains: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self):
        modes = tuple(self.modes)
        if not modes:
            raise ModelError("a PWA system needs at least one mode")
        n, m = modes[0].n, modes[0].m
        for md in modes:
            if (md.n, md.m) != (n, m):
                raise ModelError(f"mode {md.name!r} has (n, m) = ({md.n}, {md.m}), expected ({n}, {m})")
        if not isinstance(self.X, Polytope) or self.X.dim != n:
            raise ModelError(f"X must be a Polytope in R^{n}")
        if not isinstance(self.U, Polytope) or self.U.dim != m:
            raise ModelError(f"U must be a Polytope in R^{m}")
        object.__setattr__(self, "modes", modes)
        if self.u_memory is not None:
            S = np.asarray(self.u_memory, dtype=float).reshape(m, n)
            for md in modes:
                resid = max(np.abs(S @ md.A).max(), np.abs(S @ md.B - np.eye(m)).max(), np.abs(S @ md.f).max())
                if resid > 1e-12:
                    raise ModelError(
                        f"u_memory must select u(t-1) from the state in every mode (S A_i = 0, S B_i = I, "
                        f"S f_i = 0); mode {md.name!r} has residual {resid:.3g}"
                    )
            object.__setattr__(self, "u_memory", S)
        names = tuple(self.state_names)
        if names and len(names) != n:
            raise ModelError(f"state_names has {len(names)} entries, the state has {n}")
        object.__setattr__(self, "state_names", names)
        for i in range(len(modes)):
            for j in range(i):
                I = modes[i].region & modes[j].region
                if _full(I):
                    raise ModelError(
                        f"mode regions {modes[j].name or j!r} and {modes[i].name or i!r} overlap in a full-dimensional "
                        "set: the regions χ_i of a PWA system must partition the state-input space"
                    )
        UxU = _lift_input(self.U, n)
        doms = []
        for md in modes:
            D = md.region & UxU
            if md.constraints is not None:
                D = D & md.constraints
            doms.append(D)
        object.__setattr__(self, "_domains", tuple(doms))

    @property
    def n(self) -> int:
        return self.modes[0].n

    @property
    def m(self) -> int:
        return self.modes[0].m

    def domain(self, i: int) -> Polytope:
        """D_i = χ_i ∩ mode constraints ∩ (R^n × U) in the state-input space."""
        return self._domains[i]

    def mode_of(self, x: np.ndarray, u: np.ndarray, tol: float = 1e-9) -> np.ndarray | int:
        """Index of the first mode whose region χ_i contains (x, u); -1 where none does."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        Uu = np.atleast_2d(np.asarray(u, dtype=float)).reshape(len(X), -1)
        Z = np.hstack([X, Uu])
        idx = np.full(len(Z), -1, dtype=int)
        for i, md in enumerate(self.modes):
            todo = idx < 0
            if not todo.any():
                break
            hit = md.region.contains(Z[todo], tol)
            idx[np.flatnonzero(todo)[hit]] = i
        return int(idx[0]) if np.ndim(x) == 1 else idx

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x(t+1) = f_PWA(x, u) (rows of x, u are independent samples)."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        Uu = np.atleast_2d(np.asarray(u, dtype=float)).reshape(len(X), -1)
        idx = np.atleast_1d(self.mode_of(X, Uu))
        if np.any(idx < 0):
            j = int(np.flatnonzero(idx < 0)[0])
            raise ModelError(f"state-input pair {np.r_[X[j], Uu[j]].tolist()} lies in no mode region")
        out = np.empty_like(X)
        for i in np.unique(idx):
            sel = idx == i
            out[sel] = self.modes[i](X[sel], Uu[sel])
        return out[0] if np.ndim(x) == 1 else out

    def output(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """y = C_i x + g_i with the mode of (x, u)."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        Uu = np.atleast_2d(np.asarray(u, dtype=float)).reshape(len(X), -1)
        idx = np.atleast_1d(self.mode_of(X, Uu))
        if np.any(idx < 0):
            raise ModelError("state-input pair lies in no mode region")
        Y = np.stack([X[j] @ self.modes[i].C.T + self.modes[i].g for j, i in enumerate(idx)])
        return Y[0] if np.ndim(x) == 1 else Y

    def _memory(self) -> np.ndarray:
        if self.u_memory is None:
            raise ModelError(
                "tunnel and feasibility sets hold the last applied input, so the state must store u(t-1): "
                "give u_memory"
            )
        return self.u_memory


def _lift_input(U: Polytope, n: int) -> Polytope:
    """R^n × U."""
    m = U.dim
    return Polytope(np.hstack([np.zeros((len(U.b), n)), U.A]), U.b,
                    np.hstack([np.zeros((len(U.be), n)), U.Ae]).reshape(-1, n + m), U.be)


def _lift_state(P: Polytope, m: int) -> Polytope:
    """P × R^m."""
    n = P.dim
    return Polytope(np.hstack([P.A, np.zeros((len(P.b), m))]), P.b,
                    np.hstack([P.Ae, np.zeros((len(P.be), m))]).reshape(-1, n + m), P.be)


def _as_union(S: Polytope | PolytopeUnion, n: int) -> PolytopeUnion:
    if isinstance(S, PolytopeUnion):
        if S.dim != n:
            raise ModelError(f"set must live in R^{n}, got R^{S.dim}")
        return S
    if isinstance(S, Polytope):
        if S.dim != n:
            raise ModelError(f"set must live in R^{n}, got R^{S.dim}")
        return PolytopeUnion([S], dim=n)
    raise ModelError(f"expected a Polytope or PolytopeUnion, got {type(S).__name__}")


def _full(P: Polytope, r_min: float = 1e-9) -> bool:
    if P.is_empty() or not P.is_full_dimensional():
        return False
    return P.chebyshev_ball()[1] > r_min


def disjoint_pieces(S: PolytopeUnion) -> list[Polytope]:
    """Full-dimensional members made pairwise interior-disjoint (P_k minus P_1..P_{k-1})."""
    polys = [P.remove_redundancy() for P in S if _full(P)]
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
            if _full(piece):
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
        polys = [P.remove_redundancy() for P in S if _full(P)]
    else:
        polys = disjoint_pieces(S)
    if merge:
        polys = merge_disjoint(polys)
    return PolytopeUnion(polys, dim=S.dim)


def _volume_disjoint(S: PolytopeUnion) -> float:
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
    T = _as_union(target, n)
    out: list[Polytope] = []
    W = None if within is None else _lift_state(within, m)
    for i, md in enumerate(sys.modes):
        D = sys.domain(i) if W is None else sys.domain(i) & W
        if not _full(D):
            continue
        AB = np.hstack([md.A, md.B])
        for Tj in T:
            L = D & Tj.preimage(AB, md.f)
            if not _full(L):
                continue
            out.append(L.project(range(n)))
    return simplify(PolytopeUnion(out, dim=n), merge=merge)


def reach_sets_by_mode(sys: PWASystem, S: Polytope | PolytopeUnion) -> list[PolytopeUnion]:
    """R_i(S) = {A_i x + B_i u + f_i | (x, u) ∈ D_i, x ∈ S} for each mode i (LHS of 5.13)."""
    n, m = sys.n, sys.m
    Su = _as_union(S, n)
    out = []
    for i, md in enumerate(sys.modes):
        AB = np.hstack([md.A, md.B])
        pieces = []
        for Sj in Su:
            L = sys.domain(i) & _lift_state(Sj, m)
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


class PWAFeasibilitySets:
    """Cached tunnel sets L_i^PWA and feasibility sets X_F^PWA(X, Nu, N2) of a PWA system."""

    def __init__(self, sys: PWASystem, *, progress: Progress | None = None, max_iter: int = MAX_ITER):
        self.S = sys._memory()
        self.sys = sys
        self.max_iter = int(max_iter)
        self._progress = progress or _quiet
        self._tunnels: list[PolytopeUnion] = []
        self._tunnel_index: int | None = None
        self._xf: dict[tuple[int, int], PolytopeUnion] = {}
        n, m = sys.n, sys.m
        E = np.vstack([np.eye(n), self.S])  # x -> (x, S x)
        base = sys.X & sys.U.preimage(self.S)
        self._base = base.remove_redundancy()
        self._hold = []  # per mode: (region in x, A_i + B_i S, f_i)
        for i, md in enumerate(sys.modes):
            Hx = (sys.domain(i).preimage(E) & self._base)
            if _full(Hx):
                self._hold.append((Hx.remove_redundancy(), md.A + md.B @ self.S, md.f))

    def tunnel(self, i: int) -> PolytopeUnion:
        """L_i^PWA(X): holding u(t-1), x(t+1..t+i) ∈ X (x(t) ∈ X and u(t-1) ∈ U)."""
        if int(i) != i or i < 0:
            raise ModelError(f"tunnel index must be a non-negative integer, got {i}")
        n = self.sys.n
        if not self._tunnels:
            self._tunnels.append(PolytopeUnion([self._base], dim=n))
        if self._tunnel_index is not None and i > self._tunnel_index:
            return self._tunnels[self._tunnel_index]
        while len(self._tunnels) <= i:
            k = len(self._tunnels) - 1
            prev = self._tunnels[-1]
            pieces = []
            for Hx, Ah, f in self._hold:
                for Lj in prev:
                    P = Hx & Lj.preimage(Ah, f)
                    if _full(P):
                        pieces.append(P)
            # pieces of one mode are preimages of disjoint pieces under one map, and mode
            # regions do not overlap: the members stay interior-disjoint
            nxt = simplify(PolytopeUnion(pieces, dim=n), disjoint=True)
            # the sequence is nested (L_{k+1} ⊆ L_k): equal iff equal volume, confirmed by covers
            v_new, v_old = _volume_disjoint(nxt), _volume_disjoint(prev)
            if v_new >= v_old * (1.0 - 1e-9) and nxt.covers(prev):
                self._tunnel_index = k
                self._progress(f"PWA tunnel sets: L_{k + 1} = L_{k}, i_L* = {k}")
                return self._tunnels[k]
            self._tunnels.append(nxt)
            self._progress(f"PWA tunnel set L_{k + 1}: {len(nxt)} polytopes, volume {_volume_disjoint(nxt):.6g}")
        return self._tunnels[i]

    def tunnel_sequence(self, max_iter: int | None = None) -> UnionSequence:
        cap = self.max_iter if max_iter is None else int(max_iter)
        if self._tunnel_index is None:
            self.tunnel(cap + 1)
        if self._tunnel_index is not None and self._tunnel_index <= cap:
            return UnionSequence("PWA tunnel sets L_i(X)", tuple(self._tunnels[: self._tunnel_index + 1]), True,
                                 self._tunnel_index, cap)
        return UnionSequence("PWA tunnel sets L_i(X)", tuple(self._tunnels[: cap + 1]), False, None, cap)

    def feasibility(self, Nu: int, N2: int) -> PolytopeUnion:
        """X_F^PWA(X, Nu, N2) = K_Nu^PWA(X, L_{N2-Nu}^PWA(X)) (5.12); X_F(X, 0, N) = L_N."""
        for k, v in (("Nu", Nu), ("N2", N2)):
            if int(v) != v or v < 0:
                raise ModelError(f"{k} must be a non-negative integer, got {v}")
        if Nu > N2:
            raise ModelError(f"control horizon Nu = {Nu} exceeds prediction horizon N2 = {N2}")
        gap = N2 - Nu
        if self._tunnel_index is not None:
            gap = min(gap, self._tunnel_index)
        key = (Nu, gap)
        if key in self._xf:
            return self._xf[key]
        if Nu == 0:
            P = self.tunnel(gap)
        else:
            prev = self.feasibility(Nu - 1, Nu - 1 + gap)
            P = pre_set(self.sys, prev, within=self.sys.X)
            self._progress(f"PWA feasibility set X_F(X, {Nu}, {Nu + gap}): {len(P)} polytopes, "
                           f"volume {_volume_disjoint(P):.6g}")
        self._xf[key] = P
        return P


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
    sets = [simplify(_as_union(target, sys.n))]
    limit = max_iter if stop is None else min(max_iter, stop)
    for i in range(limit):
        nxt = pre_set(sys, sets[-1], within=sys.X)
        if nxt.equals(sets[-1]):
            return UnionSequence("PWA controllable sets K_i(X, T)", tuple(sets), True, i, max_iter)
        sets.append(nxt)
        progress(f"PWA controllable set K_{i + 1}: {len(nxt)} polytopes")
    return UnionSequence("PWA controllable sets K_i(X, T)", tuple(sets), False, None, max_iter)


# ---------------------------------------------------------------------------------------
# persistent feasibility (corollary 5.4.2)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PWACounterexample:
    """x_next ∈ R_mode(X_F) ∩ X_F(Nu-1, N2-1) but ∉ X_F(Nu, N2), reached from (x, u)."""

    x_next: np.ndarray
    mode: int
    x: np.ndarray | None
    u: np.ndarray | None

    def as_dict(self) -> dict:
        lst = lambda v: None if v is None else [float(a) for a in np.ravel(v)]  # noqa: E731
        return {"x_next": lst(self.x_next), "mode": self.mode, "x": lst(self.x), "u": lst(self.u)}


@dataclass(frozen=True)
class PWACertificate:
    """Outcome of the PWA persistent-feasibility test (5.13)."""

    Nu: int
    N2: int
    certified: bool
    reason: str
    feasibility_set: PolytopeUnion | None
    next_set: PolytopeUnion | None
    lhs_by_mode: tuple[PolytopeUnion, ...] = ()
    mode_ok: tuple[bool, ...] = ()
    volumes: dict = field(default_factory=dict)
    counterexample: PWACounterexample | None = None
    elapsed_s: float = 0.0
    outside: PolytopeUnion | None = None  # the left side minus X_F (empty when certified)

    def summary(self) -> dict:
        return {
            "kind": "pwa-persistent",
            "test": "corollary 5.4.2 (5.13)" + (" with remark 5.4.2" if self.Nu == 1 else ""),
            "horizons": {"Nu": self.Nu, "N2": self.N2},
            "certified": self.certified,
            "reason": self.reason,
            "mode_ok": list(self.mode_ok),
            "volumes": {k: float(v) for k, v in self.volumes.items()},
            "counterexample": None if self.counterexample is None else self.counterexample.as_dict(),
            "elapsed_s": round(self.elapsed_s, 3),
        }


def _predecessor(sys: PWASystem, i: int, XF: PolytopeUnion, x_next: np.ndarray):
    """(x, u) with (x, u) ∈ D_i, x ∈ some piece of XF and f_i(x, u) = x_next (LP), or (None, None)."""
    n, m = sys.n, sys.m
    md = sys.modes[i]
    for P in XF:
        L = sys.domain(i) & _lift_state(P, m)
        res = linprog(np.zeros(n + m), A_ub=L.A if len(L.b) else None, b_ub=L.b if len(L.b) else None,
                      A_eq=np.vstack([np.hstack([md.A, md.B]), L.Ae]), b_eq=np.r_[x_next - md.f, L.be],
                      bounds=(None, None), method="highs")
        if res.status == 0:
            return res.x[:n], res.x[n:]
    return None, None


def persistent_feasibility(
    sys: PWASystem, Nu: int, N2: int, *, progress: Progress | None = None,
    sets: PWAFeasibilitySets | None = None,
) -> PWACertificate:
    """Corollary 5.4.2: ∀ i, R_i(X_F(Nu, N2)) ∩ X_F(Nu-1, N2-1) ⊆ X_F(Nu, N2).

    For Nu = 1 the middle set is L_{N2-1}^PWA(X) (remark 5.4.2). A failed test carries a
    point of the left side outside X_F with its predecessor state and input.
    """
    t0 = time.perf_counter()
    if int(Nu) != Nu or Nu < 1 or int(N2) != N2 or N2 < Nu:
        raise ModelError(f"need 1 <= Nu <= N2, got Nu = {Nu}, N2 = {N2}")
    for name, P in (("X", sys.X), ("U", sys.U)):
        if P.is_empty():
            return PWACertificate(Nu, N2, False, f"the constraint set {name} is empty", None, None)
        if not P.is_bounded():
            return PWACertificate(Nu, N2, False, f"the constraint set {name} is unbounded (X_F must be compact)",
                                  None, None)
    fs = sets or PWAFeasibilitySets(sys, progress=progress)
    XF = fs.feasibility(Nu, N2)
    if XF.is_empty():
        return PWACertificate(Nu, N2, False, "the feasible set X_F^PWA is empty", XF, None,
                              elapsed_s=time.perf_counter() - t0)
    nxt = fs.feasibility(Nu - 1, N2 - 1)
    reach = reach_sets_by_mode(sys, XF)
    lhs, ok = [], []
    cex = None
    viol_vol, viol_r = 0.0, 0.0
    outside: list[Polytope] = []
    for i, R in enumerate(reach):
        L = simplify(R.intersect(nxt), merge=False)
        lhs.append(L)
        rest = L.difference(XF)
        good = rest.is_empty()
        ok.append(good)
        outside.extend(rest)
        for P in rest:
            viol_vol += float(P.volume())
            viol_r = max(viol_r, float(P.chebyshev_ball()[1]))
        if not good and cex is None:
            piece = max(rest, key=lambda P: P.chebyshev_ball()[1])
            c, _ = piece.chebyshev_ball()
            x, u = _predecessor(sys, i, XF, c)
            cex = PWACounterexample(c, i, x, u)
    vols = {"X": sys.X.volume(), "X_F": _volume_disjoint(XF), "X_F_next": _volume_disjoint(nxt)}
    for i, L in enumerate(lhs):
        vols[f"lhs_mode_{i + 1}"] = _volume_disjoint(L)
    vols["lhs_outside_X_F"] = viol_vol
    vols["lhs_outside_X_F_max_chebyshev_radius"] = viol_r
    certified = all(ok)
    reason = ("every mode's reachable feasible successors lie in X_F^PWA (5.13 holds)" if certified else
              "modes " + ", ".join(str(i + 1) for i, g in enumerate(ok) if not g)
              + " reach feasible successors outside X_F^PWA (5.13 fails)")
    return PWACertificate(Nu, N2, certified, reason, XF, nxt, tuple(lhs), tuple(ok), vols, cex,
                          time.perf_counter() - t0, PolytopeUnion(outside, dim=sys.n))


# ---------------------------------------------------------------------------------------
# explicit PWA MPC (algorithm 7 by mode-sequence enumeration)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PWAMPCConfig:
    """Problem (5.10): Σ_{k=N1..N2} |y(t+k) - w|² + λ Σ_{k<Nu} |u(t+k)|², inputs held after Nu.

    State constraints x(t+k) ∈ X for k = 0..N2 (the feasible set is X_F^PWA(X, Nu, N2)),
    u ∈ U, mode regions and mode constraints along the sequence. ``setpoint`` w is the
    output reference (0: the regulation problem of the thesis).
    """

    N2: int
    Nu: int = 1
    N1: int = 1
    lam: float = 1.0
    setpoint: float = 0.0
    max_sequences: int = 20_000
    resolve_depth: int = 6
    min_radius: float = 1e-7  # pieces/sequences thinner than this (Chebyshev radius) count as empty
    cost_tol: float = 1e-9  # relative tolerance for cost comparisons

    def __post_init__(self):
        for k in ("N2", "Nu", "N1"):
            v = getattr(self, k)
            if int(v) != v or v < 1:
                raise ModelError(f"PWA MPC horizon {k} must be a positive integer, got {v}")
        if not self.Nu <= self.N2:
            raise ModelError(f"control horizon Nu = {self.Nu} exceeds prediction horizon N2 = {self.N2}")
        if not self.N1 <= self.N2:
            raise ModelError(f"N1 = {self.N1} exceeds N2 = {self.N2}")
        if not (self.lam > 0 and math.isfinite(self.lam)):
            raise ModelError(f"PWA MPC penalty lam must be > 0 (the Hessian must be definite), got {self.lam}")
        if int(self.resolve_depth) != self.resolve_depth or self.resolve_depth < 0:
            raise ModelError(f"resolve_depth must be a non-negative integer, got {self.resolve_depth}")


@dataclass(frozen=True)
class _Prediction:
    """x(t+k) = Px[k] z + px[k], z = [x(t); U]; rows R z <= r of the sequence's constraints."""

    Px: tuple[np.ndarray, ...]
    px: tuple[np.ndarray, ...]
    R: np.ndarray
    r: np.ndarray


def _input_selector(n: int, m: int, Nu: int, k: int) -> np.ndarray:
    S = np.zeros((m, n + Nu * m))
    j = min(k, Nu - 1)
    S[:, n + j * m: n + (j + 1) * m] = np.eye(m)
    return S


def _extend(sys: PWASystem, cfg: PWAMPCConfig, pred: _Prediction, k: int, i: int) -> _Prediction:
    """Add step k in mode i: [x(t+k); u(t+k)] ∈ D_i, x(t+k+1) ∈ X (x(t) ∈ X added at k = 0)."""
    n, m = sys.n, sys.m
    Su = _input_selector(n, m, cfg.Nu, k)
    Pk, pk = pred.Px[k], pred.px[k]
    D = sys.domain(i)
    Zx = np.vstack([Pk, Su])  # [x(t+k); u(t+k)] = Zx z + [pk; 0]
    z0 = np.r_[pk, np.zeros(m)]
    rows = [D.A @ Zx]
    rhs = [D.b - D.A @ z0]
    if len(D.be):
        rows += [D.Ae @ Zx, -D.Ae @ Zx]
        rhs += [D.be - D.Ae @ z0, -(D.be - D.Ae @ z0)]
    md = sys.modes[i]
    Pn = md.A @ Pk + md.B @ Su
    pn = md.A @ pk + md.f
    X = sys.X
    rows.append(X.A @ Pn)
    rhs.append(X.b - X.A @ pn)
    R = np.vstack([pred.R, *rows])
    r = np.concatenate([pred.r, *rhs])
    return _Prediction(pred.Px + (Pn,), pred.px + (pn,), R, r)


def _start(sys: PWASystem, cfg: PWAMPCConfig) -> _Prediction:
    n, m = sys.n, sys.m
    P0 = np.hstack([np.eye(n), np.zeros((n, cfg.Nu * m))])
    X = sys.X
    return _Prediction((P0,), (np.zeros(n),), X.A @ P0, X.b.copy())


def _chebyshev_radius(R: np.ndarray, r: np.ndarray) -> float:
    nrm = np.linalg.norm(R, axis=1)
    keep = nrm > 1e-12
    if np.any(r[~keep] < -1e-9):
        return -np.inf
    R, r, nrm = R[keep], r[keep], nrm[keep]
    d = R.shape[1]
    c = np.zeros(d + 1)
    c[-1] = -1.0
    res = linprog(c, A_ub=np.hstack([R / nrm[:, None], np.ones((len(r), 1))]), b_ub=r / nrm,
                  bounds=[(None, None)] * d + [(None, 1e3)], method="highs")
    if res.status != 0:
        return -np.inf
    return float(res.x[-1])


def enumerate_mode_sequences(
    sys: PWASystem, cfg: PWAMPCConfig, *, progress: Progress | None = None
) -> list[tuple[int, ...]]:
    """Mode sequences (σ_0..σ_{N2-1}) with a full-dimensional set of feasible (x(t), U).

    Depth-first with one LP (Chebyshev ball of the prefix constraints in (x, U)) per prefix.
    Raises ``SolverError`` when more than ``cfg.max_sequences`` sequences are feasible.
    """
    progress = progress or _quiet
    r_min = cfg.min_radius
    out: list[tuple[int, ...]] = []
    stack = [((), _start(sys, cfg))]
    n_lp = 0
    while stack:
        seq, pred = stack.pop()
        k = len(seq)
        if k == cfg.N2:
            out.append(seq)
            if len(out) > cfg.max_sequences:
                raise SolverError(f"more than max_sequences = {cfg.max_sequences} feasible mode sequences")
            continue
        for i in reversed(range(len(sys.modes))):
            nxt = _extend(sys, cfg, pred, k, i)
            n_lp += 1
            if _chebyshev_radius(nxt.R, nxt.r) > r_min:
                stack.append(((*seq, i), nxt))
    out.sort()
    progress(f"PWA MPC: {len(out)} feasible mode sequences of length {cfg.N2} ({n_lp} LPs)")
    return out


def _prediction_of(sys: PWASystem, cfg: PWAMPCConfig, seq: Sequence[int]) -> _Prediction:
    pred = _start(sys, cfg)
    for k, i in enumerate(seq):
        pred = _extend(sys, cfg, pred, k, i)
    return pred


def sequence_qp(sys: PWASystem, cfg: PWAMPCConfig, seq: Sequence[int]):
    """The mp-QP of one mode sequence, as ``rtctl.control.mpqp.MPQPProblem`` (θ = x(t)).

    ½U'ΦU + U'(Ωx + ω) + x'Ψx + ψ'x + c  s.t.  ΞU <= f + Πx, x ∈ X (the θ set).
    """
    from rtctl.control.mpqp import MPQPProblem

    if len(seq) != cfg.N2:
        raise ModelError(f"mode sequence must have length N2 = {cfg.N2}, got {len(seq)}")
    C, g = _common_output(sys)
    n, m, Nu = sys.n, sys.m, cfg.Nu
    pred = _prediction_of(sys, cfg, seq)
    nz = Nu * m
    H = np.zeros((nz, nz))
    Om = np.zeros((nz, n))
    om = np.zeros(nz)
    Ps = np.zeros((n, n))
    ps = np.zeros(n)
    c0 = 0.0
    for k in range(cfg.N1, cfg.N2 + 1):
        E = C @ pred.Px[k]
        Ex, EU = E[:, :n], E[:, n:]
        ck = C @ pred.px[k] + g - cfg.setpoint
        H += EU.T @ EU
        Om += EU.T @ Ex
        om += EU.T @ ck
        Ps += Ex.T @ Ex
        ps += 2.0 * Ex.T @ ck
        c0 += float(ck @ ck)
    Phi = 2.0 * (H + cfg.lam * np.eye(nz))
    Phi = 0.5 * (Phi + Phi.T)
    R, r = pred.R, pred.r
    return MPQPProblem(Phi=Phi, Omega=2.0 * Om, omega=2.0 * om, Xi=R[:, n:], f=r, Pi=-R[:, :n],
                       theta_set=sys.X, Psi=Ps, psi=ps, c=c0)


def _common_output(sys: PWASystem) -> tuple[np.ndarray, np.ndarray]:
    C, g = sys.modes[0].C, sys.modes[0].g
    for md in sys.modes[1:]:
        if md.C.shape != C.shape or not (np.allclose(md.C, C) and np.allclose(md.g, g)):
            raise ModelError("the PWA MPC cost needs the same output map y = C x + g in every mode")
    return C, g


@dataclass(frozen=True)
class PWACandidate:
    """One critical region of one mode sequence: U*(x) = F x + G, cost J(x) = x'Qx + q'x + r."""

    F: np.ndarray
    G: np.ndarray
    Q: np.ndarray
    q: np.ndarray
    r: float
    sequence: tuple[int, ...]
    region: Polytope

    def cost(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        return np.einsum("ij,jk,ik->i", X, self.Q, X) + X @ self.q + self.r

    def law(self, X: np.ndarray) -> np.ndarray:
        return np.atleast_2d(X) @ self.F.T + self.G


@dataclass(frozen=True)
class PWACell:
    """A piece of the merged partition and the candidate laws (indices) valid on it."""

    region: Polytope
    candidates: tuple[int, ...]


class ExplicitPWAController:
    """The explicit PWA MPC: disjoint cells, each with one law or several candidate laws.

    Online evaluation (:meth:`evaluate`): locate the cell of x, evaluate the costs of its
    candidates and apply the cheapest (a single candidate needs no cost evaluation).
    """

    def __init__(self, sys: PWASystem, cfg: PWAMPCConfig, sequences: Sequence[tuple[int, ...]],
                 candidates: Sequence[PWACandidate], cells: Sequence[PWACell], stats: dict):
        self.sys = sys
        self.cfg = cfg
        self.sequences = list(sequences)
        self.candidates = list(candidates)
        self.cells = list(cells)
        self.stats = dict(stats)
        n = sys.n
        rows, rhs, owner = [], [], []
        for j, c in enumerate(self.cells):
            rows.append(c.region.A)
            rhs.append(c.region.b)
            owner.append(np.full(len(c.region.b), j))
        self._A = np.vstack(rows) if rows else np.zeros((0, n))
        self._b = np.concatenate(rhs) if rhs else np.zeros(0)
        self._owner = np.concatenate(owner) if owner else np.zeros(0, dtype=int)
        self._starts = np.r_[0, np.cumsum([len(c.region.b) for c in self.cells])[:-1]].astype(int) if self.cells else np.zeros(0, dtype=int)

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @property
    def n_multi(self) -> int:
        """Cells whose multiplicity is resolved online (more than one candidate)."""
        return sum(len(c.candidates) > 1 for c in self.cells)

    @property
    def feasible_set(self) -> PolytopeUnion:
        return PolytopeUnion([c.region for c in self.cells], dim=self.sys.n)

    def locate(self, X: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Cell index of each point (first match), -1 outside the feasible set (vectorised)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if not self.cells:
            return np.full(len(X), -1)
        V = X @ self._A.T - self._b  # (k, rows)
        worst = np.maximum.reduceat(V, self._starts, axis=1)  # (k, cells)
        inside = worst <= tol
        idx = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
        return idx

    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(U*, cost, candidate index) per row of X; NaN/-1 outside the feasible set."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        nz = self.cfg.Nu * self.sys.m
        cell = self.locate(X)
        Uo = np.full((len(X), nz), np.nan)
        J = np.full(len(X), np.nan)
        cand = np.full(len(X), -1, dtype=int)
        for j in np.unique(cell[cell >= 0]):
            sel = np.flatnonzero(cell == j)
            cs = self.cells[j].candidates
            costs = np.stack([self.candidates[c].cost(X[sel]) for c in cs], axis=1)
            best = np.argmin(costs, axis=1)
            for b, c in enumerate(cs):
                s2 = sel[best == b]
                if len(s2):
                    Uo[s2] = self.candidates[c].law(X[s2])
                    J[s2] = costs[best == b, b]
                    cand[s2] = c
        return Uo, J, cand

    def u(self, x: np.ndarray) -> np.ndarray:
        """The applied move u(t) (first block of U*) for one state; ModelError outside X_F."""
        Uo, _, c = self.evaluate(np.asarray(x, dtype=float)[None, :])
        if c[0] < 0:
            raise ModelError(f"state {np.asarray(x).tolist()} is outside the feasible set of the PWA MPC")
        return Uo[0, : self.sys.m]

    def closed_loop(self) -> list[ClosedLoopPiece]:
        """Eq. 3.21 for the PWA plant: x+ = A_σ0 x + B_σ0 (F x + G)_u(t) + f_σ0 per candidate."""
        m = self.sys.m
        out = []
        for j, cell in enumerate(self.cells):
            maps = []
            for c in cell.candidates:
                cd = self.candidates[c]
                md = self.sys.modes[cd.sequence[0]]
                maps.append(AffineMap(md.A + md.B @ cd.F[:m], md.B @ cd.G[:m] + md.f))
            out.append(ClosedLoopPiece(cell.region, tuple(maps), j))
        return out


# -- quadratic range over a polytope --------------------------------------------------------


def _quad_range(Q: np.ndarray, q: np.ndarray, r: float, P: Polytope):
    """Exact (min, argmin, max, argmax) of x'Qx + q'x + r over a bounded full-dim polytope.

    Every extremum of a quadratic over a polytope is a stationary point of its restriction
    to the affine hull of some face (or a vertex); faces are enumerated through subsets of
    at most n-1 facets, the restriction solved by its KKT system. Subsets whose restricted
    Hessian is singular are skipped: an extremum there is attained on a smaller face too.
    """
    Pr = P.remove_redundancy()
    A, b = Pr.A, Pr.b
    n = Pr.dim
    pts = [Pr.vertices]
    Q = 0.5 * (Q + Q.T)
    for k in range(0, n):
        for S in itertools.combinations(range(len(b)), k):
            S = list(S)
            K = np.zeros((n + k, n + k))
            K[:n, :n] = 2 * Q
            if k:
                K[:n, n:] = A[S].T
                K[n:, :n] = A[S]
            rhs = np.r_[-q, b[S]]
            try:
                if np.linalg.cond(K) > 1e12:
                    continue
                sol = np.linalg.solve(K, rhs)
            except np.linalg.LinAlgError:
                continue
            x = sol[:n]
            if np.all(A @ x <= b + 1e-9):
                pts.append(x[None, :])
    X = np.vstack(pts)
    vals = np.einsum("ij,jk,ik->i", X, Q, X) + X @ q + r
    i, j = int(np.argmin(vals)), int(np.argmax(vals))
    return float(vals[i]), X[i], float(vals[j]), X[j]


class _Merger:
    """Incremental merge of critical regions of all sequences into disjoint cells."""

    def __init__(self, cands: list[PWACandidate], cfg: PWAMPCConfig, scale: float, cost_scale: float):
        self.c = cands
        self.cfg = cfg
        self.r_min = cfg.min_radius * max(1.0, scale)
        self.tol = cfg.cost_tol * max(1.0, cost_scale)
        self.cells: list[tuple[Polytope, tuple[int, ...], np.ndarray, np.ndarray]] = []
        self.n_split = 0
        self.n_range = 0

    def _thin(self, P: Polytope) -> bool:
        return not _full(P, self.r_min)

    def _diff(self, a: int, b: int):
        ca, cb = self.c[a], self.c[b]
        return ca.Q - cb.Q, ca.q - cb.q, ca.r - cb.r

    def _range(self, a: int, b: int, P: Polytope):
        self.n_range += 1
        Q, q, r = self._diff(a, b)
        if np.abs(Q).max() <= 1e-12 * max(1.0, np.abs(self.c[a].Q).max()):
            V = P.vertices
            vals = V @ q + r
            i, j = int(np.argmin(vals)), int(np.argmax(vals))
            return float(vals[i]), V[i], float(vals[j]), V[j]
        return _quad_range(Q, q, r, P)

    def _prune(self, P: Polytope, cands: tuple[int, ...]) -> tuple[int, ...]:
        keep = list(cands)
        changed = True
        while changed and len(keep) > 1:
            changed = False
            for a in list(keep):
                for b in keep:
                    if a == b:
                        continue
                    mn, _, _, _ = self._range(a, b, P)
                    if mn >= -self.tol:  # J_a >= J_b everywhere on P: a is never the strict optimum
                        keep.remove(a)
                        changed = True
                        break
                if changed:
                    break
        return tuple(keep)

    def _halves(self, P: Polytope, a_row: np.ndarray, beta: float) -> list[Polytope]:
        out = []
        for s in (1.0, -1.0):
            H = P & Polytope(s * a_row[None, :], [s * beta])
            if not self._thin(H):
                out.append(H.remove_redundancy())
        return out

    def resolve(self, P: Polytope, cands: tuple[int, ...], depth: int = 0) -> list[tuple[Polytope, tuple[int, ...]]]:
        cands = self._prune(P, cands)
        if len(cands) == 1:
            return [(P, cands)]
        a, b = cands[0], cands[1]
        Q, q, r = self._diff(a, b)
        if np.abs(Q).max() <= 1e-12 * max(1.0, np.abs(self.c[a].Q).max()) and np.linalg.norm(q) > 0:
            # affine difference: one exact hyperplane split
            halves = self._halves(P, q, -r)
            if len(halves) < 2:
                # the hyperplane misses P: the sign is constant up to the tolerance, keep the
                # cheaper of the two at the centre
                x0, _ = P.chebyshev_ball()
                worse = a if float(q @ x0 + r) > 0 else b
                return self.resolve(P, tuple(c for c in cands if c != worse), depth)
            self.n_split += 1
            out = []
            for H in halves:
                out.extend(self.resolve(H, cands, depth))
            return out
        if depth >= self.cfg.resolve_depth:
            return [(P, cands)]
        mn, xmn, mx, xmx = self._range(a, b, P)
        # a point on the quadric between the minimiser and the maximiser, then its tangent plane
        d = xmx - xmn
        qa = float(d @ Q @ d)
        qb = float(2 * xmn @ Q @ d + q @ d)
        qc = mn
        ts = np.roots([qa, qb, qc]) if abs(qa) > 1e-15 else np.array([-qc / qb]) if abs(qb) > 1e-15 else np.array([])
        ts = [float(t.real) for t in np.atleast_1d(ts) if abs(t.imag) < 1e-12 and 0.0 < t.real < 1.0]
        split = None
        if ts:
            x0 = xmn + ts[0] * d
            grad = 2 * Q @ x0 + q
            if np.linalg.norm(grad) > 1e-12:
                split = (grad, float(grad @ x0))
        if split is None:
            lo, hi = P.bounding_box()
            ax = int(np.argmax(hi - lo))
            e = np.zeros(P.dim)
            e[ax] = 1.0
            split = (e, 0.5 * (lo[ax] + hi[ax]))
        self.n_split += 1
        halves = self._halves(P, *split)
        if len(halves) < 2:
            return [(P, cands)]
        out = []
        for H in halves:
            out.extend(self.resolve(H, cands, depth + 1))
        return out

    def insert(self, ci: int) -> None:
        Pc = self.c[ci].region
        V = Pc.vertices
        lo, hi = V.min(axis=0), V.max(axis=0)
        overl = []
        for k, (P, cs, l2, h2) in enumerate(self.cells):
            if np.any(lo > h2 + 1e-9) or np.any(hi < l2 - 1e-9):
                continue
            I = P & Pc
            if self._thin(I):
                continue
            overl.append((k, I.remove_redundancy()))
        if not overl:
            self._add(Pc, (ci,))
            return
        fresh = regiondiff(Pc, [self.cells[k][0] for k, _ in overl])
        new_cells = []
        gone = set()
        for k, I in overl:
            P, cs, _, _ = self.cells[k]
            gone.add(k)
            for piece in regiondiff(P, [Pc]):
                if not self._thin(piece):
                    new_cells.append((piece, cs))
            new_cells.extend(self.resolve(I, (*cs, ci)))
        for piece in fresh:
            if not self._thin(piece):
                new_cells.append((piece, (ci,)))
        self.cells = [c for k, c in enumerate(self.cells) if k not in gone]
        for P, cs in new_cells:
            self._add(P, cs)

    def _add(self, P: Polytope, cs: tuple[int, ...]) -> None:
        V = P.vertices
        self.cells.append((P, tuple(cs), V.min(axis=0), V.max(axis=0)))


def explicit_pwa_mpc(
    sys: PWASystem,
    cfg: PWAMPCConfig,
    *,
    progress: Progress | None = None,
    mpqp_options=None,
) -> ExplicitPWAController:
    """Explicit solution of the PWA MPC (5.10) (algorithm 7, by mode-sequence enumeration).

    See the module docstring for what is computed and how overlaps are resolved.
    """
    from rtctl.control.mpqp import MPQPOptions, ParameterSetError, solve_mpqp

    progress = progress or _quiet
    t0 = time.perf_counter()
    if sys.X.is_empty() or not sys.X.is_bounded():
        raise ModelError("the PWA MPC needs a nonempty bounded state constraint set X")
    _common_output(sys)
    seqs = enumerate_mode_sequences(sys, cfg, progress=progress)
    opts = mpqp_options or MPQPOptions()
    cands: list[PWACandidate] = []
    used = []
    for s_i, seq in enumerate(seqs):
        prob = sequence_qp(sys, cfg, seq)
        try:
            sol = solve_mpqp(prob, opts)
        except ParameterSetError:
            continue  # the sequence is feasible only on a lower-dimensional set of states
        used.append(seq)
        for reg in sol.regions:
            P = Polytope(reg.A, reg.b).remove_redundancy()
            cands.append(PWACandidate(reg.F, reg.G, reg.Q, reg.q, float(reg.r), tuple(seq), P))
        if (s_i + 1) % 10 == 0 or s_i + 1 == len(seqs):
            progress(f"PWA MPC: mp-QP of sequence {s_i + 1}/{len(seqs)}, {len(cands)} critical regions")
    t_mpqp = time.perf_counter() - t0
    lo, hi = sys.X.bounding_box()
    cost_scale = max((abs(c.r) for c in cands), default=1.0)
    mg = _Merger(cands, cfg, float(np.max(hi - lo)), cost_scale)
    for i in range(len(cands)):
        mg.insert(i)
        if (i + 1) % 25 == 0:
            progress(f"PWA MPC merge: {i + 1}/{len(cands)} regions inserted, {len(mg.cells)} cells")
    cells = [PWACell(P, cs) for P, cs, _, _ in mg.cells]
    stats = {
        "mode_sequences": len(seqs),
        "sequences_with_regions": len(used),
        "critical_regions": len(cands),
        "cells": len(cells),
        "cells_multi": sum(len(c.candidates) > 1 for c in cells),
        "splits": mg.n_split,
        "mpqp_time_s": t_mpqp,
        "compile_time_s": time.perf_counter() - t0,
    }
    progress(f"PWA MPC: {len(cells)} cells ({stats['cells_multi']} with several candidate laws), "
             f"{stats['compile_time_s']:.1f} s")
    return ExplicitPWAController(sys, cfg, seqs, cands, cells, stats)


def pwa_invariant_subset(
    ctrl: ExplicitPWAController,
    options: InvariantOptions | None = None,
    *,
    progress: Progress | None = None,
) -> InvariantSubsetResult:
    """Corollary 5.4.3: O^PWA(X_F^PWA) of the explicit PWA controller by algorithm 6."""
    return invariant_subset(ctrl.closed_loop(), options, progress=progress)
