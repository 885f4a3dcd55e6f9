"""The task interface: what the scheduler runs.

A task is a pure function of ``(t, inputs)`` with internal state (ros2_control's
``update()``). It never sleeps, never reads a clock and never touches I/O: the runtime hands
it the release time and a snapshot of its input signals and takes its outputs.

Lifecycle (ros2_control style): ``configure()`` allocates and sets solvers up (not real-time
safe, called once before the first release); ``update()`` is the real-time hot path;
``safe_outputs()`` gives the outputs of the "safe output" policy.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import Enum
from typing import Mapping

from rtctl.signals import parse_signal


class OverrunPolicy(str, Enum):
    """What the scheduler does when a release finishes after the next release time."""

    SKIP = "skip"  # skip the releases that were missed; resume on the next future release
    LATE = "late"  # run the missed release immediately (late), then catch up
    SAFE = "safe"  # publish the task's safe outputs for the next release instead of running it


class FaultPolicy(str, Enum):
    """What a task does with a bad input sample (NaN, out of range) or an exception."""

    HOLD = "hold"  # keep the previous outputs
    SAFE = "safe"  # publish safe_outputs()


@dataclass
class TaskCounters:
    """Fault counters kept by every task and written to the run directory."""

    nan_inputs: int = 0
    out_of_range_inputs: int = 0
    exceptions: int = 0
    solver_failures: int = 0
    safe_output_releases: int = 0
    held_output_releases: int = 0
    last_fault: str = ""

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class InputRange:
    """Plausibility range of an input signal (same unit as the signal)."""

    low: float = -math.inf
    high: float = math.inf


class Task(ABC):
    """A periodic task bound to one rate group.

    Subclasses set ``inputs``/``outputs`` (full signal names with units) and implement
    ``step``. ``update`` wraps ``step`` with input validation and the fault policy, so a NaN
    or out-of-range sensor is detected, counted and handled instead of reaching the solver.
    """

    def __init__(
        self,
        name: str,
        inputs: tuple[str, ...],
        outputs: tuple[str, ...],
        *,
        input_ranges: Mapping[str, InputRange] | None = None,
        fault_policy: FaultPolicy = FaultPolicy.HOLD,
        overrun_policy: OverrunPolicy = OverrunPolicy.SKIP,
    ):
        for s in (*inputs, *outputs):
            parse_signal(s)
        self.name = name
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        self.input_ranges = dict(input_ranges or {})
        self.fault_policy = FaultPolicy(fault_policy)
        self.overrun_policy = OverrunPolicy(overrun_policy)
        self.counters = TaskCounters()
        self._last_outputs: dict[str, float] | None = None

    # -- lifecycle -------------------------------------------------------------------------
    def configure(self) -> None:
        """Allocate and set up solvers. Not real-time safe. Default: nothing to do."""

    @abstractmethod
    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        """Compute outputs from validated inputs. Real-time hot path."""

    def safe_outputs(self) -> dict[str, float]:
        """Outputs published under the SAFE policies. Default: zeros."""
        return {s: 0.0 for s in self.outputs}

    # -- called by the scheduler -----------------------------------------------------------
    def update(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        """Validate inputs, run ``step`` and apply the fault policy. Never raises."""
        fault = self._check_inputs(inputs)
        if fault is None:
            try:
                out = self.step(t_s, inputs)
                bad = [k for k, v in out.items() if not math.isfinite(v)]
                if bad:
                    fault = f"non-finite output {bad[0]}"
                    self.counters.exceptions += 1
                else:
                    self._last_outputs = out
                    return out
            except Exception as exc:  # contained: a failing task must not kill its rate group
                self.counters.exceptions += 1
                fault = f"{type(exc).__name__}: {exc}"
        self.counters.last_fault = f"t={t_s:.6f}s {fault}"
        out = self._fault_outputs()
        try:
            self.after_fault(t_s, out)
        except Exception as exc:  # contained like step()
            self.counters.exceptions += 1
            self.counters.last_fault = f"t={t_s:.6f}s after_fault {type(exc).__name__}: {exc}"
        return out

    def after_fault(self, t_s: float, applied: Mapping[str, float]) -> None:
        """Hook: the fault policy published ``applied`` instead of step()'s outputs.

        Stateful controllers override it to keep their memory consistent with what was
        actually sent to the plant. Default: nothing.
        """

    def _check_inputs(self, inputs: Mapping[str, float]) -> str | None:
        for name in self.inputs:
            v = inputs[name]
            if not math.isfinite(v):
                self.counters.nan_inputs += 1
                return f"non-finite input {name}={v}"
            rng = self.input_ranges.get(name)
            if rng is not None and not (rng.low <= v <= rng.high):
                self.counters.out_of_range_inputs += 1
                return f"input {name}={v} outside [{rng.low}, {rng.high}]"
        return None

    def _fault_outputs(self) -> dict[str, float]:
        if self.fault_policy is FaultPolicy.HOLD and self._last_outputs is not None:
            self.counters.held_output_releases += 1
            return dict(self._last_outputs)
        self.counters.safe_output_releases += 1
        return self.safe_outputs()


@dataclass
class TaskSpec:
    """Where a task runs: its rate group period in base ticks."""

    task: Task
    period_ticks: int
    extra: dict = field(default_factory=dict)
