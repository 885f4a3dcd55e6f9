"""Bus specs and links: parsing, python-can's virtual bus, sender stamps, error frames, failures."""

import time

import can
import pytest

from drivers.canlink import CanLink, is_loopback_host, parse_bus_spec
from drivers.latency import LatencyHistogram
from rtctl.errors import ConfigError


def test_bus_specs_select_the_backend_and_bad_ones_are_named():
    assert parse_bus_spec("socketcan:can0").kind == "socketcan"
    r = parse_bus_spec("remote:ws://127.0.0.1:54701/")
    assert r.kind == "remote" and r.channel == "ws://127.0.0.1:54701/" and r.stamp_clock == "monotonic"
    assert parse_bus_spec("virtual:rig").channel == "rig"
    for bad, msg in (("vcan0", "must be socketcan"), ("socketcan:", "interface name"), ("remote:127.0.0.1", "ws://HOST:PORT"),
                     ("virtual:", "channel name"), ("pcan:1", "unknown bus kind 'pcan'")):
        with pytest.raises(ConfigError, match=msg):
            parse_bus_spec(bad)
    assert is_loopback_host("127.0.0.1") and is_loopback_host("127.5.6.7") and is_loopback_host("localhost")
    assert not is_loopback_host("0.0.0.0") and not is_loopback_host("192.0.2.1")


def test_a_virtual_bus_link_carries_the_senders_stamp_and_counts_error_frames():
    a, b = CanLink("virtual:t-links"), CanLink("virtual:t-links")
    a.open(1.0)
    b.open(1.0)
    raw = can.Bus(interface="virtual", channel="t-links")
    try:
        t_send = time.monotonic()
        assert a.send(can.Message(arbitration_id=0x101, data=b"\x01\x02\x03", is_extended_id=False))
        t_rx, m = b.wait(30.0)
        assert m.timestamp >= t_send and 0 <= t_rx - m.timestamp < 1.0  # one clock: the sender's stamp
        raw.send(can.Message(is_error_frame=True, arbitration_id=0x20000004, data=bytes(8)))
        deadline = time.monotonic() + 30.0  # gives up only then (a loaded machine delays the reader thread)
        while b.counters.error_frames == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert b.counters.error_frames == 1 and b.poll() is None  # counted, not passed on as data
    finally:
        raw.shutdown()
        a.close()
        b.close()
    assert not a.send(can.Message(arbitration_id=0x101, data=b"", is_extended_id=False))  # closed: False, no raise
    assert a.counters.tx_errors == 1
    a.close()  # twice is fine


def test_the_latency_histogram_matches_numpy_percentiles():
    import numpy as np

    rng = np.random.default_rng(0)
    x_us = np.concatenate([rng.integers(50, 1000, 5000), rng.integers(1000, 200_000, 500)])
    h = LatencyHistogram()
    for v in x_us:
        h.add(v * 1e-6)
    for q in (50, 90, 99, 99.9):
        ref = np.percentile(x_us, q, method="inverted_cdf")
        got = h.percentile_s(q) * 1e6
        assert abs(got - ref) <= max(1.0, 0.002 * ref), q  # exact below 1024 us, 0.2 % above
    assert h.max_s == pytest.approx(x_us.max() * 1e-6) and h.n == x_us.size
    assert LatencyHistogram().percentile_s(50) is None
