"""EPSAC by filtering, step by step: the reference computation for ``EPSAC``'s step map.

This is EPSAC as rtctl computed it before the hot-path work (issue 11), kept as an
independent second computation: the base response by ``scipy.signal.lfilter`` from the
stored past (eq. 2.3–2.4), the reference trajectory by its recursion, the QP by
``epsac.build_qp`` (eq. 2.5–2.6) and a one-off ``backend.solve(H, f, M, N)`` per step. The
tests check that ``EPSAC`` (one precomputed matrix + a prepared solver) gives the same
predictions and the same closed loop; ``rtctl bench epsac`` times both ("today's path" is
this class with OSQP). Not for the runtime: it filters and allocates every step.
"""

from __future__ import annotations

import numpy as np
from scipy import signal as sps

from rtctl.control.linear.epsac import (
    EPSACConfig,
    EPSACMemory,
    EPSACQP,
    EPSACStep,
    InfeasiblePolicy,
    Solver,
    build_qp,
    g_matrix,
    reference_trajectory,
)
from rtctl.control.models.iomodel import IOModel
from rtctl.control.qp import QPResult, QPStatus, make_backend, solve_unconstrained


def filtered_base_response(model: IOModel, mem: EPSACMemory, N2: int, n_t: float, e_t: float,
                           u_base_future: np.ndarray) -> np.ndarray:
    """y_base(t+k|t), k = 1..N2, by ``lfilter`` from the stored past (eq. 2.3–2.4)."""
    m = model
    # lfilter from the samples before t: ŷ(t-1).., u(t-1)..; inputs u(t)..u(t+N2) give
    # outputs ŷ(t)..ŷ(t+N2) (B[0] = 0, so the appended last input has no effect)
    zi = sps.lfiltic(m.Bd, m.A, mem.yhat[: max(m.na, 1)], mem.u[: max(m.nb, 1)])
    yhat_f, _ = sps.lfilter(m.Bd, m.A, np.concatenate([np.asarray(u_base_future, float)[:N2], [0.0]]), zi=zi)
    yhat_pred = yhat_f[1 : N2 + 1]
    if m.has_noise_model:
        n_hist = np.concatenate([[n_t], mem.n])
        e_hist = np.concatenate([[e_t], mem.e])
        zi_n = sps.lfiltic(m.C, m.D, n_hist[: max(m.nd, m.nc, 1)], e_hist[: max(m.nc, m.nd, 1)])
        n_pred = sps.lfilter(m.C, m.D, np.zeros(N2), zi=zi_n)[0]
    else:
        n_pred = np.zeros(N2)  # C/D = 1: n is white, its best prediction is 0
    return yhat_pred + n_pred


class FilteringEPSAC:
    """EPSAC with the per-step filtering and QP assembly (see the module docstring)."""

    def __init__(self, model: IOModel, config: EPSACConfig, *, u0: float = 0.0, y0: float = 0.0):
        self.model = model
        self.config = config
        self.G = g_matrix(model, config.horizons)
        self.mem = EPSACMemory(model, u0, y0)
        self._u0, self._y0 = u0, y0
        name = "active_set" if config.solver is Solver.UNCONSTRAINED else config.solver.value
        self._qp = make_backend(name)
        self._qp_relaxed = make_backend(name)

    def warm_up(self, n_steps: int = 40) -> None:
        """Same warm-up as ``EPSAC.warm_up`` (so benchmarks compare warm paths), then the
        initial memory again."""
        c = self.config.constraints
        lo = c.y_min if c.y_min is not None else -1.0
        hi = c.y_max if c.y_max is not None else 1.0
        for k in range(n_steps):
            self.step(lo + (hi - lo) * ((k * 0.37) % 1.0), hi if k % 2 else lo)
        self.step(hi + 10.0 * (hi - lo), lo)
        self.mem.fill(self.model, self._u0, self._y0)

    def disturbance_update(self, y: float) -> tuple[float, float, float]:
        m = self.model
        a, b = m.A[1:], m.Bd[1:]
        yhat = float(-a @ self.mem.yhat[: len(a)] + b @ self.mem.u[: len(b)])
        n = y - yhat
        d, c = m.D[1:], m.C[1:]
        e = n + d @ self.mem.n[: len(d)] - c @ self.mem.e[: len(c)]
        return yhat, n, float(e)

    def step(self, y: float, w, u_base: np.ndarray | None = None) -> EPSACStep:
        cfg = self.config
        hz = cfg.horizons
        yhat, n, e = self.disturbance_update(y)
        if u_base is None:
            u_base = np.full(hz.N2, self.mem.u[0])
        y_base = filtered_base_response(self.model, self.mem, hz.N2, n, e, u_base)[hz.N1 - 1 : hz.N2]
        r = reference_trajectory(y, w, hz, cfg.ref_alpha)
        qp = build_qp(self.G, y_base, r, u_base[: hz.Nu], self.mem.u[0], cfg)
        res, relaxed, held = self._solve(qp)
        dU = res.x if not held else np.full(hz.Nu, self.mem.u[0]) - u_base[: hz.Nu]
        u = float(u_base[0] + dU[0])
        c = cfg.constraints
        if c.u_max is not None:
            u = min(u, c.u_max)
        if c.u_min is not None:
            u = max(u, c.u_min)
        out = EPSACStep(
            u=u, dU=dU, u_base=u_base[: hz.Nu].copy(), y_base=y_base, y_pred=y_base + self.G @ dU, r=r,
            status=res.status, qp_iterations=res.iterations, relaxed=relaxed, held=held, yhat=yhat, n=n,
        )
        for buf, v in ((self.mem.u, u), (self.mem.yhat, yhat), (self.mem.n, n), (self.mem.e, e)):
            EPSACMemory.push(buf, v)
        return out

    def _solve(self, qp: EPSACQP) -> tuple[QPResult, bool, bool]:
        cfg = self.config
        if cfg.solver is Solver.UNCONSTRAINED or qp.M.shape[0] == 0:
            return QPResult(solve_unconstrained(qp.H, qp.f), QPStatus.OPTIMAL, 0), False, False
        res = self._qp.solve(qp.H, qp.f, qp.M, qp.N)
        if res.ok:
            return res, False, False
        if cfg.infeasible is InfeasiblePolicy.RELAX_OUTPUTS and qp.n_output_rows:
            keep = qp.M.shape[0] - qp.n_output_rows
            res2 = self._qp_relaxed.solve(qp.H, qp.f, qp.M[:keep], qp.N[:keep])
            if res2.ok:
                res2.status = res.status
                return res2, True, False
        return QPResult(np.zeros(cfg.horizons.Nu), res.status, res.iterations), False, True
