"""Persistent feasibility of PWA MPC (thesis corollary 5.4.2, eq. 5.13, remark 5.4.2).

For every mode i: R_i(X_F^PWA(X, Nu, N2)) ∩ X_F^PWA(X, Nu−1, N2−1) ⊆ X_F^PWA(X, Nu, N2); for
Nu = 1 the middle set is the tunnel set L_{N2−1}^PWA(X). The sets come from
:class:`~rtctl.certify.pwa_sets.PWAFeasibilitySets` in either reading. A failed test carries
the size of its violating set and a simulation check of sampled points of it
(:mod:`rtctl.certify.violation`, :func:`~rtctl.certify.held_input.pwa_feasible`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from rtctl.certify.held_input import free_moves, pwa_feasible
from rtctl.certify.pwa_sets import PWAFeasibilitySets, reach_sets_by_mode, simplify, volume_disjoint
from rtctl.certify.pwa_system import PWASystem, lift_state
from rtctl.certify.recursive import _bbox_touch, _vbox
from rtctl.certify.violation import ViolationReport, assess_violation
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import PolytopeUnion, regiondiff

__all__ = ["PWACertificate", "PWACounterexample", "assess_pwa_violation", "persistent_feasibility"]

Progress = Callable[[str], None]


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
    reading: str = "exact"
    violation: ViolationReport | None = None

    @property
    def fails_only_on_sliver(self) -> bool:
        """Failed, but only on a negligible violating set with no simulated counterexample."""
        return bool(not self.certified and self.violation is not None and self.violation.fails_only_on_sliver)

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
            "reading": self.reading,
            "violation": None if self.violation is None else self.violation.as_dict(),
            "fails_only_on_sliver": self.fails_only_on_sliver,
        }


def _predecessor(sys: PWASystem, i: int, XF: PolytopeUnion, x_next: np.ndarray):
    """(x, u) with (x, u) ∈ D_i, x ∈ some piece of XF and f_i(x, u) = x_next (LP), or (None, None)."""
    n, m = sys.n, sys.m
    md = sys.modes[i]
    for P in XF:
        L = sys.domain(i) & lift_state(P, m)
        res = linprog(np.zeros(n + m), A_ub=L.A if len(L.b) else None, b_ub=L.b if len(L.b) else None,
                      A_eq=np.vstack([np.hstack([md.A, md.B]), L.Ae]), b_eq=np.r_[x_next - md.f, L.be],
                      bounds=(None, None), method="highs")
        if res.status == 0:
            return res.x[:n], res.x[n:]
    return None, None


def persistent_feasibility(
    sys: PWASystem, Nu: int, N2: int, *, progress: Progress | None = None,
    sets: PWAFeasibilitySets | None = None, assess: bool = True,
) -> PWACertificate:
    """Corollary 5.4.2: ∀ i, R_i(X_F(Nu, N2)) ∩ X_F(Nu-1, N2-1) ⊆ X_F(Nu, N2).

    For Nu = 1 the middle set is L_{N2-1}^PWA(X) (remark 5.4.2). A failed test carries a
    point of the left side outside X_F with its predecessor state and input and, with
    ``assess``, the violating set's size and simulation check (:func:`assess_pwa_violation`).
    The reading is that of ``sets`` (default: exact).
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
    reading = fs.reading.value
    XF = fs.feasibility(Nu, N2)
    if XF.is_empty():
        return PWACertificate(Nu, N2, False, "the feasible set X_F^PWA is empty", XF, None,
                              elapsed_s=time.perf_counter() - t0, reading=reading)
    nxt = fs.feasibility(Nu - 1, N2 - 1)
    reach = reach_sets_by_mode(sys, XF)
    lhs, ok = [], []
    cex = None
    viol_vol, viol_r = 0.0, 0.0
    outside: list[Polytope] = []
    by_mode: list[tuple[int, list[Polytope]]] = []
    for i, R in enumerate(reach):
        L = simplify(R.intersect(nxt), merge=False)
        lhs.append(L)
        rest = L.difference(XF)
        good = rest.is_empty()
        ok.append(good)
        outside.extend(rest)
        by_mode.append((i, list(rest)))
        for P in rest:
            viol_vol += float(P.volume())
            viol_r = max(viol_r, float(P.chebyshev_ball()[1]))
        if not good and cex is None:
            piece = max(rest, key=lambda P: P.chebyshev_ball()[1])
            c, _ = piece.chebyshev_ball()
            x, u = _predecessor(sys, i, XF, c)
            cex = PWACounterexample(c, i, x, u)
    vols = {"X": sys.X.volume(), "X_F": volume_disjoint(XF), "X_F_next": volume_disjoint(nxt)}
    for i, L in enumerate(lhs):
        vols[f"lhs_mode_{i + 1}"] = volume_disjoint(L)
    vols["lhs_outside_X_F"] = viol_vol
    vols["lhs_outside_X_F_max_chebyshev_radius"] = viol_r
    certified = all(ok)
    reason = ("every mode's reachable feasible successors lie in X_F^PWA (5.13 holds)" if certified else
              "modes " + ", ".join(str(i + 1) for i, g in enumerate(ok) if not g)
              + " reach feasible successors outside X_F^PWA (5.13 fails)")
    report = None
    if not certified and assess:
        report = assess_pwa_violation(sys, fs, Nu, N2, XF, by_mode, None if cex is None else (cex.x_next, cex.mode))
    return PWACertificate(Nu, N2, certified, reason, XF, nxt, tuple(lhs), tuple(ok), vols, cex,
                          time.perf_counter() - t0, PolytopeUnion(outside, dim=sys.n), reading, report)


def assess_pwa_violation(sys: PWASystem, fs: PWAFeasibilitySets, Nu: int, N2: int, XF: PolytopeUnion,
                         by_mode, counterexample=None, *, max_points: int = 12) -> ViolationReport:
    """Size of the violating set (pieces made disjoint across modes) and its simulation.

    A sampled x_next of mode i survives when the predecessor LP finds (x, u) in mode i with
    x ∈ X_F and f_i(x, u) = x_next, the tail X_F(Nu−1, N2−1) is feasible from x_next and
    X_F(Nu, N2) is not, both by :func:`~rtctl.certify.held_input.pwa_feasible` (mode
    sequences and LPs, no set recursion) with the constraints relaxed by the report's
    ``simulation_tol``.
    """
    pieces: list[tuple[Polytope, int]] = []
    boxes: list = []
    for i, rest in by_mode:
        done = len(pieces)  # the pieces of one mode are disjoint already: cut only by earlier modes
        for P in rest:
            bp = _vbox(P)
            near = [pieces[k][0] for k in range(done) if _bbox_touch(bp, boxes[k])]
            for Q in (regiondiff(P, near) if near else [P]):
                pieces.append((Q, i))
                boxes.append(_vbox(Q))
    XF_radius = max((float(P.chebyshev_ball()[1]) for P in XF), default=0.0)
    q, q_tail = free_moves(Nu, N2, fs.reading), free_moves(Nu - 1, N2 - 1, fs.reading)

    def survives(x_next: np.ndarray, mode: int, tol: float) -> bool:
        x, u = _predecessor(sys, mode, XF, x_next)
        if x is None:
            return False
        if not pwa_feasible(sys, x_next, q_tail, N2 - 1, tol=tol):
            return False
        return not pwa_feasible(sys, x_next, q, N2, tol=tol)

    extra = [] if counterexample is None else [counterexample]
    return assess_violation(pieces, volume_disjoint(XF), XF_radius, survives, max_points=max_points,
                            extra_points=extra)
