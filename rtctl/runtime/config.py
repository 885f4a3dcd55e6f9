"""What to run: rate groups of drivers and tasks, and how the scheduler runs them."""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from typing import Literal, Mapping, Sequence

from rtctl.runtime.driver import Driver
from rtctl.platform.clock import ticks_for_duration
from rtctl.tasks import Task

__all__ = ["RateGroup", "SchedulerConfig", "ClockKind", "is_int"]

_GROUP_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_\-]*$")

ClockKind = Literal["sim", "real"]


def is_int(x: object) -> bool:
    """An integer that is not a bool."""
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
        if not is_int(self.period_ticks) or self.period_ticks < 1:
            raise ValueError(
                f"rate group '{self.name}': period_ticks must be an integer >= 1 (a whole number of base "
                f"ticks), got {self.period_ticks!r}; convert a period with rtctl.platform.clock.ticks_for_period"
            )
        self.tasks = tuple(self.tasks)
        self.drivers = tuple(self.drivers)
        for t in self.tasks:
            if not isinstance(t, Task):
                raise ValueError(f"rate group '{self.name}': {t!r} is not a rtctl.tasks.Task")
        for d in self.drivers:
            if not isinstance(d, Driver):
                raise ValueError(f"rate group '{self.name}': {d!r} is not a rtctl.runtime.driver.Driver")
        if self.deadline_ns is not None and (not is_int(self.deadline_ns) or self.deadline_ns <= 0):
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
    ring_slots: int = 8  # minimum ring depth per producer group (see RunLayout.ring_slots)
    start_delay_ns: int = 100_000_000
    t0_ns: int | None = None  # absolute CLOCK_MONOTONIC time of tick 0 (real clock; processes sharing an epoch)
    startup_timeout_s: float = 60.0
    stop_timeout_s: float = 5.0
    start_method: Literal["fork", "spawn"] | None = None
    gc_freeze: bool = True
    record_mcap: bool = True  # write run.mcap (see rtctl.runtime.mcap_writer)
    record_interval_s: float = 0.5  # drain the logs into the recording this often

    def __post_init__(self) -> None:
        if not is_int(self.tick_ns) or self.tick_ns <= 0:
            raise ValueError(f"tick_ns must be a positive integer number of nanoseconds, got {self.tick_ns!r}")
        ticks_for_duration(self.duration_s, self.tick_ns)  # validates duration_s
        if self.clock not in ("sim", "real"):
            raise ValueError(f"clock must be 'sim' or 'real', got {self.clock!r}")
        if not is_int(self.spin_ns) or self.spin_ns < 0:
            raise ValueError(f"spin_ns must be a non-negative integer, got {self.spin_ns!r}")
        if not is_int(self.base_priority) or not 1 <= self.base_priority <= 99:
            raise ValueError(f"base_priority must be an integer in 1..99, got {self.base_priority!r}")
        for g, p in (self.priorities or {}).items():
            if not is_int(p) or not 1 <= p <= 99:
                raise ValueError(f"priority of group '{g}' must be an integer in 1..99, got {p!r}")
        if not (self.cpu_affinity is None or self.cpu_affinity == "auto" or isinstance(self.cpu_affinity, Mapping)):
            raise ValueError(f"cpu_affinity must be 'auto', None or a mapping group -> CPUs, got {self.cpu_affinity!r}")
        if self.timerslack_ns is not None and (not is_int(self.timerslack_ns) or self.timerslack_ns < 1):
            raise ValueError(f"timerslack_ns must be a positive integer or None, got {self.timerslack_ns!r}")
        if self.cpu_dma_latency_us is not None and (not is_int(self.cpu_dma_latency_us) or self.cpu_dma_latency_us < 0):
            raise ValueError(f"cpu_dma_latency_us must be a non-negative integer or None, got {self.cpu_dma_latency_us!r}")
        if not is_int(self.ring_slots) or self.ring_slots < 3:
            raise ValueError(f"ring_slots must be an integer >= 3, got {self.ring_slots!r}")
        if not is_int(self.start_delay_ns) or self.start_delay_ns < 0:
            raise ValueError(f"start_delay_ns must be a non-negative integer, got {self.start_delay_ns!r}")
        if self.t0_ns is not None and (not is_int(self.t0_ns) or self.t0_ns <= 0):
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

