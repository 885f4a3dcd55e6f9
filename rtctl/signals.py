"""Named signals with units: ``"msd.y[mm]"`` is signal ``msd.y`` in millimetres.

Every signal that crosses a task, driver or recording boundary is named this way, so the
unit travels with the name into logs, reports and plots.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_SIGNAL_RE = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*)\[(?P<unit>[^\[\]]*)\]$")


@dataclass(frozen=True)
class Signal:
    """A signal name and its unit (``unit`` is ``"1"`` for dimensionless)."""

    name: str
    unit: str

    @property
    def full(self) -> str:
        return f"{self.name}[{self.unit}]"

    def __str__(self) -> str:  # pragma: no cover - trivial
        return self.full


def parse_signal(text: str) -> Signal:
    """Parse ``"plant.y[mm]"``; raise ``ValueError`` naming the text if it has no unit."""
    m = _SIGNAL_RE.match(text.strip())
    if not m:
        raise ValueError(
            f"signal '{text}' must be written as name[unit], e.g. 'msd.y[mm]' (use [1] if dimensionless)"
        )
    return Signal(m.group("name"), m.group("unit"))
