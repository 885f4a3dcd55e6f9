"""The free-running CAN rig on this machine (measurement tool, not a test).

    python rtctl/bench/can.py [--scenario FILE] [--duration S] [--no-cyclictest] [--json]
    rtctl bench can [--duration S] ...

1. starts cyclictest (rt-tests) beside the run: 1 ms period, SCHED_FIFO at the 1 ms group's
   priority, pinned to the 1 ms group's CPU, for the run's duration (so both see the same
   machine at the same time: the hub, the ECU processes, the other groups, the other users);
2. runs the scenario (default: the default `rtctl run` rig) on the real clock, free-running
   ECU processes over the bus the scenario names (``auto``: vcan0 or a local hub);
3. prints, per rate group: releases, deadline misses, overruns/skipped, wake-up jitter
   p50/p99/max and execution p99; cyclictest's wake-up latency p50/p99/max and how many of
   its cycles woke more than 1 ms late (what a C loop would have missed); the one-way frame
   latency p50/p99/max per frame id at each receiver; the CPU use of every process; for a
   clutch run the engagements completed and aborted and the sequencer's stale-input counts.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from rtctl.bench.wakeup import cyclictest_command, parse_cyclictest_samples, summarize

from rtctl.rig.can_report import frame_latency_rows, load_can_json
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run
from rtctl.platform.rt_os import available_cpus
from rtctl.rig.scenario import default_run_path, load_scenario


def _cyclictest_in_background(duration_s: float, priority: int, cpu: int, rest: tuple[int, ...], out: dict):
    cmd = cyclictest_command(duration_s, priority, cpu, rest)

    def run():
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=duration_s + 120)
        s = parse_cyclictest_samples(p.stdout)
        out["command"] = " ".join(cmd)
        out["exit"] = p.returncode
        if s.size:
            out.update(summarize(s))
            out["cycles"] = int(s.size)
            out["cycles_over_1ms"] = int(np.sum(s > 1_000_000))
        else:
            out["error"] = p.stderr.decode(errors="replace")[-300:]

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _app_verdicts(d) -> dict:
    """Each application's verdict of the run (the clutch: engagements completed/aborted, stale inputs)."""
    from rtctl.registry import run_reviews

    return {review.name: review.verdict(d) for review in run_reviews(d)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", help="scenario file (default: the default `rtctl run` scenario)")
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--no-cyclictest", action="store_true")
    p.add_argument("--priority", type=int, default=99, help="cyclictest's SCHED_FIFO priority (99: above the rig's CPU plan, so it measures the host)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    scen = load_scenario(args.scenario or default_run_path())
    cpus = available_cpus()
    fast_cpu = cpus[-1]  # the scheduler's default: the fastest group alone on the last CPU
    rest = tuple(c for c in cpus if c != fast_cpu)
    ct: dict = {}
    th = None
    if not args.no_cyclictest:
        th = _cyclictest_in_background(args.duration + 1.0, args.priority, fast_cpu, rest, ct)
    run_dir = Path(tempfile.mkdtemp(prefix="rtctl-measure-can-")) / "run"
    res = run_scenario(scen, clock="real", duration_s=args.duration, run_dir=run_dir, progress=lambda m: print(f"  .. {m}", file=sys.stderr))
    if th is not None:
        th.join(timeout=args.duration + 150)
    d = load_run(run_dir)
    groups = {}
    for g, st in d.stats.groups.items():
        groups[g] = {
            "period_ms": st.period_ns / 1e6, "releases": st.releases, "deadline_misses": st.deadline_misses,
            "overruns": st.overruns, "skipped": st.skipped,
            "jitter_us": {k: getattr(st.jitter, k) / 1e3 for k in ("p50", "p99", "max")},
            "exec_p99_us": st.exec.p99 / 1e3,
        }
    can = load_can_json(run_dir) or {}
    frames = [{"receiver": r["receiver"], "id": r["id"], "name": r.get("name"), "n": r.get("rx"), **(r.get("latency") or {})}
              for r in frame_latency_rows(d)]
    faults = {drv: {k: v for k, v in (h.get("counters") or {}).items() if v and k not in ("frames_rx", "frames_accepted", "frames_tx")}
              for drv, h in d.driver_health.items()}
    out = {"scenario": scen.scenario.name, "duration_s": args.duration, "status": res.result.status, "run_dir": str(run_dir),
           "bus": can.get("bus"), "groups": groups, "cyclictest": ct or None, "frames": frames, "cpu": can.get("cpu"),
           "driver_faults": faults, "task_faults": {t: {k: v for k, v in c.items() if v and k != "last_fault"} for t, c in d.task_counters.items()}}
    out.update(_app_verdicts(d))  # key "clutch" on the default rig
    if args.json:
        print(json.dumps(out, default=str))
        return 0
    print(f"scenario {out['scenario']}, {args.duration:g} s, real clock, status {out['status']}; bus {out['bus']}")
    print(f"{'group':10s} {'period':>7s} {'releases':>8s} {'dl_miss':>7s} {'overrun':>7s} {'skipped':>7s}  jitter p50/p99/max [us]  exec p99 [us]")
    for g, r in groups.items():
        j = r["jitter_us"]
        print(f"{g:10s} {r['period_ms']:6g}ms {r['releases']:8d} {r['deadline_misses']:7d} {r['overruns']:7d} {r['skipped']:7d}"
              f"  {j['p50']:7.0f}/{j['p99']:7.0f}/{j['max']:7.0f}   {r['exec_p99_us']:9.0f}")
    if ct.get("cycles"):
        print(f"cyclictest beside it (CPU {fast_cpu}, FIFO {args.priority}, 1 ms): {ct['cycles']} cycles, latency "
              f"p50/p99/max {ct['p50_us']:.0f}/{ct['p99_us']:.0f}/{ct['max_us']:.0f} us, {ct['cycles_over_1ms']} cycles woke > 1 ms late")
    elif not args.no_cyclictest:
        print(f"cyclictest: {ct.get('error', 'no samples')}")
    print(f"{'receiver':22s} {'id':6s} {'frame':18s} {'frames':>7s} one-way latency p50/p99/max [us]")
    for f in frames:
        print(f"{f['receiver'][:22]:22s} {f['id']:6s} {str(f['name'])[:18]:18s} {f['n'] or 0:7d} "
              f"{f.get('p50_us')}/{f.get('p99_us')}/{f.get('max_us')}")
    print("CPU per process: " + ", ".join(f"{k} {v['cpu_percent']:.0f} %" for k, v in sorted((out["cpu"] or {}).items(), key=lambda kv: -kv[1]["cpu_s"])))
    c = out.get("clutch")
    if c:
        print(f"clutch engagements: {c['completed']} completed, {c['aborted']} aborted ({c['stale_aborts']} on stale inputs); "
              f"sequencer stale reads {c['stale_reads']} in {c['stale_releases']} releases, longest gap {c['stale_max_ms']:g} ms; "
              f"(5.34)/(5.36) violations {c['violations']}")
    print("driver faults: " + json.dumps(faults))
    print("task faults: " + json.dumps(out["task_faults"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
