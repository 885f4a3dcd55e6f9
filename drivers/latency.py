"""A fixed-size latency histogram (HDR style), real-time safe to record into.

Values are rounded to whole microseconds. Below 1024 us every microsecond has its own bin
(exact); above, each octave [2^k, 2^(k+1)) us has ``sub_bins`` bins (512: relative resolution
0.2 %; the per-hop histograms use 64, 1.6 %), up to 2^30 us. Percentiles are nearest-rank over
the binned values (the bin's centre above 1024 us). Counts live in a Python list: an ``add`` is
a few hundred ns, no numpy scalar boxing on the hot path.
"""

from __future__ import annotations

import numpy as np

LINEAR_US = 1024
SUB_BINS = 512
OCTAVES = 20
N_BINS = LINEAR_US + OCTAVES * SUB_BINS


def bin_index(v_us: int, sub_bins: int = SUB_BINS) -> int:
    if v_us < LINEAR_US:
        return v_us
    shift = sub_bins.bit_length() - 1  # log2(sub_bins)
    e = v_us.bit_length() - 1 - shift  # v >> e lies in [sub_bins, 2 sub_bins)
    if e > OCTAVES + (9 - shift):
        return LINEAR_US + OCTAVES * sub_bins - 1
    k = v_us.bit_length() - 11  # octave above 1024 us (0 = [1024, 2048))
    if k >= OCTAVES:
        return LINEAR_US + OCTAVES * sub_bins - 1
    return LINEAR_US + k * sub_bins + ((v_us >> e) - sub_bins)


def bin_value_us(idx: np.ndarray, sub_bins: int = SUB_BINS) -> np.ndarray:
    """Representative value [us] of bins ``idx`` (exact below 1024 us, bin centre above)."""
    idx = np.asarray(idx, dtype=np.int64)
    out = idx.astype(float)
    hi = idx >= LINEAR_US
    shift = sub_bins.bit_length() - 1
    j = idx[hi] - LINEAR_US
    k = j // sub_bins  # octave above 1024 us
    e = k + 10 - shift
    sub = j % sub_bins + sub_bins
    out[hi] = sub * (2.0 ** e) + (2.0 ** e) / 2.0
    return out


class LatencyHistogram:
    def __init__(self, sub_bins: int = SUB_BINS) -> None:
        if sub_bins & (sub_bins - 1) or not 1 <= sub_bins <= 1024:
            raise ValueError(f"sub_bins must be a power of two in 1..1024, got {sub_bins}")
        self.sub_bins = sub_bins
        self.counts = [0] * (LINEAR_US + OCTAVES * sub_bins)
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
        self.counts[v if v < LINEAR_US else bin_index(v, self.sub_bins)] += 1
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
        return float(bin_value_us(np.array([idx]), self.sub_bins)[0]) * 1e-6

    def count_at_least_s(self, threshold_s: float) -> int:
        """Number of recorded values in bins at or above ``threshold_s``'s bin."""
        v = int(max(threshold_s, 0.0) * 1e6 + 0.5)
        i = v if v < LINEAR_US else bin_index(v, self.sub_bins)
        return int(sum(self.counts[i:]))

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
