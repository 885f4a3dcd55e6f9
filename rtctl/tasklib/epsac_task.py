"""EPSAC as a scheduler task: measurement + set-point in, actuator command out.

Diagnostic outputs (recorded with the run): ``<name>.qp_iter[1]``, ``<name>.status[1]``
(0 optimal, 1 infeasible QP solved with relaxed outputs, 2 infeasible and held),
``<name>.yhat[<y unit>]`` (model output) and ``<name>.n[<y unit>]`` (disturbance estimate).
``status`` is a mode output (the recording shows every switch) and, with ``qp_iter``, the
context recorded for an overrun.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Horizons, InfeasiblePolicy, Penalty, Solver
from rtctl.control.models.iomodel import IOModelConfig
from rtctl.control.qp import import_daqp
from rtctl.signals import parse_signal
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import FaultCode, InputRange, Task


@dataclass(frozen=True)
class RangeConfig:
    low: float
    high: float


@dataclass(frozen=True, kw_only=True)
class EPSACTaskConfig(TaskCommon):
    measurement: str  # e.g. "msd.y[mm]"
    setpoint: str  # e.g. "msd.w[mm]"
    output: str  # e.g. "msd.u[N]"
    model: IOModelConfig
    horizons: Horizons = field(default_factory=Horizons)
    constraints: Constraints = field(default_factory=Constraints)
    penalty: Penalty = Penalty.NONE
    lam: float = 0.0
    ref_alpha: float = 0.0
    solver: Solver = Solver.DAQP
    infeasible: InfeasiblePolicy = InfeasiblePolicy.RELAX_OUTPUTS
    measurement_range: RangeConfig | None = None  # plausibility check -> fault policy
    u0: float = 0.0

    def __post_init__(self):
        for s in (self.measurement, self.setpoint, self.output):
            parse_signal(s)
        if self.solver is Solver.DAQP:
            import_daqp()  # a missing daqp is found by `rtctl validate`, not at the first release
        if abs(self.model.Ts_s - self.period_s) > 1e-12:
            from rtctl.errors import ModelError

            raise ModelError(
                f"task '{self.name}': model.Ts_s = {self.model.Ts_s} s differs from period_ms = {self.period_ms} ms"
            )

    def epsac_config(self) -> EPSACConfig:
        return EPSACConfig(
            horizons=self.horizons, penalty=self.penalty, lam=self.lam, ref_alpha=self.ref_alpha,
            constraints=self.constraints, solver=self.solver, infeasible=self.infeasible,
        )


class EPSACTask(Task):
    def __init__(self, cfg: EPSACTaskConfig):
        y_unit = parse_signal(cfg.measurement).unit
        diag = (f"{cfg.name}.qp_iter[1]", f"{cfg.name}.status[1]", f"{cfg.name}.yhat[{y_unit}]", f"{cfg.name}.n[{y_unit}]")
        ranges = {}
        if cfg.measurement_range is not None:
            ranges[cfg.measurement] = InputRange(cfg.measurement_range.low, cfg.measurement_range.high)
        super().__init__(
            cfg.name, (cfg.measurement, cfg.setpoint), (cfg.output, *diag), input_ranges=ranges,
            fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy,
            mode_outputs=(diag[1],), context_outputs=(diag[0], diag[1]),
        )
        self.cfg = cfg
        self._diag = diag
        self.model = cfg.model.build(parse_signal(cfg.output).unit, y_unit)
        self.ctrl: EPSAC | None = None

    def configure(self) -> None:
        self.ctrl = EPSAC(self.model, self.cfg.epsac_config(), u0=self.cfg.u0)
        # every solver (the relaxed one too), buffer and code path runs here, so that the
        # first release is as fast as the others; then the memory is back at its start
        self.ctrl.warm_up()
        before, last = self.counters.as_dict(), self._last_outputs
        for _ in range(10):  # the release path itself (input checks, dicts) warm too
            self.update(0.0, {self.cfg.measurement: 0.0, self.cfg.setpoint: 0.0})
        for k, v in before.items():  # warm-up releases are not the run's: nothing counted or held
            setattr(self.counters, k, v)
        self._last_outputs = last
        self.ctrl.reset()

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        res = self.ctrl.step(inputs[self.cfg.measurement], inputs[self.cfg.setpoint])
        status = 0.0
        if res.relaxed or res.held:
            self.counters.solver_failures += 1
            self.flag_fault(FaultCode.SOLVER_FAILURE)
            self.counters.last_fault = f"t={t_s:.6f}s QP {res.status.value}, {'outputs relaxed' if res.relaxed else 'input held'}"
            status = 1.0 if res.relaxed else 2.0
        q, st, yh, n = self._diag
        return {self.cfg.output: res.u, q: float(res.qp_iterations), st: status, yh: res.yhat, n: res.n}

    def after_fault(self, t_s: float, applied: Mapping[str, float]) -> None:
        """Keep EPSAC's memory consistent: the plant got ``applied``; the model output is
        propagated with it and the disturbance estimate is held (no valid measurement)."""
        if self.ctrl is None:
            return
        mem = self.ctrl.mem
        self.ctrl.commit(float(applied[self.cfg.output]), self.ctrl.current_yhat(), float(mem.n[0]), 0.0)

    def safe_outputs(self) -> dict[str, float]:
        c = self.cfg.constraints
        u_safe = float(np.clip(0.0, c.u_min if c.u_min is not None else -np.inf, c.u_max if c.u_max is not None else np.inf))
        q, st, yh, n = self._diag
        return {self.cfg.output: u_safe, q: 0.0, st: 2.0, yh: 0.0, n: 0.0}


def build_epsac(cfg: EPSACTaskConfig) -> EPSACTask:
    return EPSACTask(cfg)


TASK_TYPE = TaskType(EPSACTaskConfig, build_epsac, "constrained EPSAC controller (thesis section 2.2)")
