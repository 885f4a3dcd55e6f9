"""Ctrl-C and SIGTERM in the supervisor: deferred over a drain of the recording.

A drain must not be cut in the middle (a batch half consumed, a chunk half written). Python
runs signal handlers in the main thread between bytecodes, also for a signal that arrived just
before the block, so blocking the OS signal is not enough (and other threads, e.g. BLAS
workers, would take it anyway): :func:`signals_deferred` swaps the handlers for one that only
notes the signal, restores them after the block, and raises a noted signal again to the
restored handler.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Any

__all__ = ["signals_deferred", "STOP_SIGNALS"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def signals_deferred():
    """Run the block to its end even if SIGINT/SIGTERM arrive; deliver them right after.

    Yields the list of the signals noted so far in the block (empty outside the main thread,
    where no handler runs), so a caller can see that a signal was held back."""
    if threading.current_thread() is not threading.main_thread():
        yield []  # only the main thread runs Python signal handlers
        return
    caught: list[int] = []
    old: dict[int, Any] = {}
    try:
        for s in STOP_SIGNALS:
            old[s] = signal.signal(s, lambda signum, frame: caught.append(signum))
        yield caught
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if caught:
            signal.raise_signal(caught[0])
