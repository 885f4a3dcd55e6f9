"""Metric extractors on a real run directory, each checked against a second computation."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from rtctl.campaign.case import CaseRequest, run_case
from rtctl.campaign.metrics import evaluate_metrics
from rtctl.campaign.metrics.basic import (
    ConstraintMetric, CounterMetric, SettlingMetric, SignalMetric, TrackingMetric,
    extract_constraint, extract_counter, extract_settling, extract_signal, extract_tracking,
)
from rtctl.campaign.metrics.timing import TimingMetric, extract_timing
from rtctl.campaign.spec import load_campaign
from rtctl.campaign.version import code_version
from rtctl.rig.run import report_text, run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.rig.scenario import load_scenario
from tests.test_campaign_spec import MSD


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("m") / "run"
    scen = load_scenario(MSD)
    run_scenario(scen, clock="sim", duration_s=6.0, run_dir=d)
    return load_run(d)


def test_signal_stats_against_plain_python(run):
    t, y = run.signal("msd.y[mm]")
    got = extract_signal(run, SignalMetric("msd.y[mm]", ["min", "max", "mean", "rms", "max_abs", "final", "iae", "nan_count"], 1.0, 5.0))
    sel = [(ti, yi) for ti, yi in zip(t.tolist(), y.tolist()) if 1.0 - 1e-12 <= ti <= 5.0 + 1e-12]
    ys = [v for _, v in sel]
    assert got["min[mm]"] == min(ys) and got["max[mm]"] == max(ys) and got["final[mm]"] == ys[-1]
    assert got["mean[mm]"] == pytest.approx(sum(ys) / len(ys), rel=1e-12)
    assert got["rms[mm]"] == pytest.approx(math.sqrt(sum(v * v for v in ys) / len(ys)), rel=1e-12)
    assert got["max_abs[mm]"] == max(abs(v) for v in ys)
    iae = sum(abs(sel[i][1]) * (sel[i + 1][0] - sel[i][0]) for i in range(len(sel) - 1))
    assert got["iae[mm*s]"] == pytest.approx(iae, rel=1e-12)
    assert got["nan_count[1]"] == 0


def test_constraints_agree_with_the_run_report(run):
    """Violation counts == the ones `rtctl report` prints (an independent implementation)."""
    text = report_text(run.run_dir)
    for sig, lo, hi in (("msd.u[N]", -1.0, 1.0), ("msd.y[mm]", -2.0, 2.0)):
        m = re.search(re.escape(sig) + r".*violations (\d+)", text)
        assert m, text
        got = extract_constraint(run, ConstraintMetric(sig, lo, hi))
        assert got["violations[1]"] == int(m.group(1))
    # a tight bound is violated: count and worst excursion by brute force
    _, y = run.signal("msd.y[mm]")
    got = extract_constraint(run, ConstraintMetric("msd.y[mm]", -1.0, 1.0))
    assert got["violations[1]"] == sum(1 for v in y if v < -1.0 - 1e-9 or v > 1.0 + 1e-9) > 0
    assert got["max_violation[mm]"] == pytest.approx(max(max(v - 1.0, -1.0 - v) for v in y))


def test_settling_against_a_brute_force_scan(run):
    t, y = run.signal("msd.y[mm]")
    got = extract_settling(run, SettlingMetric("msd.y[mm]", t_step_s=2.0, t_end_s=4.49, reference="msd.w[mm]", band_rel=0.1))
    y0 = y[t <= 2.0][-1]
    target = -1.5  # the default scenario's set-point from t = 2 s
    band = 0.1 * abs(target - y0)
    ts = math.inf
    for i in range(len(t)):  # first time after which every sample up to t_end is in the band
        if t[i] < 2.0 - 1e-12 or t[i] > 4.49:
            continue
        if all(abs(y[j] - target) <= band for j in range(i, len(t)) if t[j] <= 4.49):
            ts = t[i] - 2.0
            break
    assert got["settling_time[s]"] == pytest.approx(ts, abs=1e-12)
    win = y[(t >= 2.0) & (t <= 4.49)]
    assert got["overshoot[1]"] == pytest.approx(max(0.0, float(np.max(-(win - target))) / abs(target - y0)))
    never = extract_settling(run, SettlingMetric("msd.y[mm]", t_step_s=2.0, t_end_s=2.05, target=-1.5, band=1e-3))
    assert never["settling_time[s]"] == math.inf


def test_tracking_and_counters(run):
    t, y = run.signal("msd.y[mm]")
    tw, w = run.signal("msd.w[mm]")
    assert np.array_equal(t, tw)  # same group: no hold needed for this check
    got = extract_tracking(run, TrackingMetric("msd.y[mm]", "msd.w[mm]", ["rms_error", "max_abs_error", "mean_error"]))
    e = y - w
    assert got["rms_error[mm]"] == pytest.approx(float(np.sqrt(np.mean(e**2))))
    assert got["max_abs_error[mm]"] == float(np.max(np.abs(e)))
    counters = json.loads((run.run_dir / "task_counters.json").read_text())
    total = sum(v for c in counters.values() for k, v in c.items() if isinstance(v, int))
    assert extract_counter(run, CounterMetric(task="*"))["count[1]"] == total
    with pytest.raises(ValueError):
        extract_counter(run, CounterMetric(task="epsac", counter="no_such_counter"))
    exec_max = extract_timing(run, TimingMetric(task="epsac", quantity="exec", stat="max"))["exec_max[us]"]
    raw = run.raw["g10ms"]
    j = raw.tasks.index("epsac")
    assert exec_max == pytest.approx((raw.task_end_ns[:, j] - raw.task_start_ns[:, j]).max() / 1e3)


def test_a_metric_that_cannot_be_computed_is_a_failed_case(tmp_path):
    """run_case never raises for a case's own failure: status failed, error named."""
    f = tmp_path / "c.toml"
    f.write_text("""
[campaign]
name = "t"
scenario = "msd-epsac"
[fixed]
"scenario.duration_s" = 3.0
[[param]]
path = "task.epsac.horizons.N2"
values = [8]
[[metric]]
name = "late"
kind = "signal"
signal = "msd.y[mm]"
t_from_s = 2.5
""")
    c = load_campaign(f)
    case = c.cases[0]
    ok = run_case(CaseRequest(case.case_id, case.scenario, str(tmp_path / "s.toml"), tuple(c.metrics), c.code_version))
    assert ok.status == "ok" and ok.run_status == "completed" and "run.json" in ok.files
    short = dict(case.scenario, scenario=dict(case.scenario["scenario"], duration_s=2.0))
    bad = run_case(CaseRequest(case.case_id, short, str(tmp_path / "s.toml"), tuple(c.metrics), c.code_version))
    assert bad.status == "failed" and "metric 'late'" in bad.error and "no sample" in bad.error
    assert math.isnan(bad.metrics["late.min[mm]"])
    other = run_case(CaseRequest(case.case_id, case.scenario, "s.toml", tuple(c.metrics), "rtctl 0+other"))
    assert other.status == "failed" and code_version() in other.error and not other.files
    values, errors = evaluate_metrics(load_run_from_files(tmp_path / "r", ok.files), c.metrics)
    assert not errors and values == ok.metrics


def load_run_from_files(d, files):
    for rel, data in files.items():
        p = d / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return load_run(d)
