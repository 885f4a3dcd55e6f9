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

Same run, same 1 ms group, same inputs: the fill task (its table through the generated Python
the scenario names, tables/clutch_fill_runtime_table.py), a shadow fill task evaluating the
same table with the generic evaluator (``fill_generic``) and one solving the same EPSAC online
at every release (``fill_online``); their outputs are not applied, their currents are compared
with the applied one. Then, off-line on the fill-phase parameters θ of that run (rebuilt from
the recorded ŷ, n, p_ref and applied current), one evaluation per call of the generic table,
the generated Python, the C export (timed in C; ``--c-budget-kb``, the C carries the whole
certified-set test) and DAQP/OSQP/active set on the table's QP (rtctl/bench/qp.py), and the
configure cost of the evaluator (loading the shipped file; ``--measure-codegen``: generating
the code in memory instead, minutes for the 1004-piece certificate). Load average printed.

    python rtctl/apps/clutch/bench.py --engagements 20          # or: rtctl bench clutch --engagements 20
    rtctl bench clutch --clock sim --engagements 6 --no-cyclictest --json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rtctl.bench.wakeup import cyclictest_command, parse_cyclictest_samples, summarize

from rtctl.apps.clutch.metrics import constraint_check, engagement_lines, engagements
from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.apps.clutch.reproduce_2l import _phase_exec_us, _stats
from rtctl.rig.run import build_groups, build_selects
from rtctl.runtime.recorder import load_run
from rtctl.runtime.scheduler import Scheduler, SchedulerConfig
from rtctl.runtime.timing import format_table
from rtctl.apps.clutch import signals as cs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--engagements", type=int, default=20)
    p.add_argument("--no-cyclictest", action="store_true")
    p.add_argument("--run-dir", type=Path, default=None)
    p.add_argument("--clock", choices=("real", "sim"), default="real")
    p.add_argument("--c-budget-kb", type=float, default=4096.0, help="size budget of the C export (default 4096 kB)")
    p.add_argument("--measure-codegen", action="store_true", help="also time the in-memory code generation")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    load_before = os.getloadavg()

    scen = clutch_scenario(clock=args.clock, n_engagements=args.engagements, shadow_online=True, shadow_generic=True,
                           name="bench-clutch")
    groups = build_groups(scen)
    sc = scen.scenario
    cfg = SchedulerConfig(duration_s=sc.duration_s, tick_ns=sc.tick_ns, clock=args.clock, spin_ns=round(sc.spin_us * 1e3))
    sched = Scheduler(cfg, groups, build_selects(scen, groups))
    fast = min(sched.periods, key=lambda g: sched.periods[g])
    cpu = (sched.affinity.get(fast) or (None,))[0]
    prio = sched.priorities.get(fast)
    ct = None
    ct_t0 = None
    if args.clock == "real" and not args.no_cyclictest and shutil.which("cyclictest") and cpu is not None:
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
    t0 = data.meta.get("t0_monotonic_ns") or 0  # None on the simulated clock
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
    fill_generic = _phase_exec_us(data, "fill_generic", cs.PH_FILL)
    slip = _phase_exec_us(data, "slip", cs.PH_SLIP)
    engs = engagements(data)
    fill_task = next(t for gr in groups for t in gr.tasks if t.name == "fill")
    agree = _same_run_agreement(data)
    offline = _offline(fill_task, data, args)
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
        "fill_generic_over_table_median": (float(np.median(fill_generic) / np.median(fill)) if fill.size and fill_generic.size else None),
        "fill_evaluator": data.task_counters["fill"].get("evaluator"),
        "fill_counters": {k: data.task_counters["fill"].get(k) for k in ("active_steps", "uncertified_steps", "fallback_solves")},
        "same_run_agreement": agree,
        "offline": offline,
        "clock": args.clock,
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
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
    _print_exec(summary, fill_generic)
    print(f"run dir {run_dir}")
    return 0


def _fmt(st: dict) -> str:
    if not st.get("n"):
        return f"{'-':>10}{'-':>10}{'-':>8}"
    return f"{st['median_us']:>10.1f}{st['p99_us']:>10.1f}{st['n']:>8d}"


def _print_exec(summary: dict, fill_generic) -> None:
    e = summary["exec_us"]
    la, lb = summary["load_average_before"], summary["load_average_after"]
    print(f"\ntask execution time, {summary['clock']} clock, same run (load average {la[0]:.2f} before, {lb[0]:.2f} after):")
    print(f"  {'task (phase)':<44}{'median us':>10}{'p99 us':>10}{'n':>8}")
    print(f"  {'fill: table, generated Python (fill)':<44}{_fmt(e['fill_table'])}")
    print(f"  {'fill_generic: table, generic evaluator (fill)':<44}{_fmt(_stats(fill_generic))}")
    print(f"  {'fill_online: same EPSAC QP online (fill)':<44}{_fmt(e['fill_online_qp'])}")
    print(f"  {'slip: NEPSAC (slip)':<44}{_fmt(e['slip_nepsac'])}")
    print(f"  fill evaluator: {summary['fill_evaluator']}")
    a = summary["same_run_agreement"]
    print(f"  same run: max |i_fill - i_fill_generic| = {a['max_abs_diff_generic_A']:.3g} A, "
          f"max |i_fill - i_fill_online| (certified releases) = {a['max_abs_diff_online_certified_A']:.3g} A, "
          f"certified flag identical: {a['certified_flags_identical']}")
    off = summary["offline"]
    if off:
        print(f"\nper call on the run's {off['n_points']} fill-phase θ ({off['certified_fraction'] * 100:.1f} % certified; "
              f"Python {off['python_code_kb']:.0f} kB, {off['python_code_pieces']} of {off['certified_pieces']} pieces as code; "
              f"C {off['c_code_kb']:.0f} kB):")
        print(f"  {'path':<16}{'median us':>11}{'p99 us':>10}{'max|du|':>11}")
        for k, v in off["paths"].items():
            print(f"  {k:<16}{v['median_us']:>11.3f}{v['p99_us']:>10.3f}{v['max_abs_diff']:>11.2e}")
        print(f"  generated Python answered {off['python_rest_share'] * 100:.1f} % of the calls through the table's own test")
        print(f"  configure: load + warm the shipped Python {off['configure_load_s']:.2f} s; offline bench (C build + timings) {off['offline_bench_s']:.0f} s"
              + (f"; generating the Python in memory {off['configure_codegen_s']:.1f} s" if off.get("configure_codegen_s") else ""))


def _same_run_agreement(data) -> dict:
    g = data.signals["g1ms"]
    ph = g[cs.PHASE]
    fill = ph == cs.PH_FILL
    by_fill = g["clutch.i_cmd.by_fill[A]"]
    cert = g["fill.certified[1]"] == 1.0
    return {
        "max_abs_diff_generic_A": float(np.max(np.abs(by_fill - g["fill_generic.i[A]"])[fill], initial=0.0)),
        "max_abs_diff_online_certified_A": float(np.max(np.abs(by_fill - g["fill_online.i[A]"])[fill & cert], initial=0.0)),
        "certified_flags_identical": bool(np.array_equal(g["fill.certified[1]"][fill], g["fill_generic.certified[1]"][fill])),
        "regions_identical": bool(np.array_equal(g["fill.region[1]"][fill], g["fill_generic.region[1]"][fill])),
    }


def fill_thetas(table, data) -> np.ndarray:
    """θ = [ŷ(t), ŷ(t-1), ŷ(t-2), u(t-1), n(t), w] (deviation variables) of the fill releases,
    rebuilt from the recorded ŷ, n, p_ref and applied current (the first 3 releases of each
    fill phase, where the memory is re-aligned, are left out)."""
    g = data.signals["g1ms"]
    ph = g[cs.PHASE]
    op = table.metadata.get("operating_point") or {"u": 0.0, "y": 0.0}  # the task's deviation variables
    y0, u0 = float(op["y"]), float(op["u"])
    yh, n, w, i = g["fill.yhat[bar]"] - y0, g["fill.n[bar]"], g[cs.P_REF] - y0, g[cs.I_CMD] - u0
    k = np.flatnonzero((ph[3:] == cs.PH_FILL) & (ph[2:-1] == cs.PH_FILL) & (ph[1:-2] == cs.PH_FILL) & (ph[:-3] == cs.PH_FILL)) + 3
    return np.column_stack([yh[k], yh[k - 1], yh[k - 2], i[k - 1], n[k], w[k]])


def _offline(task, data, args) -> dict | None:
    from rtctl.bench.qp import bench_table

    from rtctl.control.explicit.table import ExplicitTable
    from rtctl.control.explicit.evaluate import load_evaluator
    from rtctl.apps.clutch.fill import generated_file, resolve_path

    path = resolve_path(task.cfg.table)
    table = ExplicitTable.load(path)
    gen = generated_file(task.cfg, path)
    pts = fill_thetas(table, data)
    if len(pts) == 0:
        return None
    pts = pts[:: max(1, len(pts) // 3000)]
    t0 = time.perf_counter()
    ev = load_evaluator(table, generated_path=gen)
    ev.warm()
    load_s = time.perf_counter() - t0
    calls = [0]
    rest = getattr(ev.module, "_REST", None) if hasattr(ev, "module") else None
    if rest is not None:
        def counted(th, r):
            calls[0] += 1
            return rest(th, r)
        ev.module._REST = counted
        for th in pts:
            ev.evaluate_raw(th.tolist())
        ev.module._REST = rest
    with tempfile.TemporaryDirectory(prefix="rtctl-bench-clutch-c-") as tmp:
        t0 = time.perf_counter()
        res, info = bench_table(table, 0, 0, Path(tmp), points=pts, generated_path=gen, c_budget_kb=args.c_budget_kb)
        offline_s = time.perf_counter() - t0  # C build + all timings
    out = {
        "n_points": len(pts), "certified_fraction": info["certified_fraction"],
        "python_code_kb": info["python_code_kb"], "python_code_pieces": info["python_code_pieces"],
        "certified_pieces": info["certified_pieces"], "c_code_kb": info["c_code_kb"],
        "python_rest_share": calls[0] / len(pts),
        "paths": {k: {"median_us": v["median_us"], "p99_us": v["p99_us"], "max_abs_diff": v["max_abs_diff"]} for k, v in res.items()},
        "configure_load_s": load_s, "offline_bench_s": offline_s,
    }
    if args.measure_codegen:
        t0 = time.perf_counter()
        ev2 = load_evaluator(table)
        ev2.warm()
        out["configure_codegen_s"] = time.perf_counter() - t0
        out["configure_codegen_reason"] = ev2.reason
    return out


if __name__ == "__main__":
    sys.exit(main())
