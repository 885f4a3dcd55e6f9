"""Wake-up latency of the 1 ms group vs cyclictest, back to back (measurement tool, not a test).

1. rtctl: one 1 ms rate group with an empty task on the real clock for N seconds at
   SCHED_FIFO priority P (mlockall, the group alone on the last CPU). Wake-up latency of a
   release = actual start - ideal release (the group's release jitter).
2. cyclictest (rt-tests) at the same period (-i 1000), priority (-p P), one thread (-t 1),
   same duration (-D), mlockall (-m), pinned to the same CPU (-a, --mainaffinity for its main
   thread), every sample printed in ns (-v -N) so both percentiles are computed the same way.

Prints p50/p99/p99.9/max [µs] of both and the rtctl/cyclictest ratios; ``--json`` prints one
JSON object. ``--no-spin-row`` adds an rtctl row without the busy spin (pure clock_nanosleep
wake-up, the like-for-like comparison with cyclictest's mechanism).

    python rtctl/bench/wakeup.py --duration 20 --priority 80
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from rtctl.report.baseline import parse_cyclictest_samples  # one parser for both cyclictest users
from rtctl.runtime.recorder import load_run
from rtctl.platform.rt_os import available_cpus
from rtctl.runtime.scheduler import RateGroup, Scheduler, SchedulerConfig
from rtctl.tasks import Task


class Empty(Task):
    def __init__(self) -> None:
        super().__init__("empty", (), ())

    def step(self, t_s, inputs):
        return {}


def summarize(lat_ns: np.ndarray) -> dict:
    us = np.asarray(lat_ns, dtype=np.float64) / 1e3
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    return {
        "samples": int(us.size),
        "p50_us": float(p50),
        "p99_us": float(p99),
        "p999_us": float(p999),
        "max_us": float(us.max()),
        "over_1ms": int(np.count_nonzero(us > 1000.0)),
    }


def run_rtctl(duration_s: float, priority: int, spin_ns: int | None, cpu: int, rest: tuple[int, ...]) -> dict:
    run_dir = Path(tempfile.mkdtemp(prefix="rtctl-bench-wakeup-"))
    kw = {} if spin_ns is None else {"spin_ns": spin_ns}
    cfg = SchedulerConfig(
        duration_s=duration_s,
        clock="real",
        priorities={"wake": priority},
        cpu_affinity={"wake": (cpu,)},
        **kw,
    )
    res = Scheduler(cfg, [RateGroup("wake", 1, tasks=[Empty()])]).run(run_dir)
    raw = load_run(run_dir).raw["wake"]
    lat = raw.start_ns - raw.tick * raw.tick_ns
    out = summarize(lat)
    out["skipped"] = res.stats.groups["wake"].skipped
    out["spin_us"] = cfg.spin_ns / 1e3
    out["warnings"] = res.rt_os.get("warnings", [])
    shutil.rmtree(run_dir, ignore_errors=True)
    return out


def cyclictest_command(duration_s: float, priority: int, cpu: int, rest: tuple[int, ...]) -> list[str]:
    """cyclictest: 1 thread, 1 ms absolute period, SCHED_FIFO ``priority``, mlockall, on ``cpu``.

    ``-d 0``: without it cyclictest 2.40 gives a single ``-a``-pinned thread a 1500 us interval.
    """
    exe = shutil.which("cyclictest")
    if exe is None:
        raise SystemExit("cyclictest not found (Debian/Ubuntu: apt-get install rt-tests)")
    cmd = [
        exe, "-m", "-p", str(priority), "-i", "1000", "-d", "0", "-t", "1",
        "-D", f"{max(1, int(round(duration_s)))}", "-a", str(cpu), "-v", "-N", "-q",
    ]
    if rest:
        cmd += [f"--mainaffinity={','.join(map(str, rest))}"]
    return cmd


def run_cyclictest(duration_s: float, priority: int, cpu: int, rest: tuple[int, ...]) -> dict:
    cmd = cyclictest_command(duration_s, priority, cpu, rest)
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=duration_s + 60)
    samples = parse_cyclictest_samples(proc.stdout)
    if proc.returncode != 0 or samples.size == 0:
        raise SystemExit(f"cyclictest failed (exit {proc.returncode}): {proc.stderr.decode(errors='replace')[-500:]}")
    out = summarize(samples)
    out["command"] = " ".join(cmd)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="seconds per measurement (default 20)")
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority of both (default 80)")
    p.add_argument("--spin-us", type=int, default=None, help="rtctl busy spin before release [us] (default: scheduler default)")
    p.add_argument("--cpu", type=int, default=None, help="CPU for the measured thread (default: the last one)")
    p.add_argument("--no-spin-row", action="store_true", help="also measure rtctl with spin 0")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    cpus = available_cpus()
    cpu = args.cpu if args.cpu is not None else cpus[-1]
    rest = tuple(c for c in cpus if c != cpu)
    spin_ns = None if args.spin_us is None else args.spin_us * 1000

    rows: dict[str, dict] = {}
    rows["rtctl"] = run_rtctl(args.duration, args.priority, spin_ns, cpu, rest)
    if args.no_spin_row:
        rows["rtctl_no_spin"] = run_rtctl(args.duration, args.priority, 0, cpu, rest)
    rows["cyclictest"] = run_cyclictest(args.duration, args.priority, cpu, rest)
    c = rows["cyclictest"]
    ratios = {
        name: {k: (r[k] / c[k] if c[k] > 0 else float("nan")) for k in ("p50_us", "p99_us", "max_us")}
        for name, r in rows.items()
        if name != "cyclictest"
    }
    if args.json:
        print(json.dumps({"duration_s": args.duration, "priority": args.priority, "cpu": cpu, "rows": rows, "ratio_vs_cyclictest": ratios}))
        return 0
    print(f"wake-up latency, 1 ms period, SCHED_FIFO {args.priority}, CPU {cpu}, {args.duration:g} s each")
    print(f"{'':24s} {'samples':>8s} {'p50[us]':>9s} {'p99[us]':>9s} {'p99.9[us]':>10s} {'max[us]':>9s} {'>1ms':>6s}")
    for name, r in rows.items():
        label = name if name == "cyclictest" else f"{name} (spin {r['spin_us']:g} us)"
        print(f"{label:24s} {r['samples']:8d} {r['p50_us']:9.1f} {r['p99_us']:9.1f} {r['p999_us']:10.1f} {r['max_us']:9.1f} {r['over_1ms']:6d}")
    for name, q in ratios.items():
        print(f"ratio {name}/cyclictest: p50 {q['p50_us']:.2f}  p99 {q['p99_us']:.2f}  max {q['max_us']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
