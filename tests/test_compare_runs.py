"""tools/compare_runs.py: two simulated-clock runs of one scenario are bit-for-bit the same run,
and any change to a recorded signal, a timing record or a switch is reported."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rtctl.rig.run import run_scenario
from rtctl.rig.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("compare_runs", ROOT / "tools" / "compare_runs.py")
compare_runs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare_runs)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[Path, Path]:
    """Two simulated-clock runs of the clutch scenario (two rate groups, a [[select]] with switches)."""
    out = tmp_path_factory.mktemp("runs")
    scen = load_scenario(ROOT / "rtctl" / "scenarios" / "clutch_2l.toml")
    dirs = []
    for name in ("a", "b"):
        res = run_scenario(scen, clock="sim", duration_s=2.0, run_dir=out / name)
        assert res.result.status == "completed"
        assert res.result.switches, "the comparison should cover selected-signal switches"
        dirs.append(res.result.run_dir)
    return dirs[0], dirs[1]


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _rewrite_npz(path: Path, key: str, change) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays[key] = change(arrays[key])
    np.savez(path, **arrays)


def test_two_sim_runs_are_identical(two_runs):
    a, b = two_runs
    assert compare_runs.compare(a, b) == []
    assert compare_runs.main([str(a), str(b)]) == 0


def test_one_changed_sample_is_reported(two_runs, tmp_path):
    a, b = two_runs
    c = _copy(b, tmp_path / "c")
    sig = "clutch.i_cmd[A]"
    npz = next(p for p in c.glob("signals_*.npz") if sig in np.load(p).files)
    x = np.load(npz)[sig]
    k = len(x) // 2
    _rewrite_npz(npz, sig, lambda v: np.where(np.arange(len(v)) == k, np.nextafter(v, np.inf), v))
    diffs = compare_runs.compare(a, c)
    assert diffs == [f"{npz.name}: {sig}: 1 element(s) differ, first at index {k}: {x[k]!r} vs {np.nextafter(x[k], np.inf)!r}"]
    assert compare_runs.main([str(a), str(c)]) == 1


def test_a_measured_latency_signal_is_not_compared_but_every_other_signal_is(two_runs, tmp_path):
    """A CAN frame's measured one-way latency (wall clock, even in lockstep) differs between any two
    runs; adding such a column changes nothing, the same column under another name is reported."""
    a, b = two_runs
    c = _copy(b, tmp_path / "c")
    npz = next(iter(sorted(c.glob("signals_*.npz"))))
    with np.load(npz, allow_pickle=False) as z:
        arrays = {k: z[k].copy() for k in z.files}
    n = len(arrays["time[s]"]) if "time[s]" in arrays else len(next(iter(arrays.values())))
    np.savez(npz, **arrays, **{"clutch.latency_0x101[us]": np.random.default_rng(0).random(n)})
    assert compare_runs.compare(a, c) == []
    np.savez(npz, **arrays, **{"clutch.latency_101[us]": np.zeros(n)})
    assert compare_runs.compare(a, c) == [f"{npz.name}: clutch.latency_101[us] only in B"]


def test_nan_payload_and_dtype_changes_are_reported(two_runs, tmp_path):
    a, b = two_runs
    c = _copy(b, tmp_path / "c")
    npz = sorted(c.glob("signals_*.npz"))[0]
    key = next(k for k in np.load(npz).files if k not in ("tick[1]", "time[s]"))
    n = len(np.load(npz)[key])
    _rewrite_npz(npz, key, lambda v: v.astype(np.float32))
    assert compare_runs.compare(a, c) == [f"{npz.name}: {key}: float64[{n}] vs float32[{n}]"]
    x = np.array([np.nan, 1.0])
    y = x.copy()
    y.view(np.uint64)[0] ^= 1  # another NaN
    assert compare_runs._arrays_differ(x, y) == "NaN payloads differ"
    assert compare_runs._arrays_differ(x, x.copy()) is None


def test_timing_status_switches_counters_and_mcap_are_compared(two_runs, tmp_path):
    a, b = two_runs
    c = _copy(b, tmp_path / "c")
    raw = c / "timing_raw.npz"
    key = next(k for k in np.load(raw).files if k.endswith("/task_status"))
    _rewrite_npz(raw, key, lambda v: np.where(np.arange(v.size).reshape(v.shape) == 0, 3, v).astype(v.dtype))
    start = next(k for k in np.load(raw).files if k.endswith("/start_ns"))
    _rewrite_npz(raw, start, lambda v: v + 1)  # measured times are not compared
    meta = json.loads((c / "run.json").read_text())
    meta["signal_switches"] = meta["signal_switches"][:-1]
    (c / "run.json").write_text(json.dumps(meta))
    counters = json.loads((c / "task_counters.json").read_text())
    task = next(iter(counters))
    counters[task]["exceptions"] += 1
    (c / "task_counters.json").write_text(json.dumps(counters))
    (c / "run.mcap").unlink()
    diffs = compare_runs.compare(a, c)
    assert diffs[0].startswith(f"timing_raw.npz: {key}: 1 element(s) differ, first at index 0")
    assert "run.mcap only in A" in diffs
    assert any(d.startswith("run.json: signal_switches differ") for d in diffs)
    assert f"task_counters.json: counters of {task} differ" in diffs
    assert len(diffs) == 4


def test_mcap_signals_are_compared(two_runs, tmp_path):
    a, b = two_runs
    short = run_scenario(
        load_scenario(ROOT / "rtctl" / "scenarios" / "clutch_2l.toml"), clock="sim", duration_s=1.0, run_dir=tmp_path / "short"
    ).result.run_dir
    c = _copy(b, tmp_path / "c")
    shutil.copy(short / "run.mcap", c / "run.mcap")  # the recording of a shorter run, the npz files of b
    diffs = compare_runs.compare(a, c)
    assert diffs and all(d.startswith("run.mcap: ") for d in diffs)
    assert any(d.startswith("run.mcap: g1ms/clutch.i_cmd[A]: float64[2000] vs float64[1000]") for d in diffs)


def test_not_a_run_directory(tmp_path, capsys):
    assert compare_runs.main([str(tmp_path), str(tmp_path)]) == 2
    assert "is not a run directory" in capsys.readouterr().err
