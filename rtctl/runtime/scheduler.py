"""The fixed-rate scheduler: rate groups of drivers and tasks on integer base ticks.

A :class:`RateGroup` runs every ``period_ticks`` base ticks. One release of a group at tick
``tick`` (ideal time ``t = tick * tick_ns / 1e9`` s, the value handed to tasks and drivers):

1. read the signals it consumes from other groups (LET, see below),
2. ``driver.read(t)`` for each driver in list order,
3. ``task.update(t, inputs)`` for each task in list order,
4. ``driver.write(t, commands)`` for each driver in list order,
5. publish every signal the group produces, valid from ``tick + period_ticks``.

Data flow (identical under both clocks, hence deterministic):

- every signal has exactly one producer: a driver sensor or a task output, or — declared by a
  :class:`SignalSelect` — several task producers of which a mode signal picks one at every
  release of the selecting group (see "Selected signals" below);
- inside a group a consumer sees the value produced earlier in the same release; a value
  produced by a later-listed task is the one of the previous release;
- across groups, logical execution time: release k of a group with period P (ideal tick k*P)
  publishes its outputs valid from tick (k+1)*P, its deadline; a consumer release at tick
  tau reads the newest publication valid at tau. A producer that misses its deadline leaves
  the consumer with the older value (counted as a stale read and as the producer's miss);
- every signal starts at 0.0 or at ``SchedulerConfig.initial_values[signal]``.

Selected signals (one signal, several producers chosen by mode): each producer task keeps
the signal among its outputs, which the plan publishes as the producer's own column
``<name>.by_<task>[<unit>]``. The selecting group (default: the fastest group that consumes
the signal) reads those columns and the mode signal like any input (LET across groups, same
release within the group) and, after its tasks and before its drivers write, sets the signal
to the column of the producer the mode names, or to the declared default for any other mode
value. It also publishes ``<name>.source[1]`` (index of the producer in the declaration, -1
for the default) and records every change of source (tick, from, to, mode value). Tasks of the
selecting group see the signal of the previous release, drivers the current one. All values
come through the LET data flow, so selections and switches are identical under both clocks.

Clocks:

- ``clock="sim"``: one process, virtual time, groups of the same tick run fastest first,
  as fast as the CPU allows. Execution times are still measured; jitter is 0 by construction.
- ``clock="real"``: one process per rate group, so a long computation in a slow group cannot
  delay a fast one (the GIL rules threads out). Each process waits on absolute
  CLOCK_MONOTONIC deadlines (``t0 + tick * tick_ns``, ``t0`` common to all groups) with
  ``clock_nanosleep`` plus a short busy spin, at a rate-monotonic SCHED_FIFO priority, with
  mlockall, a 1 µs timer slack and an optional CPU set (default: the fastest group alone on
  the last CPU). A feature the OS refuses is reported once and the run goes on.

Overruns (real clock): a release still running when the next release of its group is due.
The loop detects it at the top of the next release (now > its ideal release time) and
applies each task's :class:`~rtctl.tasks.OverrunPolicy` to the releases that are already due:
SKIP skips them (if every task of the group is SKIP the group resumes at the next future
release), LATE runs them immediately, late, until the group has caught up, SAFE publishes
``safe_outputs()`` for them instead of running. Counts are in the timing statistics.

Object lifetime: tasks and drivers are constructed by the caller (cheap declarations: names,
signals, parameters) and configured (``configure()``: allocation, solver set-up, bus
bring-up) inside the process that runs them, before the common t0. Under the real clock each
group process works on its own copy (inherited through ``fork``, or pickled under
``spawn``): the caller's objects are not updated; the run's results come back as data
(:class:`RunResult`, the run directory).
"""

from __future__ import annotations

import gc
import math
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import re
import signal
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, Sequence

from drivers.base import Driver
from rtctl.errors import RuntimeFault
from rtctl.runtime.clock import AbsoluteSleeper, monotonic_ns, release_time_s, ticks_for_duration
from rtctl.runtime.events import RecordingPlan, build_group_infos
from rtctl.runtime.mcap_writer import MCAP_FILE, McapSink
from rtctl.runtime.recorder import GroupLog, write_json, write_run_dir
from rtctl.runtime.recording import RecordingSink, RunRecording
from rtctl.runtime.rt_os import (
    CpuDmaLatency,
    FeatureResult,
    RtReport,
    apply_affinity,
    apply_mlockall,
    apply_sched_fifo,
    apply_timerslack,
    available_cpus,
    default_affinity,
    rate_monotonic_priorities,
    set_process_name,
    system_info,
    warn_failed_features,
)
from rtctl.runtime.shared_signals import ArraySpec, SharedArrays, SignalRing
from rtctl.runtime.timing import ReleaseStatus, TimingStats, compute_stats, stats_to_dict
from rtctl.tasks import FaultAction, FaultCode, OverrunPolicy, Task, fault_code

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

_GROUP_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_\-]*$")

ClockKind = Literal["sim", "real"]


# ---------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


@dataclass
class RateGroup:
    """Drivers and tasks released together every ``period_ticks`` base ticks.

    ``deadline_ns`` (default: the period) only changes what counts as a deadline miss in the
    statistics; the data-flow deadline (LET) is always the period.
    """

    name: str
    period_ticks: int
    tasks: Sequence[Task] = ()
    drivers: Sequence[Driver] = ()
    deadline_ns: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _GROUP_NAME_RE.match(self.name):
            raise ValueError(f"rate group name {self.name!r} must match [A-Za-z0-9_][A-Za-z0-9_-]* (it names files)")
        if not _is_int(self.period_ticks) or self.period_ticks < 1:
            raise ValueError(
                f"rate group '{self.name}': period_ticks must be an integer >= 1 (a whole number of base "
                f"ticks), got {self.period_ticks!r}; convert a period with rtctl.runtime.clock.ticks_for_period"
            )
        self.tasks = tuple(self.tasks)
        self.drivers = tuple(self.drivers)
        for t in self.tasks:
            if not isinstance(t, Task):
                raise ValueError(f"rate group '{self.name}': {t!r} is not a rtctl.tasks.Task")
        for d in self.drivers:
            if not isinstance(d, Driver):
                raise ValueError(f"rate group '{self.name}': {d!r} is not a drivers.base.Driver")
        if self.deadline_ns is not None and (not _is_int(self.deadline_ns) or self.deadline_ns <= 0):
            raise ValueError(f"rate group '{self.name}': deadline_ns must be a positive integer, got {self.deadline_ns!r}")


@dataclass
class SchedulerConfig:
    """How to run the rate groups.

    Real-clock options are ignored by the simulated clock. ``priorities`` overrides the
    rate-monotonic defaults (fastest group ``base_priority``, then one less per slower period)
    for the groups it names; ``cpu_affinity`` is ``"auto"`` (fastest group alone on the last
    CPU when there are >= 2, everything else and the supervisor on the rest), ``None`` (no
    pinning) or a CPU list per group. ``spin_ns``: the group process sleeps until this long
    before a release and busy-spins the rest. ``record_mcap``: write ``run.mcap``, drained
    from the logs by the supervisor every ``record_interval_s`` (wall clock under the real
    clock, simulated time under the simulated clock).
    """

    duration_s: float
    tick_ns: int = 1_000_000
    clock: ClockKind = "sim"
    spin_ns: int = 100_000
    priorities: Mapping[str, int] | None = None
    base_priority: int = 80
    sched_fifo: bool = True
    cpu_affinity: Mapping[str, Sequence[int]] | Literal["auto"] | None = "auto"
    mlock: bool = True
    timerslack_ns: int | None = 1_000
    cpu_dma_latency_us: int | None = 0
    initial_values: Mapping[str, float] = field(default_factory=dict)
    ring_slots: int = 8  # minimum ring depth per producer group (see Scheduler._ring_slots)
    start_delay_ns: int = 100_000_000
    t0_ns: int | None = None  # absolute CLOCK_MONOTONIC time of tick 0 (real clock; processes sharing an epoch)
    startup_timeout_s: float = 60.0
    stop_timeout_s: float = 5.0
    start_method: Literal["fork", "spawn"] | None = None
    gc_freeze: bool = True
    record_mcap: bool = True  # write run.mcap (see rtctl.runtime.mcap_writer)
    record_interval_s: float = 0.5  # drain the logs into the recording this often

    def __post_init__(self) -> None:
        if not _is_int(self.tick_ns) or self.tick_ns <= 0:
            raise ValueError(f"tick_ns must be a positive integer number of nanoseconds, got {self.tick_ns!r}")
        ticks_for_duration(self.duration_s, self.tick_ns)  # validates duration_s
        if self.clock not in ("sim", "real"):
            raise ValueError(f"clock must be 'sim' or 'real', got {self.clock!r}")
        if not _is_int(self.spin_ns) or self.spin_ns < 0:
            raise ValueError(f"spin_ns must be a non-negative integer, got {self.spin_ns!r}")
        if not _is_int(self.base_priority) or not 1 <= self.base_priority <= 99:
            raise ValueError(f"base_priority must be an integer in 1..99, got {self.base_priority!r}")
        for g, p in (self.priorities or {}).items():
            if not _is_int(p) or not 1 <= p <= 99:
                raise ValueError(f"priority of group '{g}' must be an integer in 1..99, got {p!r}")
        if not (self.cpu_affinity is None or self.cpu_affinity == "auto" or isinstance(self.cpu_affinity, Mapping)):
            raise ValueError(f"cpu_affinity must be 'auto', None or a mapping group -> CPUs, got {self.cpu_affinity!r}")
        if self.timerslack_ns is not None and (not _is_int(self.timerslack_ns) or self.timerslack_ns < 1):
            raise ValueError(f"timerslack_ns must be a positive integer or None, got {self.timerslack_ns!r}")
        if self.cpu_dma_latency_us is not None and (not _is_int(self.cpu_dma_latency_us) or self.cpu_dma_latency_us < 0):
            raise ValueError(f"cpu_dma_latency_us must be a non-negative integer or None, got {self.cpu_dma_latency_us!r}")
        if not _is_int(self.ring_slots) or self.ring_slots < 3:
            raise ValueError(f"ring_slots must be an integer >= 3, got {self.ring_slots!r}")
        if not _is_int(self.start_delay_ns) or self.start_delay_ns < 0:
            raise ValueError(f"start_delay_ns must be a non-negative integer, got {self.start_delay_ns!r}")
        if self.t0_ns is not None and (not _is_int(self.t0_ns) or self.t0_ns <= 0):
            raise ValueError(f"t0_ns must be a positive integer (CLOCK_MONOTONIC ns), got {self.t0_ns!r}")
        for k in ("startup_timeout_s", "stop_timeout_s", "record_interval_s"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not v > 0:
                raise ValueError(f"{k} must be a positive number of seconds, got {v!r}")
        if self.start_method not in (None, "fork", "spawn"):
            raise ValueError(f"start_method must be None, 'fork' or 'spawn', got {self.start_method!r}")
        for s, v in self.initial_values.items():
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                raise ValueError(f"initial value of '{s}' must be a number, got {v!r}")
        self.initial_values = {str(k): float(v) for k, v in self.initial_values.items()}

    @property
    def end_tick(self) -> int:
        """Releases happen at ticks ``0 <= tick < end_tick``."""
        return ticks_for_duration(self.duration_s, self.tick_ns)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["priorities"] = dict(self.priorities) if self.priorities else None
        if isinstance(self.cpu_affinity, Mapping):
            d["cpu_affinity"] = {k: list(v) for k, v in self.cpu_affinity.items()}
        return d


# ---------------------------------------------------------------------------------------
# signal plan (validation of the data-flow graph)
# ---------------------------------------------------------------------------------------


_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class SignalSelect:
    """One signal with several producer tasks, chosen at run time by a mode signal.

    ``producers`` maps a mode value (integer) to the task that drives ``signal`` in that
    mode; any other mode value (or a non-finite one) gives ``default``. ``group``: the rate
    group that selects (default: the fastest group consuming the signal). See the module
    docstring ("Selected signals") for the data flow.
    """

    signal: str
    mode: str
    producers: Mapping[int, str]
    default: float
    group: str | None = None

    def __post_init__(self) -> None:
        from rtctl.signals import parse_signal

        sig = parse_signal(self.signal)
        parse_signal(self.mode)
        if self.mode == self.signal:
            raise ValueError(f"selected signal '{self.signal}' cannot be its own mode signal")
        prods = dict(self.producers)
        if len(prods) < 1:
            raise ValueError(f"selected signal '{self.signal}': give at least one mode -> producer task")
        for m, task in prods.items():
            if not _is_int(m):
                raise ValueError(f"selected signal '{self.signal}': mode values must be integers, got {m!r}")
            if not isinstance(task, str) or not _IDENT_RE.match(task):
                raise ValueError(
                    f"selected signal '{self.signal}': producer task name {task!r} must be an identifier "
                    "(it names the producer's column)"
                )
        if not isinstance(self.default, (int, float)) or isinstance(self.default, bool) or not math.isfinite(self.default):
            raise ValueError(f"selected signal '{self.signal}': default must be a finite number, got {self.default!r}")
        object.__setattr__(self, "producers", prods)
        object.__setattr__(self, "default", float(self.default))
        object.__setattr__(self, "_sig", sig)

    @property
    def tasks(self) -> tuple[str, ...]:
        """Producer tasks in declaration order (a task may serve several modes)."""
        return tuple(dict.fromkeys(self.producers.values()))

    def column(self, task: str) -> str:
        """The producer's own column, e.g. ``clutch.i_cmd.by_fill[A]``."""
        return f"{self._sig.name}.by_{task}[{self._sig.unit}]"

    @property
    def source_signal(self) -> str:
        """Index of the selected producer in :attr:`tasks` (-1: default), e.g. ``clutch.i_cmd.source[1]``."""
        return f"{self._sig.name}.source[1]"


@dataclass(frozen=True)
class SignalProducer:
    """Who produces a signal: a driver sensor, a task output or a selection, and in which group."""

    kind: Literal["driver", "task", "select"]
    name: str
    group: str


@dataclass(frozen=True)
class SignalPlan:
    """The validated data-flow graph of a set of rate groups.

    ``produced[group]`` lists the signals a group publishes in a fixed order (driver sensors
    in driver order, then task outputs in task order, then selected signals and their
    source indices): the column order of its ring and log.
    ``consumers[signal]`` lists ``(kind, name, group)`` of every consumer (a selecting group
    consumes the mode signal and the producers' columns as kind "select").
    ``columns[(task, output)]`` is the column a task output is published under (the output
    name itself, or the producer column of a selected signal). ``selects[group]`` are the
    selections that group performs.
    """

    producers: dict[str, SignalProducer]
    produced: dict[str, tuple[str, ...]]
    consumers: dict[str, tuple[tuple[str, str, str], ...]]
    columns: dict[tuple[str, str], str] = field(default_factory=dict)
    selects: dict[str, tuple[SignalSelect, ...]] = field(default_factory=dict)

    def column(self, task: str, output: str) -> str:
        return self.columns.get((task, output), output)

    def as_dict(self) -> dict:
        out = {
            s: {"producer": asdict(p), "consumers": [list(c) for c in self.consumers.get(s, ())]}
            for s, p in self.producers.items()
        }
        for g, sels in self.selects.items():
            for sel in sels:
                out[sel.signal]["select"] = {
                    "mode": sel.mode, "group": g, "default": sel.default,
                    "producers": {str(m): t for m, t in sel.producers.items()},
                    "columns": {t: sel.column(t) for t in sel.tasks}, "source": sel.source_signal,
                }
        return out


def build_signal_plan(
    groups: Sequence[RateGroup], initial_values: Mapping[str, float] = {}, selects: Sequence[SignalSelect] = ()
) -> SignalPlan:
    """Check one producer per signal (or a declared selection) and a producer for every
    consumed signal.

    Raises ``ValueError`` naming the signal (and both producers, or the consumer).
    Also rejects duplicate group/task/driver names, initial values of unknown signals and
    inconsistent selections (unknown task or group, a producer task without the output).
    """
    for kind, names in (
        ("rate group", [g.name for g in groups]),
        ("task", [t.name for g in groups for t in g.tasks]),
        ("driver", [d.name for g in groups for d in g.drivers]),
    ):
        seen: set[str] = set()
        for n in names:
            if n in seen:
                raise ValueError(f"duplicate {kind} name '{n}': names must be unique")
            seen.add(n)

    producers: dict[str, SignalProducer] = {}
    produced: dict[str, list[str]] = {g.name: [] for g in groups}
    columns: dict[tuple[str, str], str] = {}
    selects = tuple(selects)
    by_signal: dict[str, SignalSelect] = {}
    for sel in selects:
        if not isinstance(sel, SignalSelect):
            raise ValueError(f"{sel!r} is not a SignalSelect")
        if sel.signal in by_signal:
            raise ValueError(f"signal '{sel.signal}' is selected twice")
        by_signal[sel.signal] = sel
    task_group = {t.name: g.name for g in groups for t in g.tasks}
    task_obj = {t.name: t for g in groups for t in g.tasks}
    periods = {g.name: g.period_ticks for g in groups}
    for sel in selects:
        for task in sel.tasks:
            if task not in task_obj:
                raise ValueError(f"selected signal '{sel.signal}': producer task '{task}' is not in any rate group")
            if sel.signal not in task_obj[task].outputs:
                raise ValueError(f"selected signal '{sel.signal}': task '{task}' does not output it")
        if sel.group is not None and sel.group not in periods:
            raise ValueError(f"selected signal '{sel.signal}': unknown rate group '{sel.group}' (groups: {list(periods)})")

    def _add(sig: str, prod: SignalProducer) -> None:
        old = producers.get(sig)
        if old is not None:
            hint = " (or declare a SignalSelect for it)" if sig not in by_signal else ""
            raise ValueError(
                f"signal '{sig}' has two producers: {old.kind} '{old.name}' (group '{old.group}') and "
                f"{prod.kind} '{prod.name}' (group '{prod.group}'); every signal needs exactly one{hint}"
            )
        producers[sig] = prod
        produced[prod.group].append(sig)

    for g in groups:
        for d in g.drivers:
            for s in d.sensors:
                if s in by_signal:
                    raise ValueError(f"selected signal '{s}' is a sensor of driver '{d.name}': only task outputs can be selected")
                _add(s, SignalProducer("driver", d.name, g.name))
        for t in g.tasks:
            for s in t.outputs:
                sel = by_signal.get(s)
                if sel is not None:
                    if t.name not in sel.tasks:
                        raise ValueError(
                            f"signal '{s}' is produced by task '{t.name}' (group '{g.name}'), which its selection "
                            f"does not name (producers: {', '.join(sel.tasks)})"
                        )
                    col = sel.column(t.name)
                    columns[(t.name, s)] = col
                    _add(col, SignalProducer("task", t.name, g.name))
                else:
                    _add(s, SignalProducer("task", t.name, g.name))

    consumers: dict[str, list[tuple[str, str, str]]] = {}
    for g in groups:
        for t in g.tasks:
            for s in t.inputs:
                consumers.setdefault(s, []).append(("task", t.name, g.name))
        for d in g.drivers:
            for s in d.actuators:
                consumers.setdefault(s, []).append(("driver", d.name, g.name))
    sel_groups: dict[str, list[SignalSelect]] = {}
    for sel in selects:
        g = sel.group
        if g is None:
            users = {c[2] for c in consumers.get(sel.signal, ())} or {task_group[t] for t in sel.tasks}
            g = min(users, key=lambda name: (periods[name], [x.name for x in groups].index(name)))
        sel_groups.setdefault(g, []).append(sel)
        _add(sel.signal, SignalProducer("select", sel.signal, g))
        _add(sel.source_signal, SignalProducer("select", sel.signal, g))
        for s in (sel.mode, *(sel.column(t) for t in sel.tasks)):
            consumers.setdefault(s, []).append(("select", sel.signal, g))
    for s, cons in consumers.items():
        if s not in producers:
            kind, name, group = cons[0]
            raise ValueError(
                f"signal '{s}' consumed by {kind} '{name}' (group '{group}') has no producer "
                f"(no driver sensor or task output of that name; units are part of the name)"
            )
    for s in initial_values:
        if s not in producers:
            raise ValueError(f"initial value given for signal '{s}', which no driver or task produces")
    return SignalPlan(
        producers=producers,
        produced={k: tuple(v) for k, v in produced.items()},
        consumers={k: tuple(v) for k, v in consumers.items()},
        columns=columns,
        selects={k: tuple(v) for k, v in sel_groups.items()},
    )


# ---------------------------------------------------------------------------------------
# results and errors
# ---------------------------------------------------------------------------------------


@dataclass
class RunResult:
    """What a run returns (everything is also in ``run_dir``, see :func:`load_run`).

    ``status``: "completed", "interrupted" (Ctrl-C; what was recorded is kept) or "failed"
    (then :class:`GroupError` is raised and carries this result).
    ``counters``: ``Task.counters`` per task name; ``errors``: per failed group.
    """

    run_dir: Path
    status: str
    stats: TimingStats
    counters: dict[str, dict]
    driver_health: dict[str, dict]
    rt_os: dict
    errors: dict[str, dict] = field(default_factory=dict)
    switches: list[dict] = field(default_factory=list)  # source changes of selected signals, by tick


class GroupError(RuntimeFault):
    """A rate group failed (driver exception, configure() error, crashed or hung process).

    Raised after the run directory has been written; ``result`` holds what was recorded.
    """

    def __init__(self, message: str, *, group: str, phase: str, detail: str, result: RunResult | None = None):
        super().__init__(message)
        self.group = group
        self.phase = phase
        self.detail = detail
        self.result = result


# ---------------------------------------------------------------------------------------
# one group's release (shared by both clocks)
# ---------------------------------------------------------------------------------------

_RAN = int(ReleaseStatus.RAN)
_LATE = int(ReleaseStatus.LATE)
_SAFE = int(ReleaseStatus.SAFE)
_SKIPPED = int(ReleaseStatus.SKIPPED)
_MISSING_OUTPUT = fault_code(FaultCode.MISSING_OUTPUT, FaultAction.HELD)
_POLICY_STATUS = {OverrunPolicy.SKIP: _SKIPPED, OverrunPolicy.LATE: _LATE, OverrunPolicy.SAFE: _SAFE}


class _GroupRunner:
    """Executes the releases of one group against its rings and log. Real-time safe after __init__."""

    def __init__(
        self,
        group: RateGroup,
        plan: SignalPlan,
        rings: Mapping[str, SignalRing],
        log: GroupLog,
        tick_ns: int,
        periods: Mapping[str, int],
        initial_values: Mapping[str, float],
    ):
        self.group = group
        self.name = group.name
        self.P = group.period_ticks
        self.tick_ns = tick_ns
        self.log = log
        self.own_ring = rings[group.name]
        produced = plan.produced[group.name]
        self.n_prod = len(produced)
        index: dict[str, int] = {s: i for i, s in enumerate(produced)}
        external: dict[str, list[str]] = {}
        selects = plan.selects.get(group.name, ())
        sel_inputs = [s for sel in selects for s in (sel.mode, *(sel.column(t) for t in sel.tasks))]
        for s in [*(s for t in group.tasks for s in t.inputs), *(s for d in group.drivers for s in d.actuators), *sel_inputs]:
            if s not in index:
                index[s] = len(index)
                external.setdefault(plan.producers[s].group, []).append(s)
        self.cur: list[float] = [float(initial_values.get(s, 0.0)) for s in index]
        self.sources = []
        for src, sigs in external.items():
            src_index = {s: i for i, s in enumerate(plan.produced[src])}
            pairs = tuple((src_index[s], index[s]) for s in sigs)
            self.sources.append((rings[src], periods[src], pairs))
        self.drivers = [
            (d, tuple((s, index[s]) for s in d.sensors), tuple((s, index[s]) for s in d.actuators))
            for d in group.drivers
        ]
        self.tasks = [
            (t, tuple((s, index[s]) for s in t.inputs), tuple((s, index[plan.column(t.name, s)]) for s in t.outputs))
            for t in group.tasks
        ]
        # selections: (mode index, {mode value: position}, candidate indices, default, out, source index)
        self.selects = [
            (
                index[sel.mode],
                {m: sel.tasks.index(t) for m, t in sel.producers.items()},
                tuple(index[sel.column(t)] for t in sel.tasks),
                sel.default,
                index[sel.signal],
                index[sel.source_signal],
            )
            for sel in selects
        ]
        self._select_names = [(sel.signal, sel.tasks) for sel in selects]
        self._source = [-2] * len(selects)  # -2: nothing selected yet
        self.switches: list[tuple[str, int, str, str, float]] = []
        m = len(self.tasks)
        self.normal_modes = [_RAN] * m
        self.late_modes = [_POLICY_STATUS[t.overrun_policy] for t in group.tasks]
        self.all_skip = all(t.overrun_policy is OverrunPolicy.SKIP for t in group.tasks)
        self._late_counts = [
            (j, {_LATE: "late", _SAFE: "safe", _SKIPPED: "skipped"}[mode]) for j, mode in enumerate(self.late_modes)
        ]
        self._ts = [0] * m
        self._te = [0] * m
        self._fault = [0] * m
        self.current_tick = -1

    # lifecycle (not real-time safe)
    def configure(self) -> None:
        for d in self.group.drivers:
            d.configure()
        for t in self.group.tasks:
            t.configure()

    def shutdown(self) -> list[str]:
        problems = []
        for d in self.group.drivers:
            try:
                d.shutdown()
            except Exception as exc:  # keep shutting the others down
                problems.append(f"driver '{d.name}' shutdown: {type(exc).__name__}: {exc}")
        return problems

    def final_report(self) -> dict:
        health = {}
        for d in self.group.drivers:
            try:
                health[d.name] = asdict(d.health())
            except Exception as exc:
                health[d.name] = {"ok": False, "counters": {}, "message": f"health() raised {type(exc).__name__}: {exc}"}
        switches = [
            {"signal": sig, "tick": tick, "from": frm, "to": to, "mode": mode} for sig, tick, frm, to, mode in self.switches
        ]
        return {"counters": {t.name: t.counters.as_dict() for t in self.group.tasks}, "driver_health": health,
                "switches": switches}

    def _select(self, tick: int, cur: list) -> None:
        """Set every selected signal from its mode (after the tasks, before the drivers write)."""
        for k, (mi, pos, cands, default, oi, si) in enumerate(self.selects):
            m = cur[mi]
            j = pos.get(int(m), -1) if m == m and abs(m) < 9.0e15 and m == int(m) else -1
            cur[oi] = cur[cands[j]] if j >= 0 else default
            cur[si] = float(j)
            if j != self._source[k]:
                sig, tasks = self._select_names[k]
                old = self._source[k]
                self.switches.append(
                    (sig, tick, "none" if old == -2 else ("default" if old < 0 else tasks[old]),
                     "default" if j < 0 else tasks[j], float(m))
                )
                self._source[k] = j

    # hot path
    def release(self, tick: int, start_ns: int, late: bool, clock: Callable[[], int]) -> None:
        """Run one release at ``tick`` (``late``: the group is behind; apply the overrun policies)."""
        self.current_tick = tick
        t = release_time_s(tick, self.tick_ns)
        cur = self.cur
        log = self.log
        for ring, p, pairs in self.sources:
            r = ring.read(tick)
            if r.underrun:
                log.count("ring_underruns")
            elif r.valid_from_tick < (tick // p) * p:
                log.count("stale_reads")
            if r.retries:
                log.count("torn_retries", r.retries)
            vals = r.values.tolist()
            for si, li in pairs:
                cur[li] = vals[si]
        for drv, sensors, _ in self.drivers:
            out = drv.read(t)
            for s, li in sensors:
                try:
                    cur[li] = float(out[s])
                except KeyError:
                    raise RuntimeFault(f"driver '{drv.name}' read() returned no value for its sensor '{s}'") from None
        modes = self.late_modes if late else self.normal_modes
        ts_list = self._ts
        te_list = self._te
        faults = self._fault
        for j, (task, ins, outs) in enumerate(self.tasks):
            ts_list[j] = clock()
            mode = modes[j]
            if mode == _RAN or mode == _LATE:
                out = task.update(t, {s: cur[li] for s, li in ins})
                faults[j] = task.release_fault
            elif mode == _SAFE:
                out = task.safe_outputs()
                faults[j] = 0
            else:
                out = None
                faults[j] = 0
            if out is not None:
                for s, li in outs:
                    v = out.get(s)
                    if v is None:
                        task.counters.exceptions += 1
                        task.counters.last_fault = f"t={t:.6f}s output {s} missing; previous value held"
                        faults[j] = _MISSING_OUTPUT
                    else:
                        cur[li] = float(v)
            te_list[j] = clock()
        if late:
            log.count("releases_late")
            for j, what in self._late_counts:
                log.count_task(what, j)
        if self.selects:
            self._select(tick, cur)
        for drv, _, acts in self.drivers:
            drv.write(t, {s: cur[li] for s, li in acts})
        prod = cur[: self.n_prod]
        self.own_ring.publish(tick + self.P, prod)
        log.append(tick, start_ns, clock(), ts_list, te_list, modes, prod, faults)

    def skip(self, n: int) -> None:
        """The whole group skips ``n`` due releases (all tasks SKIP)."""
        self.log.count("releases_skipped", n)
        for j in range(len(self.tasks)):
            self.log.count_task("skipped", j, n)


def _run_real_loop(runner: _GroupRunner, t0: int, end_tick: int, stop, sleeper: AbsoluteSleeper) -> None:
    P = runner.P
    tick_ns = runner.tick_ns
    period_ns = P * tick_ns
    n_total = -(-end_tick // P)
    log = runner.log

    def clock() -> int:
        return monotonic_ns() - t0

    k = 0
    while k < n_total and not stop[0]:
        tick = k * P
        rel = t0 + tick * tick_ns
        now = monotonic_ns()
        if now <= rel:
            now = sleeper.wait_until(rel)
            runner.release(tick, now - t0, False, clock)
            k += 1
            continue
        # The previous release was still running when this one was due: an overrun.
        log.count("overrun_events")
        if runner.all_skip:
            missed = min((now - rel) // period_ns + 1, n_total - k)  # releases already due
            runner.skip(missed)
            k += missed
        else:
            runner.release(tick, now - t0, True, clock)
            k += 1


# ---------------------------------------------------------------------------------------
# group process (real clock)
# ---------------------------------------------------------------------------------------


@dataclass
class _ChildSpec:
    group: RateGroup
    plan: SignalPlan
    rings: dict[str, SignalRing]
    log: GroupLog
    ctrl: SharedArrays
    tick_ns: int
    end_tick: int
    periods: dict[str, int]
    initial_values: dict[str, float]
    spin_ns: int
    priority: int | None
    cpus: tuple[int, ...] | None
    mlock: bool
    timerslack_ns: int | None
    gc_freeze: bool


def _group_process_main(spec: _ChildSpec, conn) -> None:
    """Entry point of a rate-group process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor handles Ctrl-C and stops us
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the supervisor's handler (fork inherits it)
    set_process_name(f"rtctl-{spec.group.name}")  # shows in ps/top and in per-process CPU reports
    phase = "setup"
    runner: _GroupRunner | None = None
    try:
        report = RtReport()
        report.add("affinity", apply_affinity(spec.cpus))
        runner = _GroupRunner(spec.group, spec.plan, spec.rings, spec.log, spec.tick_ns, spec.periods, spec.initial_values)
        phase = "configure"
        runner.configure()
        phase = "setup"
        report.add("mlockall", apply_mlockall(spec.mlock))
        report.add("timerslack", apply_timerslack(spec.timerslack_ns))
        report.add("sched_fifo", apply_sched_fifo(spec.priority))
        sleeper = AbsoluteSleeper(spec.spin_ns)
        report.add(
            "clock_nanosleep",
            FeatureResult(True, sleeper.method == "clock_nanosleep", f"absolute waits with {sleeper.method}"),
        )
        if spec.gc_freeze:
            gc.collect()
            gc.freeze()  # everything allocated so far is never scanned again
        conn.send(("ready", report.as_dict()))
        msg = conn.recv()
        if msg[0] != "start":
            conn.send(("done", runner.final_report()))
            return
        phase = "run"
        _run_real_loop(runner, int(msg[1]), spec.end_tick, spec.ctrl["ctrl"], sleeper)
        phase = "finish"
        conn.send(("done", runner.final_report()))
    except BaseException as exc:  # report everything, including SystemExit, to the supervisor
        info = {
            "phase": phase,
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
            "tick": runner.current_tick if runner is not None else -1,
        }
        if runner is not None:
            info.update(runner.final_report())
        try:
            conn.send(("error", info))
        except Exception:
            pass
    finally:
        if runner is not None:
            runner.shutdown()
        try:
            conn.close()
        except Exception:
            pass


# ---------------------------------------------------------------------------------------
# the scheduler
# ---------------------------------------------------------------------------------------


class Scheduler:
    """Runs rate groups under the simulated or the real clock and writes a run directory.

    ``Scheduler(config, groups)`` validates everything (periods, signal producers, names,
    priorities, CPU sets) and raises ``ValueError`` before anything runs.
    """

    def __init__(self, config: SchedulerConfig, groups: Sequence[RateGroup], selects: Sequence[SignalSelect] = ()):
        if not isinstance(config, SchedulerConfig):
            raise ValueError(f"config must be a SchedulerConfig, got {type(config).__name__}")
        groups = tuple(groups)
        if not groups:
            raise ValueError("a scheduler needs at least one rate group")
        for g in groups:
            if not isinstance(g, RateGroup):
                raise ValueError(f"{g!r} is not a RateGroup")
        self.config = config
        self.groups = groups
        self.plan = build_signal_plan(groups, config.initial_values, selects)
        self.periods = {g.name: g.period_ticks for g in groups}
        # rate-monotonic order: fastest first (stable for equal periods)
        self.order = sorted(range(len(groups)), key=lambda i: groups[i].period_ticks)
        self.priorities = self._priorities()
        self.affinity, self.supervisor_cpus = self._affinity()
        # the recording's view of the groups (validates drivers' mode_outputs too)
        self.group_infos, self.signal_infos = build_group_infos(
            groups, self.plan.produced, config.tick_ns, {g.name: self._deadline_ns(g) for g in groups},
            self.plan.columns, self.plan.selects,
        )

    # -- derived configuration -----------------------------------------------------------
    def _priorities(self) -> dict[str, int | None]:
        cfg = self.config
        for g in cfg.priorities or {}:
            if g not in self.periods:
                raise ValueError(f"priorities name an unknown rate group '{g}' (groups: {list(self.periods)})")
        if not cfg.sched_fifo:
            return {g: None for g in self.periods}
        prios: dict[str, int | None] = dict(rate_monotonic_priorities(self.periods, cfg.base_priority))
        prios.update(cfg.priorities or {})
        return prios

    def _affinity(self) -> tuple[dict[str, tuple[int, ...] | None], tuple[int, ...] | None]:
        aff = self.config.cpu_affinity
        if aff is None:
            return {g: None for g in self.periods}, None
        if aff == "auto":
            per, rest = default_affinity(self.periods)
            return {g: per.get(g) for g in self.periods}, rest
        cpus = set(available_cpus())
        out: dict[str, tuple[int, ...] | None] = {g: None for g in self.periods}
        for g, cs in aff.items():
            if g not in self.periods:
                raise ValueError(f"cpu_affinity names an unknown rate group '{g}' (groups: {list(self.periods)})")
            cs = tuple(int(c) for c in cs)
            bad = [c for c in cs if c not in cpus]
            if not cs or bad:
                raise ValueError(f"cpu_affinity of group '{g}': CPUs {list(cs)} not all available (available: {sorted(cpus)})")
            out[g] = cs
        # the supervisor keeps off the fastest group's CPUs when that leaves it any
        fastest = min(self.periods, key=lambda g: self.periods[g])
        rest = tuple(c for c in sorted(cpus) if c not in (out[fastest] or ()))
        return out, (rest if out[fastest] and rest else None)

    def _deadline_ns(self, g: RateGroup) -> int:
        return g.deadline_ns if g.deadline_ns is not None else g.period_ticks * self.config.tick_ns

    def _ring_slots(self, g: RateGroup) -> int:
        """Ring depth of a producer group: deep enough for a consumer release that runs up to two
        of its own periods late (LATE catch-up) to still find its LET value; at least
        ``config.ring_slots``. Reads walk back from the newest slot, so depth costs no time."""
        consumers = {c[2] for s in self.plan.produced[g.name] for c in self.plan.consumers.get(s, ())}
        slowest = max((self.periods[c] for c in consumers if c != g.name), default=g.period_ticks)
        return min(4096, max(self.config.ring_slots, -(-2 * slowest // g.period_ticks) + 3))

    def _capacity(self, g: RateGroup) -> int:
        return -(-self.config.end_tick // g.period_ticks)

    def _meta(self, status: str, t0_ns: int | None, errors: Mapping[str, dict], started: float) -> dict:
        cfg = self.config
        return {
            "status": status,
            "clock": cfg.clock,
            "tick_ns": cfg.tick_ns,
            "duration_s": cfg.duration_s,
            "end_tick": cfg.end_tick,
            "t0_monotonic_ns": t0_ns,
            "started_unix_s": started,
            "wall_time_s": time.time() - started,
            "groups": {
                g.name: {
                    "period_ticks": g.period_ticks,
                    "period_ns": g.period_ticks * cfg.tick_ns,
                    "deadline_ns": self._deadline_ns(g),
                    "tasks": [t.name for t in g.tasks],
                    "drivers": [d.name for d in g.drivers],
                    "produced": list(self.plan.produced[g.name]),
                    "priority": self.priorities[g.name] if cfg.clock == "real" else None,
                    "cpus": list(self.affinity[g.name] or []) if cfg.clock == "real" else None,
                    "overrun_policies": {t.name: t.overrun_policy.value for t in g.tasks},
                }
                for g in self.groups
            },
            "signals": self.plan.as_dict(),
            "config": cfg.as_dict(),
            "errors": dict(errors),
        }

    def _finish(
        self,
        run_dir: Path,
        logs: Mapping[str, GroupLog],
        status: str,
        t0_ns: int | None,
        rt_os: dict,
        reports: Mapping[str, dict],
        errors: Mapping[str, dict],
        started: float,
        recording: RunRecording,
    ) -> RunResult:
        cfg = self.config
        raws = {
            g.name: logs[g.name].timing_raw(
                period_ticks=g.period_ticks, tick_ns=cfg.tick_ns, deadline_ns=self._deadline_ns(g)
            )
            for g in self.groups
        }
        signals = {g.name: logs[g.name].signals_data(cfg.tick_ns) for g in self.groups}
        stats = compute_stats(raws, clock=cfg.clock, tick_ns=cfg.tick_ns)
        counters: dict[str, dict] = {}
        health: dict[str, dict] = {}
        switches = sorted(
            (sw for g in self.groups for sw in (reports.get(g.name) or {}).get("switches", [])),
            key=lambda sw: (sw["tick"], sw["signal"]),
        )
        for sw in switches:
            sw["t_s"] = release_time_s(sw["tick"], cfg.tick_ns)
        for g in self.groups:
            rep = reports.get(g.name) or {}
            for t in g.tasks:
                counters[t.name] = rep.get("counters", {}).get(t.name, {"unavailable": "the group process ended without reporting"})
            for d in g.drivers:
                health[d.name] = rep.get("driver_health", {}).get(d.name, {"ok": False, "message": "unavailable: the group process ended without reporting"})
        meta = self._meta(status, t0_ns, errors, started)
        if self.plan.selects:
            meta["signal_switches"] = switches
        recording.finish(
            {
                "status": status,
                "errors": dict(errors),
                "wall_time_s": meta["wall_time_s"],
                "t0_monotonic_ns": t0_ns,
                "timing_stats": stats_to_dict(stats),
                "task_counters": counters,
                "driver_health": health,
                "rt_os": rt_os,
            }
        )
        meta["recording"] = {"mcap": MCAP_FILE if cfg.record_mcap else None, **recording.summary()}
        write_run_dir(
            run_dir,
            meta=meta,
            signals=signals,
            raws=raws,
            stats=stats,
            rt_os=rt_os,
            task_counters=counters,
            driver_health=health,
        )
        result = RunResult(
            run_dir=run_dir,
            status=status,
            stats=stats,
            counters=counters,
            driver_health=health,
            rt_os=rt_os,
            errors=dict(errors),
            switches=switches,
        )
        if errors:
            first = next(iter(errors))
            e = errors[first]
            others = f" (also failed: {', '.join(list(errors)[1:])})" if len(errors) > 1 else ""
            raise GroupError(
                f"rate group '{first}' failed during {e['phase']}"
                + (f" at tick {e['tick']}" if e.get("tick", -1) >= 0 else "")
                + f": {e['error']}{others}; run directory {run_dir}",
                group=first,
                phase=e["phase"],
                detail=e.get("traceback", e["error"]),
                result=result,
            )
        return result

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
        meta = self._meta("running", None, {}, started)
        write_json(run_dir / "run.json", meta)
        recording = self._recording(run_dir, meta, sinks, metadata, started)
        old_term = None
        if threading.current_thread() is threading.main_thread():
            old_term = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        try:
            if self.config.clock == "sim":
                return self._run_sim(run_dir, started, recording)
            return self._run_real(run_dir, started, recording, on_ready)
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
            groups=self.group_infos,
            signals=self.signal_infos,
            run_meta=meta,
            metadata={**dict(metadata or {}), "tasks": task_meta},
            epoch_unix_ns=int(started * 1e9),
        )
        all_sinks: list[RecordingSink] = [McapSink(run_dir / MCAP_FILE)] if cfg.record_mcap else []
        all_sinks += list(sinks)
        return RunRecording(plan, {}, all_sinks, cfg.record_interval_s)

    def _run_sim(self, run_dir: Path, started: float, recording: RunRecording) -> RunResult:
        cfg = self.config
        init = cfg.initial_values
        rings = {
            g.name: SignalRing.local(
                self.plan.produced[g.name], self._ring_slots(g), [init.get(s, 0.0) for s in self.plan.produced[g.name]]
            )
            for g in self.groups
        }
        logs = {
            g.name: GroupLog.local(g.name, self.plan.produced[g.name], [t.name for t in g.tasks], self._capacity(g))
            for g in self.groups
        }
        recording.attach(logs)
        recording.start()
        runners = [
            _GroupRunner(self.groups[i], self.plan, rings, logs[self.groups[i].name], cfg.tick_ns, self.periods, init)
            for i in self.order
        ]
        drain_ticks = max(1, round(cfg.record_interval_s * 1e9 / cfg.tick_ns))
        errors: dict[str, dict] = {}
        status = "completed"
        phase = "configure"
        current: _GroupRunner | None = None
        end_tick = cfg.end_tick
        pc = time.perf_counter_ns
        try:
            for current in runners:
                current.configure()
            phase = "run"
            nxt = [0] * len(runners)
            next_drain = drain_ticks
            while True:
                tick = min(nxt)
                if tick >= end_tick:
                    break
                if tick >= next_drain:  # outside any release: the supervisor's share of the loop
                    recording.drain()
                    next_drain = tick + drain_ticks
                for i, current in enumerate(runners):
                    if nxt[i] != tick:
                        continue
                    base = tick * cfg.tick_ns
                    pc0 = pc()

                    def clock(base: int = base, pc0: int = pc0) -> int:
                        return base + pc() - pc0

                    current.release(tick, base, False, clock)
                    nxt[i] += current.P
        except KeyboardInterrupt:
            status = "interrupted"
        except Exception as exc:
            name = current.name if current is not None else self.groups[0].name
            errors[name] = {
                "phase": phase,
                "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(),
                "tick": current.current_tick if current is not None else -1,
            }
            status = "failed"
        reports = {r.name: r.final_report() for r in runners}
        for r in runners:
            for p in r.shutdown():
                errors.setdefault(r.name, {"phase": "shutdown", "error": p, "tick": -1})
        rt_os = {"clock": "sim", "system": system_info(), "groups": {}, "supervisor": {}, "warnings": []}
        return self._finish(run_dir, logs, status, None, rt_os, reports, errors, started, recording)

    def _run_real(self, run_dir: Path, started: float, recording: RunRecording, on_ready=None) -> RunResult:
        cfg = self.config
        method = cfg.start_method or ("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        ctx = mp.get_context(method)
        init = cfg.initial_values
        rings: dict[str, SignalRing] = {}
        logs: dict[str, GroupLog] = {}
        ctrl: SharedArrays | None = None
        procs: dict[str, Any] = {}
        conns: dict[str, Any] = {}
        reports: dict[str, dict] = {}
        rt_reports: dict[str, dict] = {}
        errors: dict[str, dict] = {}
        status = "completed"
        t0: int | None = None
        old_affinity = None
        supervisor: dict[str, dict] = {}
        warn_msgs: list[str] = []
        try:
            for g in self.groups:
                sigs = self.plan.produced[g.name]
                rings[g.name] = SignalRing.create_shared(sigs, self._ring_slots(g), [init.get(s, 0.0) for s in sigs])
                logs[g.name] = GroupLog.create_shared(g.name, sigs, [t.name for t in g.tasks], self._capacity(g))
            recording.attach(logs)
            ctrl = SharedArrays.create({"ctrl": ArraySpec((4,), "int64")})
            stop = ctrl["ctrl"]
            with CpuDmaLatency(cfg.cpu_dma_latency_us) as dma:
                supervisor["cpu_dma_latency"] = asdict(dma.result)
                if self.supervisor_cpus is not None and hasattr(os, "sched_setaffinity"):
                    old_affinity = os.sched_getaffinity(0)
                    supervisor["affinity"] = asdict(apply_affinity(self.supervisor_cpus))
                for g in self.groups:
                    spec = _ChildSpec(
                        group=g,
                        plan=self.plan,
                        rings=rings,
                        log=logs[g.name],
                        ctrl=ctrl,
                        tick_ns=cfg.tick_ns,
                        end_tick=cfg.end_tick,
                        periods=self.periods,
                        initial_values=dict(init),
                        spin_ns=cfg.spin_ns,
                        priority=self.priorities[g.name],
                        cpus=self.affinity[g.name],
                        mlock=cfg.mlock,
                        timerslack_ns=cfg.timerslack_ns,
                        gc_freeze=cfg.gc_freeze,
                    )
                    parent_end, child_end = ctx.Pipe(duplex=True)
                    p = ctx.Process(target=_group_process_main, args=(spec, child_end), name=f"rtctl-{g.name}", daemon=True)
                    try:
                        p.start()
                    except Exception as exc:
                        raise ValueError(
                            f"rate group '{g.name}': cannot start its process with the '{method}' start method "
                            f"({type(exc).__name__}: {exc}); under 'spawn' tasks and drivers must be picklable"
                        ) from exc
                    child_end.close()
                    procs[g.name] = p
                    conns[g.name] = parent_end
                # the sinks start after the groups are forked (a child must not inherit, and
                # mlockall, a rerun stream's threads and memory: seconds of start-up and GBs
                # locked) and after the supervisor left the fastest group's CPUs (the threads
                # a sink starts inherit the supervisor's CPU set)
                recording.start()

                interrupted = False
                # -- startup: wait until every group is configured and ready --------------
                try:
                    self._collect(
                        procs, conns, set(procs), time.monotonic() + cfg.startup_timeout_s, "configure",
                        expect="ready", sink=rt_reports, rt_reports=rt_reports, reports=reports, errors=errors,
                        stop=stop, stop_on_error=True,
                    )
                except KeyboardInterrupt:
                    interrupted = True
                t0_fixed = cfg.t0_ns
                if not errors and not interrupted and on_ready is not None:
                    try:
                        t0_fixed = on_ready() or t0_fixed
                    except KeyboardInterrupt:
                        interrupted = True
                    except Exception as exc:  # e.g. another process of the rig did not get ready
                        errors[self.groups[self.order[0]].name] = {
                            "phase": "start", "tick": -1, "error": f"{type(exc).__name__}: {exc}",
                        }
                if not errors and not interrupted and t0_fixed is not None and t0_fixed < monotonic_ns() + 1_000_000:
                    late_ms = (monotonic_ns() - t0_fixed) / 1e6
                    errors[self.groups[self.order[0]].name] = {
                        "phase": "start", "tick": -1,
                        "error": f"the common start time t0_ns passed {late_ms:.1f} ms before every group was ready",
                    }
                if errors or interrupted:
                    # abort: every healthy group gets "abort" (read after it is ready) and
                    # answers "done" with its counters; a group stuck in configure() is
                    # terminated when stop_timeout_s runs out.
                    stop[0] = 1
                    for g, c in conns.items():
                        if g not in errors:
                            try:
                                c.send(("abort",))
                            except OSError:
                                pass
                    status = "interrupted" if interrupted and not errors else "failed"
                    pending = {g for g in procs if g not in errors}
                    try:
                        self._collect(
                            procs, conns, pending, time.monotonic() + cfg.stop_timeout_s, "stop",
                            expect="done", sink=reports, rt_reports=rt_reports, reports=reports, errors=errors,
                            stop=stop,
                        )
                    except KeyboardInterrupt:
                        pass
                else:
                    warn_msgs = warn_failed_features(
                        {g: _report_from_dict(r) for g, r in rt_reports.items()},
                        [("cpu_dma_latency", dma.result)],
                    )
                    t0 = t0_fixed if t0_fixed is not None else monotonic_ns() + cfg.start_delay_ns
                    recording.plan.epoch_unix_ns = time.time_ns() + (t0 - monotonic_ns())
                    for c in conns.values():
                        c.send(("start", t0))
                    deadline = time.monotonic() + max(0, t0 - monotonic_ns()) / 1e9 + cfg.duration_s + cfg.stop_timeout_s
                    pending = set(procs)
                    while pending:
                        try:
                            self._collect(
                                procs, conns, pending, deadline, "run", expect="done", sink=reports,
                                rt_reports=rt_reports, reports=reports, errors=errors, stop=stop,
                                idle=recording.poll, wait_s=min(0.25, cfg.record_interval_s),
                            )
                        except KeyboardInterrupt:
                            if status == "interrupted":  # second Ctrl-C: do not wait any longer
                                deadline = time.monotonic()
                            status = "interrupted"
                            stop[0] = 1
                            deadline = min(deadline, time.monotonic() + cfg.stop_timeout_s)
                    if errors:
                        status = "failed"
        except KeyboardInterrupt:  # Ctrl-C outside the waits above: stop, still write what we have
            status = "failed" if errors else "interrupted"
            if ctrl is not None:
                ctrl["ctrl"][0] = 1
        finally:
            for g, p in procs.items():
                p.join(timeout=1.0)
                if p.is_alive():
                    p.terminate()
                    p.join(timeout=1.0)
                if p.is_alive():
                    p.kill()
                    p.join(timeout=1.0)
            for c in conns.values():
                c.close()
            if old_affinity is not None:
                try:
                    os.sched_setaffinity(0, old_affinity)
                except OSError:
                    pass
        try:
            rt_os = {
                "clock": "real",
                "start_method": method,
                "system": system_info(),
                "supervisor": supervisor,
                "groups": rt_reports,
                "warnings": warn_msgs,
            }
            return self._finish(run_dir, logs, status, t0, rt_os, reports, errors, started, recording)
        finally:
            for r in rings.values():
                r.close()
                r.unlink()
            for lg in logs.values():
                lg.close()
                lg.unlink()
            if ctrl is not None:
                ctrl.close()
                ctrl.unlink()

    @staticmethod
    def _collect(procs, conns, pending: set, deadline: float, phase: str, *, expect: str, sink: dict,
                 rt_reports: dict, reports: dict, errors: dict, stop, stop_on_error: bool = False,
                 idle: Callable[[], None] | None = None, wait_s: float = 0.25) -> None:
        """Receive messages until every group in ``pending`` sent ``expect`` or failed.

        Removes groups from ``pending`` as they answer; a group that dies, reports an error or
        misses ``deadline`` is recorded in ``errors`` (and the others are told to stop).
        A late "ready" goes to ``rt_reports``. ``stop_on_error``: return at the first error.
        ``idle`` is called after every wait (at most ``wait_s`` apart): the recording's drain.
        """
        while pending:
            if stop_on_error and errors:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                for g in sorted(pending):
                    errors[g] = {
                        "phase": phase,
                        "error": f"group process did not {'become ready' if expect == 'ready' else 'stop'} in time; terminated",
                        "tick": -1,
                    }
                    procs[g].terminate()
                pending.clear()
                stop[0] = 1
                return
            waitables = {conns[g]: g for g in pending}
            waitables.update({procs[g].sentinel: g for g in pending})
            ready = mpc.wait(list(waitables), timeout=min(remaining, wait_s))
            if idle is not None:
                idle()
            seen: set[str] = set()
            for obj in ready:
                g = waitables[obj]
                if g in seen or g not in pending:
                    continue
                seen.add(g)
                conn = conns[g]
                msg = None
                try:
                    if conn.poll():
                        msg = conn.recv()
                except (EOFError, OSError):
                    msg = None
                if msg is None:
                    if procs[g].is_alive() and obj is conn:
                        continue
                    procs[g].join(timeout=0.5)
                    code = procs[g].exitcode
                    sig = ""
                    if code is not None and code < 0:
                        try:
                            sig = f" ({signal.Signals(-code).name})"
                        except ValueError:
                            pass
                    errors[g] = {"phase": phase, "error": f"group process exited with code {code}{sig} without reporting", "tick": -1}
                    pending.discard(g)
                    stop[0] = 1
                elif msg[0] == "error":
                    info = msg[1]
                    errors[g] = info
                    reports[g] = info
                    pending.discard(g)
                    stop[0] = 1
                elif msg[0] == expect:
                    sink[g] = msg[1]
                    pending.discard(g)
                elif msg[0] == "ready":
                    rt_reports[g] = msg[1]


def _sigterm_as_interrupt(signum, frame) -> None:
    """SIGTERM stops a run like Ctrl-C: what was recorded is written, status "interrupted"."""
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def _report_from_dict(d: Mapping[str, Mapping]) -> RtReport:
    rep = RtReport()
    for k, v in d.items():
        rep.add(k, FeatureResult(v["requested"], bool(v["applied"]), v.get("detail", "")))
    return rep
