"""rerun: live view of a run (``rtctl run --rerun``), ``.rrd`` files, and replay of a recording.

:class:`RerunSink` is a recording sink (:mod:`rtctl.runtime.recording`): the supervisor hands it
every drained batch, it sends them as columns (``send_columns``) to a spawned viewer or to an
``.rrd`` file. ``replay`` turns a run's MCAP file into the same stream. Both use
:func:`blueprint`: one tab per subsystem (:mod:`rtctl.viz.layout`: clutch, hydrostat, then any
other plant's signals, one time-series panel per unit) and a timing tab (per task execution
time, release jitter, cumulative deadline misses + overruns, and the event log).

Entities: ``/signals/<subsystem>/<rest of the name with unit>`` (``/signals/clutch/p[bar]``;
derived signals such as the clutch slip too), ``/timing/<group>/<task>/{exec_us,jitter_us,misses}``
and ``/events/<kind>`` (text log: faults, mode switches, overruns with context, policy actions).
Timeline ``time``: the ideal release time.

rerun-sdk is imported only when a sink is made; :func:`require_rerun` turns its absence into a
one-line error.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from rtctl.errors import ConfigError
from rtctl.runtime.events import GroupInfo, RecordingPlan, ReleaseBatch, SignalInfo
from rtctl.runtime.timing import ReleaseStatus
from rtctl.signals import parse_signal
from rtctl.viz.layout import available_derived, signal_views, subsystem_of, timing_panels

__all__ = ["require_rerun", "RerunSink", "blueprint", "signal_entity", "timing_entity", "replay", "TIMELINE"]

TIMELINE = "time"
APPLICATION_ID = "rtctl"


def require_rerun(option: str) -> None:
    """Check that rerun-sdk is installed for ``option`` (one-line ``ConfigError`` if not).

    Not imported here: the supervisor imports it when the sink starts, after the rate-group
    processes are forked (a child would otherwise map, and mlockall, the whole SDK)."""
    import importlib.util

    try:
        found = importlib.util.find_spec("rerun") is not None
    except (ImportError, ValueError):  # e.g. sys.modules["rerun"] is None
        found = False
    if not found:
        raise ConfigError(f"{option} needs the rerun-sdk package (pip install rerun-sdk): no module named 'rerun'")


def check_display(option: str) -> None:
    """The viewer opens a window: say so up front on a machine without a display."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError(
            f"{option} opens the rerun viewer, which needs a display (DISPLAY and WAYLAND_DISPLAY are unset); "
            "on a headless machine use --rerun-save FILE.rrd and open the file with `rerun FILE.rrd` elsewhere"
        )


def signal_entity(signal: str) -> str:
    import rerun as rr

    p = parse_signal(signal)
    sub = subsystem_of(signal)
    rest = f"{p.name.split('.', 1)[1] if '.' in p.name else p.name}[{p.unit}]"
    return f"/signals/{rr.escape_entity_path_part(sub)}/{rr.escape_entity_path_part(rest)}"


def timing_entity(path: str) -> str:
    import rerun as rr

    return "/timing/" + "/".join(rr.escape_entity_path_part(x) for x in path.split("/"))


def blueprint(signals: Mapping[str, SignalInfo] | list[str], groups: Mapping[str, tuple[str, ...]], modes=()):
    """One tab per subsystem (a time-series panel per unit) and a timing tab."""
    import rerun.blueprint as rrb

    first: list[str] = []
    if isinstance(signals, Mapping):
        modes = [s for s, i in signals.items() if i.mode]
        names = list(signals)
        first = [subsystem_of(s) for s, i in signals.items() if i.producer_kind == "driver"]  # plants first
    else:
        names = list(signals)
    tabs = []
    for view in signal_views(names, modes, first=first):
        tabs.append(
            rrb.Vertical(
                *[rrb.TimeSeriesView(name=p.title, contents=[signal_entity(s) for s in p.signals]) for p in view.panels],
                name=view.title,
            )
        )
    timing = [rrb.TimeSeriesView(name=p.title, contents=[timing_entity(s) for s in p.signals]) for p in timing_panels(groups)]
    timing.append(rrb.TextLogView(name="events: faults, mode switches, overruns, policy actions", origin="/events"))
    tabs.append(rrb.Vertical(*timing, name="timing"))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


class RerunSink:
    """Streams a run to rerun: a viewer it spawns (``spawn=True``, listening on 127.0.0.1 only),
    a viewer already running (``connect="rerun+http://127.0.0.1:9876/relay"``) or an ``.rrd``
    file (``save=FILE``)."""

    def __init__(self, *, save: str | Path | None = None, spawn: bool = False, connect: str | None = None,
                 recording_name: str = "run", port: int = 9876):
        if sum((save is not None, bool(spawn), connect is not None)) != 1:
            raise ValueError("RerunSink needs exactly one of save=FILE, spawn=True or connect=URL")
        self.save = Path(save) if save is not None else None
        self.spawn = spawn
        self.connect = connect
        self.port = port
        self.recording_name = recording_name
        self.rec = None
        self._plan: RecordingPlan | None = None
        self._misses: dict[tuple[str, str], int] = {}
        self._derived: dict[str, Any] = {}
        self.rows_sent = 0

    def start(self, plan: RecordingPlan) -> None:
        import rerun as rr

        self._plan = plan
        rec = self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_name)
        rec.set_log_time_enabled(False)  # one timeline: the ideal release time
        rec.set_log_tick_enabled(False)
        bp = blueprint(plan.signals, {g: i.tasks for g, i in plan.groups.items()})
        if self.spawn:  # a window the user closes; the viewer outlives the run
            viewer = rr.Viewer.spawn(port=self.port, hide_welcome_screen=True, extra_args=["--bind", "127.0.0.1"])
            rec.connect_grpc(viewer.url, default_blueprint=bp)
        elif self.connect is not None:
            rec.connect_grpc(self.connect, default_blueprint=bp)
        else:
            rec.save(str(self.save), default_blueprint=bp)
        rec.send_recording_name(self.recording_name)
        derived = available_derived(plan.signals)
        self._derived = {
            name: d for name, d in derived.items() if len({plan.signals[i].group for i in d.inputs}) == 1
        }
        for s, info in plan.signals.items():
            rec.log(signal_entity(s), rr.SeriesLines(names=s), static=True)
        for s in self._derived:
            rec.log(signal_entity(s), rr.SeriesLines(names=f"{s} (derived)"), static=True)
        for g, info in plan.groups.items():
            for t in info.tasks or ("release",):
                for q in ("exec_us", "jitter_us", "misses"):
                    rec.log(timing_entity(f"{g}/{t}/{q}"), rr.SeriesLines(names=f"{t} {q}"), static=True)
                self._misses[(g, t)] = 0

    def consume(self, batches: list[ReleaseBatch], events: list[dict]) -> None:
        import rerun as rr

        rec, plan = self.rec, self._plan
        if rec is None or plan is None:
            return
        for b in batches:
            info = plan.groups[b.group]
            if len(b) == 0:
                continue
            ideal = b.tick.astype(np.int64) * info.tick_ns
            time_col = [rr.TimeColumn(TIMELINE, duration=ideal.astype("timedelta64[ns]"))]
            for j, s in enumerate(info.signals):
                rec.send_columns(signal_entity(s), indexes=time_col, columns=rr.Scalars.columns(scalars=b.values[:, j]))
            for name, d in self._derived.items():
                if plan.signals[d.inputs[0]].group != b.group:
                    continue
                cols = [b.values[:, info.signals.index(i)] for i in d.inputs]
                rec.send_columns(signal_entity(name), indexes=time_col, columns=rr.Scalars.columns(scalars=d.fn(*cols)))
            self._timing(rr, rec, info, b, ideal, time_col)
            self.rows_sent += len(b)
        if events:
            by_kind: dict[str, list[dict]] = {}
            for e in events:
                by_kind.setdefault(e["kind"], []).append(e)
            for kind, evs in by_kind.items():
                t = np.array([e["tick"] * plan.tick_ns for e in evs], dtype=np.int64).astype("timedelta64[ns]")
                level = "INFO" if kind == "mode" else "WARN"
                rec.send_columns(
                    f"/events/{kind}", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                    columns=rr.TextLog.columns(text=[_event_text(e) for e in evs], level=[level] * len(evs)),
                )

    def _timing(self, rr, rec, info: GroupInfo, b: ReleaseBatch, ideal: np.ndarray, time_col) -> None:
        nxt = ideal + info.period_ns
        if info.tasks:
            for j, t in enumerate(info.tasks):
                ts = b.task_start_ns[:, j].astype(np.int64)
                te = b.task_end_ns[:, j].astype(np.int64)
                published = b.task_status[:, j] != int(ReleaseStatus.SKIPPED)
                bad = published & (((te - ideal) > info.deadline_ns) | (te > nxt))
                self._send_task(rr, rec, info.name, t, (te - ts) / 1e3, (ts - ideal) / 1e3, bad, time_col)
        else:
            s = b.start_ns.astype(np.int64)
            e = b.end_ns.astype(np.int64)
            bad = ((e - ideal) > info.deadline_ns) | (e > nxt)
            self._send_task(rr, rec, info.name, "release", (e - s) / 1e3, (s - ideal) / 1e3, bad, time_col)

    def _send_task(self, rr, rec, g, t, exec_us, jitter_us, bad, time_col) -> None:
        rec.send_columns(timing_entity(f"{g}/{t}/exec_us"), indexes=time_col, columns=rr.Scalars.columns(scalars=exec_us))
        rec.send_columns(timing_entity(f"{g}/{t}/jitter_us"), indexes=time_col, columns=rr.Scalars.columns(scalars=jitter_us))
        cum = self._misses[(g, t)] + np.cumsum(bad)
        self._misses[(g, t)] = int(cum[-1]) if len(cum) else self._misses[(g, t)]
        rec.send_columns(timing_entity(f"{g}/{t}/misses"), indexes=time_col, columns=rr.Scalars.columns(scalars=cum.astype(float)))

    def finish(self, final: Mapping[str, Any]) -> None:
        import rerun as rr

        if self.rec is None:
            return
        self.rec.log("/run/final", rr.TextDocument(_final_text(final), media_type="text/markdown"), static=True)
        self.rec.flush(timeout_sec=10.0)
        self.rec.disconnect()
        self.rec = None

    def abort(self) -> None:
        if self.rec is not None:
            try:
                self.rec.disconnect()
            except Exception:
                pass
        self.rec = None


def _event_text(e: dict) -> str:
    k = e["kind"]
    if k == "mode":
        return f"{e['signal']}: {e['from']} -> {e['to']} ({e['producer']})"
    if k == "fault":
        return f"{e['task']}: {e['fault']}, fault policy: {e['action']}"
    if k == "overrun":
        what = " + ".join(x for x in ("overrun" if e["overrun"] else "", "deadline miss" if e["deadline_miss"] else "") if x)
        ctx = ", ".join(f"{s}={v}" for s, v in e["context"].items())
        return f"{e['task'] or e['group']}: {what}, response {e['response_ns'] / 1e3:.1f} us > deadline {e['deadline_ns'] / 1e3:.0f} us" + (f"; context {ctx}" if ctx else "")
    return f"{e['task'] or e['group']}: {e['action']} x{e['releases']}"


def _final_text(final: Mapping[str, Any]) -> str:
    lines = [f"# run {final.get('status', '?')}"]
    for g, e in (final.get("errors") or {}).items():
        lines.append(f"* group {g}: {e.get('error')}")
    return "\n".join(lines)


# -- replay -----------------------------------------------------------------------------------


def recording_plan(rec) -> tuple[RecordingPlan, list[ReleaseBatch], list[dict]]:
    """A recording (:func:`rtctl.runtime.mcap_reader.load_recording`) as a plan, batches and events."""
    meta = rec.metadata.get("rtctl.rig.run", {})
    sig_meta = rec.metadata.get("rtctl.signals", {})
    tick_ns = int(meta.get("tick_ns", 1_000_000))
    signals = {
        s: SignalInfo(s, d.get("unit", ""), d.get("group", ""), d.get("producer_kind", ""), d.get("producer", ""),
                      bool(d.get("mode")), bool(d.get("context")))
        for s, d in sig_meta.items()
    }
    groups: dict[str, GroupInfo] = {}
    batches: list[ReleaseBatch] = []
    for g, sig in rec.signals.items():
        gm = meta.get("groups", {}).get(g, {})
        tim = rec.timing.get(g)
        cols = tuple(s for s in gm.get("produced", list(sig.values)) if s in sig.values)
        tasks = tuple(tim.tasks) if tim is not None else tuple(gm.get("tasks", ()))
        groups[g] = GroupInfo(
            name=g, period_ticks=int(gm.get("period_ticks", 1)), tick_ns=tick_ns,
            deadline_ns=int(gm.get("deadline_ns", tim.deadline_ns if tim is not None else 0)), tasks=tasks, signals=cols,
        )
        for s in cols:
            signals.setdefault(s, SignalInfo(s, parse_signal(s).unit, g, "", ""))
        n = len(sig.tick)
        m = len(tasks)
        if tim is not None and len(tim) == n and np.array_equal(tim.tick, sig.tick):
            parts = (tim.start_ns, tim.end_ns, tim.task_start_ns, tim.task_end_ns, tim.task_status, tim.task_fault)
        else:  # no usable timing rows (cut between the two topics): timing shows as zeros
            z = np.zeros((n, m), np.int64)
            parts = (np.zeros(n, np.int64), np.zeros(n, np.int64), z, z, z.astype(np.int8), z.astype(np.int8))
        batches.append(
            ReleaseBatch(g, 0, sig.tick, *parts, values=np.column_stack([sig.values[s] for s in cols]) if cols else np.zeros((n, 0)))
        )
    events = [dict(e, kind=k) for k, evs in rec.events.items() for e in evs]
    events.sort(key=lambda e: e["t_s"])
    plan = RecordingPlan(clock=str(meta.get("clock", "?")), tick_ns=tick_ns, groups=groups, signals=signals, run_meta=meta)
    return plan, batches, events


def replay(rec, *, save: str | Path | None = None, spawn: bool = False, connect: str | None = None,
           recording_name: str = "replay") -> RerunSink:
    """Send a recording to rerun (a spawned or running viewer, or an ``.rrd`` file), with the run's blueprint."""
    plan, batches, events = recording_plan(rec)
    sink = RerunSink(save=save, spawn=spawn, connect=connect, recording_name=recording_name)
    sink.start(plan)
    sink.consume(batches, events)
    sink.finish(rec.metadata.get("rtctl.final", {"status": rec.status}))
    return sink
