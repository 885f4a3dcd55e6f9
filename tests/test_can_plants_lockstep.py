"""Acceptance 1 on the thesis plants: lockstep over a python-can-remote hub (separate ECU and
agent processes) gives the same closed-loop signals as the in-process run with the same DBC
quantisation — a wet-clutch engagement and a hydrostat DNMPC run with the two agents of
algorithm 9 as separate processes.
"""

import json
import tomllib
from pathlib import Path

import numpy as np

from rtctl.rig.nodes import inprocess_reference
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.rig.scenario import parse_scenario

from test_can_processes import no_leftovers  # noqa: F401  (fixture: every started process is stopped)

ROOT = Path(__file__).resolve().parent.parent
FILL_MODEL = tomllib.loads((ROOT / "specs" / "clutch_fill_model.toml").read_text())["model"]


def clutch_engagement(duration_s: float) -> dict:
    """Bench reset, then EPSAC (1 ms, identified fill model) tracking a fill/ramp pressure
    reference until the clutch locks up: a complete engagement over CAN at 1 ms."""
    return {
        "scenario": {"name": "clutch-can-engagement", "duration_s": duration_s, "clock": "sim", "tick_ms": 1.0},
        "can": {"create_vcan": False},
        "plant": [{"name": "clutch", "model": "wet_clutch", "driver": "can", "period_ms": 1.0,
                   "params": {"noise_seed": 3}}],
        "task": [
            {"name": "reset", "type": "profile", "period_ms": 10.0, "output": "clutch.bench_reset[1]",
             "times_s": [0.0, 0.02], "values": [1.0, 0.0]},
            {"name": "p_ref", "type": "profile", "period_ms": 1.0, "output": "clutch.p_ref[bar]",
             "times_s": [0.0, 0.05, 0.13, 0.18, 0.3, 0.6], "values": [0.0, 9.0, 2.0, 3.5, 5.0, 8.0]},
            {"name": "fill", "type": "epsac", "period_ms": 1.0, "measurement": "clutch.p[bar]",
             "setpoint": "clutch.p_ref[bar]", "output": "clutch.i_cmd[A]", "solver": "active_set",
             "fault_policy": "safe", "measurement_range": {"low": -1.0, "high": 25.0},
             "model": {"A": FILL_MODEL["A"], "B": FILL_MODEL["B"], "delay": FILL_MODEL["delay"],
                       "C": [1.0], "D": [1.0, -1.0], "Ts_s": 0.001},
             "horizons": {"N1": 1, "N2": 10, "Nu": 1}, "constraints": {"u_min": 0.0, "u_max": 0.8}},
        ],
    }


def test_a_clutch_engagement_over_the_hub_equals_in_process_with_the_same_quantisation(tmp_path, no_leftovers):
    scen = parse_scenario(clutch_engagement(1.0), "clutch-can.toml")
    dist = run_scenario(scen, run_dir=tmp_path / "lockstep")
    ref = run_scenario(inprocess_reference(scen), run_dir=tmp_path / "inprocess")
    raw = run_scenario(parse_scenario(_raw(clutch_engagement(1.0)), "raw.toml"), run_dir=tmp_path / "raw")
    a, r, u = (load_run(x.result.run_dir) for x in (dist, ref, raw))
    assert a.status == r.status == "completed"
    common = sorted({s for g in a.signals.values() for s in g.values} & {s for g in r.signals.values() for s in g.values})
    assert {"clutch.p[bar]", "clutch.w_in[rpm]", "clutch.w_out[rpm]", "clutch.torque[Nm]", "clutch.i_cmd[A]"} <= set(common)
    for s in common:
        assert np.array_equal(a.signal(s)[1], r.signal(s)[1], equal_nan=True), s
    t, w_out = a.signal("clutch.w_out[rpm]")
    _, w_in = a.signal("clutch.w_in[rpm]")
    assert abs(w_out[t < 0.05]).max() < 5 and abs(w_out[-1] - w_in[-1]) < 5  # from rest to lock-up
    # the DBC quantisation and the frame cycles are real: the unquantised run differs
    assert np.max(np.abs(a.signal("clutch.torque[Nm]")[1] - u.signal("clutch.torque[Nm]")[1])) > 1.0
    h = a.driver_health["clutch"]["counters"]
    assert h["frames_rx"] == h["frames_accepted"] == 1000 + 100 and h["lockstep_timeouts"] == 0


def test_the_load_selection_travels_in_the_clutch_command_frame_and_equals_in_process(tmp_path, no_leftovers):
    """clutch.load_scale[1] (the reduced-load pre-test's selection) carried by CLUTCH_CMD: a
    reduced-load engagement over the hub equals in-process with the same quantisation, and its
    output shaft speeds up faster than the full-load one (half the output inertia)."""
    runs = {}
    for f in (0.5, 1.0):
        data = clutch_engagement(0.4)
        data["can"].update(cpu_plan="manual", ecu_rt_priority=0, hub_rt_priority=0, emulator_cpus="all")
        data["task"].append({"name": "load", "type": "profile", "period_ms": 10.0, "output": "clutch.load_scale[1]",
                             "times_s": [0.0], "values": [f]})
        scen = parse_scenario(data, f"clutch-load-{f}.toml")
        dist = run_scenario(scen, run_dir=tmp_path / f"lockstep{f}")
        ref = run_scenario(inprocess_reference(scen), run_dir=tmp_path / f"inprocess{f}")
        a, r = load_run(dist.result.run_dir), load_run(ref.result.run_dir)
        assert a.status == r.status == "completed"
        for s in ("clutch.w_out[rpm]", "clutch.w_in[rpm]", "clutch.p[bar]", "clutch.load_scale[1]"):
            assert np.array_equal(a.signal(s)[1], r.signal(s)[1], equal_nan=True), s
        runs[f] = a
    assert np.all(runs[0.5].signal("clutch.load_scale[1]")[1] == 0.5)
    w_half, w_full = (runs[f].signal("clutch.w_out[rpm]")[1] for f in (0.5, 1.0))
    assert w_half.max() > 1.5 * w_full.max() > 0  # the same torque on half the inertia


def _raw(data: dict) -> dict:
    data = {**data, "plant": [{**p, "driver": "inprocess"} for p in data["plant"]]}
    data.pop("can")
    return data


def hydrostat_distributed(duration_s: float) -> dict:
    data = tomllib.loads((ROOT / "rtctl" / "scenarios" / "hydrostat_dnmpc.toml").read_text())
    data["scenario"].update(duration_s=duration_s, clock="sim")
    data["can"] = {"create_vcan": False}
    data["plant"][0]["driver"] = "can"
    tasks = {t["name"]: t for t in data["task"]}
    tasks["sp1"].update(times_s=[0.0, 1.0], values=[105.0, 125.0])  # a set-point change early on
    tasks["sp2"].update(times_s=[0.0, 2.0], values=[105.0, 120.0])
    tasks["load1"].update(times_s=[0.0, 3.0], values=[20.0, 28.0])
    data["node"] = [{"name": "agent1", "tasks": ["dnmpc1"]}, {"name": "agent2", "tasks": ["dnmpc2"]}]
    return data


def test_the_dnmpc_agents_as_processes_exchange_in_algorithm_9s_order_and_equal_the_in_process_run(tmp_path, no_leftovers):
    scen = parse_scenario(hydrostat_distributed(4.0), "hydro-nodes.toml")
    dist = run_scenario(scen, run_dir=tmp_path / "lockstep")
    ref = run_scenario(inprocess_reference(scen), run_dir=tmp_path / "inprocess")
    a, r = load_run(dist.result.run_dir), load_run(ref.result.run_dir)
    n1, n2 = (load_run(tmp_path / "lockstep" / "nodes" / n) for n in ("agent1", "agent2"))
    # the plant, seen by the supervisor, and each agent's command: identical
    for s in ("hydro.w1[rpm]", "hydro.w2[rpm]", "hydro.p_hp[bar]", "hydro.p_lp[bar]", "hydro.load1_meas[Nm]"):
        assert np.array_equal(a.signal(s)[1], r.signal(s)[1]), s
    assert np.array_equal(n1.signal("hydro.stroke1[%]")[1], r.signal("hydro.stroke1[%]")[1])
    assert np.array_equal(n2.signal("hydro.stroke2[%]")[1], r.signal("hydro.stroke2[%]")[1])
    # the messages: a node records its own float64 values, the reference what the frame carries
    from rtctl.rig.nodes import exchange_frames

    xf = exchange_frames()
    for node, agent in ((n1, "dnmpc1"), (n2, "dnmpc2")):
        for s in (f"{agent}.U0[%]", f"{agent}.n[rpm]", f"{agent}.yhat[rpm]", f"{agent}.seq[1]"):
            f_ = xf.by_signal[s]
            q = np.array([xf.quantise(f_, {s: v})[s] for v in node.signal(s)[1]])
            assert np.array_equal(q, r.signal(s)[1]), s
    # algorithm 9's order over the bus: agent 2 always had agent 1's message of the same sample,
    # agent 1 agent 2's of the previous one (never "lost")
    assert np.all(n2.signal("dnmpc2.comm_lost[1]")[1] == 0) and np.all(n1.signal("dnmpc1.comm_lost[1]")[1] == 0)
    _, seq1 = n1.signal("dnmpc1.seq[1]")
    _, seq2 = n2.signal("dnmpc2.seq[1]")
    assert np.array_equal(seq1, np.arange(1, len(seq1) + 1)) and np.array_equal(seq2, seq1)
    w1 = a.signal("hydro.w1[rpm]")[1]
    assert w1[-1] - w1[5] > 10  # the set-point change was followed
    can = json.loads((tmp_path / "lockstep" / "can" / "can.json").read_text())
    assert {n: v["exit_code"] for n, v in can["nodes"].items()} == {"agent1": 0, "agent2": 0}


CLUTCH_TASKS = ("seq", "fill", "slip", "learn")


def rig_clutch_part(duration_s: float) -> dict:
    """The default rig's clutch part (ECU + the two-level controller and its [[select]]), one
    engagement on the simulated clock from parameters that give a slip phase."""
    data = tomllib.loads((ROOT / "rtctl" / "scenarios" / "rig.toml").read_text())
    data["scenario"].update(duration_s=duration_s, clock="sim")
    data["can"] = {"create_vcan": False}
    data["plant"] = [p for p in data["plant"] if p["name"] == "clutch"]
    data["task"] = [t for t in data["task"] if t["name"] in CLUTCH_TASKS]
    data.pop("node")
    tasks = {t["name"]: t for t in data["task"]}
    tasks["seq"]["n_engagements"] = 1
    tasks["learn"]["two_level"]["p_wid_s"][2] = 0.166  # slips before it locks (the rig's third engagement)
    tasks["learn"]["two_level"]["p_low_bar"][2] = 3.0
    return data


def test_the_rigs_two_level_clutch_loop_over_the_hub_equals_in_process_with_the_same_quantisation(tmp_path, no_leftovers):
    from rtctl.apps.clutch.metrics import engagements
    from rtctl.apps.clutch import signals as cs

    scen = parse_scenario(rig_clutch_part(2.0), "rig-clutch.toml")
    dist = run_scenario(scen, run_dir=tmp_path / "lockstep")
    ref = run_scenario(inprocess_reference(scen), run_dir=tmp_path / "inprocess")
    a, r = load_run(dist.result.run_dir), load_run(ref.result.run_dir)
    assert a.status == r.status == "completed"
    common = sorted({s for g in a.signals.values() for s in g.values} & {s for g in r.signals.values() for s in g.values})
    assert {cs.P, cs.P_HELD, cs.I_CMD, cs.PHASE, cs.SLIP, "clutch.i_cmd.by_slip[A]", "slip.s_ref[1]", "learn.p_wid[s]"} <= set(common)
    for s in common:
        assert np.array_equal(a.signal(s)[1], r.signal(s)[1], equal_nan=True), s
    # the same valve-current switches (fill -> slip -> default), the same counters
    assert a.meta["signal_switches"] == r.meta["signal_switches"]
    assert ("fill", "slip") in [(s["from"], s["to"]) for s in a.meta["signal_switches"]]
    for t in CLUTCH_TASKS:
        assert a.task_counters[t] == r.task_counters[t], t
    (e,) = engagements(a)
    assert not e.faults and e.slip_phase_s > 0.1 and np.isfinite(e.engagement_time_s)
    assert a.task_counters["seq"]["stale_reads"] == 0  # lockstep: every frame of its step arrives
