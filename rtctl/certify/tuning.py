"""Horizon tuning for persistent feasibility without terminal conditions (algorithms 3–5).

* algorithm 3: Nu = 1, N2 = i_L* + 1 (theorem 3.3.5 with Nu = 1);
* algorithm 4: Nu = i_K*, N2 = i_L* + i_K* (largest feasible region, theorem 3.3.4), where
  i_K* is the determinedness index of K̃_i(X, L̃_∞(X)); Nu is at least 1;
* algorithm 5: the first pair Nu* < N2* (by increasing N2*, then increasing Nu*) for which
  X̃_F(X, Nu*, N2*) is robust control invariant, giving Nu = Nu* + 1, N2 = N2* + 1
  (theorem 3.3.3).

Each returns a :class:`TuningResult`; ``.horizons`` is the [Nu, N2] pair. When the index an
algorithm needs is not finitely determined within the cap, :class:`NotFinitelyDetermined`
is raised with the message (never an infinite loop).
"""

from __future__ import annotations

from dataclasses import dataclass

from rtctl.certify.sets import (
    MAX_ITER,
    ConstrainedSystem,
    FeasibilitySets,
    NotFinitelyDetermined,
    Progress,
    is_control_invariant,
)
from rtctl.errors import ModelError

__all__ = ["TuningResult", "algorithm3", "algorithm4", "algorithm5"]


@dataclass(frozen=True)
class TuningResult:
    """Stabilising horizons from one of algorithms 3–5 and the indices behind them."""

    algorithm: int
    Nu: int
    N2: int
    i_L: int | None = None
    i_K: int | None = None
    invariant_horizons: tuple[int, int] | None = None  # (Nu*, N2*) of algorithm 5

    @property
    def horizons(self) -> list[int]:
        return [self.Nu, self.N2]


def _sets(sys: ConstrainedSystem, sets: FeasibilitySets | None, progress, max_iter) -> FeasibilitySets:
    if sets is None:
        return FeasibilitySets(sys, progress=progress, max_iter=max_iter)
    if sets.sys is not sys:
        raise ModelError("the FeasibilitySets cache belongs to another system")
    return sets


def algorithm3(
    sys: ConstrainedSystem, *, max_iter: int = MAX_ITER, sets: FeasibilitySets | None = None,
    progress: Progress | None = None,
) -> TuningResult:
    """Control-horizon-1 tuning (algorithm 3): Nu = 1, N2 = i_L* + 1."""
    F = _sets(sys, sets, progress, max_iter)
    seq = F.tunnel_sequence(max_iter)
    if not seq.converged:
        raise NotFinitelyDetermined(f"algorithm 3: {seq.message}")
    return TuningResult(3, 1, seq.index + 1, i_L=seq.index)


def algorithm4(
    sys: ConstrainedSystem, *, max_iter: int = MAX_ITER, sets: FeasibilitySets | None = None,
    progress: Progress | None = None,
) -> TuningResult:
    """Maximal-feasible-region tuning (algorithm 4): Nu = i_K*, N2 = i_L* + i_K*."""
    F = _sets(sys, sets, progress, max_iter)
    seq = F.tunnel_sequence(max_iter)
    if not seq.converged:
        raise NotFinitelyDetermined(f"algorithm 4: {seq.message}")
    kseq = F.controllable_to_tunnel_limit(max_iter)
    if not kseq.converged:
        raise NotFinitelyDetermined(f"algorithm 4: {kseq.message}")
    i_L, i_K = seq.index, kseq.index
    Nu = max(i_K, 1)
    return TuningResult(4, Nu, i_L + Nu, i_L=i_L, i_K=i_K)


def algorithm5(
    sys: ConstrainedSystem, *, max_N2: int = 40, sets: FeasibilitySets | None = None,
    progress: Progress | None = None,
) -> TuningResult:
    """Heuristic tuning (algorithm 5): first control-invariant X̃_F(Nu*, N2*), Nu* < N2*.

    Scans N2* = 2 .. ``max_N2`` and, for each, Nu* = 1 .. N2* - 1; returns Nu* + 1, N2* + 1.
    """
    if int(max_N2) != max_N2 or max_N2 < 2:
        raise ModelError(f"max_N2 must be an integer >= 2, got {max_N2}")
    F = _sets(sys, sets, progress, MAX_ITER)
    report = progress or (lambda _m: None)
    for N2 in range(2, int(max_N2) + 1):
        for Nu in range(1, N2):
            XF = F.feasibility(Nu, N2)
            if XF.is_empty():
                continue
            if is_control_invariant(sys, XF):
                report(f"algorithm 5: X_F(X, {Nu}, {N2}) is control invariant")
                return TuningResult(5, Nu + 1, N2 + 1, invariant_horizons=(Nu, N2))
        report(f"algorithm 5: no control-invariant X_F with N2 = {N2}")
    raise NotFinitelyDetermined(f"algorithm 5: no control-invariant X_F(X, Nu, N2) with N2 <= {max_N2}")
