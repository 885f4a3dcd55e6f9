"""The code version a campaign case is addressed by: a hash of the source that runs it.

``code_version()`` hashes every ``.py``, ``.toml`` and ``.dbc`` file of the ``rtctl``,
``plants`` and ``drivers`` packages (paths and contents, sorted; campaign files excluded,
they are inputs, not code), so an edit to any module, plant or embedded scenario changes
the address of every case and ``--resume`` re-runs them, while a re-checkout of the same
code does not. Workers compute it too: a worker running other code is refused.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

PACKAGES = ("rtctl", "plants", "drivers")
SUFFIXES = (".py", ".toml", ".dbc")
EXCLUDED_DIRS = ("__pycache__", "campaigns")


def source_root() -> Path:
    import rtctl

    return Path(rtctl.__file__).resolve().parent.parent


def code_version() -> str:
    """``rtctl <version>+<first 12 hex of the source hash>``."""
    import rtctl

    root = source_root()
    h = hashlib.sha256()
    for pkg in PACKAGES:
        base = root / pkg
        files = sorted(p for p in base.rglob("*") if p.suffix in SUFFIXES and p.is_file()
                       and not any(part in EXCLUDED_DIRS for part in p.relative_to(base).parts[:-1]))
        for p in files:
            h.update(str(p.relative_to(root)).encode() + b"\0")
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return f"rtctl {getattr(rtctl, '__version__', '0')}+{h.hexdigest()[:12]}"
