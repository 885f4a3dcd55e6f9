"""The hydrostat controllers as runtime tasks (simulated clock unless said): the shipped
scenario, algorithm 9 over named signals vs in-memory messages, communication loss through
links, bad inputs (unreachable set-points, stroke settings, a diverging/biased RLS), the
distributed RLS in closed loop, and the hydrostat next to a 10 ms loop."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from rtctl.errors import ConfigError
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.rig.scenario import default_scenario_path, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "rtctl" / "scenarios" / "hydrostat_dnmpc.toml"


def _base() -> dict:
    return tomllib.loads(SCENARIO.read_text())


def _run(data: dict, tmp_path, name="run", duration=None):
    scen = parse_scenario(data, f"{name}.toml")
    res = run_scenario(scen, clock="sim", duration_s=duration, run_dir=tmp_path / name)
    assert res.ok
    return load_run(res.result.run_dir)


def _loop(prefix: str, seed: int = 1) -> tuple[dict, list[dict]]:
    plant = {"name": prefix, "model": "hydrostat", "period_ms": 100.0, "params": {"signal_prefix": prefix, "noise_seed": seed}}
    loads = [{"name": f"{prefix}_l{i}", "type": "profile", "period_ms": 100.0, "output": f"{prefix}.load{i}[Nm]",
              "times_s": [0.0], "values": [20.0]} for i in (1, 2)]
    return plant, loads


def _agent(name, plant, agent, neighbour, **kw):
    return {"name": name, "type": "hydro_dnmpc_agent", "period_ms": 100.0, "plant": plant, "agent": agent,
            "neighbour": neighbour, "setpoints": ["sp.w1[rpm]", "sp.w2[rpm]"], **kw}


def _setpoints(t1=(0.0, 5.0), v1=(105.0, 130.0), t2=(0.0, 5.0), v2=(105.0, 110.0)) -> list[dict]:
    return [{"name": "sp1", "type": "profile", "period_ms": 100.0, "output": "sp.w1[rpm]", "times_s": list(t1), "values": list(v1)},
            {"name": "sp2", "type": "profile", "period_ms": 100.0, "output": "sp.w2[rpm]", "times_s": list(t2), "values": list(v2)}]


def _scen(duration, plants, tasks) -> dict:
    return {"scenario": {"name": "t", "duration_s": duration, "clock": "sim", "tick_ms": 100.0}, "plant": plants, "task": tasks}


def test_shipped_scenario_tracks_holds_the_stroke_range_and_the_shared_cost_check_agrees(tmp_path):
    scen = load_scenario(SCENARIO)
    assert scen.scenario.clock == "real" and scen.scenario.duration_s == 120.0
    assert [t.name for t in scen.tasks][-2:] == ["dnmpc1", "dnmpc2"]  # algorithm 9's order
    # the shipped scenario with the shared-cost monitor listed after the agents (theorem 6.2.1)
    data_dict = _base()
    data_dict["task"].append({"name": "check", "type": "hydro_dnmpc_monitor", "period_ms": 100.0, "plant": "hydro",
                              "agents": ["dnmpc1", "dnmpc2"]})
    data = _run(data_dict, tmp_path, duration=30.0)
    for i in (1, 2):
        _, s = data.signal(f"hydro.stroke{i}[%]")
        assert np.all((s >= 12.0) & (s <= 100.0))
    # agent 2 holds every n_j(t), so its own evaluation after its update is the shared cost after
    # the sample: the monitor's independent integrator (RK4, 4x finer steps) must agree with it
    # to within the integrators' difference (< 1e-3 rpm per predicted value, 10 values)
    va2 = data.signal("dnmpc2.V_after[rpm^2]")[1]
    ta = data.signal("check.tracking_after[rpm^2]")[1]
    assert np.max(np.abs(np.sqrt(ta) - np.sqrt(va2))) < 10 ** 0.5 * 1e-3
    # agent 1's update is checked in its own context only (it predicts with n2(t−1)): the shared
    # cost may rise, but rarely, and every rise is counted
    inc = data.signal("check.increased[1]")[1]
    assert inc.sum() <= 0.05 * inc.size and np.all(data.signal("check.fresh[1]")[1] == 1)
    t, w1 = data.signal("hydro.w1_true[rpm]")
    w2 = data.signal("hydro.w2_true[rpm]")[1]
    sel = (t > 25.0) & (t < 30.0)
    assert np.all(np.abs(w1[sel] - 130.0) < 3.0) and np.all(np.abs(w2[sel] - 130.0) < 3.0)
    # the agents talk: agent 2 saw agent 1's message of the same sample, agent 1 agent 2's previous
    seq1 = data.signal("dnmpc1.seq[1]")[1]
    seq2 = data.signal("dnmpc2.seq[1]")[1]
    assert np.all(seq1 == np.arange(1, seq1.size + 1)) and np.all(seq2 == seq1)
    assert not data.signal("dnmpc1.comm_lost[1]")[1].any() and not data.signal("dnmpc2.comm_lost[1]")[1].any()
    c = data.task_counters
    assert c["dnmpc1"]["exceptions"] == 0 and c["dnmpc2"]["exceptions"] == 0


def test_two_agent_tasks_over_signals_equal_the_in_memory_exchange(tmp_path):
    """Algorithm 9 through named signals (two tasks) = the same agents with in-memory messages."""
    pa, la = _loop("ha")
    pb, lb = _loop("hb")
    tasks = _setpoints() + la + lb + [
        _agent("a1", "ha", 1, "a2"), _agent("a2", "ha", 2, "a1"),
        {"name": "both", "type": "hydro_dnmpc", "period_ms": 100.0, "plant": "hb", "setpoints": ["sp.w1[rpm]", "sp.w2[rpm]"]},
    ]
    data = _run(_scen(15.0, [pa, pb], tasks), tmp_path)
    for i in (1, 2):
        a = data.signal(f"ha.stroke{i}[%]")[1]
        b = data.signal(f"hb.stroke{i}[%]")[1]
        assert np.max(np.abs(a - b)) < 1e-9 and np.ptp(a) > 5.0


def test_communication_loss_through_links_is_flagged_bounded_and_recovers(tmp_path):
    pa, la = _loop("hx")
    pb, lb = _loop("hy")
    msg = lambda a: [f"{a}.U0[%]", f"{a}.n[rpm]", f"{a}.yhat[rpm]", f"{a}.theta[Nm*s/rad]", f"{a}.seq[1]"]  # noqa: E731
    link = lambda name, a, drop: {"name": name, "type": "link", "period_ms": 100.0, "inputs": msg(a),  # noqa: E731
                                  "outputs": [s.replace(f"{a}.", f"{name}.", 1) for s in msg(a)], "drop_windows_s": drop}
    tasks = _setpoints((0.0, 5.0), (105.0, 130.0), (0.0, 5.0), (105.0, 110.0)) + la + lb + [
        _agent("x1", "hx", 1, "l21"), link("l12", "x1", [[6.0, 8.0]]), _agent("x2", "hx", 2, "l12"),
        link("l21", "x2", [[6.0, 8.0]]),
        _agent("y1", "hy", 1, "y2"), _agent("y2", "hy", 2, "y1"),
    ]
    data = _run(_scen(40.0, [pa, pb], tasks), tmp_path)
    t, lost1 = data.signal("x1.comm_lost[1]")
    lost2 = data.signal("x2.comm_lost[1]")[1]
    assert int(lost2.sum()) == 20 and int(lost1.sum()) == 20  # 2 s at 100 ms, each side
    assert np.all(lost1[(t > 6.05) & (t < 8.05)] == 1) and not lost1[t > 8.2].any()
    dev = np.abs(data.signal("hx.w1_true[rpm]")[1] - data.signal("hy.w1_true[rpm]")[1]) + \
        np.abs(data.signal("hx.w2_true[rpm]")[1] - data.signal("hy.w2_true[rpm]")[1])
    assert dev[(t > 6.0) & (t < 12.0)].max() > 0.2  # the loss mattered
    assert dev.max() < 30.0  # bounded
    assert dev[t > 35.0].max() < 1.0  # recovered
    s = np.column_stack([data.signal(f"hx.stroke{i}[%]")[1] for i in (1, 2)])
    assert np.all((s >= 12.0) & (s <= 100.0))


def test_unreachable_setpoint_is_replaced_by_a_reachable_one_and_reported(tmp_path):
    pa, la = _loop("hz")
    tasks = _setpoints((0.0, 3.0), (105.0, 600.0), (0.0, 3.0), (105.0, 600.0)) + la + [
        _agent("z1", "hz", 1, "z2"), _agent("z2", "hz", 2, "z1")]
    data = _run(_scen(20.0, [pa], tasks), tmp_path)
    t, ok = data.signal("z1.sp_feasible[1]")
    assert np.all(ok[t < 2.9] == 1) and np.all(ok[t > 3.05] == 0)
    wu = data.signal("z1.w1_used[rpm]")[1]
    assert 300.0 < wu[-1] < 600.0  # the reachable speed nearest to the request on the way
    c = data.task_counters["z1"]
    assert c["out_of_range_inputs"] >= 160 and "not reachable" in c["last_fault"] and "600" in c["last_fault"]
    s = np.column_stack([data.signal(f"hz.stroke{i}[%]")[1] for i in (1, 2)])
    assert np.all((s >= 12.0) & (s <= 100.0))
    w = data.signal("hz.w1_true[rpm]")[1]
    assert abs(w[-1] - wu[-1]) < 0.03 * wu[-1]  # it tracks the reachable set-point


@pytest.mark.parametrize("temperature, true_damping", [(50.0, 0.55), (30.0, 0.55 * np.exp(0.032 * 20))])
def test_distributed_rls_learns_the_damping_from_1_9(tmp_path, temperature, true_damping):
    pa, la = _loop("hl")
    pa["params"]["temperature_C"] = temperature
    tasks = _setpoints() + la + [_agent("l1", "hl", 1, "l2", learn_damping=True, damping_init=1.9),
                                 _agent("l2", "hl", 2, "l1", learn_damping=True, damping_init=1.9)]
    data = _run(_scen(30.0, [pa], tasks), tmp_path)
    t, th1 = data.signal("l1.theta[Nm*s/rad]")
    th2 = data.signal("l2.theta[Nm*s/rad]")[1]
    assert th1[0] > 1.5  # it really started at 1.9
    assert data.signal("hl.damping_true[Nm*s/rad]")[1][-1] == pytest.approx(true_damping)
    late = t > 20.0
    assert np.all(np.abs(th1[late] - true_damping) < 0.05 * true_damping)
    assert np.all(np.abs(th2[late] - true_damping) < 0.05 * true_damping)


def test_model_based_regression_is_biased_by_the_leakage_mismatch_of_cold_oil(tmp_path):
    """The documented reason for the default: the coupled one-step model regression attributes
    the 50 °C leakage of the controllers' model to the damping when the oil is at 30 °C."""
    pa, la = _loop("hm")
    pa["params"]["temperature_C"] = 30.0
    kw = dict(learn_damping=True, damping_init=1.9, rls_regressor="model")
    tasks = _setpoints() + la + [_agent("m1", "hm", 1, "m2", **kw), _agent("m2", "hm", 2, "m1", **kw)]
    data = _run(_scen(30.0, [pa], tasks), tmp_path)
    th = data.signal("m1.theta[Nm*s/rad]")[1]
    true = data.signal("hm.damping_true[Nm*s/rad]")[1][-1]
    assert abs(th[-1] - true) > 0.3 * true


def test_rls_that_cannot_reach_the_truth_is_bounded_and_flagged(tmp_path):
    """Cold oil (10 °C: true damping ≈ 2.0) but the estimate is confined to ≤ 0.6: it sits on the
    bound, every update reports the projection (flag bit 2), the loop stays bounded."""
    pa, la = _loop("hq")
    pa["params"]["temperature_C"] = 10.0
    kw = dict(learn_damping=True, damping_init=0.55, damping_max=0.6)
    tasks = _setpoints() + la + [_agent("q1", "hq", 1, "q2", **kw), _agent("q2", "hq", 2, "q1", **kw)]
    data = _run(_scen(20.0, [pa], tasks), tmp_path)
    t, th = data.signal("q1.theta[Nm*s/rad]")
    flags = data.signal("q1.rls_flags[1]")[1].astype(int)
    assert np.all(th <= 0.6 + 1e-12) and th[-1] == pytest.approx(0.6)
    assert np.mean((flags[t > 5.0] & 2) > 0) > 0.5
    s = np.column_stack([data.signal(f"hq.stroke{i}[%]")[1] for i in (1, 2)])
    assert np.all((s >= 12.0) & (s <= 100.0))
    w = data.signal("hq.w1_true[rpm]")[1]
    assert np.all(np.isfinite(w)) and 50.0 < w.min() and w.max() < 250.0


@pytest.mark.parametrize("patch, message", [
    ({"stroke_min_pct": 5.0}, "stroke_min_pct = 5.0 % is outside the motors' stroke range 12..100 %"),
    ({"stroke_init_pct": [40.0, 101.0]}, "stroke_max_pct|outside"),
    ({"agent": 3}, "agent must be 1 or 2"),
    ({"forgetting": 1.2, "learn_damping": True}, "forgetting factor must be in"),
    ({"setpoints": ["hydro.w1_ref[rpm]"]}, "two speed set-points"),
    ({"lam": -1.0}, "lam must be"),
])
def test_bad_controller_settings_are_config_errors_naming_file_and_key(patch, message):
    data = _base()
    data["task"][-2].update(patch)
    with pytest.raises(ConfigError, match=message) as exc:
        parse_scenario(data, "bad.toml")
    assert "bad.toml" in str(exc.value) and "task[4]" in str(exc.value)


def test_bad_link_and_unknown_neighbour_are_rejected():
    data = _base()
    data["task"].append({"name": "lk", "type": "link", "period_ms": 100.0, "inputs": ["dnmpc1.n[rpm]"],
                         "outputs": ["lk.n[%]"]})
    with pytest.raises(ConfigError, match="different units"):
        parse_scenario(data, "bad.toml")
    data = _base()
    data["task"][-1]["neighbour"] = "nobody"
    with pytest.raises(ConfigError, match=r"nobody.U0\[%\]' but nothing produces it"):
        parse_scenario(data, "bad.toml")


def test_cli_rejects_a_stroke_setting_outside_the_range_with_one_line_and_status_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIO.read_text().replace('agent = 2\n', 'agent = 2\nstroke_max_pct = 120.0\n'))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "rtctl", "validate", str(bad)], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=120)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl: error:") and "stroke_max_pct = 120.0 %" in lines[0]


def _with_msd(hydro: dict) -> dict:
    """The hydrostat scenario + the MSD/EPSAC loop (10 ms) + the wet clutch (1 ms, valve held)."""
    msd = tomllib.loads(default_scenario_path().read_text())
    merged = copy.deepcopy(hydro)
    merged["scenario"]["name"] = "hydrostat-msd-clutch"
    merged["plant"] += msd["plant"]
    merged["task"] += msd["task"]
    merged["plant"].append({"name": "clutch", "model": "wet_clutch", "period_ms": 1.0,
                            "held_inputs": {"clutch.bench_reset[1]": 0.0}})
    merged["task"].append({"name": "valve", "type": "profile", "period_ms": 1.0, "output": "clutch.i_cmd[A]",
                           "times_s": [0.0, 0.5], "values": [0.0, 0.3]})
    return merged


def test_hydrostat_runs_beside_10ms_and_1ms_loops_in_one_scenario(tmp_path):
    data = _run(_with_msd(_base()), tmp_path, duration=5.0)
    assert set(data.raw) == {"g1ms", "g10ms", "g100ms"}
    assert len(data.signal("clutch.p[bar]")[1]) == 5000
    assert len(data.signal("msd.u[N]")[1]) == 500 and len(data.signal("hydro.stroke1[%]")[1]) == 50


def test_hydrostat_scenario_on_the_real_clock_beside_10ms_and_1ms_loops(tmp_path):
    scen = parse_scenario(_with_msd(_base()), "all.toml")
    res = run_scenario(scen, clock="real", duration_s=2.0, run_dir=tmp_path / "real")
    assert res.ok
    data = load_run(res.result.run_dir)
    assert len(data.signal("hydro.stroke1[%]")[1]) == 20 and len(data.signal("clutch.p[bar]")[1]) > 0
    assert data.task_counters["dnmpc1"]["exceptions"] == 0


def test_freeze_count_moves_when_an_agent_step_would_raise_the_cost(tmp_path, monkeypatch):
    """``freeze_count`` of the reproduction sums the agents' ``frozen[1]``. On this plant a single
    coordinate's damped step practically never raises the cost (zero freezes, also with Λ → 0),
    so the count is shown not to be stuck at zero with a step deliberately 4× too long: the
    agents' own checks refuse it, and every refusal is published and counted."""
    import rtctl.control.distributed.dnmpc as dnmpc_mod

    pa, la = _loop("ha")
    tasks = _setpoints() + la + [_agent("a1", "ha", 1, "a2"), _agent("a2", "ha", 2, "a1")]
    data = _run(_scen(10.0, [pa], tasks), tmp_path, name="good")
    assert sum(int(data.signal(f"{a}.frozen[1]")[1].sum()) for a in ("a1", "a2")) == 0
    real = dnmpc_mod.lm_step
    monkeypatch.setattr(dnmpc_mod, "lm_step", lambda G, e, lam, lo, hi: (4.0 * real(G, e, lam, lo, hi)[0], True))
    data = _run(_scen(10.0, [pa], tasks), tmp_path, name="long")
    frozen = sum(int(data.signal(f"{a}.frozen[1]")[1].sum()) for a in ("a1", "a2"))
    assert frozen > 0
    assert "frozen" in (data.task_counters["a1"]["last_fault"] + data.task_counters["a2"]["last_fault"])
