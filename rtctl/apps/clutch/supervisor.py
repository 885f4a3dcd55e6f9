"""Learning supervisor: the slow (100 ms) half of the two-level controller (algorithm 8).

It watches the engagement record the 1 ms sequencer publishes (``clutch.rec.*``); when the
count of completed engagements grows it builds an :class:`~rtctl.apps.clutch.learning.EngagementRecord`
(with the parameters it had issued for that engagement), asks the configured
:class:`~rtctl.apps.clutch.learning.Learner` for the next parameters and publishes them as
``<name>.<parameter>`` together with ``<name>.for_engagement[1]``, the index of the engagement
they are for (the sequencer's start handshake). Parameters the learner had to clamp to their
physical range are counted (``clamped_parameters``) and logged (``last_fault``).

Learners are registered by name in :data:`LEARNERS` (config class + factory), so the
appendix-B baselines plug in with a table of their own: ``learner = "two_level"`` and
``[task.two_level]`` with that learner's keys.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Mapping

from rtctl.apps.clutch.learning import EngagementRecord, Learner, TwoLevelConfig, TwoLevelLearner, fault_names
from rtctl.errors import ModelError
from rtctl.apps.clutch import signals as cs
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import Task, TaskCounters


HISTORY_LEN = 64  # learning updates kept in LearningSupervisor.history


@dataclass(frozen=True)
class LearnerType:
    config_cls: type
    build: Callable[[object], Learner]


LEARNERS: dict[str, LearnerType] = {
    "two_level": LearnerType(TwoLevelConfig, TwoLevelLearner),
}


@dataclass(frozen=True, kw_only=True)
class LearningSupervisorConfig(TaskCommon):
    learner: str = "two_level"
    two_level: TwoLevelConfig = field(default_factory=TwoLevelConfig)

    def __post_init__(self):
        if self.learner not in LEARNERS:
            raise ModelError(f"task '{self.name}': unknown learner '{self.learner}' (known: {', '.join(LEARNERS)})")

    def learner_config(self):
        return getattr(self, self.learner)


class SupervisorCounters(TaskCounters):
    def __init__(self):
        super().__init__()
        self.updates = 0
        self.clamped_parameters = 0
        self.faulted_records = 0


class LearningSupervisor(Task):
    def __init__(self, cfg: LearningSupervisorConfig):
        self.cfg = cfg
        self.learner = LEARNERS[cfg.learner].build(cfg.learner_config())
        self._param_out = tuple(cs.learned(cfg.name, n) for n in self.learner.names)
        self._for = cs.learned(cfg.name, "for_engagement[1]")
        self._clamped = cs.learned(cfg.name, "clamped[1]")
        super().__init__(cfg.name, cs.REC_SIGNALS, (*self._param_out, self._for, self._clamped),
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

    def _record(self, inputs: Mapping[str, float], index: int) -> EngagementRecord:
        def f(name: str) -> float:
            v = float(inputs[cs.rec(name)])
            return math.nan if v == cs.NOT_OBSERVED else v

        return EngagementRecord(
            index=index, params=self.issued.get(index, self.params), t_drag_s=f("t_drag"),
            t_contact_s=f("t_contact"), t_switch_s=f("t_switch"), t_lock_s=f("t_lock"), s_switch=f("s_switch"),
            s_dot_switch=float(inputs[cs.rec("s_dot_switch")]) if f("s_switch") == f("s_switch") else math.nan,
            max_abs_jerk=f("max_jerk"), engagement_time_s=f("eng_time"), torque_peak_Nm=f("torque_peak"),
            t_observed_s=f("t_observed"), faults=int(inputs[cs.rec("faults")]),
        )

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        count = int(inputs[cs.rec("count")])
        if count > self.done:
            index = count - 1
            rec = self._record(inputs, index)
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
            self.history.append({"engagement": index, "faults": fault_names(rec.faults), "clamped": res.clamped,
                                 "note": res.note})
        out = {sig: self.params[n] for sig, n in zip(self._param_out, self.learner.names)}
        out[self._for] = float(self.done)
        out[self._clamped] = float(self.counters.clamped_parameters)
        return out

    def safe_outputs(self) -> dict[str, float]:
        out = {sig: self.params[n] for sig, n in zip(self._param_out, self.learner.names)}
        out[self._for] = float(self.done)
        out[self._clamped] = float(self.counters.clamped_parameters)
        return out


def build_supervisor(cfg: LearningSupervisorConfig) -> LearningSupervisor:
    return LearningSupervisor(cfg)


TASK_TYPE = TaskType(LearningSupervisorConfig, build_supervisor, "learning laws between engagements (alg. 8)")
