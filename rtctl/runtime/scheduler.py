"""The fixed-rate scheduler: rate groups of drivers and tasks on integer base ticks.

A :class:`RateGroup` runs every ``period_ticks`` base ticks; :class:`Scheduler` validates a set
of groups and runs them under one of two clocks, writing a run directory. The parts, one module
each under ``rtctl.runtime``:

- ``config``: :class:`RateGroup`, :class:`SchedulerConfig`;
- ``signal_plan``: the data-flow graph (one producer per signal, LET across groups);
- ``selection``: :class:`SignalSelect`, one signal with several producers chosen by mode;
- ``layout``: what a run derives before it runs (release order, priorities, CPUs, buffer sizes);
- ``release``: one release of a group (inputs, drivers, tasks, selections, publication, log);
- ``overrun``: the overrun policies (SKIP, LATE, SAFE) of releases found already due;
- ``sim_clock``: ``clock="sim"``, one process, virtual time;
- ``supervisor`` and ``group_process``: ``clock="real"``, one process per rate group on
  absolute CLOCK_MONOTONIC deadlines;
- ``results``: :class:`RunResult`, :class:`GroupError` and the run directory written at the end.

Object lifetime: tasks and drivers are constructed by the caller (cheap declarations: names,
signals, parameters) and configured (``configure()``: allocation, solver set-up, bus
bring-up) inside the process that runs them, before the common t0. Under the real clock each
group process works on its own copy (inherited through ``fork``, or pickled under
``spawn``): the caller's objects are not updated; the run's results come back as data
(:class:`RunResult`, the run directory).
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from rtctl.runtime.config import RateGroup, SchedulerConfig
from rtctl.runtime.events import RecordingPlan
from rtctl.runtime.layout import RunLayout
from rtctl.runtime.mcap_writer import MCAP_FILE, McapSink
from rtctl.runtime.recorder import write_json
from rtctl.runtime.recording import RecordingSink, RunRecording
from rtctl.runtime.results import GroupError, RunResult
from rtctl.runtime.selection import SignalSelect
from rtctl.runtime.signal_plan import SignalPlan, SignalProducer, build_signal_plan
from rtctl.runtime.sim_clock import run_sim
from rtctl.runtime.supervisor import run_real

__all__ = [
    "RateGroup",
    "SchedulerConfig",
    "SignalSelect",
    "SignalPlan",
    "SignalProducer",
    "build_signal_plan",
    "Scheduler",
    "RunResult",
    "GroupError",
]


class Scheduler:
    """Runs rate groups under the simulated or the real clock and writes a run directory.

    ``Scheduler(config, groups)`` validates everything (periods, signal producers, names,
    priorities, CPU sets) and raises ``ValueError`` before anything runs.
    """

    def __init__(self, config: SchedulerConfig, groups: Sequence[RateGroup], selects: Sequence[SignalSelect] = ()):
        self.layout = RunLayout.build(config, groups, selects)
        # the parts of the layout callers read (tools place their own processes beside the groups)
        self.config = config
        self.groups = self.layout.groups
        self.plan = self.layout.plan
        self.periods = self.layout.periods
        self.priorities = self.layout.priorities
        self.affinity = self.layout.affinity
        self.supervisor_cpus = self.layout.supervisor_cpus

    # -- run -----------------------------------------------------------------------------
    def run(
        self,
        run_dir: str | Path,
        *,
        sinks: Sequence[RecordingSink] = (),
        metadata: Mapping[str, Any] | None = None,
        on_ready: Callable[[], int | None] | None = None,
    ) -> RunResult:
        """Run for ``config.duration_s`` and write ``run_dir``.

        Returns the :class:`RunResult` (status "completed", or "interrupted" after Ctrl-C or
        SIGTERM); raises :class:`GroupError` (after writing the run directory) if a group
        failed. ``run.mcap`` (unless ``config.record_mcap`` is False) and any extra ``sinks``
        (e.g. a live rerun stream) get the recording while the run goes; ``metadata``
        (JSON-able, e.g. the scenario) goes into the recording's ``rtctl.metadata`` record.
        ``on_ready`` (real clock): called once every group is configured; it may return the
        CLOCK_MONOTONIC time of tick 0 (e.g. one shared with other processes) instead of
        ``t0_ns`` / now + ``start_delay_ns``.
        """
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        started = time.time()
        meta = self.layout.meta("running", None, {}, started)
        write_json(run_dir / "run.json", meta)
        recording = self._recording(run_dir, meta, sinks, metadata, started)
        old_term = None
        if threading.current_thread() is threading.main_thread():
            old_term = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        try:
            if self.config.clock == "sim":
                return run_sim(self.layout, run_dir, started, recording)
            return run_real(self.layout, run_dir, started, recording, on_ready)
        finally:
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)

    def _recording(self, run_dir: Path, meta: dict, sinks, metadata, started: float) -> RunRecording:
        cfg = self.config
        task_meta: dict[str, Any] = {}
        for g in self.groups:
            for t in g.tasks:
                try:
                    m = dict(t.recording_metadata())
                except Exception as exc:  # a metadata hook must not stop a run
                    m = {"error": f"recording_metadata() raised {type(exc).__name__}: {exc}"}
                if m:
                    task_meta[t.name] = m
        plan = RecordingPlan(
            clock=cfg.clock,
            tick_ns=cfg.tick_ns,
            groups=self.layout.group_infos,
            signals=self.layout.signal_infos,
            run_meta=meta,
            metadata={**dict(metadata or {}), "tasks": task_meta},
            epoch_unix_ns=int(started * 1e9),
        )
        all_sinks: list[RecordingSink] = [McapSink(run_dir / MCAP_FILE)] if cfg.record_mcap else []
        all_sinks += list(sinks)
        return RunRecording(plan, {}, all_sinks, cfg.record_interval_s)


def _sigterm_as_interrupt(signum, frame) -> None:
    """SIGTERM stops a run like Ctrl-C: what was recorded is written, status "interrupted"."""
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

