"""`rtctl bench rig`'s RSS sampler: a process that touches shared memory grows in RSS, not in
its private part; one that allocates grows in both (the soak's leak check reads the private part);
what is allocated after the run's end (the run directory's write) is a write peak, not growth."""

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
        summary = sampler.summary(t0, 0.1, time.monotonic())
        me = next(v for k, v in summary.items() if k.startswith("bench/supervisor"))
        assert me["growth_mb"] > 50, me
        assert me["private_growth_mb"] < 20, me
        private = bytearray(os.urandom(1)) * (64 * 2**20)  # private, resident
        time.sleep(0.3)
        me = next(v for k, v in sampler.summary(t0, 0.1, time.monotonic()).items() if k.startswith("bench/supervisor"))
        assert me["private_growth_mb"] > 50, me
        del private
        shared.close()
    finally:
        sampler.stop()


def test_an_allocation_after_the_run_end_is_the_write_peak_not_growth():
    sampler = _RssSampler(0.05)
    t0 = time.monotonic()
    sampler.start()
    try:
        time.sleep(0.3)
        t_end = time.monotonic()  # the run ends; the supervisor now copies its logs to write them
        time.sleep(0.05)
        copy = bytearray(os.urandom(1)) * (64 * 2**20)
        time.sleep(0.3)
        me = next(v for k, v in sampler.summary(t0, 0.1, t_end).items() if k.startswith("bench/supervisor"))
        assert abs(me["private_growth_mb"]) < 20, me
        assert me["write_peak_private_mb"] > me["private_last_mb"] + 50, me
        series = next(v for k, v in sampler.series_json(t0).items() if k.startswith("bench/supervisor"))
        assert series[-1][2] > series[0][2] + 50 and series[0][0] >= 0.0
        del copy
    finally:
        sampler.stop()
