"""Receive and transmit sides of a CAN node, shared by the CAN driver and the plant ECU.

:class:`Receiver` checks every received frame (length, CRC, counter, age on arrival), keeps
the newest accepted values with their receive time on the caller's staleness clock, and
answers ``value(signal, now)`` with NaN when the signal is older than its time-out.
:class:`Transmitter` builds due frames with their rolling counters. Both are real-time safe
after construction (bounded work per frame, no I/O).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import can

from drivers.e2e import COUNTER_MODULO, E2EReceiver, E2EStatus
from drivers.frames import FrameSet, FrameSpec
from drivers.latency import LatencyHistogram

RX_COUNTERS = ("rx", "accepted", "crc_errors", "bad_length", "repeated", "wrong_sequence", "counter_jumps",
               "frames_lost", "late", "resyncs")


@dataclass
class RxFrame:
    spec: FrameSpec
    cycle_steps: int
    timeout_s: float  # shortest signal time-out of the frame
    receiver: E2EReceiver = field(default_factory=E2EReceiver)
    values: dict = field(default_factory=dict)
    last_rx: float = -math.inf  # on the owner's staleness clock
    counter: int = -1  # of the last accepted frame
    last_latency_s: float = math.nan  # of the last accepted frame
    last_values: dict = field(default_factory=dict)  # of the last accepted frame (applied or not)
    hist: LatencyHistogram = field(default_factory=LatencyHistogram)
    hops: "HopStats" = field(default_factory=lambda: HopStats())
    n: dict = field(default_factory=lambda: dict.fromkeys(RX_COUNTERS, 0))

    def reset(self) -> None:
        self.receiver.reset()
        self.values = {}
        self.last_rx = -math.inf
        self.counter = -1


HOPS = ("transport", "io", "read")
HOP_TEXT = {
    "transport": "sender call -> receiver's queue (kernel stamp; hub: -> I/O thread)",
    "io": "queue -> taken in by the receiver's I/O (thread wake-up, or the consumer's poll)",
    "read": "I/O -> the consumer's read",
}


class HopStats:
    """Per-hop latency of one frame id at one receiver (see :data:`HOP_TEXT`).

    ``age``: sender call -> consumer read (how old the data is when it is used). ``age_by_hop``:
    the same, one histogram per dominant hop (the hop that took longest for that frame), so a
    percentile of the age can be attributed: :meth:`tail_attribution`."""

    __slots__ = ("hop", "age", "age_by_hop")

    def __init__(self) -> None:
        self.hop = {h: LatencyHistogram(64) for h in HOPS}
        self.age = LatencyHistogram(64)
        self.age_by_hop = {h: LatencyHistogram(64) for h in HOPS}

    def add(self, t_send: float, t_queue: float | None, t_io: float, t_read: float | None) -> None:
        """Real-time safe (bounded, no allocation beyond floats)."""
        if t_queue is not None:
            tr = t_queue - t_send
            io = t_io - t_queue
            self.hop["io"].add(io)
        else:
            tr = t_io - t_send
            io = 0.0
        self.hop["transport"].add(tr)
        if t_read is None:
            return
        rd = t_read - t_io
        self.hop["read"].add(rd)
        age = t_read - t_send
        self.age.add(age)
        dom = "transport" if tr >= io and tr >= rd else ("io" if io >= rd else "read")
        self.age_by_hop[dom].add(age)

    def tail_attribution(self, q: float = 99.0) -> dict:
        """Of the frames whose age is at or above its ``q`` percentile: the share dominated by each hop."""
        thr = self.age.percentile_s(q)
        if thr is None:
            return {}
        counts = {h: self.age_by_hop[h].count_at_least_s(thr) for h in HOPS}
        tot = sum(counts.values()) or 1
        return {h: round(c / tot, 3) for h, c in counts.items()}

    def summary(self) -> dict:
        out = {h: self.hop[h].summary() for h in HOPS if self.hop[h].n}
        if self.age.n:
            out["age"] = self.age.summary()
            att = self.tail_attribution(99.0)
            out["p99_age_by_hop"] = att
            out["p99_age_from"] = max(att, key=att.get) if att else None
        return out


class Receiver:
    """The receive side of a node for the frames ``frames`` (see the module docstring).

    ``late_check``: drop frames whose sender stamp is older than their time-out on arrival
    (only meaningful when the bus carries the sender's stamp on the receiver's clock).
    """

    def __init__(self, frames: FrameSet, rx: Sequence[FrameSpec], period_s: float, known_ids: Iterable[int],
                 *, late_check: bool):
        self.frames = frames
        self.by_id = {
            f.frame_id: RxFrame(f, f.cycle_steps(period_s), min((s.timeout_s for s in f.signals), default=math.inf))
            for f in rx
        }
        self.all = list(self.by_id.values())
        self.known_ids = frozenset(known_ids)
        self.late_check = late_check
        self._frame_of = {s.name: self.by_id[f.frame_id] for f in rx for s in f.signals}
        self._timeout = {s.name: s.timeout_s for f in rx for s in f.signals}
        self.stale = {s: 0 for s in self._frame_of}
        self.unknown: dict[int, int] = {}
        self.foreign = 0

    def reset(self) -> None:
        for rf in self.all:
            rf.reset()

    def prepare_fresh_statistics(self) -> None:
        """Build the empty histograms :meth:`clear_statistics` will swap in (not real-time safe:
        ~100 kB per frame id; call it at configure so that the first release does not allocate)."""
        self._fresh = [(LatencyHistogram(), HopStats()) for _ in self.all]

    def clear_statistics(self) -> None:
        """Forget counts and latencies so far (values and E2E state stay): statistics of the run.
        Real-time safe after :meth:`prepare_fresh_statistics` (swaps prepared objects in)."""
        fresh = getattr(self, "_fresh", None) or [(LatencyHistogram(), HopStats()) for _ in self.all]
        self._fresh = None
        for rf, (h, hops) in zip(self.all, fresh):
            rf.n = dict.fromkeys(RX_COUNTERS, 0)
            rf.hist = h
            rf.hops = hops
        self.stale = dict.fromkeys(self.stale, 0)
        self.unknown = {}
        self.foreign = 0

    def process(self, t_rx: float, msg: can.Message, stale_clock: float, apply: bool = True,
                t_read: float | None = None) -> RxFrame | None:
        """Check one frame; returns its :class:`RxFrame` if it was accepted.

        Stamps (one clock): ``msg.timestamp`` the sender's call, ``msg.t_transport`` (if the
        backend has it) the frame queued at this receiver, ``t_rx`` taken in by the I/O,
        ``t_read`` the consumer's read. The one-way latency (``hist``, and the ``late`` check)
        is sender call -> queued at the receiver (-> I/O where the backend has no queue stamp).

        ``apply``: make its values the current ones (``values``, ``last_rx``); without, the
        caller applies ``last_values`` itself (lockstep: a frame may arrive a step early)."""
        fid = msg.arbitration_id
        rf = self.by_id.get(fid)
        if rf is None:
            if fid in self.known_ids and not msg.is_extended_id:
                self.foreign += 1
            else:
                self.unknown[fid] = self.unknown.get(fid, 0) + 1
            return None
        n = rf.n
        n["rx"] += 1
        t_q = getattr(msg, "t_transport", None)
        latency = (t_rx if t_q is None else t_q) - msg.timestamp
        rf.hist.add(latency)
        rf.hops.add(msg.timestamp, t_q, t_rx, t_read)
        values, counter, crc_ok = self.frames.decode(rf.spec, msg.data)
        if counter < 0:
            n["bad_length"] += 1
            return None
        if self.late_check and latency > rf.timeout_s:
            n["late"] += 1  # already older than its time-out when it arrived: not used
            return None
        status, lost = rf.receiver.check(counter, crc_ok, stale_clock, rf.timeout_s)
        if not status.accepted:
            key = {E2EStatus.BAD_CRC: "crc_errors", E2EStatus.REPEATED: "repeated"}.get(status, "wrong_sequence")
            n[key] += 1
            return None
        if status is E2EStatus.OK_SOME_LOST:
            n["counter_jumps"] += 1
            n["frames_lost"] += lost
        elif status is E2EStatus.INITIAL and n["accepted"]:
            n["resyncs"] += 1
            n["frames_lost"] += lost
        n["accepted"] += 1
        rf.last_values = values
        if apply:
            rf.values = values
            rf.last_rx = stale_clock
        rf.counter = counter
        rf.last_latency_s = latency
        return rf

    def fresh(self, signal: str, now: float) -> bool:
        return now - self._frame_of[signal].last_rx <= self._timeout[signal] + 1e-9

    def value(self, signal: str, now: float) -> float:
        """Newest value, or NaN (counted) when stale or never received."""
        rf = self._frame_of[signal]
        if now - rf.last_rx <= self._timeout[signal] + 1e-9:
            return rf.values[signal]
        self.stale[signal] += 1
        return math.nan

    def totals(self) -> dict[str, int]:
        return {k: sum(rf.n[k] for rf in self.all) for k in RX_COUNTERS}

    def details(self) -> dict:
        return {
            "rx_frames": {f"0x{fid:03X}": {"name": rf.spec.name, **rf.n, "latency": rf.hist.summary(),
                                       "hops": rf.hops.summary()} for fid, rf in self.by_id.items()},
            "stale_reads": dict(self.stale),
            "unknown_ids": {f"0x{k:03X}": v for k, v in sorted(self.unknown.items())},
            "foreign_frames": self.foreign,
        }


@dataclass
class TxFrame:
    spec: FrameSpec
    cycle_steps: int
    counter: int = 0
    sent: int = 0
    failed: int = 0
    saturated: int = 0
    last_step: int | None = None  # the step of the previous due() call (None: none since reset)
    overdue_sent: int = 0  # transmissions of a due step that the caller had skipped (sent late, at once)


class Transmitter:
    """The tx frames of one node and their cyclic schedule.

    A frame of cycle ``c`` steps is due at every step ``k`` with ``k % c == 0``, and also at the
    first step after a skip that jumped over such a step (``k // c > last // c``): a sender that
    overran and skipped releases (the free-running ECU, :func:`plants.ecu.run_free`; a rate
    group with ``overrun_policy = "skip"``) sends the overdue transmission at once instead of
    waiting for the next multiple of ``c``. Without it a 10 ms frame's gap was the stall plus up to
    9 ms more, so a 16 ms host stall left the clutch torque (25 ms time-out) stale while the 1 ms
    frames of the same ECU were fresh again (the 1-hour soak's 62 NaN torque reads)."""

    def __init__(self, frames: FrameSet, tx: Sequence[FrameSpec], period_s: float):
        self.frames = frames
        self.all = [TxFrame(f, f.cycle_steps(period_s)) for f in tx]

    def reset(self) -> None:
        for tf in self.all:
            tf.counter = 0
            tf.last_step = None

    def due(self, step: int) -> list[TxFrame]:
        """The frames due at ``step`` (class docstring: the cyclic grid, and overdue ones after a skip)."""
        out = []
        for tf in self.all:
            c = tf.cycle_steps
            last = tf.last_step
            tf.last_step = step
            if step % c == 0:
                out.append(tf)
            elif last is not None and last < step and step // c > last // c:
                tf.overdue_sent += 1
                out.append(tf)
        return out

    def message(self, tf: TxFrame, values: Mapping[str, float]) -> can.Message:
        """The next frame of ``tf`` with ``values`` (counter advanced)."""
        payload, sat = self.frames.encode(tf.spec, values, tf.counter)
        tf.counter = (tf.counter + 1) % COUNTER_MODULO
        tf.saturated += sat
        return can.Message(arbitration_id=tf.spec.frame_id, data=payload, is_extended_id=False)

    def details(self) -> dict:
        return {f"0x{tf.spec.frame_id:03X}": {"name": tf.spec.name, "sent": tf.sent, "failed": tf.failed, "saturated": tf.saturated,
                                             "overdue_sent": tf.overdue_sent}
                for tf in self.all}
