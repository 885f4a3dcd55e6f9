"""The NEPSAC step of the thesis-reading CNMPC as a quadratic programme (thesis section 6.2.1).

Chapter 6 says the centralised multivariable NEPSAC, with constraints on [U_1 × U_2], "can
only be solved by quadratic programming" (p. after algorithm 9). This module solves every
iteration's step

    δ* = argmin ‖e − G δ‖² + λ ‖δ‖²   subject to lo ≤ δ ≤ hi          (eq. 6.10 with bounds)

with a QP solver of the project's dependencies, whether or not a bound is active — unlike
:func:`rtctl.control.distributed.plantwide.lm_step`, which returns the closed form (scalar
division / Cramer's rule) when it lies inside the box and calls DAQP only otherwise.

Solvers (``QP_SOLVERS``):

* ``"daqp"``: DAQP, dual active set, exact to rounding for this strictly convex QP;
* ``"osqp"``: OSQP (ADMM), set up anew at every call, as a solver that is not warm-started
  between NEPSAC iterations would be; tolerances ``OSQP_EPS`` (absolute and relative), at most ``OSQP_MAX_ITER`` ADMM iterations, not polished (its polish prints).

Both take H = 2(GᵀG + λI), q = −2Gᵀe in the solvers' ½δᵀHδ + qᵀδ form.
"""

from __future__ import annotations

import numpy as np

from rtctl.errors import ModelError

QP_SOLVERS = ("daqp", "osqp")
OSQP_EPS = 1e-9
OSQP_MAX_ITER = 20000


def qp_lm_step(G: np.ndarray, e: np.ndarray, lam: float, lo: np.ndarray, hi: np.ndarray,
               solver: str = "daqp") -> tuple[np.ndarray, bool]:
    """δ* of eq. 6.10 within lo ≤ δ ≤ hi by the QP solver ``solver``. Returns (δ, ok); ok is
    False if the solver reports no optimum or a non-finite one (then δ = 0, no step)."""
    G = np.asarray(G, dtype=float)
    n = G.shape[1]
    lo = np.asarray(lo, dtype=float).reshape(n)
    hi = np.asarray(hi, dtype=float).reshape(n)
    H = G.T @ G + lam * np.eye(n)
    f = G.T @ np.asarray(e, dtype=float)
    if solver == "daqp":
        x, ok = _daqp(H, f, lo, hi)
    elif solver == "osqp":
        x, ok = _osqp(H, f, lo, hi)
    else:
        raise ModelError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, got {solver!r}")
    if not ok or not np.all(np.isfinite(x)):
        return np.zeros(n), False
    return np.minimum(np.maximum(x, lo), hi), True


def _daqp(H: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
    import daqp

    n = H.shape[0]
    xs, _, flag, _ = daqp.solve(2.0 * H, -2.0 * f, np.zeros((0, n)), hi.copy(), lo.copy(), np.zeros(n, dtype=np.int32))
    return np.asarray(xs, dtype=float), flag == 1


def _osqp(H: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
    import osqp
    from scipy import sparse

    n = H.shape[0]
    prob = osqp.OSQP()
    prob.setup(P=sparse.csc_matrix(np.triu(2.0 * H)), q=-2.0 * f, A=sparse.identity(n, format="csc"), l=lo, u=hi,
               eps_abs=OSQP_EPS, eps_rel=OSQP_EPS, polishing=False, max_iter=OSQP_MAX_ITER, verbose=False)
    res = prob.solve(raise_error=False)
    ok = str(res.info.status).lower().startswith("solved")
    return np.asarray(res.x, dtype=float), ok
