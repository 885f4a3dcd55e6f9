"""Learning supervisor: the slow (100 ms) half of the two-level controller (algorithm 8).

It watches the engagement record the 1 ms sequencer publishes (``clutch.rec.*``); when the
count of completed engagements grows it builds an :class:`~rtctl.apps.clutch.learning.EngagementRecord`
(with the parameters it had issued for that engagement), asks the configured
:class:`~rtctl.apps.clutch.learning.Learner` for the next parameters and publishes them as
``<name>.<parameter>`` together with ``<name>.for_engagement[1]``, the index of the engagement
they are for (the sequencer's start handshake). Parameters the learner had to clamp to their
physical range are counted (``clamped_parameters``) and logged (``last_fault``).

Learners are registered by name in :data:`LEARNERS` (config class, factory, the record signals
it reads and how they become its record), so the appendix-B baselines plug in with a table of
their own: ``learner = "two_level"`` and ``[task.two_level]`` with that learner's keys (the
sequencer's record ``clutch.rec.*``), ``learner = "ga"`` / ``"pgpe"`` with ``[task.ga]`` /
``[task.pgpe]`` (the profile task's record ``clutch.prec.*``, :mod:`rtctl.apps.clutch.profile_learners`),
``learner = "io"`` with ``[task.io]`` (the plan task's record ``clutch.prec.*`` + ``clutch.iorec.*``,
:mod:`rtctl.apps.clutch.io_runtime`), ``learner = "2l_ilc"`` with ``[task.ilc]`` (the ILC task's record
``clutch.prec.*`` + ``clutch.ilcrec.*``, :mod:`rtctl.apps.clutch.ilc_runtime`).
An unknown name is refused by key (``task[i].learner``). A learner's ``diagnostics()`` (if it
has ``diagnostic_names``) are published as ``<name>.<diagnostic>`` after every update; its
``commands()`` (if it has ``command_names``: a setting of the engagement it issues besides its
parameters, such as the profile learners' load selection ``load_scale[1]`` for the reduced-load
pre-test) as ``<name>.<command>``, with the parameters.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Mapping

from rtctl.apps.clutch.learning import EngagementRecord, Learner, TwoLevelConfig, TwoLevelLearner
from rtctl.apps.clutch.ilc_runtime import ILC_RECORD_SIGNALS, ILC2LLearner, ILC2LLearnerConfig, ilc_record
from rtctl.apps.clutch.io_runtime import IOLearner, IOLearnerConfig, io_record, io_record_signals
from rtctl.apps.clutch.profile_learners import GALearner, GALearnerConfig, PGPELearner, PGPELearnerConfig, profile_record
from rtctl.errors import ConfigError
from rtctl.apps.clutch import signals as cs
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import Task, TaskCounters


def _two_level_record(inputs: Mapping[str, float], index: int, params: Mapping[str, float]) -> EngagementRecord:
    def f(name: str) -> float:
        v = float(inputs[cs.rec(name)])
        return math.nan if v == cs.NOT_OBSERVED else v

    return EngagementRecord(
        index=index, params=params, t_drag_s=f("t_drag"),
        t_contact_s=f("t_contact"), t_switch_s=f("t_switch"), t_lock_s=f("t_lock"), s_switch=f("s_switch"),
        s_dot_switch=float(inputs[cs.rec("s_dot_switch")]) if f("s_switch") == f("s_switch") else math.nan,
        max_abs_jerk=f("max_jerk"), engagement_time_s=f("eng_time"), torque_peak_Nm=f("torque_peak"),
        t_observed_s=f("t_observed"), faults=int(inputs[cs.rec("faults")]),
    )


HISTORY_LEN = 64  # learning updates kept in LearningSupervisor.history


@dataclass(frozen=True)
class LearnerType:
    config_cls: type
    build: Callable[[object], Learner]
    record_signals: tuple[str, ...] | Callable = cs.REC_SIGNALS  # what the supervisor reads (or f(learner config))
    make_record: Callable = _two_level_record  # (inputs, index, params) -> the learner's record
    count_signal: str = cs.rec("count")
    section: str = ""  # the config table's name under [task], if not the learner's name


LEARNERS: dict[str, LearnerType] = {
    "two_level": LearnerType(TwoLevelConfig, TwoLevelLearner),
    "ga": LearnerType(GALearnerConfig, GALearner, (*cs.PREC_SIGNALS, cs.PREC_LOAD_SCALE), profile_record, cs.prec("count")),
    "pgpe": LearnerType(PGPELearnerConfig, PGPELearner, (*cs.PREC_SIGNALS, cs.PREC_LOAD_SCALE), profile_record,
                        cs.prec("count")),
    "io": LearnerType(IOLearnerConfig, IOLearner, io_record_signals, io_record, cs.prec("count")),
    "2l_ilc": LearnerType(ILC2LLearnerConfig, ILC2LLearner, ILC_RECORD_SIGNALS, ilc_record, cs.prec("count"), "ilc"),
}


@dataclass(frozen=True, kw_only=True)
class LearningSupervisorConfig(TaskCommon):
    learner: str = "two_level"
    two_level: TwoLevelConfig = field(default_factory=TwoLevelConfig)
    ga: GALearnerConfig = field(default_factory=GALearnerConfig)
    pgpe: PGPELearnerConfig = field(default_factory=PGPELearnerConfig)
    io: IOLearnerConfig = field(default_factory=IOLearnerConfig)
    ilc: ILC2LLearnerConfig = field(default_factory=ILC2LLearnerConfig)

    def __post_init__(self):
        if self.learner not in LEARNERS:
            raise ConfigError(f"task '{self.name}': unknown learner '{self.learner}' (known: {', '.join(LEARNERS)})",
                              key="learner")

    def learner_config(self):
        return getattr(self, LEARNERS[self.learner].section or self.learner)


class SupervisorCounters(TaskCounters):
    def __init__(self):
        super().__init__()
        self.updates = 0
        self.clamped_parameters = 0
        self.faulted_records = 0


class LearningSupervisor(Task):
    def __init__(self, cfg: LearningSupervisorConfig):
        self.cfg = cfg
        self.kind = LEARNERS[cfg.learner]
        self.learner = self.kind.build(cfg.learner_config())
        self._param_out = tuple(cs.learned(cfg.name, n) for n in self.learner.names)
        self._for = cs.learned(cfg.name, "for_engagement[1]")
        self._clamped = cs.learned(cfg.name, "clamped[1]")
        self._diag = tuple((n, cs.learned(cfg.name, n)) for n in getattr(self.learner, "diagnostic_names", ()))
        self._cmd = tuple((n, cs.learned(cfg.name, n)) for n in getattr(self.learner, "command_names", ()))
        rec = self.kind.record_signals
        super().__init__(cfg.name, tuple(rec(cfg.learner_config()) if callable(rec) else rec),
                         (*self._param_out, self._for, self._clamped, *(sig for _, sig in self._cmd),
                          *(sig for _, sig in self._diag)),
                         fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy)
        self.counters = SupervisorCounters()
        self.context_outputs = (self._for,)

    def configure(self) -> None:
        self.params = self.learner.initial()
        # the parameters issued for the engagement not yet recorded (only that one is ever looked
        # up: the record of engagement `done` comes next), so the dict stays one entry long
        self.issued: dict[int, dict[str, float]] = {0: dict(self.params)}
        self.done = 0  # records consumed
        # the last HISTORY_LEN learning updates, for inspection: bounded, a soak runs thousands
        self.history: deque[dict] = deque(maxlen=HISTORY_LEN)

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        count = int(inputs[self.kind.count_signal])
        if count > self.done:
            index = count - 1
            rec = self.kind.make_record(inputs, index, self.issued.get(index, self.params))
            res = self.learner.update(rec)
            c = self.counters
            c.updates += 1
            if rec.faults:
                c.faulted_records += 1
            if res.clamped:
                c.clamped_parameters += len(res.clamped)
                c.last_fault = (f"t={t_s:.3f}s after engagement {index}: clamped {', '.join(res.clamped)} "
                                f"(proposed {', '.join(f'{k}={res.proposal[k]:.4g}' for k in res.clamped)})")
            self.params = res.params
            self.issued = {count: dict(res.params)}
            self.done = count
            self.history.append({"engagement": index, "faults": rec.fault_list, "clamped": res.clamped,
                                 "note": res.note})
        return self.safe_outputs()

    def safe_outputs(self) -> dict[str, float]:
        out = {sig: self.params[n] for sig, n in zip(self._param_out, self.learner.names)}
        out[self._for] = float(self.done)
        out[self._clamped] = float(self.counters.clamped_parameters)
        if self._cmd:
            c = self.learner.commands()
            for n, sig in self._cmd:
                out[sig] = float(c[n])
        if self._diag:
            d = self.learner.diagnostics()
            for n, sig in self._diag:
                out[sig] = float(d[n])
        return out


def build_supervisor(cfg: LearningSupervisorConfig) -> LearningSupervisor:
    return LearningSupervisor(cfg)


TASK_TYPE = TaskType(LearningSupervisorConfig, build_supervisor, "learning laws between engagements (alg. 8)")
