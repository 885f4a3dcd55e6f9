"""Engagement quality: slip derivative and jerk estimates, per-engagement metrics.

Jerk, as in the thesis (section 5.7.1), is the second derivative of the normalised slip
s = (ω_in − ω_out)/ω_in, in 1/s². The slip comes from encoder speeds (quantised, noisy), and
differentiating twice amplifies noise by ω², so both estimates low-pass the slip first with
the same Butterworth filter (order ``order``, cut-off ``cutoff_Hz``):

* :class:`SlipDifferentiator` — causal, sample by sample (the 1 ms sequencer task): the
  filtered slip y, ṡ ≈ (y_k − y_{k−1})/T, s̈ ≈ (y_k − 2y_{k−1} + y_{k−2})/T². It lags by the
  filter's group delay (≈ 30 ms at 10 Hz, 2nd order).
* :class:`WindowPolyEstimator` — least-squares polynomial over a short window of raw samples,
  value and slope at one instant: the slip and its derivative at t_switch for the slip
  initial-condition update (section 5.7.2.2), from the encoder slip without a filter transient.
* :func:`jerk_offline` — zero-phase (``scipy.signal.filtfilt`` with the same filter, i.e. the
  squared magnitude) and central differences (``numpy.gradient`` twice): no lag, for plots,
  reports and as the second computation of the online value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal as sps

from rtctl.errors import ModelError


@dataclass(frozen=True)
class JerkFilterConfig:
    cutoff_Hz: float = 10.0
    order: int = 2
    Ts_s: float = 1e-3

    def __post_init__(self):
        if not (self.Ts_s > 0 and 0 < self.cutoff_Hz < 0.5 / self.Ts_s):
            raise ModelError(f"jerk filter: need 0 < cutoff_Hz < Nyquist ({0.5 / self.Ts_s} Hz), got {self.cutoff_Hz}")
        if int(self.order) != self.order or not 1 <= self.order <= 8:
            raise ModelError(f"jerk filter: order must be an integer in 1..8, got {self.order}")

    def sos(self) -> np.ndarray:
        return sps.butter(int(self.order), self.cutoff_Hz, btype="low", fs=1.0 / self.Ts_s, output="sos")


class SlipDifferentiator:
    """Causal low-pass + first and second differences of the slip (real-time safe).

    ``reset(s)`` starts the filter at rest at slip s (no start-up transient).
    """

    def __init__(self, config: JerkFilterConfig):
        self.config = config
        self._sos = [tuple(float(v) for v in row) for row in config.sos()]
        self._Ts = float(config.Ts_s)
        self.reset(1.0)

    def reset(self, s: float) -> None:
        # steady state of each biquad for a constant input s (DC gain 1 overall)
        self._z = []
        x = float(s)
        for b0, b1, b2, a0, a1, a2 in self._sos:
            g = (b0 + b1 + b2) / (a0 + a1 + a2)
            y = g * x
            # direct form II transposed states at rest: z1 = y - b0 x, z2 = b2 x - a2 y
            z2 = b2 * x - a2 * y
            z1 = y - b0 * x
            self._z.append([z1, z2])
            x = y
        self.y = [x, x, x]  # filtered slip y_k, y_{k-1}, y_{k-2}

    def update(self, s: float) -> tuple[float, float, float]:
        """(filtered s, ṡ, s̈) after the new sample ``s``."""
        x = float(s)
        for (b0, b1, b2, a0, a1, a2), z in zip(self._sos, self._z):
            y = b0 * x + z[0]
            z[0] = b1 * x - a1 * y + z[1]
            z[1] = b2 * x - a2 * y
            x = y
        y2, y1 = self.y[1], self.y[0]
        self.y = [x, y1, y2]
        T = self._Ts
        return x, (x - y1) / T, (x - 2.0 * y1 + y2) / (T * T)


class WindowPolyEstimator:
    """Value and first derivative at one instant from a least-squares polynomial fit.

    The fit runs over the samples at offsets ``-before .. +after`` (samples, period ``Ts_s``)
    around the instant; ``delay_samples`` shifts the window later by the sensor's own delay (an
    encoder speed differenced over a window of n samples reports the speed n/2 samples late),
    so the estimate is of the signal at the instant itself. The estimate is a fixed linear
    combination of the samples (rows of the Vandermonde pseudo-inverse, computed once), so
    :meth:`estimate` is real-time safe. Against a sampled polynomial of degree <= ``order`` it
    is exact.
    """

    def __init__(self, *, before: int, after: int, order: int, Ts_s: float, delay_samples: int = 0):
        if int(before) != before or int(after) != after or before < 0 or after < 0:
            raise ModelError(f"window estimator: before/after must be integers >= 0, got {before}, {after}")
        if int(order) != order or order < 1:
            raise ModelError(f"window estimator: order must be an integer >= 1, got {order}")
        if before + after + 1 < order + 2:
            raise ModelError(f"window estimator: {before + after + 1} samples are too few for order {order} "
                             "(need order + 2: at least one degree of freedom for the noise)")
        if not (math.isfinite(Ts_s) and Ts_s > 0) or int(delay_samples) != delay_samples or delay_samples < 0:
            raise ModelError(f"window estimator: need Ts_s > 0 and delay_samples >= 0, got {Ts_s}, {delay_samples}")
        self.before, self.after, self.order = int(before), int(after), int(order)
        self.delay = int(delay_samples)
        self.Ts_s = float(Ts_s)
        x = np.arange(-self.before, self.after + 1) * self.Ts_s  # time relative to the instant
        V = np.vander(x, self.order + 1, increasing=True)  # columns 1, x, x², ...
        P = np.linalg.pinv(V)
        self._w_value = [float(v) for v in P[0]]
        self._w_slope = [float(v) for v in P[1]]

    @property
    def n_samples(self) -> int:
        return self.before + self.after + 1

    @property
    def lag_samples(self) -> int:
        """How many samples after the instant the newest sample of the window is taken."""
        return self.after + self.delay

    def estimate(self, samples) -> tuple[float, float]:
        """(value, slope per second) at the instant, from the last :attr:`n_samples` samples
        (oldest first; the newest is :attr:`lag_samples` after the instant)."""
        if len(samples) != self.n_samples:
            raise ModelError(f"window estimator: need {self.n_samples} samples, got {len(samples)}")
        return (sum(a * b for a, b in zip(self._w_value, samples)), sum(a * b for a, b in zip(self._w_slope, samples)))


def jerk_offline(t_s: np.ndarray, slip: np.ndarray, config: JerkFilterConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-phase filtered slip, its derivative and its second derivative (1/s²)."""
    s = np.asarray(slip, dtype=float)
    t = np.asarray(t_s, dtype=float)
    if s.size < 3 * (2 * config.order + 1):
        raise ModelError(f"jerk_offline: {s.size} samples are too few for the order-{config.order} filter")
    if not np.all(np.isfinite(s)):
        s = np.interp(t, t[np.isfinite(s)], s[np.isfinite(s)])  # recorded NaNs (sensor faults)
    y = sps.sosfiltfilt(config.sos(), s)
    yd = np.gradient(y, t)
    ydd = np.gradient(yd, t)
    return y, yd, ydd


@dataclass(frozen=True)
class EngagementMetrics:
    """Metrics of one engagement (times from its start)."""

    index: int
    t_start_s: float  # absolute run time of the engagement command
    engagement_time_s: float  # command -> lock-up
    slip_phase_s: float  # t_switch -> lock-up
    max_abs_jerk: float  # 1/s², zero-phase estimate over [0, lock-up + window]
    torque_peak_Nm: float
    faults: list

    def as_dict(self) -> dict:
        return {k: (v if not (isinstance(v, float) and not math.isfinite(v)) else None) for k, v in self.__dict__.items()}


def max_abs_jerk_window(t_s: np.ndarray, jerk: np.ndarray, t0: float, t1: float) -> float:
    """max |jerk| over t0 <= t <= t1 (NaN for an empty window)."""
    m = (t_s >= t0) & (t_s <= t1)
    return float(np.max(np.abs(jerk[m]))) if m.any() else math.nan
