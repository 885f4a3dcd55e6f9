"""Centralised NMPC: multivariable NEPSAC over all inputs at once (thesis section 6.2.1, 6.3.3).

The baseline DNMPC is compared against: the same global cost (6.8) and the same plant-wide
model, minimised over the joint increments [U_1, .., U_M] (n_u·Nu variables) by NEPSAC's
Levenberg–Marquardt iteration (section 5.2): G for every input move by finite differences in
one batched simulation (the base of an iterate is the candidate accepted at the previous one,
already simulated: ``reuse_candidate``, same numbers, one trajectory fewer per iteration), the joint box-constrained QP (DAQP) of
min ‖R − Ȳ − G δ‖² + λ‖δ‖², the candidate checked on the nonlinear model, λ raised after a
cost rise (remark 5.2.1) and the previous iterate kept when ``lam_retries`` raises did not
help (infinite penalty). Iterates until the step is below ``tol_u`` (a stationary point of V
within the bounds) or ``max_iter``.

Two variants (``variant``), the same cost, model, λ guard and stopping test |δ|∞ ≤ ``tol_u``:

* ``"lm"`` (the default, the comparator of the headline keys): at most ``max_iter`` iterations
  per sample; the step is :func:`~rtctl.control.distributed.plantwide.lm_step` (scalar division
  or 2×2 Cramer's rule, DAQP only when the closed form leaves the box);
* ``"thesis"``: the CNMPC as section 6.2.1 describes it — NEPSAC's recursion of (6.10)
  "within the same sampling period, until δu converges to 0", with constraints on
  [U_1 × U_2] that "can only be solved by quadratic programming": iterations until
  |δ|∞ ≤ ``tol_u``, with ``thesis_max_iter`` only as a safety cap (``CNMPCStep.cap_hit`` says
  when it stopped the recursion), and every step a QP solved by ``qp_solver``
  (:func:`~rtctl.control.distributed.qp_step.qp_lm_step`), active bound or not.

The disturbance model and references are those of the agents (n_i = y_i − ŷ_i through an
integrator, eq. 6.5), with one difference in information: CNMPC measures every output itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rtctl.control.distributed.config_checks import require_plantwide_nepsac
from rtctl.control.linear.epsac import Horizons
from rtctl.control.models.mimo_model import MIMOModel
from rtctl.control.distributed.plantwide import PlantwidePredictor, SampleContext, lm_step, references
from rtctl.control.distributed.qp_step import QP_SOLVERS, qp_lm_step
from rtctl.errors import ModelError


CNMPC_VARIANTS = ("lm", "thesis")


@dataclass(frozen=True)
class CNMPCConfig:
    horizons: Horizons = field(default_factory=lambda: Horizons(N1=1, N2=5, Nu=1))
    lam: float = 10.0  # Λ = λ I (section 6.3.3: Λ = 10·I)
    lam_up: float = 10.0
    lam_retries: int = 4  # λ raises per iteration before the previous iterate is kept
    max_iter: int = 10  # LM iterations (joint QP solves) per sample
    tol_u: float = 1e-3  # step tolerance [input units]: U_base has converged
    ref_alpha: float = 0.0
    integrating_disturbance: bool = True
    cost_rtol: float = 1e-9
    fd_step: float = 1e-4
    fd_scale: float = 1.0
    reuse_candidate: bool = True  # an accepted candidate's Ȳ is the next iterate's base (not re-simulated)
    variant: str = "lm"  # "lm": ≤ max_iter closed-form steps; "thesis": to tol_u, QP steps (module docstring)
    thesis_max_iter: int = 1000  # safety cap of the "thesis" variant's recursion (reported when hit)
    qp_solver: str = "daqp"  # the "thesis" variant's QP solver (qp_step.QP_SOLVERS)

    def __post_init__(self):
        require_plantwide_nepsac(self, ("lam", "tol_u", "fd_step", "fd_scale"),
                                 (("max_iter", 1), ("thesis_max_iter", 1)))
        if self.variant not in CNMPC_VARIANTS:
            raise ModelError(f"variant must be one of {', '.join(CNMPC_VARIANTS)}, got {self.variant!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise ModelError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, got {self.qp_solver!r}")

    @property
    def iteration_limit(self) -> int:
        """Iterations per sample at most: ``max_iter`` ("lm") or the safety cap ("thesis")."""
        return self.thesis_max_iter if self.variant == "thesis" else self.max_iter


@dataclass
class CNMPCStep:
    u: np.ndarray  # applied u(t), all inputs
    moves: np.ndarray  # (n_u, Nu) optimal trajectories
    cost_trace: np.ndarray  # V of the initial base and of every accepted iterate (non-increasing)
    iterations: int  # LM steps computed
    simulations: int  # batched model simulations
    converged: bool
    guard_fired: bool  # a cost rise was refused with the infinite penalty
    qp_failures: int
    n: np.ndarray  # disturbance estimates n(t)
    yhat: np.ndarray
    cap_hit: bool = False  # the iteration limit stopped the recursion before |δ| ≤ tol_u (nor the guard)


class CentralNEPSAC:
    """Multivariable NEPSAC (the CNMPC of section 6.3.3). Real-time safe after construction:
    at most ``iteration_limit`` × (1 + lam_retries) candidate simulations per sample."""

    def __init__(self, model: MIMOModel, config: CNMPCConfig, *, u_min, u_max, u0, x0=None, theta0=None):
        if not isinstance(config, CNMPCConfig):
            raise ModelError(f"config must be a CNMPCConfig, got {type(config).__name__}")
        self.model = model
        self.cfg = config
        self.pred = PlantwidePredictor(model, config.horizons, u_min=u_min, u_max=u_max, fd_step=config.fd_step,
                                       fd_scale=config.fd_scale)
        M = model.n_inputs
        u0 = np.broadcast_to(np.asarray(u0, dtype=float), (M,)).copy()
        if not np.all((u0 >= self.pred.u_min) & (u0 <= self.pred.u_max)):
            raise ModelError(f"u0 = {u0} is outside the input bounds {self.pred.u_min} .. {self.pred.u_max}")
        self.u0 = u0
        self.x0 = np.array(model.x0 if x0 is None else x0, dtype=float).reshape(model.n_states)
        self.theta0 = np.array(model.theta0 if theta0 is None else theta0, dtype=float).reshape(model.n_params)
        self.reset()

    def reset(self) -> None:
        Nu = self.cfg.horizons.Nu
        self.k = -1
        self.x = self.x0.copy()
        self.u_prev = self.u0.copy()
        self.d_prev = np.asarray(self.model.d0, dtype=float).copy()
        self.theta = self.theta0.copy()
        self.moves = np.repeat(self.u0[:, None], Nu, axis=1)
        self.noise = np.zeros(self.model.n_outputs)

    def step(self, k: int, y, w, d, theta=None) -> CNMPCStep:
        """u(t) from all outputs y(t), set-points w, measured disturbances d."""
        if int(k) != k or k < 0 or k <= self.k:
            raise ModelError(f"CNMPC: sample index must increase (got {k} after {self.k})")
        cfg, hz, pred = self.cfg, self.cfg.horizons, self.pred
        n_adv = k - self.k if self.k >= 0 else k
        for _ in range(n_adv):
            if pred.numpy_arithmetic:
                with np.errstate(all="ignore"):
                    xn = self.model.advance(self.x, self.u_prev, self.d_prev, self.theta)
            else:
                xn = self.model.advance(self.x, self.u_prev, self.d_prev, self.theta)
            if np.isfinite(xn).all():
                self.x = xn
        self.k = int(k)
        if theta is not None:
            self.theta = np.asarray(theta, dtype=float).reshape(self.model.n_params).copy()
        y = np.asarray(y, dtype=float).reshape(self.model.n_outputs)
        d = np.asarray(d, dtype=float).reshape(self.model.n_disturbances)
        yhat = self.model.output(self.x)
        ok = np.isfinite(y) & np.isfinite(yhat)
        self.noise = np.where(ok, y - yhat, self.noise)
        n = self.noise if cfg.integrating_disturbance else np.zeros_like(self.noise)
        ctx = SampleContext(self.x.copy(), d, self.theta.copy(), np.repeat(n[:, None], hz.N2, axis=1),
                            references(yhat + self.noise, w, hz, cfg.ref_alpha))
        moves = pred.clip_moves(np.concatenate([self.moves[:, 1:], self.moves[:, -1:]], axis=1))
        inputs = list(range(self.model.n_inputs))
        costs = []
        sims = 0
        converged = guard = False
        qp_fail = 0
        it = 0
        lo_all = pred.u_min[:, None]
        hi_all = pred.u_max[:, None]
        known = None  # (Ȳ, V) of the accepted candidate: the next iterate's base, not simulated again
        limit = cfg.iteration_limit
        thesis = cfg.variant == "thesis"
        while it < limit:
            base, V0, G = pred.base_and_jacobian(ctx, moves, inputs, known if cfg.reuse_candidate else None)
            sims += 1
            if not costs:
                costs.append(V0)
            if not math.isfinite(V0) or not np.isfinite(G).all():
                guard = True
                break
            it += 1
            e = (ctx.R - base).ravel()
            lo = (lo_all - moves).ravel()
            hi = (hi_all - moves).ravel()
            lam = cfg.lam
            accepted = False
            for _ in range(cfg.lam_retries + 1):
                if thesis:
                    delta, qp_ok = qp_lm_step(G, e, lam, lo, hi, cfg.qp_solver)
                else:
                    delta, qp_ok = lm_step(G, e, lam, lo, hi)
                qp_fail += not qp_ok
                step = float(np.abs(delta).max()) if delta.size else 0.0
                if step <= cfg.tol_u:
                    converged = qp_ok
                    break
                cand = moves + delta.reshape(moves.shape)
                Yc = pred.predict(ctx, cand[None])
                Vc = float(pred.cost(ctx, Yc)[0])
                sims += 1
                if Vc <= V0 + cfg.cost_rtol * abs(V0):
                    moves = cand
                    known = (Yc[0], Vc)
                    costs.append(Vc)
                    accepted = True
                    break
                lam *= cfg.lam_up
            if converged:
                break
            if not accepted:
                guard = True
                break
        self.moves = moves
        self.u_prev = moves[:, 0].copy()
        self.d_prev = d.copy()
        cap_hit = not converged and not guard and it >= limit
        return CNMPCStep(moves[:, 0].copy(), moves.copy(), np.array(costs), it, sims, converged, guard, qp_fail,
                         self.noise.copy(), yhat, cap_hit)
