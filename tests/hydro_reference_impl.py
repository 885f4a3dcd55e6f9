"""The hydrostat controllers as they were before the fast paths of issue 21's cost item (commit
f049b89): plant-wide predictor, LM step, CNMPC, DNMPC agents and the scalar RK4 of the
controllers' model, copied verbatim (module docstrings and the shared-cost monitor left out).

Not a test module: the oracle ``tests/test_hydro_fast_paths.py`` compares the optimised code
with, trajectory by trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from plants.hydrostat import RAD_S_TO_RPM
from rtctl.apps.hydrostat.reduced_model import HydrostatModel
from rtctl.control.distributed.config_checks import require_plantwide_nepsac
from rtctl.control.linear.epsac import Horizons
from rtctl.control.models.mimo_model import MIMOModel
from rtctl.errors import ModelError


class ReferenceHydrostatModel(HydrostatModel):
    """:class:`HydrostatModel` with its RK4 as it was (and the numpy error state in force)."""

    numpy_arithmetic = True
    simulate = MIMOModel.simulate  # the public methods as they were (HydrostatModel's fast ones bypass _simulate)
    advance = MIMOModel.advance
    output = MIMOModel.output

    def _simulate(self, x, U, d, TH):
        B, N, _ = U.shape
        Y = np.empty((B, N, 2))
        c = self.c
        h = self.Ts_s / self.n_substeps
        h2, h6 = 0.5 * h, h / 6.0
        ks, bV, J, Qp, Ci, Ce, cfS, wf = c.k_s, c.bV, c.J, c.Qp, c.Ci, c.Ce, c.cfS, c.wf
        T1, T2, P2 = float(d[0]), float(d[1]), float(d[2])
        tanh = math.tanh
        ns = self.n_substeps
        Ul = U.tolist()
        THl = TH.tolist()
        for b in range(B):
            w1, w2, P1 = float(x[0]), float(x[1]), float(x[2])
            B1, B2 = THl[b]
            Ub = Ul[b]
            Yb = Y[b]
            for k in range(N):
                S1 = ks * Ub[k][0]
                S2 = ks * Ub[k][1]
                Q0 = Qp + Ci * P2
                Cs = Ci + Ce
                for _ in range(ns):
                    # stage 1
                    fr = cfS * (P1 + P2)
                    dP = P1 - P2
                    a1 = (S1 * dP - B1 * w1 - fr * tanh(w1 / wf) - T1) / J
                    a2 = (S2 * dP - B2 * w2 - fr * tanh(w2 / wf) - T2) / J
                    a3 = bV * (Q0 - Cs * P1 - S1 * w1 - S2 * w2)
                    # stage 2
                    v1, v2, p = w1 + h2 * a1, w2 + h2 * a2, P1 + h2 * a3
                    fr = cfS * (p + P2)
                    dP = p - P2
                    b1 = (S1 * dP - B1 * v1 - fr * tanh(v1 / wf) - T1) / J
                    b2 = (S2 * dP - B2 * v2 - fr * tanh(v2 / wf) - T2) / J
                    b3 = bV * (Q0 - Cs * p - S1 * v1 - S2 * v2)
                    # stage 3
                    v1, v2, p = w1 + h2 * b1, w2 + h2 * b2, P1 + h2 * b3
                    fr = cfS * (p + P2)
                    dP = p - P2
                    c1 = (S1 * dP - B1 * v1 - fr * tanh(v1 / wf) - T1) / J
                    c2 = (S2 * dP - B2 * v2 - fr * tanh(v2 / wf) - T2) / J
                    c3 = bV * (Q0 - Cs * p - S1 * v1 - S2 * v2)
                    # stage 4
                    v1, v2, p = w1 + h * c1, w2 + h * c2, P1 + h * c3
                    fr = cfS * (p + P2)
                    dP = p - P2
                    e1 = (S1 * dP - B1 * v1 - fr * tanh(v1 / wf) - T1) / J
                    e2 = (S2 * dP - B2 * v2 - fr * tanh(v2 / wf) - T2) / J
                    e3 = bV * (Q0 - Cs * p - S1 * v1 - S2 * v2)
                    w1 += h6 * (a1 + 2.0 * (b1 + c1) + e1)
                    w2 += h6 * (a2 + 2.0 * (b2 + c2) + e2)
                    P1 += h6 * (a3 + 2.0 * (b3 + c3) + e3)
                Yb[k, 0] = w1 * RAD_S_TO_RPM
                Yb[k, 1] = w2 * RAD_S_TO_RPM
            self._last_state = (w1, w2, P1)
        return Y

    def _advance(self, x, u, d, th):
        self._simulate(x, u.reshape(1, 1, 2), d, th.reshape(1, 2))
        return np.array(self._last_state)


# ---- rtctl/control/distributed/plantwide.py ----

@dataclass
class SampleContext:
    """What the controller knows at sample t (all arrays owned by the caller)."""

    x: np.ndarray  # model state x(t)
    d: np.ndarray  # measured disturbances, held over the horizon
    theta: np.ndarray  # model parameters
    noise: np.ndarray  # (n_y, N2): predicted disturbance n_i(t+k|t), k = 1..N2
    R: np.ndarray  # (n_y, n_pred): references r_i(t+k|t), k = N1..N2


def references(y_now: np.ndarray, w: np.ndarray, horizons: Horizons, alpha: float) -> np.ndarray:
    """(n_y, n_pred): r_i(t+k|t) = α r_i(t+k−1|t) + (1 − α) w_i, r_i(t|t) = y_i(t) (eq. 2.5).

    The recursion of :func:`rtctl.control.linear.epsac.reference_trajectory` run on all outputs at
    once (same operations in the same order, so bit-identical to it): O(n_y) numpy work per
    call instead of n_y Python calls, which made M agents' contexts cost O(M²).
    """
    y = np.asarray(y_now, dtype=float).reshape(-1)
    w = np.asarray(w, dtype=float).reshape(-1)
    if y.shape != w.shape:
        raise ModelError(f"references: {y.size} outputs but {w.size} set-points")
    r = np.empty((w.size, horizons.N2))
    prev = y
    for k in range(horizons.N2):
        prev = alpha * prev + (1.0 - alpha) * w
        r[:, k] = prev
    return r[:, horizons.N1 - 1 : horizons.N2]


class PlantwidePredictor:
    """Predictions, the global cost and G columns of a plant-wide :class:`MIMOModel`."""

    def __init__(self, model: MIMOModel, horizons: Horizons, *, u_min, u_max, fd_step: float = 1e-4,
                 fd_scale: float = 1.0):
        if not isinstance(model, MIMOModel):
            raise ModelError(f"model must be a MIMOModel, got {type(model).__name__}")
        if not isinstance(horizons, Horizons):
            raise ModelError(f"horizons must be a Horizons(N1, N2, Nu), got {horizons!r}")
        nu = model.n_inputs
        lo = np.broadcast_to(np.asarray(u_min, dtype=float), (nu,)).copy()
        hi = np.broadcast_to(np.asarray(u_max, dtype=float), (nu,)).copy()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ModelError(f"input bounds must be finite with u_min < u_max, got {lo} .. {hi}")
        for k, v in (("fd_step", fd_step), ("fd_scale", fd_scale)):
            if not (math.isfinite(v) and v > 0):
                raise ModelError(f"{k} must be a finite number > 0, got {v}")
        self.model = model
        self.hz = horizons
        self.u_min, self.u_max = lo, hi
        self.fd_step = float(fd_step)
        self.fd_scale = float(fd_scale)

    @property
    def n_inputs(self) -> int:
        return self.model.n_inputs

    @property
    def n_outputs(self) -> int:
        return self.model.n_outputs

    def expand(self, moves: np.ndarray) -> np.ndarray:
        """(B, n_u, Nu) moves -> (B, N2, n_u) input trajectories, last move held."""
        hz = self.hz
        B = moves.shape[0]
        U = np.empty((B, hz.N2, moves.shape[1]))
        U[:, : hz.Nu, :] = moves.transpose(0, 2, 1)
        U[:, hz.Nu :, :] = moves[:, None, :, -1]
        return U

    def predict(self, ctx: SampleContext, moves: np.ndarray) -> np.ndarray:
        """Ȳ (B, n_y, n_pred) of a batch of moves (B, n_u, Nu): model + disturbance."""
        hz = self.hz
        with np.errstate(all="ignore"):
            Y = self.model.simulate(ctx.x, self.expand(moves), ctx.d, ctx.theta)  # (B, N2, n_y)
        Y = Y.transpose(0, 2, 1) + ctx.noise[None, :, :]
        return Y[:, :, hz.N1 - 1 : hz.N2]

    def cost(self, ctx: SampleContext, Ybar: np.ndarray) -> np.ndarray:
        """Global tracking cost (6.11) of each member of Ȳ (B, n_y, n_pred); inf if not finite."""
        E = ctx.R[None, :, :] - Ybar
        V = np.einsum("bij,bij->b", E, E)
        return np.where(np.isfinite(V), V, np.inf)

    def fd_steps(self, moves: np.ndarray, inputs) -> np.ndarray:
        """Finite-difference step per (input, move), into the admissible side of the bounds."""
        sub = moves[list(inputs)]
        eps = self.fd_step * np.maximum(self.fd_scale, np.abs(sub))
        hi = self.u_max[list(inputs)][:, None]
        return np.where(sub + eps > hi, -eps, eps)

    def base_and_jacobian(self, ctx: SampleContext, moves: np.ndarray, inputs) -> tuple[np.ndarray, float, np.ndarray]:
        """(Ȳ (n_y, n_pred), V, G) at the base ``moves`` (n_u, Nu).

        G has one column per (input in ``inputs``, move m), in that order, and rows ordered
        output by output (Ȳ.ravel() order): the G_ij blocks of eq. 6.7 for the listed inputs.
        One batched simulation of 1 + len(inputs)·Nu trajectories.
        """
        Nu = self.hz.Nu
        inputs = list(inputs)
        eps = self.fd_steps(moves, inputs)
        n_col = len(inputs) * Nu
        batch = np.repeat(moves[None, :, :], 1 + n_col, axis=0)
        col = 0
        for a, j in enumerate(inputs):
            for m in range(Nu):
                col += 1
                if m < Nu - 1:
                    batch[col, j, m] += eps[a, m]  # pulse: δu_j(t+m) only
                else:
                    batch[col, j, m:] += eps[a, m]  # step: the last move is held
        Y = self.predict(ctx, batch)
        base = Y[0]
        G = (Y[1:] - base[None]).reshape(n_col, -1).T / eps.reshape(-1)[None, :]
        V = float(self.cost(ctx, base[None])[0])
        return base, V, G

    def clip_moves(self, moves: np.ndarray) -> np.ndarray:
        return np.clip(moves, self.u_min[:, None], self.u_max[:, None])


def lm_step(G: np.ndarray, e: np.ndarray, lam: float, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
    """δ = argmin ‖e − G δ‖² + λ ‖δ‖² subject to lo ≤ δ ≤ hi (eq. 5.8 / 6.10 with bounds).

    One variable: the unconstrained optimum clipped, which is exact (remark 5.2.2). More: the
    unconstrained optimum if it is inside the box, otherwise the box-constrained QP by DAQP
    (dual active set). Returns (δ, ok); ok is False only if DAQP fails (then δ = 0).
    """
    n = G.shape[1]
    H = G.T @ G + lam * np.eye(n)
    f = G.T @ e
    if n == 1:
        return np.array([min(max(f[0] / H[0, 0], lo[0]), hi[0])]), True
    x = np.linalg.solve(H, f)
    if np.all(x >= lo) and np.all(x <= hi):
        return x, True
    import daqp

    xs, _, flag, _ = daqp.solve(2.0 * H, -2.0 * f, np.zeros((0, n)), np.asarray(hi, dtype=float),
                                np.asarray(lo, dtype=float), np.zeros(n, dtype=np.int32))
    if flag != 1 or not np.all(np.isfinite(xs)):
        return np.zeros(n), False
    return np.clip(np.asarray(xs, dtype=float), lo, hi), True


# ---- rtctl/control/distributed/cnmpc.py ----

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

    def __post_init__(self):
        require_plantwide_nepsac(self, ("lam", "tol_u", "fd_step", "fd_scale"), (("max_iter", 1),))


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


class CentralNEPSAC:
    """Multivariable NEPSAC (the CNMPC of section 6.3.3). Real-time safe after construction:
    at most ``max_iter`` × (1 + lam_retries) candidate simulations per sample."""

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
            with np.errstate(all="ignore"):
                xn = self.model.advance(self.x, self.u_prev, self.d_prev, self.theta)
            if np.all(np.isfinite(xn)):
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
        while it < cfg.max_iter:
            base, V0, G = pred.base_and_jacobian(ctx, moves, inputs)
            sims += 1
            if not costs:
                costs.append(V0)
            if not math.isfinite(V0) or not np.all(np.isfinite(G)):
                guard = True
                break
            it += 1
            e = (ctx.R - base).ravel()
            lo = (lo_all - moves).ravel()
            hi = (hi_all - moves).ravel()
            lam = cfg.lam
            accepted = False
            for _ in range(cfg.lam_retries + 1):
                delta, qp_ok = lm_step(G, e, lam, lo, hi)
                qp_fail += not qp_ok
                step = float(np.max(np.abs(delta))) if delta.size else 0.0
                if step <= cfg.tol_u:
                    converged = qp_ok
                    break
                cand = moves + delta.reshape(moves.shape)
                Vc = float(pred.cost(ctx, pred.predict(ctx, cand[None]))[0])
                sims += 1
                if Vc <= V0 + cfg.cost_rtol * abs(V0):
                    moves = cand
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
        return CNMPCStep(moves[:, 0].copy(), moves.copy(), np.array(costs), it, sims, converged, guard, qp_fail,
                         self.noise.copy(), yhat)


# ---- rtctl/control/distributed/dnmpc.py ----

@dataclass(frozen=True)
class DNMPCConfig:
    """Tuning shared by all agents (section 6.3.4: N1 = 1, N2 = 5, Nu = 1, Λ = 10)."""

    horizons: Horizons = field(default_factory=lambda: Horizons(N1=1, N2=5, Nu=1))
    lam: float = 10.0  # Λ_i = λ I: LM damping = penalty on the increment U_i (6.8, 6.10)
    lam_up: float = 10.0  # λ ← lam_up·λ after a cost rise (remark 5.2.1)
    lam_retries: int = 0  # raises of λ before the infinite penalty (0: freeze at once, 6.3.3)
    ref_alpha: float = 0.0  # reference trajectory pole (0: step to the set-point)
    integrating_disturbance: bool = True  # C/D = 1/(1 − q⁻¹) (offset free); False: C/D = 1
    cost_rtol: float = 1e-9  # a candidate with V ≤ V_base (1 + cost_rtol) counts as no rise
    fd_step: float = 1e-4  # finite-difference step for G, relative to max(fd_scale, |u|)
    fd_scale: float = 1.0
    sweeps: int = 1  # exchanges per sample (coordinator only); > 1: lemma 6.2.1
    sweep_tol: float = 1e-6  # stop sweeping when no agent moved more than this
    rebase_disturbance: bool = True  # n_j on the receiver's own copy: y_j − ŷ_j(own copy) (module doc)

    def __post_init__(self):
        require_plantwide_nepsac(self, ("lam", "fd_step", "fd_scale", "sweep_tol"), (("sweeps", 1),))


@dataclass(frozen=True)
class Message:
    """What agent i sends after its update (algorithm 9, step (c))."""

    seq: int  # sample index t + 1 of the sender's update (0: nothing sent yet)
    U: np.ndarray  # U_i,base after the update, u_i(t..t+Nu−1); U[0] is what it applies
    n: float  # its disturbance estimate n_i(t)
    theta: np.ndarray  # the model parameters it owns (learned by its RLS), may be empty
    yhat: float = math.nan  # its copy's model output ŷ_i(t), so that ŷ_i + n_i = y_i(t)

    @classmethod
    def empty(cls, Nu: int, n_theta: int = 0) -> "Message":
        return cls(0, np.zeros(Nu), 0.0, np.zeros(n_theta))


@dataclass
class CoordinateStep:
    """One coordinate update of input j on the global cost (steps (a)–(b))."""

    input: int
    V_before: float
    V_after: float
    delta: np.ndarray  # accepted increment of the moves (0 when frozen)
    lam: float  # penalty of the accepted step (inf when frozen)
    trials: int  # candidates simulated
    frozen: bool  # the infinite penalty was imposed (a cost rise refused)
    qp_ok: bool = True


def coordinate_step(pred: PlantwidePredictor, ctx: SampleContext, moves: np.ndarray, j: int, cfg: DNMPCConfig) -> CoordinateStep:
    """Update ``moves[j]`` in place: the LM step of eq. 6.10 with the freeze of theorem 6.2.1."""
    base, V0, G = pred.base_and_jacobian(ctx, moves, [j])
    e = (ctx.R - base).ravel()
    lo = pred.u_min[j] - moves[j]
    hi = pred.u_max[j] - moves[j]
    lam = cfg.lam
    trials = 0
    qp_ok = True
    if not math.isfinite(V0) or not np.all(np.isfinite(G)):
        return CoordinateStep(j, V0, V0, np.zeros_like(moves[j]), math.inf, 0, True, False)
    for _ in range(cfg.lam_retries + 1):
        delta, ok = lm_step(G, e, lam, lo, hi)
        qp_ok = qp_ok and ok
        if float(np.max(np.abs(delta))) <= 1e-12:
            return CoordinateStep(j, V0, V0, np.zeros_like(delta), lam, trials, False, qp_ok)
        cand = moves.copy()
        cand[j] += delta
        trials += 1
        Vc = float(pred.cost(ctx, pred.predict(ctx, cand[None]))[0])
        if Vc <= V0 + cfg.cost_rtol * abs(V0):
            moves[j] = cand[j]
            return CoordinateStep(j, V0, Vc, delta, lam, trials, False, qp_ok)
        lam *= cfg.lam_up
    return CoordinateStep(j, V0, V0, np.zeros_like(moves[j]), math.inf, trials, True, qp_ok)


@dataclass
class AgentStep:
    """What an agent did at one sample."""

    k: int
    u: float  # applied u_i(t)
    U: np.ndarray  # its U_i,base after the update
    own: CoordinateStep  # its update (V_before → V_after of the global cost)
    estimates: list = field(default_factory=list)  # CoordinateSteps run for lost neighbours
    lost: tuple = ()  # neighbours whose message was missing/stale this sample
    n: float = 0.0  # own disturbance estimate n_i(t)
    yhat: np.ndarray | None = None  # model outputs ŷ(t) of its copy


@dataclass(frozen=True)
class PreviousSample:
    """Sample t−1 as an agent knows it once the messages of t arrived (for its learner)."""

    u: np.ndarray  # all inputs applied at t−1 (own, received or estimated)
    y: np.ndarray  # outputs at t−1: ŷ of its copy + the disturbance estimates of t−1
    d: np.ndarray
    theta: np.ndarray


class DNMPCAgent:
    """Agent ``index`` of algorithm 9. ``order`` is the sequence of agent indices.

    Per sample: :meth:`receive` (messages in, model copy advanced to t), :meth:`observe`
    (own measurement, set-points, measured disturbances, optionally its newly learned
    parameters), :meth:`optimise` (steps (a)–(b), plus the estimates of lost neighbours),
    :meth:`commit` (step (c): the message to send; step (d): ``u``). Real-time safe after
    construction: bounded work (1 + lam_retries candidates per coordinate step).
    """

    def __init__(self, index: int, order: Sequence[int], model: MIMOModel, config: DNMPCConfig, *,
                 u_min, u_max, u0, x0=None, theta0=None, param_owner: Sequence[int] | None = None):
        if not isinstance(config, DNMPCConfig):
            raise ModelError(f"config must be a DNMPCConfig, got {type(config).__name__}")
        M = model.n_inputs
        if model.n_outputs != M:
            raise ModelError(f"DNMPC needs a square plant (one input and one output per agent), got "
                             f"{model.n_inputs} inputs and {model.n_outputs} outputs")
        order = [int(a) for a in order]
        if sorted(order) != list(range(M)):
            raise ModelError(f"order must be a permutation of the agents 0..{M - 1}, got {order}")
        if not 0 <= index < M:
            raise ModelError(f"agent index must be in 0..{M - 1}, got {index}")
        self.i = int(index)
        self.order = order
        self.pos = {a: p for p, a in enumerate(order)}
        self.model = model
        self.cfg = config
        self.pred = PlantwidePredictor(model, config.horizons, u_min=u_min, u_max=u_max, fd_step=config.fd_step,
                                       fd_scale=config.fd_scale)
        u0 = np.broadcast_to(np.asarray(u0, dtype=float), (M,)).copy()
        if not np.all((u0 >= self.pred.u_min) & (u0 <= self.pred.u_max)):
            raise ModelError(f"u0 = {u0} is outside the input bounds {self.pred.u_min} .. {self.pred.u_max}")
        self.u0 = u0
        self.x0 = np.array(model.x0 if x0 is None else x0, dtype=float).reshape(model.n_states)
        self.theta0 = np.array(model.theta0 if theta0 is None else theta0, dtype=float).reshape(model.n_params)
        owner = [-1] * model.n_params if param_owner is None else [int(o) for o in param_owner]
        if len(owner) != model.n_params or any(not -1 <= o < M for o in owner):
            raise ModelError(f"param_owner must give an agent index (or -1) for each of the {model.n_params} parameters")
        self.param_owner = owner
        self._owned = {a: [p for p, o in enumerate(owner) if o == a] for a in range(M)}
        self.own_params = self._owned[self.i]
        self.neighbours = [a for a in order if a != self.i]
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        M, Nu = self.model.n_inputs, self.cfg.horizons.Nu
        self.k = -1
        self.x = self.x0.copy()
        self.u_cur = self.u0.copy()  # inputs of sample self.k (u(−1) = u0 at start)
        self.d_cur = np.asarray(self.model.d0, dtype=float).copy()
        self.theta_cur = self.theta0.copy()  # parameters in force at sample self.k
        self.theta = self.theta0.copy()  # latest known values (own learned + received)
        self.noise = np.zeros(M)  # latest n_j(t) known for every output
        self.noise_prev = np.zeros(M)
        self.traj = np.repeat(self.u0[:, None], Nu, axis=1)  # U_j trajectories known at self.k
        self.moves = self.traj.copy()
        self.status: dict[int, str] = {}
        self.ctx: SampleContext | None = None
        self.yhat = self.model.output(self.x)
        self.lost_samples = 0  # samples with at least one neighbour lost
        self.msgs_prev: dict[int, Message] = {}

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _shift(U: np.ndarray) -> np.ndarray:
        return np.concatenate([U[1:], U[-1:]])

    def _expected_seq(self, j: int, k: int) -> int:
        return k + 1 if self.pos[j] < self.pos[self.i] else k

    # -- per sample ------------------------------------------------------------------------
    def receive(self, k: int, inbox: Mapping[int, Message]) -> PreviousSample:
        """Classify the neighbours' messages, complete the inputs of t−1, advance the copy to t."""
        if int(k) != k or k < 0 or k <= self.k:
            raise ModelError(f"agent {self.i}: sample index must increase (got {k} after {self.k})")
        k = int(k)
        status = {}
        for j in self.neighbours:
            msg = inbox.get(j)
            exp = self._expected_seq(j, k)
            if exp == 0:
                status[j] = "startup"  # a later agent has not run yet at t = 0
            elif msg is not None and int(msg.seq) == exp:
                status[j] = "fresh"
            else:
                status[j] = "lost"
        prev_noise = self.noise.copy()
        # inputs and parameters of sample k−1 (= self.k), as far as the messages tell
        for j in self.neighbours:
            if self.pos[j] > self.pos[self.i] and status[j] == "fresh":
                msg = inbox[j]
                self.u_cur[j] = float(msg.U[0])
                self.traj[j] = np.asarray(msg.U, dtype=float)
                nj = self._rebased(msg, self.yhat[j])
                prev_noise[j] = nj
                self.noise[j] = nj
                self._store_theta(j, msg, self.theta_cur)
                self._store_theta(j, msg, self.theta)
        prev = PreviousSample(self.u_cur.copy(), self.yhat + prev_noise, self.d_cur.copy(), self.theta_cur.copy())
        if self.k >= 0:
            for _ in range(k - self.k):
                with np.errstate(all="ignore"):
                    xn = self.model.advance(self.x, self.u_cur, self.d_cur, self.theta_cur)
                if np.all(np.isfinite(xn)):
                    self.x = xn
        else:
            for _ in range(k):  # first sample later than t = 0: the plant held u0 until now
                self.x = self.model.advance(self.x, self.u_cur, self.d_cur, self.theta_cur)
        self.k = k
        yhat_k = self.model.output(self.x)
        # what sample k brings: earlier agents' fresh trajectories, everyone else shifted
        moves = np.empty_like(self.traj)
        for j in range(self.model.n_inputs):
            st = "own" if j == self.i else status[j]
            if st == "fresh" and self.pos[j] < self.pos[self.i]:
                msg = inbox[j]
                moves[j] = np.asarray(msg.U, dtype=float)
                self.u_cur[j] = float(msg.U[0])
                self.noise[j] = self._rebased(msg, yhat_k[j])
                self._store_theta(j, msg, self.theta)
            elif st == "startup":
                moves[j] = self.traj[j]
            else:
                moves[j] = self._shift(self.traj[j])
        self.moves = self.pred.clip_moves(moves)
        self.status = status
        self.msgs_prev = dict(inbox)
        return prev

    def _rebased(self, msg: Message, own_yhat: float) -> float:
        """The sender's disturbance estimate, re-based on this agent's copy if configured."""
        if self.cfg.rebase_disturbance and math.isfinite(msg.yhat) and math.isfinite(own_yhat):
            return float(msg.yhat + msg.n - own_yhat)
        return float(msg.n)

    def _store_theta(self, j: int, msg: Message, target: np.ndarray) -> None:
        owned = self._owned[j]  # precomputed: a scan of param_owner here made M agents cost O(M³)
        th = np.asarray(msg.theta, dtype=float).reshape(-1)
        if owned and th.size == len(owned) and np.all(np.isfinite(th)):
            target[owned] = th

    def observe(self, y_own: float, w, d, theta_own=None) -> SampleContext:
        """Own measurement y_i(t), all set-points, measured disturbances, own learned θ."""
        M = self.model.n_inputs
        w = np.asarray(w, dtype=float).reshape(M)
        d = np.asarray(d, dtype=float).reshape(self.model.n_disturbances)
        if theta_own is not None:
            th = np.asarray(theta_own, dtype=float).reshape(len(self.own_params))
            self.theta[self.own_params] = th
        self.d_cur = d.copy()
        self.theta_cur = self.theta.copy()
        self.yhat = self.model.output(self.x)
        if math.isfinite(y_own) and math.isfinite(self.yhat[self.i]):
            self.noise[self.i] = float(y_own) - float(self.yhat[self.i])
        self.ctx = self._context(w)
        return self.ctx

    def _context(self, w: np.ndarray) -> SampleContext:
        hz = self.cfg.horizons
        n = self.noise if self.cfg.integrating_disturbance else np.zeros_like(self.noise)
        y_now = self.yhat + self.noise
        self._w = w
        return SampleContext(self.x.copy(), self.d_cur.copy(), self.theta.copy(),
                             np.repeat(n[:, None], hz.N2, axis=1), references(y_now, w, hz, self.cfg.ref_alpha))

    def optimise(self) -> AgentStep:
        """Estimates of lost earlier neighbours, own update, estimates of lost later ones."""
        if self.ctx is None:
            raise ModelError("observe() must be called before optimise()")
        est = []
        me = self.pos[self.i]
        lost = tuple(j for j in self.order if j != self.i and self.status.get(j) == "lost")
        for j in lost:
            if self.pos[j] < me:
                est.append(coordinate_step(self.pred, self.ctx, self.moves, j, self.cfg))
                self.u_cur[j] = float(self.moves[j, 0])
        own = coordinate_step(self.pred, self.ctx, self.moves, self.i, self.cfg)
        for j in lost:
            if self.pos[j] > me:
                est.append(coordinate_step(self.pred, self.ctx, self.moves, j, self.cfg))
        if lost:
            self.lost_samples += 1
        return AgentStep(self.k, float(self.moves[self.i, 0]), self.moves[self.i].copy(), own, est, lost,
                         float(self.noise[self.i]), self.yhat.copy())

    def refine(self, inbox: Mapping[int, Message]) -> CoordinateStep:
        """Another update of the same sample with everyone's newest trajectories (lemma 6.2.1)."""
        for j in self.neighbours:
            msg = inbox.get(j)
            if msg is not None and int(msg.seq) == self.k + 1:
                self.moves[j] = np.asarray(msg.U, dtype=float)
                self.noise[j] = self._rebased(msg, self.yhat[j])
        self.ctx = self._context(self._w)
        return coordinate_step(self.pred, self.ctx, self.moves, self.i, self.cfg)

    def commit(self) -> Message:
        """Step (c)/(d): store U_i,base, apply its first move, return the message to send."""
        self.traj = self.moves.copy()
        # inputs of this sample as known now: own, received or estimated; later agents' entries
        # are placeholders until their messages arrive at the next receive()
        self.u_cur = self.moves[:, 0].copy()
        return Message(self.k + 1, self.moves[self.i].copy(), float(self.noise[self.i]), self.theta[self.own_params].copy(),
                       float(self.yhat[self.i]))

    def hold(self, k: int, u_applied: float) -> None:
        """The runtime applied ``u_applied`` at sample k without this agent's update (a fault
        policy held or replaced its output): keep the copy's input memory consistent."""
        if self.k == k:
            self.u_cur[self.i] = float(u_applied)
            self.traj[self.i] = np.full(self.cfg.horizons.Nu, float(u_applied))


@dataclass
class CoordinatedStep:
    u: np.ndarray  # applied inputs
    steps: list  # AgentStep per agent (index = agent)
    sweeps: int  # exchanges done
    refinements: list = field(default_factory=list)  # CoordinateSteps of sweeps 2.. (order of execution)


class SequentialDNMPC:
    """M agents run in one place with in-memory messages (algorithm 9; lemma 6.2.1 if sweeps > 1)."""

    def __init__(self, model: MIMOModel, config: DNMPCConfig, *, u_min, u_max, u0, order: Sequence[int] | None = None,
                 x0=None, theta0=None, param_owner: Sequence[int] | None = None):
        M = model.n_inputs
        self.order = list(range(M)) if order is None else [int(a) for a in order]
        self.cfg = config
        self.agents = [DNMPCAgent(a, self.order, model, config, u_min=u_min, u_max=u_max, u0=u0, x0=x0,
                                  theta0=theta0, param_owner=param_owner) for a in range(M)]
        n_th = [len(a.own_params) for a in self.agents]
        self.messages = {a: Message.empty(config.horizons.Nu, n_th[a]) for a in range(M)}

    def reset(self) -> None:
        for a in self.agents:
            a.reset()
        self.messages = {a: Message.empty(self.cfg.horizons.Nu, len(self.agents[a].own_params)) for a in self.messages}

    def run_agent(self, a: int, k: int, y_a: float, w, d, *, deliver: bool = True) -> AgentStep:
        """Agent ``a``'s part of sample k (receive, observe, optimise, commit), messages in memory.

        :meth:`step` calls it for every agent in order; a caller that wants each agent's own
        cost (the scaling study times every agent separately) calls it itself, in ``order``.
        """
        ag = self.agents[a]
        ag.receive(k, {j: m for j, m in self.messages.items() if j != a})
        ag.observe(y_a, w, d)
        res = ag.optimise()
        msg = ag.commit()
        if deliver:
            self.messages[a] = msg
        return res

    def step(self, k: int, y, w, d, *, drop: Sequence[int] = ()) -> CoordinatedStep:
        """One sample. Messages of the agents listed in ``drop`` are not delivered (a test of
        the communication-loss mode without a transport)."""
        y = np.asarray(y, dtype=float)
        steps: list = [None] * len(self.agents)
        for a in self.order:
            steps[a] = self.run_agent(a, k, float(y[a]), w, d, deliver=a not in drop)
        refinements = []
        sweeps = 1
        while sweeps < self.cfg.sweeps:
            sweeps += 1
            moved = 0.0
            for a in self.order:
                ag = self.agents[a]
                cs = ag.refine({j: m for j, m in self.messages.items() if j != a})
                refinements.append(cs)
                moved = max(moved, float(np.max(np.abs(cs.delta))))
                self.messages[a] = ag.commit()
            if moved <= self.cfg.sweep_tol:
                break
        for a in self.order:
            steps[a].u = float(self.agents[a].moves[a, 0])
            steps[a].U = self.agents[a].moves[a].copy()
        u = np.array([self.agents[a].u_cur[a] for a in range(len(self.agents))])
        return CoordinatedStep(u, steps, sweeps, refinements)


# ---- main at 89da1fa (before issue 21's per-sample overhead removal, branch dnmpcfast21) ----
# The plant-wide predictor's methods and the references as they were then, copied verbatim, on
# the current class (constructor and clip_moves unchanged since). With ReferenceHydrostatModel
# (MIMOModel's public simulate/advance/output and the RK4 as it was) under it, a controller
# built on this predictor computes what main's did.

from rtctl.control.distributed import plantwide as _plantwide  # noqa: E402


def references_main(y_now: np.ndarray, w: np.ndarray, horizons: Horizons, alpha: float) -> np.ndarray:
    """(n_y, n_pred): r_i(t+k|t) = α r_i(t+k−1|t) + (1 − α) w_i, r_i(t|t) = y_i(t) (eq. 2.5).

    The recursion of :func:`rtctl.control.linear.epsac.reference_trajectory` run on all outputs at
    once (same operations in the same order, so bit-identical to it): O(n_y) numpy work per
    call instead of n_y Python calls, which made M agents' contexts cost O(M²).
    """
    y = np.asarray(y_now, dtype=float).reshape(-1)
    w = np.asarray(w, dtype=float).reshape(-1)
    if y.shape != w.shape:
        raise ModelError(f"references: {y.size} outputs but {w.size} set-points")
    if alpha == 0.0 and np.isfinite(y).all():
        # 0·r + 1·w = w exactly for finite r: the step to the set-point without the recursion
        return np.repeat(w[:, None], horizons.N2 - horizons.N1 + 1, axis=1)
    r = np.empty((w.size, horizons.N2))
    prev = y
    for k in range(horizons.N2):
        prev = alpha * prev + (1.0 - alpha) * w
        r[:, k] = prev
    return r[:, horizons.N1 - 1 : horizons.N2]


class MainPlantwidePredictor(_plantwide.PlantwidePredictor):
    """:class:`PlantwidePredictor` with main's (89da1fa) predict, cost, fd steps and Jacobian."""

    def expand(self, moves: np.ndarray) -> np.ndarray:
        """(B, n_u, Nu) moves -> (B, N2, n_u) input trajectories, last move held."""
        hz = self.hz
        if hz.Nu == 1:
            return np.repeat(moves.transpose(0, 2, 1), hz.N2, axis=1)
        B = moves.shape[0]
        U = np.empty((B, hz.N2, moves.shape[1]))
        U[:, : hz.Nu, :] = moves.transpose(0, 2, 1)
        U[:, hz.Nu :, :] = moves[:, None, :, -1]
        return U

    def predict(self, ctx: SampleContext, moves: np.ndarray) -> np.ndarray:
        """Ȳ (B, n_y, n_pred) of a batch of moves (B, n_u, Nu): model + disturbance."""
        hz = self.hz
        if self.numpy_arithmetic:
            with np.errstate(all="ignore"):
                Y = self.model.simulate(ctx.x, self.expand(moves), ctx.d, ctx.theta)  # (B, N2, n_y)
        else:  # scalar-arithmetic model: numpy's error state does not apply (saves its enter/exit)
            Y = self.model.simulate(ctx.x, self.expand(moves), ctx.d, ctx.theta)
        Y = Y.transpose(0, 2, 1) + ctx.noise[None, :, :]
        return Y[:, :, hz.N1 - 1 : hz.N2]

    def cost(self, ctx: SampleContext, Ybar: np.ndarray) -> np.ndarray:
        """Global tracking cost (6.11) of each member of Ȳ (B, n_y, n_pred); inf if not finite."""
        E = ctx.R[None, :, :] - Ybar
        V = np.einsum("bij,bij->b", E, E)
        if np.isfinite(V).all():
            return V
        return np.where(np.isfinite(V), V, np.inf)

    def fd_steps(self, moves: np.ndarray, inputs) -> np.ndarray:
        """Finite-difference step per (input, move), into the admissible side of the bounds."""
        inputs = list(inputs)
        sub = moves[inputs]
        eps = self.fd_step * np.maximum(self.fd_scale, np.abs(sub))
        hi = self.u_max[inputs][:, None]
        return np.where(sub + eps > hi, -eps, eps)

    def base_and_jacobian(self, ctx: SampleContext, moves: np.ndarray, inputs,
                          known: tuple[np.ndarray, float] | None = None) -> tuple[np.ndarray, float, np.ndarray]:
        """(Ȳ (n_y, n_pred), V, G) at the base ``moves`` (n_u, Nu).

        G has one column per (input in ``inputs``, move m), in that order, and rows ordered
        output by output (Ȳ.ravel() order): the G_ij blocks of eq. 6.7 for the listed inputs.
        One batched simulation of 1 + len(inputs)·Nu trajectories; with ``known`` = (Ȳ, V) of
        these very ``moves`` in this very context (an LM iterate whose candidate was just
        simulated and accepted), the base is not simulated again: len(inputs)·Nu trajectories,
        and the same Ȳ, V and G (the model is deterministic per batch member).
        """
        Nu = self.hz.Nu
        inputs = list(inputs)
        eps = self.fd_steps(moves, inputs)
        n_col = len(inputs) * Nu
        off = 1 if known is None else 0
        batch = np.repeat(moves[None, :, :], off + n_col, axis=0)
        col = off - 1
        for a, j in enumerate(inputs):
            for m in range(Nu):
                col += 1
                if m < Nu - 1:
                    batch[col, j, m] += eps[a, m]  # pulse: δu_j(t+m) only
                else:
                    batch[col, j, m:] += eps[a, m]  # step: the last move is held
        Y = self.predict(ctx, batch)
        if known is None:
            base = Y[0]
            V = float(self.cost(ctx, base[None])[0])
            Yp = Y[1:]
        else:
            base, V = known
            Yp = Y
        G = (Yp - base[None]).reshape(n_col, -1).T / eps.reshape(-1)[None, :]
        return base, V, G
