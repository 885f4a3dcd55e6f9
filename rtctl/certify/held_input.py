"""Feasibility of a state by simulating held inputs: the second computation behind the sets.

A state x belongs to X_F(X, Nu, N2) iff some input sequence with ``q`` free moves, the last
held until t+N2−1, keeps x(t..t+N2) ∈ X with every input in U. No set recursion is used:

* linear systems (:func:`lti_feasible`): the trajectory is simulated for each input move
  (superposition of the simulated responses), and one LP decides whether some moves satisfy
  every constraint — exact up to the LP tolerance;
* PWA systems (:func:`pwa_feasible`): the mode sequences the trajectory can take are
  enumerated depth first, and along each prefix the predicted states are affine in the moves,
  so one LP per prefix decides it — exact up to the LP tolerance;
  :func:`pwa_feasible_grid` (scalar input) simulates every input of a fine grid of U instead,
  a third computation used by the tests.

``q`` (:func:`free_moves`) is Nu in the exact reading and Nu + 1 in the thesis reading (its
tunnel set holds a free input); with q = 0 the stored input u(t−1) = S x is held (L_N of the
exact reading). ``tol`` relaxes every state and input constraint by that distance (rows are
unit-norm): a state infeasible even with the relaxation is infeasible by more than ``tol``.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.optimize import linprog

from rtctl.certify.feasibility import Reading, check_index
from rtctl.errors import ModelError, SolverError
from rtctl.geometry.polytope import Polytope

__all__ = ["free_moves", "lti_feasible", "pwa_feasible", "pwa_feasible_grid", "stored_hold_feasible"]


def free_moves(Nu: int, N2: int, reading: Reading | str) -> int:
    """Free input moves of X_F(X, Nu, N2): Nu (exact), Nu + 1 when N2 > Nu (thesis)."""
    check_index(Nu, "Nu")
    check_index(N2, "N2")
    if Nu > N2:
        raise ModelError(f"control horizon Nu = {Nu} exceeds prediction horizon N2 = {N2}")
    return Nu + 1 if Reading(reading) is Reading.THESIS and N2 > Nu else Nu


def _move_of_step(q: int, N: int) -> np.ndarray:
    """Which free move acts at each step k = 0..N−1 (the last one held)."""
    return np.minimum(np.arange(N), q - 1)


def lti_feasible(A: np.ndarray, B: np.ndarray, X: Polytope, U: Polytope, x: np.ndarray, q: int, N: int,
                 *, S: np.ndarray | None = None, tol: float = 1e-9) -> bool:
    """∃ u_0..u_{q−1} ∈ U (u_{q−1} held to step N−1) with x(0..N) ∈ X for x+ = A x + B u.

    q = 0 holds the stored input S x (``S`` required). Nominal systems only (an additive
    disturbance has no single simulated trajectory).
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    m = B.shape[1]
    x = np.asarray(x, dtype=float).ravel()
    check_index(q, "q")
    check_index(N, "N")
    if q == 0:
        if S is None:
            raise ModelError("q = 0 holds the stored input u(t-1) = S x: give S")
        return stored_hold_feasible(lambda X_, U_: X_ @ A.T + U_ @ B.T, X, U, x, np.asarray(S, dtype=float), N, tol=tol)
    # free response and the response to each move, by simulation
    move = _move_of_step(q, N)
    free = [x]
    for _ in range(N):
        free.append(A @ free[-1])
    resp = np.zeros((N + 1, n, q * m))  # x(k) = free[k] + resp[k] @ u
    for k in range(N):
        resp[k + 1] = A @ resp[k]
        j = move[k]
        resp[k + 1][:, j * m:(j + 1) * m] += B
    rows, rhs = [], []
    for k in range(N + 1):
        rows.append(X.A @ resp[k])
        rhs.append(X.b - X.A @ free[k] + tol)
        if len(X.be):
            rows += [X.Ae @ resp[k], -X.Ae @ resp[k]]
            rhs += [X.be - X.Ae @ free[k] + tol, -(X.be - X.Ae @ free[k]) + tol]
    for j in range(q):
        sel = np.zeros((m, q * m))
        sel[:, j * m:(j + 1) * m] = np.eye(m)
        rows.append(U.A @ sel)
        rhs.append(U.b + tol)
        if len(U.be):
            rows += [U.Ae @ sel, -U.Ae @ sel]
            rhs += [U.be + tol, -U.be + tol]
    res = linprog(np.zeros(q * m), A_ub=np.vstack(rows), b_ub=np.concatenate(rhs), bounds=(None, None), method="highs")
    if res.status == 0:
        return True
    if res.status == 2:
        return False
    raise SolverError(f"held-input feasibility LP failed (status {res.status}): {res.message}")


def stored_hold_feasible(step, X: Polytope, U: Polytope, x: np.ndarray, S: np.ndarray, N: int, *, tol: float = 1e-9) -> bool:
    """x ∈ L_N(X) of the exact reading: hold u = S x (the stored input) for N steps."""
    x = np.asarray(x, dtype=float).ravel()
    u = np.atleast_1d(S @ x)
    if not (X.contains(x, tol) and U.contains(u, tol)):
        return False
    X_, U_ = x[None, :], u[None, :]
    for _ in range(N):
        X_ = step(X_, U_)
        if not X.contains(X_[0], tol):
            return False
    return True


def pwa_feasible(sys, x: np.ndarray, q: int, N: int, *, tol: float = 1e-9) -> bool:
    """∃ u_0..u_{q−1} ∈ U (u_{q−1} held to step N−1) with x(0..N) ∈ X for the PWA system.

    Depth first over the modes σ_k of step k: with the modes of a prefix fixed, x(k) is affine
    in the moves, and the prefix is feasible iff one LP in the moves is (every pair
    [x(k); u(k)] in its mode's domain D_σk, x(k+1) ∈ X). q = 0 holds the stored input.
    """
    x = np.asarray(x, dtype=float).ravel()
    check_index(q, "q")
    check_index(N, "N")
    if q == 0:
        if sys.u_memory is None:
            raise ModelError("q = 0 holds the stored input: the PWA system needs u_memory")
        return stored_hold_feasible(sys.step, sys.X, sys.U, x, sys.u_memory, N, tol=tol)
    if not sys.X.contains(x, tol):
        return False
    if N == 0:
        return not sys.U.is_empty()
    n, m = sys.n, sys.m
    nv = q * m
    move = _move_of_step(q, N)
    rows0, rhs0 = [], []
    for j in range(q):
        sel = np.zeros((m, nv))
        sel[:, j * m:(j + 1) * m] = np.eye(m)
        rows0.append(sys.U.A @ sel)
        rhs0.append(sys.U.b + tol)
    X = sys.X
    stack = [(0, np.zeros((n, nv)), x.copy(), np.vstack(rows0), np.concatenate(rhs0))]
    while stack:
        k, Pk, pk, R, r = stack.pop()
        Su = np.zeros((m, nv))
        Su[:, move[k] * m:(move[k] + 1) * m] = np.eye(m)
        Zx, z0 = np.vstack([Pk, Su]), np.r_[pk, np.zeros(m)]  # [x(k); u(k)] = Zx v + z0
        for i, md in enumerate(sys.modes):
            D = sys.domain(i)
            Pn, pn = md.A @ Pk + md.B @ Su, md.A @ pk + md.f
            Ri = [R, D.A @ Zx, X.A @ Pn]
            ri = [r, D.b - D.A @ z0 + tol, X.b - X.A @ pn + tol]
            for E, e, M, c in ((D.Ae, D.be, Zx, z0), (X.Ae, X.be, Pn, pn)):
                if len(e):
                    Ri += [E @ M, -E @ M]
                    ri += [e - E @ c + tol, -(e - E @ c) + tol]
            Ri, ri = np.vstack(Ri), np.concatenate(ri)
            res = linprog(np.zeros(nv), A_ub=Ri, b_ub=ri, bounds=(None, None), method="highs")
            if res.status == 2:
                continue
            if res.status != 0:
                raise SolverError(f"PWA held-input feasibility LP failed (status {res.status}): {res.message}")
            if k + 1 == N:
                return True
            stack.append((k + 1, Pn, pn, Ri, ri))
    return False


def pwa_feasible_grid(sys, x: np.ndarray, q: int, N: int, *, n_grid: int = 2001, tol: float = 1e-9,
                      chunk: int = 250_000) -> bool:
    """∃ inputs on a grid of U (q free moves, the last held to N−1) keeping x(0..N) ∈ X.

    ``sys`` is a :class:`~rtctl.certify.pwa_system.PWASystem` with a scalar input; q = 0
    holds the stored input (``sys.u_memory``). The grid has ``n_grid`` points per free move
    (n_grid^q sequences, simulated in chunks): a narrow feasible interval between grid
    points is missed, so a "False" is a verdict at the grid's resolution.
    """
    x = np.asarray(x, dtype=float).ravel()
    check_index(q, "q")
    check_index(N, "N")
    if q == 0:
        if sys.u_memory is None:
            raise ModelError("q = 0 holds the stored input: the PWA system needs u_memory")
        return stored_hold_feasible(sys.step, sys.X, sys.U, x, sys.u_memory, N, tol=tol)
    if sys.m != 1:
        raise ModelError(f"the grid check needs a scalar input, the system has m = {sys.m}")
    if not sys.X.contains(x, tol):
        return False
    lo, hi = sys.U.bounding_box()
    if not (np.isfinite(lo[0]) and np.isfinite(hi[0])):
        raise ModelError("the grid check needs a bounded input set U")
    grid = np.linspace(lo[0] - tol, hi[0] + tol, int(n_grid))
    grid = grid[sys.U.contains(grid[:, None], tol)]
    move = _move_of_step(q, N)
    per = max(1, chunk // max(1, len(grid) ** max(q - 1, 0)))
    for first in range(0, len(grid), per):
        seqs = np.array(list(itertools.product(grid[first:first + per], *([grid] * (q - 1)))))
        Xs = np.repeat(x[None, :], len(seqs), axis=0)
        ok = np.ones(len(seqs), dtype=bool)
        for k in range(N):
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                break
            Xn = _pwa_step(sys, Xs[idx], seqs[idx, move[k]][:, None], tol)
            alive = np.all(np.isfinite(Xn), axis=1)
            alive[alive] = sys.X.contains(Xn[alive], tol)
            Xs[idx] = np.where(alive[:, None], Xn, Xs[idx])
            ok[idx[~alive]] = False
        if ok.any():
            return True
    return False


def _pwa_step(sys, X: np.ndarray, U: np.ndarray, tol: float) -> np.ndarray:
    """One PWA step; pairs outside every mode's domain (region, mode constraints, U) give NaN."""
    idx = np.atleast_1d(sys.mode_of(X, U, max(tol, 1e-9)))
    out = np.full_like(X, np.nan)
    for i in np.unique(idx[idx >= 0]):
        sel = np.flatnonzero(idx == i)
        sel = sel[sys.domain(i).contains(np.hstack([X[sel], U[sel]]), tol)]
        out[sel] = sys.modes[i](X[sel], U[sel])
    return out
