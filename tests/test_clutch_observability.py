"""Clutch tasks: table evaluator selection (issue 7 / 11) and observability hooks (SIGNALS.md).

* The fill task evaluates its table through the shipped generated Python
  (tables/clutch_fill_runtime_table.py, hash-checked against the table): a stale or edited
  file is refused at configure with an error naming it; the generic evaluator is used only
  when asked, and every choice is named in the task counters. The generated module and the
  generic table give the same (u, region, certified) on random and facet points.
* A clutch_2l run on the simulated clock writes a run.mcap (read back here with the mcap
  library's own reader) with a mode-switch event for every phase change of the sequencer and
  every certified-flag change of the fill task, and the fill table's certificate metadata.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.control.explicit.table import ExplicitTable
from rtctl.control.explicit.check import agreement, boundary_points, interior_points
from rtctl.errors import ModelError
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.fill import ClutchFillConfig, ClutchFillTask
from rtctl.apps.clutch.sequencer import ClutchSequencer, ClutchSequencerConfig
from rtctl.apps.clutch.slip import ClutchSlipConfig, ClutchSlipTask

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "tables" / "clutch_fill_runtime.npz"
GENERATED = ROOT / "tables" / "clutch_fill_runtime_table.py"


def _fill(**kw) -> ClutchFillTask:
    return ClutchFillTask(ClutchFillConfig(name="fill", type="clutch_fill", period_ms=1.0, table=str(TABLE), **kw))


def test_fill_task_loads_the_shipped_generated_python_which_agrees_with_the_table():
    task = _fill()
    task.configure()
    ev = task.evaluator
    assert ev.kind == "python" and str(GENERATED) in task.counters.evaluator
    assert ev.cert_pieces == len(ev.table.certificate["sets"]) and 0 < ev.code_pieces <= ev.cert_pieces
    table = ExplicitTable.load(TABLE)
    pts = np.vstack([interior_points(table, 1500, 11), boundary_points(table, 500, 12)])
    a = agreement(table, ev, pts)
    assert a["region_mismatches"] == 0 and a["certified_mismatches"] == 0 and a["nan_mismatches"] == 0
    assert a["max_abs_du"] <= 1e-12
    generic = _fill(evaluator="generic", generated="")
    generic.configure()
    assert generic.evaluator.kind == "generic" and "asked for the generic evaluator" in generic.counters.evaluator


def test_a_stale_or_edited_generated_file_is_refused_naming_it(tmp_path):
    text = GENERATED.read_text()
    stale = tmp_path / "stale_table.py"
    stale.write_text(text.replace(ExplicitTable.load(TABLE).content_sha256, "0" * 64))
    with pytest.raises(ModelError, match=rf"task 'fill': generated code {stale}.*stale"):
        _fill(generated=str(stale)).configure()
    edited = tmp_path / "edited_table.py"
    edited.write_text(text.replace("return _OUTSIDE", "return ((0.0,), -1, False)", 1))
    with pytest.raises(ModelError, match=rf"generated code {edited}.*edited by hand"):
        _fill(generated=str(edited)).configure()
    with pytest.raises(ModelError, match="not found"):
        _fill(generated=str(tmp_path / "missing.py")).configure()
    with pytest.raises(ModelError, match="evaluator must be"):
        _fill(evaluator="fastest")


def test_clutch_tasks_declare_their_mode_and_context_outputs():
    fill = _fill()
    assert fill.mode_outputs == ("fill.certified[1]",)
    assert fill.context_outputs == ("fill.region[1]", "fill.input_age[ms]", "fill.n[bar]")
    seq = ClutchSequencer(ClutchSequencerConfig(name="seq", type="clutch_sequencer", period_ms=1.0, learner="learn"))
    assert seq.mode_outputs == (cs.PHASE,) and cs.PHASE in seq.context_outputs
    slip = ClutchSlipTask(ClutchSlipConfig(name="slip", type="clutch_slip", period_ms=10.0, model="specs/clutch_slip_model.json"))
    assert slip.context_outputs[:2] == ("slip.iterations[1]", "slip.input_age[ms]")


def test_fill_input_age_grows_while_the_pressure_reading_repeats():
    task = _fill()
    task.configure()
    ins = {cs.P: 2.25, cs.P_REF: 5.0, cs.PHASE: float(cs.PH_FILL), cs.I_CMD: 0.135}
    ages = []
    for k in range(4):
        ages.append(task.update(k * 1e-3, ins)["fill.input_age[ms]"])
    ins[cs.P] = 2.3
    ages.append(task.update(4e-3, ins)["fill.input_age[ms]"])
    assert ages == [0.0, 1.0, 2.0, 3.0, 0.0]


def _mcap(path: Path) -> tuple[dict[str, list[dict]], dict[str, dict]]:
    """Messages by topic and metadata records, with the mcap library's indexed reader."""
    msgs: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            msgs.setdefault(channel.topic, []).append(json.loads(message.data))
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return msgs, meta


def test_clutch_run_mcap_has_the_phase_switches_and_the_table_certificate(tmp_path):
    scen = clutch_scenario(clock="sim", n_engagements=1, output_dir=str(tmp_path), name="obs")
    r = run_scenario(scen, run_dir=tmp_path / "obs")
    assert r.ok
    data = load_run(r.result.run_dir)
    msgs, meta = _mcap(r.result.run_dir / "run.mcap")
    g = data.signals["g1ms"]
    modes = msgs["/events/mode"]

    def switches(sig):
        v = g[sig]
        rows = [0] + [i for i in range(1, len(v)) if v[i] != v[i - 1]]
        return [(int(g.tick[i]), int(v[i])) for i in rows]

    phase_ev = [(e["tick"], e["to"]) for e in modes if e["signal"] == cs.PHASE]
    assert phase_ev == switches(cs.PHASE)
    # idle -> fill -> ... -> done -> idle (the poorly initialised first engagement overfills and
    # may lock up in the fill phase, without a slip phase)
    seq = [p for _, p in phase_ev]
    assert seq[:2] == [cs.PH_IDLE, cs.PH_FILL] and cs.PH_DONE in seq and len(seq) >= 4
    cert_ev = [(e["tick"], e["to"]) for e in modes if e["signal"] == "fill.certified[1]"]
    assert cert_ev == switches("fill.certified[1]") and any(to == 1 for _, to in cert_ev)
    assert all(e["producer"] == "seq" for e in modes if e["signal"] == cs.PHASE)

    rt = json.loads(meta["rtctl.metadata"]["tasks"])["fill"]
    table = ExplicitTable.load(TABLE)
    tab = rt["tables"]["fill"]
    assert tab["content_sha256"] == table.content_sha256 and Path(tab["file"]).resolve() == TABLE
    cert = tab["metadata"]["certificate"]
    assert cert["kind"] == "recursive" and cert["certified"] and cert["reason"] == table.certificate["reason"]
    assert cert["pieces"] == len(table.certificate["sets"]) and cert["per_region"]
    assert cert["rows"] == sum(len(s["b"]) for s in table.certificate["sets"])
    assert Path(rt["evaluator"]["generated"]).resolve() == GENERATED
    assert "python" in data.task_counters["fill"]["evaluator"]
