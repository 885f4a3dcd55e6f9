"""Seqlock signal rings: LET slot selection, shared memory, concurrent writer/readers."""

from __future__ import annotations

import multiprocessing as mp
import pickle
import time

import numpy as np
import pytest

from rtctl.runtime.shared_signals import ArraySpec, SharedArrays, SignalRing

SIGS = ("a.x[m]", "a.v[m/s]", "a.u[N]")


def test_initial_slot_is_valid_from_tick_zero():
    ring = SignalRing.local(SIGS, 3, [1.0, 2.0, 3.0])
    r = ring.read(0)
    assert r.valid_from_tick == 0 and not r.underrun
    np.testing.assert_array_equal(r.values, [1.0, 2.0, 3.0])


def test_read_picks_newest_slot_valid_at_tick():
    ring = SignalRing.local(SIGS, 4)
    for k in range(1, 4):  # producer with period 10: release k-1 valid from 10*k
        ring.publish(10 * k, [k, k, k])
    assert ring.read(9).valid_from_tick == 0
    assert ring.read(10).valid_from_tick == 10
    assert ring.read(19).valid_from_tick == 10
    assert ring.read(29).valid_from_tick == 20
    assert ring.read(30).valid_from_tick == 30
    assert ring.read(10**9).values.tolist() == [3.0, 3.0, 3.0]


def test_writer_never_overwrites_the_newest_slots():
    ring = SignalRing.local(SIGS, 3)
    for k in range(1, 100):
        ring.publish(k, [k, -k, 0.5 * k])
        r = ring.read(k - 1)  # the previous publication must still be there
        assert r.valid_from_tick == k - 1 and not r.underrun
        assert r.values.tolist() == [k - 1, -(k - 1), 0.5 * (k - 1)] or k == 1


def test_underrun_returns_oldest_and_flags_it():
    ring = SignalRing.local(SIGS, 3)
    for k in range(1, 10):
        ring.publish(10 * k, [k, k, k])
    r = ring.read(15)  # slots hold valid_from 70, 80, 90 only
    assert r.underrun and r.valid_from_tick == 70


def test_rejects_bad_construction():
    with pytest.raises(ValueError, match="at least 3 slots"):
        SignalRing.local(SIGS, 2)
    with pytest.raises(ValueError, match="shape"):
        SignalRing.local(SIGS, 3, [1.0, 2.0])
    with pytest.raises(ValueError, match="duplicate"):
        SignalRing.local(("a[1]", "a[1]"), 3)


def test_local_block_cannot_be_pickled():
    with pytest.raises(TypeError, match="process-local"):
        pickle.dumps(SignalRing.local(SIGS, 3))


def test_shared_ring_attach_and_pickle():
    ring = SignalRing.create_shared(SIGS, 5, [7.0, 8.0, 9.0])
    try:
        ring.publish(10, [1.0, 2.0, 3.0])
        other = SignalRing.attach(ring.name, SIGS, 5)
        assert other.read(10).values.tolist() == [1.0, 2.0, 3.0]
        assert other.read(9).values.tolist() == [7.0, 8.0, 9.0]
        again = pickle.loads(pickle.dumps(ring))  # what 'spawn' does
        assert again.read(10).valid_from_tick == 10
        other.close()
        again.close()
    finally:
        ring.close()
        ring.unlink()
        ring.unlink()  # safe twice


def test_shared_arrays_layout_is_aligned_and_zeroed():
    specs = {"a": ArraySpec((3,), "int8"), "b": ArraySpec((2, 5), "float64"), "c": ArraySpec((0, 4), "int64")}
    blk = SharedArrays.local(specs)
    assert blk["a"].tolist() == [0, 0, 0] and blk["b"].shape == (2, 5) and blk["c"].shape == (0, 4)
    assert blk["b"].ctypes.data % 64 == 0


# -- concurrency -------------------------------------------------------------------------

N_WIDE = 2048  # wide vectors make a torn copy likely if the seqlock were missing
N_PUBLISH = 20_000


def _writer(ring: SignalRing, n: int, go) -> None:
    go.wait()
    vals = np.empty(len(ring.signals))
    for k in range(1, n + 1):
        vals.fill(float(k))
        ring.publish(k, vals)


def _reader(ring: SignalRing, n: int, go, out) -> None:
    go.wait()
    torn = reads = retries = 0
    last = 0
    while last < n:
        r = ring.read(10**12)
        v, vf = r.values, r.valid_from_tick
        retries += r.retries
        reads += 1
        if not np.all(v == v[0]) or v[0] != vf:
            torn += 1
        last = max(last, vf)
    out.put((torn, reads, retries))


def _run_concurrent(name_attach: bool = False) -> list[tuple[int, int, int]]:
    ctx = mp.get_context("fork")
    sigs = tuple(f"w.s{i}[1]" for i in range(N_WIDE))
    ring = SignalRing.create_shared(sigs, 3)
    try:
        go = ctx.Event()
        out = ctx.Queue()
        reader_ring = SignalRing.attach(ring.name, sigs, 3) if name_attach else ring
        procs = [ctx.Process(target=_writer, args=(ring, N_PUBLISH, go))]
        procs += [ctx.Process(target=_reader, args=(reader_ring, N_PUBLISH, go, out)) for _ in range(2)]
        for p in procs:
            p.start()
        go.set()
        results = [out.get(timeout=60) for _ in range(2)]
        for p in procs:
            p.join(timeout=30)
            assert p.exitcode == 0
        if name_attach:
            reader_ring.close()
        return results
    finally:
        ring.close()
        ring.unlink()


def test_concurrent_writer_and_readers_never_see_a_torn_vector():
    results = _run_concurrent()
    for torn, reads, _retries in results:
        assert reads > 0
        assert torn == 0


def test_concurrent_readers_attached_by_name():
    for torn, reads, _ in _run_concurrent(name_attach=True):
        assert reads > 0 and torn == 0


def _writer_until(ring: SignalRing, stop) -> None:
    vals = np.empty(len(ring.signals))
    k = 0
    while not stop.is_set():
        k += 1
        vals.fill(float(k))
        ring.publish(k, vals)


def test_negative_control_unchecked_copies_do_tear():
    """Without the seqlock check the same kind of workload produces torn vectors: the test has teeth."""
    ctx = mp.get_context("fork")
    sigs = tuple(f"w.s{i}[1]" for i in range(16 * N_WIDE))
    ring = SignalRing.create_shared(sigs, 3)
    stop = ctx.Event()
    writer = ctx.Process(target=_writer_until, args=(ring, stop))
    writer.start()
    try:
        torn = 0
        deadline = time.monotonic() + 10.0
        while torn == 0 and time.monotonic() < deadline:
            i = int(ring._head[0])
            v = ring._floats[i].copy()  # no seq check
            torn += int(v[0] != v[-1])
        assert torn > 0
    finally:
        stop.set()
        writer.join(timeout=10)
        ring.close()
        ring.unlink()
