"""The 2L-ILC in the rate-group runtime (rtctl/scenarios/clutch_2l_ilc.toml), against the trial
bench's 2L-ILC (rtctl.apps.clutch.learn.ilc_clutch: ILCLowLevel + ILCHighLevel, the parts
run_2l_ilc is made of) as the second computation:

* every runtime engagement plays the bench's feedforward, and re-run on the bench from the same
  plant state (the run's recorded commands replayed into a fresh plant up to its pre-roll) it
  gives the same score, the same (B.1) tracking errors, the same cues and the same high-level
  parameters, bit for bit;
* a short runtime run reduces the tracking error;
* a bad method name or key exits 2 naming the key.
"""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from plants.clutch import I_CMD, RESET, WetClutch
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.ilc_runtime import CUE_FIELDS, PARAM_NAMES, ilcrec
from rtctl.apps.clutch.learn.bench import T_PRE_S, TS_S, Conditions, applied_current, run_trial
from rtctl.apps.clutch.learn.cues import trial_record
from rtctl.apps.clutch.learn.ilc_clutch import ILC2LConfig, ILCHighLevel, ILCLowLevel
from rtctl.apps.clutch.profile_task import PH_PRE
from rtctl.apps.clutch.reference import t_switch
from rtctl.rig.run import run_scenario
from rtctl.rig.scenario import parse_scenario, scenario_path
from rtctl.runtime.recorder import load_run
from tests.scenario_edits import run_edited_scenario

SCENARIO = "clutch_2l_ilc.toml"


def _run(tmp_path, duration_s=None, n_engagements=None):
    path = scenario_path(SCENARIO)
    data = tomllib.loads(Path(path).read_text())
    if duration_s:
        data["scenario"]["duration_s"] = duration_s
    if n_engagements:
        data["task"][0]["n_engagements"] = n_engagements
    r = run_scenario(parse_scenario(data, str(path)), run_dir=tmp_path / "ilc")
    run = load_run(r.result.run_dir)
    assert run.status == "completed"
    return run, data


def _by_engagement(run, signal):
    """``signal`` after each supervisor update, by engagement index (from for_engagement)."""
    _, n = run.signal("learn.for_engagement[1]")
    _, v = run.signal(signal)
    return {int(a) - 1: float(b) for a, b in zip(n, v) if a > 0}


def _bench_config(data) -> ILC2LConfig:
    t, hl = data["task"][0], data["task"][1]["ilc"]
    return ILC2LConfig(alpha_fill=t["alpha_fill"], q_fill_Hz=t["q_fill_Hz"], alpha_slip=t["alpha_slip"],
                       q_slip_Hz=t["q_slip_Hz"], slope_anchor=t["slope_anchor"], high_level_every=hl["high_level_every"],
                       block_cues=hl["block_cues"], drag_bracket=hl["drag_bracket"])


def _obs(x):
    return float(x) if np.isfinite(x) else cs.NOT_OBSERVED


def test_runtime_2l_ilc_equals_the_bench_2l_ilc_on_the_replayed_trials(tmp_path):
    n_eng = 11  # two high-level updates (after engagements 4 and 9) and one engagement after them
    run, data = _run(tmp_path, duration_s=24.0, n_engagements=n_eng)
    p = data["plant"][0]["params"]
    cond = Conditions(p["temperature_C"], p["J_out_kgm2"], p["noise_seed"])
    cfg = _bench_config(data)
    _, i_cmd = run.signal(cs.I_CMD)
    _, reset = run.signal(cs.RESET)
    _, phase = run.signal(cs.PROFILE_PHASE)
    starts = np.flatnonzero((phase[1:] == PH_PRE) & (phase[:-1] != PH_PRE)) + 1
    count = run.signal(cs.prec("count"))[1]
    assert int(count[-1]) == n_eng
    params_rt = {n: _by_engagement(run, f"learn.{n}") for n in PARAM_NAMES}
    rms_rt = {n: _by_engagement(run, f"learn.{n}") for n in ("rms_fill[bar]", "rms_slip[1]", "rms_fill_all[bar]")}
    updates_rt = _by_engagement(run, "learn.high_level_updates[1]")
    low, high = ILCLowLevel(cfg), ILCHighLevel(cfg)  # the bench's 2L-ILC, told the bench's re-run of each engagement
    n_pre = int(round(T_PRE_S / TS_S))
    p_wid = []
    for e in range(n_eng):
        params = dict(high.params)
        p_wid.append(params["p_wid[s]"])
        cur = low.current(params)
        j0 = int(starts[e])
        k = int(np.flatnonzero(count >= e + 1)[0])
        rec = {f: float(run.signal(cs.prec(f))[1][k]) for f, _ in cs.PREC_FIELDS}
        cues = {a: float(run.signal(ilcrec(n, u))[1][k]) for n, u, a in CUE_FIELDS}
        n = int(rec["samples"])
        # the runtime played the bench's feedforward (the learned corrections included)
        np.testing.assert_array_equal(i_cmd[j0 + n_pre: j0 + n_pre + n], applied_current(cur.current_A)[:n])
        plant = WetClutch(cond.params())
        for j in range(j0):
            plant.step(1e-3, {I_CMD: float(i_cmd[j]), RESET: float(reset[j])})
        tr = run_trial(cur.current_A, cond, plant=plant, slip_phase_start_s=cur.slip_phase_start_s)
        assert (rec["max_jerk"], rec["eng_time"], rec["samples"], rec["unsafe"], rec["n_i_5_36"]) == (
            tr.max_abs_jerk, tr.engagement_time_s, len(tr.t_s), float(tr.unsafe), float(tr.violations["i_5_36"]))
        rf, rs, rf_all = low.learn(cur, tr)
        assert (rms_rt["rms_fill[bar]"][e], rms_rt["rms_slip[1]"][e], rms_rt["rms_fill_all[bar]"][e]) == (rf, rs, rf_all)
        tr_rec = trial_record(e, params, tr, t_switch(params["p_wid[s]"]), slope_anchor=cfg.slope_anchor)
        assert cues == {a: _obs(getattr(tr_rec, a)) for _, _, a in CUE_FIELDS}
        high.observe(tr_rec)
        # the supervisor's high level published what the bench's computes from the same cues
        assert {n: params_rt[n][e] for n in PARAM_NAMES} == high.params
        assert updates_rt[e] == high.updates
    assert high.updates == 2 and len(set(p_wid)) == 3  # the high level moved the references twice


def test_a_short_2l_ilc_run_in_the_runtime_reduces_the_tracking_error(tmp_path):
    run, data = _run(tmp_path)  # 20 engagements from the static inverse
    n = data["task"][0]["n_engagements"]
    every = data["task"][1]["ilc"]["high_level_every"]
    fill = _by_engagement(run, "learn.rms_fill[bar]")
    slip = _by_engagement(run, "learn.rms_slip[1]")
    assert sorted(fill) == list(range(n))
    f = np.array([fill[e] for e in range(n)])
    s = np.array([slip[e] for e in range(n)])
    # (B.1) within the first block (references fixed): the fill error falls
    assert f[every - 1] < 0.5 * f[0], f
    # over the run, with the high level moving the references every block
    assert np.median(f[every:]) < 0.6 * f[0], f
    assert np.mean(s[-every:]) < 0.3 * np.mean(s[:every]), s
    assert _by_engagement(run, "learn.high_level_updates[1]")[n - 1] == n // every
    assert run.task_counters["ilc"]["unsafe_engagements"] == 0
    # the run summary's review: the engagements, what each ran with, the tracking rms
    from rtctl.apps.clutch.profile_review import REVIEW, profile_engagements

    engs = profile_engagements(run)
    assert len(engs) == n
    p_wid = _by_engagement(run, "learn.p_wid[s]")
    assert [e["params"]["p_wid[s]"] for e in engs[1:]] == [p_wid[e] for e in range(n - 1)]
    line = next(ln for ln in REVIEW.summary_lines(run) if ln.startswith("2L-ILC tracking rms"))
    assert f"slip first {every} mean {np.mean(s[:every]):.3f}, last {every} mean {np.mean(s[-every:]):.3f}" in line


@pytest.mark.parametrize("old,new,key,words", [
    ('learner = "2l_ilc"', 'learner = "2l_ilcc"', "task[1].learner", "unknown learner '2l_ilcc'"),
    ("alpha_fill = 0.5", "alpha_fill = 3.0", "task[0].alpha_fill", "fails the monotonic-convergence condition (B.2)"),
    ("block_cues = 5", "block_cues = 0", "task[1].ilc.block_cues", "block_cues must be an integer >= 1"),
    ('slope_anchor = "switch"', 'slope_anchor = "later"', "task[0].slope_anchor", "slope_anchor must be 'switch' or"),
])
def test_a_bad_2l_ilc_method_or_key_is_refused_by_key_with_exit_2(tmp_path, old, new, key, words):
    r = run_edited_scenario(tmp_path, SCENARIO, old, new)
    assert r.returncode == 2, r.stderr
    assert f"key '{key}'" in r.stderr and words in r.stderr, r.stderr
    assert not (tmp_path / "run").exists()
