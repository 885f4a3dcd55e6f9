"""A rate group's process under the real clock: real-time set-up, the release loop, the report.

The process waits on absolute CLOCK_MONOTONIC deadlines (``t0 + tick * tick_ns``, ``t0`` common
to all groups) with ``clock_nanosleep`` plus a short busy spin, at its SCHED_FIFO priority, with
mlockall, a 1 µs timer slack and its CPU set; a feature the OS refuses is reported and the run
goes on. Protocol with the supervisor over ``conn``: the process sends ("ready", rt report)
once configured, waits for ("start", t0) or ("abort",), and ends with ("done", final report)
or ("error", info).
"""

from __future__ import annotations

import gc
import signal
from dataclasses import dataclass

from rtctl.platform.clock import AbsoluteSleeper, monotonic_ns
from rtctl.runtime.config import RateGroup
from rtctl.runtime.recorder import GroupLog
from rtctl.runtime.release import GroupRunner
from rtctl.runtime.results import group_failure
from rtctl.platform.rt_os import (
    FeatureResult,
    RtReport,
    apply_affinity,
    apply_mlockall,
    apply_sched_fifo,
    apply_timerslack,
    set_process_name,
)
from rtctl.runtime.shared_signals import SharedArrays, SignalRing
from rtctl.runtime.signal_plan import SignalPlan

__all__ = ["ChildSpec", "group_process_main", "run_real_loop"]


@dataclass
class ChildSpec:
    """What a group process is given (inherited through fork or pickled under spawn)."""

    group: RateGroup
    plan: SignalPlan
    rings: dict[str, SignalRing]
    log: GroupLog
    ctrl: SharedArrays
    tick_ns: int
    end_tick: int
    periods: dict[str, int]
    initial_values: dict[str, float]
    spin_ns: int
    priority: int | None
    cpus: tuple[int, ...] | None
    mlock: bool
    timerslack_ns: int | None
    gc_freeze: bool


def group_process_main(spec: ChildSpec, conn) -> None:
    """Entry point of a rate-group process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor handles Ctrl-C and stops us
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the supervisor's handler (fork inherits it)
    set_process_name(f"rtctl-{spec.group.name}")  # shows in ps/top and in per-process CPU reports
    phase = "setup"
    runner: GroupRunner | None = None
    try:
        report = RtReport()
        report.add("affinity", apply_affinity(spec.cpus))
        runner = GroupRunner(spec.group, spec.plan, spec.rings, spec.log, spec.tick_ns, spec.periods, spec.initial_values)
        phase = "configure"
        runner.configure()
        phase = "setup"
        report.add("mlockall", apply_mlockall(spec.mlock))
        report.add("timerslack", apply_timerslack(spec.timerslack_ns))
        report.add("sched_fifo", apply_sched_fifo(spec.priority))
        sleeper = AbsoluteSleeper(spec.spin_ns)
        report.add(
            "clock_nanosleep",
            FeatureResult(True, sleeper.method == "clock_nanosleep", f"absolute waits with {sleeper.method}"),
        )
        if spec.gc_freeze:
            gc.collect()
            gc.freeze()  # everything allocated so far is never scanned again
        conn.send(("ready", report.as_dict()))
        msg = conn.recv()
        if msg[0] != "start":
            conn.send(("done", runner.final_report()))
            return
        phase = "run"
        runner.prestart(int(msg[1]))  # before t0: drivers take in what arrives until then
        run_real_loop(runner, int(msg[1]), spec.end_tick, spec.ctrl["ctrl"], sleeper)
        phase = "finish"
        conn.send(("done", runner.final_report()))
    except BaseException as exc:  # report everything, including SystemExit, to the supervisor
        info = group_failure(phase, exc, runner.current_tick if runner is not None else -1)
        if runner is not None:
            info.update(runner.final_report())
        try:
            conn.send(("error", info))
        except Exception:
            pass
    finally:
        if runner is not None:
            runner.shutdown()
        try:
            conn.close()
        except Exception:
            pass



def run_real_loop(runner: GroupRunner, t0: int, end_tick: int, stop, sleeper: AbsoluteSleeper) -> None:
    """Release the group at ``t0 + tick * tick_ns`` until ``end_tick`` or ``stop[0]``, applying the
    overrun policies (:mod:`rtctl.runtime.overrun`) to releases found already due."""
    P = runner.P
    tick_ns = runner.tick_ns
    period_ns = P * tick_ns
    n_total = -(-end_tick // P)
    log = runner.log

    def clock() -> int:
        return monotonic_ns() - t0

    k = 0
    while k < n_total and not stop[0]:
        tick = k * P
        rel = t0 + tick * tick_ns
        now = monotonic_ns()
        if now <= rel:
            now = sleeper.wait_until(rel)
            runner.release(tick, now - t0, False, clock)
            k += 1
            continue
        # The previous release was still running when this one was due: an overrun.
        log.count("overrun_events")
        if runner.overrun.all_skip:
            missed = min((now - rel) // period_ns + 1, n_total - k)  # releases already due
            runner.skip(missed)
            k += missed
        else:
            runner.release(tick, now - t0, True, clock)
            k += 1

