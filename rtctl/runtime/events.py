"""What a run's recording is made of: new release rows of each group and the events in them.

The supervisor (not a rate group) turns the release logs into a recording while the run goes:

- :class:`LogDrain` copies the rows each group published since the previous call out of its
  :class:`~rtctl.runtime.recorder.GroupLog` (shared memory under the real clock). A group
  publishes a row by bumping its row counter after writing it, so a drain never sees a
  half-written row and never makes a group wait.
- :class:`EventDeriver` finds the events in those rows (vectorised over the batch; Python only
  runs per event):

  ``mode``     a mode output of a task (``Task.mode_outputs``) or a driver changed value
               (the first row of a run gives each mode's initial value, ``from`` = None);
  ``fault``    a task's ``release_fault`` was non-zero (:class:`~rtctl.tasks.FaultCode` and
               the :class:`~rtctl.tasks.FaultAction` the fault policy took);
  ``overrun``  a task (or, when no task did, the group's driver/publication work) overran
               (end after the next release) or missed its deadline (response > deadline),
               with the task's ``context_outputs`` at that release;
  ``policy``   an overrun-policy action: a task's release run late, replaced by its safe
               outputs or skipped, or releases of the whole group skipped (a gap in ticks).

Times: ``tick`` is the base tick of the release, ``t_s`` its ideal time; ``*_ns`` are
nanoseconds from the run's t0 (see :mod:`rtctl.runtime.timing` for the definitions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from rtctl.runtime.recorder import GroupLog
from rtctl.runtime.timing import ReleaseStatus
from rtctl.signals import parse_signal
from rtctl.tasks import FaultAction, FaultCode

__all__ = [
    "SignalInfo",
    "GroupInfo",
    "RecordingPlan",
    "ReleaseBatch",
    "LogDrain",
    "EventDeriver",
    "STATUS_NAMES",
    "FAULT_NAMES",
    "ACTION_NAMES",
    "json_number",
]

STATUS_NAMES = {int(s): s.name.lower() for s in ReleaseStatus}
FAULT_NAMES = {int(c): c.name.lower() for c in FaultCode}
ACTION_NAMES = {int(a): a.name.lower() for a in FaultAction}


def json_number(v: float) -> float | int | None:
    """A float for JSON: integers stay exact floats, non-finite values become None."""
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class SignalInfo:
    """One recorded signal: unit, producing group and producer, and its observability role."""

    name: str  # full name with unit, "msd.y[mm]"
    unit: str
    group: str
    producer_kind: str  # "driver" | "task" | "select"
    producer: str
    mode: bool = False
    context: bool = False


@dataclass(frozen=True)
class GroupInfo:
    """Column layout of one group's release log plus what the recorder needs about it."""

    name: str
    period_ticks: int
    tick_ns: int
    deadline_ns: int
    tasks: tuple[str, ...]
    signals: tuple[str, ...]  # log value columns, in order
    modes: tuple[tuple[int, str, str], ...] = ()  # (column, signal, producer)
    contexts: tuple[tuple[tuple[str, int], ...], ...] = ()  # per task: ((signal, column), ...)

    @property
    def period_ns(self) -> int:
        return self.period_ticks * self.tick_ns


@dataclass
class RecordingPlan:
    """Everything a recording sink needs before the first row (built by the scheduler)."""

    clock: str
    tick_ns: int
    groups: dict[str, GroupInfo]
    signals: dict[str, SignalInfo]
    run_meta: dict  # run.json content at the start (status "running")
    metadata: dict[str, Any] = field(default_factory=dict)  # scenario, task metadata, ...
    epoch_unix_ns: int = 0  # wall-clock time of t0 (set by the scheduler when t0 is known)


@dataclass
class ReleaseBatch:
    """Rows ``first_row .. first_row + n - 1`` of one group's release log (copies)."""

    group: str
    first_row: int
    tick: np.ndarray
    start_ns: np.ndarray
    end_ns: np.ndarray
    task_start_ns: np.ndarray
    task_end_ns: np.ndarray
    task_status: np.ndarray
    task_fault: np.ndarray
    values: np.ndarray  # (n, n_signals) float64

    def __len__(self) -> int:
        return int(self.tick.shape[0])


class LogDrain:
    """Copies newly published rows out of the group logs (never writes to them)."""

    def __init__(self, logs: Mapping[str, GroupLog]):
        self.logs = dict(logs)
        self.cursor = {g: 0 for g in self.logs}

    def take(self) -> list[ReleaseBatch]:
        out = []
        for g, log in self.logs.items():
            a = self.cursor[g]
            b = min(log.rows, log.capacity)
            if b <= a:
                continue
            out.append(
                ReleaseBatch(
                    group=g,
                    first_row=a,
                    tick=log.tick[a:b].copy(),
                    start_ns=log.start_ns[a:b].copy(),
                    end_ns=log.end_ns[a:b].copy(),
                    task_start_ns=log.task_start_ns[a:b].copy(),
                    task_end_ns=log.task_end_ns[a:b].copy(),
                    task_status=log.task_status[a:b].copy(),
                    task_fault=log.task_fault[a:b].copy(),
                    values=log.values[a:b].copy(),
                )
            )
            self.cursor[g] = b
        return out


def build_group_infos(
    groups: Sequence[Any],
    produced: Mapping[str, Sequence[str]],
    tick_ns: int,
    deadlines: Mapping[str, int],
    columns: Mapping[tuple[str, str], str] = {},
    selects: Mapping[str, Sequence[Any]] = {},
) -> tuple[dict[str, GroupInfo], dict[str, SignalInfo]]:
    """Group layouts and signal roles from rate groups (``RateGroup``) and the signal plan.

    ``columns[(task, output)]`` is the column a task output is published under (a producer
    column of a selected signal) and ``selects[group]`` the selections (``SignalSelect``) a
    group performs: each selection's source index (``<signal>.source[1]``) is a mode of the
    group, so every switch of producer is a mode event in the recording.
    """
    infos: dict[str, GroupInfo] = {}
    signals: dict[str, SignalInfo] = {}
    for g in groups:
        cols = tuple(produced[g.name])
        col = {s: i for i, s in enumerate(cols)}
        producer: dict[str, tuple[str, str]] = {}
        modes: dict[str, str] = {}
        ctx_all: set[str] = set()
        for d in g.drivers:
            for s in d.sensors:
                producer[s] = ("driver", d.name)
            for s in getattr(d, "mode_outputs", ()):
                if s not in d.sensors:
                    raise ValueError(f"driver '{d.name}': mode_outputs names '{s}', which is not one of its sensors")
                modes[s] = d.name
        contexts = []
        for t in g.tasks:
            for kind, sigs in (("mode_outputs", t.mode_outputs), ("context_outputs", t.context_outputs)):
                bad = [s for s in sigs if s not in t.outputs]
                if bad:  # checked by Task.__init__ too, but a subclass may set the attribute later
                    raise ValueError(f"task '{t.name}': {kind} names '{bad[0]}', which is not one of its outputs")

            def column(s: str, t=t) -> str:
                return columns.get((t.name, s), s)

            for s in t.outputs:
                producer[column(s)] = ("task", t.name)
            for s in t.mode_outputs:
                modes[column(s)] = t.name
            contexts.append(tuple((column(s), col[column(s)]) for s in t.context_outputs))
            ctx_all.update(column(s) for s in t.context_outputs)
        for sel in selects.get(g.name, ()):
            producer[sel.signal] = ("select", sel.signal)
            producer[sel.source_signal] = ("select", sel.signal)
            modes[sel.source_signal] = f"select {sel.signal}"
        infos[g.name] = GroupInfo(
            name=g.name,
            period_ticks=g.period_ticks,
            tick_ns=tick_ns,
            deadline_ns=deadlines[g.name],
            tasks=tuple(t.name for t in g.tasks),
            signals=cols,
            modes=tuple((col[s], s, modes[s]) for s in cols if s in modes),
            contexts=tuple(contexts),
        )
        for s in cols:
            kind, name = producer[s]
            signals[s] = SignalInfo(s, parse_signal(s).unit, g.name, kind, name, s in modes, s in ctx_all)
    return infos, signals


def _num(v: float) -> float | int | None:
    """Mode values are integers in intent: record 2.0 as 2; non-finite as None."""
    if not math.isfinite(v):
        return None
    return int(v) if float(v).is_integer() else v


class EventDeriver:
    """Finds the events of each batch; keeps the last row of every group between batches."""

    def __init__(self, groups: Mapping[str, GroupInfo]):
        self.groups = dict(groups)
        self._last_tick: dict[str, int | None] = {g: None for g in self.groups}
        self._last_mode: dict[str, np.ndarray | None] = {g: None for g in self.groups}

    def derive(self, batch: ReleaseBatch) -> list[dict]:
        """Events of ``batch`` in row order (dicts with a ``"kind"`` key, JSON-able)."""
        info = self.groups[batch.group]
        n = len(batch)
        if n == 0:
            return []
        ev: list[tuple[int, int, dict]] = []  # (row, order, event) for a stable sort
        tick = batch.tick.astype(np.int64)
        t_s = tick * info.tick_ns / 1e9
        ideal = tick * info.tick_ns
        nxt = ideal + info.period_ns

        def base(i: int) -> dict:
            return {"t_s": float(t_s[i]), "tick": int(tick[i]), "group": info.name}

        # whole-group skipped releases: gaps in the tick sequence
        prev = self._last_tick[batch.group]
        ticks_with_prev = tick if prev is None else np.concatenate(([prev], tick))
        gaps = np.diff(ticks_with_prev) // info.period_ticks - 1
        off = 0 if prev is None else 1
        for k in np.flatnonzero(gaps > 0):
            i = int(k) + 1 - off
            e = base(i)
            e.update(kind="policy", task=None, action="group_skipped", releases=int(gaps[k]))
            ev.append((i, 0, e))
        self._last_tick[batch.group] = int(tick[-1])

        # mode switches
        if info.modes:
            cols = [c for c, _, _ in info.modes]
            vals = batch.values[:, cols]
            last = self._last_mode[batch.group]
            with_prev = vals if last is None else np.vstack((last[None, :], vals))
            changed = ~((with_prev[1:] == with_prev[:-1]) | (np.isnan(with_prev[1:]) & np.isnan(with_prev[:-1])))
            shift = 1 if last is None else 0  # batch row of with_prev[r + 1]
            if last is None:  # initial values
                for m, (c, sig, prod) in enumerate(info.modes):
                    e = base(0)
                    e.update(kind="mode", signal=sig, producer=prod, **{"from": None, "to": _num(float(vals[0, m]))})
                    ev.append((0, 1, e))
            for r, m in zip(*np.nonzero(changed)):
                r, m = int(r), int(m)
                i = r + shift
                c, sig, prod = info.modes[m]
                e = base(i)
                e.update(kind="mode", signal=sig, producer=prod,
                         **{"from": _num(float(with_prev[r, m])), "to": _num(float(with_prev[r + 1, m]))})
                ev.append((i, 1, e))
            self._last_mode[batch.group] = vals[-1].copy()

        m_tasks = len(info.tasks)
        if m_tasks:
            status = batch.task_status
            ts = batch.task_start_ns.astype(np.int64)
            te = batch.task_end_ns.astype(np.int64)
            published = status != int(ReleaseStatus.SKIPPED)
            resp = te - ideal[:, None]
            t_over = (te > nxt[:, None]) & published
            t_miss = (resp > info.deadline_ns) & published
            # faults
            for i, j in zip(*np.nonzero(batch.task_fault)):
                v = int(batch.task_fault[i, j])
                e = base(int(i))
                e.update(kind="fault", task=info.tasks[j], fault=FAULT_NAMES.get(v & 0xF, str(v & 0xF)),
                         action=ACTION_NAMES.get((v >> 4) & 0x3, str((v >> 4) & 0x3)))
                ev.append((int(i), 2, e))
            # overrun-policy actions of single tasks
            for i, j in zip(*np.nonzero(status != int(ReleaseStatus.RAN))):
                e = base(int(i))
                e.update(kind="policy", task=info.tasks[j], action=STATUS_NAMES[int(status[i, j])], releases=1)
                ev.append((int(i), 3, e))
            # overruns / deadline misses with context
            for i, j in zip(*np.nonzero(t_over | t_miss)):
                i, j = int(i), int(j)
                e = base(i)
                e.update(
                    kind="overrun", task=info.tasks[j], overrun=bool(t_over[i, j]), deadline_miss=bool(t_miss[i, j]),
                    status=STATUS_NAMES[int(status[i, j])], exec_ns=int(te[i, j] - ts[i, j]), response_ns=int(resp[i, j]),
                    deadline_ns=int(info.deadline_ns),
                    context={s: json_number(float(batch.values[i, c])) for s, c in info.contexts[j]},
                )
                ev.append((i, 4, e))
            task_late = (t_over | t_miss).any(axis=1)
        else:
            task_late = np.zeros(n, dtype=bool)
        g_end = batch.end_ns.astype(np.int64)
        g_over = g_end > nxt
        g_miss = (g_end - ideal) > info.deadline_ns
        for i in np.flatnonzero((g_over | g_miss) & ~task_late):
            i = int(i)
            e = base(i)
            e.update(
                kind="overrun", task=None, overrun=bool(g_over[i]), deadline_miss=bool(g_miss[i]), status="ran",
                exec_ns=int(g_end[i] - batch.start_ns[i]), response_ns=int(g_end[i] - ideal[i]),
                deadline_ns=int(info.deadline_ns), context={},
            )
            ev.append((i, 4, e))
        ev.sort(key=lambda x: (x[0], x[1]))
        return [e for _, _, e in ev]
