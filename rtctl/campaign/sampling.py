"""Values of the varied parameters: lists, grid ranges and seeded draws from named distributions.

A parameter is varied in one of three ways:

* ``values = [...]``: an explicit list (one grid axis);
* ``range = { start, stop, num }`` (``numpy.linspace``, both ends included) or
  ``range = { start, stop, step }`` (start, start + step, ... up to stop within 1e-9 step);
* ``dist = { kind = ..., ... }``: random draws (``[draws] n`` of them, reproducible from
  ``[draws] seed``), one of

  ===============  ========================  ===========================================
  kind             keys                      draw from a unit sample u in (0, 1)
  ===============  ========================  ===========================================
  ``uniform``      low, high                 low + u (high - low)
  ``loguniform``   low, high (> 0)           exp(ln low + u (ln high - ln low))
  ``normal``       mean, std [, low, high]   scipy.stats.norm.ppf / truncnorm.ppf (cut)
  ``integers``     low, high (inclusive)     low + floor(u (high - low + 1))
  ``choice``       values                    values[floor(u n)]
  ===============  ========================  ===========================================

Unit samples: ``method = "random"`` gives every parameter its own numpy PCG64 stream seeded
by ``SeedSequence([seed, crc32(path)])`` (adding a parameter leaves the other parameters'
draws unchanged); ``method = "lhs"`` is a Latin hypercube over all drawn parameters
(``scipy.stats.qmc.LatinHypercube`` seeded from ``seed``), each column then mapped as above.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["RangeSpec", "DistSpec", "DrawsSpec", "range_values", "draw_values", "DIST_KINDS"]

# kind -> (required keys, optional keys)
DIST_KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "uniform": (("low", "high"), ()),
    "loguniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ("low", "high")),
    "integers": (("low", "high"), ()),
    "choice": (("values",), ()),
}


@dataclass(frozen=True)
class RangeSpec:
    start: float
    stop: float
    num: int | None = None
    step: float | None = None

    def __post_init__(self):
        if (self.num is None) == (self.step is None):
            raise ValueError("a range needs exactly one of num (points, ends included) or step")
        if not (math.isfinite(self.start) and math.isfinite(self.stop)):
            raise ValueError(f"range start/stop must be finite, got {self.start}, {self.stop}")
        if self.num is not None and self.num < 1:
            raise ValueError(f"empty range: num = {self.num} (need at least 1 point)")
        if self.step is not None:
            if not (math.isfinite(self.step) and self.step != 0.0):
                raise ValueError(f"empty range: step = {self.step}")
            if (self.stop - self.start) * self.step < 0:
                raise ValueError(f"empty range: from {self.start} to {self.stop} with step {self.step} holds no value")
        if self.num is not None and self.num > 1 and self.start == self.stop:
            raise ValueError(f"range start = stop = {self.start} with num = {self.num} repeats one value (use values = [{self.start}])")


def range_values(r: RangeSpec) -> list[float]:
    if r.num is not None:
        return [float(v) for v in np.linspace(r.start, r.stop, r.num)]
    n = int(math.floor((r.stop - r.start) / r.step + 1e-9)) + 1
    return [float(r.start + i * r.step) for i in range(n)]


@dataclass(frozen=True)
class DistSpec:
    kind: str
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    values: list[Any] = field(default_factory=list)

    def __post_init__(self):
        if self.kind not in DIST_KINDS:
            raise ValueError(f"unknown distribution kind '{self.kind}' (known: {', '.join(DIST_KINDS)})")
        required, optional = DIST_KINDS[self.kind]
        given = {k for k in ("low", "high", "mean", "std") if getattr(self, k) is not None} | ({"values"} if self.values else set())
        missing = [k for k in required if k not in given]
        if missing:
            raise ValueError(f"distribution '{self.kind}' needs {', '.join(required)}; missing {missing[0]}")
        extra = sorted(given - set(required) - set(optional))
        if extra:
            raise ValueError(f"distribution '{self.kind}' takes {', '.join(required + optional)}; not {extra[0]}")
        for k in ("low", "high", "mean", "std"):
            v = getattr(self, k)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"distribution '{self.kind}': {k} must be finite, got {v}")
        lo, hi = self.low, self.high
        if self.kind in ("uniform", "loguniform", "integers") and not lo < hi:
            raise ValueError(f"empty range: distribution '{self.kind}' needs low < high, got low = {lo}, high = {hi}")
        if self.kind == "loguniform" and lo <= 0:
            raise ValueError(f"distribution 'loguniform' needs low > 0, got {lo}")
        if self.kind == "integers" and (lo != int(lo) or hi != int(hi)):
            raise ValueError(f"distribution 'integers' needs integer low/high, got {lo}, {hi}")
        if self.kind == "normal":
            if not self.std > 0:
                raise ValueError(f"distribution 'normal' needs std > 0, got {self.std}")
            if lo is not None and hi is not None and not lo < hi:
                raise ValueError(f"empty range: truncated normal needs low < high, got {lo}, {hi}")

    def from_unit(self, u: np.ndarray) -> list[Any]:
        """Map unit samples u in [0, 1) to values (the table in the module docstring)."""
        u = np.asarray(u, dtype=float)
        k = self.kind
        if k == "uniform":
            x = self.low + u * (self.high - self.low)
        elif k == "loguniform":
            x = np.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        elif k == "normal":
            from scipy import stats

            uc = np.clip(u, 1e-16, 1.0 - 1e-16)
            if self.low is None and self.high is None:
                x = stats.norm.ppf(uc, loc=self.mean, scale=self.std)
            else:
                a = -np.inf if self.low is None else (self.low - self.mean) / self.std
                b = np.inf if self.high is None else (self.high - self.mean) / self.std
                x = stats.truncnorm.ppf(uc, a, b, loc=self.mean, scale=self.std)
        elif k == "integers":
            lo, hi = int(self.low), int(self.high)
            return [int(min(lo + math.floor(v * (hi - lo + 1)), hi)) for v in u]
        else:  # choice
            n = len(self.values)
            return [self.values[min(int(math.floor(v * n)), n - 1)] for v in u]
        return [float(v) for v in x]


@dataclass(frozen=True)
class DrawsSpec:
    n: int
    seed: int | None = None
    method: str = "random"

    def __post_init__(self):
        if self.n < 1:
            raise ValueError(f"draws.n must be >= 1, got {self.n}")
        if self.method not in ("random", "lhs"):
            raise ValueError(f"draws.method must be 'random' or 'lhs', got {self.method!r}")
        if self.seed is not None and self.seed < 0:
            raise ValueError(f"draws.seed must be >= 0, got {self.seed}")


def _path_stream(seed: int, path: str) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, zlib.crc32(path.encode())])))


def draw_values(draws: DrawsSpec, dists: list[tuple[str, DistSpec]]) -> list[list[Any]]:
    """``draws.n`` rows, one value per ``(path, dist)`` in ``dists`` (order kept)."""
    if draws.seed is None:
        raise ValueError("random draws need a seed")
    if not dists:
        return [[] for _ in range(draws.n)]
    if draws.method == "lhs":
        from scipy.stats import qmc

        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([draws.seed])))
        unit = qmc.LatinHypercube(d=len(dists), seed=rng).random(draws.n)
        cols = [d.from_unit(unit[:, j]) for j, (_, d) in enumerate(dists)]
    else:
        cols = [d.from_unit(_path_stream(draws.seed, p).random(draws.n)) for p, d in dists]
    return [list(row) for row in zip(*cols)]
