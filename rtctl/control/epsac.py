"""EPSAC: Extended Prediction Self-Adaptive Control (thesis section 2.2).

The prediction is split (eq. 2.4) into a base response — past inputs, the a-priori base
future input u_base and the filtered disturbance prediction through C/D — and an optimising
part G·δU, the convolution of the future input deviations δu with the impulse/step
response. The cost (eq. 2.5) with one of the four penalties of eq. 2.6 and the input, rate
and output constraints (M·δU ≤ N) gives a QP solved by OSQP or by the thesis's active-set
iteration (eq. 2.7–2.8); without constraints the closed form δU = -H^-1 f is used.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sps

from rtctl.control.iomodel import IOModel
from rtctl.control.qp import ActiveSetQP, OSQPBackend, QPResult, QPStatus, check_hessian, solve_unconstrained
from rtctl.errors import ModelError


class Penalty(str, enum.Enum):
    """The control penalty γ of eq. 2.6."""

    NONE = "none"  # γ = 0
    U = "u"  # λ Σ u(t+k)^2
    DELTA_U = "delta_u"  # λ Σ δu(t+k)^2   (deviation from the base input)
    INCREMENT = "increment"  # λ Σ Δu(t+k)^2  (Δu = u(t+k) - u(t+k-1))


class Solver(str, enum.Enum):
    OSQP = "osqp"
    ACTIVE_SET = "active_set"
    UNCONSTRAINED = "unconstrained"


class InfeasiblePolicy(str, enum.Enum):
    """What EPSAC applies when the constrained QP has no solution."""

    RELAX_OUTPUTS = "relax_outputs"  # drop the output constraints, keep input/rate ones
    HOLD = "hold"  # hold the previous input


@dataclass(frozen=True)
class Horizons:
    """N1..N2 prediction window and control horizon Nu (eq. 2.5)."""

    N1: int = 1
    N2: int = 10
    Nu: int = 1

    def __post_init__(self):
        for k in ("N1", "N2", "Nu"):
            v = getattr(self, k)
            if int(v) != v or v < 1:
                raise ModelError(f"horizon {k} must be a positive integer, got {v}")
        if self.N1 > self.N2:
            raise ModelError(f"horizon N1 = {self.N1} exceeds N2 = {self.N2}")
        if self.Nu > self.N2:
            raise ModelError(f"control horizon Nu = {self.Nu} exceeds prediction horizon N2 = {self.N2}")

    @property
    def n_pred(self) -> int:
        return self.N2 - self.N1 + 1


@dataclass(frozen=True)
class Constraints:
    """Box constraints on u, Δu and the predicted output y (None = unconstrained)."""

    u_min: float | None = None
    u_max: float | None = None
    du_min: float | None = None
    du_max: float | None = None
    y_min: float | None = None
    y_max: float | None = None

    def __post_init__(self):
        for lo, hi in (("u_min", "u_max"), ("du_min", "du_max"), ("y_min", "y_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            for k, v in ((lo, a), (hi, b)):
                if v is not None and not math.isfinite(v):
                    raise ModelError(f"constraint {k} must be finite or omitted, got {v}")
            if a is not None and b is not None and a > b:
                raise ModelError(f"constraint {lo} = {a} is larger than {hi} = {b}")

    @property
    def any(self) -> bool:
        return any(v is not None for v in self.__dict__.values())


@dataclass(frozen=True)
class EPSACConfig:
    horizons: Horizons = field(default_factory=Horizons)
    penalty: Penalty = Penalty.NONE
    lam: float = 0.0  # λ of eq. 2.6
    ref_alpha: float = 0.0  # first-order reference trajectory pole, 0 = step to the set-point
    constraints: Constraints = field(default_factory=Constraints)
    solver: Solver = Solver.OSQP
    infeasible: InfeasiblePolicy = InfeasiblePolicy.RELAX_OUTPUTS

    def __post_init__(self):
        object.__setattr__(self, "penalty", Penalty(self.penalty))
        object.__setattr__(self, "solver", Solver(self.solver))
        object.__setattr__(self, "infeasible", InfeasiblePolicy(self.infeasible))
        if self.lam < 0 or not math.isfinite(self.lam):
            raise ModelError(f"control penalty lam must be >= 0, got {self.lam}")
        if self.penalty is not Penalty.NONE and self.lam == 0:
            raise ModelError(f"penalty '{self.penalty.value}' needs lam > 0 (or use penalty 'none')")
        if not 0.0 <= self.ref_alpha < 1.0:
            raise ModelError(f"ref_alpha must be in [0, 1), got {self.ref_alpha}")


def g_matrix(model: IOModel, horizons: Horizons) -> np.ndarray:
    """G: effect of δU = [δu(t) .. δu(t+Nu-1)] on y(t+N1..t+N2) (eq. 2.4).

    δu(t+j) for j < Nu-1 is a pulse (impulse response h); the last move is held to the end of
    the horizon (step response s), since Δu = 0 after Nu (eq. 2.5).
    """
    N1, N2, Nu = horizons.N1, horizons.N2, horizons.Nu
    h = model.impulse_response(N2 + 1)
    s = np.cumsum(h)
    G = np.zeros((horizons.n_pred, Nu))
    for row, k in enumerate(range(N1, N2 + 1)):
        for j in range(Nu - 1):
            if k - j >= 0:
                G[row, j] = h[k - j]
        if k - (Nu - 1) >= 0:
            G[row, Nu - 1] = s[k - (Nu - 1)]
    return G


def reference_trajectory(y_now: float, w, horizons: Horizons, alpha: float) -> np.ndarray:
    """r(t+k|t), k = N1..N2: r(t|t) = y(t), r(t+k) = α r(t+k-1) + (1-α) w(t+k).

    ``w`` is a scalar set-point or a preview array of w(t+1..t+N2).
    """
    N2 = horizons.N2
    w_arr = np.broadcast_to(np.asarray(w, dtype=float), (N2,)) if np.ndim(w) == 0 else np.asarray(w, float)
    if w_arr.shape[0] < N2:
        raise ModelError(f"set-point preview has {w_arr.shape[0]} samples, needs N2 = {N2}")
    r = np.empty(N2)
    prev = y_now
    for k in range(N2):
        prev = alpha * prev + (1.0 - alpha) * w_arr[k]
        r[k] = prev
    return r[horizons.N1 - 1 : N2]


@dataclass(frozen=True)
class EPSACQP:
    """The QP in δU: min 0.5 δU'HδU + f'δU  s.t.  M δU <= N (plus what built it)."""

    H: np.ndarray
    f: np.ndarray
    M: np.ndarray
    N: np.ndarray
    n_output_rows: int  # the last rows of M/N are the output constraints


def build_qp(
    G: np.ndarray,
    y_base: np.ndarray,
    r: np.ndarray,
    u_base: np.ndarray,
    u_prev: float,
    config: EPSACConfig,
) -> EPSACQP:
    """Assemble cost (eq. 2.5–2.6) and constraints M·δU ≤ N (section 2.2).

    ``y_base`` and ``r`` cover k = N1..N2; ``u_base`` covers t..t+Nu-1; ``u_prev`` = u(t-1).
    """
    Nu = G.shape[1]
    lam = config.lam
    err = r - y_base
    H = 2.0 * G.T @ G
    f = -2.0 * G.T @ err
    Dm = np.eye(Nu) - np.eye(Nu, k=-1)  # ΔU = Dm U - e1 u(t-1)
    e1 = np.zeros(Nu)
    e1[0] = 1.0
    if config.penalty is Penalty.U:
        H = H + 2.0 * lam * np.eye(Nu)
        f = f + 2.0 * lam * u_base
    elif config.penalty is Penalty.DELTA_U:
        H = H + 2.0 * lam * np.eye(Nu)
    elif config.penalty is Penalty.INCREMENT:
        c = Dm @ u_base - e1 * u_prev
        H = H + 2.0 * lam * Dm.T @ Dm
        f = f + 2.0 * lam * Dm.T @ c
    rows_M: list[np.ndarray] = []
    rows_N: list[np.ndarray] = []
    cons = config.constraints
    eye = np.eye(Nu)
    if cons.u_max is not None:
        rows_M.append(eye)
        rows_N.append(cons.u_max - u_base)
    if cons.u_min is not None:
        rows_M.append(-eye)
        rows_N.append(u_base - cons.u_min)
    du_base = Dm @ u_base - e1 * u_prev
    if cons.du_max is not None:
        rows_M.append(Dm)
        rows_N.append(cons.du_max - du_base)
    if cons.du_min is not None:
        rows_M.append(-Dm)
        rows_N.append(du_base - cons.du_min)
    n_out = 0
    if cons.y_max is not None:
        rows_M.append(G)
        rows_N.append(cons.y_max - y_base)
        n_out += G.shape[0]
    if cons.y_min is not None:
        rows_M.append(-G)
        rows_N.append(y_base - cons.y_min)
        n_out += G.shape[0]
    M = np.vstack(rows_M) if rows_M else np.zeros((0, Nu))
    N = np.concatenate(rows_N) if rows_N else np.zeros(0)
    return EPSACQP(H, f, M, N, n_out)


@dataclass
class EPSACStep:
    """What one EPSAC step computed (all in the model's units)."""

    u: float
    dU: np.ndarray  # δU
    u_base: np.ndarray
    y_base: np.ndarray  # k = N1..N2
    y_pred: np.ndarray  # y_base + G δU
    r: np.ndarray
    status: QPStatus
    qp_iterations: int
    relaxed: bool = False  # output constraints dropped (infeasible policy)
    held: bool = False  # previous input held (infeasible policy)
    yhat: float = 0.0  # model output ŷ(t)
    n: float = 0.0  # disturbance estimate n(t) = y(t) - ŷ(t)


class EPSACMemory:
    """Past values of u, ŷ, n and e (newest first) kept by the predictor."""

    def __init__(self, model: IOModel, u0: float = 0.0, y0: float = 0.0):
        depth = max(model.na, model.nb, model.nc, model.nd, 1) + 1
        gain = model.dc_gain()
        yhat0 = gain * u0 if math.isfinite(gain) else 0.0
        self.u = np.full(depth, float(u0))  # u(t-1), u(t-2), ...
        self.yhat = np.full(depth, yhat0)  # ŷ(t-1), ŷ(t-2), ...
        self.n = np.full(depth, y0 - yhat0)  # n(t-1), ...
        self.e = np.zeros(depth)  # e(t-1), ...

    @staticmethod
    def push(buf: np.ndarray, value: float) -> None:
        buf[1:] = buf[:-1]
        buf[0] = value


class EPSAC:
    """Constrained EPSAC on a SISO input-output model.

    ``configure()`` builds G and the solver; ``step(y, w)`` is the real-time part: update
    the disturbance estimate, compute the base response, solve for δU and return u(t).
    """

    def __init__(self, model: IOModel, config: EPSACConfig, *, u0: float = 0.0, y0: float = 0.0):
        self.model = model
        self.config = config
        self.G = g_matrix(model, config.horizons)
        if config.penalty is Penalty.NONE and np.linalg.matrix_rank(self.G) < config.horizons.Nu:
            raise ModelError(
                f"G matrix is rank deficient (rank {np.linalg.matrix_rank(self.G)} < Nu = "
                f"{config.horizons.Nu}) with no control penalty: increase N2, decrease Nu or set lam > 0"
            )
        self.mem = EPSACMemory(model, u0, y0)
        self._u0, self._y0 = u0, y0
        if config.solver is Solver.UNCONSTRAINED and config.constraints.any:
            raise ModelError("solver 'unconstrained' cannot enforce the configured constraints")
        self._qp = OSQPBackend() if config.solver is Solver.OSQP else ActiveSetQP()
        self._qp_relaxed = OSQPBackend() if config.solver is Solver.OSQP else ActiveSetQP()

    def reset(self) -> None:
        self.mem = EPSACMemory(self.model, self._u0, self._y0)

    # -- prediction ------------------------------------------------------------------------
    def current_yhat(self) -> float:
        """ŷ(t) from the model recursion (B[0] = 0, so it only needs the past)."""
        m = self.model
        a, b = m.A[1:], m.Bd[1:]
        return float(-a @ self.mem.yhat[: len(a)] + b @ self.mem.u[: len(b)])

    def disturbance_update(self, y: float) -> tuple[float, float, float]:
        """ŷ(t), n(t) = y(t) - ŷ(t) and the filtered noise e(t) = (D/C) n(t)."""
        m = self.model
        yhat = self.current_yhat()
        n = y - yhat
        d, c = m.D[1:], m.C[1:]
        e = n + d @ self.mem.n[: len(d)] - c @ self.mem.e[: len(c)]
        return yhat, n, float(e)

    def base_response(self, yhat_t: float, n_t: float, e_t: float, u_base_future: np.ndarray) -> np.ndarray:
        """y_base(t+k|t), k = 1..N2 (ŷ from past + base inputs, n through C/D with e(t+k)=0).

        ``u_base_future`` holds u_base(t..t+N2-1).
        """
        m = self.model
        N2 = self.config.horizons.N2
        # lfilter from the samples before t: ŷ(t-1).., u(t-1)..; inputs u(t)..u(t+N2) give
        # outputs ŷ(t)..ŷ(t+N2) (B[0] = 0, so the appended last input has no effect)
        zi = sps.lfiltic(m.Bd, m.A, self.mem.yhat[: max(m.na, 1)], self.mem.u[: max(m.nb, 1)])
        yhat_f, _ = sps.lfilter(m.Bd, m.A, np.concatenate([u_base_future[:N2], [0.0]]), zi=zi)
        yhat_pred = yhat_f[1 : N2 + 1]
        if m.has_noise_model:
            n_hist = np.concatenate([[n_t], self.mem.n])
            e_hist = np.concatenate([[e_t], self.mem.e])
            zi_n = sps.lfiltic(m.C, m.D, n_hist[: max(m.nd, m.nc, 1)], e_hist[: max(m.nc, m.nd, 1)])
            n_pred = sps.lfilter(m.C, m.D, np.zeros(N2), zi=zi_n)[0]
        else:
            n_pred = np.zeros(N2)  # C/D = 1: n is white, its best prediction is 0
        return yhat_pred + n_pred

    # -- one control step ------------------------------------------------------------------
    def step(self, y: float, w, u_base: np.ndarray | None = None) -> EPSACStep:
        """Compute u(t) from the measured y(t) and the set-point w (scalar or preview).

        ``u_base`` (length N2) defaults to holding the previous input u(t-1). Real-time safe.
        """
        cfg = self.config
        hz = cfg.horizons
        yhat, n, e = self.disturbance_update(y)
        if u_base is None:
            u_base = np.full(hz.N2, self.mem.u[0])
        y_base_all = self.base_response(yhat, n, e, u_base)
        y_base = y_base_all[hz.N1 - 1 : hz.N2]
        r = reference_trajectory(y, w, hz, cfg.ref_alpha)
        qp = build_qp(self.G, y_base, r, u_base[: hz.Nu], self.mem.u[0], cfg)
        res, relaxed, held = self._solve(qp)
        dU = res.x if not held else np.full(hz.Nu, self.mem.u[0]) - u_base[: hz.Nu]
        u = float(u_base[0] + dU[0])
        c = cfg.constraints
        # solver round-off can leave u a few ulps outside its box; never send that to a plant
        if c.u_max is not None:
            u = min(u, c.u_max)
        if c.u_min is not None:
            u = max(u, c.u_min)
        out = EPSACStep(
            u=u, dU=dU, u_base=u_base[: hz.Nu].copy(), y_base=y_base, y_pred=y_base + self.G @ dU, r=r,
            status=res.status, qp_iterations=res.iterations, relaxed=relaxed, held=held, yhat=yhat, n=n,
        )
        self.commit(u, yhat, n, e)
        return out

    def commit(self, u: float, yhat: float, n: float, e: float) -> None:
        """Store the applied input and the estimates of this sample in the memory."""
        EPSACMemory.push(self.mem.u, u)
        EPSACMemory.push(self.mem.yhat, yhat)
        EPSACMemory.push(self.mem.n, n)
        EPSACMemory.push(self.mem.e, e)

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
                res2.status = res.status  # report the original failure, solved relaxed
                return res2, True, False
        return QPResult(np.zeros(cfg.horizons.Nu), res.status, res.iterations), False, True
