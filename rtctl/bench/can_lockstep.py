"""Lockstep over the bus vs the in-process run with the same quantisation (measurement tool).

    python rtctl/bench/can_lockstep.py [SCENARIO] [--duration S] [--json]
    rtctl bench can-lockstep [SCENARIO] [--duration S]

Runs SCENARIO (default: the default `rtctl run` rig) on the simulated clock with its CAN plants
as ECU processes in lockstep over the bus the scenario names (``auto``: vcan0 or a local hub)
and its ``[[node]]`` tasks as separate processes, then the same scenario in one process with
the CAN path's quantisation (:func:`rtctl.rig.nodes.inprocess_reference`), and prints the
largest absolute difference of every signal both record, per part (a plant's signals with the
tasks that drive it: the rig's clutch part is the 2L controller, seq/fill/slip/learn), and
whether the selected-signal switches, the task counters and the clutch engagement records are
equal.

What is compared: every signal the supervisor produces or receives from an ECU, and every
signal a node produces (from the node's own run directory). Not compared, because they are
not the same quantity in the two runs: the supervisor's bus view of node outputs (it receives
them one step after the node computed them, as the bus delivers them) and a node's own float64
record of outputs that the reference publishes through their frame's quantisation.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from rtctl.rig.nodes import inprocess_reference, node_run_dir, plan_processes
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.rig.scenario import default_run_path, load_scenario


def _signals(run) -> set[str]:
    return {s for g in run.signals.values() for s in g.values}


def compare(scen_path: str | None, duration_s: float | None, out: Path) -> dict:
    scen = load_scenario(scen_path or default_run_path())
    if not scen.can_plants:
        raise SystemExit(f"{scen.file}: no CAN plant to compare")
    dist = run_scenario(scen, clock="sim", duration_s=duration_s, run_dir=out / "lockstep")
    ref = run_scenario(inprocess_reference(scen), clock="sim", duration_s=duration_s, run_dir=out / "inprocess")
    a, r = load_run(dist.result.run_dir), load_run(ref.result.run_dir)
    plan = plan_processes(scen) if scen.nodes else None
    node_out = set() if plan is None else {s for s, p in plan.producer.items() if p in plan.order and p != "main"}
    quantised = {s for sig in (inprocess_reference(scen).quantised_outputs or {}).values() for s in sig}
    rows = {}

    def add(run, where: str, skip: set[str]):
        for s in sorted(_signals(run) & _signals(r)):
            if s in skip:
                continue
            x, y = run.signal(s)[1], r.signal(s)[1]
            if len(x) != len(y):
                rows[f"{where}:{s}"] = {"max_abs_diff": None, "note": f"{len(x)} vs {len(y)} samples"}
                continue
            both_nan = np.isnan(x) & np.isnan(y)
            d = np.abs(np.where(both_nan, 0.0, x - y))
            rows[f"{where}:{s}"] = {"max_abs_diff": float(np.nanmax(d)) if d.size else 0.0,
                                    "nan_mismatch": int(np.sum(np.isnan(x) != np.isnan(y)))}

    add(a, "main", node_out)
    for n in scen.nodes:
        nr = load_run(node_run_dir(dist.result.run_dir, n.name))
        mine = {s for s, p in plan.producer.items() if p == n.name}
        add(nr, n.name, (_signals(nr) - mine) | (mine & quantised))
    worst = max((v["max_abs_diff"] for v in rows.values() if v["max_abs_diff"] is not None), default=0.0)
    return {"scenario": scen.file, "duration_s": duration_s or scen.scenario.duration_s, "signals": len(rows),
            "max_abs_diff": worst, "nan_mismatches": sum(v.get("nan_mismatch", 0) for v in rows.values()),
            "status": [dist.result.status, ref.result.status], "parts": _parts(rows, scen),
            "events": _events(a, r), "rows": rows}


def _parts(rows: dict, scen) -> dict:
    """Largest difference per part: each plant's signals (its name prefix) together with the
    signals of the tasks that work on it (a task belongs to the plant most of its inputs and
    outputs name: the rig's clutch part is seq/fill/slip/learn); anything else under its prefix."""
    from collections import Counter

    from rtctl.rig.scenario import build_task

    plants = {p.name for p in scen.plants}
    owner = {}
    for cfg in scen.tasks:
        t = build_task(cfg)  # construction only (no configure)
        hits = Counter(x for x in (s.split(".")[0] for s in (*t.inputs, *t.outputs)) if x in plants)
        owner[cfg.name] = hits.most_common(1)[0][0] if hits else cfg.name
    parts: dict[str, dict] = {}
    for key, v in rows.items():
        prefix = key.split(":", 1)[1].split(".")[0]
        p = parts.setdefault(owner.get(prefix, prefix), {"signals": 0, "max_abs_diff": 0.0, "nan_mismatches": 0})
        p["signals"] += 1
        p["nan_mismatches"] += v.get("nan_mismatch", 0)
        if v["max_abs_diff"] is None:
            p["max_abs_diff"] = None
        elif p["max_abs_diff"] is not None:
            p["max_abs_diff"] = max(p["max_abs_diff"], v["max_abs_diff"])
    return parts


def _events(a, r) -> dict:
    """Beyond the sampled signals: the selected signals' switches, the task counters and (a clutch
    run) the engagement records, each equal or not in the two runs."""
    out = {"signal_switches": len(a.meta.get("signal_switches", [])),
           "signal_switches_equal": a.meta.get("signal_switches") == r.meta.get("signal_switches")}
    both = sorted(set(a.task_counters) & set(r.task_counters))
    out["task_counters_differ"] = [t for t in both if a.task_counters[t] != r.task_counters[t]]
    from rtctl.registry import run_reviews

    for review in run_reviews(a):  # an application's event records (the clutch's engagements)
        if review.name not in {x.name for x in run_reviews(r)}:
            out[f"{review.name}_records_equal"] = False
            continue
        ea, er = review.records(a), review.records(r)
        out[f"{review.name}_records"] = [len(ea), len(er)]
        out[f"{review.name}_verdict"] = [review.verdict(a), review.verdict(r)]
        same = json.dumps(ea, sort_keys=True, default=str)  # NaN == NaN here
        out[f"{review.name}_records_equal"] = same == json.dumps(er, sort_keys=True, default=str)
    return out


def _events_ok(ev: dict) -> bool:
    return (ev["signal_switches_equal"] and not ev["task_counters_differ"]
            and all(v for k, v in ev.items() if k.endswith("_records_equal")))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?")
    p.add_argument("--duration", type=float)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="rtctl-can-lockstep-"))
    res = compare(args.scenario, args.duration, out)
    if args.json:
        print(json.dumps(res))
        return 0
    for k, v in sorted(res["rows"].items(), key=lambda kv: -(kv[1]["max_abs_diff"] or 0)):
        print(f"{k:48s} max |diff| {v['max_abs_diff']!s:>12}  {v.get('note', '')}")
    for part, v in sorted(res["parts"].items()):
        print(f"part {part:10s} {v['signals']:4d} signals, max |diff| {v['max_abs_diff']!s}, NaN mismatches {v['nan_mismatches']}")
    ev = res["events"]
    line = (f"events: {ev['signal_switches']} selected-signal switches {'equal' if ev['signal_switches_equal'] else 'DIFFER'}, "
            f"task counters {'equal' if not ev['task_counters_differ'] else 'DIFFER: ' + ', '.join(ev['task_counters_differ'])}")
    for key in [k for k in ev if k.endswith("_records")]:
        app = key[: -len("_records")]
        va, vr = ev.get(f"{app}_verdict", [{}, {}])
        aborted = f" (aborted {va.get('aborted')} vs {vr.get('aborted')})" if "aborted" in va else ""
        line += (f", {app} records {ev[key][0]} vs {ev[key][1]}{aborted}, "
                 f"{'equal' if ev[f'{app}_records_equal'] else 'DIFFER'}")
    print(line)
    print(f"{res['scenario']}: {res['signals']} signals over {res['duration_s']:g} s, max |lockstep - in-process| = "
          f"{res['max_abs_diff']:g}, NaN mismatches {res['nan_mismatches']}; runs in {out}")
    return 0 if res["max_abs_diff"] <= 1e-9 and not res["nan_mismatches"] and _events_ok(ev) else 1


if __name__ == "__main__":
    sys.exit(main())
