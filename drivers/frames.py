"""CAN frames as rtctl uses them: DBC messages (cantools) mapped to rtctl signal names.

A rtctl DBC file (``drivers/dbc/``) describes each frame with
- physical scaling and units per signal (the DBC unit must equal the unit in the rtctl name),
- a signal attribute ``rtctl_signal`` giving the rtctl name (``"clutch.p[bar]"``),
- ``GenMsgCycleTime`` (ms): the frame's cycle time,
- ``GenSigTimeoutTime`` (ms, float): the signal's staleness time-out (default 2.5 cycles, so a
  consumer running at the frame's rate sees a missing frame within 3 of its periods),
- ``GenSigStartValue`` (raw, DBC convention): the value a receiver falls back to (the ECU's
  safe value when its command times out),
- two E2E signals ``counter`` (4 bit) and ``crc`` (8 bit, byte aligned), see :mod:`drivers.e2e`.

:class:`FrameSet` encodes and decodes with a codec precomputed per frame from its cantools
message (:mod:`drivers.codec`), bit-for-bit equal to cantools (``encode_reference`` /
``decode_reference``), so the quantisation a signal suffers on the bus is cantools' own;
``quantise`` runs the very same encode/decode path for the in-process driver. Values outside a signal's [minimum, maximum] saturate (counted), as an ECU
would, instead of wrapping around in the bit field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from drivers.e2e import frame_crc
from rtctl.errors import ConfigError
from rtctl.signals import parse_signal

DBC_DIR = Path(__file__).resolve().parent / "dbc"

# Which DBC file a plant's ECU speaks is the plant's own declaration (plants.registry); a plant
# without one gets generated frames (one IEEE float32 per frame, drivers.dbc_gen).
AGENTS_DBC = "dnmpc_agents.dbc"
LOCKSTEP_DBC = "rtctl_lockstep.dbc"

COUNTER_SIGNAL = "counter"
CRC_SIGNAL = "crc"
DEFAULT_TIMEOUT_CYCLES = 2.5


@dataclass(frozen=True)
class SignalSpec:
    """One DBC signal carrying a rtctl signal."""

    name: str  # rtctl name with unit, e.g. "clutch.p[bar]"
    dbc_name: str
    frame: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    start_value: float  # physical
    timeout_s: float


@dataclass(frozen=True)
class FrameSpec:
    """One rtctl frame: id, length, cycle, sender, its signals and where the E2E fields sit."""

    name: str
    frame_id: int
    dlc: int
    cycle_s: float | None
    sender: str
    signals: tuple[SignalSpec, ...]
    crc_byte: int
    message: Any = field(compare=False, repr=False)  # cantools Message
    codec: Any = field(default=None, compare=False, repr=False)  # drivers.codec.FrameCodec (built from message)

    def __post_init__(self):
        if self.codec is None and self.message is not None:
            from drivers.codec import FrameCodec

            object.__setattr__(self, "codec", FrameCodec(self.message, self.frame_id, self.dlc, self.crc_byte, self.signals))

    def cycle_steps(self, period_s: float) -> int:
        """How many periods of ``period_s`` one cycle of this frame lasts (ConfigError if not whole)."""
        if self.cycle_s is None:
            raise ConfigError(f"frame {self.name} has no cycle time (GenMsgCycleTime)")
        k = round(self.cycle_s / period_s)
        if k < 1 or abs(k * period_s - self.cycle_s) > 1e-9:
            raise ConfigError(
                f"frame {self.name} (0x{self.frame_id:03X}) has cycle time {self.cycle_s * 1e3:g} ms, "
                f"not a whole multiple of the period {period_s * 1e3:g} ms"
            )
        return k


def _attr(obj, name: str, default=None):
    dbc = getattr(obj, "dbc", None)
    if dbc is None or name not in dbc.attributes:
        return default
    return dbc.attributes[name].value


def _raw_bounds(sig) -> tuple[float, float]:
    if sig.is_float:
        return -math.inf, math.inf
    if sig.is_signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, (1 << sig.length) - 1
    a, b = lo * sig.scale + sig.offset, hi * sig.scale + sig.offset
    return min(a, b), max(a, b)


def _frame_from_message(msg, source: str) -> FrameSpec:
    names = {s.name: s for s in msg.signals}
    for e2e, bits in ((COUNTER_SIGNAL, 4), (CRC_SIGNAL, 8)):
        s = names.get(e2e)
        if s is None or s.length != bits or s.is_signed:
            raise ConfigError(f"frame {msg.name}: needs an unsigned {bits}-bit signal '{e2e}' (E2E)", file=source)
    crc = names[CRC_SIGNAL]
    if crc.byte_order != "little_endian" or crc.start % 8:
        raise ConfigError(f"frame {msg.name}: signal 'crc' must be one whole little-endian byte", file=source)
    cycle_ms = msg.cycle_time
    cycle_s = cycle_ms * 1e-3 if cycle_ms else None
    sigs = []
    for s in msg.signals:
        if s.name in (COUNTER_SIGNAL, CRC_SIGNAL):
            continue
        rt = _attr(s, "rtctl_signal")
        if not rt:
            raise ConfigError(f"frame {msg.name}: signal {s.name} has no rtctl_signal attribute", file=source)
        try:
            unit = parse_signal(rt).unit
        except ValueError as exc:
            raise ConfigError(f"frame {msg.name}: signal {s.name}: {exc}", file=source) from None
        if (s.unit or "") != unit:
            raise ConfigError(f"frame {msg.name}: signal {s.name} has unit '{s.unit}' but carries '{rt}'", file=source)
        lo, hi = _raw_bounds(s)
        if s.minimum is not None:
            lo = max(lo, float(s.minimum))
        if s.maximum is not None:
            hi = min(hi, float(s.maximum))
        timeout_ms = _attr(s, "GenSigTimeoutTime", 0) or 0
        if not timeout_ms:
            if cycle_s is None:
                raise ConfigError(f"frame {msg.name}: signal {s.name} needs GenSigTimeoutTime (no cycle time)", file=source)
            timeout_ms = DEFAULT_TIMEOUT_CYCLES * cycle_ms
        raw_start = float(_attr(s, "GenSigStartValue", 0) or 0)
        start = raw_start if s.is_float else raw_start * s.scale + s.offset
        start = min(max(start, lo), hi)
        sigs.append(SignalSpec(rt, s.name, msg.name, float(s.scale), float(s.offset), lo, hi, start, float(timeout_ms) * 1e-3))
    if msg.is_extended_frame or msg.frame_id > 0x7FF:
        raise ConfigError(f"frame {msg.name}: rtctl frames use 11-bit identifiers", file=source)
    return FrameSpec(
        name=msg.name,
        frame_id=int(msg.frame_id),
        dlc=int(msg.length),
        cycle_s=cycle_s,
        sender=(msg.senders or [""])[0],
        signals=tuple(sigs),
        crc_byte=crc.start // 8,
        message=msg,
    )


def load_dbc(path: str | Path) -> "FrameSet":
    """Load one rtctl DBC file (ConfigError naming the file on any problem)."""
    import cantools

    path = Path(path)
    if not path.is_absolute() and not path.exists():
        path = DBC_DIR / path
    if not path.is_file():
        raise ConfigError("DBC file not found", file=str(path))
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except Exception as exc:  # cantools raises its own ParseError / ValueError types
        raise ConfigError(f"not a valid DBC file: {exc}", file=str(path)) from None
    return FrameSet([_frame_from_message(m, str(path)) for m in db.messages], source=str(path))


class FrameSet:
    """A set of rtctl frames with lookup by frame id, frame name and rtctl signal.

    ``encode``/``decode`` are real-time safe in the sense of the runtime (no I/O; they
    allocate only the payload and the values dict).
    """

    def __init__(self, frames: Iterable[FrameSpec], source: str = ""):
        self.frames: tuple[FrameSpec, ...] = tuple(frames)
        self.source = source
        self.by_id: dict[int, FrameSpec] = {}
        self.by_name: dict[str, FrameSpec] = {}
        self.by_signal: dict[str, FrameSpec] = {}
        for f in self.frames:
            if f.frame_id in self.by_id:
                raise ConfigError(f"frame id 0x{f.frame_id:03X} used by {self.by_id[f.frame_id].name} and {f.name}", file=source)
            self.by_id[f.frame_id] = f
            self.by_name[f.name] = f
            for s in f.signals:
                if s.name in self.by_signal:
                    raise ConfigError(f"signal {s.name} is carried by two frames ({self.by_signal[s.name].name}, {f.name})", file=source)
                self.by_signal[s.name] = f
        self._specs = {s.name: s for f in self.frames for s in f.signals}

    def __add__(self, other: "FrameSet") -> "FrameSet":
        return FrameSet((*self.frames, *other.frames), source=";".join(p for p in (self.source, other.source) if p))

    def signal(self, name: str) -> SignalSpec:
        return self._specs[name]

    @property
    def signals(self) -> tuple[str, ...]:
        return tuple(self._specs)

    def frames_for(self, signals: Iterable[str]) -> tuple[FrameSpec, ...]:
        """The frames carrying any of ``signals``, in id order."""
        wanted = {self.by_signal[s].frame_id for s in signals if s in self.by_signal}
        return tuple(self.by_id[i] for i in sorted(wanted))

    def subset(self, frames: Sequence[FrameSpec]) -> "FrameSet":
        return FrameSet(frames, source=self.source)

    # -- codec -------------------------------------------------------------------------
    @staticmethod
    def encode(frame: FrameSpec, values: Mapping[str, float], counter: int) -> tuple[bytearray, int]:
        """Payload of ``frame`` from physical values (missing or non-finite ones: start value).

        Returns ``(payload, n_saturated)``: values outside [minimum, maximum] are clipped,
        non-finite ones replaced by the start value (both counted). Runs the frame's
        precomputed codec (:mod:`drivers.codec`), bit-for-bit equal to :meth:`encode_reference`.
        """
        return frame.codec.encode(values, counter)

    @staticmethod
    def decode(frame: FrameSpec, payload: bytes | bytearray) -> tuple[dict[str, float], int, bool]:
        """``(values, counter, crc_ok)`` of a received payload (values keyed by rtctl name).

        The frame's precomputed codec, equal to :meth:`decode_reference`."""
        return frame.codec.decode(payload)

    # -- the reference: cantools ---------------------------------------------------------
    @staticmethod
    def encode_reference(frame: FrameSpec, values: Mapping[str, float], counter: int) -> tuple[bytearray, int]:
        """:meth:`encode` through cantools (the reference the codec is tested against)."""
        data: dict[str, float] = {}
        sat = 0
        for s in frame.signals:
            v = values.get(s.name, s.start_value)
            if not math.isfinite(v):
                v = s.start_value
                sat += 1
            elif v < s.minimum:
                v = s.minimum
                sat += 1
            elif v > s.maximum:
                v = s.maximum
                sat += 1
            data[s.dbc_name] = v
        data[COUNTER_SIGNAL] = counter & 0xF
        data[CRC_SIGNAL] = 0
        payload = bytearray(frame.message.encode(data, scaling=True, padding=False, strict=False))
        payload[frame.crc_byte] = frame_crc(frame.frame_id, payload, frame.crc_byte)
        return payload, sat

    @staticmethod
    def decode_reference(frame: FrameSpec, payload: bytes | bytearray) -> tuple[dict[str, float], int, bool]:
        """:meth:`decode` through cantools (the reference)."""
        if len(payload) != frame.dlc:
            return {}, -1, False
        crc_ok = payload[frame.crc_byte] == frame_crc(frame.frame_id, payload, frame.crc_byte)
        raw = frame.message.decode(bytes(payload), decode_choices=False, scaling=True)
        values = {s.name: float(raw[s.dbc_name]) for s in frame.signals}
        return values, int(raw[COUNTER_SIGNAL]), crc_ok

    def quantise(self, frame: FrameSpec, values: Mapping[str, float]) -> dict[str, float]:
        """What a receiver decodes when ``frame`` is sent with ``values`` (saturation included)."""
        payload, _ = self.encode(frame, values, 0)
        return self.decode(frame, payload)[0]


def network_frame_ids(extra: Iterable[FrameSet] = ()) -> frozenset[int]:
    """Ids of every frame of the rtctl network: all DBC files in ``drivers/dbc`` plus ``extra``.

    A receiver counts a frame whose id is not in here as an unknown id (a fault); a known id
    meant for another node is ignored.
    """
    ids = {f.frame_id for p in sorted(DBC_DIR.glob("*.dbc")) for f in load_dbc(p).frames}
    ids.update(f.frame_id for e in extra for f in e.frames)
    return frozenset(ids)


def check_plant_frames(model: str, fs: FrameSet, inputs: Sequence[str], outputs: Sequence[str]) -> FrameSet:
    """``fs`` as the frames of a plant ECU: every plant input carried (ConfigError otherwise), each
    frame carrying only inputs or only outputs. Outputs that are not carried (ground truth such
    as ``clutch.x_piston_true[mm]``) stay inside the ECU."""
    missing = [s for s in inputs if s not in fs.by_signal]
    if missing:
        raise ConfigError(f"plant model '{model}': input(s) {missing} are not carried by any frame", file=fs.source)
    for f in fs.frames:
        kinds = {("in" if s.name in inputs else "out" if s.name in outputs else "?") for s in f.signals}
        if "?" in kinds or len(kinds) != 1:
            raise ConfigError(
                f"frame {f.name} must carry only inputs or only outputs of plant model '{model}' "
                f"(signals: {[s.name for s in f.signals]})", file=fs.source,
            )
    return fs
