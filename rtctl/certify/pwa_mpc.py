"""Explicit PWA MPC (thesis algorithm 7, section 5.4). What is implemented is *mode-sequence
enumeration*, not the dynamic programming recursion of [86] (Borrelli, Baotić, Bemporad, Morari 2005):

1. enumerate, depth first, the mode sequences σ = (σ_0 .. σ_{N2-1}) for which the set of
   (x, U) with every predicted state-input pair [x(t+k); u(t+k)] ∈ χ_{σ_k}, the mode
   constraints, x(t+k) ∈ X (k = 0..N2) and u ∈ U is full-dimensional (prefixes that are
   already infeasible are pruned with one LP each);
2. for each sequence solve one mp-QP (theorem 2.4.3, :func:`rtctl.control.explicit.mpqp.solve_mpqp`)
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
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from rtctl.certify.pwa_system import PWASystem, full_dimensional
from rtctl.certify.recursive import AffineMap, ClosedLoopPiece, InvariantOptions, InvariantSubsetResult, invariant_subset
from rtctl.errors import ModelError, SolverError
from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import PolytopeUnion, regiondiff

__all__ = [
    "ExplicitPWAController",
    "PWACandidate",
    "PWACell",
    "PWAMPCConfig",
    "enumerate_mode_sequences",
    "explicit_pwa_mpc",
    "pwa_invariant_subset",
    "sequence_qp",
]

Progress = Callable[[str], None]


def _quiet(_msg: str) -> None:
    return None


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
    """The mp-QP of one mode sequence, as ``rtctl.control.explicit.mpqp.MPQPProblem`` (θ = x(t)).

    ½U'ΦU + U'(Ωx + ω) + x'Ψx + ψ'x + c  s.t.  ΞU <= f + Πx, x ∈ X (the θ set).
    """
    from rtctl.control.explicit.mpqp import MPQPProblem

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
        return not full_dimensional(P, self.r_min)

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
    from rtctl.control.explicit.mpqp import MPQPOptions, ParameterSetError, solve_mpqp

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
