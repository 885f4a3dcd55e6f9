"""`rtctl campaign` end to end on a Dask LocalCluster: results, failures, re-run alone bit for
bit, --resume, Ctrl-C, budget, bad input (exit 2, nothing overwritten)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rtctl.campaign.metrics import evaluate_metrics
from rtctl.campaign.spec import load_campaign
from rtctl.campaign.store import read_table
from rtctl.runtime.recorder import load_run

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

CAMPAIGN = """
[campaign]
name = "t"
scenario = "msd-epsac"

[fixed]
"plant.msd.model" = "msd_continuous"

[[case]]
"scenario.duration_s" = 2.5
[[case]]
"scenario.duration_s" = 2.4
[[case]]
"scenario.duration_s" = 2.1   # ends before the 'late' metric's window: these cases fail

[[param]]
path = "plant.msd.params.m_kg"
values = [1.5, 1.9]

[[param]]
path = "task.epsac.lam"
dist = { kind = "uniform", low = 0.0, high = 0.2 }

[draws]
n = 2
seed = 2

[[metric]]
name = "y"
kind = "signal"
signal = "msd.y[mm]"
stats = ["max_abs", "rms"]

[[metric]]
name = "late"
kind = "signal"
signal = "msd.u[N]"
stats = ["mean"]
t_from_s = 2.2

[[metric]]
name = "y_limit"
kind = "constraint"
signal = "msd.y[mm]"
low = -1.6
high = 1.6

[[metric]]
name = "exec"
kind = "timing"
task = "epsac"
stat = "p99"
worst = "none"

[summary]
worst_n = 2
"""


def campaign(*args, timeout=240, **kw):
    return subprocess.run([sys.executable, "-m", "rtctl", "campaign", *map(str, args)], capture_output=True, text=True,
                          env=ENV, timeout=timeout, cwd=kw.get("cwd", ROOT))


def tree_digest(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*")) if p.is_file()}


def signals_equal(a: Path, b: Path) -> bool:
    fa, fb = sorted(a.glob("signals_*.npz")), sorted(b.glob("signals_*.npz"))
    if [f.name for f in fa] != [f.name for f in fb] or not fa:
        return False
    for x, y in zip(fa, fb):
        with np.load(x) as za, np.load(y) as zb:
            if za.files != zb.files:
                return False
            for k in za.files:
                if za[k].dtype != zb[k].dtype or za[k].tobytes() != zb[k].tobytes():
                    return False
    return True


def deterministic_columns(c) -> list[str]:
    cols = ["case", "case_id", *c.param_columns]
    cols += [col for m in c.metrics if m.deterministic for col in m.columns]
    return cols + ["status", "attempts"]


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    d = tmp_path_factory.mktemp("camp")
    f = d / "c.toml"
    f.write_text(CAMPAIGN)
    out = d / "out"
    p = campaign(f, "--workers", 2, "--out", out, "--json")
    return f, out, p


def test_campaign_results_table(first):
    f, out, p = first
    assert p.returncode == 1, p.stderr  # some cases failed
    summary = json.loads(p.stdout)
    assert summary["cases"] == 12 and summary["failed"] == 4 and summary["ok"] == 8 and summary["wall_s"] > 0
    assert Path(summary["results"]) == out / "results.csv"
    c = load_campaign(f)
    rows = read_table(out / "results.csv")
    assert [r["case"] for r in rows] == list(range(12))
    assert [r["case_id"] for r in rows] == [k.case_id for k in c.cases]
    for r, k in zip(rows, c.cases):
        assert r["plant.msd.params.m_kg"] == k.values["plant.msd.params.m_kg"]
        assert r["task.epsac.lam"] == k.values["task.epsac.lam"]  # full precision in the CSV
        if k.values["scenario.duration_s"] == 2.1:
            assert r["status"] == "failed" and "metric 'late'" in r["error"] and "no sample" in r["error"]
        else:
            assert r["status"] == "ok" and r["attempts"] == 1
        # the table's metrics are those of the stored run directory, recomputed here
        values, errors = evaluate_metrics(load_run(r["run_dir"]), c.metrics)
        for m in c.metrics:
            if m.deterministic:
                for col in m.columns:
                    assert r[col] == values[col] or (np.isnan(values[col]) and r[col] in (None, "nan")) or np.isnan(r[col]), (col, r[col], values[col])
    assert "failed cases (4)" in (out / "summary.txt").read_text()
    assert sorted(x.name for x in (out / "plots").glob("*.png")) == ["distributions.png", "metrics_vs_params.png"]
    assert (out / "failures.txt").read_text().count("metric 'late'") == 4


def test_worst_case_reruns_alone_bit_for_bit(first, tmp_path):
    """The summary's one-line command re-runs a worst case alone: same signals, bit for bit."""
    _, out, _ = first
    text = (out / "summary.txt").read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("rtctl run ")]
    assert lines, text
    cmd = lines[0].split()
    scen = Path(cmd[2])
    p = subprocess.run([sys.executable, "-m", "rtctl", "run", str(scen), "--output-dir", str(tmp_path), "-q"],
                       capture_output=True, text=True, env=ENV, timeout=120)
    assert p.returncode == 0, p.stderr
    (alone,) = [d for d in tmp_path.iterdir() if d.is_dir()]
    assert signals_equal(scen.parent / "run", alone)


def test_resume_reruns_only_what_did_not_finish(first):
    f, out, _ = first
    before = {cid: (out / "cases" / cid / "case.json").read_bytes() for cid in os.listdir(out / "cases") if not cid.startswith(".")}
    rows0 = read_table(out / "results.csv")
    p = campaign(f, "--workers", 2, "--out", out, "--json", "--resume")
    assert p.returncode == 1, p.stderr
    s = json.loads(p.stdout)
    assert s["reused"] == 8 and s["ran"] == 4 and s["failed"] == 4  # the failing cases fail again
    for r in rows0:
        if r["status"] == "ok":  # untouched
            assert (out / "cases" / r["case_id"] / "case.json").read_bytes() == before[r["case_id"]]
    c = load_campaign(f)
    cols = deterministic_columns(c)
    rows1 = read_table(out / "results.csv")
    assert [[repr(r.get(k)) for k in cols] for r in rows0] == [[repr(r.get(k)) for k in cols] for r in rows1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda t: t.replace('path = "task.epsac.lam"', 'path = "task.epsac.lamda"'), ["param[1].path", "unknown parameter path"]),
        (lambda t: t.replace('values = [1.5, 1.9]', 'range = { start = 1.9, stop = 1.5, step = 0.1 }'), ["param[0].range", "empty range"]),
        (lambda t: t.replace("seed = 2\n", ""), ["draws.seed", "seed"]),
        (None, ["does not answer"]),
        ("no-resume", ["already holds campaign results", "--resume"]),
    ],
)
def test_bad_input_exits_2_and_keeps_results(first, tmp_path, capsys, edit, words):
    """In-process (cli.main), so the five cases cost no interpreter start-up."""
    from rtctl.cli import main

    _, out, _ = first
    digest = tree_digest(out)
    f = tmp_path / "c.toml"
    args = ["--out", str(out), "-q"]
    if callable(edit):
        f.write_text(edit(CAMPAIGN))
        args += ["--resume"]
    elif edit is None:
        f.write_text(CAMPAIGN)
        args += ["--resume", "--scheduler", f"tcp://127.0.0.1:{_free_port()}", "--connect-timeout", "2"]
    else:
        f.write_text(CAMPAIGN)
    assert main(["campaign", str(f), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rtctl: error: "), err
    for w in words:
        assert w in err[0]
    assert tree_digest(out) == digest  # nothing written, nothing lost


@pytest.mark.slow
def test_ctrl_c_keeps_finished_cases_and_resume_completes(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(CAMPAIGN.replace('"scenario.duration_s" = 2.1   #', '"scenario.duration_s" = 8.0   #')
                 .replace("t_from_s = 2.2", "t_from_s = 2.0"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rtctl", "campaign", str(f), "--workers", "2", "--out", str(out), "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT,
                            start_new_session=True)  # its own process group, as a terminal's Ctrl-C reaches it
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            done = [d for d in (out / "cases").glob("*") if not d.name.startswith(".")] if (out / "cases").is_dir() else []
            if len(done) >= 2:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr
    s = json.loads(stdout)
    assert s["stopped"].startswith("interrupted") and s["not_run"] > 0 and s["ok"] >= 2
    rows = read_table(out / "results.csv")
    assert len(rows) == 12
    for r in rows:
        if r["status"] == "ok":
            assert load_run(r["run_dir"]).status == "completed"
            assert (out / "cases" / r["case_id"] / "scenario.toml").is_file()
    n_ok = sum(r["status"] == "ok" for r in rows)
    p = campaign(f, "--workers", 2, "--out", out, "--json", "--resume")
    assert p.returncode == 0, p.stderr
    s2 = json.loads(p.stdout)
    assert s2["ok"] == 12 and s2["reused"] == n_ok and s2["ran"] == 12 - n_ok


@pytest.mark.slow
def test_budget_stops_and_resume_continues(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(CAMPAIGN.replace('[[case]]\n"scenario.duration_s" = 2.4\n', "")
                 .replace('"scenario.duration_s" = 2.1   #', '"scenario.duration_s" = 2.45   #')
                 + '\n[stop]\nrule = "budget"\nmax_cases = 5\n')
    out = tmp_path / "out"
    p = campaign(f, "--workers", 2, "--out", out, "--json", "--limit", 7)
    assert p.returncode == 1, p.stderr
    s = json.loads(p.stdout)
    assert s["cases"] == 7 and s["ok"] == 5 and s["not_run"] == 2 and "max_cases = 5" in s["stopped"]
    p = campaign(f, "--workers", 2, "--out", out, "--json", "--limit", 7, "--resume")
    s = json.loads(p.stdout)
    assert p.returncode == 0 and s["ok"] == 7 and s["ran"] == 2 and not s["stopped"]
