"""Release logs and the run directory (plain files for now; MCAP comes later).

While a run is going, every rate group appends one row per executed release to a
:class:`GroupLog`: the release tick, the timing of the release and of each task, and the value
of every signal the group produces after the release. Under the real clock the logs live in
shared memory owned by the supervisor, so what a group recorded survives a crash of that
group, a Ctrl-C or a hung process; the supervisor writes the run directory at the end of the
run in every one of those cases.

Run directory layout::

    run.json              config, groups, signal plan, t0, status ("running" while the run
                          goes, then "completed" | "interrupted" | "failed"), group errors
    signals_<group>.npz   one array per column, one row per executed release of the group:
                          "tick[1]" (int64), "time[s]" (ideal release time) and every signal
                          the group produces, keyed by its full name with unit ("msd.y[mm]")
    timing.json           statistics per group and task (ns; see rtctl.runtime.timing)
    timing_raw.npz        raw per-release arrays, keys "<group>/<array>"
    rt_os.json            what real-time OS features were requested/applied, system info
    task_counters.json    Task.counters of every task (fault counters), by task name
    driver_health.json    DriverHealth of every driver at the end of the run, by driver name

Every file is written to a temporary name and renamed, so a run directory never holds a
half-written file; ``run.json`` is written first (status "running") and rewritten last, so a
directory whose status is still "running" was cut short before the supervisor could finish
(killed with SIGKILL or power loss: the in-memory logs are then lost).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from rtctl.runtime.shared_signals import ArraySpec, SharedArrays
from rtctl.runtime.timing import GroupTimingRaw, TimingStats, load_raw, load_stats, save_raw, save_stats

__all__ = ["GroupLog", "GroupSignals", "RunData", "write_json", "write_run_dir", "load_run"]

TIME_COLUMN = "time[s]"
TICK_COLUMN = "tick[1]"


class GroupLog:
    """Preallocated per-release log of one rate group (local or shared memory).

    ``capacity`` rows; appending past it drops the row and counts ``dropped_rows``.
    The counters block ``counters`` holds the scheduler-loop counters of the group so they
    survive the group process too.
    """

    COUNTERS = (
        "rows",
        "overrun_events",
        "stale_reads",
        "ring_underruns",
        "torn_retries",
        "releases_skipped",
        "releases_late",
        "dropped_rows",
    )
    TASK_COUNTERS = ("skipped", "late", "safe")

    def __init__(self, group: str, signals: Sequence[str], tasks: Sequence[str], capacity: int, block: SharedArrays):
        self.group = group
        self.signals = tuple(signals)
        self.tasks = tuple(tasks)
        self.capacity = capacity
        self.block = block
        self.tick = block["tick"]
        self.start_ns = block["start_ns"]
        self.end_ns = block["end_ns"]
        self.task_start_ns = block["task_start_ns"]
        self.task_end_ns = block["task_end_ns"]
        self.task_status = block["task_status"]
        self.task_fault = block["task_fault"]
        self.values = block["values"]
        self.counters = block["counters"]
        self.task_counters = block["task_counters"]
        self._ci = {k: i for i, k in enumerate(self.COUNTERS)}

    @staticmethod
    def specs(n_signals: int, n_tasks: int, capacity: int) -> dict[str, ArraySpec]:
        return {
            "tick": ArraySpec((capacity,), "int64"),
            "start_ns": ArraySpec((capacity,), "int64"),
            "end_ns": ArraySpec((capacity,), "int64"),
            "task_start_ns": ArraySpec((capacity, n_tasks), "int64"),
            "task_end_ns": ArraySpec((capacity, n_tasks), "int64"),
            "task_status": ArraySpec((capacity, n_tasks), "int8"),
            "task_fault": ArraySpec((capacity, n_tasks), "int8"),
            "values": ArraySpec((capacity, n_signals), "float64"),
            "counters": ArraySpec((len(GroupLog.COUNTERS),), "int64"),
            "task_counters": ArraySpec((len(GroupLog.TASK_COUNTERS), n_tasks), "int64"),
        }

    @classmethod
    def local(cls, group: str, signals: Sequence[str], tasks: Sequence[str], capacity: int) -> "GroupLog":
        return cls(group, signals, tasks, capacity, SharedArrays.local(cls.specs(len(signals), len(tasks), capacity)))

    @classmethod
    def create_shared(cls, group: str, signals: Sequence[str], tasks: Sequence[str], capacity: int) -> "GroupLog":
        return cls(group, signals, tasks, capacity, SharedArrays.create(cls.specs(len(signals), len(tasks), capacity)))

    def __reduce__(self):
        return (GroupLog, (self.group, self.signals, self.tasks, self.capacity, self.block))

    # -- hot path (real-time safe: writes into preallocated arrays) ---------------------
    def append(
        self,
        tick: int,
        start_ns: int,
        end_ns: int,
        task_start_ns: Sequence[int],
        task_end_ns: Sequence[int],
        task_status: Sequence[int],
        values: Sequence[float],
        task_fault: Sequence[int] | None = None,
    ) -> None:
        c = self.counters
        row = int(c[0])
        if row >= self.capacity:
            c[self._ci["dropped_rows"]] += 1
            return
        self.tick[row] = tick
        self.start_ns[row] = start_ns
        self.end_ns[row] = end_ns
        if self.tasks:
            self.task_start_ns[row] = task_start_ns
            self.task_end_ns[row] = task_end_ns
            self.task_status[row] = task_status
            if task_fault is not None:
                self.task_fault[row] = task_fault
        if self.signals:
            self.values[row] = values
        c[0] = row + 1  # publish the row last: a reader never sees a half-written row

    def count(self, counter: str, n: int = 1) -> None:
        self.counters[self._ci[counter]] += n

    def count_task(self, counter: str, task_index: int, n: int = 1) -> None:
        self.task_counters[self.TASK_COUNTERS.index(counter), task_index] += n

    def counter(self, counter: str) -> int:
        return int(self.counters[self._ci[counter]])

    @property
    def rows(self) -> int:
        return int(self.counters[0])

    # -- after the run ------------------------------------------------------------------
    def timing_raw(self, *, period_ticks: int, tick_ns: int, deadline_ns: int) -> GroupTimingRaw:
        """Copy of the recorded timing as :class:`GroupTimingRaw`."""
        n = self.rows
        tc = self.task_counters
        return GroupTimingRaw(
            group=self.group,
            period_ticks=period_ticks,
            tick_ns=tick_ns,
            deadline_ns=deadline_ns,
            tasks=self.tasks,
            tick=self.tick[:n].copy(),
            start_ns=self.start_ns[:n].copy(),
            end_ns=self.end_ns[:n].copy(),
            task_start_ns=self.task_start_ns[:n].copy(),
            task_end_ns=self.task_end_ns[:n].copy(),
            task_status=self.task_status[:n].copy(),
            task_fault=self.task_fault[:n].copy(),
            skipped=tc[0].copy(),
            late=tc[1].copy(),
            safe=tc[2].copy(),
            overrun_events=self.counter("overrun_events"),
            stale_reads=self.counter("stale_reads"),
            ring_underruns=self.counter("ring_underruns"),
            torn_retries=self.counter("torn_retries"),
            releases_skipped=self.counter("releases_skipped"),
            releases_late=self.counter("releases_late"),
        )

    def signals_data(self, tick_ns: int) -> "GroupSignals":
        """Copy of the recorded signal values as :class:`GroupSignals`."""
        n = self.rows
        tick = self.tick[:n].copy()
        return GroupSignals(
            group=self.group,
            tick=tick,
            t_s=(tick * tick_ns) / 1e9,
            values={s: self.values[:n, j].copy() for j, s in enumerate(self.signals)},
        )

    def close(self) -> None:
        self.block.close()

    def unlink(self) -> None:
        self.block.unlink()


@dataclass
class GroupSignals:
    """Signals produced by one group, one row per executed release."""

    group: str
    tick: np.ndarray  # int64 base ticks
    t_s: np.ndarray  # ideal release time [s]
    values: dict[str, np.ndarray] = field(default_factory=dict)  # full signal name -> values

    def __getitem__(self, signal: str) -> np.ndarray:
        return self.values[signal]

    @property
    def columns(self) -> tuple[str, ...]:
        return (TICK_COLUMN, TIME_COLUMN, *self.values)

    def save(self, path: str | Path) -> None:
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **{TICK_COLUMN: self.tick, TIME_COLUMN: self.t_s}, **self.values)
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path, group: str) -> "GroupSignals":
        with np.load(path, allow_pickle=False) as z:
            values = {k: z[k] for k in z.files if k not in (TICK_COLUMN, TIME_COLUMN)}
            return cls(group=group, tick=z[TICK_COLUMN], t_s=z[TIME_COLUMN], values=values)


def _json_default(obj: Any):
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


def _finite(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def write_json(path: str | Path, obj: Any) -> None:
    """Write JSON atomically (temporary file + rename); NaN/inf become null."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_finite(obj), indent=2, default=_json_default) + "\n")
    tmp.replace(path)


def write_run_dir(
    run_dir: str | Path,
    *,
    meta: Mapping[str, Any],
    signals: Mapping[str, GroupSignals],
    raws: Mapping[str, GroupTimingRaw],
    stats: TimingStats,
    rt_os: Mapping[str, Any],
    task_counters: Mapping[str, Any],
    driver_health: Mapping[str, Any],
) -> Path:
    """Write a complete run directory (``run.json`` last)."""
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    for g, sig in signals.items():
        sig.save(d / f"signals_{g}.npz")
    save_raw(raws, d / "timing_raw.npz")
    tmp = d / "timing.json.tmp"
    save_stats(stats, tmp)
    tmp.replace(d / "timing.json")
    write_json(d / "rt_os.json", rt_os)
    write_json(d / "task_counters.json", task_counters)
    write_json(d / "driver_health.json", driver_health)
    write_json(d / "run.json", meta)
    return d


@dataclass
class RunData:
    """Everything a run directory holds, as loaded by :func:`load_run`."""

    run_dir: Path
    meta: dict
    signals: dict[str, GroupSignals]
    stats: TimingStats
    raw: dict[str, GroupTimingRaw]
    rt_os: dict
    task_counters: dict
    driver_health: dict

    @property
    def status(self) -> str:
        return str(self.meta.get("status", "unknown"))

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(time [s], values)`` of a signal, whichever group produced it."""
        for sig in self.signals.values():
            if name in sig.values:
                return sig.t_s, sig.values[name]
        known = sorted(s for sig in self.signals.values() for s in sig.values)
        raise KeyError(f"signal '{name}' is not in this run; recorded signals: {known}")


def load_run(run_dir: str | Path) -> RunData:
    """Load a run directory written by the scheduler (``ValueError`` if it is not one)."""
    d = Path(run_dir)
    meta_path = d / "run.json"
    if not meta_path.is_file():
        raise ValueError(f"{d} is not a run directory (no run.json)")
    meta = json.loads(meta_path.read_text())
    missing = [f for f in ("timing.json", "timing_raw.npz") if not (d / f).is_file()]
    if missing:
        raise ValueError(f"run directory {d} is incomplete (status {meta.get('status')!r}): missing {missing}")
    signals = {}
    for g in meta.get("groups", {}):
        p = d / f"signals_{g}.npz"
        if p.is_file():
            signals[g] = GroupSignals.load(p, g)

    def _j(name: str) -> dict:
        p = d / name
        return json.loads(p.read_text()) if p.is_file() else {}

    return RunData(
        run_dir=d,
        meta=meta,
        signals=signals,
        stats=load_stats(d / "timing.json"),
        raw=load_raw(d / "timing_raw.npz"),
        rt_os=_j("rt_os.json"),
        task_counters=_j("task_counters.json"),
        driver_health=_j("driver_health.json"),
    )
