"""Task-level fault handling: NaN / out-of-range sensors, exceptions, safe outputs."""

import math

import numpy as np

from plants.msd import MSDDiscrete
from rtctl.scenario import build_task, load_scenario, scenario_path
from rtctl.tasks import FaultPolicy, Task


def _epsac_task():
    scen = load_scenario(scenario_path("msd_epsac.toml"))
    cfg = next(t for t in scen.tasks if t.type == "epsac")
    task = build_task(cfg)
    task.configure()
    return task, cfg


def _run_loop(task, cfg, faults: dict[int, float], steps=400):
    plant = MSDDiscrete()
    y = plant.output()["msd.y[mm]"]
    ys, us = [], []
    for k in range(steps):
        meas = faults.get(k, y)
        out = task.update(k * 0.01, {cfg.measurement: meas, cfg.setpoint: 1.0})
        u = out[cfg.output]
        y = plant.step(0.01, {"msd.u[N]": u, "msd.n[mm]": 0.0})["msd.y[mm]"]
        ys.append(y)
        us.append(u)
    return np.array(ys), np.array(us)


def test_nan_and_out_of_range_sensor_are_counted_held_and_the_loop_recovers():
    task, cfg = _epsac_task()
    faults = {100: math.nan, 101: math.nan, 150: 1e6, 151: -math.inf}
    ys, us = _run_loop(task, cfg, faults)
    c = task.counters
    assert c.nan_inputs == 3 and c.out_of_range_inputs == 1
    assert c.held_output_releases == 4 and c.exceptions == 0
    assert us[100] == us[99] and us[101] == us[99]  # HOLD policy
    assert np.all(np.abs(us) <= 1 + 1e-9) and np.all(np.isfinite(ys))
    assert abs(ys[-1] - 1.0) < 1e-3  # memory stayed consistent: still offset free


def test_fault_free_run_is_unaffected_by_the_fault_machinery():
    t1, cfg = _epsac_task()
    t2, _ = _epsac_task()
    y1, u1 = _run_loop(t1, cfg, {})
    y2, u2 = _run_loop(t2, cfg, {5: 0.0 + y1[4]})  # "fault" equal to the true value: no fault
    assert np.array_equal(u1, u2)


class _Exploding(Task):
    def __init__(self):
        super().__init__("boom", ("a.x[1]",), ("a.y[1]",), fault_policy=FaultPolicy.SAFE)
        self.calls = 0

    def step(self, t_s, inputs):
        self.calls += 1
        if self.calls % 2 == 0:
            raise RuntimeError("solver exploded")
        return {"a.y[1]": 1.0}

    def safe_outputs(self):
        return {"a.y[1]": -5.0}


def test_exceptions_are_contained_and_the_safe_policy_applies():
    t = _Exploding()
    outs = [t.update(k, {"a.x[1]": 0.0})["a.y[1]"] for k in range(6)]
    assert outs == [1.0, -5.0, 1.0, -5.0, 1.0, -5.0]
    assert t.counters.exceptions == 3 and t.counters.safe_output_releases == 3
    assert "solver exploded" in t.counters.last_fault
