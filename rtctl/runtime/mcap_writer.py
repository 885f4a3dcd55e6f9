"""The run's MCAP file (``run.mcap``): JSON messages with JSON-schema channels.

Written by the supervisor from drained release rows (:mod:`rtctl.runtime.events`), one chunk
per drain, flushed to the OS after every drain, so a file cut short (Ctrl-C handled or not,
SIGTERM, a crashed group, even SIGKILL of the supervisor) holds every completed chunk; a
finished run also gets the summary section (indexes, statistics) and the footer.

Topics (one channel each, message encoding ``json``, schema encoding ``jsonschema``):

``/signals/<group>``  one message per executed release of the group: ``tick``, ``t_s`` (ideal
                      release time [s]) and every signal the group produces, keyed by its
                      full name with unit (``"msd.y[mm]"``); non-finite values are ``null``
                      with their kind in ``nonfinite`` (``{"msd.y[mm]": "nan"}``). The unit
                      of each signal is in the schema (``description``) and in the channel
                      metadata (signal name -> unit).
``/timing/<group>``   one message per executed release: release (ideal), start, end, deadline
                      [ns from t0], jitter/exec/response [ns], overrun, deadline_miss,
                      ``skipped_before`` (releases the whole group skipped just before this
                      one) and per task start/end/jitter/exec/response, status (ran | late |
                      safe | skipped), overrun, deadline_miss, fault, fault_action.
``/events/mode``      mode switches (``Task.mode_outputs``, driver ``mode_outputs``).
``/events/fault``     faults per release and the fault-policy action (held | safe | none).
``/events/overrun``   every overrun / deadline miss with the task's ``context_outputs``.
``/events/policy``    overrun-policy actions (late, safe, skipped, group_skipped).

Metadata records: ``rtctl.rig.run`` (run.json at the start), ``rtctl.signals`` (unit, group,
producer, role of every signal), ``rtctl.metadata`` (scenario, each task's
``recording_metadata()`` such as table certificates), ``rtctl.epoch`` (wall-clock time of
t0) and, when the run ends normally, ``rtctl.final`` (status, errors, timing statistics,
task counters, driver health). Every metadata value is a JSON string.

Message ``log_time`` = wall-clock time of the ideal release (``epoch_unix_ns + tick*tick_ns``)
so that Foxglove shows real dates; ``publish_time`` = wall-clock time of the actual start.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from mcap.writer import CompressionType, Writer

from rtctl.runtime.events import (
    ACTION_NAMES,
    FAULT_NAMES,
    STATUS_NAMES,
    GroupInfo,
    RecordingPlan,
    ReleaseBatch,
)
from rtctl.runtime.timing import ReleaseStatus

__all__ = ["McapSink", "MCAP_FILE", "SCHEMA_VERSION", "table_metadata", "signal_schema", "timing_schema", "EVENT_SCHEMAS"]

MCAP_FILE = "run.mcap"
SCHEMA_VERSION = 1
PROFILE = ""  # no ROS profile: plain JSON
_NONFINITE = {math.inf: "inf", -math.inf: "-inf"}
_SKIPPED = int(ReleaseStatus.SKIPPED)
_BOOL = np.array(["false", "true"], dtype=object)
_STATUS = np.array([STATUS_NAMES.get(i, str(i)) for i in range(max(STATUS_NAMES) + 1)], dtype=object)
_FAULT = np.array([FAULT_NAMES.get(i, str(i)) for i in range(16)], dtype=object)
_ACTION = np.array([ACTION_NAMES.get(i, str(i)) for i in range(4)], dtype=object)


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def table_metadata(table: Any, file: str | None = None) -> dict:
    """What a recording keeps about an explicit table in use (``Task.recording_metadata``):
    its file, content hash and full provenance metadata (model, horizons, constraints, the
    certificate with its kind, verdict, reason and certified set)."""
    return {"file": file, "content_sha256": table.content_sha256, "metadata": table.metadata}


# -- schemas ----------------------------------------------------------------------------------

_NS = {"type": "integer", "description": "nanoseconds from the run's t0"}
_DUR = {"type": "integer", "description": "nanoseconds"}


def signal_schema(info: GroupInfo, units: Mapping[str, str], producers: Mapping[str, str]) -> dict:
    props: dict[str, Any] = {
        "tick": {"type": "integer", "description": "base tick of the release"},
        "t_s": {"type": "number", "description": "ideal release time [s]"},
    }
    for s in info.signals:
        props[s] = {
            "type": ["number", "null"],
            "description": f"unit: {units[s]}; produced by {producers[s]}; null when not finite (see nonfinite)",
        }
    props["nonfinite"] = {
        "type": "object",
        "description": "signals whose value is not finite in this release, and what they are",
        "additionalProperties": {"enum": ["nan", "inf", "-inf"]},
    }
    return {
        "title": f"rtctl.Signals.{info.name}",
        "description": f"signals produced by rate group {info.name} (period {info.period_ns} ns), one message per executed release",
        "type": "object",
        "properties": props,
        "required": ["tick", "t_s"],
    }


def timing_schema(info: GroupInfo) -> dict:
    task_props = {
        "start_ns": _NS, "end_ns": _NS, "jitter_ns": _DUR, "exec_ns": _DUR, "response_ns": _DUR,
        "status": {"enum": sorted(STATUS_NAMES.values())},
        "overrun": {"type": "boolean"}, "deadline_miss": {"type": "boolean"},
        "fault": {"enum": sorted(FAULT_NAMES.values())},
        "fault_action": {"enum": sorted(ACTION_NAMES.values())},
    }
    return {
        "title": "rtctl.GroupRelease",
        "description": f"timing of one release of rate group {info.name} (see rtctl.runtime.timing for the definitions)",
        "type": "object",
        "properties": {
            "tick": {"type": "integer"},
            "t_s": {"type": "number", "description": "ideal release time [s]"},
            "release_ns": _NS, "start_ns": _NS, "end_ns": _NS,
            "deadline_ns": {"type": "integer", "description": "absolute deadline, nanoseconds from t0"},
            "jitter_ns": _DUR, "exec_ns": _DUR, "response_ns": _DUR,
            "overrun": {"type": "boolean", "description": "end after the next release of the group"},
            "deadline_miss": {"type": "boolean", "description": "response time > deadline"},
            "skipped_before": {"type": "integer", "description": "releases the whole group skipped just before this one"},
            "tasks": {
                "type": "object",
                "properties": {t: {"type": "object", "properties": task_props} for t in info.tasks},
            },
        },
        "required": ["tick", "release_ns", "start_ns", "end_ns", "deadline_ns"],
    }


_EV_COMMON = {
    "t_s": {"type": "number", "description": "ideal release time [s]"},
    "tick": {"type": "integer"},
    "group": {"type": "string"},
}
EVENT_SCHEMAS: dict[str, dict] = {
    "mode": {
        "title": "rtctl.ModeSwitch",
        "type": "object",
        "properties": {**_EV_COMMON, "signal": {"type": "string"}, "producer": {"type": "string"},
                       "from": {"type": ["number", "null"]}, "to": {"type": ["number", "null"]}},
    },
    "fault": {
        "title": "rtctl.Fault",
        "type": "object",
        "properties": {**_EV_COMMON, "task": {"type": "string"}, "fault": {"enum": sorted(FAULT_NAMES.values())},
                       "action": {"enum": sorted(ACTION_NAMES.values())}},
    },
    "overrun": {
        "title": "rtctl.Overrun",
        "type": "object",
        "properties": {**_EV_COMMON, "task": {"type": ["string", "null"]}, "overrun": {"type": "boolean"},
                       "deadline_miss": {"type": "boolean"}, "status": {"type": "string"}, "exec_ns": _DUR,
                       "response_ns": _DUR, "deadline_ns": _DUR,
                       "context": {"type": "object", "additionalProperties": {"type": ["number", "null"]},
                                   "description": "the task's context_outputs at this release"}},
    },
    "policy": {
        "title": "rtctl.PolicyAction",
        "type": "object",
        "properties": {**_EV_COMMON, "task": {"type": ["string", "null"]},
                       "action": {"enum": ["late", "safe", "skipped", "group_skipped"]}, "releases": {"type": "integer"}},
    },
}


# -- the sink ---------------------------------------------------------------------------------


class McapSink:
    """Writes a :class:`RecordingPlan` and its batches/events to one MCAP file."""

    def __init__(self, path: str | Path, *, chunk_size: int = 8 * 1024 * 1024, compression: str = "zstd"):
        self.path = Path(path)
        self.chunk_size = chunk_size
        self.compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._f = None
        self._w: Writer | None = None
        self._plan: RecordingPlan | None = None
        self._sig_ch: dict[str, int] = {}
        self._tim_ch: dict[str, int] = {}
        self._ev_ch: dict[str, int] = {}
        self._epoch_written = False
        self._last_tick: dict[str, int | None] = {}
        self._tmpl: dict[str, tuple[str, str]] = {}
        self.messages = 0
        self.chunks = 0

    # lifecycle
    def start(self, plan: RecordingPlan) -> None:
        from rtctl.runtime.recorder import _finite, _json_default

        self._plan = plan
        self._f = open(self.path, "wb")
        w = self._w = Writer(self._f, chunk_size=self.chunk_size, compression=self.compression)
        w.start(profile=PROFILE, library=f"rtctl (recording schema {SCHEMA_VERSION}); {_mcap_library()}")

        def meta(name: str, d: Mapping[str, Any]) -> None:
            w.add_metadata(name, {str(k): json.dumps(_finite(v), default=_json_default, allow_nan=False) for k, v in d.items()})

        meta("rtctl.rig.run", plan.run_meta)
        meta("rtctl.signals", {s: vars(i) for s, i in plan.signals.items()})
        meta("rtctl.metadata", plan.metadata)
        units = {s: i.unit for s, i in plan.signals.items()}
        prods = {s: f"{i.producer_kind} '{i.producer}'" for s, i in plan.signals.items()}
        for g, info in plan.groups.items():
            sid = w.register_schema(f"rtctl.Signals.{g}", "jsonschema", _dumps(signal_schema(info, units, prods)))
            self._sig_ch[g] = w.register_channel(
                f"/signals/{g}", "json", sid, {s: units[s] for s in info.signals} | {"rtctl.group": g}
            )
            tid = w.register_schema("rtctl.GroupRelease", "jsonschema", _dumps(timing_schema(info)))
            self._tim_ch[g] = w.register_channel(
                f"/timing/{g}", "json", tid,
                {"rtctl.group": g, "period_ns": str(info.period_ns), "deadline_ns": str(info.deadline_ns),
                 "tasks": json.dumps(list(info.tasks))},
            )
            self._last_tick[g] = None
        for kind, schema in EVENT_SCHEMAS.items():
            eid = w.register_schema(schema["title"], "jsonschema", _dumps(schema))
            self._ev_ch[kind] = w.register_channel(f"/events/{kind}", "json", eid, {})
        w.flush()

    def consume(self, batches: list[ReleaseBatch], events: list[dict]) -> None:
        """Add the messages of one drain and close the chunk (one chunk per drain)."""
        w, plan = self._w, self._plan
        if w is None or plan is None:
            return
        if not self._epoch_written:
            w.add_metadata("rtctl.epoch", {"epoch_unix_ns": str(plan.epoch_unix_ns)})
            self._epoch_written = True
        epoch = plan.epoch_unix_ns
        for b in batches:
            self._write_batch(w, plan.groups[b.group], b, epoch)
        for e in events:
            t = epoch + e["tick"] * plan.tick_ns
            w.add_message(self._ev_ch[e["kind"]], t, _dumps({k: v for k, v in e.items() if k != "kind"}), t)
            self.messages += 1
        if batches or events:
            w.flush()
            self.chunks += 1

    def finish(self, final: Mapping[str, Any]) -> None:
        from rtctl.runtime.recorder import _finite, _json_default

        w = self._w
        if w is None:
            return
        w.add_metadata("rtctl.final", {str(k): json.dumps(_finite(v), default=_json_default, allow_nan=False) for k, v in final.items()})
        w.finish()
        self._f.flush()  # in the OS's hands: survives the process; no fsync (seconds on a busy disk)
        self._f.close()
        self._w = None

    def abort(self) -> None:
        """Close without the summary (after a write error); completed chunks stay readable."""
        if self._f is not None:
            try:
                self._f.close()
            except OSError:
                pass
        self._w = None

    # messages (hot for the supervisor: per-row JSON from %-templates made once per group;
    # float %r is Python's shortest round-trip repr, the same text json.dumps writes)
    def _templates(self, info: GroupInfo) -> tuple[str, str]:
        t = self._tmpl.get(info.name)
        if t is None:
            q = lambda x: json.dumps(x).replace("%", "%%")  # noqa: E731  (units such as [%])
            sig = '{"tick":%d,"t_s":%r' + "".join(f",{q(s)}:%r" for s in info.signals) + "}"
            task = ('{"start_ns":%d,"end_ns":%d,"jitter_ns":%d,"exec_ns":%d,"response_ns":%d,"status":"%s",'
                    '"overrun":%s,"deadline_miss":%s,"fault":"%s","fault_action":"%s"}')
            tim = ('{"tick":%d,"t_s":%r,"release_ns":%d,"start_ns":%d,"end_ns":%d,"deadline_ns":%d,"jitter_ns":%d,'
                   '"exec_ns":%d,"response_ns":%d,"overrun":%s,"deadline_miss":%s,"skipped_before":%d')
            if info.tasks:
                tim += ',"tasks":{' + ",".join(f"{q(name)}:{task}" for name in info.tasks) + "}"
            t = self._tmpl[info.name] = (sig, tim + "}")
        return t

    def _write_batch(self, w: Writer, info: GroupInfo, b: ReleaseBatch, epoch: int) -> None:
        n = len(b)
        sig_t, tim_t = self._templates(info)
        tick = b.tick.astype(np.int64)
        ideal = tick * info.tick_ns
        t_s = (ideal / 1e9).tolist()
        start = b.start_ns.astype(np.int64)
        end = b.end_ns.astype(np.int64)
        nxt = ideal + info.period_ns
        dl = info.deadline_ns
        last = self._last_tick[info.name]
        prev = np.concatenate(([tick[0] - info.period_ticks if last is None else last], tick[:-1]))
        skipped_before = ((tick - prev) // info.period_ticks - 1).tolist()
        cols: list[list] = [
            tick.tolist(), t_s, ideal.tolist(), start.tolist(), end.tolist(), (ideal + dl).tolist(), (start - ideal).tolist(),
            (end - start).tolist(), (end - ideal).tolist(), _BOOL[(end > nxt).astype(np.int8)].tolist(),
            _BOOL[((end - ideal) > dl).astype(np.int8)].tolist(), skipped_before,
        ]
        for j in range(len(info.tasks)):
            ts = b.task_start_ns[:, j].astype(np.int64)
            te = b.task_end_ns[:, j].astype(np.int64)
            st = b.task_status[:, j].astype(np.int64)
            fl = b.task_fault[:, j].astype(np.int64)
            pub = st != _SKIPPED  # published outputs (as in rtctl.runtime.timing)
            cols += [
                ts.tolist(), te.tolist(), (ts - ideal).tolist(), (te - ts).tolist(), (te - ideal).tolist(),
                _STATUS[st].tolist(), _BOOL[(pub & (te > nxt)).astype(np.int8)].tolist(),
                _BOOL[(pub & ((te - ideal) > dl)).astype(np.int8)].tolist(), _FAULT[fl & 0xF].tolist(), _ACTION[(fl >> 4) & 3].tolist(),
            ]
        log_time = (ideal + epoch).tolist()
        pub_time = (start + epoch).tolist()
        finite = np.isfinite(b.values).all(axis=1).tolist() if b.values.shape[1] else [True] * n
        values = b.values.tolist()
        sig_ch, tim_ch = self._sig_ch[info.name], self._tim_ch[info.name]
        sigs = info.signals
        add = w.add_message
        seq0 = b.first_row
        for i, targs in enumerate(zip(*cols)):
            seq = (seq0 + i) & 0xFFFFFFFF
            row = values[i]
            if finite[i]:
                data = (sig_t % (targs[0], t_s[i], *row)).encode()
            else:
                data = _dumps(_nonfinite_row(targs[0], t_s[i], sigs, row))
            add(sig_ch, log_time[i], data, pub_time[i], seq)
            add(tim_ch, log_time[i], (tim_t % targs).encode(), pub_time[i], seq)
        self._last_tick[info.name] = int(tick[-1]) if n else last
        self.messages += 2 * n


def _nonfinite_row(tick: int, t_s: float, sigs, row) -> dict:
    msg: dict[str, Any] = {"tick": tick, "t_s": t_s}
    bad = {}
    for s, v in zip(sigs, row):
        if math.isfinite(v):
            msg[s] = v
        else:
            msg[s] = None
            bad[s] = "nan" if v != v else _NONFINITE[v]
    msg["nonfinite"] = bad
    return msg


def _mcap_library() -> str:
    try:
        from importlib.metadata import version

        return f"mcap {version('mcap')}"
    except Exception:  # pragma: no cover - metadata missing in odd installs
        return "mcap"
