"""Piecewise-constant signal generator: set-point schedules and disturbance steps."""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Mapping

from rtctl.errors import ModelError
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import Task


@dataclass(frozen=True, kw_only=True)
class ProfileConfig(TaskCommon):
    output: str  # e.g. "msd.w[mm]"
    times_s: list[float]
    values: list[float]

    def __post_init__(self):
        if len(self.times_s) != len(self.values) or not self.times_s:
            raise ModelError(
                f"profile '{self.name}': times_s ({len(self.times_s)}) and values ({len(self.values)}) "
                "must be non-empty lists of the same length"
            )
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:])):
            raise ModelError(f"profile '{self.name}': times_s must be strictly increasing")


class ProfileTask(Task):
    """Outputs values[i] for times_s[i] <= t < times_s[i+1] (values[0] before times_s[0])."""

    def __init__(self, cfg: ProfileConfig):
        super().__init__(cfg.name, (), (cfg.output,), fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy)
        self._times = list(cfg.times_s)
        self._values = list(cfg.values)
        self._out = cfg.output

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        i = max(bisect.bisect_right(self._times, t_s + 1e-12) - 1, 0)
        return {self._out: self._values[i]}

    def safe_outputs(self) -> dict[str, float]:
        return {self._out: self._values[0]}


def build_profile(cfg: ProfileConfig) -> ProfileTask:
    return ProfileTask(cfg)


TASK_TYPE = TaskType(ProfileConfig, build_profile, "piecewise-constant signal generator (set-points, disturbances)")
