"""The task interface: what the scheduler runs.

A task is a pure function of ``(t, inputs)`` with internal state (ros2_control's
``update()``). It never sleeps, never reads a clock and never touches I/O: the runtime hands
it the release time and a snapshot of its input signals and takes its outputs.

Lifecycle (ros2_control style): ``configure()`` allocates and sets solvers up (not real-time
safe, called once before the first release); ``update()`` is the real-time hot path;
``safe_outputs()`` gives the outputs of the "safe output" policy.

Observability hooks (read by the recorder, free on the hot path):

- ``mode_outputs``: outputs that name a mode or phase with an integer value
  (``clutch.phase[1]``, ``fill.certified[1]``); the recording has a mode-switch event
  whenever one changes.
- ``context_outputs``: diagnostic outputs (``fill.region[1]``, ``slip.iterations[1]``,
  ``fill.input_age[ms]``); for every overrun or deadline miss of the task the recording stores
  their values at that release as the overrun context.
- ``release_fault``: the fault of the current release as one small integer
  (:func:`fault_code`: a :class:`FaultCode` plus the :class:`FaultAction` the fault policy
  took), set by ``update()`` (or by ``step()`` through :meth:`Task.flag_fault`) and copied
  by the scheduler into the release log.
- ``recording_metadata()``: JSON-able facts recorded once per run (e.g. the certificate of
  each explicit table the task uses, see ``rtctl.runtime.mcap_writer.table_metadata``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Any, Mapping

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


class FaultCode(IntEnum):
    """What went wrong in one release of a task (the low 4 bits of ``release_fault``)."""

    NONE = 0
    NAN_INPUT = 1  # a non-finite input sample
    OUT_OF_RANGE = 2  # an input outside its plausibility range
    EXCEPTION = 3  # step() raised
    NONFINITE_OUTPUT = 4  # step() returned a non-finite output
    MISSING_OUTPUT = 5  # step() did not return a declared output (set by the scheduler)
    SOLVER_FAILURE = 6  # the task's solver failed and the task handled it (Task.flag_fault)
    TASK_FAULT = 7  # any other fault a task reports itself (Task.flag_fault)


class FaultAction(IntEnum):
    """What was published because of the fault (bits 4-5 of ``release_fault``)."""

    NONE = 0  # the task's own outputs (the task handled the fault itself, or no fault)
    HELD = 1  # FaultPolicy.HOLD: the previous outputs
    SAFE = 2  # FaultPolicy.SAFE (or HOLD before any good release): safe_outputs()


def fault_code(code: FaultCode, action: FaultAction = FaultAction.NONE) -> int:
    """The ``release_fault`` integer of a fault (fits an int8: 0..39)."""
    return int(code) | (int(action) << 4)


def decode_fault(value: int) -> tuple[FaultCode, FaultAction]:
    """Inverse of :func:`fault_code`."""
    v = int(value)
    return FaultCode(v & 0xF), FaultAction((v >> 4) & 0x3)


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
    ``mode_outputs`` and ``context_outputs`` name outputs the recorder treats specially (see
    the module docstring); both must be among ``outputs``.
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
        mode_outputs: tuple[str, ...] = (),
        context_outputs: tuple[str, ...] = (),
    ):
        for s in (*inputs, *outputs):
            parse_signal(s)
        for kind, sigs in (("mode_outputs", mode_outputs), ("context_outputs", context_outputs)):
            if isinstance(sigs, str):
                raise ValueError(f"task '{name}': {kind} must be a tuple of signal names, got the string {sigs!r}")
            for s in sigs:
                if s not in outputs:
                    raise ValueError(f"task '{name}': {kind} names '{s}', which is not one of its outputs {tuple(outputs)}")
        self.name = name
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        self.input_ranges = dict(input_ranges or {})
        self.fault_policy = FaultPolicy(fault_policy)
        self.overrun_policy = OverrunPolicy(overrun_policy)
        self.mode_outputs = tuple(mode_outputs)
        self.context_outputs = tuple(context_outputs)
        self.counters = TaskCounters()
        self.release_fault = 0  # fault_code() of the current release (0: none)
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

    def recording_metadata(self) -> Mapping[str, Any]:
        """JSON-able facts the run's recording keeps once (called on the unconfigured task,
        in the supervisor, before the run). Default: none."""
        return {}

    def flag_fault(self, code: FaultCode = FaultCode.TASK_FAULT) -> None:
        """Mark the current release as faulty from inside ``step()`` (e.g. a solver failure the
        task handled itself). Real-time safe: one integer store."""
        self.release_fault = int(code)

    # -- called by the scheduler -----------------------------------------------------------
    def update(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        """Validate inputs, run ``step`` and apply the fault policy. Never raises.

        Sets ``release_fault`` for this release (0 when nothing went wrong)."""
        self.release_fault = 0
        bad_input = self._check_inputs(inputs)
        if bad_input is not None:
            code, fault = bad_input
        else:
            try:
                out = self.step(t_s, inputs)
                bad = [k for k, v in out.items() if not math.isfinite(v)]
                if bad:
                    fault = f"non-finite output {bad[0]}"
                    code = FaultCode.NONFINITE_OUTPUT
                    self.counters.exceptions += 1
                else:
                    self._last_outputs = out
                    return out
            except Exception as exc:  # contained: a failing task must not kill its rate group
                self.counters.exceptions += 1
                fault = f"{type(exc).__name__}: {exc}"
                code = FaultCode.EXCEPTION
        self.counters.last_fault = f"t={t_s:.6f}s {fault}"
        held = self.fault_policy is FaultPolicy.HOLD and self._last_outputs is not None
        self.release_fault = fault_code(code, FaultAction.HELD if held else FaultAction.SAFE)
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

    def _check_inputs(self, inputs: Mapping[str, float]) -> tuple[FaultCode, str] | None:
        for name in self.inputs:
            v = inputs[name]
            if not math.isfinite(v):
                self.counters.nan_inputs += 1
                return FaultCode.NAN_INPUT, f"non-finite input {name}={v}"
            rng = self.input_ranges.get(name)
            if rng is not None and not (rng.low <= v <= rng.high):
                self.counters.out_of_range_inputs += 1
                return FaultCode.OUT_OF_RANGE, f"input {name}={v} outside [{rng.low}, {rng.high}]"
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
