"""CAN under the simulated clock: wire time, arbitration by identifier, bus load.

:class:`SimCanNetwork` is one CAN bus in simulated time, deterministic to the nanosecond.
Nodes (:class:`SimCanNode`, python-can ``BusABC``) queue frames with ``send``; the bus
transmits one frame at a time. Whenever the bus is idle and frames are pending, the pending
frame with the lowest identifier wins arbitration (dominant bits win, as on a real bus) and
occupies the bus for its wire time

    C = (g + 8 s + 13 + floor((g + 8 s - 1) / 4)) bit times

(s data bytes, g = 34 for 11-bit and 54 for 29-bit identifiers: Davis, Burns, Bril, Lukkien
2007, eq. 5; the worst-case number of stuff bits, the 10 fixed bits after the CRC and the 3-bit
interframe space), or, with ``stuffing="exact"``, the frame's actual bit-stuffed length from
its bits (:func:`exact_frame_bits`). Every other node receives the frame at the end of it.

Time only moves when the owner calls ``advance_to(t)``: events (deliveries, periodic node
callbacks, arbitrations) are processed in time order; at equal times deliveries come first,
then periodic callbacks, then arbitration, and an arbitration at exactly ``t`` is left for the
next ``advance_to`` so that every frame queued at ``t`` (by anyone) competes in it.

``stats()`` gives per frame id: frames, bits, busy time, bus load (busy time / elapsed) and
latency (queued -> received) percentiles.
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from copy import copy
from dataclasses import dataclass, field
from typing import Callable, Literal, Optional

import can
import numpy as np

_DELIVER, _TICK, _ARBITRATE = 0, 1, 2
IFS_BITS = 3


def worst_case_frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits of a data frame incl. stuffing and interframe space (Davis et al. 2007)."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"dlc must be 0..8, got {dlc}")
    g = 54 if extended else 34
    return g + 8 * dlc + 13 + (g + 8 * dlc - 1) // 4


def unstuffed_frame_bits(dlc: int, extended: bool = False) -> int:
    return (54 if extended else 34) + 8 * dlc + 13


def _crc15(bits: list[int]) -> list[int]:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return [(crc >> (14 - i)) & 1 for i in range(15)]


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def exact_frame_bits(frame_id: int, data: bytes, extended: bool = False) -> int:
    """Actual bits of a data frame on the wire: SOF..CRC bit-stuffed, + 10 fixed bits + 3 IFS."""
    dlc = len(data)
    if extended:
        head = [0, *_bits(frame_id >> 18, 11), 1, 1, *_bits(frame_id & 0x3FFFF, 18), 0, 0, 0, *_bits(dlc, 4)]
    else:
        head = [0, *_bits(frame_id, 11), 0, 0, 0, *_bits(dlc, 4)]
    body = head + [b for byte in data for b in _bits(byte, 8)]
    body += _crc15(body)
    stuffed = 0
    run_bit, run_len = body[0], 1
    for b in body[1:]:
        if b == run_bit:
            run_len += 1
        else:
            run_bit, run_len = b, 1
        if run_len == 5:
            stuffed += 1  # the complementary stuff bit starts a new run of length 1
            run_bit, run_len = 1 - run_bit, 1
    return len(body) + stuffed + 10 + IFS_BITS


@dataclass
class _Pending:
    ready_ns: int
    seq: int
    msg: can.Message
    node: "SimCanNode"


@dataclass
class FrameIdStats:
    frames: int = 0
    bits: int = 0
    busy_ns: int = 0
    latencies_ns: list = field(default_factory=list)


class SimCanNetwork:
    """One CAN bus in simulated time (see the module docstring)."""

    def __init__(self, bitrate: int = 500_000, stuffing: Literal["worst", "exact", "none"] = "worst"):
        if not isinstance(bitrate, int) or bitrate <= 0 or 1_000_000_000 % bitrate:
            raise ValueError(f"bitrate must be a positive integer dividing 1e9 bit/s (e.g. 125000, 250000, 500000, 1000000), got {bitrate!r}")
        if stuffing not in ("worst", "exact", "none"):
            raise ValueError(f"stuffing must be 'worst', 'exact' or 'none', got {stuffing!r}")
        self.bitrate = bitrate
        self.bit_ns = 1_000_000_000 // bitrate
        self.stuffing = stuffing
        self.now_ns = 0
        self.nodes: list[SimCanNode] = []
        self._events: list = []
        self._seq = itertools.count()
        self._busy_until_ns = 0
        self._arbitration_at: int | None = None
        self._stats: dict[int, FrameIdStats] = {}
        self.start_ns = 0

    # -- set-up --------------------------------------------------------------------------
    def node(self, name: str, *, receive_own_messages: bool = False) -> "SimCanNode":
        n = SimCanNode(self, name, receive_own_messages)
        self.nodes.append(n)
        return n

    def add_periodic(self, period_s: float, callback: Callable[[float], None], phase_s: float = 0.0) -> None:
        """Call ``callback(t_s)`` at ``phase_s + k * period_s`` (integer ns) from now on."""
        period_ns = round(period_s * 1e9)
        if period_ns <= 0:
            raise ValueError(f"period must be > 0, got {period_s}")
        first = round(phase_s * 1e9)
        if first < self.now_ns:
            first += -(-(self.now_ns - first) // period_ns) * period_ns
        self._push(first, _TICK, (period_ns, callback))

    # -- time ----------------------------------------------------------------------------
    @property
    def now_s(self) -> float:
        return self.now_ns / 1e9

    def wire_bits(self, msg: can.Message) -> int:
        if self.stuffing == "exact":
            return exact_frame_bits(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)
        if self.stuffing == "none":
            return unstuffed_frame_bits(len(msg.data), msg.is_extended_id)
        return worst_case_frame_bits(len(msg.data), msg.is_extended_id)

    def wire_time_s(self, msg: can.Message) -> float:
        return self.wire_bits(msg) * self.bit_ns / 1e9

    def advance_to(self, t_s: float) -> None:
        """Process every event up to ``t_s`` (an arbitration at exactly ``t_s`` waits)."""
        t_ns = round(t_s * 1e9)
        if t_ns < self.now_ns:
            raise ValueError(f"simulated CAN time cannot go back: now {self.now_ns} ns, asked {t_ns} ns")
        ev = self._events
        while ev and (ev[0][0] < t_ns or (ev[0][0] == t_ns and ev[0][1] != _ARBITRATE)):
            when, kind, _, payload = heapq.heappop(ev)
            self.now_ns = when
            if kind == _DELIVER:
                self._deliver(*payload)
            elif kind == _TICK:
                period_ns, cb = payload
                self._push(when + period_ns, _TICK, payload)
                cb(when / 1e9)
            else:
                self._arbitration_at = None
                self._arbitrate()
        self.now_ns = t_ns

    # -- bus mechanics -------------------------------------------------------------------
    def _push(self, when_ns: int, kind: int, payload) -> None:
        heapq.heappush(self._events, (when_ns, kind, next(self._seq), payload))

    def _request_arbitration(self, at_ns: int) -> None:
        at_ns = max(at_ns, self._busy_until_ns)
        if self._arbitration_at is None or at_ns < self._arbitration_at:
            self._arbitration_at = at_ns
            self._push(at_ns, _ARBITRATE, None)

    def _enqueue(self, node: "SimCanNode", msg: can.Message) -> None:
        node._tx.append(_Pending(self.now_ns, next(self._seq), msg, node))
        node.max_tx_queue = max(node.max_tx_queue, len(node._tx))
        self._request_arbitration(self.now_ns)

    def _arbitrate(self) -> None:
        if self.now_ns < self._busy_until_ns:
            self._request_arbitration(self._busy_until_ns)
            return
        best: _Pending | None = None
        for n in self.nodes:
            for p in n._tx:  # a controller offers its lowest pending identifier
                if p.ready_ns <= self.now_ns and (
                    best is None
                    or (p.msg.arbitration_id, p.ready_ns, p.seq) < (best.msg.arbitration_id, best.ready_ns, best.seq)
                ):
                    best = p
        if best is None:
            return
        best.node._tx.remove(best)
        bits = self.wire_bits(best.msg)
        end = self.now_ns + bits * self.bit_ns
        self._busy_until_ns = end
        st = self._stats.setdefault(best.msg.arbitration_id, FrameIdStats())
        st.frames += 1
        st.bits += bits
        st.busy_ns += bits * self.bit_ns
        st.latencies_ns.append(end - best.ready_ns)
        self._push(end, _DELIVER, (best, end))
        if any(n._tx for n in self.nodes):
            self._request_arbitration(end)

    def _deliver(self, p: _Pending, end_ns: int) -> None:
        t = end_ns / 1e9
        for n in self.nodes:
            if n is p.node and not n.receive_own_messages:
                continue
            m = copy(p.msg)
            if not m.timestamp:
                m.timestamp = p.ready_ns / 1e9  # the sender's stamp: when the frame was queued
            m.is_rx = n is not p.node
            n._rx.append((t, m))
        p.node.tx_done += 1

    def close(self) -> None:
        """Shut every node down (safe to call twice)."""
        for n in list(self.nodes):
            n.shutdown()

    # -- reporting -----------------------------------------------------------------------
    def stats(self) -> dict[int, dict]:
        """Per frame id: frames, bits, busy [s], load [1] over the elapsed time, latency [s]."""
        elapsed = max(self.now_ns - self.start_ns, 1)
        out = {}
        for fid in sorted(self._stats):
            st = self._stats[fid]
            lat = np.asarray(st.latencies_ns, dtype=float) / 1e9
            out[fid] = {
                "frames": st.frames,
                "bits": st.bits,
                "busy_s": st.busy_ns / 1e9,
                "load": st.busy_ns / elapsed,
                "latency_p50_s": float(np.percentile(lat, 50)) if lat.size else None,
                "latency_p99_s": float(np.percentile(lat, 99)) if lat.size else None,
                "latency_max_s": float(lat.max()) if lat.size else None,
            }
        return out

    def total_load(self) -> float:
        return sum(st.busy_ns for st in self._stats.values()) / max(self.now_ns - self.start_ns, 1)


class SimCanNode(can.BusABC):
    """A node on a :class:`SimCanNetwork` (python-can bus). ``recv`` never waits: simulated
    time does not pass inside it; a frame is available once the network time reached its end."""

    def __init__(self, network: SimCanNetwork, name: str, receive_own_messages: bool = False):
        self.network = network
        self.name = name
        self.receive_own_messages = receive_own_messages
        self.channel_info = f"simulated-time CAN node '{name}' at {network.bitrate} bit/s"
        self._tx: list[_Pending] = []
        self._rx: deque = deque()
        self.max_tx_queue = 0
        self.tx_done = 0
        super().__init__(channel=f"simtime:{name}")

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError(f"simulated CAN node '{self.name}' is shut down")
        self.network._enqueue(self, msg)

    def recv_stamped(self) -> tuple[float, can.Message] | None:
        """``(arrival time [s], message)`` of the next received frame, or None."""
        return self._rx.popleft() if self._rx else None

    def _recv_internal(self, timeout: Optional[float]):
        item = self.recv_stamped()
        return (item[1] if item else None), False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        if self in self.network.nodes:
            self.network.nodes.remove(self)
