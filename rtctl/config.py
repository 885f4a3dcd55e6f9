"""Typed configuration from TOML tables: unknown keys and wrong types are errors that name
the key and the file (``ConfigError``), never silently ignored.

A config section is a frozen dataclass; ``parse_section(cls, table, file=..., key=...)``
checks every key against the dataclass fields and their annotated types.
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Mapping

from rtctl.errors import ConfigError


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _coerce(value: Any, tp, file: str, key: str):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, file, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"expected {' or '.join(_type_name(a) for a in args if a is not type(None))}, got {value!r}", file=file, key=key)
    if tp is Any:
        return value
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(f"expected a list, got {type(value).__name__} {value!r}", file=file, key=key)
        inner = args[0] if args else Any
        items = [_coerce(v, inner, file, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"expected a table, got {type(value).__name__}", file=file, key=key)
        return dict(value)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"expected a table, got {type(value).__name__} {value!r}", file=file, key=key)
        return parse_section(tp, value, file=file, key=key)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            choices = ", ".join(repr(m.value) for m in tp)
            raise ConfigError(f"must be one of {choices}, got {value!r}", file=file, key=key) from None
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"expected a number, got {type(value).__name__} {value!r}", file=file, key=key)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"expected an integer, got {type(value).__name__} {value!r}", file=file, key=key)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"expected true or false, got {value!r}", file=file, key=key)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {type(value).__name__} {value!r}", file=file, key=key)
        return value
    raise TypeError(f"unsupported config type {tp} for key {key}")


def parse_section(cls, table: Mapping[str, Any], *, file: str, key: str = ""):
    """Build dataclass ``cls`` from ``table``; ConfigError names unknown/missing/mistyped keys."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{key}." if key else ""
    unknown = [k for k in table if k not in fields]
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(f"unknown key (known keys here: {known})", file=file, key=f"{prefix}{unknown[0]}")
    kwargs = {}
    for name, f in fields.items():
        if name in table:
            kwargs[name] = _coerce(table[name], hints[name], file, f"{prefix}{name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError("required key is missing", file=file, key=f"{prefix}{name}")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if exc.file is None and exc.key in fields:  # the class's own check naming one of its keys
            raise ConfigError(exc.message, file=file, key=f"{prefix}{exc.key}") from None
        raise
    except ValueError as exc:  # model/parameter validation inside the dataclass
        raise ConfigError(str(exc), file=file, key=key or cls.__name__) from None


def read_toml(path: str | Path, what: str) -> tuple[dict, str]:
    """Parse a TOML file; ConfigError naming the file if it is missing or not valid TOML."""
    path = Path(path)
    file = str(path)
    if not path.is_file():
        raise ConfigError(f"{what} file not found", file=file)
    try:
        return tomllib.loads(path.read_text()), file
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=file) from None
