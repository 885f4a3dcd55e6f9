"""Reading a run's MCAP file back (``rtctl replay``, ``rtctl report``), also when it was cut short.

:func:`load_recording` reads the file front to back with the mcap library's stream reader,
checking every chunk's CRC. A file whose writer was killed (SIGKILL, power loss) has no
summary and no footer and may end inside a record: everything up to the last complete
record is returned and the :class:`Recording` says where the file was cut
(``complete=False``, ``cut_at_byte``). A file that is not MCAP, or that holds no complete
chunk of data, raises ``ValueError`` with a one-line message.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from rtctl.runtime.events import ACTION_NAMES, FAULT_NAMES, STATUS_NAMES
from rtctl.runtime.recorder import GroupSignals

__all__ = ["Recording", "GroupTiming", "load_recording", "MAGIC"]

MAGIC = b"\x89MCAP0\r\n"
_STATUS = {v: k for k, v in STATUS_NAMES.items()}
_FAULT = {v: k for k, v in FAULT_NAMES.items()}
_ACTION = {v: k for k, v in ACTION_NAMES.items()}
_NONFINITE = {"nan": np.nan, "inf": np.inf, "-inf": -np.inf}


@dataclass
class GroupTiming:
    """The timing records of one group, as arrays (same layout as ``GroupTimingRaw``)."""

    group: str
    tasks: tuple[str, ...]
    period_ns: int
    deadline_ns: int
    tick: np.ndarray
    start_ns: np.ndarray
    end_ns: np.ndarray
    task_start_ns: np.ndarray
    task_end_ns: np.ndarray
    task_status: np.ndarray  # int8, ReleaseStatus
    task_fault: np.ndarray  # int8, Task.release_fault
    skipped_before: np.ndarray

    def __len__(self) -> int:
        return int(self.tick.shape[0])


@dataclass
class Recording:
    """A run's recording as read from its MCAP file."""

    path: Path
    complete: bool  # summary and footer present: the writer finished
    cut_at_byte: int | None  # where the incomplete tail starts (None when complete)
    chunks: int  # complete chunks read
    messages: int
    metadata: dict[str, dict[str, Any]]
    units: dict[str, str]
    signals: dict[str, GroupSignals]
    timing: dict[str, GroupTiming]
    events: dict[str, list[dict]] = field(default_factory=dict)
    tail_error: str | None = None  # why reading stopped before the end, when not a plain cut

    @property
    def status(self) -> str:
        """The run's final status, or ``"cut short"`` when the writer never finished."""
        return str(self.metadata.get("rtctl.final", {}).get("status", "cut short"))

    @property
    def end_s(self) -> float:
        ends = [float(s.t_s[-1]) for s in self.signals.values() if len(s.t_s)]
        return max(ends) if ends else 0.0

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        for sig in self.signals.values():
            if name in sig.values:
                return sig.t_s, sig.values[name]
        raise KeyError(f"signal '{name}' is not in {self.path}")

    def describe(self) -> str:
        state = "complete" if self.complete else f"cut short at byte {self.cut_at_byte} (writer did not finish)"
        if self.tail_error:
            state += f", {self.tail_error}"
        return (
            f"{self.path}: {state}; {self.chunks} chunk(s), {self.messages} message(s), "
            f"{sum(len(s.tick) for s in self.signals.values())} release row(s) up to t = {self.end_s:g} s; "
            f"run status: {self.status}"
        )


class _Strict:
    """File wrapper whose short reads raise ``EndOfFile`` (a cut record is never half-parsed)."""

    def __init__(self, f):
        self.f = f

    def read(self, n: int = -1) -> bytes:
        data = self.f.read(n)
        if n is not None and n >= 0 and len(data) < n:
            raise EndOfFile()
        return data

    def tell(self) -> int:
        return self.f.tell()


def load_recording(path: str | Path) -> Recording:
    """Read ``path`` (see the module docstring); ``ValueError`` if it is not a usable recording."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            raise ValueError(f"{path} is not an MCAP file (it does not start with the MCAP magic bytes)")
        f.seek(0)
        return _read(path, f, size)


def _read(path: Path, f, size: int) -> Recording:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: dict[str, dict[str, Any]] = {}
    raw: dict[int, list[bytes]] = {}
    chunks = 0
    complete = False
    cut_at: int | None = None
    reader = StreamReader(_Strict(f), emit_chunks=True, validate_crcs=False)
    last_good = len(MAGIC)

    def take(rec) -> None:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            raw.setdefault(rec.channel_id, []).append(rec.data)

    tail_error = None
    try:
        for rec in reader.records:
            if isinstance(rec, Chunk):
                for r in breakup_chunk(rec, validate_crc=True):  # CRC of the uncompressed chunk
                    take(r)
                chunks += 1
            elif isinstance(rec, Metadata):
                metadata[rec.name] = {k: _loads(v) for k, v in rec.metadata.items()}
            elif isinstance(rec, Footer):
                complete = True
            elif not isinstance(rec, DataEnd):
                take(rec)
            last_good = f.tell()
    except EndOfFile:  # the file ends inside a record: cut short
        cut_at = last_good
    except Exception as exc:  # corrupt tail (bad CRC, bad compression, garbage): stop there
        cut_at = last_good
        tail_error = f"{type(exc).__name__}: {exc}"
    if not complete and cut_at is None:
        cut_at = last_good
    if chunks == 0:
        what = "holds no recorded data" if complete else "is truncated or corrupt"
        extra = f"; {tail_error}" if tail_error else ""
        raise ValueError(f"{path} {what}: no complete chunk of recorded data (readable up to byte {last_good} of {size}{extra})")
    rec = _decode(path, complete, None if complete else cut_at, chunks, schemas, channels, metadata, raw)
    rec.tail_error = None if complete else tail_error
    return rec


def _chunk_bytes(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    return chunk.data


def _loads(v: str) -> Any:
    try:
        return json.loads(v)
    except ValueError:
        return v


def _decode(path, complete, cut_at, chunks, schemas, channels, metadata, raw) -> Recording:
    sig_meta = metadata.get("rtctl.signals", {})
    units = {s: d.get("unit", "") for s, d in sig_meta.items() if isinstance(d, dict)}
    signals: dict[str, GroupSignals] = {}
    timing: dict[str, GroupTiming] = {}
    events: dict[str, list[dict]] = {"mode": [], "fault": [], "overrun": [], "policy": []}
    messages = 0
    for cid, datas in raw.items():
        ch = channels.get(cid)
        if ch is None:
            continue
        msgs = [json.loads(d) for d in datas]
        messages += len(msgs)
        topic = ch.topic
        if topic.startswith("/signals/"):
            g = topic[len("/signals/"):]
            signals[g] = _signals(g, ch, msgs)
            for s, u in ch.metadata.items():
                if not s.startswith("rtctl."):
                    units.setdefault(s, u)
        elif topic.startswith("/timing/"):
            g = topic[len("/timing/"):]
            timing[g] = _timing(g, ch, msgs)
        elif topic.startswith("/events/"):
            events.setdefault(topic[len("/events/"):], []).extend(msgs)
    for evs in events.values():
        evs.sort(key=lambda e: (e.get("tick", 0), str(e.get("group")), str(e.get("task"))))
    return Recording(
        path=path, complete=complete, cut_at_byte=cut_at, chunks=chunks, messages=messages, metadata=metadata,
        units=units, signals=signals, timing=timing, events=events,
    )


def _signals(group: str, ch: Channel, msgs: list[dict]) -> GroupSignals:
    names = [s for s in ch.metadata if not s.startswith("rtctl.")]
    msgs.sort(key=lambda m: m["tick"])
    tick = np.array([m["tick"] for m in msgs], dtype=np.int64)
    t_s = np.array([m["t_s"] for m in msgs], dtype=np.float64)
    values = {}
    for s in names:
        col = np.empty(len(msgs))
        for i, m in enumerate(msgs):
            v = m.get(s)
            col[i] = _NONFINITE[m["nonfinite"][s]] if v is None else v
        values[s] = col
    return GroupSignals(group=group, tick=tick, t_s=t_s, values=values)


def _timing(group: str, ch: Channel, msgs: list[dict]) -> GroupTiming:
    tasks = tuple(json.loads(ch.metadata.get("tasks", "[]")))
    msgs.sort(key=lambda m: m["tick"])
    n, m = len(msgs), len(tasks)

    def col(key):
        return np.array([x[key] for x in msgs], dtype=np.int64)

    ts = np.zeros((n, m), np.int64)
    te = np.zeros((n, m), np.int64)
    st = np.zeros((n, m), np.int8)
    fl = np.zeros((n, m), np.int8)
    for i, x in enumerate(msgs):
        td = x.get("tasks", {})
        for j, name in enumerate(tasks):
            r = td[name]
            ts[i, j] = r["start_ns"]
            te[i, j] = r["end_ns"]
            st[i, j] = _STATUS[r["status"]]
            fl[i, j] = _FAULT[r["fault"]] | (_ACTION[r["fault_action"]] << 4)
    return GroupTiming(
        group=group, tasks=tasks, period_ns=int(ch.metadata.get("period_ns", 0)), deadline_ns=int(ch.metadata.get("deadline_ns", 0)),
        tick=col("tick") if n else np.zeros(0, np.int64), start_ns=col("start_ns") if n else np.zeros(0, np.int64),
        end_ns=col("end_ns") if n else np.zeros(0, np.int64), task_start_ns=ts, task_end_ns=te, task_status=st, task_fault=fl,
        skipped_before=col("skipped_before") if n else np.zeros(0, np.int64),
    )
