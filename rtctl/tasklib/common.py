"""Config fields every task type shares."""

from __future__ import annotations

from dataclasses import dataclass, field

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
