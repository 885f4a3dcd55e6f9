"""``rtctl reproduce hydrostat-openloop`` / ``hydrostat-dnmpc``: JSON keys exactly as the
issue names them, plots and details in the run folder, and the shapes of the results."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _reproduce(case: str, tmp_path: Path, timeout: float) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "rtctl", "reproduce", case, "--json", "--output-dir", str(tmp_path)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=timeout)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


def test_openloop_reproduction_keys_plot_and_coupling(tmp_path):
    r = _reproduce("hydrostat-openloop", tmp_path, 300)
    assert set(r) == {"coupling_ratio", "gain_ratio_across_operating_points"}
    assert r["gain_ratio_across_operating_points"] > 3.0  # gain depends on the operating point
    out = tmp_path / "hydrostat-openloop"
    assert (out / "fig6_4_openloop.png").stat().st_size > 10_000
    d = json.loads((out / "details.json").read_text())
    c = d["coupling"]
    # the plant's time response and the reduced model's equilibria agree to 2 %
    assert c["coupling_ratio_model_steady_state"] == pytest.approx(r["coupling_ratio"], rel=0.02)
    # the cause, computed independently: without friction and leakage a small stroke step follows
    # the linearised formula −(1 + 2 B ω / T_l) of the damping torque against the load to 1 %
    rows = c["cause"]["rows"]
    lossless = rows["no_friction_no_leakage"]
    assert lossless["ratio_0.2pct_step"] == pytest.approx(lossless["formula"], rel=0.01)
    # the 10 % step of fig. 6.4(a) reaches further into the nonlinearity than the formula, and the
    # losses move it by a few per cent only: the ratio is set by B ω / T_l and the step size
    assert abs(lossless["ratio"]) > abs(lossless["formula"]) * 1.1
    assert rows["plant_model"]["ratio"] == pytest.approx(lossless["ratio"], rel=0.1)
    assert r["coupling_ratio"] == pytest.approx(rows["plant_model"]["ratio"], rel=0.02)
    # the thesis's "almost equal but opposite" (≈ −1) would need B ω ≪ T_l: with its B and T_l the
    # speeds run far above the speed that would give −1.1, so this plant does not reproduce it
    assert c["cause"]["speed_for_ratio_minus_1p1_rpm"] < 0.5 * c["speed_rpm_before"][0]
    assert r["coupling_ratio"] < -1.5
    assert all(v["equal"] for v in c["cause"]["parameters_vs_thesis"].values())


@pytest.mark.slow
def test_dnmpc_reproduction_keys_plots_and_guarantees(tmp_path):
    r = _reproduce("hydrostat-dnmpc", tmp_path, 1800)
    assert set(r) == {"dnmpc_settling_s", "dnmpc_rise_s", "pid_settling_s", "pid_steady_state_error",
                      "dnmpc_vs_cnmpc_rms_speed_diff", "dnmpc_step_ms_mean", "dnmpc_step_ms_max", "cnmpc_step_ms_mean",
                      "cnmpc_step_ms_max", "global_cost_increases", "drls_damping_final", "drls_seconds_to_5pct",
                      "scaling", "dnmpc_settling_s_5pct", "dnmpc_sweeps3_settling_s", "cnmpc_one_iteration_settling_s",
                      "m2_cnmpc_over_dnmpc_mean", "m2_cnmpc_over_dnmpc_max", "freeze_count", "shared_cost_increases",
                      "m2_cnmpc_over_dnmpc_traj_states", "m2_thesis_cnmpc_over_dnmpc_mean",
                      "m2_thesis_cnmpc_over_dnmpc_max", "m2_thesis_cnmpc_iterations_mean", "m2_thesis_cnmpc_iterations_max",
                      "m2_thesis_cnmpc_cap_hits", "m2_thesis_cnmpc_traj_states", "m2_thesis_cnmpc_traj_states_max",
                      "thesis_cnmpc_settling_s", "thesis_cnmpc_vs_cnmpc_rms_speed_diff"}
    # the shared-context counts are real counts: bounded by the samples, tracking-only ≤ with penalty
    assert 0 <= r["global_cost_increases"] <= r["shared_cost_increases"] <= 1200
    assert r["dnmpc_settling_s_5pct"] <= r["dnmpc_settling_s"]  # a wider band settles no later
    assert [row["M"] for row in r["scaling"]] == [2, 4, 8, 16, 32]
    for row in r["scaling"]:
        assert row["dnmpc_ms"] == row["dnmpc_work_ms"] >= row["dnmpc_slowest_agent_ms"]
        assert row["dnmpc_latency_can_ms"] == pytest.approx(row["dnmpc_work_ms"] + (row["M"] - 1) * 0.25)
    assert all(abs(b - 0.55) < 0.05 * 0.55 for b in r["drls_damping_final"])
    out = tmp_path / "hydrostat-dnmpc"
    for f in ("fig6_5_dnmpc_vs_cnmpc.png", "fig6_5_like_for_like.png", "fig6_6_dnmpc_pid.png", "fig6_7_drls.png", "comm_loss.png", "scaling.png",
              "details.json", "run/run.json"):
        assert (out / f).is_file(), f
    d = json.loads((out / "details.json").read_text())
    assert all(v == 0 for v in d["stroke_command_violations"].values())
    # the hardware-independent ratio is the run's counts, and the profiled RK4 time follows them
    side = d["timing_side_by_side_ms"]
    assert r["m2_cnmpc_over_dnmpc_traj_states"] == pytest.approx(side["cnmpc_traj_states"] / side["dnmpc_traj_states"])
    assert side["dnmpc_traj_states_max"] == 2 * 3 * (1 + 2 * 5 + 5)  # two agents: advance, base + G column, candidate
    # the thesis-reading CNMPC: same run's figures, iterated past the LM cap, within its safety cap
    th = side["thesis_cnmpc"]
    assert r["m2_thesis_cnmpc_over_dnmpc_mean"] == pytest.approx(th["cpu"]["mean_ms"] / side["dnmpc_work"]["mean_ms"])
    assert r["m2_thesis_cnmpc_iterations_max"] <= th["config"]["safety_cap_iterations"]
    assert r["m2_thesis_cnmpc_iterations_mean"] > side["cnmpc_iterations"]["mean"]
    assert r["m2_thesis_cnmpc_traj_states"] >= 18 + 30 * r["m2_thesis_cnmpc_iterations_mean"]
    assert d["thesis_cnmpc"]["samples"] == 1200 and 0 <= r["thesis_cnmpc_vs_cnmpc_rms_speed_diff"] < 1
    prof = d["timing_profile_m2_us"]
    rk4_ratio = prof["cnmpc"]["rk4_kernel_us"] / prof["dnmpc"]["rk4_kernel_us"]
    assert 0.6 < rk4_ratio / r["m2_cnmpc_over_dnmpc_traj_states"] < 1.4
