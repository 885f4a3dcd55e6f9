"""Recording overhead: the 1 ms task with and without run.mcap (and a live .rrd), back to back.

A 1 ms rate group (one task producing ``--signals`` outputs, a few µs of work) next to a
10 ms group, on the real clock, ``--rounds`` rounds of A/B(/C) runs of ``--duration`` s each,
interleaved so that drifting machine load hits every variant alike:

    off      SchedulerConfig(record_mcap=False)  (no recording at all)
    mcap     the default: the supervisor drains the logs into run.mcap every 0.5 s
    rerun    mcap + a live rerun stream saved to an .rrd (``--rerun``)

Per run: p50/p99/max of the 1 ms task's execution time and release jitter [µs], deadline
misses, and the supervisor's drain time per second of run. Printed: every run, then the
median over rounds of each variant and the ratios to "off". On a shared, loaded machine the
run-to-run spread is the noise floor: compare the ratio with the spread of "off" itself.

    python rtctl/bench/recording.py --duration 20 --rounds 3 [--rerun] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from rtctl.runtime.recorder import load_run
from rtctl.runtime.scheduler import RateGroup, Scheduler, SchedulerConfig
from rtctl.tasks import Task


class Work(Task):
    """``n`` outputs from a short arithmetic loop (about a controller's bookkeeping)."""

    def __init__(self, name: str, n: int):
        super().__init__(name, (), tuple(f"{name}.y{i}[1]" for i in range(n)))
        self.k = 0

    def step(self, t, inputs):
        self.k += 1
        k = self.k
        return {s: float((k * (i + 3)) % 97) for i, s in enumerate(self.outputs)}


def one_run(variant: str, duration_s: float, n_signals: int, work_dir: Path) -> dict:
    run_dir = Path(tempfile.mkdtemp(prefix=f"bench-rec-{variant}-", dir=work_dir))
    cfg = SchedulerConfig(duration_s=duration_s, clock="real", record_mcap=variant != "off")
    sinks = []
    if variant == "rerun":
        from rtctl.viz.rerun_view import RerunSink

        sinks = [RerunSink(save=run_dir / "live.rrd")]
    groups = [RateGroup("g1ms", 1, [Work("fast", n_signals)]), RateGroup("g10ms", 10, [Work("slow", n_signals)])]
    res = Scheduler(cfg, groups).run(run_dir / "run", sinks=sinks)
    d = load_run(res.run_dir)
    raw = d.raw["g1ms"]
    ideal = raw.tick * raw.tick_ns
    ex = (raw.task_end_ns[:, 0] - raw.task_start_ns[:, 0]) / 1e3
    jit = (raw.start_ns - ideal) / 1e3
    rec = d.meta.get("recording", {})
    out = {
        "variant": variant,
        "releases": int(len(raw)),
        "skipped": int(res.stats.groups["g1ms"].skipped),
        "deadline_misses": int(res.stats.groups["g1ms"].deadline_misses),
        "exec_p50_us": float(np.percentile(ex, 50)), "exec_p99_us": float(np.percentile(ex, 99)), "exec_max_us": float(ex.max()),
        "jitter_p50_us": float(np.percentile(jit, 50)), "jitter_p99_us": float(np.percentile(jit, 99)), "jitter_max_us": float(jit.max()),
        "drain_ms_per_s": 1e3 * float(rec.get("drain_time_s", 0.0)) / duration_s,
        "mcap_bytes": (res.run_dir / "run.mcap").stat().st_size if (res.run_dir / "run.mcap").exists() else 0,
        "warnings": res.rt_os.get("warnings", []),
    }
    shutil.rmtree(run_dir, ignore_errors=True)
    return out


KEYS = ("exec_p50_us", "exec_p99_us", "exec_max_us", "jitter_p50_us", "jitter_p99_us", "jitter_max_us", "deadline_misses", "drain_ms_per_s")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="seconds per run (default 20)")
    p.add_argument("--rounds", type=int, default=3, help="A/B rounds (default 3)")
    p.add_argument("--signals", type=int, default=10, help="outputs of each task (default 10)")
    p.add_argument("--rerun", action="store_true", help="also measure mcap + a live .rrd")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    variants = ["off", "mcap"] + (["rerun"] if a.rerun else [])
    work = Path(tempfile.mkdtemp(prefix="rtctl-bench-recording-"))
    runs = []
    try:
        for r in range(a.rounds):
            order = variants if r % 2 == 0 else variants[::-1]
            for v in order:
                res = one_run(v, a.duration, a.signals, work)
                res["round"] = r
                runs.append(res)
                if not a.json:
                    print(f"round {r} {v:6s} " + "  ".join(f"{k}={res[k]:.1f}" for k in KEYS), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    med = {v: {k: float(np.median([x[k] for x in runs if x["variant"] == v])) for k in KEYS} for v in variants}
    spread = {v: {k: [float(min(x[k] for x in runs if x["variant"] == v)), float(max(x[k] for x in runs if x["variant"] == v))]
                  for k in ("exec_p99_us", "jitter_p99_us")} for v in variants}
    ratio = {v: {k: (med[v][k] / med["off"][k] if med["off"][k] else float("nan")) for k in ("exec_p50_us", "exec_p99_us", "jitter_p99_us")}
             for v in variants if v != "off"}
    load = os.getloadavg()
    if a.json:
        print(json.dumps({"duration_s": a.duration, "rounds": a.rounds, "signals": a.signals, "loadavg": load,
                          "runs": runs, "median": med, "spread": spread, "ratio_vs_off": ratio}))
        return 0
    print(f"\n1 ms task, {a.signals} signals per task, {a.duration:g} s x {a.rounds} rounds per variant; load average {load[0]:.2f}")
    print(f"{'median':8s} {'exec p50':>9s} {'exec p99':>9s} {'jit p50':>8s} {'jit p99':>8s} {'jit max':>8s} {'misses':>7s} {'drain ms/s':>10s}   [us]")
    for v in variants:
        m = med[v]
        print(f"{v:8s} {m['exec_p50_us']:9.1f} {m['exec_p99_us']:9.1f} {m['jitter_p50_us']:8.1f} {m['jitter_p99_us']:8.1f} "
              f"{m['jitter_max_us']:8.1f} {m['deadline_misses']:7.0f} {m['drain_ms_per_s']:10.2f}")
    for v, q in ratio.items():
        print(f"ratio {v}/off: exec p50 {q['exec_p50_us']:.2f}, exec p99 {q['exec_p99_us']:.2f}, jitter p99 {q['jitter_p99_us']:.2f}")
    for v, s in spread.items():
        print(f"spread {v}: exec p99 {s['exec_p99_us'][0]:.1f}..{s['exec_p99_us'][1]:.1f}, jitter p99 {s['jitter_p99_us'][0]:.1f}..{s['jitter_p99_us'][1]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
