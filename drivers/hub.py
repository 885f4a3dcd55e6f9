"""The local CAN hub: a python-can-remote server with a ``virtual`` backend (one process).

    python -m drivers.hub [--host 127.0.0.1] [--port 0] [--port-file FILE] [--allow-non-loopback]
                          [--rt-priority P] [--cpus 0,1]

Every client gets its own python-can ``virtual`` bus on one channel, so a frame one client
sends reaches all the others, with the sender's timestamp preserved (``preserve_timestamps``)
so receivers can measure the one-way latency. The hub binds 127.0.0.1 unless told otherwise;
a non-loopback address needs ``--allow-non-loopback`` (the hub has no authentication).
Port 0 picks a free port; the chosen spec (``remote:ws://HOST:PORT/``) is printed on stdout
and written to ``--port-file``. SIGTERM / SIGINT stop it. ``--rt-priority`` runs it (every
thread: they inherit it) at SCHED_FIFO, ``--cpus`` pins it: the hub stands for bus hardware,
which other load on the machine does not slow down.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from drivers.canlink import is_loopback_host


def make_server(host: str, port: int, channel: str):
    from can_remote import RemoteServer

    return RemoteServer(host, port, interface="virtual", channel=channel, preserve_timestamps=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m drivers.hub", description="local python-can-remote CAN hub")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--port-file")
    p.add_argument("--allow-non-loopback", action="store_true")
    p.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (0: normal scheduling)")
    p.add_argument("--cpus", type=lambda s: [int(c) for c in s.split(",")], help="CPU affinity")
    args = p.parse_args(argv)
    if not is_loopback_host(args.host) and not args.allow_non_loopback:
        print(f"rtctl: error: refusing to bind the CAN hub to non-loopback address {args.host} "
              f"without --allow-non-loopback", file=sys.stderr)
        return 2
    from rtctl.platform.rt_os import apply_affinity, apply_sched_fifo, set_process_name

    set_process_name("rtctl-can-hub")
    notes = []
    if args.cpus:
        notes.append(apply_affinity(args.cpus).detail)
    if args.rt_priority:  # before any thread exists: the server's threads inherit it
        r = apply_sched_fifo(args.rt_priority)
        notes.append(r.detail)
    if notes:
        print("hub: " + "; ".join(notes), file=sys.stderr, flush=True)
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("can_remote").setLevel(logging.WARNING)
    server = make_server(args.host, args.port, f"rtctl-hub-{os.getpid()}")
    host, port = server.server_address[:2]
    spec = f"remote:ws://{host}:{port}/"
    if args.port_file:
        f = Path(args.port_file)
        tmp = f.with_name(f.name + ".tmp")
        tmp.write_text(spec + "\n")
        tmp.replace(f)
    print(spec, flush=True)

    depth = _QueueDepth(f"rtctl-hub-{os.getpid()}")
    depth.start()

    def stop(*_):
        threading.Thread(target=server.shutdown, daemon=True).start()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        server.serve_forever(poll_interval=0.2)
    finally:
        server.server_close()
        depth.stop()
        print("hub: " + depth.summary(), file=sys.stderr, flush=True)
    return 0


class _QueueDepth(threading.Thread):
    """Samples the depth of every client's queue in the hub (python-can's virtual bus keeps one
    unbounded queue per client: frames wait there until the client's sender thread forwards
    them). A queue that only grows is a client the hub cannot feed as fast as the bus fills it."""

    def __init__(self, channel: str, interval_s: float = 0.05):
        super().__init__(name="hub-queue-depth", daemon=True)
        self.channel = channel
        self.interval_s = interval_s
        self.max_depth: dict[int, int] = {}
        self.samples = 0
        self.nonzero = 0
        self._stop_ev = threading.Event()

    def run(self) -> None:
        from can.interfaces import virtual

        while not self._stop_ev.wait(self.interval_s):
            queues = list(virtual.channels.get(self.channel, ()))
            self.samples += 1
            for i, q in enumerate(queues):
                d = q.qsize()
                if d:
                    self.nonzero += 1
                self.max_depth[i] = max(self.max_depth.get(i, 0), d)

    def stop(self) -> None:
        self._stop_ev.set()

    def summary(self) -> str:
        return (f"client queue depth (sampled every {self.interval_s * 1e3:.0f} ms, {self.samples} samples): max per client "
                f"{dict(sorted(self.max_depth.items()))}, {self.nonzero} non-empty samples")


if __name__ == "__main__":
    sys.exit(main())
