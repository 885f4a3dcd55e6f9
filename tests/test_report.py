"""rtctl report: tables, JSON, PNG plots and HTML of a run; bad input -> one line, exit 2, nothing overwritten."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from rtctl.runtime.driver import Driver
from rtctl.cli import main
from rtctl.report.plots import engagements
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.runtime.scheduler import RateGroup, Scheduler, SchedulerConfig
from rtctl.rig.scenario import default_scenario_path, parse_scenario
from rtctl.tasks import Task

ROOT = Path(__file__).resolve().parent.parent


def _inked(png: Path) -> float:
    """Fraction of pixels that are not (near) white: a blank or failed figure is ~0."""
    img = imread(png)
    rgb = img[..., :3]
    return float(np.mean(rgb.min(axis=-1) < 0.9))


def _faulty_run(tmp_path: Path) -> Path:
    data = tomllib.loads(default_scenario_path().read_text())
    data["scenario"]["duration_s"] = 4.0
    data["plant"][0]["sensor_faults"] = [{"signal": "msd.y[mm]", "t_s": 3.0, "duration_s": 0.05}]
    run = run_scenario(parse_scenario(data, "faulty.toml"), clock="sim", run_dir=tmp_path / "run")
    return run.result.run_dir


def test_report_json_html_and_plots_agree_with_the_run(tmp_path, capsys):
    run_dir = _faulty_run(tmp_path)
    assert main(["report", str(run_dir), "--html", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    timing = json.loads((run_dir / "timing.json").read_text())
    assert rep["timing"] == timing and rep["status"] == "completed" and rep["source"] == "run directory"
    assert rep["faults"] == {"epsac": {"nan_input/held": 5}}
    assert rep["task_counters"]["epsac"]["nan_inputs"] == 5
    assert rep["events"]["faults"] == 5
    names = sorted(Path(p).name for p in rep["plots"])
    assert names == ["exec_g10ms.png", "jitter_g10ms.png", "misses_overruns.png", "signals_epsac.png", "signals_msd.png"]
    for p in rep["plots"]:
        assert Path(p).stat().st_size > 20_000 and _inked(Path(p)) > 0.02, p
    html = Path(rep["html"]).read_text()
    assert html.count("data:image/png;base64,") == len(rep["plots"])
    assert "http://" not in html and "https://" not in html and "<script" not in html  # self-contained, static
    for task in ("setpoint", "disturbance", "epsac"):
        assert f"{task}</td>" in html
    assert "nan_input/held" in html
    assert json.loads((run_dir / "report" / "report.json").read_text())["timing"] == timing
    # the text report keeps the table of today's report and adds the events
    assert main(["report", str(run_dir)]) == 0
    text = capsys.readouterr().out
    assert "epsac" in text and "5 faults" in text and "fault counters:" in text


class Bench(Driver):
    """Stand-in clutch bench (SIGNALS.md names): three engagements separated by bench resets, and a
    transport-latency sensor, so the application plots have data (the plant lives on another branch)."""

    def __init__(self):
        super().__init__("bench", ("clutch.p[bar]", "clutch.w_in[rpm]", "clutch.w_out[rpm]", "clutch.bench_reset[1]",
                                   "can.latency_0x101[us]"), ("clutch.i_cmd[A]",))
        self.k = 0

    def read(self, t):
        k = self.k % 100
        return {"clutch.p[bar]": min(10.0, 0.2 * k), "clutch.w_in[rpm]": 1500.0, "clutch.w_out[rpm]": min(1500.0, 20.0 * k),
                "clutch.bench_reset[1]": 1.0 if k == 0 and self.k else 0.0, "can.latency_0x101[us]": 150.0 + (self.k % 7)}

    def write(self, t, commands):
        self.k += 1


class Learn(Task):
    def __init__(self):
        super().__init__("sup", ("clutch.p[bar]",), ("clutch.i_cmd[A]", "sup.learned_p_wid[bar]"))

    def step(self, t, inputs):
        return {"clutch.i_cmd[A]": 0.2, "sup.learned_p_wid[bar]": 3.0 - math.exp(-t)}


def test_application_plots_appear_when_their_signals_do(tmp_path, capsys):
    assert engagements(np.arange(10), np.array([0, 0, 0, 1, 0, 0, 1, 1, 0, 0]), None) == [(0, 3), (3, 6), (6, 10)]
    assert engagements(np.arange(6), None, np.array([0, 1, 1, 0, 2, 0])) == [(0, 3), (3, 5)]  # by phase returning to 0
    cfg = SchedulerConfig(duration_s=0.3, clock="sim")
    res = Scheduler(cfg, [RateGroup("g1ms", 1, [Learn()], [Bench()])]).run(tmp_path / "bench")
    assert main(["report", str(res.run_dir), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    names = {Path(p).name for p in rep["plots"]}
    assert {"clutch_engagements.png", "can_latency.png", "parameters.png", "signals_clutch.png", "signals_can.png"} <= names
    for p in rep["plots"]:
        assert _inked(Path(p)) > 0.01, p


def _rtctl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rtctl", *args], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          capture_output=True, text=True, timeout=300)


class _Cli:
    """``rtctl ARGS`` in this process (same code path as the console script: rtctl.cli.main)."""

    def __init__(self, capsys):
        self.capsys = capsys

    def __call__(self, *args: str) -> subprocess.CompletedProcess:
        self.capsys.readouterr()
        code = main(list(args))
        out = self.capsys.readouterr()
        return subprocess.CompletedProcess(list(args), code, out.out, out.err)


def _one_line_error(p: subprocess.CompletedProcess, *needles: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl: error: "), p.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_bad_input_is_one_line_exit_2_and_overwrites_nothing(tmp_path, capsys):
    cli = _Cli(capsys)
    run_dir = _faulty_run(tmp_path)
    mcap = run_dir / "run.mcap"
    good = mcap.read_bytes()
    # non-MCAP file
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello")
    _one_line_error(_rtctl("replay", str(not_mcap), "--rerun-save", str(tmp_path / "a.rrd")), "not an MCAP file")
    assert not (tmp_path / "a.rrd").exists()
    # truncated MCAP: cut inside the first chunk (nothing complete) -> error; the target is not created
    first_chunk_end = good.index(b"\x06", 200)  # somewhere after the header
    for cut in (40, first_chunk_end + 100):
        t = tmp_path / f"cut{cut}.mcap"
        t.write_bytes(good[:cut])
        p = cli("replay", str(t), "--rerun-save", str(tmp_path / "b.rrd"))
        if cut == 40:
            _one_line_error(p, "truncated or corrupt", "no complete chunk")
            assert not (tmp_path / "b.rrd").exists()
    # an existing .rrd is never overwritten
    existing = tmp_path / "keep.rrd"
    existing.write_bytes(b"precious")
    _one_line_error(cli("replay", str(mcap), "--rerun-save", str(existing)), "exists")
    assert existing.read_bytes() == b"precious"
    # run --out into a directory that holds a run
    before = sorted(p.name for p in run_dir.iterdir())
    _one_line_error(cli("run", "--clock", "sim", "--duration", "0.1", "--out", str(run_dir)), "not empty")
    assert sorted(p.name for p in run_dir.iterdir()) == before and mcap.read_bytes() == good
    # report of a run directory without timing data keeps the previous report
    assert main(["report", str(run_dir)]) == 0
    sentinel = sorted((run_dir / "report").iterdir())
    for f in ("timing.json", "timing_raw.npz", "run.mcap"):
        (run_dir / f).unlink()
    _one_line_error(cli("report", str(run_dir)), "has no timing data", "timing.json")
    assert sorted((run_dir / "report").iterdir()) == sentinel
    _one_line_error(cli("report", str(tmp_path / "nope")), "not a directory")
    # a baseline needs a real-clock run
    other = _faulty_run(tmp_path / "b")
    _one_line_error(cli("report", str(other), "--baseline", "cyclictest"), "real clock")
    assert not (other / "report").exists()


def test_report_of_a_cut_short_run_is_built_from_its_mcap(tmp_path, capsys):
    run_dir = _faulty_run(tmp_path)
    full = load_run(run_dir)
    data = (run_dir / "run.mcap").read_bytes()
    (run_dir / "run.mcap").write_bytes(data[: int(len(data) * 0.6)])  # as if killed mid-write
    for f in ("timing.json", "timing_raw.npz", "signals_g10ms.npz", "task_counters.json"):
        (run_dir / f).unlink()
    meta = json.loads((run_dir / "run.json").read_text())
    meta["status"] = "running"
    (run_dir / "run.json").write_text(json.dumps(meta))
    assert main(["report", str(run_dir), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["source"] == "run.mcap (cut short)" and rep["status"].startswith("cut short")
    n = rep["timing"]["groups"]["g10ms"]["releases"]
    assert 0 < n < 400
    np.testing.assert_array_equal(  # the releases it has are the first n of the full run, exactly
        [rep["timing"]["tasks"]["epsac"]["exec"]["count"]], [n])
    raw = full.raw["g10ms"]
    j = raw.tasks.index("epsac")
    ex = (raw.task_end_ns[:n, j] - raw.task_start_ns[:n, j]).astype(float)
    assert rep["timing"]["tasks"]["epsac"]["exec"]["max"] == float(ex.max())
    assert len(rep["plots"]) >= 4


def test_cyclictest_baseline_plan_and_sample_parser():
    from rtctl.report.baseline import baseline_plan, parse_cyclictest_samples

    out = b"# /dev/cpu_dma_latency set to 0us\n       0:       0:      51234\n       0:       1:      49876\n       1:       0:      999\n"
    np.testing.assert_array_equal(parse_cyclictest_samples(out), [51234, 49876])  # thread 0 only, ns
    meta = {"clock": "real", "duration_s": 30.0, "groups": {
        "g10ms": {"period_ns": 10_000_000, "priority": 79, "cpus": [0]},
        "g1ms": {"period_ns": 1_000_000, "priority": 80, "cpus": [1]}}}
    assert baseline_plan(meta, None) == {"group": "g1ms", "period_us": 1000, "priority": 80, "cpu": 1, "duration_s": 30.0}
    assert baseline_plan(meta, 5.0)["duration_s"] == 5.0
    with pytest.raises(ValueError, match="real clock"):
        baseline_plan(dict(meta, clock="sim"), None)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::rtctl.platform.rt_os.RtOsWarning")
def test_cyclictest_baseline_on_a_real_clock_run(tmp_path, capsys):
    """Needs Debian rt-tests (cyclictest); opt-in (pytest -m slow)."""
    res = Scheduler(SchedulerConfig(duration_s=3.0, clock="real"), [RateGroup("g1ms", 1, [Learn()], [Bench()])]).run(tmp_path / "r")
    assert main(["report", str(res.run_dir), "--json", "--baseline", "cyclictest", "--baseline-duration", "3"]) == 0
    rep = json.loads(capsys.readouterr().out)
    b = rep["baseline"]
    assert b["group"] == "g1ms" and b["period_us"] == 1000 and b["samples"] > 2000
    assert b["compare"]["ratio"]["p99"] == pytest.approx(rep["timing"]["groups"]["g1ms"]["jitter"]["p99"] / 1e3 / b["p99_us"])
    assert np.load(res.run_dir / "report" / "cyclictest.npz")["samples_ns"].size == b["samples"]
