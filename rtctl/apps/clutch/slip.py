"""Wet-clutch slip task: NEPSAC on the identified slip model at 10 ms (thesis section 5.7.3).

NEPSAC (:mod:`rtctl.control.nonlinear.nepsac`) with N1 = 1, Nu = 4, N2 = 5, Λ = λI with λ ≈ 1e2,
C/D = 1/(1 − q⁻¹), constraints (5.36) (0.15 ≤ I_c ≤ 0.25 A, 0 ≤ S_c ≤ 1) and the base input
fixed at p_low's current (the current that held p_low at the end of the fill, measured by
the sequencer), on the polynomial NARX slip model of `rtctl identify slip`
(specs/clutch_slip_model.json). The reference is the bang-bang-jerk profile (5.25)–(5.32)
from the engagement's s_init, ṡ_init over ΔT, previewed over the horizon.

Logical execution time: the current computed at release t is published at t + 10 ms and
applied over [t + 10, t + 20) ms, one sample after the identified model's input timing. The
prediction model is therefore the NARX with one more sample of input delay (its newest input
lag is the current already on its way), so NEPSAC's N1 = 1 output is fixed and the four moves
act on y(t+2..t+5). At the first slip release the model state is set from the measured slip
history and the currents applied (``set_state``), so the disturbance estimate starts at 0.

λ. The thesis gives λ = O(1e2) in its units. On the identified model (normalised slip, current
in A, 10 ms) the entries of G are O(1) per A (diag GᵀG ≈ 1), so λ = 1e2 makes every
Levenberg–Marquardt step about 1 % of the Gauss–Newton step: within the 4 iterations the
current stays at the base input, and with the 28.6 kg m² load the slip phase took 1.30-1.63 s
instead of ΔT = 1 s (reproduction runs). λ = 10 (the default here) keeps the damped,
low-activity character (steps ~10 %) and tracks the reference under both loads.

Outside the slip phase the task tracks: it outputs the current applied at present, clipped
to (5.36) (a bumpless hand-over at t_switch, when the selection switches to this task's
column) and records the slip and current history.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from rtctl.apps.clutch.reference import BangBangSlip
from rtctl.control.linear.epsac import Constraints, Horizons, Solver
from rtctl.control.nonlinear.nepsac import NEPSAC, Damping, NEPSACConfig, Termination, WarmStart
from rtctl.control.models.nonlinear_model import narx_model
from rtctl.control.ident.poly_narx import PolyNARX
from rtctl.control.ident.poly_narx_codegen import CompiledNARXModel
from rtctl.errors import ModelError
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.fill import resolve_path
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import FaultPolicy, Task, TaskCounters


@dataclass(frozen=True, kw_only=True)
class ClutchSlipConfig(TaskCommon):
    model: str = "specs/clutch_slip_model.json"
    horizons: Horizons = field(default_factory=lambda: Horizons(N1=1, N2=5, Nu=4))
    lam: float = 10.0  # Λ = λ I (eq. 5.7); the thesis's O(1e2) is discussed in the module docstring
    u_min_A: float = 0.15  # (5.36)
    u_max_A: float = 0.25
    y_min: float = 0.0
    y_max: float = 1.0
    max_iter: int = 4  # "convergence is achieved within 4 iterations" (section 5.7.3)
    tol_u_A: float = 1e-6
    tol_y: float = 1e-4  # superposition test of section 5.2 step 3 (slip units, 0.08 rpm at 800 rpm)
    let_delay: int = 1  # samples between computing and applying a current (LET)
    # "compiled": the horizon simulation is generated straight-line code for the identified
    # polynomial (rtctl.control.ident.poly_narx_codegen, same predictions to rounding); "generic":
    # the NARX through the generic batched model (the reference the fast path is tested against)
    model_code: str = "compiled"
    # inner QP of NEPSAC's constrained step (remark 5.2.2): "daqp" (dual active set in C) or
    # "active_set" (the thesis's primal active set in Python, whose phase-1 LP costs ~4 ms
    # whenever neither the unconstrained optimum nor the last solution is feasible)
    solver: str = "daqp"
    slip_duration_s: float = 1.0  # ΔT
    fault_policy: FaultPolicy = FaultPolicy.HOLD

    def __post_init__(self):
        if not (0 <= self.u_min_A < self.u_max_A):
            raise ModelError(f"task '{self.name}': need 0 <= u_min_A < u_max_A, got {self.u_min_A}, {self.u_max_A}")
        if self.solver not in ("daqp", "active_set"):
            raise ModelError(f"task '{self.name}': solver must be 'daqp' or 'active_set', got {self.solver!r}")
        if self.model_code not in ("compiled", "generic"):
            raise ModelError(f"task '{self.name}': model_code must be 'compiled' or 'generic', got {self.model_code!r}")
        if self.let_delay not in (0, 1):
            raise ModelError(f"task '{self.name}': let_delay must be 0 or 1, got {self.let_delay}")
        if not self.lam > 0:
            raise ModelError(f"task '{self.name}': lam must be > 0, got {self.lam}")

    def nepsac_config(self) -> NEPSACConfig:
        return NEPSACConfig(
            horizons=self.horizons, lam=self.lam, damping=Damping.IDENTITY, warm_start=WarmStart.FIXED,
            constraints=Constraints(u_min=self.u_min_A, u_max=self.u_max_A, y_min=self.y_min, y_max=self.y_max),
            max_iter=self.max_iter, tol_u=self.tol_u_A, tol_y=self.tol_y, termination=Termination.SUPERPOSITION,
            solver=Solver(self.solver),
        )


def _delayed_fy(y_lags, u_lags, model: PolyNARX):
    # u_lags = [u(t), u(t-1), ..]: u(t) is still in flight (LET); the plant sees u(t-1)..
    return model.predict_next(y_lags, u_lags[1:])


def slip_prediction_model(narx: PolyNARX, let_delay: int):
    """NEPSAC model of the slip loop: the NARX, with one more input delay under LET."""
    if let_delay == 0:
        return narx.nepsac_model()
    return narx_model(_delayed_fy, narx.n_y, narx.n_u + 1, narx.Ts_s, y0=1.0, u0=narx.u_center, params=narx,
                      vectorized=True, u_unit=narx.u_unit, y_unit=narx.y_unit, name="slip_narx_let")


class SlipCounters(TaskCounters):
    def __init__(self):
        super().__init__()
        self.slip_steps = 0
        self.not_converged = 0
        self.iteration_cap_hits = 0
        self.model_failures = 0


class ClutchSlipTask(Task):
    def __init__(self, cfg: ClutchSlipConfig):
        self.cfg = cfg
        self._iters = f"{cfg.name}.iterations[1]"
        self._sref = f"{cfg.name}.s_ref[1]"
        self._cost = f"{cfg.name}.cost[1]"
        self._age = f"{cfg.name}.input_age[ms]"  # time since the slip measurement last changed
        inputs = (cs.SLIP, cs.PHASE, cs.T_SWITCH_ABS, cs.S_INIT, cs.S_DOT_INIT, cs.I_PLOW, cs.I_CMD)
        super().__init__(cfg.name, inputs, (cs.I_CMD, self._iters, self._sref, self._cost, self._age),
                         fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy,
                         context_outputs=(self._iters, self._age, self._cost))
        self.counters = SlipCounters()
        self.y_last = math.nan
        self.y_age_ms = 0.0

    def configure(self) -> None:
        cfg = self.cfg
        path = resolve_path(cfg.model)
        try:
            self.narx = PolyNARX.from_json(path)
        except FileNotFoundError:
            raise ModelError(f"task '{cfg.name}': slip model {path} not found (rtctl identify slip)") from None
        if abs(self.narx.Ts_s - cfg.period_s) > 1e-12:
            raise ModelError(f"task '{cfg.name}': slip model Ts_s = {self.narx.Ts_s} s differs from period_ms = {cfg.period_ms}")
        self.model = slip_prediction_model(self.narx, cfg.let_delay)
        if cfg.model_code == "compiled":
            self.model = CompiledNARXModel(self.model, self.narx, cfg.let_delay)
        self.ctrl = NEPSAC(self.model, cfg.nepsac_config(), u0=0.5 * (cfg.u_min_A + cfg.u_max_A))
        self.n_y = self.narx.n_y
        self.n_u_state = self.model.n_states - self.n_y
        self.y_hist = [1.0] * self.n_y  # measured slip at the releases, newest first
        self.u_hist = [0.0] * (self.n_u_state + 1)  # currents: [own output (in flight), applied now, ...]
        self.last_out = 0.0
        self.in_slip = False
        self.ref: BangBangSlip | None = None
        self.preview = np.zeros(cfg.horizons.N2)
        self.iters = 0.0
        self.s_ref = 0.0
        self.cost = 0.0

    def _push(self, buf: list, v: float) -> None:
        buf.insert(0, v)
        buf.pop()

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        cfg = self.cfg
        y = float(inputs[cs.SLIP])
        if y == self.y_last:
            self.y_age_ms += cfg.period_ms
        else:
            self.y_last, self.y_age_ms = y, 0.0
        applied = float(inputs[cs.I_CMD])  # the current during the last millisecond
        in_slip = int(inputs[cs.PHASE]) == cs.PH_SLIP and inputs[cs.T_SWITCH_ABS] >= 0.0
        self._push(self.y_hist, y)
        # u_hist[0] = the current in flight (what this task published last), then the applied ones
        self.u_hist[1:] = [applied] + self.u_hist[1:-1]
        self.u_hist[0] = self.last_out
        if not in_slip:
            self.in_slip = False
            self.iters = 0.0
            u = min(max(applied, cfg.u_min_A), cfg.u_max_A)  # bumpless, within (5.36)
            self.last_out = u
            return self._out(u)
        ctrl = self.ctrl
        if not self.in_slip:  # first slip release: state from the measured history
            self.in_slip = True
            self.ref = BangBangSlip(float(inputs[cs.S_INIT]), float(inputs[cs.S_DOT_INIT]), cfg.slip_duration_s)
            ctrl.reset()
            lags = self.u_hist[: self.n_u_state] if cfg.let_delay else self.u_hist[1 : 1 + self.n_u_state]
            ctrl.set_state(np.array([*self.y_hist, *lags]))
            ctrl.u_prev = self.u_hist[0] if cfg.let_delay else applied
            ctrl.U_prev[:] = ctrl.u_prev
        ctrl.set_base_input(min(max(float(inputs[cs.I_PLOW]), cfg.u_min_A), cfg.u_max_A))
        t_slip = t_s - float(inputs[cs.T_SWITCH_ABS])
        Ts = cfg.period_s
        for k in range(cfg.horizons.N2):
            self.preview[k] = self.ref.evaluate(t_slip + (k + 1) * Ts)[0]
        self.s_ref = self.ref.evaluate(t_slip)[0]
        res = ctrl.step(y, self.preview)
        c = self.counters
        c.slip_steps += 1
        if not res.converged:
            c.not_converged += 1
        if res.iteration_cap_hit:
            c.iteration_cap_hits += 1
        if res.model_failed:
            c.model_failures += 1
            c.last_fault = f"t={t_s:.3f}s slip model: {res.error}"
        self.iters = float(res.iterations)
        self.cost = float(res.cost) if math.isfinite(res.cost) else -1.0
        self.last_out = res.u
        return self._out(res.u)

    def _out(self, u: float) -> dict[str, float]:
        return {cs.I_CMD: u, self._iters: self.iters, self._sref: self.s_ref, self._cost: self.cost, self._age: self.y_age_ms}

    def safe_outputs(self) -> dict[str, float]:
        return {cs.I_CMD: float(self.cfg.u_min_A), self._iters: 0.0, self._sref: 0.0, self._cost: -1.0,
                self._age: self.y_age_ms}


def build_slip(cfg: ClutchSlipConfig) -> ClutchSlipTask:
    return ClutchSlipTask(cfg)


TASK_TYPE = TaskType(ClutchSlipConfig, build_slip, "wet-clutch slip: NEPSAC on the identified slip model (5.7.3)")
