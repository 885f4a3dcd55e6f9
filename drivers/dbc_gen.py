"""Generated DBC frames for plants that have no hand-written DBC file.

One frame per signal: the value as an IEEE float32 (cantools ``SIG_VALTYPE_ 1``), then the E2E
counter and CRC (6 bytes). Identifiers are 0x500 + 0x20 * (index of the model among the
registered plants without a DBC, in name order: the caller's
``index``, see :func:`plants.registry.generated_frame_index`) + the signal's index (inputs first), so they are
stable for a given registry. Cycle time = the plant period; time-out = 2.5 cycles.
``generated_dbc_text`` is the DBC file itself (``rtctl plant MODEL --dump-dbc`` prints it).
"""

from __future__ import annotations

import re
from typing import Sequence

from drivers.frames import FrameSet, _frame_from_message
from rtctl.errors import ConfigError
from rtctl.signals import parse_signal

BASE_ID = 0x500
MODEL_STRIDE = 0x20
FLOAT32_MAX = 3.4e38


def _ident(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", parse_signal(name).name)


def generated_dbc_text(model: str, inputs: Sequence[str], outputs: Sequence[str], period_s: float, index: int) -> str:
    """The DBC text of ``model``'s generated frames; ``index`` places its identifiers (module doc)."""
    signals = [*inputs, *outputs]
    if len(signals) > MODEL_STRIDE:
        raise ConfigError(f"plant model '{model}' has {len(signals)} signals; generated frames support {MODEL_STRIDE}")
    node = re.sub(r"[^A-Za-z0-9_]", "_", model).upper() + "_ECU"
    base = BASE_ID + MODEL_STRIDE * index
    if base + len(signals) > 0x7DF:
        raise ConfigError(f"plant model '{model}': no free identifiers left for generated frames")
    cycle_ms = period_s * 1e3
    if abs(cycle_ms - round(cycle_ms)) > 1e-9 or round(cycle_ms) < 1:
        raise ConfigError(f"plant model '{model}': generated frames need a whole-millisecond period, got {cycle_ms:g} ms")
    lines = [f'VERSION "rtctl-generated-{model}"', "", "NS_ :", "", "BS_:", "", f"BU_: RTCTL {node}", ""]
    attrs = []
    for j, s in enumerate(signals):
        fid = base + j
        ident = _ident(s)
        is_input = j < len(inputs)
        sender, receiver = ("RTCTL", node) if is_input else (node, "RTCTL")
        unit = parse_signal(s).unit
        lines += [
            f"BO_ {fid} {ident.upper()}: 6 {sender}",
            f' SG_ {ident} : 0|32@1- (1,0) [{-FLOAT32_MAX:g}|{FLOAT32_MAX:g}] "{unit}" {receiver}',
            f' SG_ counter : 32|4@1+ (1,0) [0|15] "" {receiver}',
            f' SG_ crc : 40|8@1+ (1,0) [0|255] "" {receiver}',
            "",
        ]
        attrs += [
            f'BA_ "GenMsgCycleTime" BO_ {fid} {round(cycle_ms)};',
            f'BA_ "rtctl_signal" SG_ {fid} {ident} "{s}";',
        ]
    lines += [
        f'CM_ "Generated for plant model {model}: one float32 signal per frame.";',
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;',
        'BA_DEF_ SG_ "GenSigStartValue" FLOAT -1000000000 1000000000;',
        'BA_DEF_ SG_ "GenSigTimeoutTime" FLOAT 0 65535;',
        'BA_DEF_ SG_ "rtctl_signal" STRING ;',
        'BA_DEF_DEF_ "GenMsgCycleTime" 0;',
        'BA_DEF_DEF_ "GenSigStartValue" 0;',
        'BA_DEF_DEF_ "GenSigTimeoutTime" 0;',
        'BA_DEF_DEF_ "rtctl_signal" "";',
        *attrs,
    ]
    lines += [f"SIG_VALTYPE_ {base + j} {_ident(s)} : 1;" for j, s in enumerate(signals)]
    return "\n".join(lines) + "\n"


def generated_frames(model: str, inputs: Sequence[str], outputs: Sequence[str], period_s: float, index: int):
    import cantools

    text = generated_dbc_text(model, inputs, outputs, period_s, index)
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    source = f"<generated DBC of plant model {model}>"
    return FrameSet([_frame_from_message(m, source) for m in db.messages], source=source)
