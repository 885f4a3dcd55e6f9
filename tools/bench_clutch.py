"""Wet-clutch 2L-NMPC on the real clock, with cyclictest beside it (measurement tool, not a test).

Runs the clutch scenario (rtctl/scenarios/clutch_2l.toml) for N engagements on the real clock
(one process per rate group, SCHED_FIFO, mlockall, the 1 ms group alone on the last CPU) with
the shadow fill task that solves the same EPSAC online in the same 1 ms group, and at the same
time cyclictest (rt-tests) on the 1 ms group's CPU at one priority level below it, 1 ms period,
every sample printed, so the platform's own late wake-ups over the same seconds stand beside
rtctl's deadline misses. Each 1 ms deadline miss is matched with the largest cyclictest
latency within ±5 ms of it (cyclictest's samples are placed on the monotonic clock from its
start time; ±1 ms alignment).

Prints the timing table, the engagement table, the 1 ms group's deadline misses with their
cyclictest neighbours, and the execution time (median/p99) of the fill task with the table and
of the same EPSAC solved online (fill-phase releases), and of the slip task (slip-phase
releases). ``--json`` prints one JSON object.

    python tools/bench_clutch.py --engagements 20          # or: rtctl bench clutch --engagements 20
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_wakeup import cyclictest_command, parse_cyclictest_samples, summarize  # noqa: E402

from rtctl.clutch_metrics import constraint_check, engagement_lines, engagements  # noqa: E402
from rtctl.clutch_scenarios import clutch_scenario  # noqa: E402
from rtctl.reproduce.clutch_2l import _phase_exec_us, _stats  # noqa: E402
from rtctl.run import build_groups, build_selects  # noqa: E402
from rtctl.runtime.recorder import load_run  # noqa: E402
from rtctl.runtime.scheduler import Scheduler, SchedulerConfig  # noqa: E402
from rtctl.runtime.timing import format_table  # noqa: E402
from rtctl.tasklib import clutch_signals as cs  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--engagements", type=int, default=20)
    p.add_argument("--no-cyclictest", action="store_true")
    p.add_argument("--run-dir", type=Path, default=None)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    scen = clutch_scenario(clock="real", n_engagements=args.engagements, shadow_online=True, name="bench-clutch")
    groups = build_groups(scen)
    sc = scen.scenario
    cfg = SchedulerConfig(duration_s=sc.duration_s, tick_ns=sc.tick_ns, clock="real", spin_ns=round(sc.spin_us * 1e3))
    sched = Scheduler(cfg, groups, build_selects(scen, groups))
    fast = min(sched.periods, key=lambda g: sched.periods[g])
    cpu = (sched.affinity.get(fast) or (None,))[0]
    prio = sched.priorities.get(fast)
    ct = None
    ct_t0 = None
    if not args.no_cyclictest and shutil.which("cyclictest") and cpu is not None:
        rest = tuple(c for c in sched.supervisor_cpus or ())
        cmd = cyclictest_command(sc.duration_s + 1.0, max(1, (prio or 80) - 1), cpu, rest or (cpu,))
        ct_t0 = time.monotonic_ns()
        ct = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    run_dir = args.run_dir or Path(tempfile.mkdtemp(prefix="rtctl-bench-clutch-"))
    res = sched.run(run_dir)
    ref = None
    lat = np.zeros(0)
    if ct is not None:
        out, err = ct.communicate(timeout=sc.duration_s + 60)
        lat = parse_cyclictest_samples(out)
        ref = summarize(lat) if lat.size else {"error": err.decode(errors="replace")[-300:]}
    data = load_run(run_dir)
    g = res.stats.groups[fast]
    raw = data.raw[fast]
    t0 = data.meta.get("t0_monotonic_ns")
    dl = raw.deadline_ns
    resp = raw.end_ns - raw.tick * raw.tick_ns
    miss_idx = np.flatnonzero(resp > dl)
    misses = []
    for i in miss_idx:
        t_abs = t0 + int(raw.tick[i]) * raw.tick_ns
        near = None
        if lat.size and ct_t0 is not None:
            k = (t_abs - ct_t0) / 1e6  # cyclictest sample index ~ ms since its start
            lo, hi = int(max(0, k - 6)), int(min(lat.size, k + 6))
            near = float(lat[lo:hi].max() / 1e3) if hi > lo else None
        misses.append({"t_s": float(raw.tick[i] * raw.tick_ns / 1e9), "response_us": float(resp[i] / 1e3),
                       "cyclictest_max_us_within_5ms": near})
    explained = sum(1 for m in misses if m["cyclictest_max_us_within_5ms"] and m["cyclictest_max_us_within_5ms"] > 1000.0)
    fill = _phase_exec_us(data, "fill", cs.PH_FILL)
    fill_online = _phase_exec_us(data, "fill_online", cs.PH_FILL)
    slip = _phase_exec_us(data, "slip", cs.PH_SLIP)
    engs = engagements(data)
    summary = {
        "status": res.status,
        "engagements_completed": len(engs),
        "fast_group": fast,
        "fast_releases": g.releases,
        "fast_deadline_misses": g.deadline_misses,
        "fast_overruns": g.overrun_events,
        "misses": misses,
        "misses_with_cyclictest_over_1ms_within_5ms": explained,
        "cyclictest": ref,
        "cyclictest_over_1ms": int(np.count_nonzero(lat > 1_000_000)) if lat.size else None,
        "exec_us": {"fill_table": _stats(fill), "fill_online_qp": _stats(fill_online), "slip_nepsac": _stats(slip)},
        "fill_online_over_table_median": (float(np.median(fill_online) / np.median(fill)) if fill.size and fill_online.size else None),
        "constraints": constraint_check(data),
        "rt_os_warnings": res.rt_os.get("warnings", []),
        "run_dir": str(run_dir),
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    print(format_table(res.stats))
    print("\n".join(engagement_lines(data)))
    print(f"\n1 ms group '{fast}': {g.deadline_misses} deadline misses, {g.overrun_events} overruns in {g.releases} releases")
    for m in misses[:30]:
        print(f"  miss at t = {m['t_s']:.3f} s, response {m['response_us']:.0f} us; cyclictest max within 5 ms: "
              f"{m['cyclictest_max_us_within_5ms']} us")
    if ref:
        print(f"cyclictest beside it (CPU {cpu}, priority {max(1, (prio or 80) - 1)}): {ref}")
        print(f"  {explained} of {len(misses)} rtctl misses have a cyclictest wake-up > 1 ms late within 5 ms")
    e = summary["exec_us"]
    print(f"fill task, fill phase: table median/p99 = {e['fill_table'].get('median_us', float('nan')):.1f}/"
          f"{e['fill_table'].get('p99_us', float('nan')):.1f} us; same EPSAC online (active set) "
          f"{e['fill_online_qp'].get('median_us', float('nan')):.1f}/{e['fill_online_qp'].get('p99_us', float('nan')):.1f} us")
    print(f"slip task (NEPSAC), slip phase: median/p99 = {e['slip_nepsac'].get('median_us', float('nan')):.1f}/"
          f"{e['slip_nepsac'].get('p99_us', float('nan')):.1f} us; run dir {run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
