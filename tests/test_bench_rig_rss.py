"""`rtctl bench rig`'s RSS sampler: a process that touches shared memory grows in RSS, not in
its private part; one that allocates grows in both (the soak's leak check reads the private part)."""

import mmap
import os
import time

from rtctl.bench.rig import _RssSampler


def test_shared_pages_grow_the_rss_but_not_the_private_part():
    sampler = _RssSampler(0.05)
    t0 = time.monotonic()
    sampler.start()
    try:
        time.sleep(0.2)
        shared = mmap.mmap(-1, 64 * 2**20, flags=mmap.MAP_SHARED)
        for off in range(0, len(shared), 4096):  # touch every page: resident, shared
            shared[off] = 1
        time.sleep(0.3)
        summary = sampler.summary(t0, 0.1)
        me = next(v for k, v in summary.items() if k.startswith("bench/supervisor"))
        assert me["growth_mb"] > 50, me
        assert me["private_growth_mb"] < 20, me
        private = bytearray(os.urandom(1)) * (64 * 2**20)  # private, resident
        time.sleep(0.3)
        me = next(v for k, v in sampler.summary(t0, 0.1).items() if k.startswith("bench/supervisor"))
        assert me["private_growth_mb"] > 50, me
        del private
        shared.close()
    finally:
        sampler.stop()
