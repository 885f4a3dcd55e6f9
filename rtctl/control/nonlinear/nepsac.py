"""NEPSAC: nonlinear EPSAC with Levenberg–Marquardt damping (thesis section 5.2, fig. 5.1).

Within each sampling period EPSAC is iterated on the nonlinear prediction model
(:mod:`rtctl.control.models.nonlinear_model`) until the base input converges:

1. ``U_base`` starts from the previous optimal sequence shifted by one sample (step 1 of
   section 5.2; ``WarmStart.HOLD`` holds u(t−1) instead, as EPSAC does);
2. the base response Ȳ = ŷ(U_base) + n̂ is simulated on the nonlinear model and the G matrix
   (impulse responses for the first Nu−1 moves, the step response for the last, held one)
   is obtained by finite differences around the base trajectory, in the same batched
   simulation — at every iterate (``GUpdate.EVERY_ITERATION``, the Jacobian of eq. 5.2), at
   the first base of each sample (``ONCE_PER_SAMPLE``), or at switch-on and then held
   (``HELD``: section 5.3's "re-computed at certain operating points"), recomputed every
   ``g_refresh_samples`` samples or when y or u(t−1) moved more than ``g_refresh_dy`` /
   ``g_refresh_du``. With a held G the iteration converges to a point where
   G_heldᵀ(R − Ȳ) = 0 (plus the damping's pull), not to the optimum of the true cost;
3. the EPSAC problem in δU (section 2.2; ``rtctl.control.linear.epsac.build_qp``) is solved with the
   Levenberg–Marquardt damping δUᵀΛδU added (eq. 5.7–5.8), Λ = λ·I or, by lemma 5.2.1,
   Λ = λ·diag(GᵀG); with Nu = 1 and input/rate constraints only, the constrained solution is
   the unconstrained one clipped (remark 5.2.2), otherwise an active-set (or OSQP) QP;
4. the candidate U_base + δU is simulated and its cost V = Σ (r − ȳ)² (+ the genuine control
   penalty of eq. 2.6, if configured) compared with the base's. If the cost fell the
   candidate becomes the new base. If it rose, λ is multiplied by ``lam_up`` and the step is
   recomputed (remark 5.2.1, ``adapt``); when adaptation is off or λ would exceed
   ``lam_max``, the "infinite penalty" is imposed (``guard``): the previous iterate is kept and
   the iteration stops. Accepted costs therefore never increase by more than the cost's
   resolution ``cost_rtol`` (relative; rises below it are rounding and finite-difference
   noise, and refusing them would stop the iteration short of the optimum), or by more than
   ``rise_tol`` times the in-sample decrease V_0 − V_base (a materiality threshold: a rise
   that small against what the sample has gained is round-off, not a rise);
5. stop when the step is below ``tol_u`` (``Termination.STEP``: U_base has converged, a
   stationary point of V) or, with ``Termination.SUPERPOSITION``, when the nonlinear response
   at the new base equals the superposition Ȳ + G·δU within ``tol_y`` (section 5.2, step 3);
   or at ``max_iter`` (flagged, not converged); or when the time ``budget_ns`` — measured with
   the ``clock_ns`` callable passed in, never a clock read here — would be overrun by another
   iteration (flagged). The best iterate so far is always returned.

The disturbance model is EPSAC's: n(t) = y(t) − ŷ(t) with ŷ from the model run in parallel
with the applied inputs (independent model), predicted through C/D with future white noise
zero. The default C/D = 1/(1 − q⁻¹) makes the loop offset free.

Never returns NaN: model exceptions and non-finite predictions make a candidate infinitely
expensive (rejected); if even the base cannot be evaluated the previous input is held and
``model_failed`` is set. A non-finite measurement holds the last disturbance estimate and sets
``bad_measurement``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons, Penalty, Solver, build_qp, reference_trajectory
from rtctl.control.models.nonlinear_model import NonlinearModel
from rtctl.control.models.polynomial import as_poly
from rtctl.control.qp import QPStatus, make_backend, solve_unconstrained
from rtctl.errors import ModelError

ClockNs = Callable[[], int]


class Damping(str, enum.Enum):
    """The Levenberg–Marquardt damping matrix Λ."""

    IDENTITY = "identity"  # Λ = λ I           (eq. 5.7–5.8)
    DIAG = "diag"  # Λ = λ diag(GᵀG)  (lemma 5.2.1)


class Termination(str, enum.Enum):
    STEP = "step"  # ‖δU‖∞ ≤ tol_u: U_base converged (fig. 5.1)
    SUPERPOSITION = "superposition"  # nonlinear response = Ȳ + GδU within tol_y (section 5.2 step 3)


class GUpdate(str, enum.Enum):
    EVERY_ITERATION = "every_iteration"  # G at every new base (the Jacobian of eq. 5.2)
    ONCE_PER_SAMPLE = "once_per_sample"  # G at the first base of the sample only (cheaper)
    HELD = "held"  # G at switch-on, then held; recomputed every g_refresh_samples samples or
    # when the operating point (y, u(t-1)) moves by more than g_refresh_dy / g_refresh_du
    # (section 5.3: "re-computed at certain operating points")


class WarmStart(str, enum.Enum):
    SHIFT = "shift"  # u*(t+k|t−1) shifted, last move held (section 5.2 step 1)
    HOLD = "hold"  # u(t−1) held over the horizon (EPSAC's default base)
    FIXED = "fixed"  # a given base input over the horizon (set_base_input; the clutch slip
    # controller's base at p_low's current, section 5.7.3)


@dataclass(frozen=True)
class DisturbanceModel:
    """n(t) = C/D e(t) (eq. 2.1); default C/D = 1/(1 − q⁻¹), integrated white noise."""

    C: np.ndarray = field(default_factory=lambda: np.array([1.0]))
    D: np.ndarray = field(default_factory=lambda: np.array([1.0, -1.0]))

    def __post_init__(self):
        object.__setattr__(self, "C", as_poly(self.C, "C", monic=True))
        object.__setattr__(self, "D", as_poly(self.D, "D", monic=True))

    @property
    def trivial(self) -> bool:
        return self.C.size == 1 and self.D.size == 1


@dataclass(frozen=True)
class NEPSACConfig:
    """NEPSAC tuning. ``lam`` is the initial LM damping λ (> 0), re-initialised every sample."""

    horizons: Horizons = field(default_factory=Horizons)
    lam: float = 0.1
    damping: Damping = Damping.DIAG
    adapt: bool = True  # remark 5.2.1: λ ← lam_up·λ and retry when the cost rises
    lam_up: float = 10.0
    lam_down: float = 1.0  # λ ← λ/lam_down after an accepted step (1 = never, as the thesis)
    lam_max: float = 1e6  # beyond it: infinite penalty (keep the previous iterate)
    guard: bool = True  # never accept a cost increase ("infinite penalty")
    penalty: Penalty = Penalty.NONE  # genuine control penalty in V (eq. 2.6): none, u, increment
    rho: float = 0.0  # its weight
    ref_alpha: float = 0.0
    constraints: Constraints = field(default_factory=Constraints)
    solver: Solver = Solver.ACTIVE_SET  # inner QP when Nu > 1 or output constraints
    disturbance: DisturbanceModel = field(default_factory=DisturbanceModel)
    termination: Termination = Termination.STEP
    tol_u: float = 1e-6  # step tolerance, input units
    tol_y: float = 1e-6  # superposition tolerance, relative to 1 + max|ȳ|
    max_iter: int = 20  # LM steps (QP solves) per sample
    budget_ns: int | None = None  # time budget per sample, measured by the clock passed in
    fd_step: float = 1e-5  # finite-difference step, relative to max(fd_scale, |u|)
    fd_scale: float = 1.0
    g_update: GUpdate = GUpdate.EVERY_ITERATION
    g_refresh_samples: int | None = None  # HELD: recompute G after this many samples (None: never)
    g_refresh_dy: float | None = None  # HELD: ... or when y moved more than this since G (output units)
    g_refresh_du: float | None = None  # HELD: ... or when u(t-1) moved more than this (input units)
    warm_start: WarmStart = WarmStart.SHIFT
    cost_rtol: float = 1e-9  # a cost counts as increased above V_base·(1 + cost_rtol); a smaller
    # change is below the cost's resolution (rounding, finite-difference G) and is accepted
    rise_tol: float = 0.0  # materiality: a rise below rise_tol·(V_0 − V_base), a fraction of the
    # in-sample decrease so far, is round-off too (0: only cost_rtol applies)
    diag_floor: float = 1e-9  # diag(GᵀG) entries floored at diag_floor·max(diag) (lemma 5.2.1)

    def __post_init__(self):
        for k, enum_t in (("damping", Damping), ("termination", Termination), ("g_update", GUpdate),
                          ("warm_start", WarmStart), ("penalty", Penalty), ("solver", Solver)):
            try:
                object.__setattr__(self, k, enum_t(getattr(self, k)))
            except ValueError:
                raise ModelError(
                    f"{k} must be one of {[e.value for e in enum_t]}, got {getattr(self, k)!r}"
                ) from None
        if not isinstance(self.horizons, Horizons):
            raise ModelError(f"horizons must be a Horizons(N1, N2, Nu), got {self.horizons!r}")

        def pos(name, strict=True):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or (v <= 0 if strict else v < 0):
                raise ModelError(f"{name} must be a finite number {'>' if strict else '>='} 0, got {v}")

        pos("lam")
        pos("tol_u")
        pos("tol_y")
        pos("fd_step")
        pos("fd_scale")
        pos("rho", strict=False)
        pos("cost_rtol", strict=False)
        pos("rise_tol", strict=False)
        pos("diag_floor")
        refresh = {"g_refresh_samples": self.g_refresh_samples, "g_refresh_dy": self.g_refresh_dy,
                   "g_refresh_du": self.g_refresh_du}
        given = [k for k, v in refresh.items() if v is not None]
        if given and self.g_update is not GUpdate.HELD:
            raise ModelError(f"{', '.join(given)} only apply to g_update='held', got g_update='{self.g_update.value}'")
        if self.g_refresh_samples is not None and (
            int(self.g_refresh_samples) != self.g_refresh_samples or self.g_refresh_samples < 1
        ):
            raise ModelError(f"g_refresh_samples must be a positive integer or None, got {self.g_refresh_samples}")
        for k in ("g_refresh_dy", "g_refresh_du"):
            v = getattr(self, k)
            if v is not None and (not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0):
                raise ModelError(f"{k} must be a finite number > 0 or None, got {v}")
        if not self.lam_up > 1.0 or not math.isfinite(self.lam_up):
            raise ModelError(f"lam_up must be a finite number > 1, got {self.lam_up}")
        if not self.lam_down >= 1.0 or not math.isfinite(self.lam_down):
            raise ModelError(f"lam_down must be a finite number >= 1, got {self.lam_down}")
        if not self.lam_max >= self.lam:
            raise ModelError(f"lam_max = {self.lam_max} must be >= lam = {self.lam}")
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ModelError(f"max_iter must be a positive integer, got {self.max_iter}")
        if self.budget_ns is not None and (int(self.budget_ns) != self.budget_ns or self.budget_ns <= 0):
            raise ModelError(f"budget_ns must be a positive integer number of ns or None, got {self.budget_ns}")
        if self.penalty is Penalty.DELTA_U:
            raise ModelError(
                "penalty 'delta_u' is NEPSAC's Levenberg–Marquardt damping itself: set lam "
                "(and damping='identity') instead"
            )
        if (self.penalty is Penalty.NONE) != (self.rho == 0):
            raise ModelError(f"penalty '{self.penalty.value}' and rho = {self.rho} disagree: rho > 0 iff a penalty is set")
        if not 0.0 <= self.ref_alpha < 1.0:
            raise ModelError(f"ref_alpha must be in [0, 1), got {self.ref_alpha}")
        if self.solver is Solver.UNCONSTRAINED and self.constraints.any:
            raise ModelError("solver 'unconstrained' cannot enforce the configured constraints")

    def epsac_config(self) -> EPSACConfig:
        """The linear EPSAC problem solved at each iteration, without the LM damping."""
        return EPSACConfig(
            horizons=self.horizons, penalty=self.penalty, lam=self.rho, ref_alpha=self.ref_alpha,
            constraints=self.constraints, solver=self.solver,
        )


@dataclass
class NEPSACStep:
    """What one NEPSAC sample computed. ``u`` is always finite."""

    u: float
    U: np.ndarray  # optimal u(t..t+Nu−1)
    U_init: np.ndarray  # the warm-start base, u(t..t+Nu−1)
    y_pred: np.ndarray  # ȳ(t+k|t) at U, k = N1..N2 (NaN when model_failed: no prediction)
    r: np.ndarray
    cost: float  # V at U
    cost_trace: np.ndarray  # V of the initial base and of every accepted iterate (non-increasing if guard)
    trial_costs: np.ndarray  # V of every candidate tried (rejected ones included; inf = failed)
    lam_trace: np.ndarray  # λ used for each trial
    step_norms: np.ndarray  # ‖δU‖∞ of each LM step computed
    iterations: int  # LM steps computed (QP solves)
    evaluations: int  # batched model simulations
    converged: bool
    iteration_cap_hit: bool = False
    budget_exhausted: bool = False
    guard_fired: bool = False  # a cost rise was refused with the infinite penalty
    monotone: bool = True  # no candidate raised the cost
    rank_deficient: bool = False  # G lost rank at some iterate (diag floor / λ kept H > 0)
    model_failed: bool = False
    bad_measurement: bool = False
    qp_status: QPStatus = QPStatus.OPTIMAL
    G_refreshed: bool = False  # G was (re)computed at this sample's first base (HELD: at refresh)
    elapsed_ns: int | None = None
    error: str | None = None
    yhat: float = 0.0
    n: float = 0.0
    G: np.ndarray | None = None
    iterates: list = field(default_factory=list)  # U(t..t+Nu−1) of the base after each accepted step


@dataclass
class _Eval:
    ok: bool
    yhat: np.ndarray  # ŷ(t+1..t+N2) (model part)
    G: np.ndarray | None
    error: str | None = None


class CountingClock:
    """A deterministic monotonic ``clock_ns``: every read advances by ``tick_ns``.

    For simulations and tests that need a reproducible time budget; the runtime passes its
    own monotonic clock instead.
    """

    def __init__(self, tick_ns: int = 1_000_000, start_ns: int = 0):
        if int(tick_ns) != tick_ns or tick_ns < 0:
            raise ModelError(f"tick_ns must be a non-negative integer, got {tick_ns}")
        self.tick_ns = int(tick_ns)
        self.now = int(start_ns)

    def __call__(self) -> int:
        self.now += self.tick_ns
        return self.now


def _free_response(C: list, D: list, y_hist: list, x_hist: list, N: int) -> np.ndarray:
    """Next N outputs of D(q⁻¹) y = C(q⁻¹) x with zero future input, from the past outputs and
    inputs (newest first): what ``lfilter(C, D, zeros(N), zi=lfiltic(C, D, y_hist, x_hist))``
    computes, as a plain recursion (no scipy call per sample)."""
    a0 = float(D[0])
    ys = list(y_hist)  # y(t), y(t-1), ...
    out = []
    for k in range(1, N + 1):
        acc = 0.0
        for i in range(k, len(C)):  # inputs x(t+k-i) with k-i <= 0: the past ones
            j = i - k
            if j < len(x_hist):
                acc += C[i] * x_hist[j]
        for i in range(1, len(D)):  # outputs y(t+k-i)
            j = i - k
            if j < 0:
                acc -= D[i] * out[k - i - 1]
            elif j < len(ys):
                acc -= D[i] * ys[j]
        out.append(acc / a0)
    return np.array(out)


class NEPSAC:
    """NEPSAC on a SISO nonlinear prediction model.

    The constructor is the configure phase (allocates solvers, checks G at the initial
    operating point); :meth:`step` is the per-sample part and allocates only small arrays.
    """

    def __init__(
        self,
        model: NonlinearModel,
        config: NEPSACConfig,
        *,
        x0=None,
        u0: float = 0.0,
        t0_s: float = 0.0,
        clock_ns: ClockNs | None = None,
    ):
        if not isinstance(model, NonlinearModel):
            raise ModelError(f"model must be a NonlinearModel (see rtctl.control.models.nonlinear_model), got {type(model).__name__}")
        if not isinstance(config, NEPSACConfig):
            raise ModelError(f"config must be a NEPSACConfig, got {type(config).__name__}")
        if not math.isfinite(u0):
            raise ModelError(f"u0 must be finite, got {u0}")
        if config.budget_ns is not None and clock_ns is None:
            raise ModelError("budget_ns is set but no clock_ns callable was passed (the runtime injects its clock)")
        self.model = model
        self.config = config
        self._epsac_cfg = config.epsac_config()
        self.clock_ns = clock_ns
        self._x0 = np.array(model.x0 if x0 is None else x0, dtype=float).reshape(model.n_states)
        self._u0 = float(u0)
        self.u_base = float(u0)
        self._t0 = float(t0_s)
        Nu = config.horizons.Nu
        backend = "active_set" if config.solver is Solver.UNCONSTRAINED else config.solver.value
        self._qp = make_backend(backend)
        self._qp_relaxed = make_backend(backend)
        self.reset()
        ev = self._evaluate(self._initial_base(), need_G=True)
        if not ev.ok:
            raise ModelError(f"model cannot be evaluated at the initial state x0: {ev.error}")
        rank = np.linalg.matrix_rank(ev.G, tol=self._rank_tol(ev.G))
        if rank < Nu:
            raise ModelError(
                f"G matrix is rank deficient at the initial operating point (rank {rank} < Nu = {Nu}): "
                "the input moves do not act independently on y(t+N1..t+N2) — decrease Nu or increase N2"
            )

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        cfg = self.config
        self.x = self._x0.copy()
        self.t = self._t0
        self.u_prev = self._u0
        self.U_prev = np.full(cfg.horizons.Nu, self._u0)
        depth = max(cfg.disturbance.C.size, cfg.disturbance.D.size, 2)
        self._C_list = [float(v) for v in cfg.disturbance.C]
        self._D_list = [float(v) for v in cfg.disturbance.D]
        self._n = np.zeros(depth)  # n(t−1), n(t−2), ... (the model starts where the plant is)
        self._e = np.zeros(depth)
        self.invalidate_jacobian()

    def invalidate_jacobian(self) -> None:
        """Make the next step recompute G (``GUpdate.HELD``; e.g. at a switch-on or mode change)."""
        self._G_held: np.ndarray | None = None
        self._G_age = 0
        self._G_op = (math.nan, math.nan)

    def _refresh_due(self, y: float) -> bool:
        """HELD: G is missing, too old, or the operating point (y, u(t−1)) has moved too far."""
        cfg = self.config
        if self._G_held is None:
            return True
        if cfg.g_refresh_samples is not None and self._G_age >= cfg.g_refresh_samples:
            return True
        y0, u0 = self._G_op
        if cfg.g_refresh_dy is not None and math.isfinite(y) and abs(y - y0) > cfg.g_refresh_dy:
            return True
        return cfg.g_refresh_du is not None and abs(self.u_prev - u0) > cfg.g_refresh_du

    def set_base_input(self, u: float) -> None:
        """The base input of ``WarmStart.FIXED`` (real-time safe)."""
        if not math.isfinite(u):
            raise ModelError(f"base input must be finite, got {u}")
        self.u_base = float(u)

    def set_state(self, x) -> None:
        """Re-align the parallel model with a measured/estimated state (real-time safe)."""
        x = np.asarray(x, dtype=float).reshape(self.model.n_states)
        if not np.all(np.isfinite(x)):
            raise ModelError(f"state must be finite, got {x}")
        self.x = x.copy()

    # -- disturbance -----------------------------------------------------------------------
    def _disturbance(self, y: float) -> tuple[float, float, float, bool]:
        """ŷ(t), n(t) = y − ŷ, e(t) = (D/C) n(t); a non-finite y holds n(t−1)."""
        dm = self.config.disturbance
        try:
            with np.errstate(all="ignore"):
                yhat = self.model.output(self.t, self.x)
        except Exception:  # noqa: BLE001 - a user callable; contained, flagged by the caller
            yhat = math.nan
        bad = not math.isfinite(y)
        if not math.isfinite(yhat):
            yhat = math.nan
        n = self._n[0] if bad or not math.isfinite(yhat) else float(y - yhat)
        d, c = dm.D[1:], dm.C[1:]
        e = n + d @ self._n[: d.size] - c @ self._e[: c.size]
        return yhat, n, float(e), bad

    def _noise_prediction(self, n: float, e: float) -> np.ndarray:
        dm = self.config.disturbance
        N2 = self.config.horizons.N2
        if dm.trivial:
            return np.zeros(N2)
        nd, nc = dm.D.size - 1, dm.C.size - 1
        depth = max(nd, nc, 1)
        n_hist = [n, *self._n.tolist()][:depth]
        e_hist = [e, *self._e.tolist()][:depth]
        return _free_response(self._C_list, self._D_list, n_hist, e_hist, N2)

    @staticmethod
    def _push(buf: np.ndarray, v: float) -> None:
        buf[1:] = buf[:-1]
        buf[0] = v

    # -- building blocks -------------------------------------------------------------------
    def _initial_base(self) -> np.ndarray:
        """The warm-start base u(t..t+N2−1), clipped to the input bounds."""
        cfg = self.config
        if cfg.warm_start is WarmStart.SHIFT:
            moves = np.concatenate([self.U_prev[1:], self.U_prev[-1:]])
        elif cfg.warm_start is WarmStart.FIXED:
            moves = np.full(cfg.horizons.Nu, self.u_base)
        else:
            moves = np.full(cfg.horizons.Nu, self.u_prev)
        cons = cfg.constraints
        lo = -np.inf if cons.u_min is None else cons.u_min
        hi = np.inf if cons.u_max is None else cons.u_max
        return self._expand(np.clip(moves, lo, hi))

    def _expand(self, moves: np.ndarray) -> np.ndarray:
        """u(t..t+N2−1) from the Nu moves, the last held (Δu = 0 after Nu, eq. 2.5)."""
        hz = self.config.horizons
        U = np.empty(hz.N2)
        U[: hz.Nu] = moves
        U[hz.Nu :] = moves[-1]
        return U

    def _admissible(self, moves: np.ndarray) -> np.ndarray:
        """Remove the QP's rounding-level violations of the input and rate bounds."""
        cons = self.config.constraints
        moves = moves.copy()
        lo = -np.inf if cons.u_min is None else cons.u_min
        hi = np.inf if cons.u_max is None else cons.u_max
        prev = self.u_prev
        for j in range(moves.size):
            a, b = lo, hi
            if cons.du_min is not None:
                a = max(a, prev + cons.du_min)
            if cons.du_max is not None:
                b = min(b, prev + cons.du_max)
            if a <= b:
                moves[j] = min(max(moves[j], a), b)
            prev = moves[j]
        return moves

    def _fd_steps(self, U: np.ndarray) -> np.ndarray:
        cfg = self.config
        Nu = cfg.horizons.Nu
        eps = cfg.fd_step * np.maximum(cfg.fd_scale, np.abs(U[:Nu]))
        hi = cfg.constraints.u_max
        if hi is not None:
            eps = np.where(U[:Nu] + eps > hi, -eps, eps)  # perturb into the admissible side
        return eps

    def _evaluate(self, U: np.ndarray, need_G: bool) -> _Eval:
        """ŷ(U) and, if asked, G by forward differences, in one batched simulation."""
        hz = self.config.horizons
        N1, N2, Nu = hz.N1, hz.N2, hz.Nu
        if need_G:
            eps = self._fd_steps(U)
            batch = np.repeat(U[None, :], Nu + 1, axis=0)
            for j in range(Nu):
                if j < Nu - 1:
                    batch[j + 1, j] += eps[j]  # pulse: δu(t+j) only
                else:
                    batch[j + 1, j:] += eps[j]  # step: the last move is held
        else:
            batch = U[None, :]
        try:
            with np.errstate(all="ignore"):
                Y = np.asarray(self.model.simulate(self.t, self.x, batch), dtype=float).reshape(batch.shape[0], N2)
        except Exception as exc:  # noqa: BLE001 - a user callable; contained and reported
            return _Eval(False, np.full(N2, np.nan), None, f"{type(exc).__name__}: {exc}")
        if not np.all(np.isfinite(Y)):
            return _Eval(False, Y[0], None, "model prediction is not finite")
        G = None
        if need_G:
            G = (Y[1:, N1 - 1 : N2] - Y[0, N1 - 1 : N2]).T / eps[None, :]
        return _Eval(True, Y[0], G)

    def _cost(self, U: np.ndarray, ybar: np.ndarray, r: np.ndarray) -> float:
        cfg = self.config
        hz = cfg.horizons
        err = r - ybar[hz.N1 - 1 : hz.N2]
        V = float(err @ err)
        moves = U[: hz.Nu]
        if cfg.penalty is Penalty.U:
            V += cfg.rho * float(moves @ moves)
        elif cfg.penalty is Penalty.INCREMENT:
            du = np.diff(np.concatenate([[self.u_prev], moves]))
            V += cfg.rho * float(du @ du)
        return V if math.isfinite(V) else math.inf

    @staticmethod
    def _rank(G: np.ndarray) -> int:
        """``matrix_rank(G, tol=_rank_tol(G))`` from one SVD (‖G‖₂ is the largest singular value)."""
        if G.size == 0:
            return 0
        sv = np.linalg.svd(G, compute_uv=False)
        return int(np.count_nonzero(sv > max(1e-10 * float(sv[0]), 1e-300)))

    @staticmethod
    def _rank_tol(G: np.ndarray) -> float:
        s_max = np.linalg.norm(G, 2) if G.size else 0.0
        return max(1e-10 * s_max, 1e-300)

    def _damping(self, G: np.ndarray, lam: float) -> np.ndarray:
        cfg = self.config
        Nu = G.shape[1]
        if cfg.damping is Damping.IDENTITY:
            return lam * np.eye(Nu)
        d = np.einsum("ij,ij->j", G, G)  # diag(GᵀG)
        floor = max(cfg.diag_floor * float(d.max(initial=0.0)), 1e-12)
        return lam * np.diag(np.maximum(d, floor))

    def _solve_step(self, G, ybar, r, U, lam) -> tuple[np.ndarray, QPStatus]:
        """δU of eq. 5.8 with the EPSAC constraints (remark 5.2.2)."""
        hz = self.config.horizons
        qp = build_qp(G, ybar[hz.N1 - 1 : hz.N2], r, U[: hz.Nu], self.u_prev, self._epsac_cfg)
        H = qp.H + 2.0 * self._damping(G, lam)
        if qp.M.shape[0] == 0:
            return solve_unconstrained(H, qp.f), QPStatus.OPTIMAL
        if hz.Nu == 1 and qp.n_output_rows == 0:
            x = -qp.f[0] / H[0, 0]
            m, n = qp.M[:, 0], qp.N
            hi = np.min(n[m > 0] / m[m > 0], initial=np.inf)
            lo = np.max(n[m < 0] / m[m < 0], initial=-np.inf)
            if lo > hi + 1e-12:
                return np.zeros(1), QPStatus.INFEASIBLE
            return np.array([min(max(x, lo), hi)]), QPStatus.OPTIMAL
        res = self._qp.solve(H, qp.f, qp.M, qp.N)
        if res.ok:
            return res.x, res.status
        if qp.n_output_rows:
            keep = qp.M.shape[0] - qp.n_output_rows
            res2 = self._qp_relaxed.solve(H, qp.f, qp.M[:keep], qp.N[:keep])
            if res2.ok:
                return res2.x, res.status
        return np.zeros(hz.Nu), res.status

    # -- the real-time part ----------------------------------------------------------------
    def step(self, y: float, w, *, clock_ns: ClockNs | None = None) -> NEPSACStep:  # noqa: C901
        """u(t) from the measured y(t) and the set-point w (scalar or preview of N2 samples).

        Iterates per the module docstring and commits u(t) to the internal model. Real-time
        safe in the sense of the runtime: bounded by ``max_iter`` and ``budget_ns``.
        """
        cfg = self.config
        hz = cfg.horizons
        Nu = hz.Nu
        clock = clock_ns if clock_ns is not None else self.clock_ns
        if cfg.budget_ns is not None and clock is None:
            raise ModelError("budget_ns is set but no clock_ns callable was passed")
        t_start = clock() if clock is not None else None
        y = float(y)
        yhat, n, e, bad = self._disturbance(y)
        y_ref = y if math.isfinite(y) else (yhat + n if math.isfinite(yhat) else 0.0)
        r = reference_trajectory(y_ref, w, hz, cfg.ref_alpha)
        n_pred = self._noise_prediction(n, e)
        U = self._initial_base()
        U_init = U[:Nu].copy()
        evaluations = 1
        held = cfg.g_update is GUpdate.HELD
        refresh = not held or self._refresh_due(y_ref)
        ev = self._evaluate(U, need_G=refresh)
        if not ev.ok or not math.isfinite(yhat):
            u = float(U[0])
            res = NEPSACStep(
                u=u, U=U[:Nu].copy(), U_init=U_init, y_pred=np.full(hz.n_pred, np.nan), r=r, cost=math.inf,
                cost_trace=np.zeros(0), trial_costs=np.zeros(0), lam_trace=np.zeros(0), step_norms=np.zeros(0),
                iterations=0, evaluations=evaluations, converged=False, model_failed=True, bad_measurement=bad,
                error=ev.error or "model output ŷ(t) is not finite", yhat=yhat if math.isfinite(yhat) else 0.0,
                n=n if math.isfinite(n) else 0.0,
            )
            self._finish(res, clock, t_start, e)
            return res
        ybar = ev.yhat + n_pred
        if held:
            if refresh:
                self._G_held, self._G_age, self._G_op = ev.G, 0, (y_ref, self.u_prev)
            self._G_age += 1
            G = self._G_held
        else:
            G = ev.G
        V = self._cost(U, ybar, r)
        V0 = V
        costs, trials, lams, steps, iterates = [V], [], [], [], []
        lam = cfg.lam
        converged = cap_hit = budget_out = guard_fired = rank_def = False
        monotone = True
        qp_status = QPStatus.OPTIMAL
        last_err = None
        t_prev = t_start
        worst_iter_ns = 0
        it = 0
        while True:
            if it >= cfg.max_iter:
                cap_hit = True
                break
            if cfg.budget_ns is not None:
                now = clock()
                worst_iter_ns = max(worst_iter_ns, now - t_prev)
                t_prev = now
                if now - t_start + worst_iter_ns > cfg.budget_ns:
                    budget_out = True
                    break
            it += 1
            if self._rank(G) < Nu:
                rank_def = True
            dU, status = self._solve_step(G, ybar, r, U, lam)
            if status is not QPStatus.OPTIMAL:
                qp_status = status
            if not np.all(np.isfinite(dU)):
                dU = np.zeros(Nu)
                qp_status = QPStatus.FAILED
            step_norm = float(np.max(np.abs(dU)))
            steps.append(step_norm)
            if step_norm <= cfg.tol_u:
                converged = status is QPStatus.OPTIMAL
                break
            U_c = self._expand(self._admissible(U[:Nu] + dU))
            need_G = cfg.g_update is GUpdate.EVERY_ITERATION
            ev_c = self._evaluate(U_c, need_G=need_G)
            evaluations += 1
            if ev_c.ok:
                ybar_c = ev_c.yhat + n_pred
                V_c = self._cost(U_c, ybar_c, r)
            else:
                ybar_c, V_c, last_err = None, math.inf, ev_c.error
            trials.append(V_c)
            lams.append(lam)
            increased = not (V_c <= V + max(cfg.cost_rtol * abs(V), cfg.rise_tol * (V0 - V)))
            if increased:
                monotone = False
                if cfg.adapt and lam * cfg.lam_up <= cfg.lam_max:
                    lam *= cfg.lam_up  # remark 5.2.1
                    continue
                if cfg.guard or ybar_c is None:
                    guard_fired = True  # infinite penalty: keep the previous iterate
                    break
            # accept the candidate
            superposition_ok = False
            if cfg.termination is Termination.SUPERPOSITION:
                pred = ybar[hz.N1 - 1 : hz.N2] + G @ dU
                act = ybar_c[hz.N1 - 1 : hz.N2]
                superposition_ok = float(np.max(np.abs(act - pred))) <= cfg.tol_y * (1.0 + float(np.max(np.abs(act))))
            U, ybar, V = U_c, ybar_c, V_c
            if need_G:
                G = ev_c.G
            costs.append(V)
            iterates.append(U[:Nu].copy())
            if not increased and cfg.lam_down > 1.0:
                lam = max(lam / cfg.lam_down, 1e-300)
            if superposition_ok:
                converged = True
                break
        # without the guard the last accepted iterate may not be the best one; among iterates
        # equal to the cost's resolution the latest is kept (it is the converged one)
        c_arr = np.asarray(costs)
        best = int(np.flatnonzero(c_arr <= c_arr.min() + cfg.cost_rtol * abs(c_arr.min()))[-1])
        if best != len(costs) - 1:
            U = self._expand(iterates[best - 1] if best > 0 else U_init)
            ev_b = self._evaluate(U, need_G=False)
            evaluations += 1
            ybar = ev_b.yhat + n_pred
        res = NEPSACStep(
            u=float(U[0]), U=U[:Nu].copy(), U_init=U_init, y_pred=ybar[hz.N1 - 1 : hz.N2].copy(), r=r,
            cost=float(costs[best]), cost_trace=np.array(costs), trial_costs=np.array(trials),
            lam_trace=np.array(lams), step_norms=np.array(steps), iterations=it, evaluations=evaluations,
            converged=converged, iteration_cap_hit=cap_hit, budget_exhausted=budget_out, guard_fired=guard_fired,
            monotone=monotone, rank_deficient=rank_def, bad_measurement=bad, qp_status=qp_status,
            G_refreshed=refresh, error=last_err, yhat=yhat, n=n, G=G, iterates=iterates,
        )
        self._finish(res, clock, t_start, e)
        return res

    def _finish(self, res: NEPSACStep, clock, t_start, e: float) -> None:
        if clock is not None:
            res.elapsed_ns = int(clock() - t_start)
        self.commit(res.u, res.n, e, U=res.U)

    def track(self, u: float, y: float) -> None:
        """Controller off (e.g. the take-off phase): apply ``u`` given y(t), keep model and
        disturbance memory in step with the plant."""
        _, n, e, _ = self._disturbance(float(y))
        self.commit(float(u), n, e, U=np.full(self.config.horizons.Nu, float(u)))

    def commit(self, u: float, n: float, e: float, *, U: np.ndarray | None = None) -> None:
        """Store the applied u(t) and advance the parallel model to t + Ts."""
        if not math.isfinite(u):
            raise ModelError(f"applied input must be finite, got {u}")
        try:
            with np.errstate(all="ignore"):
                x_next = self.model.advance(self.t, self.x, u)
            if np.all(np.isfinite(x_next)):
                self.x = x_next
        except Exception:  # noqa: BLE001 - keep the last finite state; the next step flags it
            pass
        self.t += self.model.Ts_s
        self.u_prev = float(u)
        if U is not None:
            self.U_prev = np.asarray(U, dtype=float).copy()
        self._push(self._n, n if math.isfinite(n) else self._n[0])
        self._push(self._e, e if math.isfinite(e) else 0.0)
