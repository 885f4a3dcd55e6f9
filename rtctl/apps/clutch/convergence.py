"""When has a learning loop converged? One criterion for the two-level learner and the
learning baselines of appendix B.

A parameter has settled at engagement k when its change from engagement j to j+1 is below
``fraction`` (2 %) of its physical range (the learner's bounds, high − low) for every j in
k .. k + ``sustain`` − 1 (5 engagements). A learning run has converged after the first
engagement count k at which every parameter has settled and stays settled for the rest of the
run. A criterion relative to the value would fail for a parameter near zero (ṡ_init); one
relative to the range does not.

``engagements_to_converge(history, ranges)`` returns that k (the number of engagements the
learner needed: the parameters of engagement k + 1 onwards are settled), 0 when the initial
parameters already satisfy it, or None when the run does not converge (or is too short to
show ``sustain`` settled changes after k).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

from rtctl.errors import ModelError

FRACTION = 0.02
SUSTAIN = 5


def settled_changes(history: Sequence[Mapping[str, float]], ranges: Mapping[str, tuple[float, float]],
                    fraction: float = FRACTION) -> list[bool]:
    """ok[j]: every parameter changed by less than ``fraction`` of its range from j to j + 1."""
    if not 0 < fraction < 1:
        raise ModelError(f"convergence: fraction must be in (0, 1), got {fraction}")
    for name, (lo, hi) in ranges.items():
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ModelError(f"convergence: parameter {name} needs a finite range low < high, got [{lo}, {hi}]")
    out = []
    for a, b in zip(history[:-1], history[1:]):
        out.append(all(abs(b[n] - a[n]) < fraction * (hi - lo) for n, (lo, hi) in ranges.items()))
    return out


def engagements_to_converge(history: Sequence[Mapping[str, float]], ranges: Mapping[str, tuple[float, float]],
                            fraction: float = FRACTION, sustain: int = SUSTAIN) -> int | None:
    """The first k after which all later changes are settled, with at least ``sustain`` of them."""
    if int(sustain) != sustain or sustain < 1:
        raise ModelError(f"convergence: sustain must be an integer >= 1, got {sustain}")
    ok = settled_changes(history, ranges, fraction)
    for k in range(len(ok) - sustain + 1):
        if all(ok[k:]):
            return k
    return None


def parameters_on_clamp(history: Sequence[Mapping[str, float]], ranges: Mapping[str, tuple[float, float]],
                        after: int | None, fraction: float = FRACTION) -> list[str] | None:
    """Names of the parameters that rest on a bound (within ``fraction``/10 of the range) in any
    engagement from ``after`` on (None when the run never converged: there is no "after")."""
    if after is None:
        return None
    out = []
    for name, (lo, hi) in ranges.items():
        tol = fraction / 10.0 * (hi - lo)
        if any(h[name] <= lo + tol or h[name] >= hi - tol for h in history[after:]):
            out.append(name)
    return out
