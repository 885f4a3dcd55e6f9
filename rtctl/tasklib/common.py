"""Config fields every task type shares, and what a task type is (its config class, factory, summary)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from rtctl.tasks import FaultPolicy, OverrunPolicy


@dataclass(frozen=True, kw_only=True)
class TaskCommon:
    name: str
    type: str
    period_ms: float
    overrun_policy: OverrunPolicy = OverrunPolicy.SKIP
    fault_policy: FaultPolicy = FaultPolicy.HOLD
    extra_outputs: list[str] = field(default_factory=list)  # reserved for diagnostics

    @property
    def period_s(self) -> float:
        return self.period_ms * 1e-3


@dataclass(frozen=True)
class TaskType:
    """A ``[[task]] type``: the typed config dataclass its TOML table parses into, and the
    ``build(config) -> Task`` factory (called in the process that runs the task's rate group)."""

    config_cls: type
    build: Callable
    summary: str
