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
    assert -2.5 < r["coupling_ratio"] < -1.0  # opposite directions, similar magnitude
    assert r["gain_ratio_across_operating_points"] > 3.0  # gain depends on the operating point
    out = tmp_path / "hydrostat-openloop"
    assert (out / "fig6_4_openloop.png").stat().st_size > 10_000
    d = json.loads((out / "details.json").read_text())
    # three computations of the coupling agree on its sign and size
    assert d["coupling"]["coupling_ratio_model_steady_state"] == pytest.approx(r["coupling_ratio"], rel=0.02)
    assert -2.5 < d["coupling"]["coupling_ratio_linearised_formula"] < -1.0


@pytest.mark.slow
def test_dnmpc_reproduction_keys_plots_and_guarantees(tmp_path):
    r = _reproduce("hydrostat-dnmpc", tmp_path, 1800)
    assert set(r) == {"dnmpc_settling_s", "dnmpc_rise_s", "pid_settling_s", "pid_steady_state_error",
                      "dnmpc_vs_cnmpc_rms_speed_diff", "dnmpc_step_ms_mean", "dnmpc_step_ms_max", "cnmpc_step_ms_mean",
                      "cnmpc_step_ms_max", "global_cost_increases", "drls_damping_final", "drls_seconds_to_5pct",
                      "scaling"}
    assert r["global_cost_increases"] == 0
    assert [row["M"] for row in r["scaling"]] == [2, 4, 8, 16, 32]
    assert all(set(row) == {"M", "dnmpc_ms", "cnmpc_ms"} for row in r["scaling"])
    assert all(abs(b - 0.55) < 0.05 * 0.55 for b in r["drls_damping_final"])
    out = tmp_path / "hydrostat-dnmpc"
    for f in ("fig6_5_dnmpc_vs_cnmpc.png", "fig6_6_dnmpc_pid.png", "fig6_7_drls.png", "comm_loss.png", "scaling.png",
              "details.json", "run/run.json"):
        assert (out / f).is_file(), f
    d = json.loads((out / "details.json").read_text())
    assert all(v == 0 for v in d["stroke_command_violations"].values())
