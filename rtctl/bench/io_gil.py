"""Does a CAN I/O thread starve behind its own process's GIL? (measurement, not a test)

    python rtctl/bench/io_gil.py [--seconds S]

A sender process sends a frame every 1 ms on a unix bus. The receiving process has a link in
thread mode (:class:`drivers.canlink.CanLink`, ``io="thread"``) whose owner thread computes
pure Python without a break (a slow group's solve). The "io" hop (frame queued at the receiver
-> taken in by the I/O thread) is what the GIL costs. Measured with the interpreter's default
switch interval (5 ms) and with the one a thread-mode link sets (0.2 ms), both threads at
SCHED_OTHER and, where allowed, with the owner at SCHED_FIFO p and the I/O thread at p + 1 (the
rig's plan), all on one CPU.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

SENDER = """
import sys, time, can
b = can.Bus(interface="rtctl_unix", channel=sys.argv[1])
t = time.monotonic(); k = 0
while time.monotonic() - t < float(sys.argv[2]):
    k += 1
    b.send(can.Message(arbitration_id=0x210, data=bytes(8), is_extended_id=False, timestamp=time.monotonic()))
    time.sleep(max(0.0, t + k * 1e-3 - time.monotonic()))
b.shutdown()
"""


def measure(bus: str, seconds: float, switch_s: float, fifo: int | None) -> dict:
    import numpy as np

    from drivers.canlink import CanLink, IO_SWITCH_INTERVAL_S  # noqa: F401

    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
        except OSError as exc:
            return {"error": f"SCHED_FIFO refused: {exc}"}
    link = CanLink(f"unix:{bus}", rx_ids=[0x210], io="thread")
    link.open(timeout_s=2)
    sys.setswitchinterval(switch_s)  # after open (which would lower it)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))  # the tree holding rtctl/ and drivers/
    others = set(range(os.cpu_count() or 1)) - os.sched_getaffinity(0)
    snd = subprocess.Popen([sys.executable, "-c", SENDER, bus, str(seconds)], env=env,
                           preexec_fn=(lambda: os.sched_setaffinity(0, others)) if others else None)
    io_hops = []
    stop = time.monotonic() + seconds
    while time.monotonic() < stop:  # the owner: pure Python, no blocking call (holds the GIL)
        x = 0
        for i in range(200000):  # ~10+ ms of bytecode between polls
            x += i * i
        while True:
            item = link.poll()
            if item is None:
                break
            t_io, msg = item
            if msg.t_transport is not None:
                io_hops.append((t_io - msg.t_transport) * 1e6)
    snd.wait()
    link.close()
    if fifo:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    a = np.array(io_hops)
    return {"frames": int(a.size), "io_p50_us": float(np.percentile(a, 50)), "io_p99_us": float(np.percentile(a, 99)),
            "io_max_us": float(a.max()), "policy": link.io_policy}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0)
    args = p.parse_args(argv)
    from drivers.unixcan import create_bus_dir, remove_bus_dir

    os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    bus = f"gil-{os.getpid()}"
    create_bus_dir(bus)
    try:
        with open("/proc/loadavg") as f:
            print(f"load average {f.read().split()[:3]}; one CPU; owner computes Python without a break")
        for fifo in (None, 60):
            for sw in (5e-3, 2e-4):
                r = measure(bus, args.seconds, sw, fifo)
                what = f"owner {'SCHED_FIFO 60, I/O thread 61' if fifo else 'SCHED_OTHER'}, switch interval {sw * 1e3:g} ms"
                if "error" in r:
                    print(f"{what}: {r['error']}")
                else:
                    print(f"{what}: {r['frames']} frames, io hop (queued -> taken in) p50/p99/max "
                          f"{r['io_p50_us']:.0f}/{r['io_p99_us']:.0f}/{r['io_max_us']:.0f} us (I/O thread {r['policy']})")
    finally:
        remove_bus_dir(bus)
    return 0


if __name__ == "__main__":
    sys.exit(main())
