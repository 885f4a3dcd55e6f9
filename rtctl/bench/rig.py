"""`rtctl bench rig`: the default rig on the real clock with cyclictest beside it, and its acceptance figures.

    rtctl bench rig [--duration S] [--load] [--scenario FILE] [--out DIR] [--json FILE]
    rtctl bench rig --duration 3600            # soak: RSS growth, latency p99 first vs last 10 min
    rtctl bench rig --load --trace             # + what had the 1 ms chain's CPU in each stall (rtctl/bench/rig_trace.py)

What it does, in one run:

1. cyclictest (rt-tests) on the 1 ms chain's CPU at SCHED_FIFO 99, 1 ms period, from before
   the rig starts until after it ends; the wake-ups inside the run's window (the run's t0 on
   the same CLOCK_MONOTONIC, cycle i at start + i ms) are what the host gave a C loop at the
   same time; ``cyclictest.json`` goes into the run directory, where the run's verdict reads it
   (1 ms group misses allowed = cyclictest wake-ups > 1 ms late + 5);
2. ``--load``: one busy loop per CPU at normal priority (SCHED_OTHER, nice 0) for the whole run;
3. the scenario (default: the default ``rtctl run`` rig) on the real clock with its CPU plan;
4. RSS of every process of the rig sampled every second (10 s in a soak);
5. prints the acceptance figures and writes them as JSON (``--json``, default
   ``RUN_DIR/bench_rig.json``): engagements, stale aborts, NaN samples, constraint samples,
   CLUTCH_CMD/CLUTCH_SENSORS one-way p99/max (every receiver), hydrostat and DNMPC frames
   delivered and their p99, deadline misses per group against cyclictest's late wake-ups, CPU
   per process and of the transport (the hub process, or the unix bus's send/receive time
   inside every process), RSS per process; the run's verdict.

Soak (``--duration`` >= 1200 s): RSS growth per process (last sample - the one 60 s in), the
driver-side frame latency p99 of the first and the last 10 minutes (from the recorded
``<driver>.latency_0x...[us]`` signals) and their ratio (budget 1.2), engagements
completed out of started.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from rtctl.bench.wakeup import cyclictest_command, parse_cyclictest_samples

SOAK_S = 1200.0
WINDOW_S = 600.0
CYCLICTEST_PRIORITY = 99


class _Cyclictest:
    def __init__(self, duration_s: float, cpu: int, rest: tuple[int, ...]):
        self.cmd = cyclictest_command(duration_s, CYCLICTEST_PRIORITY, cpu, rest)
        self.cpu = cpu
        self.samples = np.zeros(0, dtype=np.int64)
        self.error = ""
        self.t_start = 0.0
        self._th = threading.Thread(target=self._run, daemon=True)
        self._timeout = duration_s + 300

    def start(self) -> "_Cyclictest":
        self._th.start()
        return self

    def _run(self) -> None:
        self.t_start = time.monotonic()
        try:
            p = subprocess.run(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=self._timeout)
        except (OSError, subprocess.TimeoutExpired) as exc:
            self.error = str(exc)
            return
        self.samples = parse_cyclictest_samples(p.stdout)
        if not self.samples.size:
            self.error = p.stderr.decode(errors="replace")[-300:] or f"exit {p.returncode}"

    def join(self) -> None:
        self._th.join(self._timeout + 10)

    def window(self, t0_s: float, t1_s: float) -> dict:
        """Samples inside [t0_s, t1_s] (monotonic s): count, late > 1 ms, p50/p99/max [us]."""
        if not self.samples.size:
            return {"error": self.error or "no samples", "command": " ".join(self.cmd)}
        t = self.t_start + np.arange(self.samples.size) * 1e-3
        s = self.samples[(t >= t0_s) & (t <= t1_s)] / 1e3
        if not s.size:
            return {"error": "no cyclictest sample inside the run's window", "command": " ".join(self.cmd)}
        return {"samples": int(s.size), "late": int(np.sum(s > 1000.0)), "threshold_us": 1000.0,
                "p50_us": float(np.percentile(s, 50)), "p99_us": float(np.percentile(s, 99)), "max_us": float(s.max()),
                "cpu": self.cpu, "priority": CYCLICTEST_PRIORITY, "command": " ".join(self.cmd)}


class _Load:
    """One busy loop per CPU at normal priority (the --load option)."""

    def __init__(self, n: int):
        self.procs = []
        self.n = n

    def __enter__(self):
        for _ in range(self.n):
            self.procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL,
                                               preexec_fn=lambda: os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))))
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()


class _RssSampler(threading.Thread):
    """RSS [MB] of every descendant process, by name, every ``interval_s``, and its private part
    (RSS minus the resident shared pages: the rate groups' shared logs count in the RSS of every
    process that touched them, so a growing RSS is a leak only where the private part grows)."""

    def __init__(self, interval_s: float):
        super().__init__(name="bench-rig-rss", daemon=True)
        import psutil

        self.psutil = psutil
        self.interval_s = interval_s
        self.series: dict[str, list[tuple[float, float, float]]] = {}  # (t [s], rss [MB], private [MB])
        self._halt = threading.Event()

    def run(self) -> None:
        me = self.psutil.Process()
        while not self._halt.wait(self.interval_s):
            now = time.monotonic()
            for p in [me, *me.children(recursive=True)]:
                try:
                    name = p.name()
                    if name in ("cyclictest",) or "while True" in " ".join(p.cmdline()):
                        continue
                    key = ("bench/supervisor" if p.pid == me.pid else name) + f" ({p.pid})"
                    mem = p.memory_info()
                    if mem.rss and p.status() != self.psutil.STATUS_ZOMBIE:  # an exited process reads 0
                        private = mem.rss - getattr(mem, "shared", 0)
                        self.series.setdefault(key, []).append((now, mem.rss / 2**20, private / 2**20))
                except self.psutil.Error:
                    continue

    def stop(self) -> None:
        self._halt.set()
        self.join(5)

    def summary(self, t_run0: float, settle_s: float, t_run1: float) -> dict:
        """Per process: RSS first / after ``settle_s`` / last in the run / max, and the growth from
        the sample after ``settle_s`` to the last sample of the run (``t_run1``), of the RSS and of
        its private part [MB]. The supervisor writes the run directory after ``t_run1``, copying
        the recorded logs: that peak is reported apart (``write_peak_mb``, ``write_peak_private_mb``),
        not as growth during the run."""
        out = {}
        for k, ser in self.series.items():
            during = [x for x in ser if t_run0 <= x[0] <= t_run1]
            after = [x for x in ser if x[0] > t_run1]
            if not during:
                continue
            base = next((x for x in during if x[0] >= t_run0 + settle_s), during[0])
            last = during[-1]
            out[k] = {"first_mb": round(during[0][1], 1), "after_settle_mb": round(base[1], 1), "last_mb": round(last[1], 1),
                      "max_mb": round(max(x[1] for x in during), 1), "growth_mb": round(last[1] - base[1], 2),
                      "private_last_mb": round(last[2], 1), "private_growth_mb": round(last[2] - base[2], 2),
                      "write_peak_mb": round(max(x[1] for x in after), 1) if after else None,
                      "write_peak_private_mb": round(max(x[2] for x in after), 1) if after else None}
        return out

    def series_json(self, t_run0: float) -> dict:
        """The sampled series, per process: [t from the run's t0 [s], RSS [MB], private [MB]]."""
        return {k: [[round(t - t_run0, 1), round(r, 1), round(p, 1)] for t, r, p in ser] for k, ser in self.series.items()}


def _frame_figures(d) -> dict:
    from rtctl.rig.can_report import frame_latency_rows

    out = {}
    for r in frame_latency_rows(d):
        lat = r.get("latency") or {}
        hops = r.get("hops") or {}
        out[f"{r.get('name')}@{r['receiver']}"] = {
            "id": r["id"], "received": r.get("rx", 0), "accepted": r.get("accepted", 0),
            "lost": int(r.get("frames_lost", 0) or 0), "late": int(r.get("late", 0) or 0),
            "p50_us": lat.get("p50_us"), "p99_us": lat.get("p99_us"), "max_us": lat.get("max_us"),
            "age_p99_us": (hops.get("age") or {}).get("p99_us"), "p99_age_from": hops.get("p99_age_from"),
            "hops_p99_us": {h: (hops.get(h) or {}).get("p99_us") for h in ("transport", "io", "read")},
        }
    return out


def _transport_cpu(run_dir: Path, can: dict, wall_s: float) -> dict:
    """CPU of the transport: the hub process, or the unix bus's send/receive time in every process."""
    cpu = can.get("cpu") or {}
    hub = next((v for k, v in cpu.items() if k.startswith("hub")), None)
    if hub is not None:
        return {"kind": "hub process", "cpu_percent": hub["cpu_percent"]}
    ns = 0
    parts = {}
    for f in [run_dir / "driver_health.json", *sorted((run_dir / "nodes").glob("*/driver_health.json"))]:
        try:
            for drv, h in json.loads(f.read_text()).items():
                t = ((h.get("details") or {}).get("transport") or {}).get("cpu_ns", 0)
                parts[f"{f.parent.name}:{drv}"] = round(100 * t / 1e9 / wall_s, 2)
                ns += t
        except (OSError, ValueError):
            continue
    for ecu, rep in (can.get("ecus") or {}).items():
        t = (rep.get("transport") or {}).get("cpu_ns", 0)
        parts[f"ecu {ecu}"] = round(100 * t / 1e9 / wall_s, 2)
        ns += t
    return {"kind": "unix bus (send/receive in each process, thread CPU time)", "cpu_percent": round(100 * ns / 1e9 / wall_s, 2),
            "per_link_percent": parts}


def _soak_latency(d, t_end: float) -> dict:
    out = {}
    for g in d.signals.values():
        for name, v in g.values.items():
            if ".latency_0x" not in name:
                continue
            t = g.t_s
            first = v[(t < WINDOW_S) & np.isfinite(v)]
            last = v[(t > t_end - WINDOW_S) & np.isfinite(v)]
            if first.size and last.size:
                p1, p2 = float(np.percentile(first, 99)), float(np.percentile(last, 99))
                out[name] = {"p99_first_10min_us": p1, "p99_last_10min_us": p2, "ratio": p2 / p1 if p1 > 0 else None}
    return out


def _explain_stalls(trace, d, run_dir: Path, t0_ns: int, cpu: dict) -> dict:
    """The fastest group's stall events beside the kernel trace (:mod:`rtctl.bench.rig_trace`)."""
    from rtctl.bench.rig_trace import explain_events, write
    from rtctl.rig.verdict import group_stall_events

    if trace.error or not d.stats.groups:
        write(run_dir, [], trace.error)
        return {"error": trace.error, "events": []}
    fast = min(d.stats.groups.values(), key=lambda g: g.period_ns)
    events = group_stall_events(d, fast.name) or []
    rows = explain_events(events, trace.text, t0_ns, {v["pid"] for v in cpu.values()}, fast.deadline_ns)
    path = write(run_dir, rows)
    return {"error": "", "events": rows, "file": str(path)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rtctl bench rig", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--load", action="store_true", help="one busy loop per CPU at normal priority beside the rig")
    p.add_argument("--scenario", help="scenario file (default: the default `rtctl run` rig)")
    p.add_argument("--out", help="run directory (default: a new temporary one)")
    p.add_argument("--json", help="write the figures here (default: RUN_DIR/bench_rig.json)")
    p.add_argument("--trace", action="store_true", help="record the kernel's scheduling events on the 1 ms chain's CPU "
                   "(root, tracefs) and tell what had that CPU in each stall event (RUN_DIR/stall_trace.json)")
    args = p.parse_args(argv)

    from rtctl.rig.can_report import load_can_json
    from rtctl.rig.run import report_text, run_scenario
    from rtctl.rig.verdict import verdict_dict
    from rtctl.runtime.recorder import load_run
    from rtctl.platform.rt_os import available_cpus
    from rtctl.rig.scenario import default_run_path, load_scenario

    scen = load_scenario(args.scenario or default_run_path())
    cpus = available_cpus()
    fast_cpu, rest = cpus[-1], tuple(c for c in cpus if c != cpus[-1])
    soak = args.duration >= SOAK_S
    run_dir = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="rtctl-bench-rig-")) / "run"
    with open("/proc/loadavg") as f:
        load_before = f.read().split()[:3]
    cyc = _Cyclictest(args.duration + 90.0, fast_cpu, rest)  # covers start-up (tens of s under load) and the run
    rss = _RssSampler(10.0 if soak else 1.0)
    load = _Load(len(cpus) if args.load else 0)
    trace = None
    if args.trace:
        from rtctl.bench.rig_trace import SchedTrace

        trace = SchedTrace(fast_cpu)
        if not trace.start():
            print(f"  {trace.error}; running without it", file=sys.stderr)
    with load:
        cyc.start()
        time.sleep(0.5)
        rss.start()
        try:
            res = run_scenario(scen, clock="real", duration_s=args.duration, run_dir=run_dir,
                               progress=lambda m: print(f"  .. {m}", file=sys.stderr))
        finally:
            if trace is not None:
                trace.stop()
        rss.stop()
    meta = json.loads((run_dir / "run.json").read_text())
    t0 = (meta.get("t0_monotonic_ns") or 0) / 1e9
    cyc.join()
    ct = cyc.window(t0, t0 + args.duration)
    if "late" in ct:
        (run_dir / "cyclictest.json").write_text(json.dumps(ct, indent=2))
    d = load_run(run_dir)
    can = load_can_json(run_dir) or {}
    frames = _frame_figures(d)
    seq = next((c for c in d.task_counters.values() if isinstance(c, dict) and "stale_aborts" in c), {})
    from rtctl.registry import run_reviews

    app_verdicts = {r.name: r.verdict(d) for r in run_reviews(d)}  # the clutch's constraint figures
    cons = next((v for v in app_verdicts.values() if "violations" in v), {})
    groups = {g: {"period_ms": st.period_ns / 1e6, "releases": st.releases, "deadline_misses": st.deadline_misses,
                  "skipped": st.skipped, "overruns": st.overruns, "jitter_p99_us": st.jitter.p99 / 1e3,
                  "exec_p50_us": st.exec.p50 / 1e3, "exec_p99_us": st.exec.p99 / 1e3}
              for g, st in sorted(d.stats.groups.items(), key=lambda kv: kv[1].period_ns)}
    cpu = can.get("cpu") or {}
    # the rig's processes only: not the --load busy loops, not cyclictest (both children of this process)
    not_rig = {p.pid for p in load.procs} | {v["pid"] for k, v in cpu.items() if k.startswith("cyclictest")}
    background = {k: v for k, v in cpu.items() if v["pid"] in not_rig}
    cpu = {k: v for k, v in cpu.items() if v["pid"] not in not_rig}
    rig_cpu = round(sum(v["cpu_percent"] for v in cpu.values()), 1)
    out = {
        "scenario": scen.scenario.name, "duration_s": args.duration, "load": args.load, "status": res.result.status,
        "run_dir": str(run_dir), "loadavg_before": load_before, "bus": can.get("bus"), "cpu_plan": can.get("cpu_plan_line"),
        "engagements": {"started": seq.get("engagements_started", seq.get("engagements")),
                        "closed": seq.get("engagements"), "aborted": seq.get("aborted_engagements", 0),
                        "completed": (seq.get("engagements") or 0) - seq.get("aborted_engagements", 0),
                        "stale_aborts": seq.get("stale_aborts", 0), "stale_reads": seq.get("stale_reads", 0)},
        "nan_samples": cons.get("nan_samples"), "stale_sensor_samples": cons.get("stale_sensor_samples"),
        "stale_sensor_samples_by_signal": cons.get("stale_sensor_samples_by_signal"),
        "constraint_samples_outside": cons.get("violations"),
        "frames": frames, "groups": groups, "cyclictest": ct,
        "cpu_percent": {k: v["cpu_percent"] for k, v in sorted(cpu.items(), key=lambda kv: -kv[1]["cpu_s"])},
        "background_cpu_percent": {k: v["cpu_percent"] for k, v in background.items()},
        "rig_cpu_percent": rig_cpu, "transport_cpu": _transport_cpu(run_dir, can, max(args.duration, 1e-9)),
        "rss": rss.summary(t0, 60.0 if soak else 2.0, t0 + args.duration), "rss_series": rss.series_json(t0), "ended_during_run": can.get("ended_during_run"),
        "verdict": verdict_dict(d),
    }
    if soak:
        out["soak"] = {"latency_p99_first_vs_last_10min": _soak_latency(d, args.duration), "budget_ratio": 1.2}
    if trace is not None:
        out["stall_trace"] = _explain_stalls(trace, d, run_dir, int(meta.get("t0_monotonic_ns") or 0), cpu)
    out_json = Path(args.json) if args.json else run_dir / "bench_rig.json"
    out_json.write_text(json.dumps(out, indent=2, default=str))

    print(report_text(run_dir).split("\ntiming")[0])  # the verdict, now with cyclictest beside it
    e = out["engagements"]
    print(f"rig bench: {args.duration:g} s, load {'busy loop per CPU' if args.load else 'none added'} "
          f"(loadavg before {' '.join(load_before)}), status {out['status']}, bus {out['bus']}")
    print(f"  {out['cpu_plan']}")
    print(f"  engagements {e['completed']} of {e['started']} started completed ({e['closed']} closed, {e['aborted']} aborted, "
          f"{e['stale_aborts']} stale aborts); NaN samples {out['nan_samples']}; stale sensor reads "
          f"{out['stale_sensor_samples']} {out['stale_sensor_samples_by_signal'] or ''}; "
          f"samples outside (5.34)/(5.36) {out['constraint_samples_outside']}")
    for k, f in frames.items():
        if any(n in k for n in ("CLUTCH_CMD", "CLUTCH_SENSORS", "HYDRO", "DNMPC")):
            print(f"  {k:40s} {f['accepted']:6d} accepted, {f['lost']} lost, {f['late']} late; one-way p99/max "
                  f"{f['p99_us']}/{f['max_us']} us; age p99 {f['age_p99_us']} us (from {f['p99_age_from']})")
    if "late" in ct:
        print(f"  cyclictest (CPU {ct['cpu']}, FIFO {ct['priority']}, 1 ms, inside the run): {ct['samples']} wake-ups, "
              f"{ct['late']} > 1 ms late, p50/p99/max {ct['p50_us']:.0f}/{ct['p99_us']:.0f}/{ct['max_us']:.0f} us")
    else:
        print(f"  cyclictest: {ct.get('error')}")
    for g, r in groups.items():
        print(f"  {g:8s} {r['releases']:6d} releases, {r['deadline_misses']} deadline misses, {r['skipped']} skipped, "
              f"exec p50/p99 {r['exec_p50_us']:.0f}/{r['exec_p99_us']:.0f} us")
    tc = out["transport_cpu"]
    print(f"  CPU: rig {rig_cpu:.0f} % of one core (budget 100 %), transport {tc['cpu_percent']:.1f} % ({tc['kind']}; budget 15 %)")
    print("  CPU per process: " + ", ".join(f"{k} {v:.0f} %" for k, v in out["cpu_percent"].items()))
    if out["background_cpu_percent"]:
        print("  not counted (load, cyclictest): " + ", ".join(f"{k} {v:.0f} %" for k, v in out["background_cpu_percent"].items()))
    print("  RSS per process [MB, last in the run (growth; private part's growth) and, where the run directory's write "
          "raised it after the run, that peak's private part]: "
          + ", ".join(f"{k} {v['last_mb']:.0f} ({v['growth_mb']:+.1f}; {v['private_growth_mb']:+.1f})"
                      + (f" write peak {v['write_peak_private_mb']:.0f}" if (v['write_peak_private_mb'] or 0) > v['private_last_mb'] + 1 else "")
                      for k, v in out["rss"].items()))
    if soak:
        for k, v in out["soak"]["latency_p99_first_vs_last_10min"].items():
            print(f"  soak {k}: p99 {v['p99_first_10min_us']:.0f} -> {v['p99_last_10min_us']:.0f} us (ratio {v['ratio']:.2f}, budget 1.2)")
    for row in (out.get("stall_trace") or {}).get("events", []):
        print(f"  stall at {row['t_s']:.3f} s, {row['misses']} misses ({row['kind']}): {row['cause']}; CPU "
              + ", ".join(f"{k} {v} us" for k, v in list(row["cpu_us"].items())[:4]))
    if out.get("stall_trace", {}).get("error"):
        print(f"  stall trace: {out['stall_trace']['error']}")
    print(f"figures: {out_json}")
    return 0 if out["verdict"]["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
