"""QP backends for  min 0.5 x'Hx + f'x  s.t.  M x <= N  (EPSAC's δU problem, eq. 2.5–2.8).

Independent solvers with one result type:

* ``solve_unconstrained``: x = -H^-1 f.
* ``ActiveSetQP``: the primal active-set iteration of thesis section 2.2, each working-set
  subproblem solved in closed form by eq. 2.7 (multipliers) and eq. 2.8 (solution).
* ``DAQPBackend``: DAQP's dual active-set method (C, dense), the workspace set up once and
  only the vectors f, N updated per solve; µs per solve for EPSAC-sized problems.
* ``OSQPBackend``: OSQP set up once with the constant sparsity pattern, then only vectors
  (and, if they change, matrix values) are updated and warm started (osqp-python style).

Every backend has two entry points: ``solve(H, f, M, N)`` for one-off problems (matrices
compared with the previous call), and the real-time pair ``prepare(H, M)`` (not real-time
safe: factorisations, workspaces) + ``solve_prepared(f, N)`` (real-time safe) for a problem
whose matrices are constant, as EPSAC's are. ``make_backend(name)`` builds one by name.
"""

from __future__ import annotations

import enum
import math

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from rtctl.errors import ModelError

BACKENDS = ("daqp", "osqp", "active_set")


class QPStatus(str, enum.Enum):
    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    FAILED = "failed"


class QPResult:
    """Solution, status and iteration count of one solve; ``active`` (indices of the active
    rows of M) and ``multipliers`` (one per row of M) are formed only when read, so a
    real-time caller that needs only x pays nothing for them."""

    __slots__ = ("x", "status", "iterations", "_active", "_multipliers", "_raw")

    def __init__(self, x: np.ndarray, status: QPStatus, iterations: int = 0, active=None, multipliers=None,
                 *, raw=None):
        self.x = x
        self.status = status
        self.iterations = iterations
        self._active = active
        self._multipliers = multipliers
        self._raw = raw  # (multipliers of the kept rows, DataRows) for the lazy fields

    @property
    def ok(self) -> bool:
        return self.status is QPStatus.OPTIMAL

    @property
    def active(self) -> np.ndarray:
        if self._active is None:
            if self._raw is not None:
                lam, rows = self._raw
                self._active = rows.active(np.flatnonzero(lam))
            else:
                self._active = np.zeros(0, dtype=int)
        return self._active

    @property
    def multipliers(self) -> np.ndarray:
        if self._multipliers is None:
            if self._raw is not None:
                lam, rows = self._raw
                self._multipliers = rows.expand(lam)
            else:
                self._multipliers = np.zeros(0)
        return self._multipliers

    def __repr__(self) -> str:
        return f"QPResult(x={self.x!r}, status={self.status}, iterations={self.iterations}, active={self.active!r})"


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


ZERO_ROW_TOL = 1e-9


class DataRows:
    """The all-zero rows of M: conditions 0 ≤ N_i on the data alone (in EPSAC: y(t+1) ≤ y_max
    when the dead time is one sample, tight up to round-off whenever the previous step drove
    the output onto its bound). Every backend keeps them out of its solver and checks them
    itself with the same tolerance ``ZERO_ROW_TOL``, so all backends call such a QP feasible
    or infeasible alike (OSQP on its own declares N_i = -1e-16 infeasible, DAQP screens such
    rows only at setup)."""

    def __init__(self, M: np.ndarray):
        zero = np.all(M == 0.0, axis=1)
        self.zero = np.flatnonzero(zero).tolist()
        self.rows = np.flatnonzero(~zero)
        self.m = M.shape[0]
        self.M = np.ascontiguousarray(M[self.rows])
        self._buf = np.zeros(self.rows.size)

    def violated(self, N: np.ndarray) -> bool:
        for i in self.zero:
            if N[i] < -ZERO_ROW_TOL:
                return True
        return False

    def reduce(self, N: np.ndarray) -> np.ndarray:
        """N of the kept rows (into a reused buffer: solvers copy what they keep)."""
        return np.take(N, self.rows, out=self._buf) if self.zero else N

    def expand(self, lam: np.ndarray) -> np.ndarray:
        if not self.zero:
            return lam
        full = np.zeros(self.m)
        full[self.rows] = lam
        return full

    def active(self, idx) -> np.ndarray:
        return self.rows[np.asarray(idx, dtype=int)] if self.zero else np.asarray(idx, dtype=int)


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
        """One-off solve (factorises H every call)."""
        self.prepare(H, M)
        return self.solve_prepared(f, N)

    def prepare(self, H: np.ndarray, M: np.ndarray) -> None:
        """Factorise H and form H^-1 M' once for constant matrices (not real-time safe)."""
        self._chol = check_hessian(H)
        self._h11 = float(H[0, 0]) if H.shape == (1, 1) else None
        self._rows = DataRows(np.array(M, dtype=float).reshape(-1, H.shape[0]))
        self._M = self._rows.M
        self._Hinv_Mt = sla.cho_solve(self._chol, self._M.T) if self._M.shape[0] else None

    def solve_prepared(self, f: np.ndarray, N: np.ndarray) -> QPResult:
        """Solve with the matrices of the last ``prepare`` (real-time safe apart from the
        phase-1 LP, which only runs when neither the unconstrained optimum nor the previous
        solution is feasible)."""
        chol, M, Hinv_Mt, rows = self._chol, self._M, self._Hinv_Mt, self._rows
        if rows.violated(N):
            return QPResult(np.full(M.shape[1], np.nan), QPStatus.INFEASIBLE, 0)
        N = rows.reduce(N)
        if self._h11 is not None and M.shape[0]:
            return self._solve_scalar(self._h11, float(f[0]), M[:, 0], N, rows)
        Hinv_f = sla.cho_solve(chol, f)
        x_unc = -Hinv_f
        if M.shape[0] == 0 or np.all(M @ x_unc <= N + self.tol):
            self._warm, self._warm_active = x_unc, []
            return QPResult(x_unc, QPStatus.OPTIMAL, 0)
        x = self._feasible_start(M, N)
        if x is None:
            return QPResult(np.full(M.shape[1], np.nan), QPStatus.INFEASIBLE, 0)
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
                    full = np.zeros(M.shape[0])
                    full[W] = lam
                    return QPResult(x_w, QPStatus.OPTIMAL, it, rows.active(W), rows.expand(full))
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
        return QPResult(x, QPStatus.MAX_ITER, self.max_iter, rows.active(W))

    def _solve_scalar(self, h: float, f: float, m: np.ndarray, n: np.ndarray, rows: DataRows) -> QPResult:
        """One variable (EPSAC with Nu = 1): the minimiser of ½hx² + fx on the interval
        {x | m x <= n} is the unconstrained one clipped to it (remark 5.2.2), exactly; the
        active row's multiplier from stationarity h x + f + λ m = 0."""
        up, lo_rows = m > 1e-14, m < -1e-14
        hi = float(np.min(n[up] / m[up])) if up.any() else math.inf
        lo = float(np.max(n[lo_rows] / m[lo_rows])) if lo_rows.any() else -math.inf
        if lo > hi + self.tol * max(1.0, abs(lo), abs(hi)):
            return QPResult(np.full(1, np.nan), QPStatus.INFEASIBLE, 0)
        x = min(max(-f / h, lo), hi)
        lam = np.zeros(m.shape[0])
        if x == hi and up.any():
            i = int(np.flatnonzero(up)[np.argmin(n[up] / m[up])])
        elif x == lo and lo_rows.any():
            i = int(np.flatnonzero(lo_rows)[np.argmax(n[lo_rows] / m[lo_rows])])
        else:
            i = -1
        if i >= 0:
            lam[i] = max(0.0, -(h * x + f) / m[i])
        W = [i] if i >= 0 else []
        self._warm, self._warm_active = np.array([x]), W
        return QPResult(np.array([x]), QPStatus.OPTIMAL, len(W), rows.active(W), rows.expand(lam))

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
        self._full_M = None
        self._devnull = _NullWriter()

    def solve(self, H: np.ndarray, f: np.ndarray, M: np.ndarray, N: np.ndarray) -> QPResult:
        """One-off solve: set up on the first call or a new shape / zero-row pattern, matrix
        values re-sent only when they change (NEPSAC recomputes G, EPSAC does not)."""
        M = np.asarray(M, dtype=float).reshape(-1, H.shape[0])
        zero = np.all(M == 0.0, axis=1)
        same_shape = self._H is not None and self._H.shape == H.shape and self._full_M.shape == M.shape \
            and np.array_equal(zero, self._zero_mask)
        same_values = same_shape and np.array_equal(H, self._H) and np.array_equal(M, self._full_M)
        if not same_shape or (self._solver is None and not same_values):
            self.prepare(H, M)
        elif not same_values:
            A = self._rows.M = np.ascontiguousarray(M[~zero])
            self._solver.update(Px=_dense_csc(np.triu(H), upper=True).data,
                                Ax=_dense_csc(A if A.shape[0] else np.zeros((1, H.shape[0]))).data)
            self._H, self._full_M = np.array(H, dtype=float), M.copy()
        return self.solve_prepared(f, N)

    def prepare(self, H: np.ndarray, M: np.ndarray) -> None:
        """Fix H, M (not real-time safe). OSQP itself is set up by the first solve, with that
        solve's f and N: OSQP scales the cost by q at setup, and a setup with a placeholder q
        (zeros) leaves it badly scaled for every later solve. EPSAC's ``warm_up`` makes that
        first solve happen in the configure phase. All-zero rows of M stay out of OSQP
        (``DataRows``)."""
        H = np.array(H, dtype=float)
        M = np.array(M, dtype=float).reshape(-1, H.shape[0])
        self._rows = DataRows(M)
        self._solver = None
        self._H, self._full_M = H, M.copy()
        self._zero_mask = np.all(M == 0.0, axis=1)
        self._n, self._m = H.shape[0], self._rows.rows.size

    def _setup(self, f: np.ndarray, N: np.ndarray) -> None:
        import osqp

        n, m = self._n, self._m
        A = self._rows.M if m else np.zeros((1, n))
        upper = N if m else np.full(1, np.inf)
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=_dense_csc(np.triu(self._H), upper=True), q=f, A=_dense_csc(A), l=np.full(A.shape[0], -np.inf),
            u=upper, verbose=False, polishing=self.polish, eps_abs=self.eps, eps_rel=self.eps,
            max_iter=self.max_iter, warm_starting=True,
        )

    def solve_prepared(self, f: np.ndarray, N: np.ndarray) -> QPResult:
        """Update q = f and the upper bounds N, warm-started solve (real-time safe after the
        first solve)."""
        rows = self._rows
        if rows.violated(N):
            return QPResult(np.full(self._n, np.nan), QPStatus.INFEASIBLE, 0)
        if self._solver is None:
            self._setup(f, rows.reduce(N))
        elif self._m:
            self._solver.update(q=f, u=rows.reduce(N))
        else:
            self._solver.update(q=f)
        return self._run(self._n, self._m)

    def _run(self, n: int, m: int) -> QPResult:
        import osqp

        with _quiet_stdout(self._devnull):
            res = self._solver.solve(raise_error=False)
        val = res.info.status_val
        _o = osqp
        if val == _o.SolverStatus.OSQP_SIGINT:
            # OSQP catches SIGINT during a solve (its own handler replaces Python's), so a Ctrl-C
            # would be lost: raise it again under the process's own disposition (a KeyboardInterrupt
            # in an interactive process, nothing in a rate-group process that ignores SIGINT).
            import signal

            signal.raise_signal(signal.SIGINT)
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
        rows = self._rows
        return QPResult(x, status, int(res.info.iter), rows.active(active), rows.expand(y) if y.size else np.zeros(rows.m))


def import_daqp(option: str = "solver = 'daqp'"):
    """The daqp module, or a ModelError naming ``option`` when it is not installed."""
    try:
        import daqp
    except ImportError as exc:
        raise ModelError(
            f"{option}: the daqp package is not importable ({exc}); install it (pip install daqp) "
            "or choose solver = 'osqp' or 'active_set'"
        ) from None
    return daqp


# DAQP exit flags (daqp/include/constants.h)
_DAQP_STATUS = {1: QPStatus.OPTIMAL, 2: QPStatus.OPTIMAL, -1: QPStatus.INFEASIBLE, -4: QPStatus.MAX_ITER}


class DAQPBackend:
    """DAQP (dual active set on the dense problem; Arnström, Bemporad, Axehill 2022).

    ``prepare(H, M)`` checks H, sets the DAQP workspace up (its factorisation of H and the
    dual problem's matrices) once; ``solve_prepared(f, N)`` only updates f and N and solves,
    warm started from the previous active set. The primal tolerance is tightened from DAQP's
    1e-6 default to 1e-10 so that its solution is the exact optimum of the identified active
    set, like the other backends'. Proximal regularisation is off: H must be positive definite.
    """

    def __init__(self, primal_tol: float = 1e-10, dual_tol: float = 1e-12, iter_limit: int = 1000):
        self._daqp = import_daqp()
        self.settings = {"primal_tol": primal_tol, "dual_tol": dual_tol, "iter_limit": iter_limit, "eps_prox": 0.0}
        self._model = None
        self._H = None
        self._M = None

    def prepare(self, H: np.ndarray, M: np.ndarray) -> None:
        """Set the workspace up for constant H, M (not real-time safe). All-zero rows of M
        stay out of DAQP, which screens such rows at setup only (``DataRows``)."""
        H = np.array(H, dtype=float)
        M = np.array(M, dtype=float).reshape(-1, H.shape[0])
        self._chol = check_hessian(H)
        self._H, self._M = H, M
        self._n = H.shape[0]
        self._rows = DataRows(M)
        k = self._rows.rows.size
        if k == 0:
            self._model = None
            return
        model = self._daqp.Model()
        flag, _ = model.setup(H, np.zeros(self._n), self._rows.M, np.zeros(k), np.full(k, -np.inf), np.zeros(k, dtype=np.int32))
        if flag < 0:
            raise ModelError(f"DAQP setup failed (exit flag {flag}) for a {self._n}-variable QP with {k} rows")
        model.settings = self.settings
        self._model = model

    def solve_prepared(self, f: np.ndarray, N: np.ndarray) -> QPResult:
        """Update f and N, solve (real-time safe)."""
        rows = self._rows
        if rows.violated(N):
            return QPResult(np.full(self._n, np.nan), QPStatus.INFEASIBLE, 0)
        model = self._model
        if model is None:
            return QPResult(-sla.cho_solve(self._chol, f), QPStatus.OPTIMAL, 0)
        model.update(f=f, bupper=rows.reduce(N))
        x, _, flag, info = model.solve()
        status = _DAQP_STATUS.get(flag, QPStatus.FAILED)
        if status is not QPStatus.OPTIMAL:
            return QPResult(np.full(self._n, np.nan), status, int(info["iterations"]))
        return QPResult(x, status, info["iterations"], raw=(info["lam"], rows))

    def solve(self, H: np.ndarray, f: np.ndarray, M: np.ndarray, N: np.ndarray) -> QPResult:
        """One-off solve; the workspace is reused while H and M stay the same."""
        if self._H is None or self._H.shape != np.shape(H) or self._M.shape != np.shape(M) \
                or not np.array_equal(H, self._H) or not np.array_equal(M, self._M):
            self.prepare(H, M)
        return self.solve_prepared(f, N)


def make_backend(name: str):
    """A QP backend by name: 'daqp', 'osqp' or 'active_set'."""
    if name == "daqp":
        return DAQPBackend()
    if name == "osqp":
        return OSQPBackend()
    if name == "active_set":
        return ActiveSetQP()
    raise ModelError(f"unknown QP backend {name!r} (known: {', '.join(BACKENDS)})")
