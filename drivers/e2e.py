"""End-to-end protection of CAN frames (AUTOSAR E2E profile 1 style): counter + CRC-8.

Every rtctl frame carries a 4-bit rolling ``counter`` (incremented by one per transmission of
that frame, modulo 16) and an 8-bit ``crc``: CRC-8 SAE J1850 (polynomial 0x1D, initial value
0xFF, final XOR 0xFF) over the Data ID (the 11-bit frame id as two bytes, low byte first,
as profile 1's "both bytes" Data ID mode) followed by every payload byte except the CRC byte.

The receiver classifies each frame (:class:`E2EStatus`) from the counter difference to the
last accepted frame: 1 is OK; 2..``MAX_DELTA`` is OK with ``delta - 1`` frames lost (a counter
jump, accepted and counted); 0 is a repeated frame (discarded); anything else is a wrong
sequence (discarded). The first frame, or the first after the frame's time-out, is accepted as
INITIAL (with the frames lost in the gap, as far as the counter can tell).
A wrong-sequence frame does not move the reference counter: a late old frame does not make
the next good one look like a jump, and a sender that really jumped is accepted again after
the time-out (the signal is stale meanwhile: safety before availability).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

COUNTER_MODULO = 16
MAX_DELTA = 7  # largest counter jump still accepted (frames lost in between are counted)

_POLY = 0x1D


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


_TABLE = _crc8_table(_POLY)


def crc8_sae_j1850(data: bytes | bytearray, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850 (check value of b"123456789" is 0x4B). Real-time safe."""
    c = init
    t = _TABLE
    for b in data:
        c = t[c ^ b]
    return c ^ 0xFF


def frame_crc(frame_id: int, payload: bytes | bytearray, crc_byte: int) -> int:
    """E2E CRC of a frame: Data ID (frame id, low byte first) + payload without the CRC byte."""
    c = 0xFF
    t = _TABLE
    c = t[c ^ (frame_id & 0xFF)]
    c = t[c ^ ((frame_id >> 8) & 0xFF)]
    for i, b in enumerate(payload):
        if i != crc_byte:
            c = t[c ^ b]
    return c ^ 0xFF


class E2EStatus(IntEnum):
    INITIAL = 0  # first frame (or first after a time-out): accepted
    OK = 1
    OK_SOME_LOST = 2  # counter jumped by 2..MAX_DELTA: accepted, delta - 1 frames lost
    REPEATED = 3  # same counter as the last accepted frame: discarded
    WRONG_SEQUENCE = 4  # counter jumped backwards or too far: discarded
    BAD_CRC = 5  # discarded

    @property
    def accepted(self) -> bool:
        return self in (E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK_SOME_LOST)


@dataclass
class E2EReceiver:
    """Receive-side state of one frame id. ``check`` is real-time safe."""

    last_counter: int = -1
    last_accept_s: float = float("-inf")

    def reset(self) -> None:
        self.last_counter = -1
        self.last_accept_s = float("-inf")

    def check(self, counter: int, crc_ok: bool, now_s: float, timeout_s: float) -> tuple[E2EStatus, int]:
        """Classify a received frame; returns ``(status, frames_lost)``."""
        if not crc_ok:
            return E2EStatus.BAD_CRC, 0
        if self.last_counter < 0 or now_s - self.last_accept_s > timeout_s:
            # re-synchronise; the counter still tells how many frames went missing (if it did not wrap)
            delta = (counter - self.last_counter) % COUNTER_MODULO if self.last_counter >= 0 else 1
            self.last_counter = counter
            self.last_accept_s = now_s
            return E2EStatus.INITIAL, (delta - 1 if 1 <= delta <= MAX_DELTA else 0)
        delta = (counter - self.last_counter) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED, 0
        if delta > MAX_DELTA:
            return E2EStatus.WRONG_SEQUENCE, 0
        self.last_counter = counter
        self.last_accept_s = now_s
        if delta == 1:
            return E2EStatus.OK, 0
        return E2EStatus.OK_SOME_LOST, delta - 1
