"""A rate group's deadline misses as stall events, each told by how its first release woke up.

A host that holds a CPU for ``n`` ms (a vCPU the hypervisor descheduled, a kernel thread in a
non-preemptible section) makes a group that runs every release late miss ~``n`` releases, while
cyclictest, which skips the periods it overslept, counts one late wake-up. To compare like
with like, misses less than ``gap_s`` apart are one event (:func:`stall_events`), and each
event is put in one of two kinds by the largest wake-up lateness of its releases, from its
first to its last miss (start minus ideal release time, what cyclictest measures for its C
loop):

- ``"woke_late"``: a release woke more than ``wake_late_ns`` (one period, cyclictest's
  threshold) late: the CPU was not given to the group for that long (a stall that starts
  inside a release shows at the next one); the same stall makes cyclictest beside the run
  late by as much, whichever process it hits;
- ``"overran"``: every release woke in time and one ran past its deadline (its own
  computation, a higher-priority process of the rig on its CPU, or a hold shorter than a
  period).

Measured on the 2-core development VM with ftrace (sched_switch, sched_wakeup, local-timer,
IRQ and syscall events on the 1 ms chain's CPU) beside ``rtctl run`` and ``rtctl bench rig
--load``: the ``woke_late`` events were intervals of 2-7.6 ms in which no timer interrupt
reached the guest CPU at all while a user-space process of another session ran on it (the
vCPU was not running: a host stall; cyclictest's late wake-ups matched them one to one, 4 of
4 in a loaded 30 s bench), or a kernel thread (khugepaged collapsing another process's huge
pages, up to 5 ms; kdamond, 0.9 ms) that kept the CPU after the group's timer had fired: the
guest kernel is built CONFIG_PREEMPT_NONE, so an RT task woken during a long kernel path
waits for its end. The ``overran`` events were a clutch-ECU tick (SCHED_FIFO above the group
on its CPU) of up to 0.87 ms running into the group's release, or a hold shorter than a
period.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StallEvent", "stall_events"]


@dataclass(frozen=True)
class StallEvent:
    t_s: float  # ideal release time of the event's first missed release [s since t0]
    misses: int  # deadline misses in the event
    wake_lateness_us: float  # largest start - ideal release time, first to last missed release
    kind: str  # "woke_late" | "overran"


def stall_events(ideal_ns: np.ndarray, start_ns: np.ndarray, end_ns: np.ndarray, deadline_ns: int, *,
                 gap_s: float = 0.02, wake_late_ns: int | None = None) -> list[StallEvent]:
    """The events of the releases ``(ideal_ns, start_ns, end_ns)`` (ns since t0, one row per
    executed release) whose response ``end - ideal`` exceeds ``deadline_ns``; misses less than
    ``gap_s`` apart are one event. ``wake_late_ns`` (default: ``deadline_ns``) separates the kinds."""
    ideal = np.asarray(ideal_ns, dtype=np.int64)
    start = np.asarray(start_ns, dtype=np.int64)
    end = np.asarray(end_ns, dtype=np.int64)
    if not (ideal.shape == start.shape == end.shape):
        raise ValueError(f"ideal_ns, start_ns and end_ns must have one shape, got {ideal.shape}, {start.shape}, {end.shape}")
    late_ns = deadline_ns if wake_late_ns is None else wake_late_ns
    miss = np.flatnonzero(end - ideal > deadline_ns)
    events: list[StallEvent] = []
    if not miss.size:
        return events
    gap_ns = round(gap_s * 1e9)
    first = [0, *(np.flatnonzero(np.diff(ideal[miss]) > gap_ns) + 1)]
    bounds = [*first, miss.size]
    for a, b in zip(bounds[:-1], bounds[1:]):
        i, j = miss[a], miss[b - 1]
        wake = int(np.max(start[i:j + 1] - ideal[i:j + 1]))
        events.append(StallEvent(ideal[i] / 1e9, int(b - a), wake / 1e3, "woke_late" if wake > late_ns else "overran"))
    return events
