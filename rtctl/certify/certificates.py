"""Persistent-feasibility certificates (thesis theorem 3.3.6, corollary 3.3.2).

The MPC problem 3.1.2 with control horizon Nu and prediction horizon N2 (no terminal
ingredients) is (robust) persistently feasible iff

    R̃(X̃_F(X, Nu, N2)) ∩ X̃_F(X, Nu-1, N2-1) ⊆ X̃_F(X, Nu, N2)                (3.16)

and for Nu = 1 the middle set is the tunnel set L̃_{N2-1}(X) (3.17). The left side is the
set of successor states reachable with the first move of some feasible input sequence (its
tail stays feasible), so a point of the left side outside X̃_F is a state the closed loop can
reach, under *some* feasible selection, where the MPC is infeasible. When the test fails the
certificate carries such a point (:class:`Counterexample`): a vertex of the left side that
violates a facet of X̃_F by the most (one LP per facet), pulled slightly into the left side,
with a predecessor state, first move and disturbance found by LP.

A certificate is never issued for an empty or unbounded constraint set or an empty feasible
set: those give ``certified=False`` with the reason (proposition 3.3.1 needs a bounded X̃_F
for practical stability).

The sets come from a :class:`~rtctl.certify.sets.FeasibilitySets` cache in either reading
(``exact``: the controller's own feasible set; ``thesis``: fig. 3.1 with lemma 3.2.1's free
held input); the certificate records which. A failed test also carries the size of its
violating set and a simulation check of it (:mod:`rtctl.certify.violation`): a test that fails
only on a negligible sliver says so (``fails_only_on_sliver``) and stays failed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from rtctl.certify.held_input import free_moves, lti_feasible
from rtctl.certify.sets import (
    MAX_ITER,
    ConstrainedSystem,
    FeasibilitySets,
    Progress,
    reach_set,
)
from rtctl.certify.violation import ViolationReport, assess_violation
from rtctl.errors import ModelError, SolverError
from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import regiondiff

__all__ = ["Certificate", "Counterexample", "assess_lti_violation", "persistent_feasibility", "subset_counterexample"]

#: A left-side point counts as outside X_F when it violates a facet by more than this distance.
VIOLATION_TOL: float = 1e-6


@dataclass(frozen=True)
class Counterexample:
    """A reachable successor state where the MPC is infeasible.

    ``x_next`` ∈ R̃(X̃_F) ∩ X̃_F(Nu-1, N2-1) but ``x_next`` ∉ X̃_F(Nu, N2) (distance
    ``violation`` outside facet ``facet``). ``x`` ∈ X̃_F(Nu, N2), ``u`` ∈ U, ``w`` ∈ W with
    x_next = A x + B u + E w (``w`` None for nominal systems); ``x``/``u`` are None if the
    predecessor LP failed numerically.
    """

    x_next: np.ndarray
    violation: float
    facet: int
    x: np.ndarray | None = None
    u: np.ndarray | None = None
    w: np.ndarray | None = None

    def as_dict(self) -> dict:
        def lst(v):
            return None if v is None else [float(a) for a in np.ravel(v)]

        return {
            "x_next": lst(self.x_next),
            "violation": float(self.violation),
            "x": lst(self.x),
            "u": lst(self.u),
            "w": lst(self.w),
        }


@dataclass(frozen=True)
class Certificate:
    """Outcome of a persistent-feasibility test.

    ``kind``: "persistent" or "robust-persistent"; ``test``: which result was applied.
    ``certified_set`` is X̃_F(X, Nu, N2) when ``certified`` (None otherwise);
    ``feasibility_set`` is X̃_F(X, Nu, N2) whenever it was computed. ``volumes`` holds the
    volumes (in the units of the state) of "X", "X_F", "X_F_next" (X̃_F(Nu-1, N2-1)),
    "reach" and "lhs"; ``indices`` the determinedness indices that were asked for
    ("i_L", "i_K"; None when not finitely determined within the cap).
    """

    kind: str
    Nu: int
    N2: int
    certified: bool
    reason: str
    test: str
    volumes: dict = field(default_factory=dict)
    indices: dict = field(default_factory=dict)
    certified_set: Polytope | None = None
    feasibility_set: Polytope | None = None
    next_set: Polytope | None = None
    lhs: Polytope | None = None
    counterexample: Counterexample | None = None
    state_names: tuple[str, ...] = ()
    reading: str = "exact"
    violation: ViolationReport | None = None

    @property
    def horizons(self) -> tuple[int, int]:
        return (self.Nu, self.N2)

    @property
    def fails_only_on_sliver(self) -> bool:
        """Failed, but only on a negligible violating set with no simulated counterexample."""
        return bool(not self.certified and self.violation is not None and self.violation.fails_only_on_sliver)

    def summary(self) -> dict:
        """JSON-serialisable summary (no polytopes)."""
        return {
            "kind": self.kind,
            "test": self.test,
            "horizons": {"Nu": self.Nu, "N2": self.N2},
            "certified": self.certified,
            "reason": self.reason,
            "volumes": {k: _num(v) for k, v in self.volumes.items()},
            "indices": dict(self.indices),
            "state_names": list(self.state_names),
            "counterexample": None if self.counterexample is None else self.counterexample.as_dict(),
            "reading": self.reading,
            "violation": None if self.violation is None else self.violation.as_dict(),
            "fails_only_on_sliver": self.fails_only_on_sliver,
        }


def _num(v: float) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def _lp_max(d: np.ndarray, P: Polytope) -> tuple[float, np.ndarray | None]:
    res = linprog(-d, A_ub=P.A if len(P.b) else None, b_ub=P.b if len(P.b) else None,
                  A_eq=P.Ae if len(P.be) else None, b_eq=P.be if len(P.be) else None,
                  bounds=(None, None), method="highs")
    if res.status == 0:
        return -float(res.fun), np.asarray(res.x)
    if res.status == 3:
        return math.inf, None
    if res.status == 2:
        return -math.inf, None
    raise SolverError(f"HiGHS LP failed (status {res.status}): {res.message}")


def subset_counterexample(P: Polytope, Q: Polytope, tol: float = VIOLATION_TOL) -> tuple[np.ndarray, float, int] | None:
    """A point of P outside Q, or None when P ⊆ Q (within ``tol``).

    One LP per facet a x ≤ b of Q: the maximiser of a x over P violating the most is taken,
    then moved toward P's Chebyshev centre until it violates by half the maximum, so that it
    lies in the relative interior of P (robust to round-off) and still outside Q.
    Returns (point, violation distance, facet index of Q).
    """
    if P.dim != Q.dim:
        raise ModelError(f"dimension mismatch {P.dim} vs {Q.dim}")
    if P.is_empty():
        return None
    rows = np.vstack([Q.A, Q.Ae, -Q.Ae])
    rhs = np.r_[Q.b, Q.be, -Q.be]
    if Q.is_empty():
        c, _ = P.chebyshev_ball(relative=True)
        return c, math.inf, -1
    best = (0.0, None, -1)
    for j, (a, b) in enumerate(zip(rows, rhs)):
        h, x = _lp_max(a, P)
        if h == math.inf:
            # P unbounded in a direction Q is bounded in: any far point works
            x = P.chebyshev_ball(relative=True)[0]
            return x, math.inf, j
        if h - b > best[0]:
            best = (h - b, x, j)
    viol, x, j = best
    if x is None or viol <= tol:
        return None
    c, _ = P.chebyshev_ball(relative=True)
    v0 = float(rows[j] @ c - rhs[j])
    s = 1.0 if viol - v0 <= 0 else min(1.0, (0.5 * viol - v0) / (viol - v0))
    s = max(s, 0.0)
    pt = c + s * (x - c)
    return pt, float(rows[j] @ pt - rhs[j]), j


def _predecessor(sys: ConstrainedSystem, XF: Polytope, x_next: np.ndarray):
    """(x, u, w) with x ∈ XF, u ∈ U, w ∈ W and A x + B u + E w = x_next, or None.

    One LP that maximises the common slack t of the (unit-norm) rows of XF, U and W, so the
    predecessor sits as deep inside the sets as the dynamics allow.
    """
    n, m = sys.n, sys.m
    q = 0 if sys.W is None else sys.W.dim
    nv = n + m + q + 1  # last variable: slack t
    blocks_ub, rhs_ub, blocks_eq, rhs_eq = [], [], [], []

    def place(P: Polytope, start: int):
        k = P.dim
        if len(P.b):
            M = np.zeros((len(P.b), nv))
            M[:, start:start + k] = P.A
            M[:, -1] = 1.0
            blocks_ub.append(M)
            rhs_ub.append(P.b)
        if len(P.be):
            M = np.zeros((len(P.be), nv))
            M[:, start:start + k] = P.Ae
            blocks_eq.append(M)
            rhs_eq.append(P.be)

    place(XF, 0)
    place(sys.U, n)
    if q:
        place(sys.W, n + m)
    dyn = np.hstack([sys.A, sys.B] + ([sys.E] if q else []) + [np.zeros((n, 1))])
    blocks_eq.append(dyn)
    rhs_eq.append(np.asarray(x_next, dtype=float))
    c = np.zeros(nv)
    c[-1] = -1.0
    res = linprog(c, A_ub=np.vstack(blocks_ub), b_ub=np.concatenate(rhs_ub),
                  A_eq=np.vstack(blocks_eq), b_eq=np.concatenate(rhs_eq),
                  bounds=[(None, None)] * (nv - 1) + [(None, 1.0)], method="highs")
    if res.status != 0 or res.x[-1] < -1e-9:
        return None
    z = res.x
    return z[:n], z[n:n + m], (z[n + m:n + m + q] if q else None)


def persistent_feasibility(
    sys: ConstrainedSystem,
    Nu: int,
    N2: int,
    *,
    sets: FeasibilitySets | None = None,
    compute_indices: bool = False,
    max_iter: int = MAX_ITER,
    progress: Progress | None = None,
    kind: str | None = None,
    assess: bool = True,
) -> Certificate:
    """Test (robust) persistent feasibility of the MPC with horizons Nu, N2 (theorem 3.3.6).

    For Nu = 1 this is corollary 3.3.2 (the middle set is L̃_{N2-1}). ``sets`` lets several
    tests share cached sets. With ``compute_indices`` the determinedness indices i_L* (tunnel
    sets) and i_K* (K̃_i(X, L̃_∞)) are computed too (capped at ``max_iter``). ``kind``
    overrides the label (e.g. "robust-persistent" when an output disturbance was absorbed in
    X by lemma 3.3.1, which leaves the dynamics nominal).
    """
    if int(Nu) != Nu or int(N2) != N2 or Nu < 1 or N2 < Nu:
        raise ModelError(f"horizons must satisfy 1 <= Nu <= N2, got Nu = {Nu}, N2 = {N2}")
    Nu, N2 = int(Nu), int(N2)
    if kind is None:
        kind = "robust-persistent" if sys.robust else "persistent"
    test = "corollary 3.3.2" if Nu == 1 else "theorem 3.3.6"
    names = tuple(sys.state_names)

    reading = sets.reading.value if sets is not None else "exact"

    def refuse(reason: str, **kw) -> Certificate:
        return Certificate(kind, Nu, N2, False, reason, test, state_names=names, reading=reading, **kw)

    if sys.X.is_empty():
        return refuse("the state constraint set X is empty")
    if not sys.X.is_bounded():
        return refuse(
            "the state constraint set X is unbounded (bound every output and input of the state): "
            "persistent feasibility would not imply bounded trajectories (proposition 3.3.1)"
        )
    if sys.U.is_empty():
        return refuse("the input constraint set U is empty")
    if not sys.U.is_bounded():
        return refuse("the input constraint set U is unbounded")
    F = sets if sets is not None else FeasibilitySets(sys, progress=progress, max_iter=max_iter)
    if F.sys is not sys:
        raise ModelError("the FeasibilitySets cache belongs to another system")
    indices: dict = {}
    if compute_indices:
        seq = F.tunnel_sequence(max_iter)
        indices["i_L"] = seq.index
        if seq.converged:
            kseq = F.controllable_to_tunnel_limit(max_iter)
            indices["i_K"] = kseq.index
        else:
            indices["i_K"] = None
    XF = F.feasibility(Nu, N2)
    volumes = {"X": sys.X.volume()}
    if XF.is_empty():
        volumes["X_F"] = 0.0
        return refuse("the feasibility set X_F(X, Nu, N2) is empty: the MPC is infeasible everywhere",
                      volumes=volumes, indices=indices, feasibility_set=XF)
    XFn = F.feasibility(Nu - 1, N2 - 1)
    R = reach_set(sys, XF)
    lhs = (R & XFn).remove_redundancy()
    volumes.update({"X_F": XF.volume(), "X_F_next": XFn.volume(), "reach": R.volume(), "lhs": lhs.volume()})
    cx = subset_counterexample(lhs, XF)
    if cx is None:
        return Certificate(kind, Nu, N2, True,
                           f"R(X_F({Nu},{N2})) ∩ X_F({Nu - 1},{N2 - 1}) ⊆ X_F({Nu},{N2}) ({test})",
                           test, volumes, indices, XF, XF, XFn, lhs, None, names, reading)
    pt, viol, facet = cx
    pred = _predecessor(sys, XF, pt)
    ce = Counterexample(pt, viol, facet, *(pred if pred is not None else (None, None, None)))
    report = assess_lti_violation(sys, F, Nu, N2, lhs, XF, extra=(pt,)) if assess else None
    return Certificate(kind, Nu, N2, False,
                       f"subset test failed: a reachable successor state lies {viol:.3g} outside X_F({Nu},{N2})",
                       test, volumes, indices, None, XF, XFn, lhs, ce, names, reading, report)


def assess_lti_violation(sys: ConstrainedSystem, F: FeasibilitySets, Nu: int, N2: int, lhs: Polytope,
                         XF: Polytope, *, extra=()) -> ViolationReport:
    """Size of lhs minus X_F and its held-input simulation (:mod:`rtctl.certify.violation`).

    A sampled x_next survives when the predecessor LP finds x ∈ X_F, u ∈ U with
    A x + B u = x_next, the tail X_F(Nu−1, N2−1) is feasible from x_next and X_F(Nu, N2) is
    not, both decided by :func:`~rtctl.certify.held_input.lti_feasible` with the constraints
    relaxed by the report's ``simulation_tol``. Robust systems (additive W) have no single
    simulated trajectory: their report has no simulation check.
    """
    pieces = [(P, None) for P in regiondiff(lhs, [XF])]
    XF_radius = float(XF.chebyshev_ball()[1])
    if sys.robust:
        return assess_violation(pieces, XF.volume(), XF_radius, None)
    q, q_tail = free_moves(Nu, N2, F.reading), free_moves(Nu - 1, N2 - 1, F.reading)

    def survives(x_next: np.ndarray, _ctx, tol: float) -> bool:
        if _predecessor(sys, XF, x_next) is None:
            return False
        tail = lti_feasible(sys.A, sys.B, sys.X, sys.U, x_next, q_tail, N2 - 1, S=sys.u_memory, tol=tol)
        return tail and not lti_feasible(sys.A, sys.B, sys.X, sys.U, x_next, q, N2, S=sys.u_memory, tol=tol)

    return assess_violation(pieces, XF.volume(), XF_radius, survives, extra_points=[(p, None) for p in extra])
