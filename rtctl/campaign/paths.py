"""Parameter paths: which key of a scenario a campaign parameter sets.

Syntax (dotted, like TOML keys; plants and tasks are addressed by their ``name``)::

    scenario.<key>                      scenario.duration_s
    plant.<plant name>.<key>...         plant.msd.params.m_kg
                                        plant.msd.held_inputs."msd.n[mm]"   (quoted key)
                                        plant.msd.sensor_faults[0].t_s      (list index)
    task.<task name>.<key>...           task.epsac.lam, task.epsac.horizons.N2,
                                        task.setpoint.values[1]

A segment is a bare key (letters, digits, ``_``, ``-``) or a double-quoted key, followed by
any number of ``[i]`` list indices. A path is checked against the scenario's typed sections
before any case runs: every key must be a field of its section (or a key of a free table
such as ``params`` / ``held_inputs``), every named plant/task must exist and an index must
address an existing list element. The value itself is checked by the ordinary scenario
validation once it is put in place (``rtctl.campaign.spec``). ``scenario.clock`` and
``scenario.output_dir`` belong to the campaign (cases run on the simulated clock and write
into the campaign's directory) and ``name`` / ``type`` keys would change what a path
addresses, so none of them can be set.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import types
import typing
from dataclasses import dataclass
from typing import Any

from rtctl.rig.scenario import PlantSection, ScenarioSection
from rtctl.tasklib import TASK_TYPES

__all__ = ["ParamPath", "parse_path", "resolve_path", "set_value", "with_values", "get_value", "format_path"]

_SEGMENT = re.compile(r'(?:(?P<bare>[A-Za-z0-9_-]+)|"(?P<quoted>[^"]*)")(?P<idx>(?:\[\d+\])*)')
_INDEX = re.compile(r"\[(\d+)\]")

RESERVED = {
    ("scenario", "clock"): "campaign cases always run on the simulated clock",
    ("scenario", "output_dir"): "case run directories live in the campaign's output directory",
    ("plant", "name"): "a plant's name is what paths address it by",
    ("task", "name"): "a task's name is what paths address it by",
    ("task", "type"): "a task's type decides which keys it has; vary a scenario file instead",
}


@dataclass(frozen=True)
class ParamPath:
    """A checked path: ``text`` as written, ``address`` the keys/indices in the scenario data."""

    text: str
    address: tuple[str | int, ...]


def parse_path(text: str) -> list[str | int]:
    """Split ``text`` into keys (str) and list indices (int); ValueError on bad syntax."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("a parameter path must be a non-empty string such as 'plant.msd.params.m_kg'")
    parts: list[str | int] = []
    pos = 0
    while True:
        m = _SEGMENT.match(text, pos)
        if not m or m.end() == pos:
            raise ValueError(f"bad parameter path '{text}' at character {pos + 1}: expected a key (letters, digits, _ or -, or \"quoted\")")
        key = m.group("bare") if m.group("bare") is not None else m.group("quoted")
        if key == "":
            raise ValueError(f"bad parameter path '{text}': empty quoted key")
        parts.append(key)
        parts.extend(int(i) for i in _INDEX.findall(m.group("idx")))
        pos = m.end()
        if pos == len(text):
            return parts
        if text[pos] != ".":
            raise ValueError(f"bad parameter path '{text}' at character {pos + 1}: expected '.' between keys")
        pos += 1


def format_path(parts: list[str | int]) -> str:
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            seg = p if re.fullmatch(r"[A-Za-z0-9_-]+", p) else f'"{p}"'
            out += ("." if out else "") + seg
    return out


def _unwrap(tp):
    """Strip Optional[...] (``X | None``); return the remaining type."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _fields(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def _entry_index(raw: dict, section: str, name: str, text: str) -> int:
    entries = raw.get(section, [])
    names = [e.get("name") for e in entries if isinstance(e, dict)]
    for i, e in enumerate(entries):
        if isinstance(e, dict) and e.get("name") == name:
            return i
    known = ", ".join(repr(n) for n in names) or "none"
    raise ValueError(f"unknown parameter path '{text}': the scenario has no {section} named '{name}' ({section}s: {known})")


def resolve_path(text: str, raw: dict) -> ParamPath:
    """Check ``text`` against the raw scenario data ``raw`` (as read from its TOML file)."""
    parts = parse_path(text)
    root = parts[0]
    if root == "scenario":
        cls, rest, address = ScenarioSection, parts[1:], ["scenario"]
        value: Any = raw.get("scenario", {})
        section = "scenario"
    elif root in ("plant", "task"):
        if len(parts) < 3 or not isinstance(parts[1], str):
            raise ValueError(f"unknown parameter path '{text}': write {root}.<{root} name>.<key>, e.g. "
                             + ("'plant.msd.params.m_kg'" if root == "plant" else "'task.epsac.lam'"))
        i = _entry_index(raw, root, parts[1], text)
        entry = raw[root][i]
        if root == "plant":
            cls = PlantSection
        else:
            ttype = entry.get("type")
            if ttype not in TASK_TYPES:
                raise ValueError(f"unknown parameter path '{text}': task '{parts[1]}' has an unknown type {ttype!r}")
            cls = TASK_TYPES[ttype].config_cls
        rest, address, value, section = parts[2:], [root, i], entry, root
    else:
        raise ValueError(f"unknown parameter path '{text}': it must start with 'scenario.', 'plant.<name>.' or 'task.<name>.'")
    if not rest or not isinstance(rest[0], str):
        raise ValueError(f"unknown parameter path '{text}': name a key after '{format_path(parts[: len(parts) - len(rest)])}'")
    why = RESERVED.get((section, rest[0]))
    if why:
        raise ValueError(f"parameter path '{text}' cannot be varied: {why}")
    tp: Any = cls
    walked = parts[: len(parts) - len(rest)]
    for seg in rest:
        tp = _unwrap(tp)
        here = format_path(walked)
        if dataclasses.is_dataclass(tp):
            if not isinstance(seg, str):
                raise ValueError(f"unknown parameter path '{text}': '{here}' is a table, not a list (no [{seg}])")
            fields = _fields(tp)
            if seg not in fields:
                raise ValueError(f"unknown parameter path '{text}': '{here}' has no key '{seg}' (keys: {', '.join(sorted(fields))})")
            tp = fields[seg]
            value = value.get(seg) if isinstance(value, dict) else None
        elif typing.get_origin(tp) is dict or tp is dict:
            if not isinstance(seg, str):
                raise ValueError(f"unknown parameter path '{text}': '{here}' is a table, not a list (no [{seg}])")
            args = typing.get_args(tp)
            tp = args[1] if len(args) == 2 else Any
            value = value.get(seg) if isinstance(value, dict) else None
        elif typing.get_origin(tp) in (list, tuple):
            if not isinstance(seg, int):
                raise ValueError(f"unknown parameter path '{text}': '{here}' is a list; address an element as {here}[i]")
            n = len(value) if isinstance(value, list) else 0
            if seg >= n:
                raise ValueError(f"unknown parameter path '{text}': '{here}' has {n} element(s) in the scenario, no [{seg}]")
            args = typing.get_args(tp)
            tp = args[0] if args else Any
            value = value[seg]
        elif tp is Any:
            if isinstance(value, dict) and isinstance(seg, str):
                value = value.get(seg)
            elif isinstance(value, list) and isinstance(seg, int) and seg < len(value):
                value = value[seg]
            else:
                raise ValueError(f"unknown parameter path '{text}': '{here}' holds {type(value).__name__}, no '{format_path([seg])}'")
        else:
            raise ValueError(f"unknown parameter path '{text}': '{here}' is a single value ({getattr(tp, '__name__', tp)}), it has no keys")
        walked.append(seg)
        address.append(seg)
    return ParamPath(text, tuple(address))


def get_value(raw: dict, path: ParamPath, default: Any = None) -> Any:
    """The value at ``path`` in ``raw`` (``default`` where the file leaves it out)."""
    node: Any = raw
    for seg in path.address:
        if isinstance(seg, int):
            if not isinstance(node, list) or seg >= len(node):
                return default
            node = node[seg]
        else:
            if not isinstance(node, dict) or seg not in node:
                return default
            node = node[seg]
    return node


def with_values(raw: dict, values: list[tuple[ParamPath, Any]]) -> dict:
    """A deep copy of ``raw`` with every ``(path, value)`` put in place, in order."""
    out = copy.deepcopy(raw)
    for path, value in values:
        set_value(out, path, value)
    return out


def set_value(raw: dict, path: ParamPath, value: Any) -> None:
    """Put ``value`` at ``path`` in ``raw`` (in place; missing tables are created)."""
    node: Any = raw
    addr = path.address
    for seg, nxt in zip(addr[:-1], addr[1:]):
        if isinstance(seg, int):
            node = node[seg]
        else:
            if seg not in node or node[seg] is None:
                node[seg] = [] if isinstance(nxt, int) else {}
            node = node[seg]
    node[addr[-1]] = copy.deepcopy(value)
