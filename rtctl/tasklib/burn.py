"""A task that burns a fixed amount of CPU per release (for preemption measurements).

The work is a fixed number of loop iterations calibrated once in ``configure()`` (the
lifecycle step where clocks may be read); ``step()`` itself never reads a clock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping

from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import Task


@dataclass(frozen=True, kw_only=True)
class BurnConfig(TaskCommon):
    burn_ms: float
    output: str  # a counter signal, e.g. "load.count[1]"
    inputs: list[str] = ()  # optional signals read (to create data flow)


def _spin(n: int) -> int:
    acc = 0
    for i in range(n):
        acc = (acc + i * i) % 1000003
    return acc


class BurnTask(Task):
    def __init__(self, cfg: BurnConfig):
        super().__init__(cfg.name, tuple(cfg.inputs), (cfg.output,), overrun_policy=cfg.overrun_policy, fault_policy=cfg.fault_policy)
        self._burn_s = cfg.burn_ms * 1e-3
        self._iters = 0
        self._count = 0
        self._out = cfg.output

    def configure(self) -> None:
        n = 20000
        while True:
            t0 = time.process_time()
            _spin(n)
            dt = time.process_time() - t0
            if dt > 0.02:
                break
            n *= 2
        self._iters = max(1, int(n * self._burn_s / dt))

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        _spin(self._iters)
        self._count += 1
        return {self._out: float(self._count)}


def build_burn(cfg: BurnConfig) -> BurnTask:
    return BurnTask(cfg)


TASK_TYPE = TaskType(BurnConfig, build_burn, "CPU load of a fixed duration per release (preemption tests)")
