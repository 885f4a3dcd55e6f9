"""The two-level wet-clutch controller end to end on the simulated clock, and its parts.

* the fill table equals the same EPSAC QP solved online (table metadata -> EPSAC), on
  parameters sampled from the certified set; the certificate monitor's two policies;
* the runtime spec carries the identified fill model, the committed table that spec;
* closed-loop engagements: the phase sequence, the recorded valve-current switches, (5.34) and
  (5.36) at every step, no NaN, and bit-for-bit repeatability of the whole recording;
* faults (acceptance 6): a pressure sensor that returns NaN and one that freezes, contact never
  detected within the time-out, learning that drives a parameter out of its range — each
  detected, logged, bounded (safe current / clamped parameter), and the next engagement runs.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from rtctl.apps.clutch.metrics import constraint_check, engagements
from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.control.explicit.table import ExplicitTable
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.fill import ClutchFillConfig, ClutchFillTask, epsac_from_table

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "tables" / "clutch_fill_runtime.npz"


def scenario(tmp_path, *, duration_s: float, n_engagements: int, learn: dict | None = None,
             faults: list | None = None, plant: dict | None = None):
    scen = clutch_scenario(clock="sim", n_engagements=n_engagements, learner=learn, sensor_faults=faults, plant=plant,
                           table=str(TABLE), output_dir=str(tmp_path))
    scen.scenario = dataclasses.replace(scen.scenario, duration_s=duration_s)
    return scen


def run(tmp_path, name, **kw):
    r = run_scenario(scenario(tmp_path, **kw), run_dir=tmp_path / name)
    assert r.ok
    return load_run(r.result.run_dir)


# -- the fill law ------------------------------------------------------------------------------


def test_runtime_spec_is_the_identified_fill_model_and_the_table_is_that_spec():
    spec = tomllib.loads((ROOT / "specs" / "clutch_fill_runtime.toml").read_text())
    ident = tomllib.loads((ROOT / "specs" / "clutch_fill_model.toml").read_text())
    assert spec["model"]["A"] == ident["model"]["A"] and spec["model"]["B"] == ident["model"]["B"]
    assert spec["operating_point"]["u"] == ident["units"]["operating_point_current_A"]
    assert spec["operating_point"]["y"] == ident["units"]["operating_point_pressure_bar"]
    table = ExplicitTable.load(TABLE)
    m = table.metadata
    assert m["model"]["A"] == spec["model"]["A"] and m["model"]["D"] == [1.0, -1.0]
    assert m["horizons"] == {"N1": 2, "N2": 10, "Nu": 1} and m["lam"] == 1e-3 and m["penalty"] == "increment"
    op = m["operating_point"]
    assert m["constraints"]["u_min"] == pytest.approx(0.0 - op["u"]) and m["constraints"]["y_max"] == pytest.approx(14.0 - op["y"])
    assert table.parameter_names == ["yhat(t)", "yhat(t-1)", "yhat(t-2)", "u(t-1)", "n(t)", "w"]
    cert = table.certificate
    assert cert["certified"] and cert["kind"] == "recursive" and cert["sets"]


def _certified_samples(table, n, seed=0):
    """Uniform samples of the certified set: rejection from the bounding box of X_F."""
    rng = np.random.default_rng(seed)
    lo, hi = table.feasible_set.bounding_box()
    out = []
    while sum(len(o) for o in out) < n:
        th = lo + (hi - lo) * rng.random((4000, table.n_params))
        _, _, cert = table.evaluate_batch(th)
        out.append(th[cert])
    return np.vstack(out)[:n]


def test_fill_table_equals_the_online_epsac_qp_on_the_certified_set():
    table = ExplicitTable.load(TABLE)
    model, cfg = epsac_from_table(table)
    from rtctl.control.linear.epsac import EPSAC

    ctrl = EPSAC(model, cfg)
    a1, a2, a3 = model.A[1:]
    b2 = model.Bd[2]
    worst = 0.0
    for th in _certified_samples(table, 300):
        res = table.evaluate(th)
        assert res.inside_certified and res.region >= 0
        # EPSAC memory with ŷ(t-1), ŷ(t-2), u(t-1) of θ, u(t-2) = 0 and ŷ(t-3) such that the
        # model recursion gives ŷ(t) = θ0: ŷ(t) = -a1 ŷ(t-1) - a2 ŷ(t-2) - a3 ŷ(t-3) + b2 u(t-2)
        mem = ctrl.mem
        mem.yhat[:] = 0.0
        mem.u[:] = 0.0
        mem.n[:] = 0.0
        mem.e[:] = 0.0
        mem.yhat[0], mem.yhat[1] = th[1], th[2]
        mem.yhat[2] = (-th[0] - a1 * th[1] - a2 * th[2]) / a3
        mem.u[0] = th[3]
        assert abs(ctrl.current_yhat() - th[0]) < 1e-9
        step = ctrl.step(th[0] + th[4], th[5])  # y = ŷ + n
        assert abs(step.n - th[4]) < 1e-9
        worst = max(worst, abs(step.u - float(res.u[0])))
    assert worst < 1e-6


def test_certificate_monitor_counts_and_applies_its_policy(tmp_path):
    for policy, want in (("online_qp", "fallback_solves"), ("safe_current", "safe_steps")):
        cfg = ClutchFillConfig(name="fill", type="clutch_fill", period_ms=1.0, table=str(TABLE), outside_policy=policy,
                               safe_current_A=0.05)
        task = ClutchFillTask(cfg)
        task.configure()
        ins = {cs.P: 2.25, cs.P_REF: 5.0, cs.PHASE: float(cs.PH_FILL), cs.I_CMD: 0.135}
        out = task.update(0.0, ins)
        assert out["fill.certified[1]"] == 1.0 and task.counters.uncertified_steps == 0
        ins[cs.P] = 13.5  # measured pressure far above the model: |n| beyond the table's n range
        out = task.update(0.001, ins)
        assert out["fill.certified[1]"] == 0.0 and task.counters.uncertified_steps == 1
        assert getattr(task.counters, want) == 1
        if policy == "safe_current":
            assert out[cs.I_CMD] == 0.05
        else:
            assert 0.0 <= out[cs.I_CMD] <= 0.8


# -- closed loop ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nominal")
    return run(tmp, "a", duration_s=7.0, n_engagements=3), run(tmp, "b", duration_s=7.0, n_engagements=3)


def test_engagements_run_the_phase_sequence_within_the_constraints(nominal):
    data, _ = nominal
    engs = engagements(data)
    assert len(engs) == 3 and all(not e.faults for e in engs)
    assert all(np.isfinite(e.engagement_time_s) and e.torque_peak_Nm > 0 for e in engs)
    # learning acts: the overfilled first engagement shortens the pulse
    assert engs[1].params["p_wid[s]"] < engs[0].params["p_wid[s]"]
    c = constraint_check(data)
    assert c["violations"] == 0 and c["nan_samples"] == 0 and c["i_5_34"] == 0 and c["i_5_36"] == 0
    # every source change of the valve current is recorded: default -> fill -> (slip) -> default
    sw = [(s["from"], s["to"]) for s in data.meta["signal_switches"] if s["signal"] == cs.I_CMD]
    assert sw[0] == ("none", "default")
    assert sw.count(("default", "fill")) == 3
    assert all(b != a for a, b in sw)
    g = data.signals["g1ms"]
    src = g["clutch.i_cmd.source[1]"]
    ph = g[cs.PHASE]
    assert np.all(src[ph == cs.PH_FILL] == 0) and np.all(src[ph == cs.PH_SLIP] == 1)
    assert np.all(g[cs.I_CMD][(ph != cs.PH_FILL) & (ph != cs.PH_SLIP)] == 0.0)


def test_the_simulated_clock_is_bit_for_bit_repeatable(nominal):
    a, b = nominal
    for grp in a.signals:
        assert a.signals[grp].columns == b.signals[grp].columns
        for sig, v in a.signals[grp].values.items():
            assert np.array_equal(v, b.signals[grp][sig], equal_nan=True), f"{grp} {sig}"
    assert a.meta["signal_switches"] == b.meta["signal_switches"]


# -- faults (acceptance 6) -----------------------------------------------------------------------


def test_pressure_sensor_nan_and_frozen_are_detected_and_the_next_engagement_runs(tmp_path):
    # start times of the first two engagements without faults (the runs are deterministic up
    # to the fault): NaN from 60 ms into engagement 0's fill, frozen from 60 ms into engagement 1's
    probe = engagements(run(tmp_path, "probe", duration_s=3.5, n_engagements=2))
    t_fill0, t_fill1 = probe[0].t_start_s, probe[1].t_start_s
    faults = [{"signal": cs.P, "t_s": t_fill0 + 0.06, "duration_s": 0.02}]
    data = run(tmp_path, "nan", duration_s=6.0, n_engagements=3, faults=faults)
    engs = engagements(data)
    assert engs[0].faults == ["sensor_fault"] and not engs[1].faults and not engs[2].faults
    seq = data.task_counters["seq"]
    assert seq["sensor_faults"] == 1 and seq["aborted_engagements"] == 1 and "sensor_fault" in seq["last_fault"]
    g = data.signals["g1ms"]
    t = g.t_s
    k = int(np.searchsorted(t, t_fill0 + 0.06))
    # the stale-input policy holds the last reading for stale_timeout_ms (10), then aborts
    n = 10
    assert np.all(g[cs.PHASE][k:k + n] == cs.PH_FILL) and seq["stale_aborts"] == 1
    assert g[cs.PHASE][k + n] == cs.PH_ABORT and g[cs.I_CMD][k + n] == 0.0  # safe current
    assert data.task_counters["learn"]["faulted_records"] == 1
    # the parameters are kept after the faulted engagement (no learning from it)
    assert engs[1].params == engs[0].params
    # frozen pressure in engagement 1's fill
    faults = [{"signal": cs.P, "t_s": t_fill1 + 0.06, "duration_s": 0.1, "kind": "freeze"}]
    data = run(tmp_path, "frozen", duration_s=6.0, n_engagements=3, faults=faults)
    engs = engagements(data)
    assert not engs[0].faults and engs[1].faults == ["sensor_fault"] and not engs[2].faults
    assert "frozen" in data.task_counters["seq"]["last_fault"]
    assert np.isfinite(engs[2].engagement_time_s)


def test_contact_never_detected_times_out_to_the_safe_current_and_the_next_engagement_runs(tmp_path):
    # both encoders stuck (output 0 rpm, input 800 rpm) through engagement 0: the slip and the
    # input speed never move, so neither drag nor contact (the input-speed dip) is seen; the
    # time-out after t_switch aborts the engagement
    faults = [{"signal": cs.W_OUT, "t_s": 0.45, "duration_s": 1.5, "value": 0.0},
              {"signal": cs.W_IN, "t_s": 0.45, "duration_s": 1.5, "value": 800.0}]
    data = run(tmp_path, "timeout", duration_s=5.0, n_engagements=2, faults=faults)
    engs = engagements(data)
    assert engs[0].faults == ["contact_timeout"]
    seq = data.task_counters["seq"]
    assert seq["contact_timeouts"] == 1 and "contact_timeout" in seq["last_fault"]
    g = data.signals["g1ms"]
    ph = g[cs.PHASE]
    assert np.any(ph == cs.PH_ABORT) and np.all(g[cs.I_CMD][ph == cs.PH_ABORT] == 0.0)
    t_abort = g.t_s[np.argmax(ph == cs.PH_ABORT)]
    assert t_abort - engs[0].t_start_s == pytest.approx(engs[0].params["p_wid[s]"] + 0.1 + 0.5, abs=0.003)
    # the censored contact time moved p_low within its range; engagement 1 makes contact
    assert 3.0 <= engs[1].params["p_low[bar]"] <= 12.0
    assert not engs[1].faults and np.isfinite(engs[1].t_contact_s) and np.isfinite(engs[1].engagement_time_s)


def test_learning_out_of_range_is_clamped_logged_and_the_next_engagement_runs(tmp_path):
    # the gate of (5.24) off: the first (overfilled) engagement's contact falls in the pulse
    data = run(tmp_path, "clamp", duration_s=5.0, n_engagements=2, learn={"eta2": -1000.0, "p_low_gate": False})
    engs = engagements(data)
    learn = data.task_counters["learn"]
    assert learn["clamped_parameters"] >= 1 and "clamped p_low[bar]" in learn["last_fault"]
    assert engs[1].params["p_low[bar]"] == 3.0  # the range's lower end, not the proposal
    assert np.isfinite(engs[1].engagement_time_s) and not engs[1].faults


def test_one_variable_active_set_is_exact_against_osqp_and_a_grid():
    # EPSAC with Nu = 1 (the fill law online): ½hx² + fx on {m x <= n} is the clipped
    # unconstrained minimiser (remark 5.2.2); compared with OSQP and a dense grid search
    from rtctl.control.qp import ActiveSetQP, OSQPBackend, QPStatus

    rng = np.random.default_rng(2)
    aset, osqp = ActiveSetQP(), OSQPBackend()
    grid = np.linspace(-20, 20, 100_001)
    for _ in range(120):
        h, f = rng.uniform(0.1, 5.0), rng.normal(0, 3)
        m = rng.normal(0, 1, 6)
        n = rng.uniform(-1, 2, 6)
        res = aset.solve(np.array([[h]]), np.array([f]), m[:, None], n)
        feas = np.all(np.outer(grid, m) <= n, axis=1)
        if not feas.any():
            assert res.status is QPStatus.INFEASIBLE
            continue
        g = grid[feas]
        best = g[np.argmin(0.5 * h * g**2 + f * g)]
        assert res.ok and abs(res.x[0] - best) < 5e-4
        ref = osqp.solve(np.array([[h]]), np.array([f]), m[:, None], n)
        if ref.ok:
            assert abs(res.x[0] - ref.x[0]) < 1e-3 * max(1.0, abs(ref.x[0]))
