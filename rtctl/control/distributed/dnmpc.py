"""Distributed nonlinear MPC: sequential cooperative NEPSAC agents (thesis section 6.2.1).

Agent i owns input u_i and measures output y_i of a square plant (n_u = n_y = M agents) and
holds a copy of the plant-wide model (remark 6.2.1). Once per sample, in a fixed order
(algorithm 9), each agent

(a) minimises the *global* cost V of eq. 6.8 over its own increments U_i, the other inputs
    fixed at their latest communicated trajectories (eq. 6.9): one NEPSAC / Levenberg–Marquardt
    step δU_i = (G_·iᵀ G_·i + Λ_i)⁻¹ G_·iᵀ (R − Ȳ) (eq. 6.10, all outputs stacked), clipped to
    the input bounds (Nu = 1, remark 5.2.2) or the box-constrained QP (Nu > 1);
(b) checks the candidate on the nonlinear model: if the global cost would rise, the penalty is
    raised (λ ← lam_up·λ, ``lam_retries`` times, remark 5.2.1) and finally made infinite —
    the input is frozen at its base (theorem 6.2.1, section 6.3.3), so V never increases
    across an agent update;
(c) updates U_i,base and communicates it with its disturbance estimate n_i(t) (a
    :class:`Message`); (d) applies u_i(t), the first move.

Agents earlier in the order have already updated when a later agent runs (it gets U_j(t));
later ones are known by their previous trajectory U_j(t−1) shifted by one sample, the last
move repeated (eq. 6.9's U_2base^{*−1}). A message carries its sample index (``seq`` = t + 1),
so an agent knows which case it has — whatever transport delivered it (in-process signals,
CAN frames).

Communication loss: a neighbour whose message is not the expected one is *lost*. The agent
then estimates the neighbour's input by running the neighbour's update itself (same global
cost, on its own model copy), at the neighbour's place in the order, and holds the
neighbour's last disturbance estimate (the prediction of an integrated disturbance,
C/D = 1/(1 − q⁻¹)), until messages come again (section 6.2.1, after algorithm 9).

Model copies are independent (parallel) models driven by the applied inputs: an agent knows
its own and receives the others' (the first move of their U_base); in nominal operation all
copies are identical, so every agent evaluates the same V. During a communication loss the
copies drift apart (each uses its estimate of the other inputs). A message therefore also
carries the sender's ŷ_j(t), and with ``rebase_disturbance`` (default) the receiver uses
n_j = (ŷ_j + n_j)_sender − ŷ_j(own copy) = y_j(t) − ŷ_j(own copy): identical to the sent n_j
while the copies agree, and consistent with the receiver's copy after they drifted (without
it the drift decays only with the plant's slow mode; both are measured in the tests).

:class:`SequentialDNMPC` runs M agents in one place, passing messages in order, and with
``sweeps > 1`` iterates the exchange within the sample until no agent moves (coordinate
descent, lemma 6.2.1), which converges to the centralised NMPC's local optimum.

Each agent's freeze makes its own V_after ≤ V_before true by construction, in its own
context. :class:`SharedCostMonitor` checks theorem 6.2.1 where it can fail: the global cost
(6.8) of a whole sample, before and after all agents' updates, in one context shared by all of
them (everyone's n(t)), on an independent implementation of the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from rtctl.control.distributed.config_checks import require_plantwide_nepsac
from rtctl.control.linear.epsac import Horizons
from rtctl.control.models.mimo_model import MIMOModel
from rtctl.control.distributed.plantwide import PlantwidePredictor, SampleContext, lm_step, references
from rtctl.errors import ModelError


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


def _advance_quiet(model: MIMOModel, pred: PlantwidePredictor, x, u, d, th) -> np.ndarray:
    """x(t+1) of a model copy, numpy's floating-point warnings silenced for numpy models."""
    if pred.numpy_arithmetic:
        with np.errstate(all="ignore"):
            return model.advance(x, u, d, th)
    return model.advance(x, u, d, th)


def coordinate_step(pred: PlantwidePredictor, ctx: SampleContext, moves: np.ndarray, j: int, cfg: DNMPCConfig) -> CoordinateStep:
    """Update ``moves[j]`` in place: the LM step of eq. 6.10 with the freeze of theorem 6.2.1."""
    if moves.shape[1] == 1:
        return _coordinate_step_held(pred, ctx, moves, j, cfg)
    base, V0, G = pred.base_and_jacobian(ctx, moves, [j])
    if not math.isfinite(V0) or not np.isfinite(G).all():
        return CoordinateStep(j, V0, V0, np.zeros_like(moves[j]), math.inf, 0, True, False)
    e = (ctx.R - base).ravel()
    lo = pred.u_min[j] - moves[j]
    hi = pred.u_max[j] - moves[j]
    lam = cfg.lam
    trials = 0
    qp_ok = True
    for _ in range(cfg.lam_retries + 1):
        delta, ok = lm_step(G, e, lam, lo, hi)
        qp_ok = qp_ok and ok
        if float(np.abs(delta).max()) <= 1e-12:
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


def _coordinate_step_held(pred: PlantwidePredictor, ctx: SampleContext, moves: np.ndarray, j: int,
                          cfg: DNMPCConfig) -> CoordinateStep:
    """:func:`coordinate_step` for Nu = 1 (one variable, remark 5.2.2): the same G, LM step
    (:func:`lm_step`'s scalar division), candidate and freeze, with the bounds and the step
    size on scalars instead of one-element arrays (the same numbers, bit for bit)."""
    base, V0, G = pred.base_and_jacobian(ctx, moves, [j])
    # np.isfinite(G).all(): a finite sum says so at once; otherwise the elementwise test decides
    if not math.isfinite(V0) or not (math.isfinite(np.add.reduce(G, axis=None)) or np.isfinite(G).all()):
        return CoordinateStep(j, V0, V0, np.zeros(1), math.inf, 0, True, False)
    e = (ctx.R - base).ravel()
    m = moves[j, 0]
    lo = (pred.u_min[j] - m,)
    hi = (pred.u_max[j] - m,)
    lam = cfg.lam
    trials = 0
    for _ in range(cfg.lam_retries + 1):
        delta, _ok = lm_step(G, e, lam, lo, hi)  # one variable: always ok (no QP)
        dv = delta[0]
        if abs(dv) <= 1e-12:
            return CoordinateStep(j, V0, V0, np.zeros(1), lam, trials, False, True)
        cand = moves.copy()
        cand[j, 0] = m + dv
        trials += 1
        Vc = float(pred.cost(ctx, pred.predict(ctx, cand[None]))[0])
        if Vc <= V0 + cfg.cost_rtol * abs(V0):
            moves[j, 0] = cand[j, 0]
            return CoordinateStep(j, V0, Vc, delta, lam, trials, False, True)
        lam *= cfg.lam_up
    return CoordinateStep(j, V0, V0, np.zeros(1), math.inf, trials, True, True)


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
        self._yhat_received = None
        self.lost_samples = 0  # samples with at least one neighbour lost
        self.msgs_prev: dict[int, Message] = {}

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _shift(U: np.ndarray) -> np.ndarray:
        if U.shape[0] == 1:  # Nu = 1: shifting a held move repeats it
            return U.copy()
        return np.concatenate([U[1:], U[-1:]])

    def _expected_seq(self, j: int, k: int) -> int:
        return k + 1 if self.pos[j] < self.pos[self.i] else k

    # -- per sample ------------------------------------------------------------------------
    def receive(self, k: int, inbox: Mapping[int, Message], *, previous: bool = True) -> PreviousSample | None:
        """Classify the neighbours' messages, complete the inputs of t−1, advance the copy to t.

        Returns sample t−1 as now known (for a learner); ``previous=False`` (a caller without a
        learner, :meth:`SequentialDNMPC.run_agent`) skips assembling it and returns None."""
        if int(k) != k or k < 0 or k <= self.k:
            raise ModelError(f"agent {self.i}: sample index must increase (got {k} after {self.k})")
        k = int(k)
        status = {}
        me = self.pos[self.i]
        for j in self.neighbours:
            msg = inbox.get(j)
            exp = k + 1 if self.pos[j] < me else k  # _expected_seq, inlined
            if exp == 0:
                status[j] = "startup"  # a later agent has not run yet at t = 0
            elif msg is not None and int(msg.seq) == exp:
                status[j] = "fresh"
            else:
                status[j] = "lost"
        prev_noise = self.noise.copy() if previous else None  # n(t−1) for the learner's sample t−1
        # inputs and parameters of sample k−1 (= self.k), as far as the messages tell
        for j in self.neighbours:
            if self.pos[j] > me and status[j] == "fresh":
                msg = inbox[j]
                self.u_cur[j] = float(msg.U[0])
                self.traj[j] = np.asarray(msg.U, dtype=float)
                nj = self._rebased(msg, self.yhat[j])
                if previous:
                    prev_noise[j] = nj
                self.noise[j] = nj
                self._store_theta(j, msg, self.theta_cur, self.theta)
        prev = (PreviousSample(self.u_cur.copy(), self.yhat + prev_noise, self.d_cur.copy(), self.theta_cur.copy())
                if previous else None)
        if self.k >= 0:
            for _ in range(k - self.k):
                xn = _advance_quiet(self.model, self.pred, self.x, self.u_cur, self.d_cur, self.theta_cur)
                if all(map(math.isfinite, xn.tolist())):  # np.isfinite(xn).all() on the few states
                    self.x = xn
        else:
            for _ in range(k):  # first sample later than t = 0: the plant held u0 until now
                self.x = self.model.advance(self.x, self.u_cur, self.d_cur, self.theta_cur)
        self.k = k
        yhat_k = self.model.output(self.x)
        self._yhat_received = yhat_k  # ŷ(t) of the copy, reused by observe() (the state does not change in between)
        # what sample k brings: earlier agents' fresh trajectories, everyone else shifted
        held = self.traj.shape[1] == 1  # Nu = 1: shifting a held move repeats it, as at startup
        moves = self.traj.copy() if held else np.empty_like(self.traj)
        for j in range(self.model.n_inputs):
            st = "own" if j == self.i else status[j]
            if st == "fresh" and self.pos[j] < me:
                msg = inbox[j]
                moves[j] = np.asarray(msg.U, dtype=float)
                self.u_cur[j] = float(msg.U[0])
                self.noise[j] = self._rebased(msg, yhat_k[j])
                self._store_theta(j, msg, self.theta)
            elif held:
                continue  # the copy above is the shifted (and the startup) trajectory
            elif st == "startup":
                moves[j] = self.traj[j]
            else:
                moves[j] = self._shift(self.traj[j])
        self.moves = self.pred.clip_moves(moves)
        self.status = status
        self.msgs_prev = {j: inbox[j] for j in self.neighbours if j in inbox}  # the inbox may hold our own entry
        return prev

    def _rebased(self, msg: Message, own_yhat: float) -> float:
        """The sender's disturbance estimate, re-based on this agent's copy if configured."""
        if self.cfg.rebase_disturbance and math.isfinite(msg.yhat) and math.isfinite(own_yhat):
            return float(msg.yhat + msg.n - own_yhat)
        return float(msg.n)

    def _store_theta(self, j: int, msg: Message, *targets: np.ndarray) -> None:
        """Agent j's parameters from its message into each of ``targets`` (if all finite)."""
        owned = self._owned[j]  # precomputed: a scan of param_owner here made M agents cost O(M³)
        if not owned:
            return
        th = np.asarray(msg.theta, dtype=float).reshape(-1)
        if th.size != len(owned):
            return
        if th.size == 1:  # one parameter per agent (the drivetrain's damping): scalar test and store
            v = float(th[0])
            if math.isfinite(v):
                for target in targets:
                    target[owned[0]] = v
        elif np.isfinite(th).all():
            for target in targets:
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
        yh, self._yhat_received = self._yhat_received, None
        self.yhat = yh if yh is not None else self.model.output(self.x)
        if math.isfinite(y_own) and math.isfinite(self.yhat[self.i]):
            self.noise[self.i] = float(y_own) - float(self.yhat[self.i])
        self.ctx = self._context(w)
        return self.ctx

    def _context(self, w: np.ndarray) -> SampleContext:
        hz = self.cfg.horizons
        n = self.noise if self.cfg.integrating_disturbance else np.zeros_like(self.noise)
        y_now = self.yhat + self.noise
        self._w = w
        # x and d_cur are replaced, never written in place, so the context may hold them; θ is
        # written in place (received and learned parameters), so the context gets a copy
        return SampleContext(self.x, self.d_cur, self.theta.copy(),
                             n[:, None].repeat(hz.N2, axis=1), references(y_now, w, hz, self.cfg.ref_alpha))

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
        return Message(self.k + 1, self.moves[self.i].copy(), float(self.noise[self.i]),
                       self.theta[self.own_params],  # a list index: already a copy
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
        ag.receive(k, self.messages, previous=False)  # reads only its neighbours' entries; no learner here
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


# ---------------------------------------------------------------------------------------
# theorem 6.2.1 checked in a context shared by all agents
# ---------------------------------------------------------------------------------------


@dataclass
class SharedCostCheck:
    """The global cost (6.8) of one sample before and after all agents' updates, in one context.

    ``tracking_*`` is Σ_i ‖R_i − Y_i‖² (6.11); ``penalty`` is Σ_i U_iᵀ Λ_i U_i of the sample's
    increments U_i = (trajectory after) − (trajectory at the sample's start); ``V_before`` =
    tracking_before (the increments are zero there) and ``V_after`` = tracking_after + penalty.
    ``tol`` is the integration error the evaluation cannot resolve (``resolution``); the cost
    counts as increased only beyond it.
    """

    k: int
    tracking_before: float
    tracking_after: float
    penalty: float
    tol: float
    frozen: int  # agent updates of this sample that the freeze refused

    @property
    def V_before(self) -> float:
        return self.tracking_before

    @property
    def V_after(self) -> float:
        return self.tracking_after + self.penalty

    @property
    def increased(self) -> bool:
        """(6.8) rose by more than the evaluation resolves."""
        return self.V_after > self.V_before + self.tol

    @property
    def tracking_increased(self) -> bool:
        """(6.11), the cost the agents' freeze guards, rose by more than the evaluation resolves."""
        return self.tracking_after > self.tracking_before + self.tol


class SharedCostMonitor:
    """Theorem 6.2.1's claim, V(U_1*, .., U_M*) ≤ V(U_1base, .., U_Mbase), checked per sample in
    one context shared by all agents, on an independent evaluation of (6.8).

    Each agent checks its own update in its own context: agent i predicts with the disturbance
    estimates it has, n_j(t) of the agents before it and n_j(t−1) of those after it (algorithm
    9), so the agents' V_before / V_after are not one cost, and V_after ≤ V_before holds for
    each by construction (the freeze). This monitor instead takes what every agent
    communicated for sample t — trajectories U_j, n_j(t), ŷ_j(t), θ_j — and evaluates, with
    everyone's n(t) and the set-points the agents used, the cost of the trajectories the sample
    started from (each U_j(t−1) shifted, the last move repeated: U_base of eq. 6.9) and of the
    trajectories after all updates.

    The evaluation is independent of the agents' predictor: ``evaluator`` is a different
    implementation of the model (for the hydrostat the generic numpy integrator with finer
    steps instead of the agents' scalar RK4). Its difference to the agents' model, measured on
    the same two trajectory sets at every sample, is the resolution: with δ the largest
    |Y_eval − Y_agents| and n the number of predicted values, √V of the two implementations
    differ by at most √n·δ (triangle inequality), so a rise is counted only when it exceeds
    (√V_b + √V_a + √n·δ)·2√n·δ, the largest change integration error alone could produce.

    The monitor holds its own copy of the model, driven by the first moves the agents sent
    (as every agent's copy is). Pure numerics; real-time safe after construction (four
    trajectories per sample).
    """

    def __init__(self, model: MIMOModel, evaluator: MIMOModel, config: DNMPCConfig, *, u_min, u_max, u0,
                 x0=None, theta0=None):
        if evaluator.n_inputs != model.n_inputs or evaluator.n_outputs != model.n_outputs:
            raise ModelError("the evaluator must have the agents' model's inputs and outputs")
        self.cfg = config
        self.pred = PlantwidePredictor(model, config.horizons, u_min=u_min, u_max=u_max)
        self.eval = PlantwidePredictor(evaluator, config.horizons, u_min=u_min, u_max=u_max)
        M = model.n_inputs
        self.u0 = np.broadcast_to(np.asarray(u0, dtype=float), (M,)).copy()
        self.x0 = np.array(model.x0 if x0 is None else x0, dtype=float).reshape(model.n_states)
        self.theta0 = np.array(model.theta0 if theta0 is None else theta0, dtype=float).reshape(model.n_params)
        self.reset()

    def reset(self) -> None:
        M, Nu = self.pred.n_inputs, self.cfg.horizons.Nu
        self.k = -1
        self.x = self.x0.copy()
        self.u_prev = self.u0.copy()
        self.d_prev = None
        self.th_prev = self.theta0.copy()
        self.traj = np.repeat(self.u0[:, None], Nu, axis=1)
        self.checks: list[SharedCostCheck] = []

    def check(self, k: int, messages: Mapping[int, Message], w_used, d, theta=None, frozen: int = 0) -> SharedCostCheck:
        """Sample k: ``messages[j]`` is agent j's message of this sample (seq = k + 1)."""
        M = self.pred.n_inputs
        hz = self.cfg.horizons
        if k <= self.k:
            raise ModelError(f"shared-cost monitor: sample index must increase (got {k} after {self.k})")
        d = np.asarray(d, dtype=float)
        n_adv = k - self.k if self.k >= 0 else k
        for _ in range(n_adv):
            xn = _advance_quiet(self.pred.model, self.pred, self.x, self.u_prev,
                                self.d_prev if self.d_prev is not None else d, self.th_prev)
            if np.isfinite(xn).all():
                self.x = xn
        self.k = int(k)
        th = self.theta0.copy() if theta is None else np.asarray(theta, dtype=float).reshape(-1)
        yhat = self.pred.model.output(self.x)
        before = np.array([np.concatenate([self.traj[j, 1:], self.traj[j, -1:]]) for j in range(M)])
        before = self.pred.clip_moves(before)
        after = np.array([np.asarray(messages[j].U, dtype=float) for j in range(M)])
        n = np.array([messages[j].yhat + messages[j].n - yhat[j] if math.isfinite(messages[j].yhat) else messages[j].n
                      for j in range(M)])
        if not self.cfg.integrating_disturbance:
            n_pred = np.zeros(M)
        else:
            n_pred = n
        ctx = SampleContext(self.x.copy(), d.copy(), th, np.repeat(n_pred[:, None], hz.N2, axis=1),
                            references(yhat + n, np.asarray(w_used, dtype=float), hz, self.cfg.ref_alpha))
        batch = np.stack([before, after])
        Ye = self.eval.predict(ctx, batch)
        Ya = self.pred.predict(ctx, batch)
        Ve = self.eval.cost(ctx, Ye)
        delta = float(np.max(np.abs(Ye - Ya))) if np.all(np.isfinite(Ye)) and np.all(np.isfinite(Ya)) else math.inf
        nvals = Ye[0].size
        sb, sa = math.sqrt(float(Ve[0])), math.sqrt(float(Ve[1]))
        res = math.sqrt(nvals) * delta
        tol = (sb + sa + res) * 2.0 * res
        pen = float(self.cfg.lam * np.sum((after - before) ** 2))
        chk = SharedCostCheck(int(k), float(Ve[0]), float(Ve[1]), pen, tol, int(frozen))
        self.checks.append(chk)
        self.traj = after
        self.u_prev = after[:, 0].copy()
        self.d_prev = d.copy()
        self.th_prev = th.copy()
        return chk

    def summary(self) -> dict:
        c = self.checks
        return {"samples": len(c), "increases": sum(x.increased for x in c),
                "tracking_increases": sum(x.tracking_increased for x in c), "freezes": sum(x.frozen for x in c),
                "largest_rise": max((x.V_after - x.V_before for x in c), default=0.0)}
