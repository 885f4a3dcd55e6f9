"""The closed-loop clutch-robustness campaign and its per-engagement metric kind
(rtctl.apps.clutch.campaign_metrics), each figure checked against a second computation: the
engagement list of rtctl.apps.clutch.metrics, the tasks' own counters, the raw signals and the
plant's ground truth, and a run with one engagement more."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.campaign.metrics import evaluate_metrics
from rtctl.apps.clutch.campaign_metrics import ClutchEngagementMetric, extract_clutch
from rtctl.campaign.spec import load_campaign
from rtctl.campaign.store import read_table
from rtctl.apps.clutch.metrics import SLIP_BAND, engagements
from rtctl.errors import ConfigError
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.rig.scenario import parse_scenario
from rtctl.apps.clutch import signals as cs
from tests.test_campaign_run import ENV, ROOT, signals_equal

CAMPAIGN = "clutch-robustness"
PARAMS = ("p_wid[s]", "p_low[bar]", "s_init[1]", "s_dot_init[1/s]")


def case_scenario(index: int, n_engagements: int, sensor_faults: list | None = None):
    """Case ``index`` of the shipped campaign with ``n_engagements`` engagements."""
    c = load_campaign(CAMPAIGN, limit=index + 1)
    data = copy.deepcopy(c.cases[index].scenario)
    data["scenario"]["duration_s"] = 0.5 + 2.7 * n_engagements
    next(t for t in data["task"] if t["name"] == "seq")["n_engagements"] = n_engagements
    if sensor_faults:
        data["plant"][0]["sensor_faults"] = sensor_faults
    return parse_scenario(data, c.scenario_file)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Case 2 of the campaign (33 C, 20.6 kg m², valve gain 0.90: the pressure overshoots
    (5.34) in the fill), with 3 and with 2 engagements."""
    d = tmp_path_factory.mktemp("clutch")
    out = {}
    for n in (3, 2):
        run_scenario(case_scenario(2, n), clock="sim", run_dir=d / f"n{n}")
        out[n] = load_run(d / f"n{n}")
    return out


def test_worst_and_last_engagement_agree_with_clutch_metrics(runs):
    run = runs[3]
    got = extract_clutch(run, ClutchEngagementMetric())
    engs = engagements(run)
    assert len(engs) == 3 and got["engagements[1]"] == 3
    for col, attr in (("engagement_time", "engagement_time_s"), ("slip_phase", "slip_phase_s"),
                      ("max_abs_jerk", "max_abs_jerk"), ("torque_peak", "torque_peak_Nm")):
        unit = {"engagement_time": "s", "slip_phase": "s", "max_abs_jerk": "1/s2", "torque_peak": "Nm"}[col]
        vals = [getattr(e, attr) for e in engs]
        assert all(math.isfinite(v) for v in vals)
        assert got[f"{col}_worst[{unit}]"] == max(vals)
        assert got[f"{col}_last[{unit}]"] == vals[-1]
    skip = extract_clutch(run, ClutchEngagementMetric(skip_first=1))
    assert skip["max_abs_jerk_worst[1/s2]"] == max(e.max_abs_jerk for e in engs[1:])


def test_figures_agree_with_raw_signals_counters_and_ground_truth(runs):
    run = runs[3]
    got = extract_clutch(run, ClutchEngagementMetric())
    g = run.signals["g1ms"]
    t, ph, idx = g.t_s, g[cs.PHASE], g[cs.ENG_INDEX]
    in_eng = (ph == cs.PH_FILL) | (ph == cs.PH_SLIP)
    # torque peak: max |torque| over each engagement's fill and slip samples
    peaks = [float(np.max(np.abs(g[cs.TORQUE][in_eng & (idx == k)]))) for k in range(3)]
    assert got["torque_peak_worst[Nm]"] == max(peaks) and got["torque_peak_last[Nm]"] == peaks[-1]
    # engagement time against the plant's true lock-up (sensor-based detection: within 20 ms)
    locked = g["clutch.locked_true[1]"] > 0.5
    for e in engagements(run):
        t_true = float(t[np.flatnonzero(locked & (t >= e.t_start_s))[0]]) - e.t_start_s
        assert abs(e.engagement_time_s - t_true) < 0.02, (e.index, e.engagement_time_s, t_true)
    # counts: the sequencer's and the fill task's own counters
    counters = json.loads((run.run_dir / "task_counters.json").read_text())
    assert got["engagements[1]"] == counters["seq"]["engagements"]
    assert got["aborted[1]"] == counters["seq"]["aborted_engagements"] == 0
    assert got["uncertified_fill_steps[1]"] == counters["fill"]["uncertified_steps"] > 0
    # (5.34)/(5.36) by brute force over the recorded samples
    # (5.34)'s pressure on the plant's noise-free line pressure, which an in-process run records
    i, p_true, s = g[cs.I_CMD], g[cs.P_LINE_TRUE], g[cs.SLIP]
    v534 = sum(1 for k in np.flatnonzero(in_eng) if not (0.0 <= i[k] <= 0.8) or not (0.0 <= p_true[k] <= 14.0))
    v536 = sum(1 for k in np.flatnonzero(ph == cs.PH_SLIP)
               if not (0.15 - 1e-12 <= i[k] <= 0.25 + 1e-12) or not (-SLIP_BAND <= s[k] <= 1.0 + SLIP_BAND))
    assert got["violations_5_34[1]"] == v534 > 0  # this case's fill overshoots 14 bar
    assert got["violations_5_36[1]"] == v536
    assert got["nan_samples[1]"] == 0


def test_learned_parameters_at_the_end_are_the_next_engagements(runs):
    """What the learner holds after engagement 2 of the 2-engagement run is what engagement 3
    of the 3-engagement run (same case, deterministic) ran with; the first two agree."""
    two = extract_clutch(runs[2], ClutchEngagementMetric())
    three = engagements(runs[3])
    for p in PARAMS:
        name, unit = p.split("[")
        assert two[f"{name}_end[{unit}"] == three[2].params[p]
    assert two["engagement_time_worst[s]"] == max(e.engagement_time_s for e in three[:2])
    # zero-phase jerk (filtfilt over the whole record): the record's end leaves a ~1e-12 trace
    assert two["max_abs_jerk_last[1/s2]"] == pytest.approx(three[1].max_abs_jerk, rel=1e-9)


def test_an_aborted_engagement_is_counted_and_ranks_worst(runs, tmp_path):
    """NaN pressure 60 ms into engagement 0's fill: the sequencer aborts it (safe current), the
    next one runs; engagement time inf (never locked up), the NaN readings counted as stale sensor samples."""
    t0 = engagements(runs[2])[0].t_start_s  # deterministic up to the fault
    faults = [{"signal": cs.P, "t_s": t0 + 0.06, "duration_s": 0.02}]
    run_scenario(case_scenario(2, 2, faults), clock="sim", run_dir=tmp_path / "fault")
    run = load_run(tmp_path / "fault")
    got = extract_clutch(run, ClutchEngagementMetric())
    engs = engagements(run)
    assert [e.faults for e in engs] == [["sensor_fault"], []]
    assert got["aborted[1]"] == run.task_counters["seq"]["aborted_engagements"] == 1
    assert got["engagement_time_worst[s]"] == math.inf and got["slip_phase_worst[s]"] == math.inf
    assert got["engagement_time_last[s]"] == engs[1].engagement_time_s < 2.0
    assert got["max_abs_jerk_worst[1/s2]"] == max(e.max_abs_jerk for e in engs)
    nans = sum(int(np.sum(~np.isfinite(v))) for grp in run.signals.values() for v in grp.values.values())
    # every NaN of this run is an injected pressure reading: a stale sensor sample, handled by the
    # sequencer (held, then the abort), none in another signal
    assert got["stale_sensor_samples[1]"] == nans >= 20
    assert got["nan_samples[1]"] == 0
    assert extract_clutch(run, ClutchEngagementMetric(skip_first=1))["engagement_time_worst[s]"] == engs[1].engagement_time_s


@pytest.mark.parametrize("metric, words", [
    ('kind = "clutch_engagements"\nlearner = "lern"\n', ["learner 'lern'", "lern.p_wid[s]"]),
    ('kind = "clutch_engagements"\nskip_first = -1\n', ["skip_first"]),
    ('kind = "clutch_engagements"\nlearnr = "learn"\n', ["learnr"]),
])
def test_bad_metric_configs_name_the_key(tmp_path, metric, words):
    f = tmp_path / "c.toml"
    f.write_text(f'[campaign]\nname = "t"\nscenario = "clutch-2l"\n[[case]]\n"task.seq.n_engagements" = 1\n'
                 f'[[metric]]\nname = "eng"\n{metric}')
    with pytest.raises(ConfigError) as exc:
        load_campaign(f)
    assert "metric[0]" in str(exc.value) and all(w in str(exc.value) for w in words), str(exc.value)


def test_a_scenario_without_a_clutch_sequencer_is_refused(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[campaign]\nname = "t"\nscenario = "msd-epsac"\n[[case]]\n"scenario.duration_s" = 1.0\n'
                 '[[metric]]\nname = "eng"\nkind = "clutch_engagements"\n')
    with pytest.raises(ConfigError) as exc:
        load_campaign(f)
    assert "metric[0]" in str(exc.value) and "clutch sequencer" in str(exc.value)


def test_the_shipped_campaign_is_the_closed_loop_controller_over_the_issue_ranges():
    c = load_campaign(CAMPAIGN)
    assert len(c.cases) == 200
    tasks = {t["type"] for t in c.base["task"]}
    assert {"clutch_sequencer", "clutch_fill", "clutch_slip", "learning_supervisor"} <= tasks
    assert c.base["select"][0]["signal"] == cs.I_CMD
    for path, lo, hi in (("plant.clutch.params.temperature_C", 30.0, 80.0), ("plant.clutch.params.J_out_kgm2", 5.0, 30.0),
                         ("plant.clutch.params.valve_gain_scale", 0.9, 1.1)):
        v = [k.values[path] for k in c.cases]
        assert lo <= min(v) < lo + 0.01 * (hi - lo) and hi - 0.01 * (hi - lo) < max(v) <= hi  # LHS: one draw per stratum


def small_campaign(tmp_path: Path, n_cases: int, n_engagements: int) -> Path:
    """The shipped campaign file with fewer draws and engagements (everything else as shipped)."""
    text = (Path(load_campaign(CAMPAIGN, limit=1).file)).read_text()
    for old, new in (("n = 200\n", f"n = {n_cases}\n"), ('"task.seq.n_engagements" = 4\n', f'"task.seq.n_engagements" = {n_engagements}\n'),
                     ('"scenario.duration_s" = 11.5\n', f'"scenario.duration_s" = {0.5 + 2.7 * n_engagements}\n')):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    f = tmp_path / "clutch_small.toml"
    f.write_text(text)
    return f


def test_two_cases_end_to_end_and_the_worst_reruns_alone_bit_for_bit(tmp_path):
    f = small_campaign(tmp_path, n_cases=2, n_engagements=2)
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "rtctl", "campaign", str(f), "--workers", "2", "--out", str(out), "--json"],
                       capture_output=True, text=True, env=ENV, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["cases"] == 2 and summary["ok"] == 2 and summary["failed"] == 0
    c = load_campaign(f)
    rows = read_table(out / "results.csv")
    for r in rows:
        run = load_run(r["run_dir"])
        values, errors = evaluate_metrics(run, c.metrics)
        assert not errors
        for col in c.metric_columns:
            same_nan = isinstance(r[col], float) and math.isnan(r[col]) and math.isnan(values[col])
            assert r[col] == values[col] or same_nan, col  # NaN: e.g. not converged in 2 engagements
        engs = engagements(run)
        assert r["eng.engagements[1]"] == len(engs) == 2  # the duration holds every engagement
        assert r["eng.engagement_time_worst[s]"] == max(e.engagement_time_s for e in engs)
        assert r["eng.p_wid_end[s]"] == float(run.signal("learn.p_wid[s]")[1][-1])
        # every case starts from the campaign's converged parameters, not the scenario's poor start
        assert engs[0].params["p_wid[s]"] == 0.07324
    text = (out / "summary.txt").read_text()
    assert "eng.engagement_time_worst[s]" in text and "eng.max_abs_jerk_worst[1/s2]" in text
    cmd = next(ln.strip() for ln in text.splitlines() if ln.strip().startswith("rtctl run "))
    scen = Path(cmd.split()[2])
    alone = tmp_path / "alone"
    q = subprocess.run([sys.executable, "-m", "rtctl", "run", str(scen), "--output-dir", str(alone), "-q"],
                       capture_output=True, text=True, env=ENV, timeout=300, cwd=ROOT)
    assert q.returncode == 0, q.stderr
    (rerun,) = [d for d in alone.iterdir() if d.is_dir()]
    assert signals_equal(scen.parent / "run", rerun)


@pytest.mark.slow
def test_the_campaigns_initial_parameters_are_the_nominal_converged_ones():
    """The campaign's start = where the nominal learning settles (rtctl reproduce clutch-2l's
    nominal run, 25 engagements from the poor start): inside the band the parameters move in
    over its last five engagements, widened by the 2 % convergence criterion."""
    from rtctl.apps.clutch.scenarios import clutch_scenario
    from rtctl.apps.clutch.reproduce_2l import N_NOMINAL

    import tempfile

    with tempfile.TemporaryDirectory() as d:
        r = run_scenario(clutch_scenario(n_engagements=N_NOMINAL, output_dir=d), run_dir=Path(d) / "nominal")
        engs = engagements(load_run(r.result.run_dir))
    assert len(engs) == N_NOMINAL
    tl = next(t for t in load_campaign(CAMPAIGN, limit=1).base["task"] if t["name"] == "learn")["two_level"]
    start = {"p_wid[s]": tl["p_wid_s"][2], "p_low[bar]": tl["p_low_bar"][2], "s_init[1]": tl["s_init"][2],
             "s_dot_init[1/s]": tl["s_dot_init_per_s"][2]}
    for p in PARAMS:
        last = [e.params[p] for e in engs[-5:]]
        lo, hi = min(last), max(last)
        margin = 0.02 * max(abs(lo), abs(hi))
        assert lo - margin <= start[p] <= hi + margin, (p, start[p], last)
