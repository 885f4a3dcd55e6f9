"""Hydrostat controllers as runtime tasks (thesis chapter 6), 100 ms rate group.

* ``hydro_dnmpc_agent`` — one agent of algorithm 9 (:class:`rtctl.control.distributed.dnmpc.DNMPCAgent`),
  optionally with its RLS of the distributed RLS (section 6.2.2). Two of them, listed in the
  algorithm's order in the same rate group, exchange their messages through named signals:
  agent ``<name>`` publishes ``<name>.U0[%]`` (.. ``U<Nu−1>``), ``<name>.n[rpm]``,
  ``<name>.yhat[rpm]`` (its copy's ŷ_i, see :mod:`rtctl.control.distributed.dnmpc`),
  ``<name>.theta[Nm*s/rad]`` (its learned damping) and ``<name>.seq[1]`` (sample index + 1),
  and reads its neighbour's under the prefix ``neighbour`` (the neighbour's name, or the
  output prefix of a ``link`` task between them). Inside a release a task sees what the
  tasks listed before it produced, and the previous release's values of those after it —
  exactly algorithm 9's U_1base(t) for agent 2 and U_2base(t−1) for agent 1. Moving the
  agents to separate nodes changes only how these signals travel.
* ``hydro_dnmpc`` — both agents in one task with in-memory messages; ``sweeps > 1`` iterates
  the exchange within the sample (lemma 6.2.1).
* ``hydro_cnmpc`` — the centralised baseline (multivariable NEPSAC, joint QP).
* ``hydro_pid`` — the sum/ratio PID pair (eq. 6.28–6.31).
* ``hydro_dnmpc_monitor`` — theorem 6.2.1 checked in one context shared by both agents
  (:class:`rtctl.control.distributed.dnmpc.SharedCostMonitor`): listed after the two agent tasks, it reads
  their messages and evaluates the global cost (6.8) before and after the sample's updates
  with an independent integrator; not part of the controller (its time is not the agents').

Each model-based controller checks the set-points against what the pump flow and the stroke
range allow (:func:`rtctl.apps.hydrostat.reduced_model.setpoint_strokes` on its own model): an unreachable pair
is replaced by the reachable point nearest to it on the way from the last reachable pair
(bisection), flagged (``<name>.sp_feasible[1]`` = 0), counted as an out-of-range input and
named in ``last_fault`` — a bounded, reported fallback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np

from plants.hydrostat import BAR_TO_PA, RPM_TO_RAD_S, HydrostatParams

from rtctl.apps.hydrostat.reduced_model import HydrostatModel, hydrostat_generic_model, setpoint_strokes
from rtctl.control.distributed.cnmpc import CNMPC_VARIANTS, CentralNEPSAC, CNMPCConfig
from rtctl.control.distributed.dnmpc import DNMPCAgent, DNMPCConfig, Message, SharedCostMonitor
from rtctl.control.distributed.drls import RLS, RLSConfig, one_step_regressor
from rtctl.control.linear.epsac import Horizons
from rtctl.control.linear.pid import PIDGains
from rtctl.apps.hydrostat.sum_ratio_pid import SumRatioPID, SumRatioPIDConfig
from rtctl.errors import ModelError
from rtctl.signals import parse_signal
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import Task

_MOTOR = HydrostatParams()  # the motors' physical stroke range (12..100 %)


@dataclass(frozen=True, kw_only=True)
class HydroCommon(TaskCommon):
    plant: str = "hydro"  # signal prefix of the hydrostat plant
    setpoints: list[str] = field(default_factory=lambda: ["hydro.w1_ref[rpm]", "hydro.w2_ref[rpm]"])
    stroke_min_pct: float = 12.0  # controller's stroke bounds, inside the motors' 12..100 %
    stroke_max_pct: float = 100.0
    stroke_init_pct: list[float] = field(default_factory=lambda: [40.0, 40.0])
    load_init_Nm: list[float] = field(default_factory=lambda: [20.0, 20.0])

    def __post_init__(self):
        if len(self.setpoints) != 2:
            raise ModelError(f"task '{self.name}': setpoints must name the two speed set-points, got {self.setpoints}")
        for s in self.setpoints:
            if parse_signal(s).unit != "rpm":
                raise ModelError(f"task '{self.name}': set-point {s} must be in rpm")
        lo, hi = _MOTOR.stroke_min_pct, _MOTOR.stroke_max_pct
        for k in ("stroke_min_pct", "stroke_max_pct"):
            v = getattr(self, k)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ModelError(f"task '{self.name}': {k} = {v} % is outside the motors' stroke range {lo:g}..{hi:g} %")
        if not self.stroke_min_pct < self.stroke_max_pct:
            raise ModelError(f"task '{self.name}': stroke_min_pct must be < stroke_max_pct")
        if len(self.stroke_init_pct) != 2 or len(self.load_init_Nm) != 2:
            raise ModelError(f"task '{self.name}': stroke_init_pct and load_init_Nm need two values each")
        for v in self.stroke_init_pct:
            if not self.stroke_min_pct <= v <= self.stroke_max_pct:
                raise ModelError(f"task '{self.name}': stroke_init_pct {v} % is outside "
                                 f"{self.stroke_min_pct:g}..{self.stroke_max_pct:g} %")

    def signal(self, what: str) -> str:
        return f"{self.plant}.{what}"


@dataclass(frozen=True, kw_only=True)
class HydroModelCommon(HydroCommon):
    horizons: Horizons = field(default_factory=lambda: Horizons(N1=1, N2=5, Nu=1))
    lam: float = 10.0  # Λ = 10 (section 6.3.4), in rpm² per %² (speeds in rpm, strokes in %)
    lam_up: float = 10.0
    ref_alpha: float = 0.0
    n_substeps: int = 4  # RK4 steps per sample of the prediction model
    damping_init: float = 0.55  # the model's B_m [N·m·s/rad] (nominal 0.55; the DRLS test starts at 1.9)
    check_setpoints: bool = True

    def __post_init__(self):
        super().__post_init__()
        if not (math.isfinite(self.damping_init) and self.damping_init > 0):
            raise ModelError(f"task '{self.name}': damping_init must be > 0, got {self.damping_init}")

    def model(self) -> HydrostatModel:
        return HydrostatModel(HydrostatParams(), Ts_s=self.period_s, n_substeps=self.n_substeps,
                              stroke_init_pct=tuple(self.stroke_init_pct), load_init_Nm=tuple(self.load_init_Nm),
                              damping=(self.damping_init, self.damping_init))

    def governor_params(self) -> HydrostatParams:
        return replace(HydrostatParams(), stroke_min_pct=self.stroke_min_pct, stroke_max_pct=self.stroke_max_pct)


@dataclass(frozen=True, kw_only=True)
class HydroDNMPCCommon(HydroModelCommon):
    lam_retries: int = 0  # raises of λ before freezing (0: freeze at once, section 6.3.3)
    rebase_disturbance: bool = True  # see rtctl.control.distributed.dnmpc (identical while the copies agree)
    learn_damping: bool = False  # distributed RLS of the motor damping (section 6.2.2)
    forgetting: float = 0.99
    rls_P0: float = 1.0  # prior variance of the damping estimate [(N·m·s/rad)²]
    rls_P_max: float = 100.0  # covariance trace cap (windup guard)
    damping_min: float = 0.01  # projection of the estimate [N·m·s/rad]
    damping_max: float = 20.0
    rls_regressor: str = "torque"  # "torque": eq. 6.26 with the measured line pressures;
    #   "model": one-sample prediction of the plant-wide model (the coupled form of eq. 6.14)

    def __post_init__(self):
        super().__post_init__()
        if self.rls_regressor not in ("torque", "model"):
            raise ModelError(f"task '{self.name}': rls_regressor must be 'torque' or 'model', got {self.rls_regressor!r}")
        self.dnmpc_config()  # validate the controller and learner settings at load time
        self.rls_config()

    def dnmpc_config(self, sweeps: int = 1, sweep_tol: float = 1e-6) -> DNMPCConfig:
        return DNMPCConfig(horizons=self.horizons, lam=self.lam, lam_up=self.lam_up, lam_retries=self.lam_retries,
                           ref_alpha=self.ref_alpha, sweeps=sweeps, sweep_tol=sweep_tol,
                           rebase_disturbance=self.rebase_disturbance)

    def rls_config(self) -> RLSConfig:
        return RLSConfig(forgetting=self.forgetting, P0=self.rls_P0, P_max=self.rls_P_max,
                         theta_min=self.damping_min, theta_max=self.damping_max)


class SetpointGovernor:
    """Keeps the set-point pair inside what the model can hold in steady state (module doc)."""

    def __init__(self, params: HydrostatParams, w_init: np.ndarray, enabled: bool = True):
        self.p = params
        self.w_ok = np.asarray(w_init, dtype=float).copy()
        self.enabled = enabled
        self.reason = ""

    def _feasible(self, w, d, damping) -> tuple[bool, str]:
        chk = setpoint_strokes(self.p, float(w[0]), float(w[1]), float(d[0]), float(d[1]), float(d[2]),
                               (float(damping[0]), float(damping[1])))
        return chk.feasible, chk.reason

    def __call__(self, w_req, d, damping) -> tuple[np.ndarray, bool]:
        w_req = np.asarray(w_req, dtype=float)
        if not self.enabled:
            return w_req, True
        ok, reason = self._feasible(w_req, d, damping)
        if ok:
            self.w_ok = w_req.copy()
            return w_req, True
        self.reason = reason
        a, b = 0.0, 1.0  # fraction of the way from w_ok to w_req
        if not self._feasible(self.w_ok, d, damping)[0]:
            return self.w_ok.copy(), False  # loads moved the last reachable pair out as well: hold it
        for _ in range(30):
            c = 0.5 * (a + b)
            if self._feasible(self.w_ok + c * (w_req - self.w_ok), d, damping)[0]:
                a = c
            else:
                b = c
        return self.w_ok + a * (w_req - self.w_ok), False


class _AgentCore:
    """One hydrostat agent: its DNMPC agent, its RLS (optional) and its set-point governor.

    The RLS regression of agent i (section 6.2.2) over the sample t−1 → t, either

    * ``torque`` (default): the torque balance (6.26) of motor i with the measured line
      pressures, trapezoidal over the sample,
      J (ω_i(t) − ω_i(t−1))/T_s − S_i ΔP̄ + T̄_f + T̄_l = −B_i ω̄_i, i.e. φ_i = −ω̄_i. The
      neighbour acts through the measured pressure, so φ_{i−} of eq. 6.14 is zero; or
    * ``model``: the plant-wide model's one-sample prediction of ω_i(t) from the measured
      state (ω_i, ω_j = ŷ_j + n_j, P1) and its sensitivity to B_i, with the neighbour's latest
      B_j inside (the coupled form of 6.14). It also sees every error of the model's flow
      balance: with the oil at 30 °C (true B = 1.04, leakage 47 % lower than the model's) it
      settles near 0.52 — measured in tests/test_hydrostat_tasks.py — so it is not the default.
    """

    def __init__(self, cfg: HydroDNMPCCommon, i: int, order: list[int], dcfg: DNMPCConfig):
        self.cfg = cfg
        self.i = i
        self.model = cfg.model()
        self.agent = DNMPCAgent(i, order, self.model, dcfg, u_min=cfg.stroke_min_pct, u_max=cfg.stroke_max_pct,
                                u0=cfg.stroke_init_pct, param_owner=(0, 1))
        self.rls = RLS([cfg.damping_init], cfg.rls_config()) if cfg.learn_damping else None
        self.gov = SetpointGovernor(cfg.governor_params(), self.model.output(self.model.x0), cfg.check_setpoints)
        self._prev = None  # (k, y_own, P1 [Pa], d) of the last sample
        mp = HydrostatParams()
        self._J, self._ks = mp.J_motor_kgm2, mp.S_m_max_m3_per_rad / 100.0
        self._cfS, self._wf = mp.friction_coeff * mp.S_m_max_m3_per_rad, mp.friction_speed_rad_s
        self.last_rls = None
        self.w_used = self.gov.w_ok.copy()
        self.feasible = True

    def begin(self, k: int, y_own: float, p_hp_bar: float, w_req, d, inbox: Mapping[int, Message]) -> None:
        prev = self.agent.receive(k, inbox)
        theta_own = None
        self.last_rls = None
        P1 = p_hp_bar * BAR_TO_PA
        d = np.asarray(d, dtype=float)
        if self.rls is not None and self._prev is not None and self._prev[0] == k - 1:
            _, y_prev, P1_prev, d_prev = self._prev
            if self.cfg.rls_regressor == "torque":
                phi, e = self._torque_regression(y_prev, y_own, P1_prev, P1, d_prev, d, prev.u[self.i])
            else:
                z = np.array([prev.y[0], prev.y[1], 0.0]) * RPM_TO_RAD_S
                z[self.i] = y_prev * RPM_TO_RAD_S
                z[2] = P1_prev
                yhat, phi = one_step_regressor(self.model, z, prev.u, d_prev, prev.theta, self.i, [self.i])
                e = y_own - yhat
            self.last_rls = self.rls.update(phi, e)
            theta_own = self.rls.theta
        damping = self.agent.theta.copy()
        if theta_own is not None:
            damping[self.i] = theta_own[0]
        self.w_used, self.feasible = self.gov(w_req, d, damping)
        self.agent.observe(y_own, self.w_used, d, theta_own)
        self._prev = (k, y_own, P1, d.copy())

    def _torque_regression(self, y0_rpm, y1_rpm, P1_0, P1_1, d0, d1, stroke_pct) -> tuple[np.ndarray, float]:
        """(φ_i, ε_i) of the torque balance of motor i over one sample (class docstring)."""
        i = self.i
        w0, w1 = y0_rpm * RPM_TO_RAD_S, y1_rpm * RPM_TO_RAD_S
        wm = 0.5 * (w0 + w1)
        dP = 0.5 * ((P1_0 - d0[2]) + (P1_1 - d1[2]))
        Psum = 0.5 * ((P1_0 + d0[2]) + (P1_1 + d1[2]))
        T = 0.5 * (d0[i] + d1[i])
        z = self._J * (w1 - w0) / self.cfg.period_s - self._ks * stroke_pct * dP + self._cfS * Psum * math.tanh(wm / self._wf) + T
        phi = np.array([-wm])
        return phi, float(z - phi[0] * self.rls.theta[0])

    @property
    def theta_own(self) -> float:
        return float(self.agent.theta[self.i])


def _measured_d(cfg: HydroCommon, inputs: Mapping[str, float]) -> np.ndarray:
    return np.array([inputs[cfg.signal("load1_meas[Nm]")], inputs[cfg.signal("load2_meas[Nm]")],
                     inputs[cfg.signal("p_lp[bar]")] * BAR_TO_PA])


def _sample_index(t_s: float, period_s: float) -> int:
    return int(round(t_s / period_s))


def _note_setpoint(task: Task, t_s: float, feasible: bool, reason: str, w_used) -> None:
    if not feasible:
        task.counters.out_of_range_inputs += 1
        task.counters.last_fault = (f"t={t_s:.6f}s set-point not reachable ({reason}); "
                                    f"tracking {w_used[0]:.1f}/{w_used[1]:.1f} rpm instead")


# ---------------------------------------------------------------------------------------
# one DNMPC agent per task (algorithm 9 over named signals)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class HydroDNMPCAgentConfig(HydroDNMPCCommon):
    agent: int  # 1 or 2: which motor this agent controls
    neighbour: str  # prefix of the neighbour's message signals (its task name, or a link's)
    order: list[int] = field(default_factory=lambda: [1, 2])  # algorithm 9's sequence

    def __post_init__(self):
        super().__post_init__()
        if self.agent not in (1, 2):
            raise ModelError(f"task '{self.name}': agent must be 1 or 2, got {self.agent}")
        if sorted(self.order) != [1, 2]:
            raise ModelError(f"task '{self.name}': order must be [1, 2] or [2, 1], got {self.order}")


def message_signals(prefix: str, Nu: int) -> dict[str, object]:
    """The signal names of an agent's message (see the module docstring)."""
    return {"U": tuple(f"{prefix}.U{m}[%]" for m in range(Nu)), "n": f"{prefix}.n[rpm]", "yhat": f"{prefix}.yhat[rpm]",
            "theta": f"{prefix}.theta[Nm*s/rad]", "seq": f"{prefix}.seq[1]"}


class HydroDNMPCAgentTask(Task):
    def __init__(self, cfg: HydroDNMPCAgentConfig):
        Nu = cfg.horizons.Nu
        i = cfg.agent
        self.cfg = cfg
        self.rx = message_signals(cfg.neighbour, Nu)
        self.tx = message_signals(cfg.name, Nu)
        self.y_sig = cfg.signal(f"w{i}[rpm]")
        self.u_sig = cfg.signal(f"stroke{i}[%]")
        n = cfg.name
        self.diag = {k: f"{n}.{k}" for k in ("V_before[rpm^2]", "V_after[rpm^2]", "frozen[1]", "comm_lost[1]",
                                             "sp_feasible[1]", "w1_used[rpm]", "w2_used[rpm]", "rls_cov[1]",
                                             "rls_flags[1]")}
        ins = (self.y_sig, *cfg.setpoints, cfg.signal("load1_meas[Nm]"), cfg.signal("load2_meas[Nm]"),
               cfg.signal("p_hp[bar]"), cfg.signal("p_lp[bar]"), *self.rx["U"], self.rx["n"], self.rx["yhat"],
               self.rx["theta"], self.rx["seq"])
        outs = (self.u_sig, *self.tx["U"], self.tx["n"], self.tx["yhat"], self.tx["theta"], self.tx["seq"],
                *self.diag.values())
        super().__init__(cfg.name, ins, outs, fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy)
        self.mode_outputs = (self.diag["comm_lost[1]"], self.diag["sp_feasible[1]"])
        self.context_outputs = (self.diag["frozen[1]"], self.diag["comm_lost[1]"])
        self.core: _AgentCore | None = None
        self.last_step = None

    def configure(self) -> None:
        order = [a - 1 for a in self.cfg.order]
        self.core = _AgentCore(self.cfg, self.cfg.agent - 1, order, self.cfg.dnmpc_config())

    def _inbox(self, inputs: Mapping[str, float]) -> dict[int, Message]:
        j = 1 - (self.cfg.agent - 1)
        th = np.array([inputs[self.rx["theta"]]])
        return {j: Message(int(round(inputs[self.rx["seq"]])), np.array([inputs[s] for s in self.rx["U"]]),
                           float(inputs[self.rx["n"]]), th, float(inputs[self.rx["yhat"]]))}

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        cfg, core = self.cfg, self.core
        k = _sample_index(t_s, cfg.period_s)
        w_req = [inputs[s] for s in cfg.setpoints]
        core.begin(k, inputs[self.y_sig], inputs[cfg.signal("p_hp[bar]")], w_req, _measured_d(cfg, inputs),
                   self._inbox(inputs))
        _note_setpoint(self, t_s, core.feasible, core.gov.reason, core.w_used)
        res = core.agent.optimise()
        msg = core.agent.commit()
        self.last_step = res
        if res.own.frozen:
            self.counters.last_fault = f"t={t_s:.6f}s global cost would rise: input frozen (theorem 6.2.1)"
        rls = core.last_rls
        flags = 0.0
        if rls is not None:
            flags = float(rls.cov_limited) + 2.0 * float(rls.projected) + 4.0 * float(rls.rejected) + 8.0 * float(rls.reset)
        d = self.diag
        out = {self.u_sig: res.u, self.tx["n"]: msg.n, self.tx["yhat"]: msg.yhat, self.tx["theta"]: core.theta_own,
               self.tx["seq"]: float(msg.seq),
               d["V_before[rpm^2]"]: res.own.V_before, d["V_after[rpm^2]"]: res.own.V_after,
               d["frozen[1]"]: float(res.own.frozen), d["comm_lost[1]"]: float(bool(res.lost)),
               d["sp_feasible[1]"]: float(core.feasible), d["w1_used[rpm]"]: float(core.w_used[0]),
               d["w2_used[rpm]"]: float(core.w_used[1]),
               d["rls_cov[1]"]: float(np.trace(core.rls.P)) if core.rls is not None else 0.0, d["rls_flags[1]"]: flags}
        for s, v in zip(self.tx["U"], msg.U):
            out[s] = float(v)
        return out

    def after_fault(self, t_s: float, applied: Mapping[str, float]) -> None:
        if self.core is not None:
            self.core.agent.hold(_sample_index(t_s, self.cfg.period_s), float(applied[self.u_sig]))

    def safe_outputs(self) -> dict[str, float]:
        out = {s: 0.0 for s in self.outputs}
        out[self.u_sig] = float(self.cfg.stroke_init_pct[self.cfg.agent - 1])
        return out


# ---------------------------------------------------------------------------------------
# both agents in one task (in-memory messages; lemma 6.2.1 with sweeps > 1)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class HydroDNMPCConfig(HydroDNMPCCommon):
    order: list[int] = field(default_factory=lambda: [1, 2])
    sweeps: int = 1
    sweep_tol: float = 1e-3  # [%]

    def __post_init__(self):
        super().__post_init__()
        self.dnmpc_config(self.sweeps, self.sweep_tol)


class HydroDNMPCTask(Task):
    def __init__(self, cfg: HydroDNMPCConfig):
        self.cfg = cfg
        n = cfg.name
        self.y_sigs = (cfg.signal("w1[rpm]"), cfg.signal("w2[rpm]"))
        self.u_sigs = (cfg.signal("stroke1[%]"), cfg.signal("stroke2[%]"))
        self.diag = {k: f"{n}.{k}" for k in ("V0[rpm^2]", "V1[rpm^2]", "V2[rpm^2]", "frozen[1]", "sweeps[1]",
                                             "sp_feasible[1]", "theta1[Nm*s/rad]", "theta2[Nm*s/rad]")}
        ins = (*self.y_sigs, *cfg.setpoints, cfg.signal("load1_meas[Nm]"), cfg.signal("load2_meas[Nm]"),
               cfg.signal("p_hp[bar]"), cfg.signal("p_lp[bar]"))
        super().__init__(n, ins, (*self.u_sigs, *self.diag.values()), fault_policy=cfg.fault_policy,
                         overrun_policy=cfg.overrun_policy)
        self.mode_outputs = (self.diag["sp_feasible[1]"],)
        self.context_outputs = (self.diag["sweeps[1]"], self.diag["frozen[1]"])
        self.cores: list[_AgentCore] = []

    def configure(self) -> None:
        order = [a - 1 for a in self.cfg.order]
        dcfg = self.cfg.dnmpc_config(self.cfg.sweeps, self.cfg.sweep_tol)
        self.order = order
        self.cores = [_AgentCore(self.cfg, i, order, dcfg) for i in range(2)]
        self.messages = {i: Message.empty(self.cfg.horizons.Nu, 1) for i in range(2)}

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        cfg = self.cfg
        k = _sample_index(t_s, cfg.period_s)
        w_req = [inputs[s] for s in cfg.setpoints]
        d = _measured_d(cfg, inputs)
        V = []
        frozen = 0
        for i in self.order:
            core = self.cores[i]
            core.begin(k, inputs[self.y_sigs[i]], inputs[cfg.signal("p_hp[bar]")], w_req, d,
                       {j: m for j, m in self.messages.items() if j != i})
            res = core.agent.optimise()
            if not V:
                V.append(res.own.V_before)
            V.append(res.own.V_after)
            frozen += res.own.frozen
            self.messages[i] = core.agent.commit()
        sweeps = 1
        while sweeps < cfg.sweeps:
            sweeps += 1
            moved = 0.0
            for i in self.order:
                cs = self.cores[i].agent.refine({j: m for j, m in self.messages.items() if j != i})
                moved = max(moved, float(np.max(np.abs(cs.delta))))
                frozen += cs.frozen
                V[-1 if i == self.order[-1] else 1] = cs.V_after
                self.messages[i] = self.cores[i].agent.commit()
            if moved <= cfg.sweep_tol:
                break
        c0 = self.cores[self.order[0]]
        _note_setpoint(self, t_s, c0.feasible, c0.gov.reason, c0.w_used)
        dg = self.diag
        return {self.u_sigs[0]: float(self.cores[0].agent.moves[0, 0]), self.u_sigs[1]: float(self.cores[1].agent.moves[1, 0]),
                dg["V0[rpm^2]"]: V[0], dg["V1[rpm^2]"]: V[1], dg["V2[rpm^2]"]: V[2], dg["frozen[1]"]: float(frozen),
                dg["sweeps[1]"]: float(sweeps), dg["sp_feasible[1]"]: float(c0.feasible),
                dg["theta1[Nm*s/rad]"]: self.cores[0].theta_own, dg["theta2[Nm*s/rad]"]: self.cores[1].theta_own}

    def after_fault(self, t_s: float, applied: Mapping[str, float]) -> None:
        k = _sample_index(t_s, self.cfg.period_s)
        for i, core in enumerate(self.cores):
            core.agent.hold(k, float(applied[self.u_sigs[i]]))

    def safe_outputs(self) -> dict[str, float]:
        out = {s: 0.0 for s in self.outputs}
        for i in range(2):
            out[self.u_sigs[i]] = float(self.cfg.stroke_init_pct[i])
        return out


# ---------------------------------------------------------------------------------------
# theorem 6.2.1 in a shared context (a monitor beside two agent tasks)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class HydroDNMPCMonitorConfig(HydroModelCommon):
    agents: list[str]  # the two agent tasks' names (their message prefixes), agent 1 first
    eval_substeps_factor: int = 4  # the evaluator integrates with this many times finer RK4 steps

    def __post_init__(self):
        super().__post_init__()
        if len(self.agents) != 2:
            raise ModelError(f"task '{self.name}': agents must name the two agent tasks, got {self.agents}")
        if int(self.eval_substeps_factor) != self.eval_substeps_factor or self.eval_substeps_factor < 1:
            raise ModelError(f"task '{self.name}': eval_substeps_factor must be a positive integer")

    def evaluator(self) -> HydrostatModel:
        return HydrostatModel(HydrostatParams(), Ts_s=self.period_s, n_substeps=self.n_substeps * self.eval_substeps_factor,
                              stroke_init_pct=tuple(self.stroke_init_pct), load_init_Nm=tuple(self.load_init_Nm),
                              damping=(self.damping_init, self.damping_init))


class HydroDNMPCMonitorTask(Task):
    def __init__(self, cfg: HydroDNMPCMonitorConfig):
        self.cfg = cfg
        Nu = cfg.horizons.Nu
        self.rx = [message_signals(a, Nu) for a in cfg.agents]
        self.w_sigs = (f"{cfg.agents[0]}.w1_used[rpm]", f"{cfg.agents[0]}.w2_used[rpm]")
        self.frozen_sigs = tuple(f"{a}.frozen[1]" for a in cfg.agents)
        n = cfg.name
        self.diag = {k: f"{n}.{k}" for k in ("V_before[rpm^2]", "V_after[rpm^2]", "tracking_after[rpm^2]",
                                             "penalty[rpm^2]", "tol[rpm^2]", "increased[1]", "frozen[1]", "fresh[1]")}
        ins = [s for rx in self.rx for s in (*rx["U"], rx["n"], rx["yhat"], rx["theta"], rx["seq"])]
        ins += [*self.w_sigs, *self.frozen_sigs, cfg.signal("load1_meas[Nm]"), cfg.signal("load2_meas[Nm]"),
                cfg.signal("p_lp[bar]")]
        super().__init__(n, tuple(ins), tuple(self.diag.values()), fault_policy=cfg.fault_policy,
                         overrun_policy=cfg.overrun_policy)
        self.mon: SharedCostMonitor | None = None

    def configure(self) -> None:
        cfg = self.cfg
        self.mon = SharedCostMonitor(cfg.model(), hydrostat_generic_model(cfg.evaluator()),
                                     DNMPCConfig(horizons=cfg.horizons, lam=cfg.lam, ref_alpha=cfg.ref_alpha),
                                     u_min=cfg.stroke_min_pct, u_max=cfg.stroke_max_pct, u0=cfg.stroke_init_pct)

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        k = _sample_index(t_s, self.cfg.period_s)
        msgs = {j: Message(int(round(inputs[rx["seq"]])), np.array([inputs[s] for s in rx["U"]]), float(inputs[rx["n"]]),
                           np.array([inputs[rx["theta"]]]), float(inputs[rx["yhat"]])) for j, rx in enumerate(self.rx)}
        fresh = all(m.seq == k + 1 for m in msgs.values())
        theta = np.array([float(msgs[0].theta[0]), float(msgs[1].theta[0])])
        frozen = int(sum(inputs[s] for s in self.frozen_sigs))
        c = self.mon.check(k, msgs, [inputs[s] for s in self.w_sigs], _measured_d(self.cfg, inputs), theta, frozen)
        dg = self.diag
        return {dg["V_before[rpm^2]"]: c.V_before, dg["V_after[rpm^2]"]: c.V_after,
                dg["tracking_after[rpm^2]"]: c.tracking_after, dg["penalty[rpm^2]"]: c.penalty, dg["tol[rpm^2]"]: c.tol,
                dg["increased[1]"]: float(c.increased), dg["frozen[1]"]: float(frozen), dg["fresh[1]"]: float(fresh)}

    def safe_outputs(self) -> dict[str, float]:
        return {s: math.nan for s in self.outputs}


# ---------------------------------------------------------------------------------------
# centralised NMPC baseline
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class HydroCNMPCConfig(HydroModelCommon):
    max_iter: int = 10
    tol_u: float = 1e-3  # [%]
    lam_retries: int = 4
    cnmpc_variant: str = "lm"  # "thesis": NEPSAC to tol_u, every step a QP (cnmpc module docstring)
    thesis_max_iter: int = 1000  # the "thesis" variant's safety cap
    qp_solver: str = "daqp"

    def __post_init__(self):
        super().__post_init__()
        if self.cnmpc_variant not in CNMPC_VARIANTS:
            raise ModelError(f"cnmpc_variant must be one of {', '.join(CNMPC_VARIANTS)}, got {self.cnmpc_variant!r}")
        self.cnmpc_config()  # validate at load time

    def cnmpc_config(self) -> CNMPCConfig:
        return CNMPCConfig(horizons=self.horizons, lam=self.lam, lam_up=self.lam_up, lam_retries=self.lam_retries,
                           max_iter=self.max_iter, tol_u=self.tol_u, ref_alpha=self.ref_alpha,
                           variant=self.cnmpc_variant, thesis_max_iter=self.thesis_max_iter, qp_solver=self.qp_solver)


class HydroCNMPCTask(Task):
    def __init__(self, cfg: HydroCNMPCConfig):
        self.cfg = cfg
        n = cfg.name
        self.y_sigs = (cfg.signal("w1[rpm]"), cfg.signal("w2[rpm]"))
        self.u_sigs = (cfg.signal("stroke1[%]"), cfg.signal("stroke2[%]"))
        self.diag = {k: f"{n}.{k}" for k in ("V0[rpm^2]", "V[rpm^2]", "iterations[1]", "converged[1]", "sp_feasible[1]",
                                             "cap_hit[1]")}
        ins = (*self.y_sigs, *cfg.setpoints, cfg.signal("load1_meas[Nm]"), cfg.signal("load2_meas[Nm]"),
               cfg.signal("p_lp[bar]"))
        super().__init__(n, ins, (*self.u_sigs, *self.diag.values()), fault_policy=cfg.fault_policy,
                         overrun_policy=cfg.overrun_policy)
        self.mode_outputs = (self.diag["sp_feasible[1]"],)
        self.context_outputs = (self.diag["iterations[1]"],)
        self.ctrl: CentralNEPSAC | None = None

    def configure(self) -> None:
        model = self.cfg.model()
        self.ctrl = CentralNEPSAC(model, self.cfg.cnmpc_config(), u_min=self.cfg.stroke_min_pct,
                                  u_max=self.cfg.stroke_max_pct, u0=self.cfg.stroke_init_pct)
        self.gov = SetpointGovernor(self.cfg.governor_params(), model.output(model.x0), self.cfg.check_setpoints)

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        cfg = self.cfg
        k = _sample_index(t_s, cfg.period_s)
        d = _measured_d(cfg, inputs)
        w, ok = self.gov([inputs[s] for s in cfg.setpoints], d, self.ctrl.theta)
        _note_setpoint(self, t_s, ok, self.gov.reason, w)
        res = self.ctrl.step(k, [inputs[s] for s in self.y_sigs], w, d)
        if res.qp_failures:
            self.counters.solver_failures += res.qp_failures
            self.counters.last_fault = f"t={t_s:.6f}s joint QP failed {res.qp_failures}x (step dropped)"
        dg = self.diag
        return {self.u_sigs[0]: float(res.u[0]), self.u_sigs[1]: float(res.u[1]), dg["V0[rpm^2]"]: float(res.cost_trace[0]),
                dg["V[rpm^2]"]: float(res.cost_trace[-1]), dg["iterations[1]"]: float(res.iterations),
                dg["converged[1]"]: float(res.converged), dg["sp_feasible[1]"]: float(ok),
                dg["cap_hit[1]"]: float(res.cap_hit)}

    def after_fault(self, t_s: float, applied: Mapping[str, float]) -> None:
        if self.ctrl is not None and self.ctrl.k == _sample_index(t_s, self.cfg.period_s):
            u = np.array([applied[s] for s in self.u_sigs], dtype=float)
            self.ctrl.u_prev = u
            self.ctrl.moves = np.repeat(u[:, None], self.cfg.horizons.Nu, axis=1)

    def safe_outputs(self) -> dict[str, float]:
        out = {s: 0.0 for s in self.outputs}
        for i in range(2):
            out[self.u_sigs[i]] = float(self.cfg.stroke_init_pct[i])
        return out


# ---------------------------------------------------------------------------------------
# PID baseline
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GainsConfig:
    Kp: float
    Ti_s: float
    Td_s: float = 0.0

    def gains(self) -> PIDGains:
        return PIDGains(self.Kp, self.Ti_s, self.Td_s)


@dataclass(frozen=True, kw_only=True)
class HydroPIDConfig(HydroCommon):
    sum_gains: GainsConfig  # on the speed-sum error [rpm]
    ratio_gains: GainsConfig  # on the speed-ratio error [1]

    def pid_config(self) -> SumRatioPIDConfig:
        return SumRatioPIDConfig(self.sum_gains.gains(), self.ratio_gains.gains(), self.period_s,
                                 tuple(self.stroke_init_pct), self.stroke_min_pct, self.stroke_max_pct)


class HydroPIDTask(Task):
    def __init__(self, cfg: HydroPIDConfig):
        self.cfg = cfg
        n = cfg.name
        self.y_sigs = (cfg.signal("w1[rpm]"), cfg.signal("w2[rpm]"))
        self.u_sigs = (cfg.signal("stroke1[%]"), cfg.signal("stroke2[%]"))
        self.diag = {k: f"{n}.{k}" for k in ("v_sum[1]", "v_ratio[1]", "clipped[1]")}
        super().__init__(n, (*self.y_sigs, *cfg.setpoints), (*self.u_sigs, *self.diag.values()),
                         fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy)
        self.pid = SumRatioPID(cfg.pid_config())

    def configure(self) -> None:
        self.pid.reset()

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        y1, y2 = (inputs[s] for s in self.y_sigs)
        w1, w2 = (inputs[s] for s in self.cfg.setpoints)
        r = self.pid.step(y1, y2, w1, w2)
        dg = self.diag
        return {self.u_sigs[0]: r.strokes[0], self.u_sigs[1]: r.strokes[1], dg["v_sum[1]"]: r.v_sum,
                dg["v_ratio[1]"]: r.v_ratio, dg["clipped[1]"]: float(r.clipped)}

    def safe_outputs(self) -> dict[str, float]:
        out = {s: 0.0 for s in self.outputs}
        for i in range(2):
            out[self.u_sigs[i]] = float(self.cfg.stroke_init_pct[i])
        return out


def build_dnmpc_agent(cfg: HydroDNMPCAgentConfig) -> HydroDNMPCAgentTask:
    return HydroDNMPCAgentTask(cfg)


def build_dnmpc(cfg: HydroDNMPCConfig) -> HydroDNMPCTask:
    return HydroDNMPCTask(cfg)


def build_dnmpc_monitor(cfg: HydroDNMPCMonitorConfig) -> HydroDNMPCMonitorTask:
    return HydroDNMPCMonitorTask(cfg)


def build_cnmpc(cfg: HydroCNMPCConfig) -> HydroCNMPCTask:
    return HydroCNMPCTask(cfg)


def build_pid(cfg: HydroPIDConfig) -> HydroPIDTask:
    return HydroPIDTask(cfg)


DNMPC_AGENT_TASK = TaskType(HydroDNMPCAgentConfig, build_dnmpc_agent, "one hydrostat DNMPC agent of algorithm 9 (+ its distributed RLS)")

DNMPC_TASK = TaskType(HydroDNMPCConfig, build_dnmpc, "both hydrostat DNMPC agents in one task (sweeps: lemma 6.2.1)")

CNMPC_TASK = TaskType(HydroCNMPCConfig, build_cnmpc, "centralised multivariable NEPSAC baseline (hydrostat)")

PID_TASK = TaskType(HydroPIDConfig, build_pid, "sum/ratio decoupled PID pair (6.28-6.31, hydrostat)")

DNMPC_MONITOR_TASK = TaskType(HydroDNMPCMonitorConfig, build_dnmpc_monitor,
                              "theorem 6.2.1 in one context shared by both DNMPC agents (independent evaluation of 6.8)")
