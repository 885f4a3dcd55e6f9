"""Soak mode: the sequencer's ``repeat_every_s`` repeats the block of ``n_engagements`` for the
whole run (rtctl/scenarios/rig.toml: 4 engagements every 10 s), on the simulated clock.

The run is the clutch scenario (in-process plant, the same sequencer, fill, slip and learning
supervisor as the rig) with a block of 2 engagements every 5 s over 20.5 s: 8 engagements,
against 2 without the repeat; every one completed (no fault), the supervisor's update count and
handshake following them, and its per-engagement state bounded.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.metrics import constraint_check, engagements
from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.apps.clutch.sequencer import ClutchSequencerConfig
from rtctl.apps.clutch.supervisor import HISTORY_LEN, LearningSupervisor, LearningSupervisorConfig
from rtctl.errors import ModelError
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "tables" / "clutch_fill_runtime.npz"
BLOCK_S = 5.0
N_PER_BLOCK = 2
N_BLOCKS = 4
DURATION_S = BLOCK_S * N_BLOCKS  # each block closes within its 5 s (0.5 s + 2 engagements of < 2.2 s)


def _run(tmp_path, name, sequencer):
    scen = clutch_scenario(clock="sim", n_engagements=N_PER_BLOCK, sequencer=sequencer, table=str(TABLE),
                           output_dir=str(tmp_path))
    scen.scenario = dataclasses.replace(scen.scenario, duration_s=DURATION_S)
    r = run_scenario(scen, run_dir=tmp_path / name)
    assert r.ok
    return load_run(r.result.run_dir)


@pytest.fixture(scope="module")
def soak_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("soak")
    return _run(tmp, "once", {}), _run(tmp, "repeat", {"repeat_every_s": BLOCK_S})


def test_repeat_gives_a_block_of_engagements_every_period_each_completed(soak_runs):
    once, rep = soak_runs
    assert len(engagements(once)) == N_PER_BLOCK  # without the repeat the run idles after its block
    engs = engagements(rep)
    assert len(engs) == N_PER_BLOCK * N_BLOCKS > 4
    assert all(not e.faults for e in engs), [e.faults for e in engs]
    assert all(e.engagement_time_s > 0 for e in engs)
    # block b's engagements start no earlier than b * BLOCK_S + first_start_s, in order
    for e in engs:
        b = e.index // N_PER_BLOCK
        assert e.t_start_s >= b * BLOCK_S + 0.5 - 1e-9
    assert [e.index for e in engs] == list(range(len(engs)))
    seq = rep.task_counters["seq"]
    assert seq["engagements_started"] == seq["engagements"] == len(engs)
    assert seq["aborted_engagements"] == 0
    # the learning supervisor ran across all of them: one update per record, handshake in step
    assert rep.task_counters["learn"]["updates"] == len(engs)
    g100 = next(g for g in rep.signals.values() if "learn.for_engagement[1]" in g.values)
    assert int(g100["learn.for_engagement[1]"][-1]) == len(engs)
    c = constraint_check(rep)
    assert c["violations"] == 0 and c["nan_samples"] == 0 and c["stale_sensor_samples"] == 0


def test_repeat_config_is_checked():
    with pytest.raises(ModelError, match="repeat_every_s"):
        ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0, n_engagements=0, repeat_every_s=10.0)
    with pytest.raises(ModelError, match="repeat_every_s"):
        ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0, n_engagements=4, repeat_every_s=-1.0)


def test_the_shipped_rig_repeats_its_four_engagements_every_ten_seconds():
    """The default 10 s rig run stays one block of 4; a longer one repeats it."""
    data = tomllib.loads((ROOT / "rtctl" / "scenarios" / "rig.toml").read_text())
    seq = next(t for t in data["task"] if t["name"] == "seq")
    assert seq["n_engagements"] == 4
    assert seq["repeat_every_s"] >= data["scenario"]["duration_s"]


def test_supervisor_state_per_engagement_is_bounded():
    """A thousand records through the supervisor: its issued-parameter map and history stay bounded."""
    sup = LearningSupervisor(LearningSupervisorConfig(name="learn", type="learning_supervisor", period_ms=100.0))
    sup.configure()
    inputs = {s: cs.NOT_OBSERVED for s in cs.REC_SIGNALS}
    inputs.update({cs.rec("faults"): 0.0, cs.rec("max_jerk"): 10.0, cs.rec("torque_peak"): 500.0,
                   cs.rec("t_start"): 0.0, cs.rec("t_observed"): 1.5, cs.rec("s_dot_switch"): 0.0})
    for n in range(1, 1001):
        inputs[cs.rec("count")] = float(n)
        out = sup.step(n * 0.1, inputs)
        assert out["learn.for_engagement[1]"] == float(n)
    assert sup.counters.updates == 1000
    assert len(sup.issued) == 1 and 1000 in sup.issued
    assert len(sup.history) == HISTORY_LEN and sup.history[-1]["engagement"] == 999


def test_summary_table_of_a_long_run_lists_its_first_and_last_engagements(soak_runs, monkeypatch):
    from rtctl.apps.clutch import metrics

    _, rep = soak_runs
    full = metrics.engagement_lines(rep)
    monkeypatch.setattr(metrics, "TABLE_HEAD", 3)
    monkeypatch.setattr(metrics, "TABLE_TAIL", 2)
    short = metrics.engagement_lines(rep)
    n = N_PER_BLOCK * N_BLOCKS
    assert len(full) == 2 + n + 1
    assert any(f"{n - 5} engagements not listed" in ln for ln in short)
    assert any(ln.startswith(f"over all {n} engagements: 0 with faults") for ln in short)
    rows = [ln for ln in short if ln[:4].strip().isdigit()]
    assert [int(r.split()[0]) for r in rows] == [0, 1, 2, n - 2, n - 1]
