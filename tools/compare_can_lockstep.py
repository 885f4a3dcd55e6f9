"""Lockstep over the bus vs the in-process run with the same quantisation (measurement tool).

    python tools/compare_can_lockstep.py [SCENARIO] [--duration S] [--json]
    rtctl bench can-lockstep [SCENARIO] [--duration S]

Runs SCENARIO (default: the default `rtctl run` rig) on the simulated clock with its CAN plants
as ECU processes in lockstep over the bus the scenario names (``auto``: vcan0 or a local hub)
and its ``[[node]]`` tasks as separate processes, then the same scenario in one process with
the CAN path's quantisation (:func:`rtctl.can_nodes.inprocess_reference`), and prints the
largest absolute difference of every signal both record.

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

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rtctl.can_nodes import inprocess_reference, node_run_dir, plan_processes  # noqa: E402
from rtctl.run import run_scenario  # noqa: E402
from rtctl.runtime.recorder import load_run  # noqa: E402
from rtctl.scenario import default_run_path, load_scenario  # noqa: E402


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
            "status": [dist.result.status, ref.result.status], "rows": rows}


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
    print(f"{res['scenario']}: {res['signals']} signals over {res['duration_s']:g} s, max |lockstep - in-process| = "
          f"{res['max_abs_diff']:g}, NaN mismatches {res['nan_mismatches']}; runs in {out}")
    return 0 if res["max_abs_diff"] <= 1e-9 and not res["nan_mismatches"] else 1


if __name__ == "__main__":
    sys.exit(main())
