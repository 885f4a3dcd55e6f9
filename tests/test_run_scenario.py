"""End-to-end: scenario -> scheduler -> run directory (simulated clock, fast)."""

import math

import numpy as np

from rtctl.rig.run import report_text, run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.rig.scenario import load_scenario, parse_scenario, scenario_path
import tomllib


def _scenario_with_faults():
    data = tomllib.loads(scenario_path("msd_epsac.toml").read_text())
    data["plant"][0]["sensor_faults"] = [
        {"signal": "msd.y[mm]", "t_s": 3.0, "duration_s": 0.05},  # NaN for 5 samples
        {"signal": "msd.y[mm]", "t_s": 6.0, "duration_s": 0.02, "value": 500.0},  # out of range
    ]
    return parse_scenario(data, "inline-with-faults.toml")


def test_default_scenario_sim_run_dir_is_complete_and_constraints_hold(tmp_path):
    scen = load_scenario(scenario_path("msd_epsac.toml"))
    run = run_scenario(scen, clock="sim", run_dir=tmp_path / "run")
    assert run.ok
    data = load_run(run.result.run_dir)
    t, u = data.signal("msd.u[N]")
    _, y = data.signal("msd.y[mm]")
    assert len(t) == 1000 and np.all(np.abs(u) <= 1 + 1e-9) and np.all(np.abs(y) <= 2 + 1e-9)
    text = report_text(run.result.run_dir)
    assert "epsac" in text and "violations 0" in text


def test_sensor_faults_are_detected_counted_handled_and_the_run_stays_readable(tmp_path):
    run = run_scenario(_scenario_with_faults(), clock="sim", run_dir=tmp_path / "run")
    assert run.ok
    data = load_run(run.result.run_dir)
    c = data.task_counters["epsac"]
    assert c["nan_inputs"] == 5 and c["out_of_range_inputs"] == 2 and c["held_output_releases"] == 7
    t, y = data.signal("msd.y[mm]")
    assert int(np.sum(~np.isfinite(y))) == 5  # the recorded sensor shows the NaNs
    _, u = data.signal("msd.u[N]")
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1 + 1e-9)
    i = int(np.searchsorted(t, 3.0))
    assert np.all(u[i : i + 5] == u[i - 1])  # HOLD policy
    assert abs(y[np.searchsorted(t, 8.9)] - 1.8) < 1e-2  # and it still tracks afterwards
    assert data.driver_health["msd"]["counters"]["injected_sensor_faults"] == 7
    assert "nan_inputs=5" in report_text(run.result.run_dir)


def test_every_registered_plant_runs_in_a_scenario(tmp_path):
    """Each plant of the registry can be named in a scenario, stepped and recorded."""
    from plants.registry import PLANT_TYPES
    from rtctl.rig.scenario import build_plant, PlantSection

    for model in sorted(PLANT_TYPES):
        plant = build_plant(PlantSection(name="p", model=model, period_ms=10.0))
        lo = {s: r[0] for s, r in getattr(plant, "input_ranges", {}).items()}  # held inputs inside their ranges
        data = {
            "scenario": {"name": f"plant-{model}", "duration_s": 0.5, "clock": "sim"},
            "plant": [{"name": "p", "model": model, "period_ms": 10.0,
                       "held_inputs": {s: max(0.0, lo.get(s, 0.0)) for s in plant.inputs[1:]}}],
            "task": [{"name": "drive", "type": "profile", "period_ms": 10.0, "output": plant.inputs[0],
                      "times_s": [0.0, 0.2], "values": [0.0, 0.5]}],
        }
        run = run_scenario(parse_scenario(data, f"{model}.toml"), run_dir=tmp_path / model)
        assert run.ok, model
        t, y = load_run(run.result.run_dir).signal(plant.outputs[0])
        assert len(t) == 50 and np.all(np.isfinite(y)), model
