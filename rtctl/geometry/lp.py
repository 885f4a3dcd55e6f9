"""Linear programs for polytopes: cddlib's dual simplex with a checked certificate, HiGHS
otherwise; Chebyshev balls, implicit equalities and L1 distances to a hull built on them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cdd
import numpy as np
from scipy.optimize import linprog

from rtctl.errors import SolverError

__all__ = ["LP_FEAS_TOL", "LPResult", "chebyshev_lp", "dist_to_hull_l1", "implicit_rows", "solve_lp"]

#: Primal/dual feasibility tolerance of the LPs (HiGHS options and cddlib certificate check).
LP_FEAS_TOL: float = 1e-9


@dataclass(frozen=True)
class LPResult:
    status: Literal["optimal", "infeasible", "unbounded"]
    x: np.ndarray | None
    fun: float


def solve_lp(c, A_ub=None, b_ub=None, A_eq=None, b_eq=None, bounds=None) -> LPResult:
    """Minimise c @ x; variables free unless ``bounds`` says otherwise.

    cddlib's dual simplex (C, ~50x cheaper per call than scipy's HiGHS wrapper) is tried
    first and its answer accepted only with a numerically checked optimality certificate
    (primal feasibility, dual feasibility, zero gap); anything else is decided by HiGHS.
    """
    c = np.asarray(c, dtype=float)
    if A_ub is not None and len(A_ub) == 0:
        A_ub = b_ub = None
    if A_eq is not None and len(A_eq) == 0:
        A_eq = b_eq = None
    quick = _lp_cdd_certified(c, A_ub, b_ub, A_eq, b_eq, bounds)
    if quick is not None:
        return quick
    # HiGHS' presolve can stop with "numerical difficulties" (status 4) on degenerate LPs
    # with many near-parallel rows (Chebyshev balls of flat region-difference pieces); the
    # same LP then solves without presolve, or by the interior-point method.
    for method, presolve in (("highs", True), ("highs-ds", False), ("highs-ipm", False)):
        res = linprog(
            c,
            A_ub=A_ub,
            b_ub=b_ub,
            A_eq=A_eq,
            b_eq=b_eq,
            bounds=bounds if bounds is not None else (None, None),
            method=method,
            options={
                "presolve": presolve,
                "primal_feasibility_tolerance": LP_FEAS_TOL,
                "dual_feasibility_tolerance": LP_FEAS_TOL,
            },
        )
        if res.status != 4:
            break
    if res.status == 0:
        return LPResult("optimal", np.asarray(res.x), float(res.fun))
    if res.status == 2:
        return LPResult("infeasible", None, np.inf)
    if res.status == 3:
        return LPResult("unbounded", None, -np.inf)
    raise SolverError(f"HiGHS LP failed (status {res.status}): {res.message}")


def _lp_cdd_certified(c, A_ub, b_ub, A_eq, b_eq, bounds) -> LPResult | None:
    """Optimal solution from cddlib if it comes with a valid certificate, else None."""
    nv = len(c)
    G = [np.zeros((0, nv))]
    h = [np.zeros(0)]
    if A_ub is not None:
        G.append(np.asarray(A_ub, dtype=float))
        h.append(np.asarray(b_ub, dtype=float))
    if A_eq is not None:
        Ae = np.asarray(A_eq, dtype=float)
        G += [Ae, -Ae]
        h += [np.asarray(b_eq, dtype=float), -np.asarray(b_eq, dtype=float)]
    if bounds is not None:
        bl = [bounds] * nv if isinstance(bounds, tuple) else list(bounds)
        eye = np.eye(nv)
        for j, (lo, hi) in enumerate(bl):
            if lo is not None and np.isfinite(lo):
                G.append(-eye[j : j + 1])
                h.append(np.array([-lo]))
            if hi is not None and np.isfinite(hi):
                G.append(eye[j : j + 1])
                h.append(np.array([hi]))
    G = np.vstack(G)
    h = np.concatenate(h)
    if len(G) == 0:
        return None
    arr = np.vstack([np.hstack([h[:, None], -G]), np.r_[0.0, -c][None, :]])
    try:
        lp = cdd.linprog_from_array(arr, obj_type=cdd.LPObjType.MAX)
        cdd.linprog_solve(lp)
    except (RuntimeError, ValueError):
        return None
    if lp.status != cdd.LPStatusType.OPTIMAL:
        return None
    x = np.array(lp.primal_solution, dtype=float)
    y = np.zeros(len(G))
    for i, v in lp.dual_solution:
        y[i] = v
    sh = 1.0 + np.abs(h).max(initial=0.0)
    sc = 1.0 + np.abs(c).max(initial=0.0)
    obj = float(c @ x)
    if (
        np.max(G @ x - h) > LP_FEAS_TOL * sh
        or np.min(y) < -LP_FEAS_TOL * sc
        or np.max(np.abs(G.T @ y + c)) > LP_FEAS_TOL * sc
        or abs(h @ y + obj) > LP_FEAS_TOL * sh * sc * (1.0 + abs(obj))
    ):
        return None
    return LPResult("optimal", x, obj)



def chebyshev_lp(Az: np.ndarray, bz: np.ndarray):
    """Largest ball in {z | Az z <= bz} (unit rows). Returns (centre, radius)."""
    k = Az.shape[1]
    if len(Az) == 0:
        return np.zeros(k), np.inf
    A_ub = np.hstack([Az, np.ones((len(Az), 1))])
    c = np.zeros(k + 1)
    c[-1] = -1.0
    res = solve_lp(c, A_ub, bz)
    if res.status == "unbounded":
        res = solve_lp(c, A_ub, bz, bounds=[(None, None)] * k + [(None, 1.0)])
        return res.x[:k], np.inf
    if res.status == "infeasible":  # cannot happen with a free radius; be defensive
        return None, -np.inf
    return res.x[:k], float(res.x[-1])


def implicit_rows(Az: np.ndarray, bz: np.ndarray, tol: float) -> np.ndarray:
    """Indices of rows that hold with equality on all of {z | Az z <= bz + tol}."""
    m, k = Az.shape
    undecided = np.ones(m, dtype=bool)
    while undecided.any():
        idx = np.flatnonzero(undecided)
        # max sum of slacks of the undecided rows, slack in [0, 1]
        S = np.zeros((m, len(idx)))
        S[idx, np.arange(len(idx))] = 1.0
        A_ub = np.hstack([Az, S])
        c = np.r_[np.zeros(k), -np.ones(len(idx))]
        bounds = [(None, None)] * k + [(0.0, 1.0)] * len(idx)
        res = solve_lp(c, A_ub, bz + tol, bounds=bounds)
        if res.status != "optimal":
            raise SolverError(f"implicit-equality LP: {res.status}")
        strict = res.x[k:] > 4 * tol
        if not strict.any():
            break
        undecided[idx[strict]] = False
    return np.flatnonzero(undecided)



def dist_to_hull_l1(V: np.ndarray, x: np.ndarray) -> float:
    """L1 distance of x to conv(V) (LP: min |V^T l - x|_1, l >= 0, sum l = 1)."""
    m, k = V.shape
    A_eq = np.vstack([np.hstack([V.T, np.eye(k), -np.eye(k)]), np.r_[np.ones(m), np.zeros(2 * k)][None, :]])
    # HiGHS directly: cddlib's simplex is slow on this wide LP (one column per point)
    res = linprog(np.r_[np.zeros(m), np.ones(2 * k)], A_eq=A_eq, b_eq=np.r_[x, 1.0], bounds=(0.0, None), method="highs")
    if res.status != 0:
        raise SolverError(f"hull-distance LP failed: {res.message}")
    return float(res.fun)

