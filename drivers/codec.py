"""A precomputed encoder/decoder per rtctl frame, bit-for-bit equal to cantools.

cantools is the reference for how a frame's signals are laid out and quantised
(:meth:`drivers.frames.FrameSet.encode_reference`), but its generic path (bitstruct formats,
conversion objects, dicts keyed by DBC names, range checks) costs tens of microseconds per
frame, which the 1 ms rate group pays for every frame it reads and writes. This module reads
the cantools message once, at configure time, into a *plan* (one :class:`FieldPlan` per
signal: bit position, width, sign, float or integer, cantools' conversion kind with its scale
and offset, the saturation bounds and start value of :class:`~drivers.frames.SignalSpec`) and
generates one straight-line Python function per direction from it, with every constant
inlined:

- ``encode(values, counter) -> (bytearray payload, n_saturated)``: missing signal -> start
  value; non-finite -> start value (counted); outside [minimum, maximum] -> clipped (counted);
  then cantools' own raw conversion (``round((v - offset) / scale)``, the divmod path of
  ``LinearIntegerConversion``, IEEE float32/64 for float signals), the 4-bit counter, and the
  E2E CRC of :mod:`drivers.e2e` (the Data ID part precomputed).
- ``decode(payload) -> (values, counter, crc_ok)``: wrong length -> ``({}, -1, False)``, as
  :meth:`FrameSet.decode` always did.

Only what cantools does for a plain frame is supported: little- and big-endian integer and
float signals, no multiplexing, no containers (a rtctl frame carries all its signals in every
transmission); anything else is a ConfigError when the frame is loaded.
``tests/test_can_codec.py`` checks payloads and decoded values against cantools over every
frame of every DBC file and the generated frames of every registered plant.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Callable

from drivers.e2e import _TABLE
from rtctl.errors import ConfigError

COUNTER_SIGNAL = "counter"
CRC_SIGNAL = "crc"


@dataclass(frozen=True)
class FieldPlan:
    """Where one signal sits in the payload and how cantools converts it."""

    dbc_name: str
    name: str | None  # rtctl name (None for the E2E fields)
    shift: int  # of the field's lowest bit in the little-endian payload integer (little_endian), or in the big-endian one
    length: int
    big_endian: bool
    signed: bool
    float_bits: int  # 0 for an integer signal, 32 or 64 for an IEEE float
    kind: str  # cantools conversion: "identity" | "linear" | "linear_int"
    scale: float | int
    offset: float | int
    minimum: float = 0.0
    maximum: float = 0.0
    start_value: float = 0.0


def _conversion_kind(sig) -> tuple[str, Any, Any]:
    from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion, NamedSignalConversion

    conv = sig.conversion
    if isinstance(conv, NamedSignalConversion):  # choices are not decoded (decode_choices=False): its inner conversion
        conv = conv._conversion
    if isinstance(conv, IdentityConversion):
        return "identity", 1, 0
    if isinstance(conv, LinearIntegerConversion):
        return "linear_int", conv.scale, conv.offset
    if isinstance(conv, LinearConversion):
        return "linear", conv.scale, conv.offset
    raise ConfigError(f"signal {sig.name}: cantools conversion {type(conv).__name__} is not supported by the codec")


def field_plan(sig, dlc: int, spec=None) -> FieldPlan:
    """The plan of cantools signal ``sig`` in a ``dlc``-byte frame (``spec``: its SignalSpec, if any)."""
    kind, scale, offset = _conversion_kind(sig)
    big = sig.byte_order == "big_endian"
    if big:
        msb = 8 * (sig.start // 8) + (7 - (sig.start % 8))  # cantools' network bit number of the MSB
        shift = 8 * dlc - (msb + sig.length)
    else:
        shift = sig.start
    if shift < 0 or shift + sig.length > 8 * dlc:
        raise ConfigError(f"signal {sig.name} lies outside the {dlc}-byte frame")
    is_float = bool(sig.conversion.is_float)
    if is_float and sig.length not in (32, 64):
        raise ConfigError(f"float signal {sig.name} must be 32 or 64 bits long")
    return FieldPlan(
        dbc_name=sig.name, name=spec.name if spec is not None else None, shift=shift, length=sig.length,
        big_endian=big, signed=bool(sig.is_signed), float_bits=sig.length if is_float else 0,
        kind=kind, scale=scale, offset=offset,
        minimum=spec.minimum if spec is not None else 0.0, maximum=spec.maximum if spec is not None else 0.0,
        start_value=spec.start_value if spec is not None else 0.0,
    )


class FrameCodec:
    """Generated encode/decode of one frame (module docstring). ``source`` is the generated code."""

    def __init__(self, message, frame_id: int, dlc: int, crc_byte: int, signals):
        if message.is_multiplexed() or getattr(message, "is_container", False):
            raise ConfigError(f"frame {message.name}: multiplexed or container frames are not supported")
        by_name = {s.name: s for s in message.signals}
        self._args = (message, frame_id, dlc, crc_byte, tuple(signals))
        self.frame_id = frame_id
        self.dlc = dlc
        self.crc_byte = crc_byte
        self.fields = tuple(field_plan(by_name[s.dbc_name], dlc, s) for s in signals)
        self.counter = field_plan(by_name[COUNTER_SIGNAL], dlc)
        self.crc = field_plan(by_name[CRC_SIGNAL], dlc)
        self.source = self._generate()
        ns: dict[str, Any] = {
            "_T": _TABLE, "_isfinite": math.isfinite, "_round": round, "_divmod": divmod,
            "_pf": struct.Struct("<f").pack, "_pd": struct.Struct("<d").pack,
            "_uf": struct.Struct("<f").unpack, "_ud": struct.Struct("<d").unpack,
            "_from": int.from_bytes, "_ba": bytearray,
        }
        exec(compile(self.source, f"<codec of frame {message.name}>", "exec"), ns)
        self.encode: Callable[..., tuple[bytearray, int]] = ns["encode"]
        self.decode: Callable[..., tuple[dict[str, float], int, bool]] = ns["decode"]

    def __reduce__(self):  # the generated functions do not pickle: a process that receives a frame rebuilds them
        return (FrameCodec, self._args)

    # -- code generation -----------------------------------------------------------------
    def _crc_expr(self, buf: str) -> str:
        c = 0xFF
        c = _TABLE[c ^ (self.frame_id & 0xFF)]
        c = _TABLE[c ^ ((self.frame_id >> 8) & 0xFF)]  # the Data ID part is a constant of the frame
        expr = str(c)
        for i in range(self.dlc):
            if i != self.crc_byte:
                expr = f"_T[{expr} ^ {buf}[{i}]]"
        return f"({expr} ^ 255)"

    @staticmethod
    def _raw_expr(f: FieldPlan, v: str) -> list[str]:
        """Lines setting ``r`` to the raw field bits (unsigned, masked) of physical value ``v``."""
        mask = (1 << f.length) - 1
        lines = []
        if f.kind == "identity":
            raw = v if f.float_bits else f"_round({v})"
        elif f.kind == "linear":
            # x - 0 is x for every float and int (also -0.0): the subtraction is left out then
            raw = f"({v} - {f.offset!r}) / {f.scale!r}" if f.offset != 0 else f"{v} / {f.scale!r}"
            if not f.float_bits:
                raw = f"_round({raw})"
        else:  # linear_int: cantools' divmod path, verbatim
            lines += [f"_x = {v} - {f.offset!r}", f"_q, _m = _divmod(_x, {f.scale!r})"]
            raw = f"_round(_q if _m == 0 else _x / {f.scale!r})"
        if f.float_bits == 32:
            lines.append(f"r = _from(_pf({raw}), 'little')")
        elif f.float_bits == 64:
            lines.append(f"r = _from(_pd({raw}), 'little')")
        elif f.signed:
            lines.append(f"r = {raw} & {mask}")
        else:
            lines.append(f"r = {raw}")
        return lines

    def _place(self, f: FieldPlan) -> str:
        acc = "be" if f.big_endian else "le"
        return f"{acc} |= r << {f.shift}" if f.shift else f"{acc} |= r"

    def _generate(self) -> str:
        fs = self.fields
        any_be = any(f.big_endian for f in (*fs, self.counter, self.crc))
        enc = ["def encode(values, counter):", "    sat = 0", "    le = 0", "    be = 0"]
        for f in fs:
            lo, hi, st = f.minimum, f.maximum, f.start_value
            enc += [
                f"    v = values.get({f.name!r}, {st!r})",
                f"    if not ({lo!r} <= v <= {hi!r}):",
                "        sat += 1",
                "        if not _isfinite(v):",
                f"            v = {st!r}",
                f"        elif v < {lo!r}:",
                f"            v = {lo!r}",
                "        else:",
                f"            v = {hi!r}",
            ]
            enc += ["    " + line for line in self._raw_expr(f, "v")]
            enc.append("    " + self._place(f))
        c = self.counter
        enc += ["    r = counter & 15", "    " + self._place(c)]
        # the CRC field is encoded as 0 first (so the CRC covers a payload whose CRC byte is 0; it skips it anyway)
        if any_be:
            enc.append(f"    le |= _from(be.to_bytes({self.dlc}, 'big'), 'little')")
        enc += [
            f"    b = _ba(le.to_bytes({self.dlc}, 'little'))",
            f"    b[{self.crc_byte}] = {self._crc_expr('b')}",
            "    return b, sat",
        ]
        dec = [
            "def decode(p):",
            f"    if len(p) != {self.dlc}:",
            "        return {}, -1, False",
            f"    ok = p[{self.crc_byte}] == {self._crc_expr('p')}",
            "    le = _from(p, 'little')",
        ]
        if any_be:
            dec.append("    be = _from(p, 'big')")
        items = []
        for j, f in enumerate(fs):
            dec += ["    " + line for line in self._decode_lines(f, f"x{j}")]
            items.append(f"{f.name!r}: x{j}")
        dec += ["    " + line for line in self._decode_lines(self.counter, "n", as_int=True)]
        dec.append(f"    return {{{', '.join(items)}}}, n, ok")
        return "\n".join(enc) + "\n\n" + "\n".join(dec) + "\n"

    @staticmethod
    def _decode_lines(f: FieldPlan, out: str, as_int: bool = False) -> list[str]:
        acc = "be" if f.big_endian else "le"
        mask = (1 << f.length) - 1
        bits = f"({acc} >> {f.shift})" if f.shift else acc
        lines = [f"r = {bits} & {mask}"]
        if f.float_bits == 32:
            lines.append(f"r = _uf(r.to_bytes(4, 'little'))[0]")
        elif f.float_bits == 64:
            lines.append(f"r = _ud(r.to_bytes(8, 'little'))[0]")
        elif f.signed:
            lines.append(f"if r & {1 << (f.length - 1)}:")
            lines.append(f"    r -= {1 << f.length}")
        if as_int:
            lines.append(f"{out} = r")
            return lines
        if f.kind == "identity":
            lines.append(f"{out} = float(r)" if not f.float_bits else f"{out} = r")
        elif f.kind == "linear":
            if f.offset == 0 and not f.float_bits and f.scale > 0:
                # an integer times a positive scale is never -0.0, and x + 0 is x for every other float
                lines.append(f"{out} = r * {f.scale!r}")
            else:
                lines.append(f"{out} = r * {f.scale!r} + {f.offset!r}")
        else:
            lines.append(f"{out} = float(r * {f.scale!r} + {f.offset!r})")
        return lines
