"""Iterative optimisation (thesis B.2.2) in the rate-group runtime: the 1 ms plan task and the
``io`` learner of the 100 ms supervisor.

* The plan task (``type = "clutch_io_plan"``, :class:`ClutchIOPlanTask`) plays the optimal input
  the supervisor published for the engagement (``<learner>.u000[A]`` … ``u<N-1>[A]`` at
  ``plan_ts_ms``, held, then the ramp to 0.25 A: :func:`~rtctl.apps.clutch.learn.io_clutch.io_current_1ms`),
  scores the engagement as the trial bench does ((5.36) from the planned switch K1·Ts) and,
  in the release that closes it, computes what IO's high level learns from — the 20 ms means
  of the pressure and of the zero-phase filtered slip over the whole trial, the torque cue's
  contact and the slip state at the planned switch
  (:func:`~rtctl.apps.clutch.learn.io_clutch.io_trial_data`, the bench's own function) — and
  carries it in the record ``clutch.iorec.*`` (a bounded buffer: ``t_max_s / plan_ts`` samples
  of each signal).
* The learner (``learner = "io"``, ``[task.io]``: the :class:`~rtctl.apps.clutch.learn.io_clutch.IOConfig`
  keys) is :class:`~rtctl.apps.clutch.learn.io_clutch.IOCore`, the object the trial bench's
  :func:`~rtctl.apps.clutch.learn.io_clutch.run_io` drives: per record it learns (RLS models,
  piston model, p1, x_trans, prediction error) and solves (B.4) for the next engagement. It
  publishes the plan, K1, and as diagnostics the plan's sample time and tail ramp (the plan
  task checks them against its own configuration), p1, x_trans, the planned fill, the planned
  j_max (−1: infeasible, the previous input repeated), the prediction errors (fig. B.8) and
  the unsafe-engagement count. (B.4) took up to 0.43 s per solve here (p99 0.17 s over a
  12-engagement run): the 100 ms release that solves runs late (sim clock: no effect on the
  sequence; the plan task waits for the handshake).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.learn.bench import T_MAX_S, TS_S, TrialResult, applied_current
from rtctl.apps.clutch.learn.io_clutch import IOConfig, IOCore, IOTrialData, io_current_1ms, io_trial_data
from rtctl.apps.clutch.learning import Learner, ParamSpec
from rtctl.apps.clutch.profile_learners import ProfileRecord, profile_record, rekey_config_error
from rtctl.apps.clutch.profile_task import ClutchProfileConfig, OpenLoopEngagementTask
from rtctl.errors import ConfigError, ModelError
from rtctl.tasklib.common import TaskType

IOREC = "clutch.iorec"
SCALARS = (("n_m", "1"), ("t_contact", "s"), ("s_switch", "1"), ("s_dot_switch", "1/s"), ("t_end", "s"), ("K1", "1"))


def plan_name(k: int) -> str:
    return f"u{k:03d}[A]"


def record_signals(n_rec: int) -> tuple[str, ...]:
    """The IO part of the record: scalars, then ``n_rec`` pressure and ``n_rec`` slip means."""
    return (*(f"{IOREC}.{f}[{u}]" for f, u in SCALARS), *(f"{IOREC}.p_m{k:03d}[bar]" for k in range(n_rec)),
            *(f"{IOREC}.s_m{k:03d}[1]" for k in range(n_rec)))


def n_record(t_max_s: float, plan_ts_s: float) -> int:
    return int(round(t_max_s / TS_S)) // int(round(plan_ts_s / TS_S))


# -- the 1 ms plan task -------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ClutchIOPlanConfig(ClutchProfileConfig):
    plan_samples: int = 70  # = [task.io] horizon_s / Ts_s
    plan_ts_ms: float = 20.0  # = [task.io] Ts_s
    tail_ramp_A_per_s: float = 0.5  # = [task.io] tail_ramp_A_per_s

    def __post_init__(self):
        super().__post_init__()
        if self.plan_samples < 1:
            raise ConfigError(f"must be >= 1, got {self.plan_samples}", key="plan_samples")
        ds = self.plan_ts_ms / (TS_S * 1e3)
        if not (self.plan_ts_ms > 0 and abs(ds - round(ds)) < 1e-9):
            raise ConfigError(f"must be a positive multiple of {TS_S * 1e3:g} ms, got {self.plan_ts_ms}", key="plan_ts_ms")


class ClutchIOPlanTask(OpenLoopEngagementTask):
    """Plays IO's optimal input per engagement; the record carries the score and :class:`IOTrialData`."""

    def __init__(self, cfg: ClutchIOPlanConfig):
        self.plan_ts_s = cfg.plan_ts_ms * 1e-3
        self.n_rec = n_record(cfg.t_max_s, self.plan_ts_s)
        plan_in = (*(cs.learned(cfg.learner, plan_name(k)) for k in range(cfg.plan_samples)),
                   cs.learned(cfg.learner, "K1[1]"), cs.learned(cfg.learner, "plan_ts[s]"),
                   cs.learned(cfg.learner, "tail_ramp[A/s]"))
        super().__init__(cfg, plan_in, ("clutch.io.K1[1]",), record_signals(self.n_rec))
        self.io_cfg = IOConfig(Ts_s=self.plan_ts_s)
        self.K1 = 0
        self.mismatch = ""

    def _latch(self, inputs: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, float | None]:
        cfg = self.cfg
        n = cfg.plan_samples
        ts, ramp = float(inputs[self._params_in[n + 1]]), float(inputs[self._params_in[n + 2]])
        if abs(ts - self.plan_ts_s) > 1e-12 or abs(ramp - cfg.tail_ramp_A_per_s) > 1e-12:
            raise ModelError(f"task '{cfg.name}': the learner plans at {ts} s with a {ramp} A/s tail, this task is "
                             f"configured for {self.plan_ts_s} s and {cfg.tail_ramp_A_per_s} A/s (plan_ts_ms, "
                             f"tail_ramp_A_per_s)")
        u = np.array([float(inputs[s]) for s in self._params_in[:n]])
        self.K1 = int(round(float(inputs[self._params_in[n]])))
        cur = applied_current(io_current_1ms(u, self.plan_ts_s, cfg.tail_ramp_A_per_s), cfg.t_max_s)
        return cur, np.array([float(self.K1)]), self.K1 * self.plan_ts_s

    def _extra_record(self, r: TrialResult) -> np.ndarray:
        d = io_trial_data(r, self.K1, self.io_cfg)
        n = self.n_rec
        p = np.full(n, cs.NOT_OBSERVED)
        s = np.full(n, cs.NOT_OBSERVED)
        p[: d.p_m.size], s[: d.s_m.size] = d.p_m[:n], d.s_m[:n]

        def v(x):
            return float(x) if math.isfinite(x) else cs.NOT_OBSERVED

        head = [float(min(d.p_m.size, n)), v(d.t_contact_s), v(d.s_switch), v(d.s_dot_switch), v(d.t_end_s), float(self.K1)]
        return np.r_[head, p, s]

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        try:
            return super().step(t_s, inputs)
        except ModelError as e:  # the learner's plan does not fit this task: no engagement starts
            if not self.mismatch:
                self.mismatch = str(e)
                self.counters.last_fault = f"t={t_s:.3f}s {e}"
            self.phase = 0
            return self.safe_outputs()


def build_io_plan_task(cfg: ClutchIOPlanConfig) -> ClutchIOPlanTask:
    return ClutchIOPlanTask(cfg)


TASK_TYPE = TaskType(ClutchIOPlanConfig, build_io_plan_task,
                     "IO's optimal input (B.4) per engagement, scored as the trial bench; record with 20 ms data")


# -- the learner -------------------------------------------------------------------------------
@dataclass(frozen=True)
class IORecord(ProfileRecord):
    """A plan engagement's record: the score (as :class:`ProfileRecord`) and :class:`IOTrialData`."""

    data: IOTrialData | None = None
    K1: int = 0


def io_record(inputs: Mapping[str, float], index: int, params: Mapping[str, float]) -> IORecord:
    base = profile_record(inputs, index, params)

    def f(name: str, unit: str) -> float:
        v = float(inputs[f"{IOREC}.{name}[{unit}]"])
        return math.nan if v == cs.NOT_OBSERVED else v

    n = int(inputs[f"{IOREC}.n_m[1]"])
    p_m = np.array([float(inputs[f"{IOREC}.p_m{k:03d}[bar]"]) for k in range(n)])
    s_m = np.array([float(inputs[f"{IOREC}.s_m{k:03d}[1]"]) for k in range(n)])
    data = IOTrialData(p_m, s_m, f("t_contact", "s"), f("s_switch", "1"), f("s_dot_switch", "1/s"), f("t_end", "s"),
                       base.engagement_time_s)
    return IORecord(**{k: getattr(base, k) for k in base.__dataclass_fields__}, data=data,
                    K1=int(inputs[f"{IOREC}.K1[1]"]))


@dataclass(frozen=True)
class IOLearnerConfig(IOConfig):
    """``[task.io]``: the :class:`~rtctl.apps.clutch.learn.io_clutch.IOConfig` keys."""

    def __post_init__(self):
        try:
            super().__post_init__()
        except ConfigError as e:
            raise rekey_config_error(e, "io") from None

    def core_config(self) -> IOConfig:
        return IOConfig(**{f: getattr(self, f) for f in IOConfig.__dataclass_fields__})


class IOLearner(Learner):
    """IO's two levels (:class:`IOCore`) between engagements: learn from the record, solve (B.4)."""

    diagnostic_names = ("plan_ts[s]", "tail_ramp[A/s]", "p1[bar]", "s_trans[1]", "v_trans[1/s]", "t_fill[s]",
                        "j_max_planned[1/s2]", "pred_err_p[bar]", "pred_err_s[1]", "undone_steps[1]",
                        "unsafe_engagements[1]")

    def __init__(self, cfg: IOLearnerConfig | None = None):
        self.config = cfg or IOLearnerConfig()
        self.core = IOCore(self.config.core_config())
        self.N = self.core.N
        self.plan = self.core.plan()
        u, K1 = self.plan
        specs = (*(ParamSpec(plan_name(k), 0.0, 0.8, float(u[k])) for k in range(self.N)),
                 ParamSpec("K1[1]", 1.0, float(self.N), float(K1)))
        super().__init__(specs)
        self.unsafe_engagements = 0

    def _as_params(self, u: np.ndarray, K1: int) -> dict[str, float]:
        out = {plan_name(k): float(u[k]) for k in range(self.N)}
        out["K1[1]"] = float(K1)
        return out

    def initial(self) -> dict[str, float]:
        return self._as_params(*self.plan)

    def _propose(self, record: IORecord) -> tuple[dict[str, float], str]:
        u, K1 = self.plan  # what this engagement ran (the supervisor issued it)
        if record.data is None or record.K1 != K1:
            raise ModelError(f"engagement {record.index}: the record's K1 {record.K1} is not the plan's {K1}")
        self.unsafe_engagements += int(record.unsafe)
        e_f, e_s = self.core.learn(u, K1, record.data)
        self.plan = self.core.plan()
        note = f"engagement {record.index}: prediction error p {e_f:.3g} bar, s {e_s:.3g}"
        if record.unsafe:
            note += f"; unsafe ({', '.join(record.fault_list)}): scored, recorded"
        if self.core.out.j_max_planned[-1] is None:
            note += "; (B.4) infeasible: the previous input again"
        return self._as_params(*self.plan), note

    def diagnostics(self) -> dict[str, float]:
        core = self.core
        pe = core.out.prediction_error[-1] if core.out.prediction_error else (math.nan, math.nan)
        jm = core.out.j_max_planned[-1] if core.out.j_max_planned else None

        def fin(x):
            return float(x) if x is not None and math.isfinite(x) else cs.NOT_OBSERVED

        return {"plan_ts[s]": core.cfg.Ts_s, "tail_ramp[A/s]": core.cfg.tail_ramp_A_per_s, "p1[bar]": core.p1,
                "s_trans[1]": core.x_trans[0], "v_trans[1/s]": core.x_trans[1], "t_fill[s]": self.plan[1] * core.cfg.Ts_s,
                "j_max_planned[1/s2]": fin(jm), "pred_err_p[bar]": fin(pe[0]), "pred_err_s[1]": fin(pe[1]),
                "undone_steps[1]": float(core.out.undone_steps), "unsafe_engagements[1]": float(self.unsafe_engagements)}


def io_record_signals(cfg: IOLearnerConfig | None = None) -> tuple[str, ...]:
    c = cfg or IOLearnerConfig()
    return (*cs.PREC_SIGNALS, *record_signals(n_record(T_MAX_S, c.Ts_s)))

