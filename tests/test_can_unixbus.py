"""The hub-less unix-datagram bus (drivers/unixcan.py): python-can's own tools on the rig's bus,
bring-up errors, who may send, and that a dead or stuck node stalls no one.

Every bus here is a real one (sockets in a private directory), between real processes where
the behaviour is about processes.
"""

import os
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from drivers.unixcan import bus_dir, create_bus_dir, remove_bus_dir

ROOT = Path(__file__).resolve().parent.parent


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _rtctl(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "rtctl", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=_env(), cwd=ROOT)


@pytest.fixture
def bus():
    name = f"t{os.getpid()}-{time.monotonic_ns() % 10**9}"
    create_bus_dir(name)
    yield name
    remove_bus_dir(name)


def _msg(fid, data=b"\x01\x02\x03\x04\x05\x06\x07\x08"):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=time.monotonic())


def test_frames_reach_every_other_node_with_the_receivers_filters(bus):
    with can.Bus(interface="rtctl_unix", channel=bus) as a, \
            can.Bus(interface="rtctl_unix", channel=bus) as b, \
            can.Bus(interface="rtctl_unix", channel=bus, can_filters=[{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}]) as c:
        a.send(_msg(0x100))
        a.send(_msg(0x123, b"\xAA"))
        got_b = [b.recv(1.0), b.recv(1.0)]
        got_c = c.recv(1.0)
        assert [m.arbitration_id for m in got_b] == [0x100, 0x123] and bytes(got_b[1].data) == b"\xAA"
        assert got_c.arbitration_id == 0x100 and c.recv(0.1) is None  # 0x123 filtered for c
        assert a.recv(0.05) is None  # no own messages by default
        m = got_b[0]
        assert m.timestamp <= m.t_transport <= time.monotonic()  # sender call <= queued at the receiver


def test_the_bus_directory_is_private_and_a_missing_bus_is_not_up(bus):
    st = os.stat(bus_dir(bus))
    assert stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == os.getuid()
    with pytest.raises(can.CanInitializationError, match="is not up: no bus directory"):
        can.Bus(interface="rtctl_unix", channel=f"{bus}-missing")
    os.chmod(bus_dir(bus), 0o755)
    try:
        with pytest.raises(can.CanInitializationError, match="not private"):
            can.Bus(interface="rtctl_unix", channel=bus)
    finally:
        os.chmod(bus_dir(bus), 0o700)


def test_a_frame_from_a_socket_outside_the_bus_is_refused_and_counted(bus):
    with can.Bus(interface="rtctl_unix", channel=bus) as rx, can.Bus(interface="rtctl_unix", channel=bus) as tx:
        target = next(p for p in tx.peers)
        # an unbound socket of this very user, writing a well-formed datagram into the node's socket
        stranger = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        from drivers.unixcan import _HDR, _MAGIC

        stranger.sendto(_HDR.pack(_MAGIC, 0, 8, 8, 0x100, time.monotonic()) + bytes(8), target)
        stranger.close()
        # and one bound outside the bus directory
        outside = Path(f"/tmp/rtctl-outside-{os.getpid()}.sock")
        outside.unlink(missing_ok=True)
        s2 = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        s2.bind(str(outside))
        s2.sendto(_HDR.pack(_MAGIC, 0, 8, 8, 0x101, time.monotonic()) + bytes(8), target)
        s2.close()
        outside.unlink()
        tx.send(_msg(0x102))
        got = rx.recv(1.0)
        assert got.arbitration_id == 0x102 and rx.recv(0.1) is None
        assert rx.stats["rx_refused"] == 2 and rx.stats["rx_frames"] == 1


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")
def test_a_process_of_another_user_cannot_reach_the_bus(bus):
    with can.Bus(interface="rtctl_unix", channel=bus) as rx:
        target = rx._path
        code = (
            "import os, socket, sys\n"
            "os.setgid(65534); os.setuid(65534)\n"
            "s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)\n"
            f"try:\n    s.sendto(b'x' * 22, {target!r})\nexcept PermissionError:\n    sys.exit(3)\n"
            "sys.exit(0)\n"
        )
        r = subprocess.run([sys.executable, "-c", code], timeout=30)
        assert r.returncode == 3  # EACCES: the directory is 0700
        assert rx.recv(0.1) is None


def test_a_stuck_node_stalls_no_sender_and_a_dead_one_is_forgotten(bus):
    with can.Bus(interface="rtctl_unix", channel=bus) as tx, can.Bus(interface="rtctl_unix", channel=bus) as ok:
        stuck = can.Bus(interface="rtctl_unix", channel=bus)  # never reads: its queue fills
        time.sleep(0.01)
        t = time.monotonic()
        for i in range(200):
            tx.send(_msg(0x100, bytes([i % 256])))
            assert ok.recv(1.0).data[0] == i % 256  # the healthy node gets every frame, in order
        assert time.monotonic() - t < 10.0
        assert tx.stats["tx_dropped_full"] >= 150  # the stuck node's queue is full after a few
        # a node that dies without shutdown leaves its socket file behind: the sender forgets it
        child = subprocess.Popen([sys.executable, "-c",
                                  "import can, time, sys; b = can.Bus(interface='rtctl_unix', channel=sys.argv[1]); "
                                  "print('up', flush=True); time.sleep(60)", bus],
                                 stdout=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
        assert child.stdout.readline().strip() == "up"
        time.sleep(0.01)
        n_peers = len(tx.peers)
        child.kill()
        child.wait()
        tx.send(_msg(0x100))
        assert tx.stats["peers_lost"] == 1 and len(tx.peers) == n_peers - 1
        stuck.shutdown()


def test_can_logger_from_python_can_sees_the_rigs_frames(bus):
    """`python -m can.logger -i rtctl_unix -c BUS` against a clutch ECU process on the bus."""
    ecu = subprocess.Popen([sys.executable, "-m", "rtctl", "plant", "clutch", "--bus", f"unix:{bus}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
    logger = None
    try:
        assert ecu.stdout.readline().startswith("ready"), ecu.stderr.read()
        logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "rtctl_unix", "-c", bus],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
        time.sleep(4.0)
        logger.send_signal(signal.SIGINT)
        out, err = logger.communicate(timeout=30)
    finally:
        if logger is not None and logger.poll() is None:
            logger.kill()
        ecu.send_signal(signal.SIGTERM)
        ecu.communicate(timeout=30)
    lines = [ln for ln in out.splitlines() if "ID:" in ln]
    ids = {ln.split("ID:")[1].split()[0] for ln in lines}
    assert "101" in ids and "102" in ids, (out[-500:], err[-500:])  # CLUTCH_SENSORS (1 ms), CLUTCH_TORQUE (10 ms)
    assert len(lines) > 100


def test_a_bus_spec_whose_transport_is_not_up_is_one_line_exit_2(tmp_path):
    r = _rtctl("plant", "clutch", "--bus", "unix:no-such-bus-here")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert r.stderr.startswith("rtctl: error: bus unix:no-such-bus-here is not up")
    r = _rtctl("plant", "clutch", "--bus", "socketcan:vcan7")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "is not up: no network interface vcan7" in r.stderr
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = _rtctl("plant", "clutch", "--bus", f"remote:ws://127.0.0.1:{port}/")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no hub at 127.0.0.1" in r.stderr
    scen = tmp_path / "notup.toml"
    scen.write_text((ROOT / "rtctl" / "scenarios" / "rig.toml").read_text()
                    .replace('bus = "auto"', 'bus = "unix:no-such-bus-here"')
                    .replace('"specs/', f'"{ROOT}/specs/').replace('"tables/', f'"{ROOT}/tables/'))
    r = _rtctl("run", scen, "--out", tmp_path / "run")
    assert r.returncode == 2 and "bus unix:no-such-bus-here is not up" in r.stderr.strip().splitlines()[-1]


def test_bus_up_gives_the_unix_bus_without_vcan_and_bus_down_removes_it():
    name = f"up{os.getpid()}"
    up = _rtctl("bus", "up", "--name", name, "--no-vcan")
    assert up.returncode == 0, up.stderr
    assert up.stdout.strip().splitlines()[-1] == f"unix:{name}"
    assert (bus_dir(name) / "bus.json").is_file()
    try:
        assert _rtctl("bus", "status", "--name", name).returncode == 0
    finally:
        down = _rtctl("bus", "down", "--name", name)
    assert "removed" in down.stdout and not bus_dir(name).exists()
    assert _rtctl("bus", "status", "--name", name).returncode == 1


def test_a_plant_ecu_killed_mid_run_the_others_go_on_counted_and_reported(tmp_path):
    """The default rig on the unix bus; the hydrostat ECU is SIGKILLed 2.5 s into the run: the
    clutch ECU, the supervisor's groups and both DNMPC agents run to the end, the death is
    recorded (time, exit code), the verdict fails on it and the summary names it."""
    import json
    import threading

    import numpy as np

    from rtctl.rig.run import report_text, run_scenario
    from rtctl.runtime.recorder import load_run
    from rtctl.rig.scenario import default_run_path, load_scenario

    scen = load_scenario(default_run_path())
    killed = {}

    def progress(msg):
        if msg.startswith("ECU hydro: ready"):
            killed["pid"] = int(msg.rsplit("pid ", 1)[1].rstrip(")"))
        if msg.startswith("running ") and "pid" in killed:
            threading.Timer(4.0, lambda: os.kill(killed["pid"], signal.SIGKILL)).start()  # start-up takes seconds

    run = run_scenario(scen, clock="real", duration_s=8.0, run_dir=tmp_path / "kill", progress=progress)
    assert run.result.status == "completed" and "pid" in killed
    can_json = json.loads((tmp_path / "kill" / "can" / "can.json").read_text())
    ended = can_json["ended_during_run"]
    assert [(e["kind"], e["name"], e["exit_code"]) for e in ended] == [("ECU", "hydro", -signal.SIGKILL)]
    t_kill = ended[0]["t_run_s"]
    assert 0.0 < t_kill < 8.0
    d = load_run(tmp_path / "kill")
    t, p = d.signal("clutch.p[bar]")
    after = t > t_kill + 0.5
    assert after.sum() > 1000 and np.isfinite(p[after]).mean() > 0.95  # the clutch loop goes on
    th, w1 = d.signal("hydro.w1[rpm]")
    assert not np.isfinite(w1[th > t_kill + 1.0]).any()  # the hydrostat's sensors went stale (NaN), counted
    assert d.driver_health["hydro"]["counters"]["stale_reads"] > 0
    for node in ("agent1", "agent2"):
        assert json.loads((tmp_path / "kill" / "nodes" / node / "run.json").read_text())["status"] == "completed"
    text = report_text(tmp_path / "kill")
    assert "ECU hydro" in text and "ENDED DURING THE RUN" in text
    assert "[FAIL] processes: ECU hydro ended at t =" in text
