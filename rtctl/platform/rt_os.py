"""Real-time OS settings for a rate-group process, applied when the OS allows.

Features (each applied independently, each reported, none fatal):

- ``affinity``      ``sched_setaffinity`` to a CPU set
- ``mlockall``      ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through libc (no page faults later)
- ``timerslack``    ``prctl(PR_SET_TIMERSLACK, ns)`` (SCHED_FIFO threads get 0 slack anyway)
- ``sched_fifo``    ``sched_setscheduler(SCHED_FIFO, priority)``
- ``cpu_dma_latency`` held open by the supervisor: writes the PM QoS target (0 µs keeps the
  CPUs out of deep idle states, as ``cyclictest`` does) for as long as the run goes

Without root / CAP_SYS_NICE / CAP_IPC_LOCK, or in a container that forbids them, a feature
fails with ``applied=False`` and the reason. The functions here never warn: the supervisor
gathers the reports of all group processes and warns once per feature
(:func:`warn_failed_features`), and the run directory records the reports (``rt_os.json``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import platform
import struct
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

__all__ = [
    "RtOsWarning",
    "FeatureResult",
    "RtReport",
    "apply_affinity",
    "apply_mlockall",
    "apply_timerslack",
    "apply_sched_fifo",
    "CpuDmaLatency",
    "available_cpus",
    "rate_monotonic_priorities",
    "default_affinity",
    "system_info",
    "warn_failed_features",
]

_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29


class RtOsWarning(RuntimeWarning):
    """A real-time OS feature could not be applied; the run continues without it."""


@dataclass
class FeatureResult:
    """Outcome of one feature: what was asked, whether it took effect, and why not."""

    requested: object
    applied: bool
    detail: str = ""


@dataclass
class RtReport:
    """Per-feature results of one process (a rate group or the supervisor)."""

    features: dict[str, FeatureResult] = field(default_factory=dict)

    def add(self, name: str, result: FeatureResult) -> None:
        self.features[name] = result

    def failed(self) -> dict[str, FeatureResult]:
        return {k: v for k, v in self.features.items() if not v.applied}

    def as_dict(self) -> dict:
        return {k: asdict(v) for k, v in self.features.items()}


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _oserr(exc: BaseException) -> str:
    hint = ""
    if isinstance(exc, PermissionError) or getattr(exc, "errno", None) in (1, 13):
        hint = " (needs root or CAP_SYS_NICE / CAP_IPC_LOCK; containers may forbid it)"
    return f"{type(exc).__name__}: {exc}{hint}"


def available_cpus() -> tuple[int, ...]:
    """CPUs this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return tuple(sorted(os.sched_getaffinity(0)))
    return tuple(range(os.cpu_count() or 1))


def apply_affinity(cpus: Sequence[int] | None) -> FeatureResult:
    if cpus is None:
        return FeatureResult(None, True, "not requested")
    req = sorted(set(int(c) for c in cpus))
    if not hasattr(os, "sched_setaffinity"):
        return FeatureResult(req, False, "os.sched_setaffinity not available on this platform")
    try:
        os.sched_setaffinity(0, req)
        return FeatureResult(req, True, f"running on CPUs {sorted(os.sched_getaffinity(0))}")
    except OSError as exc:
        return FeatureResult(req, False, _oserr(exc))


def apply_mlockall(enable: bool = True) -> FeatureResult:
    if not enable:
        return FeatureResult(False, True, "not requested")
    try:
        libc = _libc()
        rc = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE)
    except (OSError, AttributeError) as exc:
        return FeatureResult(True, False, f"mlockall unavailable: {exc}")
    if rc != 0:
        e = ctypes.get_errno()
        return FeatureResult(True, False, _oserr(OSError(e, os.strerror(e))))
    return FeatureResult(True, True, "MCL_CURRENT|MCL_FUTURE")


def apply_timerslack(ns: int | None) -> FeatureResult:
    if ns is None:
        return FeatureResult(None, True, "not requested")
    try:
        libc = _libc()
        libc.prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
        rc = libc.prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0, 0)
    except (OSError, AttributeError) as exc:
        return FeatureResult(ns, False, f"prctl unavailable: {exc}")
    if rc != 0:
        e = ctypes.get_errno()
        return FeatureResult(ns, False, _oserr(OSError(e, os.strerror(e))))
    return FeatureResult(ns, True, f"timer slack {ns} ns")


def set_process_name(name: str) -> bool:
    """Name the calling thread (``prctl(PR_SET_NAME)``, 15 chars) so ps/top and CPU reports show it."""
    try:
        libc = _libc()
        libc.prctl.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
        return libc.prctl(15, name.encode()[:15], 0, 0, 0) == 0  # PR_SET_NAME
    except (OSError, AttributeError):
        return False


def apply_sched_fifo(priority: int | None) -> FeatureResult:
    if priority is None:
        return FeatureResult(None, True, "not requested (SCHED_OTHER)")
    if not hasattr(os, "sched_setscheduler"):
        return FeatureResult(priority, False, "os.sched_setscheduler not available on this platform")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return FeatureResult(priority, True, f"SCHED_FIFO priority {os.sched_getparam(0).sched_priority}")
    except OSError as exc:
        return FeatureResult(priority, False, _oserr(exc))


class CpuDmaLatency:
    """Hold a ``/dev/cpu_dma_latency`` PM QoS request while the context is open.

    Closing the file drops the request. ``result`` says whether it was applied.
    """

    PATH = "/dev/cpu_dma_latency"

    def __init__(self, latency_us: int | None):
        self.latency_us = latency_us
        self._fd: int | None = None
        self.result = FeatureResult(latency_us, True, "not requested")

    def __enter__(self) -> "CpuDmaLatency":
        if self.latency_us is None:
            return self
        try:
            fd = os.open(self.PATH, os.O_WRONLY)
            os.write(fd, struct.pack("i", int(self.latency_us)))
            self._fd = fd
            self.result = FeatureResult(self.latency_us, True, f"PM QoS cpu_dma_latency {self.latency_us} us held")
        except OSError as exc:
            self.result = FeatureResult(self.latency_us, False, _oserr(exc))
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def rate_monotonic_priorities(periods: Mapping[str, int], base_priority: int = 80) -> dict[str, int]:
    """Rate-monotonic SCHED_FIFO priorities: shortest period ``base_priority``, then -1 per period."""
    distinct = sorted(set(periods.values()))
    rank = {p: i for i, p in enumerate(distinct)}
    return {g: max(1, base_priority - rank[p]) for g, p in periods.items()}


def default_affinity(periods: Mapping[str, int], cpus: Sequence[int] | None = None) -> tuple[dict[str, tuple[int, ...]], tuple[int, ...] | None]:
    """Default CPU sets: the fastest group alone on the last CPU, everything else on the rest.

    Returns ``(per_group, rest)``; ``rest`` is where the supervisor should run. With one CPU
    there is nothing to separate: ``({}, None)``.
    """
    cpus = tuple(cpus) if cpus is not None else available_cpus()
    if len(cpus) < 2 or not periods:
        return {}, None
    fastest = min(periods, key=lambda g: periods[g])  # first of the fastest on ties
    own = (cpus[-1],)
    rest = tuple(cpus[:-1])
    return {g: (own if g == fastest else rest) for g in periods}, rest


def _read(path: str) -> str | None:
    try:
        return Path(path).read_text().strip()
    except OSError:
        return None


def system_info() -> dict:
    """Facts about the machine that matter for timing (recorded in ``rt_os.json``)."""
    uname = platform.uname()
    version = uname.version
    preempt = "PREEMPT_RT" if "PREEMPT_RT" in version else (
        "PREEMPT_DYNAMIC" if "PREEMPT_DYNAMIC" in version else ("PREEMPT" if "PREEMPT" in version else "unknown")
    )
    try:
        res = time.clock_getres(time.CLOCK_MONOTONIC)
    except (AttributeError, OSError):  # pragma: no cover
        res = None
    return {
        "platform": sys.platform,
        "kernel": uname.release,
        "kernel_version": version,
        "preempt_model": _read("/sys/kernel/realtime") and "PREEMPT_RT" or preempt,
        "python": sys.version.split()[0],
        "cpu_count": os.cpu_count(),
        "available_cpus": list(available_cpus()),
        "isolated_cpus": _read("/sys/devices/system/cpu/isolated"),
        "euid": os.geteuid() if hasattr(os, "geteuid") else None,
        "sched_rt_runtime_us": _read("/proc/sys/kernel/sched_rt_runtime_us"),
        "sched_rt_period_us": _read("/proc/sys/kernel/sched_rt_period_us"),
        "clock_monotonic_resolution_ns": None if res is None else int(res * 1e9),
    }


def warn_failed_features(reports: Mapping[str, RtReport], extra: Iterable[tuple[str, FeatureResult]] = ()) -> list[str]:
    """Emit one :class:`RtOsWarning` per feature that failed in any process; return the messages."""
    failed: dict[str, list[tuple[str, FeatureResult]]] = {}
    for who, rep in reports.items():
        for feat, res in rep.failed().items():
            failed.setdefault(feat, []).append((who, res))
    for feat, res in extra:
        if not res.applied:
            failed.setdefault(feat, []).append(("supervisor", res))
    messages = []
    for feat, items in failed.items():
        who = ", ".join(w for w, _ in items)
        msg = f"rtctl: {feat} not applied for {who}: {items[0][1].detail}; continuing without it (timing may suffer)"
        warnings.warn(msg, RtOsWarning, stacklevel=3)
        messages.append(msg)
    return messages
