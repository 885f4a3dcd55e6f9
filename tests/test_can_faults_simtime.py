"""Frame faults on the simulated-time bus: each detected, counted and handled (acceptance 3).

The MSD (3.25) ECU sends MSD_Y every 10 ms (time-out 25 ms); EPSAC at 10 ms with
fault_policy = "safe" (its safe output is u = 0 and status 2). Faults start at t = 1.00 s.
Deterministic: the same run gives the same counts on every machine.
"""


import numpy as np
import pytest

from rtctl.rig.run import report_text, run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.rig.scenario import default_scenario_path, parse_scenario
import tomllib

T_FAULT = 1.0
PERIOD = 0.01


def _run(tmp_path, faults, name):
    data = tomllib.loads(default_scenario_path().read_text())
    data["scenario"].update(duration_s=1.5, clock="sim")
    data["can"] = {"bus": "simtime"}
    data["plant"][0].update(driver="can", can_faults=faults)
    for t in data["task"]:
        if t["type"] == "epsac":
            t["fault_policy"] = "safe"
    run = run_scenario(parse_scenario(data, f"{name}.toml"), run_dir=tmp_path / name)
    assert run.ok
    d = load_run(run.result.run_dir)
    return d, d.driver_health["msd"]["counters"], d.task_counters["epsac"]


def _first_stale(d):
    t, y = d.signal("msd.y[mm]")
    bad = np.flatnonzero(~np.isfinite(y) & (t >= T_FAULT - 1e-9))
    return t, y, (int(bad[0]) if bad.size else None)


def _assert_safe_within_3_periods(d):
    t, y, i = _first_stale(d)
    assert i is not None, "the fault never made the sensor stale"
    assert t[i] - T_FAULT <= 3 * PERIOD + 1e-9, f"stale only at t={t[i]}"
    _, u = d.signal("msd.u[N]")
    _, st = d.signal("epsac.status[1]")
    assert u[i] == 0.0 and st[i] == 2.0  # the task published its safe output at that release
    assert np.all(np.isfinite(u))


def test_no_fault_baseline_has_no_fault_counts(tmp_path):
    d, c, tc = _run(tmp_path, [], "none")
    faults = {k: v for k, v in c.items() if v and k not in ("frames_rx", "frames_accepted", "frames_tx", "resyncs", "stale_reads")}
    assert faults == {}
    assert c["stale_reads"] == 1  # t = 0: the first frame is still on the wire (a real one-sample delay)
    assert tc["safe_output_releases"] == 1


def test_dropped_frames_are_detected_and_the_controller_goes_safe(tmp_path):
    # 3 frames missing = a 40 ms gap > the 25 ms time-out: stale, then a re-synchronisation
    # whose counter difference still tells that 3 frames were lost
    d, c, tc = _run(tmp_path, [{"kind": "drop", "frame": "MSD_Y", "t_s": T_FAULT, "count": 3}], "drop")
    assert c["resyncs"] == 1 and c["frames_lost"] == 3 and c["counter_jumps"] == 0
    d1, c1, _ = _run(tmp_path, [{"kind": "drop", "frame": "MSD_Y", "t_s": T_FAULT, "count": 1}], "drop1")
    assert c1["counter_jumps"] == 1 and c1["frames_lost"] == 1 and c1["stale_reads"] == 1  # within the time-out
    assert c["stale_reads"] - 1 == 2  # t = 1.02 and 1.03 (the frame of 1.03 arrives after that read)
    _assert_safe_within_3_periods(d)
    assert tc["safe_output_releases"] == 1 + 2
    assert "frames_lost=3" in report_text(d.run_dir)


def test_delayed_frames_arrive_late_and_are_not_used(tmp_path):
    d, c, tc = _run(tmp_path, [{"kind": "delay", "frame": "MSD_Y", "t_s": T_FAULT, "count": 3, "delay_ms": 40.0}], "delay")
    assert c["late_frames"] == 3  # older than the 25 ms time-out on arrival
    assert c["stale_reads"] >= 2
    _assert_safe_within_3_periods(d)
    assert d.meta["status"] == "completed"


def test_duplicated_frames_are_discarded_and_counted(tmp_path):
    d, c, _ = _run(tmp_path, [{"kind": "duplicate", "frame": "MSD_Y", "t_s": T_FAULT, "count": 3}], "dup")
    assert c["repeated_frames"] == 3 and c["stale_reads"] == 1 and c["frames_lost"] == 0


def test_a_wrong_checksum_is_detected_and_the_frame_not_used(tmp_path):
    d, c, _ = _run(tmp_path, [{"kind": "bad_crc", "frame": "MSD_Y", "t_s": T_FAULT, "count": 3}], "crc")
    assert c["crc_errors"] == 3
    _assert_safe_within_3_periods(d)
    t, y = d.signal("msd.y[mm]")
    assert np.all(np.abs(y[np.isfinite(y)]) < 10)  # no corrupted value reached the recording


def test_a_counter_jump_is_counted_as_lost_frames(tmp_path):
    d, c, _ = _run(tmp_path, [{"kind": "counter_jump", "frame": "MSD_Y", "t_s": T_FAULT, "jump": 5}], "jump")
    assert c["counter_jumps"] == 1 and c["frames_lost"] == 4 and c["stale_reads"] == 1


def test_a_frame_with_an_unknown_id_is_counted_and_ignored(tmp_path):
    d, c, _ = _run(tmp_path, [{"kind": "unknown_id", "t_s": T_FAULT, "count": 3, "frame_id": 0x6FF}], "unknown")
    assert c["unknown_id_frames"] == 3 and c["stale_reads"] == 1
    assert d.driver_health["msd"]["details"]["unknown_ids"] == {"0x6FF": 3}


def test_bad_fault_specs_are_config_errors(tmp_path):
    from rtctl.errors import ConfigError

    data = tomllib.loads(default_scenario_path().read_text())
    data["scenario"]["clock"] = "sim"
    data["can"] = {"bus": "simtime"}
    data["plant"][0].update(driver="can", can_faults=[{"kind": "drop", "frame": "MSD_CMD", "t_s": 1.0}])
    with pytest.raises(ConfigError, match="not one its ECU sends"):
        parse_scenario(data, "bad.toml")
    data["plant"][0]["can_faults"] = [{"kind": "melt", "frame": "MSD_Y", "t_s": 1.0}]
    with pytest.raises(ConfigError, match="fault kind must be one of"):
        parse_scenario(data, "bad2.toml")
    data["plant"][0]["can_faults"] = [{"kind": "unknown_id", "t_s": 1.0, "frame_id": 0x401}]
    data["plant"][0].pop("can_faults")
    data["scenario"]["clock"] = "real"
    with pytest.raises(ConfigError, match="needs clock"):
        parse_scenario(data, "bad3.toml")
