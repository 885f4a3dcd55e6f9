"""Selected signals: one signal, several producer tasks, chosen at every release by a mode signal.

Each producer task keeps the signal among its outputs, which the plan publishes as the
producer's own column ``<name>.by_<task>[<unit>]``. The selecting group (default: the fastest
group that consumes the signal) reads those columns and the mode signal like any input (LET
across groups, same release within the group) and, after its tasks and before its drivers
write, sets the signal to the column of the producer the mode names, or to the declared default
for any other mode value. It also publishes ``<name>.source[1]`` (index of the producer in the
declaration, -1 for the default) and records every change of source (tick, from, to, mode
value). Tasks of the selecting group see the signal of the previous release, drivers the current
one. All values come through the LET data flow, so selections and switches are identical under
both clocks.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping, Sequence

from rtctl.runtime.config import is_int

__all__ = ["SignalSelect", "Selector"]

_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class SignalSelect:
    """One signal with several producer tasks, chosen at run time by a mode signal.

    ``producers`` maps a mode value (integer) to the task that drives ``signal`` in that
    mode; any other mode value (or a non-finite one) gives ``default``. ``group``: the rate
    group that selects (default: the fastest group consuming the signal). See the module docstring
    for the data flow.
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
            if not is_int(m):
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

class Selector:
    """The selections one group performs, on the group's value list ``cur`` (real-time safe)."""

    def __init__(self, selects: Sequence[SignalSelect], index: Mapping[str, int]):
        # per selection: (mode index, {mode value: position}, candidate indices, default, out, source index)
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
        self._names = [(sel.signal, sel.tasks) for sel in selects]
        self._source = [-2] * len(selects)  # -2: nothing selected yet
        self.switches: list[tuple[str, int, str, str, float]] = []

    @staticmethod
    def inputs(selects: Sequence[SignalSelect]) -> list[str]:
        """The signals the selections read: each mode signal and its producers' columns."""
        return [s for sel in selects for s in (sel.mode, *(sel.column(t) for t in sel.tasks))]

    def apply(self, tick: int, cur: list) -> None:
        """Set every selected signal from its mode (after the tasks, before the drivers write)."""
        for k, (mi, pos, cands, default, oi, si) in enumerate(self.selects):
            m = cur[mi]
            j = pos.get(int(m), -1) if m == m and abs(m) < 9.0e15 and m == int(m) else -1
            cur[oi] = cur[cands[j]] if j >= 0 else default
            cur[si] = float(j)
            if j != self._source[k]:
                sig, tasks = self._names[k]
                old = self._source[k]
                self.switches.append(
                    (sig, tick, "none" if old == -2 else ("default" if old < 0 else tasks[old]),
                     "default" if j < 0 else tasks[j], float(m))
                )
                self._source[k] = j

    def switch_records(self) -> list[dict]:
        """Every change of source so far, as JSON-able records."""
        return [
            {"signal": sig, "tick": tick, "from": frm, "to": to, "mode": mode} for sig, tick, frm, to, mode in self.switches
        ]
