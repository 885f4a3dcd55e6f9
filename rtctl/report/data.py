"""What a report is made from: a run directory, or the run's MCAP file when the run was cut short.

:func:`load_report_data` reads the run directory (npz + JSON, written when the run ended) and
the events of its ``run.mcap``. A run killed before it could write its run directory (status
still "running") has no ``timing.json``; its ``run.mcap`` still holds every completed chunk of
timing records and signals, and the report is built from those (``source`` says so). A
directory with neither raises ``ValueError`` (one line: what is missing, where).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rtctl.runtime.events import EventDeriver, GroupInfo
from rtctl.runtime.mcap_reader import Recording, load_recording
from rtctl.runtime.mcap_writer import MCAP_FILE
from rtctl.runtime.recorder import GroupSignals, load_run
from rtctl.runtime.timing import GroupTimingRaw, ReleaseStatus, TimingStats, compute_stats
from rtctl.signals import parse_signal

__all__ = ["ReportData", "load_report_data"]


@dataclass
class ReportData:
    run_dir: Path
    source: str  # "run directory" | "run.mcap (cut short)"
    meta: dict
    status: str
    clock: str
    tick_ns: int
    stats: TimingStats
    raw: dict[str, GroupTimingRaw]
    signals: dict[str, GroupSignals]
    units: dict[str, str]
    modes: set[str]
    events: dict[str, list[dict]]
    task_counters: dict = field(default_factory=dict)
    driver_health: dict = field(default_factory=dict)
    rt_os: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        ends = [float(s.t_s[-1]) for s in self.signals.values() if len(s.t_s)]
        return max(ends) if ends else 0.0

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        for sig in self.signals.values():
            if name in sig.values:
                return sig.t_s, sig.values[name]
        raise KeyError(name)

    @property
    def signal_names(self) -> list[str]:
        return [s for sig in self.signals.values() for s in sig.values]


def load_report_data(run_dir: str | Path) -> ReportData:
    d = Path(run_dir)
    if not d.is_dir():
        raise ValueError(f"{d}: not a directory (rtctl report takes a run directory)")
    if not (d / "run.json").is_file():
        raise ValueError(f"{d} is not a run directory (no run.json)")
    meta = json.loads((d / "run.json").read_text())
    mcap = d / MCAP_FILE
    rec: Recording | None = None
    rec_error = None
    if mcap.is_file():
        try:
            rec = load_recording(mcap)
        except ValueError as exc:
            rec_error = str(exc)
    have_dir = (d / "timing.json").is_file() and (d / "timing_raw.npz").is_file()
    if have_dir:
        return _from_run_dir(d, rec, rec_error)
    if rec is not None and rec.timing:
        return _from_recording(d, meta, rec)
    why = f"; {mcap.name}: {rec_error}" if rec_error else ("" if mcap.is_file() else f"; no {MCAP_FILE} either")
    raise ValueError(
        f"run directory {d} has no timing data (status {meta.get('status')!r}: timing.json/timing_raw.npz missing{why})"
    )


def _roles(rec: Recording | None) -> tuple[dict[str, str], set[str]]:
    if rec is None:
        return {}, set()
    sig = rec.metadata.get("rtctl.signals", {})
    return dict(rec.units), {s for s, i in sig.items() if isinstance(i, dict) and i.get("mode")}


def _from_run_dir(d: Path, rec: Recording | None, rec_error: str | None) -> ReportData:
    run = load_run(d)
    units, modes = _roles(rec)
    for s in (s for sig in run.signals.values() for s in sig.values):
        units.setdefault(s, parse_signal(s).unit)
    notes = []
    if rec is not None:
        events = rec.events
        if not rec.complete:
            notes.append(f"{MCAP_FILE} was cut short ({rec.describe()})")
    else:
        events = _derive_events(run.meta, run.raw, run.signals)
        notes.append(f"events derived from the run directory ({MCAP_FILE}: {rec_error or 'not present'}; no mode/context roles)")
    return ReportData(
        run_dir=d, source="run directory", meta=run.meta, status=run.status, clock=run.stats.clock, tick_ns=run.stats.tick_ns,
        stats=run.stats, raw=run.raw, signals=run.signals, units=units, modes=modes, events=events,
        task_counters=run.task_counters, driver_health=run.driver_health, rt_os=run.rt_os, notes=notes,
    )


def _derive_events(meta: dict, raws: dict[str, GroupTimingRaw], signals: dict[str, GroupSignals]) -> dict[str, list[dict]]:
    from rtctl.runtime.events import ReleaseBatch

    infos = {}
    for g, raw in raws.items():
        cols = tuple(signals[g].values) if g in signals else ()
        infos[g] = GroupInfo(g, raw.period_ticks, raw.tick_ns, raw.deadline_ns, tuple(raw.tasks), cols,
                             contexts=tuple(() for _ in raw.tasks))
    der = EventDeriver(infos)
    out: dict[str, list[dict]] = {"mode": [], "fault": [], "overrun": [], "policy": []}
    for g, raw in raws.items():
        vals = np.column_stack([signals[g].values[s] for s in infos[g].signals]) if infos[g].signals else np.zeros((len(raw), 0))
        b = ReleaseBatch(g, 0, raw.tick, raw.start_ns, raw.end_ns, raw.task_start_ns, raw.task_end_ns, raw.task_status,
                         raw.task_fault, vals)
        for e in der.derive(b):
            out[e.pop("kind")].append(e)
    return out


def _from_recording(d: Path, meta: dict, rec: Recording) -> ReportData:
    tick_ns = int(meta.get("tick_ns", 1_000_000))
    raws: dict[str, GroupTimingRaw] = {}
    for g, tim in rec.timing.items():
        gm = meta.get("groups", {}).get(g, {})
        st = tim.task_status
        skipped_rows = int(tim.skipped_before.sum())
        late_rows = int(np.count_nonzero((st != int(ReleaseStatus.RAN)).any(axis=1))) if st.size else 0
        raws[g] = GroupTimingRaw(
            group=g, period_ticks=int(gm.get("period_ticks", max(1, tim.period_ns // tick_ns))), tick_ns=tick_ns,
            deadline_ns=int(gm.get("deadline_ns", tim.deadline_ns)), tasks=tuple(tim.tasks), tick=tim.tick,
            start_ns=tim.start_ns, end_ns=tim.end_ns, task_start_ns=tim.task_start_ns, task_end_ns=tim.task_end_ns,
            task_status=st, task_fault=tim.task_fault,
            skipped=skipped_rows + np.count_nonzero(st == int(ReleaseStatus.SKIPPED), axis=0).astype(np.int64),
            late=np.count_nonzero(st == int(ReleaseStatus.LATE), axis=0).astype(np.int64),
            safe=np.count_nonzero(st == int(ReleaseStatus.SAFE), axis=0).astype(np.int64),
            overrun_events=late_rows + int(np.count_nonzero(tim.skipped_before)),
            releases_skipped=skipped_rows, releases_late=late_rows,
        )
    stats = compute_stats(raws, clock=str(meta.get("clock", "?")), tick_ns=tick_ns)
    units, modes = _roles(rec)
    return ReportData(
        run_dir=d, source=f"{MCAP_FILE} (cut short)" if not rec.complete else MCAP_FILE, meta=meta,
        status=rec.status if rec.complete else f"cut short (run.json: {meta.get('status')})", clock=stats.clock,
        tick_ns=tick_ns, stats=stats, raw=raws, signals=rec.signals, units=units, modes=modes, events=rec.events,
        notes=[f"the run directory was never finished; report built from {rec.describe()}",
               "stale reads, ring underruns and task counters are not in the recording until the run ends"],
    )
