"""Waiting for what a run shows, not for a fixed time (tests of real-clock runs and signals).

A loaded machine delays a run's start-up by seconds; a fixed sleep then acts too early or too
late. These helpers wait for an observable state with a generous deadline (the deadline is
only the point where the test gives up) and say in the failure what they waited for:

* :class:`LineReader` — a process's text stream read by a thread (the pipe never fills),
  with :meth:`LineReader.wait_for` a line that matches;
* :func:`recorded_until` / :func:`wait_recorded` — how far a run's ``run.mcap`` has got, in
  the run's own time base (``t_s`` from the run's t0), optionally for one signal's finite values.
"""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from rtctl.runtime.mcap_reader import load_recording

DEADLINE_S = 120.0  # where a wait gives up: far beyond what a run needs even at load 4 on 2 cores


class LineReader:
    """Reads ``stream`` line by line in a daemon thread; ``lines`` holds what arrived so far."""

    def __init__(self, stream, name: str = "stderr"):
        self.name = name
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in iter(stream.readline, ""):
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def wait_for(self, match: Callable[[str], bool], what: str, timeout_s: float = DEADLINE_S) -> str:
        """The first line (so far or to come) for which ``match`` is true."""
        t_end = time.monotonic() + timeout_s
        seen = 0
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    if match(line):
                        return line
                seen = len(self.lines)
                if self._closed:
                    raise AssertionError(f"{self.name} closed before {what}; it said:\n{self.text()[-3000:]}")
                left = t_end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no {what} on {self.name} within {timeout_s:g} s; it said:\n{self.text()[-3000:]}")
                self._cond.wait(min(left, 1.0))

    def join(self, timeout_s: float = DEADLINE_S) -> str:
        """Everything read, once the stream closed (the process ended)."""
        self._thread.join(timeout_s)
        return self.text()

    def text(self) -> str:
        return "".join(self.lines)


def recorded_until(mcap: Path, signal: str | None = None) -> float | None:
    """Run time [s] of the last recorded row (of a finite ``signal`` value when given) in the
    completed chunks of ``mcap``; None while nothing is readable."""
    try:
        rec = load_recording(mcap)
    except (ValueError, OSError):
        return None
    if signal is None:
        return rec.end_s
    try:
        t, y = rec.signal(signal)
    except KeyError:
        return None
    ok = np.isfinite(y)
    return float(t[ok][-1]) if ok.any() else None


def wait_recorded(mcap: Path, t_s: float, *, signal: str | None = None, proc: subprocess.Popen | None = None,
                  timeout_s: float = DEADLINE_S, poll_s: float = 0.2) -> float:
    """Wait until ``mcap`` has recorded up to run time ``t_s`` (of finite ``signal`` values when
    given); returns the time reached. Fails when ``proc`` ends first or the deadline passes."""
    what = f"{signal} finite" if signal else "rows"
    t_end = time.monotonic() + timeout_s
    got = None
    while time.monotonic() < t_end:
        got = recorded_until(mcap, signal)
        if got is not None and got >= t_s:
            return got
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the run ended (exit {proc.returncode}) before {mcap} recorded {what} up to t = {t_s:g} s "
                                 f"(got t = {got})")
        time.sleep(poll_s)
    raise AssertionError(f"{mcap} did not record {what} up to run time t = {t_s:g} s within {timeout_s:g} s (got t = {got})")
