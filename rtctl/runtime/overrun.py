"""Overrun policies: what each task of a group does in a release that is already late.

Overruns (real clock): a release still running when the next release of its group is due.
The group's loop detects it at the top of the next release (now > its ideal release time) and
applies each task's :class:`~rtctl.tasks.OverrunPolicy` to the releases that are already due:
SKIP skips them (if every task of the group is SKIP the group resumes at the next future
release), LATE runs them immediately, late, until the group has caught up, SAFE publishes
``safe_outputs()`` for them instead of running. Counts are in the timing statistics.
"""

from __future__ import annotations

from typing import Sequence

from rtctl.runtime.recorder import GroupLog
from rtctl.runtime.timing import ReleaseStatus
from rtctl.tasks import OverrunPolicy, Task

__all__ = ["RAN", "LATE", "SAFE", "SKIPPED", "OverrunModes"]

RAN = int(ReleaseStatus.RAN)
LATE = int(ReleaseStatus.LATE)
SAFE = int(ReleaseStatus.SAFE)
SKIPPED = int(ReleaseStatus.SKIPPED)
_POLICY_STATUS = {OverrunPolicy.SKIP: SKIPPED, OverrunPolicy.LATE: LATE, OverrunPolicy.SAFE: SAFE}
_COUNTER = {LATE: "late", SAFE: "safe", SKIPPED: "skipped"}


class OverrunModes:
    """Release status of every task of a group, on time (``normal``) and late (``late``)."""

    def __init__(self, tasks: Sequence[Task]):
        self.normal = [RAN] * len(tasks)
        self.late = [_POLICY_STATUS[t.overrun_policy] for t in tasks]
        self.all_skip = all(t.overrun_policy is OverrunPolicy.SKIP for t in tasks)
        self._late_counts = [(j, _COUNTER[mode]) for j, mode in enumerate(self.late)]

    def count_late(self, log: GroupLog) -> None:
        """Count one late release of the group and what each task did in it."""
        log.count("releases_late")
        for j, what in self._late_counts:
            log.count_task(what, j)

    def count_skipped(self, log: GroupLog, n: int) -> None:
        """Count ``n`` due releases the whole group skips (all tasks SKIP)."""
        log.count("releases_skipped", n)
        for j in range(len(self.late)):
            log.count_task("skipped", j, n)
