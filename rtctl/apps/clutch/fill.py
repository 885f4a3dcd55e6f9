"""Wet-clutch fill task: EPSAC pressure control at 1 ms from a certified explicit table
(thesis section 5.7.3), with a run-time certificate monitor.

The law comes from a compiled table (``rtctl compile``, e.g. specs/clutch_fill_runtime.toml):
EPSAC with N1 = 2, Nu = 1, N2 = 10, λ = 1e-3, C/D = 1/(1 − q⁻¹) and the constraints (5.34),
with θ = [ŷ(t), ŷ(t−1), ŷ(t−2), u(t−1), n(t), w] (model output, past input, disturbance
estimate n = y − ŷ, set-point) in the deviation variables of the table's operating point.
The task keeps EPSAC's memory (:class:`rtctl.control.linear.epsac.EPSAC`, built from the table's own
metadata, so the online QP is the same problem) and evaluates the table through
:func:`rtctl.control.explicit.adapter.table_evaluator`: the generated Python of the table named by
``generated`` (``rtctl emit TABLE --emit python -o TABLESTEM_table.py``; by default the file
of that name next to the table; hash-checked, a stale or edited file is refused at
configure), or, without one, Python generated at configure (the code generator's
LPs: seconds to minutes for a large certificate) or the generic evaluator (``evaluator``:
"auto" | "python" | "generic"). The choice and its reason are in the task counters
(``evaluator``) and the recording (``recording_metadata``: the table's file, content hash,
certificate kind/verdict/reason/details and the pieces' count, the generated file). All
evaluators give the same (u, region, certified) (tests/test_table_codegen.py).

Observability: ``<name>.certified[1]`` is a mode output (leaving or entering the certified set
is a recorded event); ``<name>.region[1]``, ``<name>.input_age[ms]`` (time since the pressure
reading last changed: a frozen or stale sensor/frame shows as a growing age) and
``<name>.n[bar]`` are the overrun context.

Certificate monitor: at every active release the task knows whether θ lies in the certified
set (the table's ``inside_certified``) and publishes it (``<name>.certified[1]``, a mode
output) with the region (``<name>.region[1]``, -1 outside X_F). Outside the certified set the
configured policy applies:

* ``online_qp``: u(t) from the same EPSAC QP solved online (the active-set iteration of
  section 2.2; the QP has one variable), outputs relaxed if it is infeasible;
* ``safe_current``: u(t) = ``safe_current_A``.

Steps outside are counted (``uncertified_steps``, plus ``fallback_solves`` / ``safe_steps``)
in the task counters of the run report. ``law = "online"`` solves the QP at every release
instead (the comparison run of the benchmark); the monitor still reports the certificate.

The memory always follows the current actually applied (the selected valve-current signal,
read one release late), whichever task produced it; at the start of every fill phase the
model is re-aligned with the measured pressure (n(t) = 0, ŷ history = measurement).
Outside the fill phase the task only tracks (no table, no QP) and outputs the safe current.

Loop delay (``command_delay_ticks`` = d, a Smith predictor; the certified table is unchanged).
The fill model (5.33) was identified with the command applied in the release that computed
it. On the free-running CAN rig the clutch ECU ticks 0.7 ms into the period: it applies the
command of release t from t + 0.7 ms (not t) and the pressure the group reads at t + 1 was
sampled at t + 0.7 ms, so the loop has one more tick of delay than the model; a command that
misses the ECU's tick waits one more. With d > 0 the task feeds the table (and the online
QP) the measurement predicted over the delay with the fill model itself,
y_p(t) = y(t) + ŷ(t) − ŷ(t − d): ŷ is the model driven by the commands as sent, so ŷ(t − d)
is what the measured plant has seen of them and ŷ(t) − ŷ(t − d) what is still on its way;
the disturbance estimate n(t) = y(t) − ŷ(t − d) then compares like with like. With d = 0
(the simulated clock, lockstep, in-process: no added delay) y_p = y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Horizons, Solver
from rtctl.control.explicit.table import ExplicitTable
from rtctl.control.models.iomodel import IOModel
from rtctl.control.explicit.adapter import table_evaluator
from rtctl.errors import ModelError, RtctlError
from rtctl.apps.clutch import signals as cs
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import FaultPolicy, Task, TaskCounters


@dataclass(frozen=True, kw_only=True)
class ClutchFillConfig(TaskCommon):
    table: str  # compiled table file (relative paths: to the working directory, then the repository)
    generated: str = "auto"  # generated Python of the table: a file, "auto" (<table stem>_table.py next to the
    # table if it exists) or "" (none: code generated at configure, or the generic evaluator; see `evaluator`)
    evaluator: str = "auto"  # "auto" (generated Python when it fits its budget) | "python" | "generic"
    law: str = "table"  # "table" | "online"
    outside_policy: str = "online_qp"  # "online_qp" | "safe_current"
    safe_current_A: float = 0.0
    pressure: str = cs.P
    reference: str = cs.P_REF
    phase: str = cs.PHASE
    applied: str = cs.I_CMD  # the current the valve got (selected signal, previous release)
    output: str = cs.I_CMD
    active_phase: int = cs.PH_FILL
    fault_policy: FaultPolicy = FaultPolicy.SAFE
    command_delay_ticks: int = 0  # loop delay beyond the fill model's, in releases (Smith predictor, module docstring)

    def __post_init__(self):
        d = self.command_delay_ticks
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise ModelError(f"task '{self.name}': command_delay_ticks must be a non-negative integer, got {d!r}")
        if self.law not in ("table", "online"):
            raise ModelError(f"task '{self.name}': law must be 'table' or 'online', got {self.law!r}")
        if self.evaluator not in ("auto", "python", "generic"):
            raise ModelError(f"task '{self.name}': evaluator must be 'auto', 'python' or 'generic', got {self.evaluator!r}")
        if self.generated not in ("", "auto") and self.evaluator == "generic":
            raise ModelError(f"task '{self.name}': generated = {self.generated!r} needs evaluator 'auto' or 'python'")
        if self.outside_policy not in ("online_qp", "safe_current"):
            raise ModelError(f"task '{self.name}': outside_policy must be 'online_qp' or 'safe_current', got {self.outside_policy!r}")


def resolve_path(path: str) -> Path:
    """A data file named in a scenario: as given (absolute or relative to the working
    directory), else relative to the repository root (where specs/ and tables/ live)."""
    p = Path(path)
    if p.is_file() or p.is_absolute():
        return p
    root = Path(__file__).resolve().parents[3]
    return root / p


def generated_file(cfg: ClutchFillConfig, table_path: Path) -> Path | None:
    """The generated Python the fill task loads for its table (None: none named or found)."""
    if cfg.evaluator == "generic" or cfg.generated == "":
        return None
    if cfg.generated == "auto":
        p = table_path.with_name(table_path.stem + "_table.py")
        return p if p.is_file() else None
    return resolve_path(cfg.generated)


class FillCounters(TaskCounters):
    def __init__(self):
        super().__init__()
        self.active_steps = 0
        self.uncertified_steps = 0
        self.outside_feasible_steps = 0
        self.fallback_solves = 0
        self.safe_steps = 0
        self.evaluator = ""  # which table evaluator runs, and why (set at configure)


def epsac_from_table(table: ExplicitTable) -> tuple[IOModel, EPSACConfig]:
    """The EPSAC problem a table was compiled from (model with its C/D, horizons, penalty,
    constraints in deviation variables), solved online by the active-set iteration."""
    m = table.metadata
    mod = m["model"]
    model = IOModel(A=mod["A"], B=mod["B"], C=mod["C"], D=mod["D"], delay=mod["delay"], Ts_s=mod["Ts_s"],
                    u_unit=mod.get("u_unit", "1"), y_unit=mod.get("y_unit", "1"))
    hz = m["horizons"]
    cfg = EPSACConfig(horizons=Horizons(hz["N1"], hz["N2"], hz["Nu"]), penalty=m["penalty"], lam=m["lam"],
                      ref_alpha=m["ref_alpha"], constraints=Constraints(**m["constraints"]), solver=Solver.ACTIVE_SET)
    return model, cfg


class ClutchFillTask(Task):
    def __init__(self, cfg: ClutchFillConfig):
        self.cfg = cfg
        self._cert = f"{cfg.name}.certified[1]"
        self._region = f"{cfg.name}.region[1]"
        self._n = f"{cfg.name}.n[bar]"
        self._yhat = f"{cfg.name}.yhat[bar]"
        self._age = f"{cfg.name}.input_age[ms]"
        inputs = tuple(dict.fromkeys((cfg.pressure, cfg.reference, cfg.phase, cfg.applied)))
        super().__init__(cfg.name, inputs, (cfg.output, self._cert, self._region, self._n, self._yhat, self._age),
                         fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy,
                         mode_outputs=(self._cert,), context_outputs=(self._region, self._age, self._n))
        self.counters = FillCounters()

    def recording_metadata(self) -> dict:
        """The table in use (file, content hash, provenance, certificate) and the generated
        file named in the configuration. The certified set itself is summarised (pieces,
        rows): the table file with its content hash holds it exactly."""
        from rtctl.runtime.mcap_writer import table_metadata

        path = resolve_path(self.cfg.table)
        table = ExplicitTable.load(path)
        tm = table_metadata(table, str(path))
        cert = tm["metadata"].get("certificate", {})
        sets = cert.pop("sets", [])
        cert["pieces"] = len(sets)
        cert["rows"] = int(sum(len(s["b"]) for s in sets))
        cert["per_region"] = bool(sets) and all("region" in s for s in sets)
        gen = generated_file(self.cfg, path)
        gen = str(gen) if gen is not None else None
        return {"tables": {self.cfg.name: tm}, "evaluator": {"prefer": self.cfg.evaluator, "generated": gen}}

    # -- lifecycle -------------------------------------------------------------------------
    def configure(self) -> None:
        cfg = self.cfg
        path = resolve_path(cfg.table)
        try:
            self.table = ExplicitTable.load(path)
        except FileNotFoundError:
            raise ModelError(f"task '{cfg.name}': table file {path} not found (build it with rtctl compile)") from None
        meta = self.table.metadata
        names = self.table.parameter_names
        want = ["yhat(t)", "yhat(t-1)", "yhat(t-2)", "u(t-1)", "n(t)", "w"]
        if names != want:
            raise ModelError(f"task '{cfg.name}': table {path} has parameters {names}, the fill task needs {want} "
                             "(compile with [explicit] disturbance = true and a set-point range)")
        model, ecfg = epsac_from_table(self.table)
        if abs(model.Ts_s - cfg.period_s) > 1e-12:
            raise ModelError(f"task '{cfg.name}': table Ts_s = {model.Ts_s} s differs from period_ms = {cfg.period_ms}")
        op = meta.get("operating_point") or {"u": 0.0, "y": 0.0}
        self.u0, self.y0 = float(op["u"]), float(op["y"])
        self.ctrl = EPSAC(model, ecfg, u0=0.0)
        self.ctrl.warm_up()  # solver, relaxed solver and hold paths once each (allocations here, not in a release)
        self.delay = cfg.command_delay_ticks
        if self.delay > self.ctrl.mem.depth:
            raise ModelError(f"task '{cfg.name}': command_delay_ticks = {self.delay} is longer than the fill model's "
                             f"memory ({self.ctrl.mem.depth} samples of ŷ)")
        gen = generated_file(cfg, path)
        try:
            self.evaluator = table_evaluator(self.table, gen, prefer=cfg.evaluator)
        except FileNotFoundError:
            raise ModelError(f"task '{cfg.name}': generated table code {gen} not found "
                             f"(write it with rtctl emit {cfg.table} --emit python -o {cfg.generated})") from None
        except RtctlError as exc:  # stale / edited generated file, over the size budget
            raise ModelError(f"task '{cfg.name}': {exc}") from None
        self.counters.evaluator = f"{self.evaluator.kind}: {self.evaluator.reason}"
        self.evaluate_raw = self.evaluator.evaluate_raw
        self._warm_table(ecfg)
        self.theta = [0.0] * 6
        self.p_last = math.nan
        self.p_age_ms = 0.0
        self.u_safe = float(cfg.safe_current_A)
        c = ecfg.constraints
        self.u_lo, self.u_hi = c.u_min + self.u0, c.u_max + self.u0
        self.active = False
        self.certified = 0.0
        self.region = -1.0
        self.n_est = 0.0
        self.yhat = 0.0
        self._realign(0.0, 0.0)

    def _warm_table(self, ecfg: EPSACConfig) -> None:
        """Evaluate the table over a grid of θ, inside and outside its certified set, before the
        run: with the solver's warm-up (``EPSAC.warm_up``) this halves the first fill release's
        cost (measured in-process, CPU time: 812 -> 407 us; the rest is the first touch of
        that release's region data)."""
        c = ecfg.constraints
        for y in np.linspace(c.y_min, c.y_max, 5):
            for n in (-4.0, 0.0, 4.0):
                for w in (c.y_min, 0.5 * (c.y_min + c.y_max), c.y_max):
                    self.evaluate_raw([float(y), float(y), float(y), 0.0, n, float(w)])

    def _realign(self, y_dev: float, u_dev: float) -> None:
        """Memory at rest at the measurement: ŷ history = y, n = 0, u history = u."""
        mem = self.ctrl.mem
        mem.yhat[:] = y_dev
        mem.n[:] = 0.0
        mem.e[:] = 0.0
        mem.u[:] = u_dev

    # -- the release -----------------------------------------------------------------------
    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        cfg = self.cfg
        p = inputs[cfg.pressure]
        if p == self.p_last:
            self.p_age_ms += cfg.period_ms
        else:
            self.p_last, self.p_age_ms = p, 0.0
        y = p - self.y0
        u_prev = inputs[cfg.applied] - self.u0
        active = int(inputs[cfg.phase]) == cfg.active_phase
        ctrl = self.ctrl
        mem = ctrl.mem
        if active and not self.active:
            self._realign(y, u_prev)
        mem.u[0] = u_prev  # the input the plant actually got at t-1
        if self.delay:
            y = smith_prediction(y, ctrl.current_yhat(), mem.yhat, self.delay)
        self.active = active
        if not active:
            yhat, n, e = ctrl.disturbance_update(y)
            ctrl.commit(u_prev, yhat, n, e)  # placeholder u(t); corrected next release
            self.yhat, self.n_est = yhat + self.y0, n
            return self._out(self.u_safe)
        c = self.counters
        c.active_steps += 1
        w = inputs[cfg.reference] - self.y0
        yhat, n, e = ctrl.disturbance_update(y)
        th = self.theta
        th[0] = float(yhat)  # Python floats: the generated code's arithmetic at full speed
        th[1] = float(mem.yhat[0])
        th[2] = float(mem.yhat[1])
        th[3] = float(mem.u[0])
        th[4] = float(n)
        th[5] = w
        u_tab, region, inside = self.evaluate_raw(th)
        self.region = float(region)
        self.certified = 1.0 if inside else 0.0
        if not inside:
            c.uncertified_steps += 1
            if region < 0:
                c.outside_feasible_steps += 1
        if cfg.law == "online" or not inside:
            if cfg.law == "table" and cfg.outside_policy == "safe_current":
                c.safe_steps += 1
                u_dev = self.u_safe - self.u0
                ctrl.commit(u_dev, yhat, n, e)
            else:
                if cfg.law == "table":
                    c.fallback_solves += 1
                stp = ctrl.step(y, w)  # redoes the disturbance update from the same memory, commits
                if stp.relaxed or stp.held:
                    c.solver_failures += 1
                    c.last_fault = f"t={t_s:.6f}s fill QP {stp.status.value}, {'relaxed' if stp.relaxed else 'held'}"
                u_dev = stp.u
        else:
            u_dev = u_tab[0]
            ctrl.commit(u_dev, yhat, n, e)
        self.yhat, self.n_est = yhat + self.y0, n
        return self._out(min(max(u_dev + self.u0, self.u_lo), self.u_hi))

    def _out(self, u: float) -> dict[str, float]:
        return {self.cfg.output: u, self._cert: self.certified, self._region: self.region,
                self._n: self.n_est, self._yhat: self.yhat, self._age: self.p_age_ms}

    def safe_outputs(self) -> dict[str, float]:
        return {self.cfg.output: float(self.cfg.safe_current_A), self._cert: 0.0, self._region: -1.0,
                self._n: 0.0, self._yhat: 0.0, self._age: self.p_age_ms if hasattr(self, "p_age_ms") else 0.0}

    def after_fault(self, t_s: float, applied: Mapping[str, float]) -> None:
        """A bad measurement: the plant gets the safe current; the memory follows it next release."""
        self.active = False  # re-align at the next fill phase start


def smith_prediction(y: float, yhat_t: float, yhat_past, d: int) -> float:
    """The measurement predicted over a loop delay of ``d`` samples: y(t) + ŷ(t) − ŷ(t − d)
    (``yhat_past`` newest first: ŷ(t−1), ŷ(t−2), ...; module docstring)."""
    return y + yhat_t - float(yhat_past[d - 1]) if d else y


def build_fill(cfg: ClutchFillConfig) -> ClutchFillTask:
    return ClutchFillTask(cfg)


TASK_TYPE = TaskType(ClutchFillConfig, build_fill, "wet-clutch fill: certified explicit EPSAC table + monitor (5.7.3)")
