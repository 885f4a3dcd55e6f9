"""A fixed-size latency histogram (HDR style), real-time safe to record into.

Values are rounded to whole microseconds. Below 1024 us every microsecond has its own bin
(exact); above, each octave [2^k, 2^(k+1)) us has 512 bins (relative resolution 0.2 %), up to
2^30 us. Percentiles are nearest-rank over the binned values (the bin's centre above 1024 us).
"""

from __future__ import annotations

import numpy as np

LINEAR_US = 1024
SUB_BINS = 512
OCTAVES = 20
N_BINS = LINEAR_US + OCTAVES * SUB_BINS


def bin_index(v_us: int) -> int:
    if v_us < LINEAR_US:
        return v_us
    e = v_us.bit_length() - 10  # >= 1; v >> e lies in [512, 1023]
    if e > OCTAVES:
        return N_BINS - 1
    return LINEAR_US + (e - 1) * SUB_BINS + ((v_us >> e) - SUB_BINS)


def bin_value_us(idx: np.ndarray) -> np.ndarray:
    """Representative value [us] of bins ``idx`` (exact below 1024 us, bin centre above)."""
    idx = np.asarray(idx, dtype=np.int64)
    out = idx.astype(float)
    hi = idx >= LINEAR_US
    j = idx[hi] - LINEAR_US
    e = j // SUB_BINS + 1
    sub = j % SUB_BINS + SUB_BINS
    out[hi] = (sub << e) + (1 << e) / 2.0
    return out


class LatencyHistogram:
    def __init__(self) -> None:
        self.counts = np.zeros(N_BINS, dtype=np.int64)
        self.n = 0
        self.negative = 0
        self.sum_s = 0.0
        self.max_s = 0.0
        self.min_s = float("inf")

    def add(self, latency_s: float) -> None:
        """Record one latency [s]. Real-time safe (no allocation)."""
        if latency_s < 0.0:
            self.negative += 1
            latency_s = 0.0
        v = int(latency_s * 1e6 + 0.5)
        self.counts[bin_index(v)] += 1
        self.n += 1
        self.sum_s += latency_s
        if latency_s > self.max_s:
            self.max_s = latency_s
        if latency_s < self.min_s:
            self.min_s = latency_s

    def percentile_s(self, q: float) -> float | None:
        """Nearest-rank percentile ``q`` (0..100) [s]; None when empty."""
        if self.n == 0:
            return None
        rank = max(1, int(np.ceil(q / 100.0 * self.n)))
        idx = int(np.searchsorted(np.cumsum(self.counts), rank))
        return float(bin_value_us(np.array([idx]))[0]) * 1e-6

    def summary(self) -> dict:
        return {
            "n": self.n,
            "p50_us": _us(self.percentile_s(50)),
            "p99_us": _us(self.percentile_s(99)),
            "max_us": _us(self.max_s if self.n else None),
            "mean_us": _us(self.sum_s / self.n if self.n else None),
            "negative": self.negative,
        }


def _us(v: float | None) -> float | None:
    return None if v is None else round(v * 1e6, 1)
