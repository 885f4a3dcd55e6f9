"""Release timing: the raw per-release record, its statistics and the timing report table.

Definitions (all times in integer nanoseconds relative to the run's common t0; the ideal
release of base tick ``tick`` is ``tick * tick_ns``):

- release jitter  = actual start - ideal release       (group: wake-up; task: its own start)
- execution time  = end - start                        (task: its ``update``; group: the whole
  release, driver read + tasks + driver write + publication)
- response time   = end - ideal release
- deadline miss   : response time > deadline (deadline = period unless configured)
- overrun         : end > ideal release of the next release of the group (still running when
  the next release was due; equals a deadline miss when deadline = period)
- skipped / late / safe : releases handled by the task's overrun policy (counted by the
  scheduler loop)

Per-task statistics use the releases in which the task published outputs (ran, ran late or
published its safe outputs); execution time uses only those in which it actually ran.
Percentiles are ``numpy.percentile`` (linear interpolation) over every release, not a sample.
Under the simulated clock the start of a release is its ideal time (jitter 0 by construction)
and execution times are measured with ``perf_counter_ns``; a deadline miss there means the
measured execution time exceeded the deadline (which includes any time the OS took the CPU
away from the simulation); the simulated data flow is unaffected by it.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from enum import IntEnum
from pathlib import Path
from typing import Mapping

import numpy as np

__all__ = [
    "ReleaseStatus",
    "GroupTimingRaw",
    "Percentiles",
    "ReleaseStats",
    "GroupStats",
    "TimingStats",
    "percentiles",
    "compute_group_stats",
    "compute_stats",
    "format_table",
    "save_stats",
    "load_stats",
    "save_raw",
    "load_raw",
]


class ReleaseStatus(IntEnum):
    """What a task did in one executed release of its group (``GroupTimingRaw.task_status``)."""

    RAN = 0  # normal release
    LATE = 1  # LATE policy: a missed release run late
    SAFE = 2  # SAFE policy: safe_outputs() published instead of running
    SKIPPED = 3  # SKIP policy inside a release the group ran late for other tasks


@dataclass
class GroupTimingRaw:
    """Every executed release of one rate group (row i = i-th executed release).

    ``skipped``/``late``/``safe`` are per-task counters kept by the scheduler loop (a release
    skipped by the whole group has no row; ``releases_skipped``/``releases_late`` count those
    and the rows run late). ``task_fault`` holds each task's ``release_fault``
    (:func:`rtctl.tasks.decode_fault`; zeros in run directories written before it existed).
    ``overrun_events`` counts the times the loop found the group still
    busy with the previous release when a release was due; ``stale_reads`` the cross-group reads that got
    an older value than LET semantics promise (the producer missed its deadline) and
    ``ring_underruns`` reads that found no slot old enough.
    """

    group: str
    period_ticks: int
    tick_ns: int
    deadline_ns: int
    tasks: tuple[str, ...]
    tick: np.ndarray  # int64 (n,)
    start_ns: np.ndarray  # int64 (n,)
    end_ns: np.ndarray  # int64 (n,)
    task_start_ns: np.ndarray  # int64 (n, m)
    task_end_ns: np.ndarray  # int64 (n, m)
    task_status: np.ndarray  # int8 (n, m), ReleaseStatus
    skipped: np.ndarray  # int64 (m,)
    late: np.ndarray  # int64 (m,)
    safe: np.ndarray  # int64 (m,)
    overrun_events: int = 0
    stale_reads: int = 0
    ring_underruns: int = 0
    torn_retries: int = 0
    releases_skipped: int = 0  # releases the whole group skipped (no row)
    releases_late: int = 0  # rows run late
    task_fault: np.ndarray | None = None  # int8 (n, m), Task.release_fault per release

    def __post_init__(self) -> None:
        if self.task_fault is None:
            self.task_fault = np.zeros(np.shape(self.task_status), dtype=np.int8)

    @property
    def period_ns(self) -> int:
        return self.period_ticks * self.tick_ns

    @property
    def ideal_ns(self) -> np.ndarray:
        return self.tick.astype(np.int64) * self.tick_ns

    def __len__(self) -> int:
        return int(self.tick.shape[0])


@dataclass
class Percentiles:
    """Summary of one timing quantity [ns]; NaN when there were no samples."""

    count: int
    mean: float
    p50: float
    p99: float
    p999: float
    max: float
    min: float

    @classmethod
    def empty(cls) -> "Percentiles":
        nan = math.nan
        return cls(0, nan, nan, nan, nan, nan, nan)


def percentiles(x: np.ndarray) -> Percentiles:
    """p50/p99/p99.9/max/mean/min of the full array (``numpy.percentile``, linear)."""
    a = np.asarray(x, dtype=np.float64).ravel()
    if a.size == 0:
        return Percentiles.empty()
    p50, p99, p999 = np.percentile(a, [50.0, 99.0, 99.9])
    return Percentiles(int(a.size), float(a.mean()), float(p50), float(p99), float(p999), float(a.max()), float(a.min()))


@dataclass
class ReleaseStats:
    """Timing statistics of one task (or of a whole group release, see :class:`GroupStats`)."""

    name: str
    group: str
    period_ns: int
    deadline_ns: int
    releases: int
    jitter: Percentiles
    exec: Percentiles
    response: Percentiles
    deadline_misses: int
    overruns: int
    skipped: int = 0
    late: int = 0
    safe: int = 0


@dataclass
class GroupStats(ReleaseStats):
    """Statistics of a group release (wake-up jitter, whole-release execution)."""

    tasks: tuple[str, ...] = ()
    overrun_events: int = 0
    stale_reads: int = 0
    ring_underruns: int = 0
    torn_retries: int = 0


@dataclass
class TimingStats:
    """Timing statistics of a run: per group and per task."""

    clock: str
    tick_ns: int
    groups: dict[str, GroupStats] = field(default_factory=dict)
    tasks: dict[str, ReleaseStats] = field(default_factory=dict)

    def task(self, name: str) -> ReleaseStats:
        return self.tasks[name]

    def group(self, name: str) -> GroupStats:
        return self.groups[name]

    @property
    def deadline_misses(self) -> int:
        """Deadline misses of all group releases."""
        return sum(g.deadline_misses for g in self.groups.values())


def compute_group_stats(raw: GroupTimingRaw) -> tuple[GroupStats, dict[str, ReleaseStats]]:
    """Statistics of one group and of each of its tasks from the raw release arrays."""
    ideal = raw.ideal_ns
    next_release = ideal + raw.period_ns
    start = raw.start_ns.astype(np.int64)
    end = raw.end_ns.astype(np.int64)
    g_resp = end - ideal
    gstats = GroupStats(
        name=raw.group,
        group=raw.group,
        period_ns=raw.period_ns,
        deadline_ns=raw.deadline_ns,
        releases=len(raw),
        jitter=percentiles(start - ideal),
        exec=percentiles(end - start),
        response=percentiles(g_resp),
        deadline_misses=int(np.count_nonzero(g_resp > raw.deadline_ns)),
        overruns=int(np.count_nonzero(end > next_release)),
        skipped=int(raw.releases_skipped),
        late=int(raw.releases_late),
        safe=int(np.count_nonzero((raw.task_status == ReleaseStatus.SAFE).any(axis=1))) if len(raw) else 0,
        tasks=tuple(raw.tasks),
        overrun_events=int(raw.overrun_events),
        stale_reads=int(raw.stale_reads),
        ring_underruns=int(raw.ring_underruns),
        torn_retries=int(raw.torn_retries),
    )
    tstats: dict[str, ReleaseStats] = {}
    for j, name in enumerate(raw.tasks):
        status = raw.task_status[:, j] if len(raw) else np.zeros(0, np.int8)
        published = status != ReleaseStatus.SKIPPED
        ran = (status == ReleaseStatus.RAN) | (status == ReleaseStatus.LATE)
        ts = raw.task_start_ns[:, j].astype(np.int64)
        te = raw.task_end_ns[:, j].astype(np.int64)
        resp = (te - ideal)[published]
        tstats[name] = ReleaseStats(
            name=name,
            group=raw.group,
            period_ns=raw.period_ns,
            deadline_ns=raw.deadline_ns,
            releases=int(np.count_nonzero(published)),
            jitter=percentiles((ts - ideal)[published]),
            exec=percentiles((te - ts)[ran]),
            response=percentiles(resp),
            deadline_misses=int(np.count_nonzero(resp > raw.deadline_ns)),
            overruns=int(np.count_nonzero((te > next_release)[published])),
            skipped=int(raw.skipped[j]),
            late=int(raw.late[j]),
            safe=int(raw.safe[j]),
        )
    return gstats, tstats


def compute_stats(raws: Mapping[str, GroupTimingRaw], *, clock: str, tick_ns: int) -> TimingStats:
    """Statistics of a whole run."""
    stats = TimingStats(clock=clock, tick_ns=tick_ns)
    for name, raw in raws.items():
        g, t = compute_group_stats(raw)
        stats.groups[name] = g
        stats.tasks.update(t)
    return stats


# -- report table --------------------------------------------------------------------------


def _us(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x / 1e3:.1f}"


def _trip(p: Percentiles, *keys: str) -> str:
    return "/".join(_us(getattr(p, k)) for k in keys)


def format_table(stats: TimingStats) -> str:
    """The timing report: per group (wake-up) and per task, times in µs.

    Columns: period [ms], releases, release jitter p50/p99/max [µs], execution time
    p50/p99/max [µs], response time p99/max [µs], deadline misses, overruns and the
    skipped/late/safe releases of the overrun policy.
    """
    header = (
        "name",
        "period[ms]",
        "releases",
        "jitter p50/p99/max[us]",
        "exec p50/p99/max[us]",
        "resp p99/max[us]",
        "dl_miss",
        "overruns",
        "skip/late/safe",
    )
    rows: list[tuple[str, ...]] = []
    for g in stats.groups.values():
        items: list[tuple[str, ReleaseStats]] = [(f"[{g.name}]", g)]
        items += [(f"  {t}", stats.tasks[t]) for t in g.tasks if t in stats.tasks]
        for label, s in items:
            rows.append(
                (
                    label,
                    f"{s.period_ns / 1e6:g}",
                    str(s.releases),
                    _trip(s.jitter, "p50", "p99", "max"),
                    _trip(s.exec, "p50", "p99", "max"),
                    _trip(s.response, "p99", "max"),
                    str(s.deadline_misses),
                    str(s.overruns),
                    f"{s.skipped}/{s.late}/{s.safe}",
                )
            )
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    fmt = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    lines = [f"timing ({stats.clock} clock, base tick {stats.tick_ns / 1e6:g} ms; [group] rows = whole release)"]
    lines.append(fmt(header))
    lines.append("  ".join("-" * w for w in widths))
    lines += [fmt(r) for r in rows]
    extra = [
        f"{g.name}: {g.stale_reads} stale cross-group reads, {g.ring_underruns} ring underruns"
        for g in stats.groups.values()
        if g.stale_reads or g.ring_underruns
    ]
    if extra:
        lines.append("LET violations (a producer missed its deadline): " + "; ".join(extra))
    return "\n".join(lines)


# -- persistence ---------------------------------------------------------------------------


def _clean(obj):
    """JSON-safe copy: NaN/inf -> None, tuples -> lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def stats_to_dict(stats: TimingStats) -> dict:
    return _clean(asdict(stats))


def _pct(d: Mapping) -> Percentiles:
    return Percentiles(**{f.name: (math.nan if d[f.name] is None else d[f.name]) for f in fields(Percentiles)})


def _release_stats(cls, d: Mapping):
    kw = {}
    for f in fields(cls):
        v = d[f.name]
        if f.name in ("jitter", "exec", "response"):
            v = _pct(v)
        elif f.name == "tasks":
            v = tuple(v)
        kw[f.name] = v
    return cls(**kw)


def stats_from_dict(d: Mapping) -> TimingStats:
    return TimingStats(
        clock=d["clock"],
        tick_ns=int(d["tick_ns"]),
        groups={k: _release_stats(GroupStats, v) for k, v in d["groups"].items()},
        tasks={k: _release_stats(ReleaseStats, v) for k, v in d["tasks"].items()},
    )


def save_stats(stats: TimingStats, path: str | Path) -> None:
    """Write the statistics as JSON (times in ns, NaN as null)."""
    Path(path).write_text(json.dumps(stats_to_dict(stats), indent=2) + "\n")


def load_stats(path: str | Path) -> TimingStats:
    return stats_from_dict(json.loads(Path(path).read_text()))


_RAW_ARRAYS = ("tick", "start_ns", "end_ns", "task_start_ns", "task_end_ns", "task_status", "skipped", "late", "safe")
_RAW_OPTIONAL = ("task_fault",)  # absent in run directories written before it existed
_RAW_SCALARS = (
    "period_ticks",
    "tick_ns",
    "deadline_ns",
    "overrun_events",
    "stale_reads",
    "ring_underruns",
    "torn_retries",
    "releases_skipped",
    "releases_late",
)


def save_raw(raws: Mapping[str, GroupTimingRaw], path: str | Path) -> None:
    """Write every group's raw release arrays to one ``.npz``: keys ``<group>/<array>``.

    ``<group>/meta`` is a JSON string with the scalars and the task names.
    """
    out: dict[str, np.ndarray] = {}
    for g, raw in raws.items():
        for k in (*_RAW_ARRAYS, *_RAW_OPTIONAL):
            out[f"{g}/{k}"] = np.asarray(getattr(raw, k))
        meta = {k: int(getattr(raw, k)) for k in _RAW_SCALARS}
        meta["group"] = raw.group
        meta["tasks"] = list(raw.tasks)
        out[f"{g}/meta"] = np.array(json.dumps(meta))
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **out)
    tmp.replace(path)


def load_raw(path: str | Path) -> dict[str, GroupTimingRaw]:
    raws: dict[str, GroupTimingRaw] = {}
    with np.load(path, allow_pickle=False) as z:
        groups = sorted({k.rsplit("/", 1)[0] for k in z.files})
        for g in groups:
            meta = json.loads(str(z[f"{g}/meta"]))
            optional = {k: z[f"{g}/{k}"] for k in _RAW_OPTIONAL if f"{g}/{k}" in z.files}
            raws[g] = GroupTimingRaw(
                group=meta["group"],
                tasks=tuple(meta["tasks"]),
                **{k: meta[k] for k in _RAW_SCALARS},
                **{k: z[f"{g}/{k}"] for k in _RAW_ARRAYS},
                **optional,
            )
    return raws
