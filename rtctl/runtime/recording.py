"""Feeding a run's release logs to its recording sinks, from the supervisor.

:class:`RunRecording` is what the scheduler's supervisor calls while a run goes: ``poll()``
every time it wakes up (real clock: between waits on its group processes; simulated clock:
every ``interval_s`` of simulated time), ``finish()`` once at the end. Each drain copies the
new rows out of the group logs (:class:`~rtctl.runtime.events.LogDrain`), derives their
events and hands both to every sink (the MCAP file, optionally a rerun stream).

- The rate groups never wait for the recording: they only write their own logs.
- SIGINT and SIGTERM are held back while a drain runs (:func:`~rtctl.runtime.interrupts.signals_deferred`), so a Ctrl-C or
  a SIGTERM lands between drains: no batch is half consumed and the file never holds a
  half-written chunk that a later write would follow.
- A sink that fails (disk full, viewer gone) is closed and dropped with a warning; the run,
  the run directory and the other sinks go on. Its error is in ``errors`` (and in run.json).
"""

from __future__ import annotations

import time
import warnings
from typing import Any, Mapping, Protocol, Sequence

from rtctl.runtime.events import EventDeriver, LogDrain, RecordingPlan, ReleaseBatch
from rtctl.runtime.interrupts import signals_deferred
from rtctl.runtime.recorder import GroupLog

__all__ = ["RecordingSink", "RunRecording", "RecordingWarning"]


class RecordingWarning(UserWarning):
    """A recording sink failed; the run goes on without it."""


class RecordingSink(Protocol):
    """Something that consumes a run's drained rows (MCAP file, rerun stream)."""

    def start(self, plan: RecordingPlan) -> None: ...

    def consume(self, batches: list[ReleaseBatch], events: list[dict]) -> None: ...

    def finish(self, final: Mapping[str, Any]) -> None: ...

    def abort(self) -> None: ...


class RunRecording:
    """Drains ``logs`` into ``sinks`` every ``interval_s`` (see the module docstring)."""

    def __init__(self, plan: RecordingPlan, logs: Mapping[str, GroupLog], sinks: Sequence[RecordingSink], interval_s: float):
        self.plan = plan
        self.sinks = list(sinks)
        self.interval_s = float(interval_s)
        self.drain_ = LogDrain(logs)  # logs are attached once the scheduler made them
        self.deriver = EventDeriver(plan.groups)
        self.errors: list[str] = []
        self.drains = 0
        self.drain_time_s = 0.0  # supervisor CPU spent draining (wall time of the drains)
        self.events = {"mode": 0, "fault": 0, "overrun": 0, "policy": 0}
        self._next = 0.0
        self._started = False

    def attach(self, logs: Mapping[str, GroupLog]) -> None:
        """The group logs to drain (made by the scheduler after start())."""
        self.drain_ = LogDrain(logs)

    def _fail(self, sink: RecordingSink, phase: str, exc: BaseException) -> None:
        msg = f"recording sink {type(sink).__name__} failed during {phase}: {type(exc).__name__}: {exc}; the run goes on without it"
        self.errors.append(msg)
        warnings.warn(msg, RecordingWarning, stacklevel=3)
        try:
            sink.abort()
        except Exception:
            pass
        self.sinks.remove(sink)

    def start(self) -> None:
        with signals_deferred():
            for sink in list(self.sinks):
                try:
                    sink.start(self.plan)
                except Exception as exc:
                    self._fail(sink, "start", exc)
        self._started = True
        self._next = time.monotonic() + self.interval_s

    def poll(self) -> None:
        """Drain if ``interval_s`` has passed since the last drain (real clock)."""
        if time.monotonic() >= self._next:
            self.drain()

    def drain(self) -> None:
        if not self._started or not self.sinks:  # no recording: the logs are only read at the end
            return
        t0 = time.perf_counter()
        with signals_deferred():
            batches = self.drain_.take()
            events: list[dict] = []
            for b in batches:
                events.extend(self.deriver.derive(b))
            for e in events:
                self.events[e["kind"]] += 1
            for sink in list(self.sinks):
                try:
                    sink.consume(batches, events)
                except Exception as exc:
                    self._fail(sink, "write", exc)
        self.drains += 1
        self.drain_time_s += time.perf_counter() - t0
        self._next = time.monotonic() + self.interval_s

    def finish(self, final: Mapping[str, Any]) -> None:
        """Last drain (after every group stopped), then close every sink."""
        self.drain()
        with signals_deferred():
            for sink in list(self.sinks):
                try:
                    sink.finish(final)
                except Exception as exc:
                    self._fail(sink, "finish", exc)

    def summary(self) -> dict:
        return {
            "sinks": [type(s).__name__ for s in self.sinks],
            "drains": self.drains,
            "drain_time_s": self.drain_time_s,
            "events": dict(self.events),
            "errors": list(self.errors),
        }
