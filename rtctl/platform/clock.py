"""Time base of the runtime: integer base ticks, CLOCK_MONOTONIC and absolute-deadline waits.

Everything the scheduler decides is decided in integer ticks (``tick_ns`` nanoseconds each).
Seconds only appear at the boundary: the release time handed to a task is
``release_time_s(tick, tick_ns) = tick * tick_ns / 1e9``, the *ideal* release time, never a
clock reading, so the same task code sees the same ``t`` under the simulated and the real
clock.

The real clock waits on absolute deadlines of ``CLOCK_MONOTONIC``: ``clock_nanosleep`` with
``TIMER_ABSTIME`` (through libc via ctypes, because CPython's ``time`` module has no absolute
sleep) until ``spin_ns`` before the release, then a short busy spin to the exact release time.
Absolute deadlines mean the error of one wake-up never accumulates into the next.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import math
import time
from dataclasses import dataclass
from typing import Callable

__all__ = [
    "NS_PER_S",
    "monotonic_ns",
    "release_time_s",
    "ticks_for_period",
    "ticks_for_duration",
    "AbsoluteSleeper",
    "SimClock",
    "RealClock",
]

NS_PER_S = 1_000_000_000

#: CLOCK_MONOTONIC in nanoseconds (vDSO, ~20-50 ns a call). The one clock the runtime reads.
monotonic_ns: Callable[[], int] = time.monotonic_ns

_CLOCK_MONOTONIC = 1  # linux/time.h
_TIMER_ABSTIME = 1


def release_time_s(tick: int, tick_ns: int) -> float:
    """Ideal release time in seconds of base tick ``tick`` (correctly rounded ``tick*tick_ns/1e9``)."""
    return (tick * tick_ns) / NS_PER_S


def ticks_for_period(period_ns: int, tick_ns: int, *, what: str = "period") -> int:
    """Number of base ticks in ``period_ns``; ``ValueError`` if it is not a positive integer multiple.

    Use this when a period comes from a scenario in physical units:
    ``ticks_for_period(10_000_000, 1_000_000) == 10``.
    """
    if isinstance(period_ns, bool) or not isinstance(period_ns, int):
        raise ValueError(f"{what} must be an integer number of nanoseconds, got {period_ns!r}")
    if isinstance(tick_ns, bool) or not isinstance(tick_ns, int) or tick_ns <= 0:
        raise ValueError(f"base tick must be a positive integer number of nanoseconds, got {tick_ns!r}")
    if period_ns <= 0 or period_ns % tick_ns:
        raise ValueError(
            f"{what} {period_ns} ns ({period_ns / 1e6:g} ms) is not a positive integer multiple of "
            f"the base tick {tick_ns} ns ({tick_ns / 1e6:g} ms)"
        )
    return period_ns // tick_ns


def ticks_for_duration(duration_s: float, tick_ns: int) -> int:
    """Number of whole base ticks in a run of ``duration_s`` seconds (rounded to the nearest tick)."""
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a positive finite number of seconds, got {duration_s!r}")
    n = round(duration_s * NS_PER_S / tick_ns)
    if n < 1:
        raise ValueError(f"duration_s={duration_s} is shorter than one base tick ({tick_ns} ns)")
    return int(n)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_clock_nanosleep():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.clock_nanosleep
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    return fn


class AbsoluteSleeper:
    """Sleep until an absolute ``CLOCK_MONOTONIC`` time, then busy-spin to it exactly.

    ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` when libc provides it (Linux), else
    ``time.sleep`` on the remaining relative time (drift still does not accumulate, because
    every target is absolute). Real-time safe after construction (no allocation in ``wait``
    apart from Python ints).
    """

    def __init__(self, spin_ns: int = 100_000, *, use_clock_nanosleep: bool = True):
        if isinstance(spin_ns, bool) or not isinstance(spin_ns, int) or spin_ns < 0:
            raise ValueError(f"spin_ns must be a non-negative integer, got {spin_ns!r}")
        self.spin_ns = spin_ns
        self._cns = _load_clock_nanosleep() if use_clock_nanosleep else None
        self._ts = _Timespec()
        self._ts_ref = ctypes.byref(self._ts)

    @property
    def method(self) -> str:
        """``"clock_nanosleep"`` or ``"time.sleep"``: what :meth:`sleep_until` uses."""
        return "clock_nanosleep" if self._cns is not None else "time.sleep"

    def sleep_until(self, target_ns: int) -> None:
        """Block (no spin) until ``monotonic_ns() >= target_ns`` as far as the OS timer allows."""
        if self._cns is not None:
            ts = self._ts
            ts.tv_sec, ts.tv_nsec = divmod(target_ns, NS_PER_S)
            while True:
                rc = self._cns(_CLOCK_MONOTONIC, _TIMER_ABSTIME, self._ts_ref, None)
                if rc != errno.EINTR:
                    return
        else:
            while True:
                rem = target_ns - monotonic_ns()
                if rem <= 0:
                    return
                time.sleep(rem / NS_PER_S)

    def wait_until(self, target_ns: int) -> int:
        """Sleep until ``spin_ns`` before ``target_ns``, spin to it; return the wake-up time [ns]."""
        now = monotonic_ns()
        if target_ns - now > self.spin_ns:
            self.sleep_until(target_ns - self.spin_ns)
        now = monotonic_ns()
        while now < target_ns:
            now = monotonic_ns()
        return now


@dataclass(frozen=True)
class SimClock:
    """The simulated clock: virtual time equals the ideal release time.

    Waiting is free and exact, so release jitter is 0 by construction; execution time is still
    measured with ``perf_counter_ns`` and laid on top of the virtual release time.
    """

    tick_ns: int

    kind = "sim"

    def release_ns(self, tick: int) -> int:
        """Release time [ns since t0] of base tick ``tick``."""
        return tick * self.tick_ns


@dataclass(frozen=True)
class RealClock:
    """The real clock: release ``tick`` happens at ``t0_ns + tick * tick_ns`` on CLOCK_MONOTONIC.

    ``t0_ns`` is common to every rate-group process of a run, so releases of different groups
    line up on the same base ticks.
    """

    tick_ns: int
    t0_ns: int

    kind = "real"

    def release_ns(self, tick: int) -> int:
        """Absolute CLOCK_MONOTONIC time [ns] of base tick ``tick``."""
        return self.t0_ns + tick * self.tick_ns
