"""Drag and contact cues of the wet clutch from the input shaft's speed (thesis 5.7.2.1).

Laws (5.23) and (5.24) learn from two instants "estimated by observing the speed changes of
the in- and output shafts": when the drag torque reaches a threshold (the piston close to the
plates) and when the piston touches the plates. Two properties matter for learning:

* **independent of the load.** The output shaft's speed change is the clutch torque divided
  by the output inertia, so a cue on the slip (or its rate) fires later at 28.6 kg m² than at
  8.4 kg m² for the same torque. The input shaft is held at its set-point by the bench drive's
  PI speed loop; the clutch torque it carries follows from the input speed alone::

      T_c = T_motor − J_in ω̇_in,     T_motor = k_p e + (k_p / T_i) ∫ e dt,   e = ω_base − ω_in

  (:class:`InputTorqueEstimator`; ω_base is the speed level before the command, ω̇_in a
  least-squares slope through the last 2n+1 samples). The estimate involves the drive's
  speed-loop gains and the input-side inertia (bench data, fixed), never the output inertia.
* **independent of how fast the torque builds up (p_low).** At contact the chamber's
  compliance drops to the plate pack's, the chamber pressure jumps towards the line pressure
  and the friction torque rises from the drag level within a millisecond or two, then follows
  the line pressure: fast at a high p_low, slowly at p_low near the contact pressure. A fixed
  torque threshold (the former 4 rpm input-speed dip, ≈ 400 N m) is reached late when the
  build-up is slow. :class:`OnsetDetector` confirms contact with a high threshold ``high_Nm``
  (above any drag) and then dates it back to the last sample at which the averaged torque was
  still at or below ``low_Nm`` (the drag level at contact): the onset of the rise, not the
  crossing of a level.

* **the contact that starts the slip phase (``rearm``).** With hot oil a pulse a little too
  long makes the piston touch the plates in the dip (the chamber pressure overshoots the
  contact pressure for a few ms as the reference falls), back off as the pressure settles at
  the dip's 2.5 bar, and touch again in the rise, where p_low builds the pressure up. The
  first touch is p_wid's doing; the contact the slip phase starts from is the second. With
  ``rearm`` a confirmed contact whose torque falls back to the drag level (the contact average
  at or below ``low_Nm``) is *released*: the cue re-arms and reports the next onset, and counts
  the release (``releases``; the first touch stays in ``t_first_contact``). The sequencer feeds
  the cue through the fill phase only, so a contact confirmed by t_switch is final.

The drag cue is the same torque estimate, averaged longer, reaching ``drag_Nm``; the drag at
contact scales with the oil viscosity (≈ 150 N m at 40 °C, ≈ 55 N m at 70 °C on the
simulated bench), so with hot oil the threshold is reached only at contact and the cue
coincides with it.

Both classes are sample by sample and real-time safe (fixed-size rings, no allocation).
Their bias and spread against the plant's true contact are measured by
tests/test_clutch_cues.py and reported by ``tools/clutch_cue_validation.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.errors import ModelError

RPM = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class InputTorqueConfig:
    """The bench drive's speed loop and input inertia (bench data) and the estimator's window."""

    kp_Nm_s_per_rad: float = 600.0
    ti_s: float = 0.05
    J_in_kgm2: float = 3.0
    slope_half_window: int = 4  # ω̇_in: LS slope through 2n+1 samples
    Ts_s: float = 1e-3

    def __post_init__(self):
        for k in ("kp_Nm_s_per_rad", "ti_s", "J_in_kgm2", "Ts_s"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ModelError(f"input torque estimator: {k} must be > 0, got {v!r}")
        if int(self.slope_half_window) != self.slope_half_window or self.slope_half_window < 1:
            raise ModelError(f"input torque estimator: slope_half_window must be an integer >= 1, got {self.slope_half_window}")


class InputTorqueEstimator:
    """Clutch torque from the input speed (see the module docstring); one sample per call.

    ``update(w_in_rpm)`` returns the estimate for the window's centre (n samples back); the
    estimate is 0 while fewer than 2n+1 samples have come since :meth:`reset`.
    """

    def __init__(self, config: InputTorqueConfig):
        self.cfg = config
        n = int(config.slope_half_window)
        self.n = n
        den = sum(k * k for k in range(-n, n + 1))
        self._w = [k / den / config.Ts_s for k in range(-n, n + 1)]  # oldest first
        self._ki = config.kp_Nm_s_per_rad / config.ti_s
        self.reset(800.0)

    def reset(self, w_base_rpm: float) -> None:
        m = 2 * self.n + 1
        self.base = float(w_base_rpm) * RPM
        self._ring = [self.base] * m  # speeds [rad/s], oldest first after rotation by _j
        self._tm = [0.0] * m  # motor torque per sample
        self._j = 0
        self._count = 0
        self._integ = 0.0

    def update(self, w_in_rpm: float) -> float:
        cfg = self.cfg
        w = float(w_in_rpm) * RPM
        e = self.base - w
        self._integ += cfg.Ts_s * self._ki * e
        m = len(self._ring)
        self._ring[self._j] = w
        self._tm[self._j] = cfg.kp_Nm_s_per_rad * e + self._integ
        self._j = (self._j + 1) % m
        self._count += 1
        if self._count < m:
            return 0.0
        j = self._j  # the oldest sample
        slope = 0.0
        for i in range(m):
            slope += self._w[i] * self._ring[(j + i) % m]
        t_motor = self._tm[(j + self.n) % m]  # at the window's centre
        return t_motor - cfg.J_in_kgm2 * slope


class MovingAverage:
    """Mean of the last n values (running sum over a ring)."""

    def __init__(self, n: int):
        if int(n) != n or n < 1:
            raise ModelError(f"moving average: n must be an integer >= 1, got {n}")
        self.n = int(n)
        self.reset()

    def reset(self) -> None:
        self._ring = [0.0] * self.n
        self._j = 0
        self._sum = 0.0

    def update(self, x: float) -> float:
        self._sum += x - self._ring[self._j]
        self._ring[self._j] = x
        self._j = (self._j + 1) % self.n
        return self._sum / self.n


@dataclass(frozen=True)
class CueConfig:
    """Thresholds and averaging of the drag and contact cues, and their lags.

    ``onset_lag_ms``: the lag of a sharp onset through the estimator — an onset enters the
    slope's window at its newest sample, so only the speed sensors' own delay remains.
    The drag cue's lag: the sensors' delay plus the drag average's centroid ((n_drag − 1)/2).
    Both lags are checked against the plant's ground truth (tests/test_clutch_cues.py).
    """

    high_Nm: float = 300.0  # confirms contact: above any drag (≈ 150 N m at contact, 40 °C)
    low_Nm: float = 150.0  # dates it: the last sample at or below the drag level at contact
    contact_avg: int = 5  # samples averaged for the contact cue
    drag_Nm: float = 60.0  # the drag threshold of law (5.23)
    drag_avg: int = 15  # samples averaged for the drag cue
    history: int = 250  # samples kept to date the onset back (≥ the slowest build-up)
    speed_delay_ms: float = 2.0
    Ts_s: float = 1e-3
    rearm: bool = False  # a contact released back to the drag level re-arms the cue (module docstring)

    def __post_init__(self):
        if not isinstance(self.rearm, bool):
            raise ModelError(f"contact cue: rearm must be true or false, got {self.rearm!r}")
        if not 0 < self.low_Nm < self.high_Nm:
            raise ModelError(f"contact cue: need 0 < low_Nm < high_Nm, got {self.low_Nm}, {self.high_Nm}")
        if not self.drag_Nm > 0:
            raise ModelError(f"drag cue: drag_Nm must be > 0, got {self.drag_Nm}")
        for k in ("contact_avg", "drag_avg", "history"):
            v = getattr(self, k)
            if int(v) != v or v < 1:
                raise ModelError(f"cues: {k} must be an integer >= 1, got {v}")
        if not self.speed_delay_ms >= 0 or not self.Ts_s > 0:
            raise ModelError("cues: need speed_delay_ms >= 0 and Ts_s > 0")


class TorqueCues:
    """Drag and contact instants of one engagement from the input speed, sample by sample.

    ``reset(w_base_rpm)`` at the command; ``update(t_s, w_in_rpm)`` every sample (t from the
    command). ``t_drag`` / ``t_contact`` become finite when detected (s from the command). With
    ``rearm``, ``t_contact`` returns to NaN when the contact is released (see the module
    docstring); ``t_first_contact`` keeps the first confirmed onset and ``releases`` counts.
    """

    def __init__(self, torque: InputTorqueConfig, cues: CueConfig):
        self.est = InputTorqueEstimator(torque)
        self.cfg = cues
        self._avg_c = MovingAverage(cues.contact_avg)
        self._avg_d = MovingAverage(cues.drag_avg)
        self.onset_lag_s = cues.speed_delay_ms * 1e-3
        self.drag_lag_s = cues.speed_delay_ms * 1e-3 + (cues.drag_avg - 1) / 2.0 * cues.Ts_s
        self.reset(800.0)

    def reset(self, w_base_rpm: float, releasable_from_s: float = 0.0) -> None:
        """A new engagement; with ``rearm``, only a contact whose onset is at or after
        ``releasable_from_s`` (s from the command) can be released."""
        self.releasable_from_s = float(releasable_from_s)
        self.est.reset(w_base_rpm)
        self._avg_c.reset()
        self._avg_d.reset()
        self._hist = [0.0] * self.cfg.history
        self._k = 0
        self._k_low = -1  # last sample with the contact average at or below low_Nm
        self.t_drag = math.nan
        self.t_contact = math.nan
        self.t_first_contact = math.nan
        self.releases = 0
        self.torque = 0.0

    def update(self, t_s: float, w_in_rpm: float) -> None:
        cfg = self.cfg
        T = self.est.update(w_in_rpm)
        self.torque = T
        warm = self.est._count >= 2 * self.est.n + 1
        tc = self._avg_c.update(T)
        td = self._avg_d.update(T)
        k = self._k
        self._k += 1
        if not warm:
            self._k_low = k
            return
        if tc <= cfg.low_Nm:
            self._k_low = k
            if cfg.rearm and self.t_contact >= self.releasable_from_s:  # back at the drag level: the piston left the plates
                self.t_contact = math.nan
                self.releases += 1
        if math.isnan(self.t_drag) and td >= cfg.drag_Nm and self._avg_d_full(k):
            self.t_drag = max(t_s - self.drag_lag_s, 0.0)
        if math.isnan(self.t_contact) and tc >= cfg.high_Nm:
            back = k - self._k_low  # samples since the rise left the drag level
            if back > cfg.history:
                back = cfg.history
            self.t_contact = max(t_s - back * cfg.Ts_s - self.onset_lag_s, 0.0)
            if math.isnan(self.t_first_contact):
                self.t_first_contact = self.t_contact
            if math.isnan(self.t_drag):  # never above the drag threshold before contact (hot oil)
                self.t_drag = self.t_contact

    def _avg_d_full(self, k: int) -> bool:
        return k >= 2 * self.est.n + self.cfg.drag_avg
