"""QP backends for  min 0.5 x'Hx + f'x  s.t.  M x <= N  (EPSAC's δU problem, eq. 2.5–2.8).

Three independent solvers with one result type:

* ``solve_unconstrained``: x = -H^-1 f.
* ``ActiveSetQP``: the primal active-set iteration of thesis section 2.2, each working-set
  subproblem solved in closed form by eq. 2.7 (multipliers) and eq. 2.8 (solution).
* ``OSQPBackend``: OSQP set up once with the constant sparsity pattern, then only vectors
  (and, if they change, matrix values) are updated and warm started (osqp-python style).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from rtctl.errors import ModelError


class QPStatus(str, enum.Enum):
    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    FAILED = "failed"


@dataclass
class QPResult:
    x: np.ndarray
    status: QPStatus
    iterations: int = 0
    active: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    multipliers: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def ok(self) -> bool:
        return self.status is QPStatus.OPTIMAL


def check_hessian(H: np.ndarray, name: str = "H") -> np.ndarray:
    """Cholesky factor of H; raise ModelError when H is not positive definite."""
    try:
        return sla.cho_factor(H, lower=True, check_finite=True)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ModelError(
            f"QP Hessian {name} is not positive definite (rank-deficient G with no control penalty?): {exc}"
        ) from None


def solve_unconstrained(H: np.ndarray, f: np.ndarray) -> np.ndarray:
    return -sla.cho_solve(check_hessian(H), f)


class ActiveSetQP:
    """Primal active-set QP (thesis section 2.2, eq. 2.7–2.8).

    Start from a feasible point (the unconstrained optimum if feasible, else the previous
    solution if still feasible, else a phase-1 LP vertex); solve the equality-constrained QP
    on the working set with eq. 2.7/2.8; step to it or to the first blocking constraint;
    drop the constraint with the most negative multiplier; stop when all multipliers of the
    working set are non-negative and the point is feasible.
    """

    def __init__(self, max_iter: int = 200, tol: float = 1e-10):
        self.max_iter = max_iter
        self.tol = tol
        self._warm: np.ndarray | None = None
        self._warm_active: list[int] = []

    def solve(self, H: np.ndarray, f: np.ndarray, M: np.ndarray, N: np.ndarray) -> QPResult:
        if H.shape == (1, 1) and M.shape[0]:
            return self._solve_scalar(float(H[0, 0]), float(f[0]), M[:, 0], N)
        chol = check_hessian(H)
        Hinv_f = sla.cho_solve(chol, f)
        x_unc = -Hinv_f
        if M.shape[0] == 0 or np.all(M @ x_unc <= N + self.tol):
            self._warm, self._warm_active = x_unc, []
            return QPResult(x_unc, QPStatus.OPTIMAL, 0)
        x = self._feasible_start(M, N)
        if x is None:
            return QPResult(np.full(H.shape[0], np.nan), QPStatus.INFEASIBLE, 0)
        Hinv_Mt = sla.cho_solve(chol, M.T)  # H^-1 M', reused by every subproblem
        slack = N - M @ x
        W = [i for i in self._warm_active if i < slack.size and abs(slack[i]) <= 1e-9]
        W = self._independent(M, W)
        for it in range(1, self.max_iter + 1):
            if W:
                Mw = M[W]
                S = Mw @ Hinv_Mt[:, W]  # M_act H^-1 M_act'
                # eq. 2.7: multipliers of the working set (constraints held as equalities)
                lam = -np.linalg.solve(S, N[W] + Mw @ Hinv_f)
                # eq. 2.8: minimiser of the equality-constrained subproblem
                x_w = -(Hinv_f + Hinv_Mt[:, W] @ lam)
            else:
                lam = np.zeros(0)
                x_w = x_unc
            p = x_w - x
            if np.linalg.norm(p) <= 1e-12 * (1 + np.linalg.norm(x)):
                if lam.size == 0 or lam.min() >= -self.tol:
                    self._warm, self._warm_active = x_w, list(W)
                    return QPResult(x_w, QPStatus.OPTIMAL, it, np.array(W, dtype=int), lam)
                W.pop(int(np.argmin(lam)))
                continue
            # largest step along p keeping feasibility (blocking constraint)
            Mp = M @ p
            slack = N - M @ x
            alpha, block = 1.0, -1
            for i in np.flatnonzero(Mp > 1e-14):
                if i in W:
                    continue
                a_i = slack[i] / Mp[i]
                if a_i < alpha:
                    alpha, block = max(a_i, 0.0), int(i)
            x = x + alpha * p
            if block >= 0 and np.linalg.matrix_rank(M[W + [block]], tol=1e-10) == len(W) + 1:
                W.append(block)
        return QPResult(x, QPStatus.MAX_ITER, self.max_iter, np.array(W, dtype=int))

    def _solve_scalar(self, h: float, f: float, m: np.ndarray, n: np.ndarray) -> QPResult:
        """One variable (EPSAC with Nu = 1): the minimiser of ½hx² + fx on the interval
        {x | m x <= n} is the unconstrained one clipped to it (remark 5.2.2), exactly."""
        if not (h > 0 and math.isfinite(h)):
            check_hessian(np.array([[h]]))
        up, lo_rows, zero = m > 1e-14, m < -1e-14, np.abs(m) <= 1e-14
        hi = float(np.min(n[up] / m[up])) if up.any() else math.inf
        lo = float(np.max(n[lo_rows] / m[lo_rows])) if lo_rows.any() else -math.inf
        if lo > hi + self.tol * max(1.0, abs(lo), abs(hi)) or np.any(n[zero] < -self.tol):
            return QPResult(np.full(1, np.nan), QPStatus.INFEASIBLE, 0)
        x = min(max(-f / h, lo), hi)
        active = np.zeros(0, dtype=int)
        if x == hi and up.any():
            active = np.array([int(np.flatnonzero(up)[np.argmin(n[up] / m[up])])])
        elif x == lo and lo_rows.any():
            active = np.array([int(np.flatnonzero(lo_rows)[np.argmax(n[lo_rows] / m[lo_rows])])])
        return QPResult(np.array([x]), QPStatus.OPTIMAL, 1 if active.size else 0, active)

    @staticmethod
    def _independent(M: np.ndarray, W: list[int]) -> list[int]:
        """Keep a linearly independent subset of working-set rows (eq. 2.7 needs it)."""
        keep: list[int] = []
        for i in W:
            cand = keep + [i]
            if np.linalg.matrix_rank(M[cand], tol=1e-10) == len(cand):
                keep = cand
        return keep

    def _feasible_start(self, M: np.ndarray, N: np.ndarray) -> np.ndarray | None:
        if self._warm is not None and self._warm.shape[0] == M.shape[1] and np.all(M @ self._warm <= N + 1e-12):
            return self._warm.copy()
        from scipy.optimize import linprog

        n = M.shape[1]
        # phase 1: max margin s with M x + s <= N, s <= 1 (a vertex of the feasible set)
        c = np.zeros(n + 1)
        c[-1] = -1.0
        A_ub = np.hstack([M, np.ones((M.shape[0], 1))])
        res = linprog(c, A_ub=A_ub, b_ub=N, bounds=[(None, None)] * n + [(None, 1.0)], method="highs")
        if res.status != 0 or res.x[-1] < -1e-9:
            return None
        return res.x[:n]


def _dense_csc(X: np.ndarray, upper: bool = False) -> sp.csc_matrix:
    """CSC matrix keeping every entry of the dense (or upper-triangular) pattern, zeros included,
    so later value updates keep the same sparsity structure."""
    n_rows, n_cols = X.shape
    rows, cols = np.triu_indices(n_rows, m=n_cols) if upper else np.indices(X.shape).reshape(2, -1)
    order = np.lexsort((rows, cols))  # column-major, as CSC stores it
    rows, cols = rows[order], cols[order]
    indptr = np.searchsorted(cols, np.arange(n_cols + 1))
    return sp.csc_matrix((X[rows, cols], rows, indptr), shape=X.shape)


class _NullWriter:
    """A text sink that drops everything (cheaper than opening os.devnull)."""

    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass


class _quiet_stdout:
    """Silence OSQP's per-solve polishing line (osqp 1.x writes it through Python's
    ``sys.stdout``, even with verbose=False), without touching file descriptors."""

    def __init__(self, sink):
        self._sink = sink

    def __enter__(self):
        import sys

        self._saved = sys.stdout
        sys.stdout = self._sink
        return self

    def __exit__(self, *exc):
        import sys

        sys.stdout = self._saved


class OSQPBackend:
    """OSQP wrapper: set up once, update vectors (and values) per solve, warm started.

    ``solve(H, f, M, N)`` keeps the dense sparsity pattern of the first call; matrix values
    are only re-sent when they change (NEPSAC recomputes G each iteration, EPSAC does not).
    """

    def __init__(self, eps: float = 1e-10, max_iter: int = 20000, polish: bool = True):
        self.eps = eps
        self.max_iter = max_iter
        self.polish = polish
        self._solver = None
        self._H = None
        self._M = None
        self._devnull = _NullWriter()

    def solve(self, H: np.ndarray, f: np.ndarray, M: np.ndarray, N: np.ndarray) -> QPResult:
        import osqp

        n = H.shape[0]
        m = M.shape[0]
        A = M if m else np.zeros((1, n))
        upper = N if m else np.array([np.inf])
        lower = np.full(upper.shape, -np.inf)
        if self._solver is None or self._H.shape != H.shape or self._M.shape != A.shape:
            self._solver = osqp.OSQP()
            P = _dense_csc(np.triu(H), upper=True)
            Ac = _dense_csc(A)
            self._solver.setup(
                P=P, q=f, A=Ac, l=lower, u=upper, verbose=False, polishing=self.polish,
                eps_abs=self.eps, eps_rel=self.eps, max_iter=self.max_iter, warm_starting=True,
            )
            self._H, self._M = H.copy(), A.copy()
        else:
            if not np.array_equal(H, self._H) or not np.array_equal(A, self._M):
                self._solver.update(Px=_dense_csc(np.triu(H), upper=True).data, Ax=_dense_csc(A).data)
                self._H, self._M = H.copy(), A.copy()
            self._solver.update(q=f, l=lower, u=upper)
        with _quiet_stdout(self._devnull):
            res = self._solver.solve(raise_error=False)
        val = res.info.status_val
        _o = osqp
        if val == _o.SolverStatus.OSQP_SOLVED:
            status = QPStatus.OPTIMAL
        elif val in (_o.SolverStatus.OSQP_PRIMAL_INFEASIBLE, _o.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            status = QPStatus.INFEASIBLE
        elif val == _o.SolverStatus.OSQP_MAX_ITER_REACHED:
            status = QPStatus.MAX_ITER
        else:
            status = QPStatus.FAILED
        x = np.asarray(res.x, dtype=float) if status is QPStatus.OPTIMAL else np.full(n, np.nan)
        y = np.asarray(res.y, dtype=float) if status is QPStatus.OPTIMAL and m else np.zeros(0)
        active = np.flatnonzero(y > 1e-9) if y.size else np.zeros(0, dtype=int)
        return QPResult(x, status, int(res.info.iter), active, y)
