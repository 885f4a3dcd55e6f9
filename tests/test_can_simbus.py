"""Simulated-time CAN: wire time, arbitration by identifier, bus load (acceptance 5)."""

import random

import can
import pytest

from drivers.simbus import SimCanNetwork, exact_frame_bits, unstuffed_frame_bits, worst_case_frame_bits

BIT_US = 2.0  # 500 kbit/s


@pytest.fixture
def network():
    """Makes networks and closes them after the test (python-can warns about open buses)."""
    made = []

    def make(**kw) -> SimCanNetwork:
        made.append(SimCanNetwork(**kw))
        return made[-1]

    yield make
    for net in made:
        net.close()


def _msg(fid: int, n: int = 8, fill: int = 0x55) -> can.Message:
    return can.Message(arbitration_id=fid, data=bytes([fill] * n), is_extended_id=False)


def _received(node):
    out = []
    while (item := node.recv_stamped()) is not None:
        out.append(item)
    return out


def test_worst_case_bits_follow_the_closed_form_and_bound_every_real_frame():
    # Davis et al. 2007: 8 data bytes, 11-bit id -> 135 bits (incl. 3-bit interframe space)
    assert worst_case_frame_bits(8) == 135 and worst_case_frame_bits(0) == 55
    assert worst_case_frame_bits(8, extended=True) == 160
    for s in range(9):  # stuff bits can only add: worst >= unstuffed, by at most (g + 8s - 1) // 4
        assert worst_case_frame_bits(s) - unstuffed_frame_bits(s) == (34 + 8 * s - 1) // 4
    # a second computation: build the real bit stream (with CRC-15) and stuff it
    rng = random.Random(0)
    worst_seen = {s: 0 for s in range(9)}
    for fid in range(0x800):  # every standard id with an empty frame
        worst_seen[0] = max(worst_seen[0], exact_frame_bits(fid, b""))
    for _ in range(3000):
        s = rng.randrange(9)
        data = bytes(rng.choice([0x00, 0xFF, 0x0F, 0xF0, rng.randrange(256)]) for _ in range(s))
        b = exact_frame_bits(rng.randrange(0x800), data)
        assert unstuffed_frame_bits(s) <= b <= worst_case_frame_bits(s)
        worst_seen[s] = max(worst_seen[s], b)
    assert all(worst_seen[s] <= worst_case_frame_bits(s) for s in range(9))
    # all-zero payloads stuff heavily: close to (but, as known, not at) the bound
    assert exact_frame_bits(0x000, bytes(8)) > unstuffed_frame_bits(8) + 12


def test_frame_latency_on_an_idle_bus_equals_its_wire_time(network):
    net = network(bitrate=500_000)
    a, b = net.node("a"), net.node("b")
    for dlc in range(9):
        t0 = net.now_s
        a.send(_msg(0x123, dlc))
        net.advance_to(t0 + 0.01)
        (arrival, msg), = _received(b)
        assert msg.timestamp == pytest.approx(t0, abs=1e-12)  # the sender's stamp: when it was queued
        assert arrival - t0 == pytest.approx(worst_case_frame_bits(dlc) * BIT_US * 1e-6, abs=1e-12)
    assert _received(a) == []  # no echo to the sender
    net2 = network(bitrate=250_000, stuffing="exact")
    x, y = net2.node("x"), net2.node("y")
    m = _msg(0x555, 5, 0x3C)
    x.send(m)
    net2.advance_to(0.01)
    (arrival, _), = _received(y)
    assert arrival == pytest.approx(exact_frame_bits(0x555, bytes(m.data)) * 4e-6, abs=1e-12)


def test_simultaneous_frames_go_out_in_identifier_order(network):
    net = network()
    n1, n2, n3, rx = net.node("n1"), net.node("n2"), net.node("n3"), net.node("rx")
    net.advance_to(0.001)
    # queued at the same instant, in this program order: highest id first
    n1.send(_msg(0x300))
    n2.send(_msg(0x100, 4))
    n3.send(_msg(0x200, 2))
    net.advance_to(0.01)
    got = _received(rx)
    assert [m.arbitration_id for _, m in got] == [0x100, 0x200, 0x300]
    t = 0.001
    for (arrival, m), dlc in zip(got, (4, 2, 8)):
        t += worst_case_frame_bits(dlc) * BIT_US * 1e-6
        assert arrival == pytest.approx(t, abs=1e-12)


def test_a_low_priority_frame_waits_behind_a_busy_high_priority_stream(network):
    net = network()
    hp, lp, rx = net.node("hp"), net.node("lp"), net.node("rx")
    wire = worst_case_frame_bits(8) * BIT_US * 1e-6  # 270 us
    for _ in range(10):  # 2.7 ms of back-to-back 0x080 frames
        hp.send(_msg(0x080))
    net.advance_to(0.0001)
    lp.send(_msg(0x7F0))  # ready at 0.1 ms, loses every arbitration until the burst is over
    net.advance_to(0.01)
    got = _received(rx)
    assert [m.arbitration_id for _, m in got] == [0x080] * 10 + [0x7F0]
    arrival_lp = got[-1][0]
    assert arrival_lp == pytest.approx(10 * wire + wire, abs=1e-12)
    latency_lp = arrival_lp - 0.0001
    assert latency_lp > 10 * wire  # an idle bus would have delivered it after one wire time
    st = net.stats()
    assert st[0x7F0]["latency_max_s"] == pytest.approx(latency_lp, abs=1e-12)
    assert st[0x080]["frames"] == 10 and st[0x080]["busy_s"] == pytest.approx(10 * wire)
    assert st[0x080]["load"] == pytest.approx(10 * wire / 0.01)
    assert net.total_load() == pytest.approx(11 * wire / 0.01)


def test_a_periodic_high_priority_stream_delays_a_periodic_low_priority_one(network):
    """1 kHz 0x100 frames and a 0x700 frame every ms queued just after them: the low-priority
    frame always waits for the high-priority one (latency = both wire times), never the reverse."""
    net = network()
    a, b, rx = net.node("a"), net.node("b"), net.node("rx")
    net.add_periodic(1e-3, lambda t: a.send(_msg(0x100)))
    net.add_periodic(1e-3, lambda t: b.send(_msg(0x700, 4)), phase_s=10e-6)
    net.advance_to(0.1)
    st = net.stats()
    w8, w4 = (worst_case_frame_bits(n) * BIT_US * 1e-6 for n in (8, 4))
    assert st[0x100]["latency_max_s"] == pytest.approx(w8, abs=1e-12)
    assert st[0x700]["latency_p50_s"] == pytest.approx(w8 - 10e-6 + w4, abs=1e-12)
    assert st[0x100]["load"] == pytest.approx(100 * w8 / 0.1, rel=0.02)


def test_frames_queued_at_the_same_time_compete_even_when_queued_in_separate_calls(network):
    """advance_to(t) leaves the arbitration at exactly t for later, so a frame queued at t by a
    node that runs after the network reached t still wins over a higher id queued first."""
    net = network()
    a, b, rx = net.node("a"), net.node("b"), net.node("rx")
    net.add_periodic(1e-3, lambda t: a.send(_msg(0x400)), phase_s=1e-3)
    net.advance_to(1e-3)  # a's callback ran at 1 ms and queued 0x400
    b.send(_msg(0x010))  # queued at the same instant afterwards
    net.advance_to(1.9e-3)
    assert [m.arbitration_id for _, m in _received(rx)] == [0x010, 0x400]
    with pytest.raises(ValueError, match="cannot go back"):
        net.advance_to(1e-3)
