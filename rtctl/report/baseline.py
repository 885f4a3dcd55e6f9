"""``rtctl report --baseline cyclictest``: the platform's own wake-up latency at the run's period.

cyclictest (Debian/Ubuntu ``rt-tests``) runs one thread at the period, SCHED_FIFO priority and
CPU of the run's fastest rate group (as recorded in run.json), with mlockall, printing every
sample (``-v -N``) so both distributions get the same percentiles (``numpy.percentile``).
Its latency is the same quantity as the group's release jitter (actual wake-up - ideal
release), so the ratio rtctl / cyclictest says how much of the jitter is rtctl's.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np

from rtctl.errors import ConfigError

__all__ = ["cyclictest_command", "parse_cyclictest_samples", "run_cyclictest", "baseline_for_run"]

_SAMPLE_RE = re.compile(rb"^\s*0:\s*\d+:\s*(\d+)\s*$", re.M)


def cyclictest_command(duration_s: float, priority: int | None, cpu: int | None, period_us: int = 1000,
                       main_cpus: tuple[int, ...] = ()) -> list[str]:
    """1 thread, absolute ``period_us`` period, SCHED_FIFO ``priority`` (none: SCHED_OTHER), mlockall.

    ``-d 0``: without it cyclictest 2.40 gives a single ``-a``-pinned thread a 1500 us interval.
    """
    exe = shutil.which("cyclictest")
    if exe is None:
        raise ConfigError("--baseline cyclictest: cyclictest not found (Debian/Ubuntu: apt-get install rt-tests)")
    cmd = [exe, "-m", "-i", str(int(period_us)), "-d", "0", "-t", "1", "-D", f"{max(1, int(round(duration_s)))}", "-v", "-N", "-q"]
    if priority:
        cmd[1:1] = ["-p", str(int(priority))]
    if cpu is not None:
        cmd += ["-a", str(cpu)]
    if main_cpus:
        cmd += [f"--mainaffinity={','.join(map(str, main_cpus))}"]
    return cmd


def parse_cyclictest_samples(stdout: bytes) -> np.ndarray:
    """Per-cycle latencies [ns] from ``cyclictest -v -N`` output (lines ``thread: cycle: value``)."""
    return np.array([int(m) for m in _SAMPLE_RE.findall(stdout)], dtype=np.int64)


def run_cyclictest(cmd: list[str], timeout_s: float) -> np.ndarray:
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout_s)
    samples = parse_cyclictest_samples(proc.stdout)
    if proc.returncode != 0 or samples.size == 0:
        raise ConfigError(f"--baseline cyclictest: cyclictest failed (exit {proc.returncode}): "
                          f"{proc.stderr.decode(errors='replace').strip().splitlines()[-1:] or ['no samples']}")
    return samples


def baseline_plan(meta: dict, duration_s: float | None) -> dict:
    """Group, period, priority, CPU and duration of the baseline for a run (checks only)."""
    if meta.get("clock") != "real":
        raise ConfigError("--baseline cyclictest compares wake-up latency on the real clock; this run used the "
                          f"{meta.get('clock')!r} clock (jitter is 0 by construction there)")
    groups = meta.get("groups") or {}
    if not groups:
        raise ConfigError("--baseline cyclictest: run.json names no rate groups")
    g = min(groups, key=lambda k: groups[k]["period_ns"])
    gm = groups[g]
    cpus = gm.get("cpus") or []
    dur = float(duration_s if duration_s is not None else min(float(meta.get("duration_s", 10.0)), 60.0))
    if not dur > 0:
        raise ConfigError(f"--baseline-duration must be > 0, got {duration_s}")
    return {"group": g, "period_us": int(gm["period_ns"] // 1000), "priority": gm.get("priority"),
            "cpu": cpus[-1] if cpus else None, "duration_s": dur}


def baseline_for_run(meta: dict, duration_s: float | None = None) -> dict:
    """Run cyclictest for the run's fastest group; the samples and their summary."""
    plan = baseline_plan(meta, duration_s)
    import os

    main = tuple(c for c in sorted(os.sched_getaffinity(0)) if c != plan["cpu"]) if plan["cpu"] is not None else ()
    cmd = cyclictest_command(plan["duration_s"], plan["priority"], plan["cpu"], plan["period_us"], main)
    samples = run_cyclictest(cmd, timeout_s=plan["duration_s"] + 60)
    us = samples / 1e3
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    return {**plan, "command": " ".join(cmd), "samples_ns": samples, "samples": int(samples.size),
            "p50_us": float(p50), "p99_us": float(p99), "p999_us": float(p999), "max_us": float(us.max())}
