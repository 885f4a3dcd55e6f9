"""The SocketCAN path without kernel CAN (acceptance 4).

This kernel has no AF_CAN, so the tests use python-can's own SocketCAN code with only the
kernel replaced: ``find_available_interfaces`` parses the ``ip -json link`` output a kernel with
vcan0 gives (its subprocess call is fed that output), and python-can's ``SocketcanBus`` runs
unchanged (its ``struct can_frame`` packing, ``capture_message`` with SO_TIMESTAMPNS receive
stamps, select-based receive) over AF_UNIX SOCK_SEQPACKET sockets that a small relay connects
like a vcan device does (every frame written by one socket is delivered to all the others).
On a kernel with vcan0, `rtctl bus up` selects it (see the first test) and every CAN test
that uses "auto" runs over it.
"""

import json
import os
import select
import socket
import threading

import can
import numpy as np
import pytest
from can.interfaces.socketcan import socketcan as sc
from can.interfaces.socketcan import utils as sc_utils

from drivers import busup
from drivers.canlink import CanLink, parse_bus_spec

IP_LINK_WITH_VCAN0 = json.dumps([
    {"ifindex": 1, "ifname": "lo", "flags": ["LOOPBACK", "UP"], "link_type": "loopback"},
    {"ifindex": 2, "ifname": "eth0", "flags": ["UP"], "link_type": "ether"},
    {"ifindex": 5, "ifname": "vcan0", "flags": ["NOARP", "UP", "LOWER_UP"], "mtu": 72, "link_type": "can"},
])


class SoftVcan:
    """A vcan device in user space: socket pairs whose kernel-side ends a thread relays."""

    def __init__(self):
        self.kernel_ends: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def create_socket(self) -> socket.socket:
        user, kernel = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        kernel.setblocking(False)
        self.kernel_ends.append(kernel)
        return user

    def _relay(self):
        while not self._stop.is_set():
            ends = list(self.kernel_ends)
            if not ends:
                self._stop.wait(0.01)
                continue
            ready, _, _ = select.select(ends, [], [], 0.02)
            for src in ready:
                try:
                    frame = src.recv(72)
                except OSError:
                    continue
                if not frame:
                    self.kernel_ends.remove(src)
                    continue
                for dst in list(self.kernel_ends):  # not the snapshot: a socket made during select() gets it too
                    if dst is not src:
                        try:
                            dst.send(frame)
                        except OSError:
                            pass

    def close(self):
        self._stop.set()
        self._thread.join(timeout=1)
        for k in self.kernel_ends:
            k.close()


@pytest.fixture
def soft_vcan(monkeypatch):
    v = SoftVcan()
    monkeypatch.setattr(sc, "create_socket", v.create_socket)
    monkeypatch.setattr(sc, "bind_socket", lambda sock, channel="can0": None)
    yield v
    v.close()


def test_vcan0_is_detected_with_python_cans_own_interface_list_and_selected(monkeypatch):
    calls = []

    def fake_check_output(cmd, text=True):
        calls.append(cmd)
        return IP_LINK_WITH_VCAN0

    monkeypatch.setattr(sc_utils.subprocess, "check_output", fake_check_output)
    monkeypatch.setattr(sc_utils.sys, "platform", "linux")
    assert busup.socketcan_interfaces() == ["vcan0"]
    assert calls == [["ip", "-json", "link", "list", "up"]]

    def no_hub(**kw):
        raise AssertionError("a hub must not be started when vcan0 exists")

    monkeypatch.setattr(busup, "start_hub", no_hub)
    h = busup.bus_up()
    assert h.spec == "socketcan:vcan0" and h.kind == "socketcan" and h.created_vcan is None
    assert h.stop() == "nothing to stop"  # an existing vcan0 is not ours to delete


def test_without_vcan0_the_unix_bus_is_used_and_the_hub_when_asked(monkeypatch):
    monkeypatch.setattr(sc_utils.subprocess, "check_output", lambda cmd, text=True: json.dumps([]))
    monkeypatch.setattr(busup, "try_create_vcan", lambda name: (False, "no vcan module"))
    started = {}
    monkeypatch.setattr(busup, "start_hub", lambda **kw: started.update(kw) or busup.BusHandle("remote:ws://127.0.0.1:1/", "hub"))
    h = busup.bus_up(name=f"sc{os.getpid()}")
    try:
        assert h.kind == "unix" and h.spec == f"unix:sc{os.getpid()}" and "no vcan0 (no vcan module)" in h.note
        assert h.alive() and not started
    finally:
        assert "removed" in h.stop() and not h.alive()
    h = busup.bus_up(transport="hub")
    assert h.kind == "hub" and started["host"] == "127.0.0.1"


def test_the_socketcan_spec_opens_python_cans_socketcan_bus(soft_vcan):
    spec = parse_bus_spec("socketcan:vcan0")
    assert spec.kind == "socketcan" and spec.stamp_clock == "realtime"
    a, b = CanLink(spec), CanLink(spec)
    a.open(timeout_s=2)
    b.open(timeout_s=2)
    try:
        assert type(a._bus).__name__ == "SocketcanBus"
        sent = [can.Message(arbitration_id=0x101 + i, data=bytes(range(i, i + 8)), is_extended_id=False) for i in range(5)]
        for m in sent:
            assert a.send(m)
        got = [b.wait(30.0) for _ in sent]  # a deadline only: a loaded machine delays the soft vcan's thread
        assert all(g is not None for g in got), f"{sum(g is None for g in got)} of 5 frames not received within 30 s"
        assert [m.arbitration_id for _, m in got] == [m.arbitration_id for m in sent]
        assert [bytes(m.data) for _, m in got] == [bytes(m.data) for m in sent]
        # SO_TIMESTAMPNS receive stamps (CLOCK_REALTIME), taken before the application saw the frame and
        # on its clock: at most the 30 s wait apart (CLOCK_MONOTONIC would be decades off)
        assert all(0 <= t_rx - m.timestamp < 30.0 for t_rx, m in got), [t_rx - m.timestamp for t_rx, m in got]
    finally:
        a.close()
        b.close()


def test_the_can_driver_and_a_plant_ecu_run_in_lockstep_over_socketcan(soft_vcan):
    """Driver <-> ECU over python-can's SocketcanBus equals the in-process driver with DBC quantisation."""
    from drivers.can_driver import CanDriver
    from plants.registry import plant_frames
    from drivers.inprocess import InProcessPlantDriver
    from plants.ecu import PlantEcu, run_lockstep
    from plants.msd import MSDDiscrete

    plant = MSDDiscrete()
    frames = plant_frames("msd_discrete", plant.inputs, plant.outputs, 0.01)
    ecu = PlantEcu("msd", MSDDiscrete(), frames, 0.01)
    ecu_link = CanLink("socketcan:vcan0")
    ecu_link.open(timeout_s=2)
    stop = threading.Event()
    th = threading.Thread(target=run_lockstep, args=(ecu, ecu_link, stop), daemon=True)
    th.start()
    drv = CanDriver("msd", frames, sensors=plant.outputs, actuators=("msd.u[N]",), period_s=0.01,
                    bus="socketcan:vcan0", held_inputs={"msd.n[mm]": 0.05}, mode="lockstep", startup_timeout_s=5)
    ref = InProcessPlantDriver("ref", MSDDiscrete(), 0.01, held_inputs={"msd.n[mm]": 0.05}, frames=frames)
    try:
        drv.configure()
        ref.configure()
        ys, yr = [], []
        for k in range(60):
            t = k * 0.01
            y, r = drv.read(t)["msd.y[mm]"], ref.read(t)["msd.y[mm]"]
            ys.append(y)
            yr.append(r)
            u = 0.3 * np.sin(0.2 * k) + 0.123456
            drv.write(t, {"msd.u[N]": u})
            ref.write(t, {"msd.u[N]": u})
        h = drv.health()
    finally:
        drv.shutdown()
        stop.set()
        th.join(timeout=2)
        ecu_link.close()
    assert np.array_equal(ys, yr) and np.ptp(ys) > 0.1
    assert h.counters["frames_accepted"] == 60 and h.ok
    assert h.details["latency_kind"].startswith("kernel receive stamp")
