"""Multi-parametric QP: the explicit MPC law of thesis section 2.4.2 (theorem 2.4.3).

    U*(θ) = argmin_U ½U'ΦU + U'(Ωθ + ω)   s.t.  ΞU ≤ f + Πθ,   θ ∈ Θ

For an active set A with linearly independent rows Ξ_A (eq. 2.42–2.44)

    μ_A(θ) = Sθ + v,    S = -(Ξ_A Φ⁻¹ Ξ_A')⁻¹(Π_A + Ξ_A Φ⁻¹ Ω),
                        v = -(Ξ_A Φ⁻¹ Ξ_A')⁻¹(f_A + Ξ_A Φ⁻¹ ω)
    U*(θ) = Fθ + G,     F = -Φ⁻¹(Ω + Ξ_A'S),   G = -Φ⁻¹(ω + Ξ_A'v)

valid on the critical region (eq. 2.45/2.50) CR_A = {θ ∈ Θ | Ξ(Fθ+G) ≤ f + Πθ, Sθ + v ≥ 0}.
(ω is the constant linear cost term a fixed set-point produces; the thesis has ω = 0.)

Exploration (the procedure after theorem 2.4.3, step 7 "explore the neighbouring critical
regions"): start from the Chebyshev centre of X_F; for every facet of every region that is
not on the boundary of X_F, step a small distance across the facet, find the region there —
first by the active-set change the facet implies (a primal facet adds its constraint, a dual
facet drops it), otherwise by solving the QP and reading off its active set — and subtract
the found neighbour from the facet, repeating on what is left until the facet is covered.
Covering each facet by its neighbours (instead of one step per facet) keeps the exploration
complete when regions do not meet facet-to-facet. Degenerate points (more active constraints
than LICQ allows, weakly active constraints) are resolved by trying the linearly independent
subsets of the active set that contain the strictly active constraints and keeping the one
whose region is full-dimensional and contains the point; failing that the point is
perturbed. At the end the region volumes are summed and compared with the volume of X_F
(computed separately as a projection): a mismatch (gap or overlap) is repaired by seeding
from uncovered sample points, and raises ``MPQPError`` if it cannot be repaired — a partial
table is never returned.
"""

from __future__ import annotations

import itertools
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.linalg as sla
from scipy.optimize import nnls
from scipy.spatial import ConvexHull, QhullError

from rtctl.geometry.polytope import Polytope
from rtctl.control.qp import ActiveSetQP
from rtctl.errors import ModelError, SolverError


class MPQPError(SolverError):
    """The mp-QP could not be solved completely (the message says why)."""


class RegionBudgetExceeded(MPQPError):
    """The explicit solution needs more critical regions than ``max_regions`` allows."""


class ParameterSetError(ModelError):
    """The parameter set Θ or the feasible set X_F is empty, unbounded or has no interior."""


@dataclass(frozen=True)
class MPQPProblem:
    """The mp-QP data; ``Psi, psi, c`` complete the cost for the optimal-value function."""

    Phi: np.ndarray
    Omega: np.ndarray
    omega: np.ndarray
    Xi: np.ndarray
    f: np.ndarray
    Pi: np.ndarray
    theta_set: Polytope
    Psi: np.ndarray | None = None
    psi: np.ndarray | None = None
    c: float = 0.0
    row_labels: tuple[str, ...] = ()

    def __post_init__(self):
        Phi = np.atleast_2d(np.asarray(self.Phi, dtype=float))
        nu = Phi.shape[0]
        Xi = np.asarray(self.Xi, dtype=float).reshape(-1, nu)
        m = Xi.shape[0]
        p = self.theta_set.dim
        Omega = np.asarray(self.Omega, dtype=float).reshape(nu, p)
        omega = np.asarray(self.omega, dtype=float).reshape(nu)
        f = np.asarray(self.f, dtype=float).reshape(m)
        Pi = np.asarray(self.Pi, dtype=float).reshape(m, p)
        for name, arr in (("Phi", Phi), ("Omega", Omega), ("omega", omega), ("Xi", Xi), ("f", f), ("Pi", Pi)):
            if not np.all(np.isfinite(arr)):
                raise ModelError(f"mp-QP data {name} has non-finite entries")
        if not np.allclose(Phi, Phi.T, atol=1e-12 * max(1.0, np.abs(Phi).max())):
            raise ModelError("mp-QP Hessian Phi must be symmetric")
        Psi = np.zeros((p, p)) if self.Psi is None else np.asarray(self.Psi, dtype=float).reshape(p, p)
        psi = np.zeros(p) if self.psi is None else np.asarray(self.psi, dtype=float).reshape(p)
        for k, v in (("Phi", Phi), ("Omega", Omega), ("omega", omega), ("Xi", Xi), ("f", f), ("Pi", Pi), ("Psi", Psi), ("psi", psi)):
            object.__setattr__(self, k, v)
        labels = tuple(self.row_labels) or tuple(f"row {i}" for i in range(m))
        if len(labels) != m:
            raise ModelError(f"row_labels has {len(labels)} entries for {m} constraint rows")
        object.__setattr__(self, "row_labels", labels)

    @property
    def n_u(self) -> int:
        return self.Phi.shape[0]

    @property
    def n_theta(self) -> int:
        return self.theta_set.dim

    @classmethod
    def from_condensed(cls, cqp, theta_set: Polytope) -> "MPQPProblem":
        """From a ``rtctl.control.linear.ssmpc.CondensedQP`` and a parameter set Θ."""
        if theta_set.dim != cqp.n_params:
            raise ModelError(
                f"parameter set has dimension {theta_set.dim}, the QP has {cqp.n_params} parameters "
                f"({', '.join(cqp.layout.names)})"
            )
        return cls(cqp.Phi, cqp.Omega, cqp.omega, cqp.Xi, cqp.f, cqp.Pi, theta_set, cqp.Psi, cqp.psi, cqp.c, cqp.row_labels)


@dataclass(frozen=True)
class MPQPOptions:
    """Tolerances are relative to the diameter of Θ (its bounding-box diagonal)."""

    max_regions: int = 5000
    step: float = 1e-5  # facet step distance
    min_radius: float = 1e-9  # Chebyshev radius below which a set counts as lower-dimensional
    point_tol: float = 1e-9  # membership tolerance when locating points
    verify: bool = True  # compare Σ vol(regions) with vol(X_F), repair gaps from samples
    volume_rtol: float = 1e-6
    repair_samples: int = 4000
    max_repair_rounds: int = 3
    max_subset_size: int = 12  # LICQ repair: largest degenerate active set searched exhaustively
    max_pieces_per_facet: int = 200  # facet pieces (neighbour subtraction) before handing over to verification

    def __post_init__(self):
        if int(self.max_regions) != self.max_regions or self.max_regions < 1:
            raise ModelError(f"max_regions must be a positive integer, got {self.max_regions}")
        for k in ("step", "min_radius", "point_tol", "volume_rtol"):
            v = getattr(self, k)
            if not (v > 0 and math.isfinite(v)):
                raise ModelError(f"mp-QP option {k} must be > 0, got {v}")


@dataclass(frozen=True)
class MPQPProgress:
    regions: int
    queue: int
    qp_solves: int
    elapsed_s: float
    phase: str = "explore"

    def __str__(self) -> str:
        return (
            f"mp-QP {self.phase}: {self.regions} regions, {self.queue} facet pieces queued, "
            f"{self.qp_solves} QP solves, {self.elapsed_s:.1f} s"
        )


@dataclass
class CriticalRegion:
    """One piece of the explicit law: U*(θ) = Fθ + G on {θ | Aθ ≤ b} (irredundant, unit rows)."""

    A: np.ndarray
    b: np.ndarray
    F: np.ndarray
    G: np.ndarray
    active: tuple[int, ...]  # indices into MPQPProblem rows
    S: np.ndarray  # multipliers of the active rows μ = Sθ + v
    v: np.ndarray
    facet_labels: list[list[tuple[str, int]]]  # per row of A: ("primal"|"dual"|"theta", index)
    centre: np.ndarray
    radius: float
    Q: np.ndarray = field(default=None)  # optimal cost J*(θ) = θ'Qθ + q'θ + r
    q: np.ndarray = field(default=None)
    r: float = 0.0

    @property
    def polytope(self) -> Polytope:
        return Polytope(self.A, self.b)

    def law(self, theta: np.ndarray) -> np.ndarray:
        return self.F @ theta + self.G


@dataclass
class MPQPSolution:
    problem: MPQPProblem
    regions: list[CriticalRegion]
    feasible_set: Polytope  # X_F (projection of the lifted feasible set)
    theta_set: Polytope  # Θ intersected with the constraints on θ alone
    stats: dict

    @property
    def n_regions(self) -> int:
        return len(self.regions)


class _Locator:
    """Growing stack of region H-reps for vectorised point location during exploration."""

    def __init__(self, p: int):
        self.p = p
        self.A = np.zeros((0, p))
        self.b = np.zeros(0)
        self.owner = np.zeros(0, dtype=int)
        self._parts: list[tuple[np.ndarray, np.ndarray, int]] = []

    def add(self, A: np.ndarray, b: np.ndarray, idx: int) -> None:
        self._parts.append((A, b, idx))

    def _flush(self) -> None:
        if self._parts:
            self.A = np.vstack([self.A] + [a for a, _, _ in self._parts])
            self.b = np.concatenate([self.b] + [b for _, b, _ in self._parts])
            self.owner = np.concatenate([self.owner] + [np.full(len(b), i) for _, b, i in self._parts])
            self._parts = []

    def locate(self, theta: np.ndarray, tol: float) -> int:
        """Index of a region containing θ (within tol), or -1."""
        self._flush()
        if not len(self.b):
            return -1
        viol = self.A @ theta - self.b > tol
        bad = np.zeros(self.owner.max() + 1, dtype=bool)
        np.logical_or.at(bad, self.owner, viol)
        present = np.zeros_like(bad)
        present[self.owner] = True
        ok = np.flatnonzero(present & ~bad)
        return int(ok[0]) if ok.size else -1


def _volume(P: Polytope) -> float:
    """Volume; when Qhull's exact merging fails on a nearly degenerate vertex set (seen in
    6-D), retry with joggled input, whose relative error is ~1e-11."""
    try:
        return P.volume()
    except (QhullError, SolverError):
        return float(ConvexHull(P.vertices, qhull_options="QJ").volume)


def solve_mpqp(
    problem: MPQPProblem,
    options: MPQPOptions | None = None,
    progress: Callable[[MPQPProgress], None] | None = None,
) -> MPQPSolution:
    """Explicit solution of ``problem`` over its parameter set (see the module docstring).

    Raises ``ParameterSetError`` for an empty/unbounded/flat Θ or X_F,
    ``RegionBudgetExceeded`` when more than ``options.max_regions`` regions are needed and
    ``MPQPError`` when the regions cannot be shown to cover X_F.
    """
    return _Explorer(problem, options or MPQPOptions(), progress).run()


class _Explorer:
    def __init__(self, prob: MPQPProblem, opt: MPQPOptions, progress):
        self.t0 = time.perf_counter()
        self.prob = prob
        self.opt = opt
        self.progress = progress
        self.p = prob.n_theta
        self.nu = prob.n_u
        Theta = prob.theta_set
        if Theta.is_empty():
            raise ParameterSetError("the parameter set Θ is empty")
        if not Theta.is_bounded():
            raise ParameterSetError(
                "the parameter set Θ is unbounded: give a bounded box or polytope for every parameter"
            )
        if not Theta.is_full_dimensional():
            raise ParameterSetError(
                f"the parameter set Θ has no interior (affine dimension {Theta.affine_dim()} < {self.p}): "
                "fix constant parameters in the problem instead of in Θ"
            )
        lo, hi = Theta.bounding_box()
        self.scale = float(np.linalg.norm(hi - lo))
        try:
            self.chol = sla.cho_factor(prob.Phi, lower=True)
        except np.linalg.LinAlgError:
            raise ModelError("mp-QP Hessian Phi is not positive definite (add a control penalty)") from None
        # constraints on θ alone go into the parameter set
        zero = np.all(prob.Xi == 0.0, axis=1)
        th_rows = np.flatnonzero(zero)
        Th = Theta
        if th_rows.size:
            Th = Theta & Polytope(-prob.Pi[th_rows], prob.f[th_rows])
        if Th.is_empty():
            raise ParameterSetError(
                "X_F is empty: the constraints on the parameters alone ("
                + ", ".join(prob.row_labels[i] for i in th_rows[:6])
                + ("..." if th_rows.size > 6 else "")
                + ") exclude every point of Θ"
            )
        self.Theta = Th.remove_redundancy()
        # the QP rows: unit-norm in U, duplicates (same Ξ, f, Π) removed
        q_rows = np.flatnonzero(~zero)
        nrm = np.linalg.norm(prob.Xi[q_rows], axis=1)
        Xi = prob.Xi[q_rows] / nrm[:, None]
        f = prob.f[q_rows] / nrm
        Pi = prob.Pi[q_rows] / nrm[:, None]
        key = np.hstack([Xi, f[:, None], Pi])
        keep: list[int] = []
        for i in range(len(q_rows)):
            if not any(np.max(np.abs(key[i] - key[j])) <= 1e-12 * (1 + np.abs(key[i]).max()) for j in keep):
                keep.append(i)
        keep_arr = np.array(keep, dtype=int)
        self.orig = q_rows[keep_arr]  # reduced row -> problem row
        self.Xi, self.f, self.Pi = Xi[keep_arr], f[keep_arr], Pi[keep_arr]
        self.m = len(keep_arr)
        self.HiXt = sla.cho_solve(self.chol, self.Xi.T) if self.m else np.zeros((self.nu, 0))
        self.HiOm = sla.cho_solve(self.chol, prob.Omega)
        self.Hiom = sla.cho_solve(self.chol, prob.omega)
        self.thA, self.thb = self.Theta.A, self.Theta.b
        self.regions: list[CriticalRegion] = []
        self.keys: dict[tuple[int, ...], int] = {}
        self.loc = _Locator(self.p)
        self.qp = ActiveSetQP(max_iter=500, tol=1e-11)
        self.n_qp = 0
        self.n_hint_hits = 0
        self.n_degenerate = 0
        self.queue: deque = deque()
        self.unresolved: list[np.ndarray] = []
        self.pieces: dict[tuple[int, int], int] = {}
        self.XF: Polytope = None  # set in run()

    # -- geometry helpers -----------------------------------------------------------------
    @property
    def r_min(self) -> float:
        return self.opt.min_radius * self.scale

    @property
    def ptol(self) -> float:
        return self.opt.point_tol * self.scale

    def _feasible_set(self) -> Polytope:
        """X_F = projection onto θ of {(θ, U) | ΞU - Πθ ≤ f, θ ∈ Θ'}."""
        p, nu = self.p, self.nu
        A = np.vstack([np.hstack([-self.Pi, self.Xi]), np.hstack([self.thA, np.zeros((len(self.thb), nu))])])
        b = np.concatenate([self.f, self.thb])
        lifted = Polytope(A, b)
        if lifted.is_empty():
            raise ParameterSetError("X_F is empty: no parameter in Θ admits a feasible input sequence")
        # eliminating one or two inputs by Fourier-Motzkin is far cheaper than enumerating the
        # vertices of the lifted set (0.02 s against 112 s for the 6-D clutch-fill case); with
        # more inputs FM blows up (48 s against 0.13 s for 4 inputs, 25 rows) and the vertex
        # method is used; either falls back to the other if it fails
        order = ("fourier", "vertex") if nu <= 2 else ("vertex", "fourier")
        XF, err = None, None
        for method in order:
            try:
                XF = lifted.project(range(p), method=method).remove_redundancy()
                break
            except (SolverError, ValueError, QhullError) as exc:  # numerical trouble in one engine
                err = exc
        if XF is None:
            raise MPQPError(f"could not project the lifted feasible set onto θ: {err}") from err
        if XF.is_empty():
            raise ParameterSetError("X_F is empty: no parameter in Θ admits a feasible input sequence")
        if not XF.is_full_dimensional():
            raise ParameterSetError(
                f"X_F has no interior (affine dimension {XF.affine_dim()} < {p}): the constraints leave "
                "a lower-dimensional feasible set"
            )
        return XF

    # -- regions ----------------------------------------------------------------------------
    def _region(self, act: tuple[int, ...], theta: np.ndarray | None) -> CriticalRegion | None:
        """Critical region of active set ``act`` (theorem 2.4.3), or None if it is not a
        full-dimensional region containing ``theta`` (when given)."""
        p, nu = self.p, self.nu
        A_ = list(act)
        if A_:
            Xa = self.Xi[A_]
            if np.linalg.matrix_rank(Xa, tol=1e-10) < len(A_):
                return None  # LICQ fails
            Mm = Xa @ self.HiXt[:, A_]
            try:
                lu = sla.lu_factor(Mm)
            except (np.linalg.LinAlgError, ValueError):
                return None
            S = -sla.lu_solve(lu, self.Pi[A_] + Xa @ self.HiOm)
            v = -sla.lu_solve(lu, self.f[A_] + Xa @ self.Hiom)
            F = -(self.HiOm + self.HiXt[:, A_] @ S)
            G = -(self.Hiom + self.HiXt[:, A_] @ v)
        else:
            S, v = np.zeros((0, p)), np.zeros(0)
            F, G = -self.HiOm, -self.Hiom
        inact = np.setdiff1d(np.arange(self.m), A_)
        H = np.vstack([self.Xi[inact] @ F - self.Pi[inact], -S, self.thA])
        k = np.concatenate([self.f[inact] - self.Xi[inact] @ G, v, self.thb])
        labels = [("primal", int(i)) for i in inact] + [("dual", int(i)) for i in A_] + [
            ("theta", j) for j in range(len(self.thb))
        ]
        nrm = np.linalg.norm(H, axis=1)
        zero = nrm <= 1e-12 * max(1.0, np.abs(H).max(initial=0.0))
        if np.any(k[zero] < -self.ptol):
            return None
        H, k = H[~zero] / nrm[~zero, None], k[~zero] / nrm[~zero]
        labels = [lab for lab, z in zip(labels, zero) if not z]
        if theta is not None and np.max(H @ theta - k) > self.ptol:
            return None
        P = Polytope(H, k)
        if P.is_empty() or not P.is_full_dimensional():
            return None
        Pr = P.remove_redundancy()
        centre, radius = Pr.chebyshev_ball()
        if not (radius > self.r_min):
            return None
        Ar, br = np.array(Pr.A), np.array(Pr.b)
        facet_labels = []
        for a, beta in zip(Ar, br):
            hit = np.flatnonzero((np.abs(H - a).max(axis=1) <= 1e-7) & (np.abs(k - beta) <= 1e-7 * max(1.0, abs(beta))))
            facet_labels.append([labels[i] for i in hit])
        reg = CriticalRegion(Ar, br, F, G, tuple(sorted(A_)), S, v, facet_labels, centre, float(radius))
        self._cost(reg)
        return reg

    def _cost(self, reg: CriticalRegion) -> None:
        pr = self.prob
        F, G = reg.F, reg.G
        Q = 0.5 * F.T @ pr.Phi @ F + F.T @ pr.Omega + pr.Psi
        reg.Q = 0.5 * (Q + Q.T)
        reg.q = F.T @ pr.Phi @ G + F.T @ pr.omega + pr.Omega.T @ G + pr.psi
        reg.r = float(0.5 * G @ pr.Phi @ G + G @ pr.omega + pr.c)

    def _add(self, reg: CriticalRegion) -> int:
        key = reg.active
        if key in self.keys:
            return self.keys[key]
        if len(self.regions) >= self.opt.max_regions:
            raise RegionBudgetExceeded(
                f"the explicit solution needs more than max_regions = {self.opt.max_regions} critical regions "
                f"({len(self.regions)} found, {len(self.queue)} facet pieces still unexplored): raise max_regions, "
                "shorten the control horizon or shrink the parameter set"
            )
        idx = len(self.regions)
        self.regions.append(reg)
        self.keys[key] = idx
        self.loc.add(reg.A, reg.b, idx)
        for j in range(len(reg.b)):
            self.queue.append((idx, j, None))
        if self.progress is not None:
            self.progress(MPQPProgress(len(self.regions), len(self.queue), self.n_qp, time.perf_counter() - self.t0))
        return idx

    def _solve_qp(self, theta: np.ndarray):
        self.n_qp += 1
        q = self.prob.Omega @ theta + self.prob.omega
        N = self.f + self.Pi @ theta
        res = self.qp.solve(self.prob.Phi, q, self.Xi, N)
        return res, q, N

    def _region_at(self, theta: np.ndarray, hint: tuple[int, ...] | None = None) -> CriticalRegion | None:
        """The full-dimensional critical region containing θ (None if θ is infeasible or
        the point is degenerate beyond repair)."""
        if hint is not None:
            reg = self._region(hint, theta)
            if reg is not None:
                self.n_hint_hits += 1
                return reg
        res, q, N = self._solve_qp(theta)
        if not res.ok:
            return None
        U = res.x
        slack = N - self.Xi @ U
        act0 = np.flatnonzero(slack <= 1e-9 * max(1.0, np.abs(N).max(initial=0.0)))
        g = self.prob.Phi @ U + q
        # multipliers on the active rows: Ξ_A0' μ = -g, μ ≥ 0 (NNLS picks independent support)
        if act0.size:
            mu, _ = nnls(self.Xi[act0].T, -g)
        else:
            mu = np.zeros(0)
        strong = tuple(int(i) for i, m_ in zip(act0, mu) if m_ > 1e-10)
        candidates = [strong]
        w = tuple(int(i) for i in np.asarray(res.active, dtype=int))
        if w and w != strong:
            candidates.append(tuple(sorted(w)))
        for cand in candidates:
            reg = self._region(cand, theta)
            if reg is not None:
                return reg
        # degenerate: LI subsets of the active rows containing the strongly active ones
        self.n_degenerate += 1
        rest = [int(i) for i in act0 if int(i) not in strong]
        if len(rest) <= self.opt.max_subset_size:
            for size in range(1, min(len(rest), self.nu - len(strong)) + 1):
                for extra in itertools.combinations(rest, size):
                    cand = tuple(sorted(strong + extra))
                    reg = self._region(cand, theta)
                    if reg is not None:
                        return reg
            # the strongly active set itself may be too large: drop members
            for size in range(len(strong) - 1, -1, -1):
                for sub in itertools.combinations(strong, size):
                    reg = self._region(tuple(sorted(sub)), theta)
                    if reg is not None:
                        return reg
        return None

    def _region_near(self, theta: np.ndarray, hint=None, rng=None) -> CriticalRegion | None:
        """_region_at with a few random perturbations for degenerate points."""
        reg = self._region_at(theta, hint)
        if reg is not None:
            return reg
        rng = rng or np.random.default_rng(0)
        for _ in range(6):
            th = theta + rng.normal(scale=10 * self.ptol, size=self.p)
            if np.max(self.thA @ th - self.thb) > 0:
                continue
            reg = self._region_at(th)
            if reg is not None and np.max(reg.A @ theta - reg.b) <= 100 * self.ptol:
                return reg
        return None

    # -- facet covering --------------------------------------------------------------------
    def _facet_task(self, ridx: int, j: int, piece: Polytope | None) -> None:
        reg = self.regions[ridx]
        a, beta = reg.A[j], reg.b[j]
        labels = reg.facet_labels[j]
        if any(kind == "theta" for kind, _ in labels):
            return  # on the boundary of Θ' (hence of X_F)
        if piece is None:
            if self.XF.support(a) <= beta + self.ptol:
                return  # the facet lies on the boundary of X_F
        if piece is None:
            others = np.delete(np.arange(len(reg.b)), j)
            piece = Polytope(reg.A[others], reg.b[others], a[None, :], [beta])
        centre, rad = piece.chebyshev_ball(relative=True)
        if not np.all(np.isfinite(centre)) or rad <= self.r_min:
            return
        hint = None
        if len(labels) == 1:
            kind, i = labels[0]
            if kind == "primal":
                hint = tuple(sorted(reg.active + (i,)))
            elif kind == "dual":
                hint = tuple(x for x in reg.active if x != i)
        eps = min(self.opt.step * self.scale, 0.5 * rad)
        nb_idx = -1
        while eps > 10 * self.ptol:
            th = centre + eps * a
            idx = self.loc.locate(th, self.ptol)
            if idx < 0 or idx == ridx:
                if np.max(self.thA @ th - self.thb) > self.ptol:
                    return  # left Θ': boundary
                nreg = self._region_near(th, hint)
                if nreg is None:
                    eps *= 0.25  # infeasible or degenerate right here: come closer
                    hint = None
                    continue
                idx = self._add(nreg)
            nb = self.regions[idx]
            # a true neighbour contains the piece's centre and has this hyperplane as a facet
            # (reversed); a region meeting the facet only in a lower-dimensional set does not
            shares = np.any((np.abs(nb.A + a).max(axis=1) <= 1e-7) & (np.abs(nb.b + beta) <= 1e-7 * max(1.0, abs(beta))))
            if idx != ridx and shares and np.max(nb.A @ centre - nb.b) <= 1e3 * self.ptol:
                nb_idx = idx
                break
            eps *= 0.25  # the found region does not border the facet here: a thinner one lies between
        if nb_idx < 0:
            # no neighbour across this piece: either X_F's boundary or a gap left to verification
            if self.XF.contains(centre + 4 * self.ptol * a, tol=0.0):
                self.unresolved.append(centre + 4 * self.ptol * a)
            return
        # subtract the neighbour from the piece; queue what is left
        nb = self.regions[nb_idx]
        V = piece.vertices
        out = np.flatnonzero(np.max(V @ nb.A.T - nb.b, axis=0) > self.ptol)
        prev_A, prev_b = [], []
        for i in out:
            ai, bi = nb.A[i], nb.b[i]
            if abs(ai @ a) > 1 - 1e-9:
                continue  # parallel to the facet
            sub = Polytope(
                np.vstack([piece.A, -ai[None, :]] + ([np.array(prev_A)] if prev_A else [])),
                np.concatenate([piece.b, [-bi]] + ([np.array(prev_b)] if prev_b else [])),
                piece.Ae,
                piece.be,
            )
            prev_A.append(ai)
            prev_b.append(bi)
            if sub.is_empty():
                continue
            _, r = sub.chebyshev_ball(relative=True)
            if r > self.r_min:
                n_pieces = self.pieces.get((ridx, j), 0) + 1
                self.pieces[(ridx, j)] = n_pieces
                if n_pieces > self.opt.max_pieces_per_facet:
                    # pathological splitting: leave it to the coverage check
                    self.unresolved.append(sub.chebyshev_ball(relative=True)[0] + 4 * self.ptol * a)
                    continue
                self.queue.append((ridx, j, sub.remove_redundancy()))

    def _explore(self) -> None:
        while self.queue:
            ridx, j, piece = self.queue.popleft()
            self._facet_task(ridx, j, piece)

    def _seed(self, theta: np.ndarray) -> bool:
        if self.loc.locate(theta, self.ptol) >= 0:
            return False
        reg = self._region_near(theta)
        if reg is None:
            return False
        self._add(reg)
        return True

    # -- top level ---------------------------------------------------------------------------
    def run(self) -> MPQPSolution:
        opt = self.opt
        self.XF = self._feasible_set()
        theta0, _ = self.XF.chebyshev_ball()
        if not self._seed(theta0):
            raise MPQPError(f"no critical region found at the centre of X_F θ = {np.round(theta0, 6).tolist()}")
        self._explore()
        stats: dict = {}
        if opt.verify:
            rng = np.random.default_rng(12345)
            vol_xf = _volume(self.XF)
            for round_ in range(opt.max_repair_rounds + 1):
                vols = np.array([_volume(Polytope(r.A, r.b)) for r in self.regions])
                vol_sum = float(vols.sum())
                rel = (vol_xf - vol_sum) / vol_xf
                if abs(rel) <= opt.volume_rtol and not self.unresolved:
                    break
                if round_ == opt.max_repair_rounds:
                    raise MPQPError(
                        f"the {len(self.regions)} critical regions do not cover X_F: Σ vol(regions) = {vol_sum:.9g}, "
                        f"vol(X_F) = {vol_xf:.9g} (relative difference {rel:.3g}"
                        + (", overlapping regions" if rel < 0 else ", gaps")
                        + f"); {len(self.unresolved)} unresolved points"
                    )
                if self.progress is not None:
                    self.progress(MPQPProgress(len(self.regions), 0, self.n_qp, time.perf_counter() - self.t0, "repair"))
                seeds = list(self.unresolved)
                self.unresolved = []
                pts = self.XF.sample(opt.repair_samples, rng)
                seeds.extend(pts)
                for th in seeds:
                    if self._seed(th):
                        self._explore()
            stats.update(volume_XF=vol_xf, volume_regions=vol_sum, volume_rel_gap=rel)
        elif self.unresolved:
            raise MPQPError(
                f"{len(self.unresolved)} facet pieces inside X_F have no neighbouring region (first near "
                f"θ = {np.round(self.unresolved[0], 6).tolist()}); run with verify=True to repair from samples"
            )
        stats.update(
            n_regions=len(self.regions), qp_solves=self.n_qp, hint_hits=self.n_hint_hits,
            degenerate_points=self.n_degenerate, compile_time_s=time.perf_counter() - self.t0,
            removed_theta_rows=int(self.prob.Xi.shape[0] - self.m), qp_rows=self.m,
        )
        # report active sets in the caller's row numbering
        for reg in self.regions:
            reg.active = tuple(int(self.orig[i]) for i in reg.active)
            reg.facet_labels = [
                [(kind, int(self.orig[i]) if kind != "theta" else i) for kind, i in labs] for labs in reg.facet_labels
            ]
        if self.progress is not None:
            self.progress(MPQPProgress(len(self.regions), 0, self.n_qp, time.perf_counter() - self.t0, "done"))
        return MPQPSolution(self.prob, self.regions, self.XF, self.Theta, stats)
