"""The campaign progress line: cases done / failed / remaining, elapsed time and ETA.

On a terminal the line is redrawn in place (``\\r``); otherwise (a log file, a CI job) a full
line is written at most every ``log_every_s`` seconds and at the end. The ETA is the
remaining cases times the mean wall time per finished case of this session (cases finish
concurrently, so this is the pool's throughput, not one case's duration).
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def format_duration(s: float) -> str:
    if s != s or s == float("inf"):
        return "?"
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


class Progress:
    def __init__(self, total: int, *, skipped: int = 0, stream: TextIO | None = None, enabled: bool = True,
                 log_every_s: float = 10.0, width: int = 24):
        self.total = total  # cases this session runs
        self.skipped = skipped  # finished earlier (--resume)
        self.done = 0
        self.failed = 0
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.log_every_s = log_every_s
        self.width = width
        self.t0 = time.monotonic()
        self._last_log = -1e9
        self._drawn = False

    def update(self, *, ok: bool | None = None) -> None:
        """Count one finished case (``ok`` True/False) or just refresh (``ok`` None)."""
        if ok is not None:
            self.done += 1
            self.failed += 0 if ok else 1
        self.render()

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        remaining = self.total - self.done
        eta = elapsed / self.done * remaining if self.done else float("nan")
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        bar = "#" * fill + "." * (self.width - fill)
        skipped = f" ({self.skipped} from earlier)" if self.skipped else ""
        return (f"[{bar}] {self.done}/{self.total} done{skipped}, {self.failed} failed, {remaining} remaining, "
                f"{format_duration(elapsed)} elapsed, ETA {format_duration(eta) if self.done else '?'}")

    def render(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K")
            self.stream.flush()
            self._drawn = True
        elif force or now - self._last_log >= self.log_every_s:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last_log = now

    def close(self, message: str = "") -> None:
        if not self.enabled:
            return
        if self.tty:
            self.render()
            self.stream.write("\n")
        else:
            self.render(force=True)
        if message:
            self.stream.write(message + "\n")
        self.stream.flush()
