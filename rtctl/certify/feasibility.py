"""Tunnel and feasibility-set recursions shared by LTI and PWA systems (theorem 3.3.1, eq. 5.12).

Both system classes compute the same objects with the same two recursions:

* tunnel sets: the i-step positively invariant sets of a *held-input* system
  s(t+1) = M_p s(t) + c_p on regions R_p (one piece for an LTI system, one per mode for a
  PWA system), S_0 = base, S_{i+1} = ∪_p ∪_j R_p ∩ M_p^-1(S_i,j ⊖ E W − c_p) (eq. A.6);
* feasibility sets X_F(X, Nu, N2) = K_Nu(X, L_{N2−Nu}(X)) = K_1(X, X_F(X, Nu−1, N2−1)),
  memoised by (Nu, N2 − Nu) so that horizon scans reuse every set.

What differs is supplied by the subclass: the set type (a :class:`Polytope` or a
:class:`PolytopeUnion`) through :meth:`_collect`, :meth:`_same` and :meth:`_members`, and the
one-step pre set K_1(X, ·) through :meth:`_pre`.

Two readings of the tunnel set (:class:`Reading`):

* ``EXACT`` — the held input is the *stored* last input u(t−1) = S x(t): s = x, the pieces are
  [A + B S | f] on the graph u = S x. Then X_F(X, Nu, N2) is exactly the feasible set of the
  Nu-move MPC (Nu free moves, the last held to N2, constraints on x(t..t+N2)).
* ``THESIS`` — lemma 3.2.1 read literally: s = [x; u] with a *free* input held constant,
  pieces [[A, B], [0, I]] on X × U (and the mode regions), the tunnel set is the projection of
  S_i onto x and its determinedness index is that of the S_i recursion. Composed as in fig. 3.1
  the feasible set K_Nu(X, L_{N2−Nu}) then admits one more free move (held from t+Nu) than an
  Nu-move MPC has: it equals the EXACT reading's X_F(X, Nu+1, N2) for N2 > Nu.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from rtctl.errors import ModelError, SolverError
from rtctl.geometry.polytope import Polytope

__all__ = [
    "FeasibilityRecursion",
    "HoldDynamics",
    "HoldPiece",
    "NotFinitelyDetermined",
    "Reading",
    "check_index",
    "hold_step",
]

Progress = Callable[[str], None]
S = TypeVar("S")


class NotFinitelyDetermined(SolverError):
    """A set recursion did not converge within its iteration cap (``index`` is unavailable)."""


class Reading(str, enum.Enum):
    """Which held input the tunnel set L_i(X) holds (see the module docstring)."""

    EXACT = "exact"  # the stored last input u(t-1): the feasible set of the controller that runs
    THESIS = "thesis"  # fig. 3.1 / lemma 3.2.1: a free input held constant


@dataclass(frozen=True)
class HoldPiece:
    """s(t+1) = M s(t) + c for s ∈ ``region`` (in the space of the tunnel recursion)."""

    region: Polytope
    M: np.ndarray
    c: np.ndarray


@dataclass(frozen=True)
class HoldDynamics:
    """The held-input system of a tunnel recursion.

    ``base`` is S_0; ``disturbance`` the image E W of the additive disturbance in the
    recursion space (None: nominal); ``state_dims`` the coordinates of x in that space (None:
    the recursion runs in the state space itself, the EXACT reading).
    """

    base: Polytope
    pieces: tuple[HoldPiece, ...]
    disturbance: Polytope | None = None
    state_dims: tuple[int, ...] | None = None

    def tighten(self, P: Polytope) -> Polytope:
        """P ⊖ E W (P itself when nominal)."""
        return P if self.disturbance is None else P - self.disturbance


def hold_step(dyn: HoldDynamics, members: Iterable[Polytope], keep: Callable[[Polytope], bool] | None = None) -> list[Polytope]:
    """The pieces of S_{i+1}: R_p ∩ M_p^-1(S_i,j ⊖ E W − c_p) for every piece p and member j.

    ``keep`` filters the pieces (PWA systems drop lower-dimensional ones).
    """
    out: list[Polytope] = []
    for Sj in members:
        T = dyn.tighten(Sj)
        if T.is_empty():
            continue
        for p in dyn.pieces:
            P = p.region & T.preimage(p.M, p.c)
            if keep is None or keep(P):
                out.append(P)
    return out


def check_index(i: int, name: str) -> None:
    if int(i) != i or i < 0:
        raise ModelError(f"{name} must be a non-negative integer, got {i}")


def _quiet(_msg: str) -> None:
    return None


class FeasibilityRecursion(Generic[S]):
    """Cached tunnel sets L_i(X) and feasibility sets X_F(X, Nu, N2) of one system.

    Subclasses provide the held-input dynamics (:meth:`_hold_dynamics`) for a reading and the
    set-type hooks; everything else (memoisation, determinedness indices, the horizon
    algebra) is here once for LTI and PWA systems.
    """

    kind: str = "feasibility sets"

    def __init__(self, *, reading: Reading | str = Reading.EXACT, progress: Progress | None = None,
                 max_iter: int = 100, thesis_route: str = "lifted", exact: FeasibilityRecursion | None = None):
        try:
            self.reading = Reading(reading)
        except ValueError:
            raise ModelError(f"reading must be one of {[r.value for r in Reading]}, got {reading!r}") from None
        if thesis_route not in ("lifted", "one_move"):
            raise ModelError(f"thesis_route must be 'lifted' or 'one_move', got {thesis_route!r}")
        if exact is not None and exact.reading is not Reading.EXACT:
            raise ModelError("exact= must be a cache of the exact reading")
        self.thesis_route = thesis_route
        self.max_iter = int(max_iter)
        self._progress = progress or _quiet
        self._dyn: HoldDynamics | None = None
        self._levels: list = []  # S_0, S_1, ... in the recursion space
        self._proj: dict[int, S] = {}  # L_i: the projections of the levels (THESIS), computed on demand
        self._tunnel_index: int | None = None
        self._xf: dict[tuple[int, int], S] = {}
        self._exact = exact

    # -- hooks -----------------------------------------------------------------------------
    def _hold_dynamics(self, reading: Reading) -> HoldDynamics:
        raise NotImplementedError

    def _collect(self, pieces: list[Polytope], dim: int, *, disjoint: bool) -> S:
        """The set (of the subclass's type) made of ``pieces`` in R^dim."""
        raise NotImplementedError

    def _members(self, s: S) -> Sequence[Polytope]:
        raise NotImplementedError

    def _same(self, new: S, old: S, *, nested: bool) -> bool:
        """new = old; ``nested``: new ⊆ old is known (the tunnel recursion shrinks)."""
        raise NotImplementedError

    def _pre(self, target: S) -> S:
        """K_1(X, target) = Q(target) ∩ X."""
        raise NotImplementedError

    def _describe(self, s: S) -> str:
        raise NotImplementedError

    def _keep(self, P: Polytope) -> bool:
        """Whether a piece of a tunnel set is kept (PWA systems drop lower-dimensional ones)."""
        return True

    def _sequence(self, name: str, sets: tuple, converged: bool, index: int | None, cap: int):
        raise NotImplementedError

    # -- the held-input system ---------------------------------------------------------------
    @property
    def hold_dynamics(self) -> HoldDynamics:
        if self._dyn is None:
            self._dyn = self._hold_dynamics(self.reading)
        return self._dyn

    def _project(self, level: S) -> S:
        dims = self.hold_dynamics.state_dims
        if dims is None:
            return level
        pieces = [P.project(dims) for P in self._members(level) if not P.is_empty()]
        return self._collect(pieces, len(dims), disjoint=False)

    @property
    def _one_move(self) -> bool:
        return self.reading is Reading.THESIS and self.thesis_route == "one_move"

    # -- tunnel sets -------------------------------------------------------------------------
    def tunnel(self, i: int) -> S:
        """L_i(X) of this reading (L_i* for i >= i_L* once the recursion has converged).

        THESIS reading, ``thesis_route="one_move"``: L_0 = X and L_i = K_1(X, L_{i−1}) of the
        exact reading (one free move held for i steps is one free move followed by the stored
        input held for i − 1 steps), without the lifted recursion and its index.
        """
        check_index(i, "i")
        if self._one_move:
            if i not in self._proj:
                if self._exact is None:
                    self._exact = self._exact_companion()
                self._proj[i] = (self._state_set() if i == 0 else self._pre(self._exact.tunnel(i - 1)))
                self._progress(f"{self.kind}: tunnel set L_{i} (free held input, via K_1(X, L_{i - 1}) exact): "
                               f"{self._describe(self._proj[i])}")
            return self._proj[i]
        self._advance(i)
        k = i if self._tunnel_index is None else min(i, self._tunnel_index)
        if k not in self._proj:
            self._proj[k] = self._project(self._levels[k])
        return self._proj[k]

    def _advance(self, i: int) -> None:
        """Compute the levels S_0..S_i, or until the recursion converges."""
        dyn = self.hold_dynamics
        if not self._levels:
            self._levels.append(self._collect([dyn.base], dyn.base.dim, disjoint=True))
        while self._tunnel_index is None and len(self._levels) <= i:
            k = len(self._levels) - 1
            prev = self._levels[-1]
            # pieces of one map are preimages of disjoint pieces, and the regions of the maps
            # do not overlap: the members stay interior-disjoint
            nxt = self._collect(hold_step(dyn, self._members(prev), self._keep), dyn.base.dim, disjoint=True)
            if self._same(nxt, prev, nested=True):
                self._tunnel_index = k
                self._progress(f"{self.kind}: tunnel sets L_{k + 1} = L_{k}, i_L* = {k} ({self.reading.value} reading)")
                return
            self._levels.append(nxt)
            self._progress(f"{self.kind}: tunnel level S_{k + 1}: {self._describe(nxt)}")

    def tunnel_sequence(self, max_iter: int | None = None):
        """L_0, L_1, ... until convergence (i_L*) or ``max_iter`` (default: the instance cap)."""
        if self._one_move:
            raise ModelError("the determinedness index of the free-input tunnel sets needs thesis_route='lifted'")
        cap = self.max_iter if max_iter is None else int(max_iter)
        name = "tunnel sets L_i(X)" if self.reading is Reading.EXACT else "tunnel sets with a free held input (lemma 3.2.1)"
        self._advance(cap + 1)  # computes up to S_{cap+1} or stops at convergence
        if self._tunnel_index is not None and self._tunnel_index <= cap:
            sets = tuple(self.tunnel(k) for k in range(self._tunnel_index + 1))
            return self._sequence(name, sets, True, self._tunnel_index, cap)
        return self._sequence(name, tuple(self.tunnel(k) for k in range(cap + 1)), False, None, cap)

    def _exact_companion(self) -> FeasibilityRecursion:
        """A cache of the exact reading for the same system (the ``one_move`` route)."""
        raise NotImplementedError

    def _state_set(self) -> S:
        """X as a set of the subclass's type."""
        raise NotImplementedError

    # -- feasibility sets --------------------------------------------------------------------
    def feasibility(self, Nu: int, N2: int) -> S:
        """X_F(X, Nu, N2) = K_Nu(X, L_{N2−Nu}(X)) (theorem 3.3.1, eq. 5.12); X_F(X, 0, N) = L_N(X)."""
        check_index(Nu, "Nu")
        check_index(N2, "N2")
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
            P = self._pre(self.feasibility(Nu - 1, Nu - 1 + gap))
            self._progress(f"{self.kind}: X_F(X, {Nu}, {Nu + gap}) = K_{Nu}(X, L_{gap}): {self._describe(P)}")
        self._xf[key] = P
        return P

    def controllable_to_tunnel_limit(self, max_iter: int | None = None):
        """K_i(X, L_∞(X)), i = 0, 1, ... with its determinedness index i_K* (algorithm 4)."""
        cap = self.max_iter if max_iter is None else int(max_iter)
        seq = self.tunnel_sequence()
        if not seq.converged:
            raise NotFinitelyDetermined(f"K_i(X, L_inf) needs L_inf: {seq.message}")
        i_L = seq.index
        sets = [self.feasibility(0, i_L)]
        for i in range(cap):
            nxt = self.feasibility(i + 1, i + 1 + i_L)
            if self._same(nxt, sets[-1], nested=False):
                return self._sequence("controllable sets K_i(X, L_inf)", tuple(sets), True, i, cap)
            sets.append(nxt)
        return self._sequence("controllable sets K_i(X, L_inf)", tuple(sets), False, None, cap)
