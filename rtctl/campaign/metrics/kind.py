"""What a campaign metric kind is (see :mod:`rtctl.campaign.metrics`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class MetricKind:
    """A ``[[metric]] kind``: its typed config, the columns it yields, how it reads a run, how
    its config is checked against the base scenario, and whether it is bit-for-bit repeatable."""

    config_cls: type
    columns: Callable[[Any, Any], list[str]]
    extract: Callable[[Any, Any], dict[str, float]]
    check: Callable[[Any, Any], None]
    deterministic: bool
    summary: str
