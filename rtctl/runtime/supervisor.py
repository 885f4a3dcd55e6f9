"""The real clock's supervisor: one process per rate group, started, timed and stopped together.

One process per group, so a long computation in a slow group cannot delay a fast one (the GIL
rules threads out); each runs :func:`~rtctl.runtime.group_process.group_process_main`. The
supervisor creates the shared rings and logs, starts the processes, waits until all are
configured, hands them the common ``t0`` (now + ``start_delay_ns``, ``t0_ns`` or what
``on_ready`` returns), drains the recording while they run and collects their reports. A group
that fails, dies or hangs stops the others; Ctrl-C or SIGTERM stops all; what was recorded is
written in every case.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import signal
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable, Mapping

from rtctl.platform.clock import monotonic_ns
from rtctl.runtime.group_process import ChildSpec, group_process_main
from rtctl.runtime.layout import RunLayout
from rtctl.runtime.recorder import GroupLog
from rtctl.runtime.recording import RunRecording
from rtctl.runtime.results import RunResult, finish_run
from rtctl.platform.rt_os import CpuDmaLatency, FeatureResult, RtReport, apply_affinity, system_info, warn_failed_features
from rtctl.runtime.shared_signals import ArraySpec, SharedArrays, SignalRing

__all__ = ["run_real"]


def run_real(
    layout: RunLayout, run_dir: Path, started: float, recording: RunRecording,
    on_ready: Callable[[], int | None] | None = None,
) -> RunResult:
    """Run every group in its own process under the real clock and write ``run_dir`` (see :func:`finish_run`)."""
    cfg = layout.config
    method = cfg.start_method or ("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    ctx = mp.get_context(method)
    init = cfg.initial_values
    rings: dict[str, SignalRing] = {}
    logs: dict[str, GroupLog] = {}
    ctrl: SharedArrays | None = None
    procs: dict[str, Any] = {}
    conns: dict[str, Any] = {}
    reports: dict[str, dict] = {}
    rt_reports: dict[str, dict] = {}
    errors: dict[str, dict] = {}
    status = "completed"
    t0: int | None = None
    old_affinity = None
    supervisor: dict[str, dict] = {}
    warn_msgs: list[str] = []
    try:
        for g in layout.groups:
            sigs = layout.plan.produced[g.name]
            rings[g.name] = SignalRing.create_shared(sigs, layout.ring_slots(g), layout.initial(g))
            logs[g.name] = GroupLog.create_shared(g.name, sigs, [t.name for t in g.tasks], layout.capacity(g))
        recording.attach(logs)
        ctrl = SharedArrays.create({"ctrl": ArraySpec((4,), "int64")})
        stop = ctrl["ctrl"]
        with CpuDmaLatency(cfg.cpu_dma_latency_us) as dma:
            supervisor["cpu_dma_latency"] = asdict(dma.result)
            if layout.supervisor_cpus is not None and hasattr(os, "sched_setaffinity"):
                old_affinity = os.sched_getaffinity(0)
                supervisor["affinity"] = asdict(apply_affinity(layout.supervisor_cpus))
            for g in layout.groups:
                spec = ChildSpec(
                    group=g,
                    plan=layout.plan,
                    rings=rings,
                    log=logs[g.name],
                    ctrl=ctrl,
                    tick_ns=cfg.tick_ns,
                    end_tick=cfg.end_tick,
                    periods=layout.periods,
                    initial_values=dict(init),
                    spin_ns=cfg.spin_ns,
                    priority=layout.priorities[g.name],
                    cpus=layout.affinity[g.name],
                    mlock=cfg.mlock,
                    timerslack_ns=cfg.timerslack_ns,
                    gc_freeze=cfg.gc_freeze,
                )
                parent_end, child_end = ctx.Pipe(duplex=True)
                p = ctx.Process(target=group_process_main, args=(spec, child_end), name=f"rtctl-{g.name}", daemon=True)
                try:
                    p.start()
                except Exception as exc:
                    raise ValueError(
                        f"rate group '{g.name}': cannot start its process with the '{method}' start method "
                        f"({type(exc).__name__}: {exc}); under 'spawn' tasks and drivers must be picklable"
                    ) from exc
                child_end.close()
                procs[g.name] = p
                conns[g.name] = parent_end
            # the sinks start after the groups are forked (a child must not inherit, and
            # mlockall, a rerun stream's threads and memory: seconds of start-up and GBs
            # locked) and after the supervisor left the fastest group's CPUs (the threads
            # a sink starts inherit the supervisor's CPU set)
            recording.start()

            interrupted = False
            # -- startup: wait until every group is configured and ready --------------
            try:
                _collect(
                    procs, conns, set(procs), time.monotonic() + cfg.startup_timeout_s, "configure",
                    expect="ready", sink=rt_reports, rt_reports=rt_reports, reports=reports, errors=errors,
                    stop=stop, stop_on_error=True,
                )
            except KeyboardInterrupt:
                interrupted = True
            t0_fixed = cfg.t0_ns
            if not errors and not interrupted and on_ready is not None:
                try:
                    t0_fixed = on_ready() or t0_fixed
                except KeyboardInterrupt:
                    interrupted = True
                except Exception as exc:  # e.g. another process of the rig did not get ready
                    errors[layout.groups[layout.order[0]].name] = {
                        "phase": "start", "tick": -1, "error": f"{type(exc).__name__}: {exc}",
                    }
            if not errors and not interrupted and t0_fixed is not None and t0_fixed < monotonic_ns() + 1_000_000:
                late_ms = (monotonic_ns() - t0_fixed) / 1e6
                errors[layout.groups[layout.order[0]].name] = {
                    "phase": "start", "tick": -1,
                    "error": f"the common start time t0_ns passed {late_ms:.1f} ms before every group was ready",
                }
            if errors or interrupted:
                # abort: every healthy group gets "abort" (read after it is ready) and
                # answers "done" with its counters; a group stuck in configure() is
                # terminated when stop_timeout_s runs out.
                stop[0] = 1
                for g, c in conns.items():
                    if g not in errors:
                        try:
                            c.send(("abort",))
                        except OSError:
                            pass
                status = "interrupted" if interrupted and not errors else "failed"
                pending = {g for g in procs if g not in errors}
                try:
                    _collect(
                        procs, conns, pending, time.monotonic() + cfg.stop_timeout_s, "stop",
                        expect="done", sink=reports, rt_reports=rt_reports, reports=reports, errors=errors,
                        stop=stop,
                    )
                except KeyboardInterrupt:
                    pass
            else:
                warn_msgs = warn_failed_features(
                    {g: _report_from_dict(r) for g, r in rt_reports.items()},
                    [("cpu_dma_latency", dma.result)],
                )
                t0 = t0_fixed if t0_fixed is not None else monotonic_ns() + cfg.start_delay_ns
                recording.plan.epoch_unix_ns = time.time_ns() + (t0 - monotonic_ns())
                for c in conns.values():
                    c.send(("start", t0))
                deadline = time.monotonic() + max(0, t0 - monotonic_ns()) / 1e9 + cfg.duration_s + cfg.stop_timeout_s
                pending = set(procs)
                while pending:
                    try:
                        _collect(
                            procs, conns, pending, deadline, "run", expect="done", sink=reports,
                            rt_reports=rt_reports, reports=reports, errors=errors, stop=stop,
                            idle=recording.poll, wait_s=min(0.25, cfg.record_interval_s),
                        )
                    except KeyboardInterrupt:
                        if status == "interrupted":  # second Ctrl-C: do not wait any longer
                            deadline = time.monotonic()
                        status = "interrupted"
                        stop[0] = 1
                        deadline = min(deadline, time.monotonic() + cfg.stop_timeout_s)
                if errors:
                    status = "failed"
    except KeyboardInterrupt:  # Ctrl-C outside the waits above: stop, still write what we have
        status = "failed" if errors else "interrupted"
        if ctrl is not None:
            ctrl["ctrl"][0] = 1
    finally:
        for g, p in procs.items():
            p.join(timeout=1.0)
            if p.is_alive():
                p.terminate()
                p.join(timeout=1.0)
            if p.is_alive():
                p.kill()
                p.join(timeout=1.0)
        for c in conns.values():
            c.close()
        if old_affinity is not None:
            try:
                os.sched_setaffinity(0, old_affinity)
            except OSError:
                pass
    try:
        rt_os = {
            "clock": "real",
            "start_method": method,
            "system": system_info(),
            "supervisor": supervisor,
            "groups": rt_reports,
            "warnings": warn_msgs,
        }
        return finish_run(layout, run_dir, logs, status, t0, rt_os, reports, errors, started, recording)
    finally:
        for r in rings.values():
            r.close()
            r.unlink()
        for lg in logs.values():
            lg.close()
            lg.unlink()
        if ctrl is not None:
            ctrl.close()
            ctrl.unlink()



def _collect(procs, conns, pending: set, deadline: float, phase: str, *, expect: str, sink: dict,
             rt_reports: dict, reports: dict, errors: dict, stop, stop_on_error: bool = False,
             idle: Callable[[], None] | None = None, wait_s: float = 0.25) -> None:
    """Receive messages until every group in ``pending`` sent ``expect`` or failed.

    Removes groups from ``pending`` as they answer; a group that dies, reports an error or
    misses ``deadline`` is recorded in ``errors`` (and the others are told to stop).
    A late "ready" goes to ``rt_reports``. ``stop_on_error``: return at the first error.
    ``idle`` is called after every wait (at most ``wait_s`` apart): the recording's drain.
    """
    while pending:
        if stop_on_error and errors:
            return
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            for g in sorted(pending):
                errors[g] = {
                    "phase": phase,
                    "error": f"group process did not {'become ready' if expect == 'ready' else 'stop'} in time; terminated",
                    "tick": -1,
                }
                procs[g].terminate()
            pending.clear()
            stop[0] = 1
            return
        waitables = {conns[g]: g for g in pending}
        waitables.update({procs[g].sentinel: g for g in pending})
        ready = mpc.wait(list(waitables), timeout=min(remaining, wait_s))
        if idle is not None:
            idle()
        seen: set[str] = set()
        for obj in ready:
            g = waitables[obj]
            if g in seen or g not in pending:
                continue
            seen.add(g)
            conn = conns[g]
            msg = None
            try:
                if conn.poll():
                    msg = conn.recv()
            except (EOFError, OSError):
                msg = None
            if msg is None:
                if procs[g].is_alive() and obj is conn:
                    continue
                procs[g].join(timeout=0.5)
                code = procs[g].exitcode
                sig = ""
                if code is not None and code < 0:
                    try:
                        sig = f" ({signal.Signals(-code).name})"
                    except ValueError:
                        pass
                errors[g] = {"phase": phase, "error": f"group process exited with code {code}{sig} without reporting", "tick": -1}
                pending.discard(g)
                stop[0] = 1
            elif msg[0] == "error":
                info = msg[1]
                errors[g] = info
                reports[g] = info
                pending.discard(g)
                stop[0] = 1
            elif msg[0] == expect:
                sink[g] = msg[1]
                pending.discard(g)
            elif msg[0] == "ready":
                rt_reports[g] = msg[1]


def _report_from_dict(d: Mapping[str, Mapping]) -> RtReport:
    rep = RtReport()
    for k, v in d.items():
        rep.add(k, FeatureResult(v["requested"], bool(v["applied"]), v.get("detail", "")))
    return rep
