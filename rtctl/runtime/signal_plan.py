"""The data-flow graph of a set of rate groups: who produces and who consumes every signal.

Data flow (identical under both clocks, hence deterministic):

- every signal has exactly one producer: a driver sensor or a task output, or — declared by a
  :class:`~rtctl.runtime.selection.SignalSelect` — several task producers of which a mode
  signal picks one at every release of the selecting group;
- inside a group a consumer sees the value produced earlier in the same release; a value
  produced by a later-listed task is the one of the previous release;
- across groups, logical execution time: release k of a group with period P (ideal tick k*P)
  publishes its outputs valid from tick (k+1)*P, its deadline; a consumer release at tick
  tau reads the newest publication valid at tau. A producer that misses its deadline leaves
  the consumer with the older value (counted as a stale read and as the producer's miss);
- every signal starts at 0.0 or at ``SchedulerConfig.initial_values[signal]``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal, Mapping, Sequence

from rtctl.runtime.config import RateGroup
from rtctl.runtime.selection import SignalSelect

__all__ = ["SignalProducer", "SignalPlan", "build_signal_plan"]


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
