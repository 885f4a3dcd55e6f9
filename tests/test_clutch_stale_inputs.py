"""The sequencer's stale-input policy (a CAN frame older than its time-out reads NaN).

A sensor gap of up to ``stale_timeout_ms`` is ridden through on the last valid reading and
counted; one sample longer aborts the engagement to the safe current, and the next engagement
runs. Checked on the task alone, exactly at the threshold, and closed loop on the simulated
clock with the real fill/slip/learning tasks (the fill task reads the sequencer's held pressure).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rtctl.apps.clutch.metrics import constraint_check, engagements
from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.errors import ModelError
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.sequencer import PARAM_NAMES, ClutchSequencer, ClutchSequencerConfig

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "tables" / "clutch_fill_runtime.npz"
LEARNED = {"p_wid[s]": 0.1, "p_low[bar]": 4.0, "s_init[1]": 1.0, "s_dot_init[1/s]": 0.0}


def sequencer(**kw) -> ClutchSequencer:
    cfg = ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0, first_start_s=0.01, rest_s=0.01, **kw)
    seq = ClutchSequencer(cfg)
    seq.configure()
    return seq


def inputs(p: float = 2.0) -> dict[str, float]:
    """An open clutch (input shaft at 800 rpm, output at rest) with engagement 0's parameters."""
    x = {cs.P: p, cs.W_IN: 800.0, cs.W_OUT: 0.0, cs.TORQUE: 0.0, cs.I_CMD: 0.3,
         cs.learned("learn", "for_engagement[1]"): 0.0}
    x.update({cs.learned("learn", n): LEARNED[n] for n in PARAM_NAMES})
    return x


def into_fill(seq: ClutchSequencer) -> float:
    t = 0.0
    for _ in range(100):
        out = seq.update(t, inputs())
        t += 1e-3
        if out[cs.PHASE] == cs.PH_FILL:
            return t
    raise AssertionError("the engagement did not start")


def gap(seq: ClutchSequencer, t: float, n: int, signal: str) -> tuple[list[float], list[float]]:
    """``n`` releases with ``signal`` NaN, then one valid release; the phases and held pressures."""
    phases, held = [], []
    for k in range(n + 1):
        x = inputs(p=2.0 + 0.01 * k)
        if k < n:
            x[signal] = math.nan
        out = seq.update(t, x)
        assert seq.release_fault == 0 and all(math.isfinite(v) for v in out.values())
        phases.append(out[cs.PHASE])
        held.append(out[cs.P_HELD])
        t += 1e-3
    return phases, held


@pytest.mark.parametrize("signal", [cs.P, cs.W_IN, cs.W_OUT])
def test_a_gap_of_the_time_out_is_ridden_through_and_one_more_sample_aborts(signal):
    seq = sequencer(stale_timeout_ms=10.0)
    t = into_fill(seq)
    phases, held = gap(seq, t, 10, signal)
    assert phases == [cs.PH_FILL] * 11  # 10 stale reads held, then the sensor is back
    c = seq.counters
    assert c.stale_reads == 10 and c.stale_releases == 10 and c.stale_max_ms == pytest.approx(10.0) and c.stale_aborts == 0 and c.sensor_faults == 0
    if signal == cs.P:  # the last valid pressure is held, then the new one is used
        assert held[:10] == [2.0] * 10 and held[10] == pytest.approx(2.1)

    seq = sequencer(stale_timeout_ms=10.0)
    t = into_fill(seq)
    phases, _ = gap(seq, t, 11, signal)
    assert phases[:10] == [cs.PH_FILL] * 10 and phases[10] == cs.PH_ABORT  # the 11th stale read aborts
    c = seq.counters
    assert c.stale_reads == 11 and c.stale_aborts == 1 and c.sensor_faults == 1
    assert "stale" in c.last_fault and signal in c.last_fault


def test_a_zero_time_out_aborts_at_the_first_stale_read_and_torque_is_never_held():
    seq = sequencer(stale_timeout_ms=0.0)
    t = into_fill(seq)
    x = inputs()
    x[cs.TORQUE] = math.nan  # illustration only: not a control input, not counted
    assert seq.update(t, x)[cs.PHASE] == cs.PH_FILL and seq.counters.stale_reads == 0
    x[cs.P] = math.nan
    assert seq.update(t + 1e-3, x)[cs.PHASE] == cs.PH_ABORT
    assert seq.counters.stale_aborts == 1


def test_held_readings_are_not_a_frozen_pressure():
    # a 10 ms gap inside a 20 ms frozen-pressure window: the held value must not complete it
    seq = sequencer(stale_timeout_ms=10.0, frozen_ms=12.0)
    t = into_fill(seq)
    x = inputs(p=3.0)
    for k in range(5):  # 5 identical valid readings
        assert seq.update(t, x)[cs.PHASE] == cs.PH_FILL
        t += 1e-3
    y = dict(x, **{cs.P: math.nan})
    for k in range(10):  # held at 3.0 for 10 releases
        assert seq.update(t, y)[cs.PHASE] == cs.PH_FILL
        t += 1e-3
    assert seq.counters.sensor_faults == 0
    for k in range(8):  # the same value again: frozen only counts valid readings (5 + 8 > 12)
        out = seq.update(t, x)
        t += 1e-3
    assert out[cs.PHASE] == cs.PH_ABORT and "frozen" in seq.counters.last_fault and seq.counters.stale_aborts == 0


def test_a_negative_time_out_is_rejected():
    with pytest.raises(ModelError, match="stale_timeout_ms"):
        ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0, stale_timeout_ms=-1.0)


def _run(tmp_path, name, faults, n_engagements=2, duration_s=4.5):
    scen = clutch_scenario(clock="sim", n_engagements=n_engagements, sensor_faults=faults, table=str(TABLE),
                           output_dir=str(tmp_path))
    scen.scenario = dataclasses.replace(scen.scenario, duration_s=duration_s)
    r = run_scenario(scen, run_dir=tmp_path / name)
    assert r.ok
    return load_run(r.result.run_dir)


def test_closed_loop_a_brief_gap_is_ridden_through_and_a_persistent_one_aborts(tmp_path):
    probe = engagements(_run(tmp_path, "probe", [], n_engagements=1, duration_s=2.5))
    t0 = probe[0].t_start_s
    # brief: the pressure reads NaN for 5 ms in the fill, then again for 3 ms in the fill
    brief = [{"signal": cs.P, "t_s": t0 + 0.06, "duration_s": 0.005}, {"signal": cs.P, "t_s": t0 + 0.12, "duration_s": 0.003}]
    data = _run(tmp_path, "brief", brief)
    engs = engagements(data)
    assert [e.faults for e in engs] == [[], []] and all(np.isfinite(e.engagement_time_s) for e in engs)
    seq = data.task_counters["seq"]
    assert seq["stale_reads"] == 8 and seq["stale_releases"] == 8 and seq["stale_max_ms"] == pytest.approx(5.0) and seq["stale_aborts"] == 0
    assert data.task_counters["fill"]["nan_inputs"] == 0  # the fill task used the held pressure
    g = data.signals["g1ms"]
    k = int(np.searchsorted(g.t_s, t0 + 0.06))
    assert np.all(np.isnan(g[cs.P][k:k + 5])) and np.all(g[cs.P_HELD][k:k + 5] == g[cs.P][k - 1])
    assert np.all(g[cs.PHASE][k:k + 5] == cs.PH_FILL) and np.all(g[cs.I_CMD][k:k + 5] > 0.0)
    # the metric: the 8 NaN pressure readings are the driver's stale marker, counted apart; no other
    # recorded signal (held pressure, slip, current, ...) carries a NaN
    c = constraint_check(data)
    assert c["stale_sensor_samples"] == 8 and c["stale_sensor_samples_by_signal"] == {cs.P: 8}
    assert c["nan_samples"] == 0
    # persistent: 30 ms of NaN aborts 10 ms into the gap; engagement 1 runs normally
    data = _run(tmp_path, "persistent", [{"signal": cs.P, "t_s": t0 + 0.06, "duration_s": 0.03}])
    engs = engagements(data)
    assert engs[0].faults == ["sensor_fault"] and not engs[1].faults and np.isfinite(engs[1].engagement_time_s)
    seq = data.task_counters["seq"]
    assert seq["stale_aborts"] == 1 and seq["aborted_engagements"] == 1 and "stale" in seq["last_fault"]
    g = data.signals["g1ms"]
    ph = g[cs.PHASE]
    assert np.all(ph[k:k + 10] == cs.PH_FILL) and ph[k + 10] == cs.PH_ABORT and g[cs.I_CMD][k + 10] == 0.0


def test_a_non_finite_learner_signal_is_a_task_input_fault_not_a_crash():
    from rtctl.tasks import FaultAction, FaultCode, decode_fault

    seq = sequencer()
    t = into_fill(seq)
    good = seq.update(t, inputs())
    x = inputs()
    x[cs.learned("learn", "p_wid[s]")] = math.nan
    out = seq.update(t + 1e-3, x)
    assert decode_fault(seq.release_fault) == (FaultCode.NAN_INPUT, FaultAction.HELD)  # hold: the previous outputs
    assert out == good and seq.counters.nan_inputs == 1 and seq.counters.stale_reads == 0
