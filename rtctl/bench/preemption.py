"""Does a slow group delay the 1 ms group? (measurement tool, not a test)

A trivial 1 ms task runs next to a 100 ms task that burns 30 ms of CPU per release, under the
real clock (one process per rate group, rate-monotonic SCHED_FIFO priorities, mlockall, and
by default the 1 ms group alone on one CPU). Prints the timing table and the 1 ms group's
deadline misses, release jitter p50/p99/max and execution time p99.

Product acceptance: zero 1 ms deadline misses over 30 s. Exit status 0 when met, 1 when not.

``--reference`` then runs the platform floor back to back: the same slow group alone, with
``cyclictest`` (C, same priority, same CPU, 1 ms period) in place of the 1 ms group, and
reports how many of its wake-ups came more than one period late. On a virtual machine whose
vCPUs get descheduled by the host, that number is not zero either, and no user-space code
can do better than it.

    python rtctl/bench/preemption.py                     # 30 s, defaults
    python rtctl/bench/preemption.py --duration 10 --no-affinity --json
    python rtctl/bench/preemption.py --reference
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rtctl.runtime.scheduler import RateGroup, Scheduler, SchedulerConfig
from rtctl.runtime.timing import format_table
from rtctl.tasks import Task


class FastTask(Task):
    """A trivial 1 ms controller: u = -0.5 * y_slow + 1."""

    def __init__(self) -> None:
        super().__init__("fast_ctl", ("slow.y[1]",), ("fast.u[1]",))

    def step(self, t_s, inputs):
        return {"fast.u[1]": 1.0 - 0.5 * inputs["slow.y[1]"]}


class BurnTask(Task):
    """Burns ``burn_s`` of CPU per release (benchmark only: it reads the clock to do so)."""

    def __init__(self, burn_s: float, inputs: tuple[str, ...] = ("fast.u[1]",)) -> None:
        super().__init__("slow_burn", inputs, ("slow.y[1]",))
        self.burn_s = burn_s

    def step(self, t_s, inputs):
        end = time.perf_counter() + self.burn_s
        x = 0.0
        while time.perf_counter() < end:
            x += 1.0
        return {"slow.y[1]": sum(inputs.values()) + 1e-12 * x}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="run length [s] (default 30)")
    p.add_argument("--burn-ms", type=float, default=30.0, help="CPU burnt per 100 ms release [ms] (default 30)")
    p.add_argument("--slow-period-ms", type=int, default=100, help="period of the slow group [ms] (default 100)")
    p.add_argument("--spin-us", type=int, default=None, help="busy-spin before each release [us] (default: scheduler default)")
    p.add_argument("--no-affinity", action="store_true", help="do not pin groups to CPUs (let the kernel place them)")
    p.add_argument("--no-fifo", action="store_true", help="no SCHED_FIFO (shows what the priorities buy)")
    p.add_argument("--run-dir", type=Path, default=None, help="keep the run directory here (default: a temp dir)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--reference", action="store_true", help="then run cyclictest next to the slow group alone")
    args = p.parse_args(argv)

    groups = [
        RateGroup("fast", 1, tasks=[FastTask()]),
        RateGroup("slow", args.slow_period_ms, tasks=[BurnTask(args.burn_ms / 1e3)]),
    ]
    kw = {}
    if args.spin_us is not None:
        kw["spin_ns"] = args.spin_us * 1000
    cfg = SchedulerConfig(
        duration_s=args.duration,
        clock="real",
        sched_fifo=not args.no_fifo,
        cpu_affinity=None if args.no_affinity else "auto",
        **kw,
    )
    run_dir = args.run_dir or Path(tempfile.mkdtemp(prefix="rtctl-bench-preemption-"))
    sched = Scheduler(cfg, groups)
    res = sched.run(run_dir)
    f = res.stats.groups["fast"]
    ft = res.stats.tasks["fast_ctl"]
    s = res.stats.groups["slow"]
    ok = f.deadline_misses == 0 and f.skipped == 0 and res.status == "completed"
    summary = {
        "duration_s": args.duration,
        "status": res.status,
        "fifo": not args.no_fifo,
        "affinity": None if args.no_affinity else "auto",
        "fast_releases": f.releases,
        "fast_skipped": f.skipped,
        "fast_deadline_misses": f.deadline_misses,
        "fast_jitter_us": {"p50": f.jitter.p50 / 1e3, "p99": f.jitter.p99 / 1e3, "p999": f.jitter.p999 / 1e3, "max": f.jitter.max / 1e3},
        "fast_exec_us": {"p50": f.exec.p50 / 1e3, "p99": f.exec.p99 / 1e3, "max": f.exec.max / 1e3},
        "fast_task_exec_us": {"p50": ft.exec.p50 / 1e3, "p99": ft.exec.p99 / 1e3, "max": ft.exec.max / 1e3},
        "fast_response_us": {"p99": f.response.p99 / 1e3, "max": f.response.max / 1e3},
        "slow_releases": s.releases,
        "slow_exec_ms": {"p50": s.exec.p50 / 1e6, "max": s.exec.max / 1e6},
        "slow_deadline_misses": s.deadline_misses,
        "rt_os_warnings": res.rt_os.get("warnings", []),
        "acceptance_zero_fast_misses": ok,
        "run_dir": str(run_dir),
    }
    if args.reference:
        summary["reference"] = _reference(args, cfg, sched)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_table(res.stats))
        print()
        print(
            f"1 ms group: {f.deadline_misses} deadline misses, {f.skipped} skipped in {f.releases} releases "
            f"({args.duration:g} s, slow group burning {args.burn_ms:g} ms every {args.slow_period_ms} ms)"
        )
        print(
            f"  jitter p50/p99/max = {f.jitter.p50 / 1e3:.1f}/{f.jitter.p99 / 1e3:.1f}/{f.jitter.max / 1e3:.1f} us; "
            f"release exec p99 = {f.exec.p99 / 1e3:.1f} us (task update p99 = {ft.exec.p99 / 1e3:.1f} us)"
        )
        print(f"  acceptance (zero 1 ms deadline misses): {'PASS' if ok else 'FAIL'}; run dir {run_dir}")
        ref = summary.get("reference")
        if ref:
            print(
                f"reference, cyclictest (C) on CPU {ref['cpu']} at priority {ref['priority']} next to the same slow group: "
                f"{ref['late_over_1ms']} wake-ups > 1 ms late, {ref['missing_cycles']} cycles lost, in {ref['samples']} cycles; "
                f"p50/p99/max = {ref['p50_us']:.1f}/{ref['p99_us']:.1f}/{ref['max_us']:.1f} us"
            )
    return 0 if ok else 1


def _reference(args, cfg: SchedulerConfig, sched: Scheduler) -> dict:
    """cyclictest on the fast group's CPU and priority while the slow group runs alone."""
    from rtctl.bench.wakeup import cyclictest_command, parse_cyclictest_samples, summarize

    from rtctl.platform.rt_os import available_cpus

    cpus = available_cpus()
    cpu = (sched.affinity.get("fast") or (cpus[-1],))[0]
    rest = tuple(c for c in cpus if c != cpu)
    prio = sched.priorities.get("fast") or 80
    cmd = cyclictest_command(args.duration, prio, cpu, rest)
    ct = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    slow_only = [RateGroup("slow", args.slow_period_ms, tasks=[BurnTask(args.burn_ms / 1e3, inputs=())])]
    # the slow group keeps the priority and CPU set it had next to the fast group
    slow_aff = sched.affinity.get("slow")
    ref_cfg = dataclasses.replace(
        cfg,
        priorities={"slow": sched.priorities["slow"]} if sched.priorities.get("slow") else None,
        cpu_affinity={"slow": slow_aff} if slow_aff else None,
    )
    Scheduler(ref_cfg, slow_only).run(Path(tempfile.mkdtemp(prefix="rtctl-bench-preemption-ref-")))
    out, err = ct.communicate(timeout=args.duration + 60)
    lat = parse_cyclictest_samples(out)
    if lat.size == 0:
        raise SystemExit(f"cyclictest failed: {err.decode(errors='replace')[-400:]}")
    ref = summarize(lat)
    ref.update(
        cpu=cpu,
        priority=prio,
        late_over_1ms=int(np.count_nonzero(lat > 1_000_000)),
        missing_cycles=max(0, int(round(args.duration * 1000)) - int(lat.size)),
        command=" ".join(cmd),
    )
    return ref


if __name__ == "__main__":
    sys.exit(main())
