"""`rtctl reproduce clutch-2l` end to end (slow: three clutch runs on the simulated clock).

Checks the result keys (exactly those issue 7 names), the plots, and the consistency of the
key values with details.json; the learning figures themselves are measured and reported by
the reproduction, not asserted here beyond the acceptance items (constraints, no NaN, jerk
well below the first engagement's once the pulse is learned).
"""

import json

import pytest

from rtctl.apps.clutch import reproduce_2l as clutch_2l

KEYS = {
    "engagements_to_converge", "first_max_abs_jerk", "final_max_abs_jerk", "final_engagement_time_s",
    "hot_engagements_to_reconverge", "heavy_engagements_to_reconverge", "fill_task_exec_p99_us",
    "slip_task_exec_p99_us", "uncertified_fill_steps", "constraint_violations",
    "parameters_on_clamp_after_convergence",
}


@pytest.mark.slow
def test_reproduce_clutch_2l_keys_plots_and_acceptance(tmp_path, monkeypatch):
    monkeypatch.setattr(clutch_2l, "N_NOMINAL", 16)
    monkeypatch.setattr(clutch_2l, "N_ROBUST", 3)
    res = clutch_2l.run(tmp_path, lambda m: None)
    assert set(res) == KEYS
    for f in ("fig5_13_parameters.png", "fig5_14_engagements.png", "fig5_15_robustness.png", "details.json"):
        assert (tmp_path / f).stat().st_size > 1000
    d = json.loads((tmp_path / "details.json").read_text())
    assert res["constraint_violations"] == 0
    assert all(c["nan_samples"] == 0 for c in d["constraints"].values())
    nominal = d["engagements"]["nominal"]
    assert res["first_max_abs_jerk"] == nominal[0]["max_abs_jerk"]
    assert res["final_max_abs_jerk"] < 0.3 * res["first_max_abs_jerk"]  # acceptance 2
    assert nominal[-1]["slip_phase_s"] <= 1.0 + 0.3  # slip phase within ΔT + 0.3 s
    assert res["uncertified_fill_steps"] == sum(d["uncertified_fill_steps"].values())
    # the convergence keys come from the shared criterion applied to the recorded parameters
    from rtctl.apps.clutch.convergence import engagements_to_converge
    hist = [e["params"] for e in nominal]
    assert res["engagements_to_converge"] == engagements_to_converge(hist, clutch_2l.learner_ranges())
    assert (res["parameters_on_clamp_after_convergence"] is None) == (res["engagements_to_converge"] is None)
