"""EPSAC: Extended Prediction Self-Adaptive Control (thesis section 2.2).

The prediction is split (eq. 2.4) into a base response — past inputs, the a-priori base
future input u_base and the filtered disturbance prediction through C/D — and an optimising
part G·δU, the convolution of the future input deviations δu with the impulse/step
response. The cost (eq. 2.5) with one of the four penalties of eq. 2.6 and the input, rate
and output constraints (M·δU ≤ N) gives a QP solved by DAQP (default), OSQP or the thesis's
active-set iteration (eq. 2.7–2.8); without constraints the closed form δU = -H^-1 f is used.

Hot path: the base response, the reference trajectory and the QP vectors f, N are linear in
the stored past, y(t), u_base and w, so ``EPSAC`` precomputes them as one matrix
(``epsac_maps.StepMap``) and a step is one matrix-vector product into preallocated arrays
plus one QP solve on constant H, M (the backend's ``prepare``/``solve_prepared``).
``epsac_reference.FilteringEPSAC`` keeps the filtering computation (``lfilter`` per step)
as the reference the tests compare with.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from rtctl.control.linear.epsac_maps import StepMap, memory_depth
from rtctl.control.models.iomodel import IOModel
from rtctl.control.qp import ZERO_ROW_TOL, QPResult, QPStatus, check_hessian, import_daqp, make_backend
from rtctl.errors import ModelError


class Penalty(str, enum.Enum):
    """The control penalty γ of eq. 2.6."""

    NONE = "none"  # γ = 0
    U = "u"  # λ Σ u(t+k)^2
    DELTA_U = "delta_u"  # λ Σ δu(t+k)^2   (deviation from the base input)
    INCREMENT = "increment"  # λ Σ Δu(t+k)^2  (Δu = u(t+k) - u(t+k-1))


class Solver(str, enum.Enum):
    DAQP = "daqp"  # dual active set (C): the default, fastest on EPSAC's small dense QPs
    OSQP = "osqp"
    ACTIVE_SET = "active_set"  # the thesis's primal active set, eq. 2.7-2.8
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
    solver: Solver = Solver.DAQP
    infeasible: InfeasiblePolicy = InfeasiblePolicy.RELAX_OUTPUTS

    def __post_init__(self):
        object.__setattr__(self, "penalty", Penalty(self.penalty))
        object.__setattr__(self, "solver", Solver(self.solver))
        if self.solver is Solver.DAQP:
            import_daqp()  # a missing daqp is a configuration error, not a first-step crash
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
    """Past values of u, ŷ, n and e (newest first) kept by the predictor.

    The four histories are views into one vector ``z`` = [u, ŷ, n, e] (``buffer`` when
    given, so that EPSAC's step map reads them in place).
    """

    def __init__(self, model: IOModel, u0: float = 0.0, y0: float = 0.0, buffer: np.ndarray | None = None):
        depth = memory_depth(model)
        self.depth = depth
        self.z = np.zeros(4 * depth) if buffer is None else buffer
        if self.z.shape != (4 * depth,):
            raise ModelError(f"memory buffer must have {4 * depth} entries, got {self.z.shape}")
        self.u = self.z[:depth]  # u(t-1), u(t-2), ...
        self.yhat = self.z[depth : 2 * depth]  # ŷ(t-1), ŷ(t-2), ...
        self.n = self.z[2 * depth : 3 * depth]  # n(t-1), ...
        self.e = self.z[3 * depth :]  # e(t-1), ...
        self.fill(model, u0, y0)

    def fill(self, model: IOModel, u0: float, y0: float) -> None:
        """Steady state at u0 (ŷ = gain·u0, n = y0 - ŷ, e = 0), in place."""
        gain = model.dc_gain()
        yhat0 = gain * u0 if math.isfinite(gain) else 0.0
        self.u[:] = float(u0)
        self.yhat[:] = yhat0
        self.n[:] = y0 - yhat0
        self.e[:] = 0.0

    def push_all(self, u: float, yhat: float, n: float, e: float) -> None:
        """Shift all four histories by one sample and store the newest values."""
        z, d = self.z, self.depth
        z[1:] = z[:-1]  # one shift of the whole vector: each block's head is overwritten below
        z[0] = u
        z[d] = yhat
        z[2 * d] = n
        z[3 * d] = e

    @staticmethod
    def push(buf: np.ndarray, value: float) -> None:
        buf[1:] = buf[:-1]
        buf[0] = value


class EPSAC:
    """Constrained EPSAC on a SISO input-output model.

    The constructor (configure phase, not real-time safe) builds G, the step map and the QP
    solvers and sets them up on the constant H, M; ``step(y, w)`` is the real-time part:
    disturbance estimate, base response, reference and QP vectors from one matrix-vector
    product, one QP solve, u(t). ``warm_up()`` exercises every solver and buffer once.
    """

    def __init__(self, model: IOModel, config: EPSACConfig, *, u0: float = 0.0, y0: float = 0.0):
        self.model = model
        self.config = config
        hz = config.horizons
        self.G = g_matrix(model, hz)
        if config.penalty is Penalty.NONE and np.linalg.matrix_rank(self.G) < hz.Nu:
            raise ModelError(
                f"G matrix is rank deficient (rank {np.linalg.matrix_rank(self.G)} < Nu = "
                f"{hz.Nu}) with no control penalty: increase N2, decrease Nu or set lam > 0"
            )
        if config.solver is Solver.UNCONSTRAINED and config.constraints.any:
            raise ModelError("solver 'unconstrained' cannot enforce the configured constraints")
        self._map = mp = StepMap(model, config, self.G)
        nz = mp.sl_z.stop
        self._xh = np.zeros(mp.n_x_hold)  # [z, y, w, 1]: the memory lives here
        self._xh[-1] = 1.0
        self._x = np.zeros(mp.n_x)  # the general x (given u_base or a set-point preview)
        self._x[mp.i_one] = 1.0
        self._out = np.zeros(mp.n_out)
        self.mem = EPSACMemory(model, u0, y0, buffer=self._xh[:nz])
        self._u0, self._y0 = u0, y0
        self._H, self._M = mp.H, mp.M
        self._n_out_rows = mp.n_output_rows
        self._n_data = mp.n_data
        self._K_unc = -sla.cho_solve(check_hessian(mp.H), np.eye(hz.Nu))  # δU = K f without constraints
        self._qp = self._qp_relaxed = None
        self._relax = config.infeasible is InfeasiblePolicy.RELAX_OUTPUTS and (self._n_out_rows or self._n_data)
        if config.solver is not Solver.UNCONSTRAINED and (mp.M.shape[0] or self._n_data):
            self._qp = make_backend(config.solver.value)
            self._qp.prepare(mp.H, mp.M)
            if self._relax:
                self._qp_relaxed = make_backend(config.solver.value)
                self._qp_relaxed.prepare(mp.H, mp.M[: mp.M.shape[0] - self._n_out_rows])

    def reset(self) -> None:
        """Back to the initial steady state (memory only; solver workspaces are kept)."""
        self.mem.fill(self.model, self._u0, self._y0)

    # -- prediction ------------------------------------------------------------------------
    def current_yhat(self) -> float:
        """ŷ(t) from the model recursion (B[0] = 0, so it only needs the past)."""
        return float(self._map.free.yhat_z @ self.mem.z)

    def disturbance_update(self, y: float) -> tuple[float, float, float]:
        """ŷ(t), n(t) = y(t) - ŷ(t) and the filtered noise e(t) = (D/C) n(t)."""
        fr = self._map.free
        yhat = float(fr.yhat_z @ self.mem.z)
        n = y - yhat
        return yhat, n, float(n + fr.e_z @ self.mem.z)

    def base_response(self, yhat_t: float, n_t: float, e_t: float, u_base_future: np.ndarray) -> np.ndarray:
        """y_base(t+k|t), k = 1..N2, from the precomputed free-response map (eq. 2.3–2.4).

        ``u_base_future`` holds u_base(t..t+N2-1); ŷ(t) follows from the memory (``yhat_t`` is
        accepted for symmetry with the filtering form and not needed).
        """
        fr = self._map.free
        N2 = self.config.horizons.N2
        return fr.Y_z @ self.mem.z + fr.y_n * n_t + fr.y_e * e_t + fr.Y_ub @ np.asarray(u_base_future, dtype=float)[:N2]

    # -- one control step ------------------------------------------------------------------
    def step(self, y: float, w, u_base: np.ndarray | None = None) -> EPSACStep:
        """Compute u(t) from the measured y(t) and the set-point w (scalar or a preview of
        w(t+1..t+N2)). ``u_base`` (length N2) defaults to holding u(t-1). Real-time safe."""
        hz = self.config.horizons
        mp = self._map
        if u_base is None and type(w) in (float, int, np.float64):
            xh = self._xh  # the common case: one product with the folded map
            xh[-3] = y
            xh[-2] = w
            out = np.dot(mp.S_hold, xh, out=self._out)
        else:
            x = self._x
            x[mp.sl_z] = self.mem.z
            x[mp.i_y] = y
            if u_base is None:
                x[mp.sl_ub] = self.mem.u[0]
            else:
                ub = np.asarray(u_base, dtype=float)
                if ub.shape[0] < hz.N2:
                    raise ModelError(f"u_base has {ub.shape[0]} samples, needs N2 = {hz.N2}")
                x[mp.sl_ub] = ub[: hz.N2]
            if np.ndim(w) == 0:
                x[mp.sl_w] = w
            else:
                wa = np.asarray(w, dtype=float)
                if wa.shape[0] < hz.N2:
                    raise ModelError(f"set-point preview has {wa.shape[0]} samples, needs N2 = {hz.N2}")
                x[mp.sl_w] = wa[: hz.N2]
            out = np.dot(mp.S, x, out=self._out)
        yhat, n, e = float(out[0]), float(out[1]), float(out[2])
        res, relaxed, held = self._solve(out[mp.sl_f], out[mp.sl_N], out[mp.sl_data])
        u_b = np.full(hz.Nu, self.mem.u[0]) if u_base is None else np.array(u_base[: hz.Nu], dtype=float)
        dU = res.x if not held else self.mem.u[0] - u_b
        u = float(u_b[0] + dU[0])
        c = self.config.constraints
        # solver round-off can leave u a few ulps outside its box; never send that to a plant
        if c.u_max is not None and u > c.u_max:
            u = c.u_max
        if c.u_min is not None and u < c.u_min:
            u = c.u_min
        y_base = out[mp.sl_yb].copy()
        step = EPSACStep(
            u=u, dU=dU, u_base=u_b, y_base=y_base, y_pred=y_base + self.G @ dU, r=out[mp.sl_r].copy(),
            status=res.status, qp_iterations=res.iterations, relaxed=relaxed, held=held, yhat=yhat, n=n,
        )
        self.mem.push_all(u, yhat, n, e)
        return step

    def commit(self, u: float, yhat: float, n: float, e: float) -> None:
        """Store the applied input and the estimates of this sample in the memory."""
        self.mem.push_all(u, yhat, n, e)

    def warm_up(self, n_steps: int = 40) -> None:
        """Configure phase: run steps that reach the constraints (and the relaxed solver),
        so that solver workspaces, buffers and code paths are warm before the first real
        release; then restore the initial memory."""
        c = self.config.constraints
        lo = c.y_min if c.y_min is not None else -1.0
        hi = c.y_max if c.y_max is not None else 1.0
        span = hi - lo
        for k in range(n_steps):
            y = lo + span * ((k * 0.37) % 1.0)
            self.step(y, hi if k % 2 else lo)
        self.step(hi + 10.0 * span, lo)  # far outside: infeasible → relaxed solver / hold path
        self.step(hi + 10.0 * span, lo, np.full(self.config.horizons.N2, self.mem.u[0]))  # the general map too
        if self._qp_relaxed is not None:  # the relaxed solver solved at least once, whatever the data rows said
            keep = self._M.shape[0] - self._n_out_rows
            self._qp_relaxed.solve_prepared(self._out[self._map.sl_f], self._out[self._map.sl_N][:keep])
        self.reset()

    def _solve(self, f: np.ndarray, N: np.ndarray, N_data: np.ndarray) -> tuple[QPResult, bool, bool]:
        qp = self._qp
        if qp is None:
            return QPResult(self._K_unc @ f, QPStatus.OPTIMAL, 0), False, False
        # rows no δu can reach (y(t+k), k below the dead time): conditions on the data
        data_ok = True
        for v in N_data:
            if v < -ZERO_ROW_TOL:
                data_ok = False
                break
        res = qp.solve_prepared(f, N) if data_ok else QPResult(None, QPStatus.INFEASIBLE, 0)
        if res.ok:
            return res, False, False
        if self._qp_relaxed is not None:
            keep = N.shape[0] - self._n_out_rows
            res2 = self._qp_relaxed.solve_prepared(f, N[:keep])
            if res2.ok:
                res2.status = res.status  # report the original failure, solved relaxed
                return res2, True, False
        return QPResult(np.zeros(self.config.horizons.Nu), res.status, res.iterations), False, True
