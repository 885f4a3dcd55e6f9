"""Checks of numeric configuration fields shared by the controller configs (ModelError names the field)."""

from __future__ import annotations

import math

from rtctl.control.linear.epsac import Horizons
from rtctl.errors import ModelError


def require_finite(cfg, names: tuple[str, ...], *, strict: bool) -> None:
    """Each ``cfg.<name>`` is a finite number, > 0 (``strict``) or >= 0."""
    for k in names:
        v = getattr(cfg, k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (v <= 0 if strict else v < 0):
            raise ModelError(f"{k} must be a finite number {'>' if strict else '>='} 0, got {v!r}")


def require_int(cfg, name: str, minimum: int) -> None:
    """``cfg.<name>`` is an integer >= ``minimum``."""
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v or v < minimum:
        raise ModelError(f"{name} must be an integer >= {minimum}, got {v!r}")


def require_lam_up(lam_up: float) -> None:
    """The penalty growth factor of the cost guard (theorem 5.2.1 / 6.2.1) is finite and > 1."""
    if not (math.isfinite(lam_up) and lam_up > 1):
        raise ModelError(f"lam_up must be a finite number > 1, got {lam_up}")


def require_plantwide_nepsac(cfg, finite: tuple[str, ...], ints: tuple[tuple[str, int], ...]) -> None:
    """The checks the CNMPC and DNMPC configs share: ``horizons`` a Horizons, ``finite`` fields > 0,
    ``cost_rtol`` >= 0, ``lam_up`` > 1, ``lam_retries`` >= 0, each ``(name, minimum)`` of ``ints``,
    and the reference filter pole ``ref_alpha`` in [0, 1)."""
    if not isinstance(cfg.horizons, Horizons):
        raise ModelError(f"horizons must be a Horizons(N1, N2, Nu), got {cfg.horizons!r}")
    require_finite(cfg, finite, strict=True)
    require_finite(cfg, ("cost_rtol",), strict=False)
    require_lam_up(cfg.lam_up)
    require_int(cfg, "lam_retries", 0)
    for name, minimum in ints:
        require_int(cfg, name, minimum)
    if not 0.0 <= cfg.ref_alpha < 1.0:
        raise ModelError(f"ref_alpha must be in [0, 1), got {cfg.ref_alpha}")
