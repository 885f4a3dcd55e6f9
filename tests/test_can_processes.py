"""CAN with real processes over a local python-can-remote hub (127.0.0.1 only).

Acceptance 1 (lockstep over the hub == in-process with the same DBC quantisation), the
process faults of acceptance 3 (a plant process killed mid-run, the hub stopped and restarted,
Ctrl-C), bus bring-up, and acceptance 6: every process a test starts is stopped by it, checked
by the ``no_leftovers`` fixture even when the test fails.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import tomllib

from rtctl.rig.run import report_text, run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.rig.scenario import default_scenario_path, parse_scenario
from waiting import LineReader, wait_recorded

ROOT = Path(__file__).resolve().parent.parent
RIG = ROOT / "rtctl" / "scenarios" / "can_msd_rig.toml"


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _rtctl(*args, timeout=120, **kw):
    return subprocess.run([sys.executable, "-m", "rtctl", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=_env(), cwd=ROOT, **kw)


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def _infrastructure(p: psutil.Process) -> bool:
    """multiprocessing's resource tracker: one per interpreter, started by the first shared memory."""
    try:
        return any("resource_tracker" in a for a in p.cmdline())
    except psutil.Error:
        return True


@pytest.fixture
def no_leftovers():
    """Fails the test if a process it started is still alive afterwards (and kills it)."""
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    extra: list[int] = []  # pids started detached (not our children), registered by the test
    yield extra

    def left_running():
        left = [p for p in me.children(recursive=True) if p.pid not in before and _alive(p.pid) and not _infrastructure(p)]
        return left + [psutil.Process(pid) for pid in extra if _alive(pid)]

    # a process told to stop may still be exiting (seconds under load): wait for it, not a fixed time
    t_end = time.monotonic() + 30.0
    while (left := left_running()) and time.monotonic() < t_end:
        time.sleep(0.1)
    for p in left:
        try:
            p.kill()
        except psutil.Error:
            pass
    assert not left, f"processes left running 30 s after the test: {[(p.pid, p.name()) for p in left]}"


def _msd_can(duration_s, clock, **can):
    data = tomllib.loads(default_scenario_path().read_text())
    data["scenario"].update(duration_s=duration_s, clock=clock)
    data["plant"][0]["driver"] = "can"
    data["can"] = {"create_vcan": False, **can}  # tests never change the host's network interfaces
    for t in data["task"]:
        if t["type"] == "epsac":
            t["fault_policy"] = "safe"
    return data


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- bus bring-up ---------------------------------------------------------------------------------


def test_bus_up_prints_a_loopback_spec_last_and_bus_down_stops_it(no_leftovers):
    """The websocket hub, asked for (without vcan0 the default is the unix bus: test_can_unixbus.py)."""
    name = f"test{os.getpid()}"
    up = _rtctl("bus", "up", "--name", name, "--no-vcan", "--transport", "hub")
    assert up.returncode == 0, up.stderr
    spec = up.stdout.strip().splitlines()[-1]
    assert spec.startswith("remote:ws://127.0.0.1:") and spec.endswith("/")
    state = json.loads(Path(up.stderr.split("(state ")[1].split(")")[0]).read_text())
    no_leftovers.append(state["pid"])
    try:
        st = _rtctl("bus", "status", "--name", name)
        assert st.returncode == 0 and st.stdout.strip().splitlines()[-1] == spec
        again = _rtctl("bus", "up", "--name", name, "--no-vcan", "--transport", "hub")  # idempotent: the same bus
        assert again.stdout.strip().splitlines()[-1] == spec
        conns = [c for c in psutil.Process(state["pid"]).net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        assert conns and all(c.laddr.ip == "127.0.0.1" for c in conns)
    finally:
        down = _rtctl("bus", "down", "--name", name)
    assert "stopped" in down.stdout and not _alive(state["pid"])
    assert _rtctl("bus", "status", "--name", name).returncode == 1


def test_the_hub_refuses_a_non_loopback_address_unless_asked():
    r = subprocess.run([sys.executable, "-m", "drivers.hub", "--host", "0.0.0.0", "--port", "0"], capture_output=True,
                       text=True, env=_env(), cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "non-loopback" in r.stderr
    r = _rtctl("bus", "up", "--name", f"nl{os.getpid()}", "--no-vcan", "--transport", "hub", "--host", "192.0.2.1")
    assert r.returncode == 2 and r.stderr.startswith("rtctl: error:") and "non-loopback" in r.stderr


def test_plant_cli_errors_are_one_line_exit_2():
    r = _rtctl("plant", "no_such_plant", "--bus", "virtual:x")
    assert r.returncode == 2 and "unknown plant 'no_such_plant'" in r.stderr
    r = _rtctl("plant", "msd", "--bus", "tcp:1.2.3.4")
    assert r.returncode == 2 and "unknown bus kind 'tcp'" in r.stderr
    r = _rtctl("plant", "msd", "--bus", "virtual:x", "--fault", "kind=drop,t=1")
    assert r.returncode == 2 and "needs frame" in r.stderr


# -- acceptance 1 -----------------------------------------------------------------------------------


def test_lockstep_over_the_hub_equals_in_process_with_the_same_quantisation(tmp_path, no_leftovers):
    data = tomllib.loads(RIG.read_text())
    data["scenario"].update(duration_s=1.3, clock="sim")  # lockstep: ECU processes over a hub started for the run
    data["can"]["create_vcan"] = False
    run_a = run_scenario(parse_scenario(data, "rig-lockstep.toml"), run_dir=tmp_path / "lockstep")
    q = tomllib.loads(RIG.read_text())
    q["scenario"].update(duration_s=1.3, clock="sim")
    q.pop("can")
    for p in q["plant"]:
        p.update(driver="inprocess", dbc_quantise=True)
    run_b = run_scenario(parse_scenario(q, "rig-quantised.toml"), run_dir=tmp_path / "inprocess")
    raw = tomllib.loads(RIG.read_text())
    raw["scenario"].update(duration_s=1.3, clock="sim")
    raw.pop("can")
    for p in raw["plant"]:
        p["driver"] = "inprocess"
    run_c = run_scenario(parse_scenario(raw, "rig-raw.toml"), run_dir=tmp_path / "raw")
    a, b, c = (load_run(r.result.run_dir) for r in (run_a, run_b, run_c))
    assert a.meta["status"] == "completed"
    assert "hub" in json.loads((tmp_path / "lockstep" / "can" / "can.json").read_text())["bus"]
    for s in ("msd2.y1[mm]", "msd2.y2[mm]", "msd2.u[V]", "msd.y[mm]", "msd.u[N]"):
        ya, yb, yc = a.signal(s)[1], b.signal(s)[1], c.signal(s)[1]
        assert len(ya) == len(yb) and np.all(np.isfinite(ya))
        assert np.max(np.abs(ya - yb)) == 0.0, s  # bit-identical
        assert s.endswith("u[V]") or s.endswith("u[N]") or np.max(np.abs(yb - yc)) > 0.0, s  # quantisation is real
    h = a.driver_health["msd2"]["counters"]
    assert h["frames_accepted"] == h["frames_rx"] == 1300 and h["lockstep_timeouts"] == 0


# -- acceptance 3: process faults ---------------------------------------------------------------------


def test_a_plant_process_killed_mid_run_is_detected_and_the_run_completes(tmp_path, no_leftovers):
    killed = {}

    def kill_when_recorded(pid):  # once the run has recorded 1.5 s of plant output (start-up is slow under load)
        try:
            killed["at_s"] = wait_recorded(tmp_path / "kill" / "run.mcap", 1.5, signal="msd.y[mm]", timeout_s=60)
            os.kill(pid, signal.SIGKILL)
        except AssertionError as exc:
            killed["error"] = str(exc)

    def progress(msg):
        if msg.startswith("ECU msd: ready"):
            pid = int(msg.rsplit("pid ", 1)[1].rstrip(")"))
            killed["pid"] = pid
            killed["thread"] = threading.Thread(target=kill_when_recorded, args=(pid,), daemon=True)
            killed["thread"].start()

    run = run_scenario(parse_scenario(_msd_can(5.0, "real"), "kill.toml"), run_dir=tmp_path / "kill", progress=progress)
    killed["thread"].join(60)
    assert "error" not in killed, killed["error"]
    assert run.ok and "pid" in killed and not _alive(killed["pid"])
    d = load_run(run.result.run_dir)
    t, y = d.signal("msd.y[mm]")
    _, u = d.signal("msd.u[N]")
    nan = ~np.isfinite(y)
    assert nan[-1] and nan.sum() >= 100  # from the kill to the end
    first = int(np.flatnonzero(nan & (t > 1.0))[0])
    assert np.all(nan[first:])  # stays stale: the ECU is gone
    assert np.all(u[first:] == 0.0) and np.all(np.isfinite(u))  # the safe output, every release
    assert d.task_counters["epsac"]["safe_output_releases"] >= nan[first:].sum()
    can = json.loads((tmp_path / "kill" / "can" / "can.json").read_text())
    assert can["ecus"]["msd"]["exit_code"] == -signal.SIGKILL
    text = report_text(run.result.run_dir)
    assert "ECU msd:" in text and "exit code -9" in text and "stale_reads=" in text


def test_the_hub_stopped_and_restarted_mid_run_is_detected_and_recovered(tmp_path, no_leftovers):
    from drivers.busup import start_hub

    port = _free_port()
    # detached: a parent-death signal would follow the (short-lived) thread that starts it
    hub = start_hub(port=port, log_path=tmp_path / "hub1.log", detached=True)
    no_leftovers.append(hub.pid)
    spec = hub.spec
    events = {}

    def outage():
        events["stop_ns"] = time.monotonic_ns()
        events["stop"] = hub.stop()
        time.sleep(1.0)
        events["restart_ns"] = time.monotonic_ns()
        h2 = start_hub(port=port, log_path=tmp_path / "hub2.log", detached=True)
        no_leftovers.append(h2.pid)
        events["second"] = h2

    def outage_when_recorded():  # once the run has recorded 2 s of plant output ("running" comes seconds before)
        try:
            wait_recorded(tmp_path / "hub" / "run.mcap", 2.0, signal="msd.y[mm]", timeout_s=60)
            outage()
        except AssertionError as exc:
            events["error"] = str(exc)

    def progress(msg):
        if msg.startswith("running "):
            events["thread"] = threading.Thread(target=outage_when_recorded, daemon=True)
            events["thread"].start()

    try:
        run = run_scenario(parse_scenario(_msd_can(10.0, "real", bus=spec), "hub.toml"), run_dir=tmp_path / "hub",
                           progress=progress)
    finally:
        if "second" in events:
            events["second"].stop()
        hub.stop()
    events["thread"].join(60)
    assert "error" not in events, events["error"]
    assert run.ok and "stopped" in events["stop"] and "second" in events
    d = load_run(run.result.run_dir)
    c = d.driver_health["msd"]["counters"]
    assert c["disconnects"] >= 1 and c["reconnects"] >= 1 and c["stale_reads"] > 0
    t, y = d.signal("msd.y[mm]")
    # the outage in run time (the run's t0 is on the same monotonic clock): inside the run, values
    # missing during it and flowing again after it
    t0_ns = json.loads((Path(run.result.run_dir) / "run.json").read_text())["t0_monotonic_ns"]
    t_stop, t_back = (events["stop_ns"] - t0_ns) * 1e-9, (events["restart_ns"] - t0_ns) * 1e-9
    assert 0.0 < t_stop and t_back + 2.0 < t[-1], f"outage at {t_stop:.2f}..{t_back:.2f} s, run ends at {t[-1]:.2f} s"
    during = (t > t_stop + 0.3) & (t < t_back)
    assert not np.any(np.isfinite(y[during])), "msd.y had values while the hub was down"
    assert np.isfinite(y[t > t_back + 1.5]).mean() > 0.5  # frames flow again after the restart (load may stale a few)
    ecu = json.loads((tmp_path / "hub" / "can" / "can.json").read_text())["ecus"]["msd"]
    assert ecu["link"]["disconnects"] >= 1 and ecu["link"]["reconnects"] >= 1


def test_ctrl_c_stops_every_process_and_keeps_the_run_directory(tmp_path, no_leftovers):
    text = default_scenario_path().read_text()
    text = text.replace('driver = "inprocess"', 'driver = "can"').replace("duration_s = 10.0", "duration_s = 60.0")
    text = text.replace('output_dir = "runs"', f'output_dir = "{tmp_path / "runs"}"') + "\n[can]\ncreate_vcan = false\ntransport = \"hub\"\n"
    text += '\n[[node]]\nname = "ctl"\ntasks = ["setpoint", "disturbance", "epsac"]\n'  # a node process too
    f = tmp_path / "ctrlc.toml"
    f.write_text(text)
    p = subprocess.Popen([sys.executable, "-m", "rtctl", "run", str(f)], stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
    err = LineReader(p.stderr)
    pids = {}
    try:
        err.wait_for(lambda ln: ln.lstrip(" .").startswith("running "), "'running' line")
        for line in err.lines:
            if "hub (virtual backend) pid" in line:
                pids["hub"] = int(line.split("hub (virtual backend) pid ")[1].split(",")[0])
            if "ECU msd: ready" in line:
                pids["ecu"] = int(line.rsplit("pid ", 1)[1].split(")")[0])
            if "node ctl: ready" in line:
                pids["node"] = int(line.rsplit("pid ", 1)[1].split(")")[0])
        assert set(pids) == {"hub", "ecu", "node"}, err.text()
        # Ctrl-C once the run has recorded a second of plant output (start-up takes seconds under load)
        runs = tmp_path / "runs"
        t_end = time.monotonic() + 120
        while not list(runs.glob("*/run.mcap")) and time.monotonic() < t_end and p.poll() is None:
            time.sleep(0.2)
        mcaps = list(runs.glob("*/run.mcap"))
        assert len(mcaps) == 1, f"no run.mcap under {runs} within 120 s: {err.text()[-2000:]}"
        wait_recorded(mcaps[0], 1.0, signal="msd.y[mm]", proc=p)
        p.send_signal(signal.SIGINT)
        p.wait(timeout=120)
        err = err.join()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 1, err  # interrupted: what was recorded is kept
    run_dir = [ln.split("run directory: ")[1].strip() for ln in err.splitlines() if "run directory: " in ln][0]
    assert Path(run_dir) == mcaps[0].parent
    d = load_run(run_dir)
    assert d.status == "interrupted"
    t, y = d.signal("msd.y[mm]")
    assert 1.0 <= t[-1] < 30 and np.isfinite(y[-1])  # cut short (a 60 s run), what ran is there
    assert not _alive(pids["hub"]) and not _alive(pids["ecu"]) and not _alive(pids["node"])
    assert "bus down: hub pid" in err


# -- tasks as separate processes (nodes) ----------------------------------------------------------


def _node_scenario(duration_s, clock, tasks=("setpoint", "disturbance", "epsac"), **node):
    data = _msd_can(duration_s, clock)
    data["node"] = [{"name": "ctl", "tasks": list(tasks), **node}]
    return data


def test_a_node_in_lockstep_equals_the_in_process_reference(tmp_path, no_leftovers):
    from rtctl.rig.nodes import inprocess_reference

    scen = parse_scenario(_node_scenario(1.0, "sim"), "node.toml")
    run = run_scenario(scen, run_dir=tmp_path / "dist")
    ref = run_scenario(inprocess_reference(scen), run_dir=tmp_path / "ref")
    a, r = load_run(run.result.run_dir), load_run(ref.result.run_dir)
    node = load_run(tmp_path / "dist" / "nodes" / "ctl")
    assert node.status == "completed" and a.status == "completed"
    assert np.array_equal(a.signal("msd.y[mm]")[1], r.signal("msd.y[mm]")[1])
    for s in ("msd.u[N]", "epsac.n[mm]", "epsac.yhat[mm]"):
        assert np.array_equal(node.signal(s)[1], r.signal(s)[1]), s
    # the supervisor records the node's command as the bus carried it: one step later (the
    # initial value 0.0 first, as in-process), quantised
    _, u_main = a.signal("msd.u[N]")
    _, u_ref = r.signal("msd.u[N]")
    assert u_main[0] == 0.0 and np.max(np.abs(u_main[1:] - u_ref[:-1])) <= 0.5e-5
    assert json.loads((tmp_path / "dist" / "can" / "can.json").read_text())["nodes"]["ctl"]["exit_code"] == 0


def test_a_free_running_node_completes_on_the_common_start_time(tmp_path, no_leftovers):
    scen = parse_scenario(_node_scenario(3.0, "real", phase_ms=3.0), "node-free.toml")
    run = run_scenario(scen, run_dir=tmp_path / "free")
    assert run.ok
    node = load_run(tmp_path / "free" / "nodes" / "ctl")
    assert node.status == "completed" and node.meta["groups"]["ctl-g10ms"]["period_ns"] == 10_000_000
    t, y = node.signal("msd.y[mm]")
    assert len(t) >= 250 and np.isfinite(y).mean() > 0.5
    # both schedulers started on the same epoch, the node 3 ms after the supervisor
    assert node.meta["t0_monotonic_ns"] - load_run(run.result.run_dir).meta["t0_monotonic_ns"] == 3_000_000


def test_node_routing_errors_name_the_signal_or_the_frame():
    from rtctl.errors import ConfigError

    with pytest.raises(ConfigError, match="msd.w\\[mm\\]' goes from the supervisor \\(main\\) to node 'ctl' but no frame carries it"):
        parse_scenario(_node_scenario(1.0, "sim", tasks=("epsac",)), "bad1.toml")
    with pytest.raises(ConfigError, match="'disturbance' \\(main\\) comes after a task of a later node"):
        parse_scenario(_node_scenario(1.0, "sim", tasks=("setpoint", "epsac")), "bad2.toml")
    data = _node_scenario(1.0, "sim", tasks=("setpoint", "epsac"))
    data["task"] = [data["task"][1], data["task"][0], data["task"][2]]  # disturbance (main) first
    with pytest.raises(ConfigError, match="frame MSD_CMD carries signals from .* a frame has one sender"):
        parse_scenario(data, "bad2b.toml")
    with pytest.raises(ConfigError, match="names task 'nope'"):
        parse_scenario(_node_scenario(1.0, "sim", tasks=("nope",)), "bad3.toml")


def test_an_ecu_that_cannot_connect_fails_the_run_cleanly(tmp_path, no_leftovers):
    """Nothing listens on the named hub: the run fails before any process starts, with one
    error naming the bus; a hub that goes away between the check and the ECU's connect is
    the ECU's failure, named (every process the rig started is stopped)."""
    from drivers import busup
    from rtctl.errors import RtctlError, RuntimeFault

    data = _msd_can(2.0, "real", bus=f"remote:ws://127.0.0.1:{_free_port()}/", startup_timeout_s=3.0)
    with pytest.raises(RtctlError, match="is not up: no hub at 127.0.0.1"):
        run_scenario(parse_scenario(data, "noconnect.toml"), run_dir=tmp_path / "noconnect")
    import rtctl.rig.can_rig  # noqa: F401  (the rig checks through drivers.busup.require_bus_up)

    orig = busup.require_bus_up
    busup.require_bus_up = lambda spec: None  # as if the hub vanished right after the check
    try:
        with pytest.raises(RuntimeFault, match="plant ECU 'msd' did not start"):
            run_scenario(parse_scenario(data, "noconnect.toml"), run_dir=tmp_path / "noconnect2")
    finally:
        busup.require_bus_up = orig


def test_the_lockstep_comparison_tool_reports_zero_difference(tmp_path, no_leftovers):
    from rtctl.bench import can_lockstep as tool

    f = tmp_path / "s.toml"
    text = default_scenario_path().read_text().replace('driver = "inprocess"', 'driver = "can"')
    f.write_text(text + "\n[can]\ncreate_vcan = false\n")
    res = tool.compare(str(f), 0.5, tmp_path)
    assert res["status"] == ["completed", "completed"]
    assert res["signals"] >= 8 and res["max_abs_diff"] == 0.0 and res["nan_mismatches"] == 0
