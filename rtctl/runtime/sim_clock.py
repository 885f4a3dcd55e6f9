"""The simulated clock: one process, virtual time, as fast as the CPU allows.

Groups due at the same tick run fastest first. Execution times are still measured (the clock
handed to a release is its ideal start plus the elapsed perf-counter time); jitter is 0 by
construction. The recording is drained between releases every ``record_interval_s`` of
simulated time.
"""

from __future__ import annotations

import time
from pathlib import Path

from rtctl.runtime.layout import RunLayout
from rtctl.runtime.recorder import GroupLog
from rtctl.runtime.recording import RunRecording
from rtctl.runtime.release import GroupRunner
from rtctl.runtime.results import RunResult, finish_run, group_failure
from rtctl.platform.rt_os import system_info
from rtctl.runtime.shared_signals import SignalRing

__all__ = ["run_sim"]


def run_sim(layout: RunLayout, run_dir: Path, started: float, recording: RunRecording) -> RunResult:
    """Run every group under the simulated clock and write ``run_dir`` (see :func:`finish_run`)."""
    cfg = layout.config
    init = cfg.initial_values
    rings = {
        g.name: SignalRing.local(layout.plan.produced[g.name], layout.ring_slots(g), layout.initial(g))
        for g in layout.groups
    }
    logs = {
        g.name: GroupLog.local(g.name, layout.plan.produced[g.name], [t.name for t in g.tasks], layout.capacity(g))
        for g in layout.groups
    }
    recording.attach(logs)
    recording.start()
    runners = [
        GroupRunner(layout.groups[i], layout.plan, rings, logs[layout.groups[i].name], cfg.tick_ns, layout.periods, init)
        for i in layout.order
    ]
    drain_ticks = max(1, round(cfg.record_interval_s * 1e9 / cfg.tick_ns))
    errors: dict[str, dict] = {}
    status = "completed"
    phase = "configure"
    current: GroupRunner | None = None
    end_tick = cfg.end_tick
    pc = time.perf_counter_ns
    try:
        for current in runners:
            current.configure()
        phase = "run"
        nxt = [0] * len(runners)
        next_drain = drain_ticks
        while True:
            tick = min(nxt)
            if tick >= end_tick:
                break
            if tick >= next_drain:  # outside any release: the supervisor's share of the loop
                recording.drain()
                next_drain = tick + drain_ticks
            for i, current in enumerate(runners):
                if nxt[i] != tick:
                    continue
                base = tick * cfg.tick_ns
                pc0 = pc()

                def clock(base: int = base, pc0: int = pc0) -> int:
                    return base + pc() - pc0

                current.release(tick, base, False, clock)
                nxt[i] += current.P
    except KeyboardInterrupt:
        status = "interrupted"
    except Exception as exc:
        name = current.name if current is not None else layout.groups[0].name
        errors[name] = group_failure(phase, exc, current.current_tick if current is not None else -1)
        status = "failed"
    reports = {r.name: r.final_report() for r in runners}
    for r in runners:
        for p in r.shutdown():
            errors.setdefault(r.name, {"phase": "shutdown", "error": p, "tick": -1})
    rt_os = {"clock": "sim", "system": system_info(), "groups": {}, "supervisor": {}, "warnings": []}
    return finish_run(layout, run_dir, logs, status, None, rt_os, reports, errors, started, recording)
