"""Task-level fault handling: NaN / out-of-range sensors, exceptions, safe outputs."""

import math

import numpy as np

from plants.msd import MSDDiscrete
from rtctl.rig.scenario import build_task, load_scenario, scenario_path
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


# -- observability hooks (release_fault, mode/context outputs) ------------------------------

from rtctl.tasks import FaultAction, FaultCode, decode_fault, fault_code  # noqa: E402
import pytest  # noqa: E402


class _Flaky(Task):
    """Raises at t = 0.02, returns NaN at t = 0.03, flags a solver failure at t = 0.04."""

    def __init__(self, policy):
        super().__init__("flaky", ("a.x[1]",), ("a.y[1]", "a.mode[1]"), fault_policy=policy,
                         mode_outputs=("a.mode[1]",), context_outputs=("a.y[1]",))

    def step(self, t, inputs):
        k = round(t * 100)
        if k == 2:
            raise RuntimeError("boom")
        if k == 4:
            self.flag_fault(FaultCode.SOLVER_FAILURE)
        return {"a.y[1]": math.nan if k == 3 else float(k), "a.mode[1]": 0.0}


@pytest.mark.parametrize("policy", [FaultPolicy.HOLD, FaultPolicy.SAFE])
def test_release_fault_names_the_fault_and_the_policy_action_of_each_release(policy):
    task = _Flaky(policy)
    got = []
    for k, x in enumerate([0.0, 0.0, 0.0, 0.0, 0.0, math.nan, 0.0]):
        task.update(k * 0.01, {"a.x[1]": x})
        got.append(decode_fault(task.release_fault))
    act = FaultAction.HELD if policy is FaultPolicy.HOLD else FaultAction.SAFE
    assert got == [
        (FaultCode.NONE, FaultAction.NONE),
        (FaultCode.NONE, FaultAction.NONE),
        (FaultCode.EXCEPTION, act),
        (FaultCode.NONFINITE_OUTPUT, act),
        (FaultCode.SOLVER_FAILURE, FaultAction.NONE),  # handled by the task: its outputs published
        (FaultCode.NAN_INPUT, act),
        (FaultCode.NONE, FaultAction.NONE),
    ]
    c = task.counters
    assert c.exceptions == 2 and c.nan_inputs == 1
    assert (c.held_output_releases if policy is FaultPolicy.HOLD else c.safe_output_releases) == 3


def test_hold_before_any_good_release_is_recorded_as_safe():
    task = _Flaky(FaultPolicy.HOLD)
    task.update(0.0, {"a.x[1]": math.nan})
    assert decode_fault(task.release_fault) == (FaultCode.NAN_INPUT, FaultAction.SAFE)
    assert task.counters.safe_output_releases == 1


def test_fault_code_round_trips_and_fits_int8():
    for code in FaultCode:
        for action in FaultAction:
            v = fault_code(code, action)
            assert 0 <= v <= 127 and decode_fault(v) == (code, action)


def test_mode_and_context_outputs_must_be_outputs():
    t = _Flaky(FaultPolicy.HOLD)
    assert t.mode_outputs == ("a.mode[1]",) and t.context_outputs == ("a.y[1]",)

    class Bad(Task):
        def step(self, t, inputs):
            return {}

    with pytest.raises(ValueError, match="mode_outputs names 'b.z\\[1\\]'.*not one of its outputs"):
        Bad("bad", (), ("b.y[1]",), mode_outputs=("b.z[1]",))
    with pytest.raises(ValueError, match="context_outputs must be a tuple"):
        Bad("bad", (), ("b.y[1]",), context_outputs="b.y[1]")


def test_epsac_task_declares_status_as_mode_and_context():
    task, cfg = _epsac_task()
    assert task.mode_outputs == ("epsac.status[1]",)
    assert task.context_outputs == ("epsac.qp_iter[1]", "epsac.status[1]")


def test_configure_warms_up_without_changing_the_loop_or_the_counters():
    """configure() runs every solver (the relaxed one too) and buffer once; afterwards the
    task behaves exactly like a controller that was never warmed up, and counts nothing."""
    from rtctl.control.linear.epsac import EPSAC

    task, cfg = _epsac_task()
    assert task.counters.as_dict() == type(task.counters)().as_dict()
    fresh = EPSAC(task.model, cfg.epsac_config(), u0=cfg.u0)
    plant = MSDDiscrete()
    y = plant.output()["msd.y[mm]"]
    for k in range(300):
        w = 1.8 if (k // 75) % 2 == 0 else -1.8
        out = task.update(k * 0.01, {cfg.measurement: y, cfg.setpoint: w})
        assert abs(out[cfg.output] - fresh.step(y, w).u) <= 1e-12, k
        y = plant.step(0.01, {"msd.u[N]": out[cfg.output], "msd.n[mm]": 0.0})["msd.y[mm]"]
