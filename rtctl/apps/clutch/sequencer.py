"""Wet-clutch engagement sequencer: the 1 ms half of the supervisor (thesis fig. 5.8).

Everything that needs millisecond resolution runs here, in the fill task's rate group: the
phase sequence (idle -> fill -> slip at t_switch = p_wid + 100 ms -> lock-up -> idle), the
pressure reference (5.22), the detection of drag and contact from the shaft speeds, lock-up,
the slip and its derivatives (jerk), the sensor monitor and the engagement record. The
learning update itself runs in the 100 ms supervisor (:mod:`rtctl.apps.clutch.supervisor`),
which sees only every 100th sample: it gets the record as signals when an engagement ends,
and the sequencer starts the next engagement once the supervisor has published the parameters
for it (``<learner>.for_engagement[1]`` equals the engagement index) — a handshake through the
LET data flow, so sim and real clock run the same sequence.

Phases (``clutch.phase[1]``, also the mode that selects the valve-current producer):

* IDLE (0): safe current (the selection's default); at its start a bench-reset pulse
  (``clutch.bench_reset[1]``) restores the initial engagement state; after ``rest_s`` and the
  parameter handshake the next engagement starts, its parameters latched.
* FILL (1): p_ref of (5.22) for the fill task. Drag and contact (the cues of laws 5.23 and
  5.24, "observed from the speed changes of the in- and output shafts"), with ``cues =
  "torque"`` (default): :class:`~rtctl.apps.clutch.cues.TorqueCues` — the clutch torque
  estimated on the speed-controlled input shaft from the bench drive's speed loop
  (``bench_*``: independent of the output inertia); drag when its 15 ms average reaches
  ``cue_drag_Nm``, contact confirmed at ``cue_contact_high_Nm`` and dated back to the last
  sample at or below ``cue_contact_low_Nm`` (the onset of the rise: independent of how fast
  p_low builds the torque up). With ``cues = "legacy"``: drag when the filtered slip has fallen
  by ``drag_slip`` (depends on the output inertia), contact when the input speed, averaged over
  ``contact_avg_ms``, has dipped ``contact_w_in_dip_rpm`` below its level over the
  ``w_in_base_ms`` before the command (a torque threshold: late when the torque builds slowly).
  Bias and spread of both against the plant's true contact: tests/test_clutch_cues.py,
  tools/clutch_cue_validation.py. With ``cue_contact_rearm`` (the clutch-2l scenario) the torque
  cue keeps running through the fill phase and a contact released back to the drag level
  (a touch in the dip, the piston backing off before p_low's rise presses it on) is dropped:
  the contact of the record, of (5.24) and of the ṡ_init anchor is the onset that is still
  held at t_switch, i.e. the one the slip phase starts from (released touches:
  ``contact_releases``).
* SLIP (2) from t_switch: the slip task tracks the bang-bang reference. The slip and its
  derivative at t_switch, for the slip initial-condition update, come from a least-squares
  polynomial (order ``ic_fit_order``) through the raw slip samples within
  ``ic_window_before_ms`` / ``ic_window_after_ms`` of t_switch, the window shifted by the
  speed sensors' delay ``speed_delay_ms`` (:class:`~rtctl.apps.clutch.engagement.WindowPolyEstimator`:
  no filter transient, and only ``ic_window_after_ms`` of the slip controller's response in
  it). With ``ic_slope_anchor = "contact"`` (the clutch-2l scenario) the derivative comes
  instead from an LS line (``ic_slope_order``) over ``ic_slope_window_ms`` centred at
  max(t_switch, t_contact,est + ``ic_slope_after_contact_ms``): (5.24) drives contact onto
  t_switch, where ds/dt jumps from the drag slope (~−0.07 1/s) to the post-contact slope
  (~−2 1/s) within ~20 ms, so a value read at t_switch follows the contact's millisecond
  offset; 20 ms after the measured contact the torque has built up and the slope is the one
  the slip phase actually starts from (a contact in the dip, long before t_switch: read at
  t_switch). The current that held p_low (mean applied current over the last ``i_plow_window_ms``
  of the fill) is the slip task's base input. Lock-up: the
  slip stays below ``lock_slip`` for ``lock_confirm_ms``; the slip phase continues for
  ``hold_after_lock_s`` (the lock-up jerk counts) and then the engagement is DONE. An
  overfilled engagement that locks up before t_switch (or is locking up at t_switch) stays in
  the fill phase until it is closed.
* ABORT (4): safe current at once when a sensor has had no valid reading for longer than
  ``stale_timeout_ms`` (see "Stale inputs") or the pressure is frozen (bit-identical for
  ``frozen_ms``), when contact is not detected within
  ``contact_timeout_s`` after t_switch, or when lock-up is not reached within ΔT +
  ``lock_timeout_s``; the engagement is closed with the fault flags in its record after
  ``abort_hold_s``; the next one runs normally.

Stale inputs: a pressure or speed reading that is not finite (over CAN: older than its DBC
time-out, the driver's NaN; in-process: a NaN sensor) is replaced by the sensor's last valid
reading, and every such read is counted (``stale_reads`` per sensor value, ``stale_releases``
per release; the longest gap ``stale_max_ms``).
A gap of up to ``stale_timeout_ms`` is ridden through; one that lasts longer aborts the
engagement (``stale_aborts``, a sensor fault in its record; 0 ms: abort at the first stale
read). Held readings do not count as a frozen pressure. The pressure the sequencer used is
published as ``clutch.p_held[bar]`` (equal to ``clutch.p[bar]`` whenever that is valid), so
the fill task in the same release can read it and ride through the same gaps.

Soak mode (``repeat_every_s`` > 0): the block of ``n_engagements`` starts again every
``repeat_every_s`` of run time, so a run of any duration repeats the engagement cycle (the
default rig: 4 engagements per 10 s; a 10 s run is one block). ``engagements_started`` counts
the starts, ``engagements`` the closed ones. Nothing of the sequencer grows with the number of
engagements (fixed ring buffers, the record of the last engagement only).

The engagement record (``clutch.rec.*``, see :mod:`rtctl.apps.clutch.signals`; -1 = not
observed) is published in the release that closes an engagement and held until the next.
Jerk is the causal estimate of :class:`rtctl.apps.clutch.engagement.SlipDifferentiator` (max over
the engagement, from its command to the end of the hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from scipy import signal as sps

from rtctl.apps.clutch.cues import CueConfig, InputTorqueConfig, TorqueCues
from rtctl.apps.clutch.reference import pressure_reference, t_switch
from rtctl.apps.clutch.engagement import JerkFilterConfig, SlipDifferentiator, WindowPolyEstimator
from rtctl.apps.clutch.learning import FAULT_CONTACT_TIMEOUT, FAULT_LOCK_TIMEOUT, FAULT_NO_DRAG, FAULT_SENSOR, fault_names
from rtctl.errors import ModelError
from rtctl.apps.clutch import signals as cs
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import FaultCode, FaultPolicy, Task, TaskCounters

PARAM_NAMES = ("p_wid[s]", "p_low[bar]", "s_init[1]", "s_dot_init[1/s]")  # learner names of cs.ACTIVE_PARAMS


@dataclass(frozen=True, kw_only=True)
class ClutchSequencerConfig(TaskCommon):
    learner: str = "learn"  # prefix of the supervisor's parameter signals
    first_start_s: float = 0.5  # the first engagement starts no earlier (speeds settle)
    rest_s: float = 0.4  # between engagements (bench reset at its start)
    reset_pulse_ms: float = 5.0
    slip_duration_s: float = 1.0  # ΔT of the slip reference
    drag_slip: float = 0.0015  # 1 - s_f at which drag is detected (1.2 rpm at 800 rpm)
    contact_w_in_dip_rpm: float = 4.0  # input-speed dip at which contact is detected (~400 Nm on the bench)
    contact_avg_ms: float = 4.0  # the input speed is averaged over this for the contact cue
    w_in_base_ms: float = 20.0  # input-speed level before the command: the dip's reference
    # learning cues (rtctl.apps.clutch.cues): "torque" = drag and contact from the clutch torque
    # estimated on the speed-controlled input shaft (load- and p_low-independent); "legacy" = the
    # filtered-slip drag threshold and the input-speed dip above (kept for comparison)
    cues: str = "torque"
    bench_kp_Nm_s_per_rad: float = 600.0  # the bench drive's speed loop (bench data) ...
    bench_ti_s: float = 0.05
    bench_J_in_kgm2: float = 3.0  # ... and the input-side inertia
    cue_contact_high_Nm: float = 300.0
    cue_contact_low_Nm: float = 150.0
    cue_drag_Nm: float = 60.0
    cue_drag_avg_ms: float = 15.0
    cue_contact_rearm: bool = False  # a contact released in the fill phase re-arms the torque cue (see above)
    cue_rearm_dip_only: bool = True  # ... only a contact whose onset is after the pulse (>= p_wid): a contact made in the
    # 12 bar pulse (an overfill) stays the contact, (5.24) leaves p_low alone for it (the gate) and (5.23) removes it
    lock_slip: float = 0.005
    lock_confirm_ms: float = 10.0
    hold_after_lock_s: float = 0.2
    contact_timeout_s: float = 0.5  # after t_switch
    lock_timeout_s: float = 1.0  # beyond ΔT after t_switch
    abort_hold_s: float = 0.05
    frozen_ms: float = 20.0  # 0 disables the frozen-pressure check
    stale_timeout_ms: float = 10.0  # a sensor gap (non-finite readings) held up to this; longer aborts
    w_in_min_rpm: float = 100.0  # below it the slip is not defined (sensor fault in an engagement)
    i_plow_window_ms: float = 20.0
    # slip and ds/dt at t_switch (slip initial conditions): LS polynomial through the raw slip
    ic_window_before_ms: float = 10.0
    ic_window_after_ms: float = 10.0
    ic_fit_order: int = 3  # a cubic follows the contact onset at t_switch (see the docstring)
    # where ṡ_init is measured: "switch" = at t_switch with the window above (the thesis's
    # instant; contact is driven onto it by (5.24), so ṡ there is read at the kink of the slip
    # and follows the contact jitter); "contact" = the slip rate over ic_slope_window_ms centred
    # at max(t_switch, t_contact,est + ic_slope_after_contact_ms), LS polynomial of order
    # ic_slope_order: the slip rate the slip phase starts from once the torque has built up
    # after the *measured* contact, whatever the contact's offset to t_switch (a contact in the
    # dip, well before t_switch: at t_switch itself). s_init stays measured at t_switch.
    ic_slope_anchor: str = "switch"
    ic_slope_after_contact_ms: float = 20.0
    ic_slope_window_ms: float = 20.0
    ic_slope_order: int = 1
    speed_delay_ms: float = 2.0  # encoder speeds are counts differenced over 4 ms: 2 ms late
    jerk_cutoff_Hz: float = 10.0
    jerk_order: int = 2
    n_engagements: int = 0  # 0: keep engaging until the run ends
    # soak mode: the block of n_engagements starts again every repeat_every_s of run time (block b's
    # first engagement no earlier than b * repeat_every_s + first_start_s), so a run longer than one
    # block repeats the engagement cycle for its whole duration; 0: one block (the run idles after it)
    repeat_every_s: float = 0.0
    fault_policy: FaultPolicy = FaultPolicy.HOLD

    def __post_init__(self):
        pos = ("first_start_s", "rest_s", "reset_pulse_ms", "slip_duration_s", "drag_slip", "contact_w_in_dip_rpm",
               "contact_avg_ms", "w_in_base_ms",
               "lock_slip", "lock_confirm_ms", "contact_timeout_s", "lock_timeout_s", "w_in_min_rpm", "i_plow_window_ms")
        for k in pos:
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ModelError(f"task '{self.name}': {k} must be > 0, got {v}")
        for k in ("hold_after_lock_s", "abort_hold_s", "frozen_ms", "stale_timeout_ms", "ic_window_before_ms",
                  "ic_window_after_ms", "speed_delay_ms"):
            if not getattr(self, k) >= 0:
                raise ModelError(f"task '{self.name}': {k} must be >= 0, got {getattr(self, k)}")
        if self.n_engagements < 0:
            raise ModelError(f"task '{self.name}': n_engagements must be >= 0")
        if not (isinstance(self.repeat_every_s, (int, float)) and math.isfinite(self.repeat_every_s)
                and self.repeat_every_s >= 0):
            raise ModelError(f"task '{self.name}': repeat_every_s must be >= 0, got {self.repeat_every_s!r}")
        if self.repeat_every_s > 0 and self.n_engagements == 0:
            raise ModelError(f"task '{self.name}': repeat_every_s needs n_engagements > 0 (the block it repeats)")
        JerkFilterConfig(self.jerk_cutoff_Hz, self.jerk_order, self.period_s)  # validates
        if self.cues not in ("torque", "legacy"):
            raise ModelError(f"task '{self.name}': cues must be 'torque' or 'legacy', got {self.cues!r}")
        self.torque_cues()  # validates
        self.ic_estimator()  # validates
        if self.ic_slope_anchor not in ("switch", "contact"):
            raise ModelError(f"task '{self.name}': ic_slope_anchor must be 'switch' or 'contact', got {self.ic_slope_anchor!r}")
        if not self.ic_slope_after_contact_ms >= 0 or not self.ic_slope_window_ms > 0:
            raise ModelError(f"task '{self.name}': need ic_slope_after_contact_ms >= 0 and ic_slope_window_ms > 0")
        self.slope_estimator()  # validates

    def ic_estimator(self) -> WindowPolyEstimator:
        """The estimator of the slip and its derivative at t_switch."""
        n = lambda ms: round(ms * 1e-3 / self.period_s)  # noqa: E731
        return WindowPolyEstimator(before=n(self.ic_window_before_ms), after=n(self.ic_window_after_ms),
                                   order=self.ic_fit_order, Ts_s=self.period_s, delay_samples=n(self.speed_delay_ms))

    def slope_estimator(self) -> WindowPolyEstimator:
        """The estimator of ds/dt after the measured contact (``ic_slope_anchor = "contact"``)."""
        n = lambda ms: round(ms * 1e-3 / self.period_s)  # noqa: E731
        h = n(self.ic_slope_window_ms / 2.0)
        return WindowPolyEstimator(before=h, after=h, order=self.ic_slope_order, Ts_s=self.period_s,
                                   delay_samples=n(self.speed_delay_ms))

    def torque_cues(self) -> TorqueCues:
        """The drag and contact cues from the input shaft (used when ``cues = "torque"``)."""
        tq = InputTorqueConfig(kp_Nm_s_per_rad=self.bench_kp_Nm_s_per_rad, ti_s=self.bench_ti_s,
                               J_in_kgm2=self.bench_J_in_kgm2, Ts_s=self.period_s)
        cc = CueConfig(high_Nm=self.cue_contact_high_Nm, low_Nm=self.cue_contact_low_Nm, drag_Nm=self.cue_drag_Nm,
                       drag_avg=self.samples(self.cue_drag_avg_ms), speed_delay_ms=self.speed_delay_ms, Ts_s=self.period_s,
                       rearm=self.cue_contact_rearm)
        return TorqueCues(tq, cc)

    def samples(self, ms: float) -> int:
        return max(1, round(ms * 1e-3 / self.period_s))


class SequencerCounters(TaskCounters):
    """Task counters plus the sequencer's own."""

    def __init__(self):
        super().__init__()
        self.engagements = 0  # closed (completed or aborted)
        self.engagements_started = 0
        self.aborted_engagements = 0
        self.sensor_faults = 0
        self.contact_timeouts = 0
        self.lock_timeouts = 0
        self.stale_reads = 0  # sensor reads (pressure, speeds) replaced by the last valid one
        self.stale_releases = 0  # releases with at least one such read
        self.stale_max_ms = 0.0  # longest run of stale reads of one sensor
        self.stale_aborts = 0  # engagements aborted because a gap exceeded stale_timeout_ms
        self.contact_releases = 0  # confirmed contacts released in the fill phase (cue_contact_rearm)


def _group_delay_s(cfg: JerkFilterConfig) -> float:
    b, a = sps.sos2tf(cfg.sos())
    _, gd = sps.group_delay((b, a), w=[1e-4], fs=1.0 / cfg.Ts_s)
    return float(gd[0]) * cfg.Ts_s


class ClutchSequencer(Task):
    def __init__(self, cfg: ClutchSequencerConfig):
        self.cfg = cfg
        self._learn_in = tuple(cs.learned(cfg.learner, n) for n in PARAM_NAMES)
        self._for = cs.learned(cfg.learner, "for_engagement[1]")
        self._sensors = (cs.P, cs.W_IN, cs.W_OUT, cs.TORQUE)
        inputs = (*self._sensors, cs.I_CMD, *self._learn_in, self._for)
        outputs = (
            cs.PHASE, cs.P_REF, cs.RESET, cs.SLIP, cs.P_HELD, cs.SLIP_F, cs.SLIP_DOT, cs.JERK, cs.T_ENG, cs.T_SWITCH_ABS,
            cs.I_PLOW, cs.ENG_INDEX, *cs.ACTIVE_PARAMS, *cs.REC_SIGNALS,
        )
        super().__init__(cfg.name, inputs, outputs, fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy,
                         mode_outputs=(cs.PHASE,), context_outputs=(cs.PHASE, cs.T_ENG, cs.ENG_INDEX))
        self.counters = SequencerCounters()
        self._checked_here = set(self._sensors)
        self._held_sensors = (cs.P, cs.W_IN, cs.W_OUT)  # torque: illustration only, never held

    # -- lifecycle -------------------------------------------------------------------------
    def configure(self) -> None:
        cfg = self.cfg
        self.Ts = cfg.period_s
        self.jf = JerkFilterConfig(cfg.jerk_cutoff_Hz, cfg.jerk_order, self.Ts)
        self.diff = SlipDifferentiator(self.jf)
        self.tau_g = _group_delay_s(self.jf)
        self.k_tau = max(0, round(self.tau_g / self.Ts))
        self.n_reset = cfg.samples(cfg.reset_pulse_ms)
        self.n_rest = max(self.n_reset + 1, round(cfg.rest_s / self.Ts))
        self.n_first = round(cfg.first_start_s / self.Ts)
        self.n_repeat = round(cfg.repeat_every_s / self.Ts)  # releases per block (0: no repeat)
        self.n_lock = cfg.samples(cfg.lock_confirm_ms)
        self.n_hold = round(cfg.hold_after_lock_s / self.Ts)
        self.n_abort = round(cfg.abort_hold_s / self.Ts)
        self.n_frozen = round(cfg.frozen_ms * 1e-3 / self.Ts) if cfg.frozen_ms > 0 else 0
        self.n_stale = round(cfg.stale_timeout_ms * 1e-3 / self.Ts)
        self.held = [math.nan] * len(self._held_sensors)  # last valid reading per sensor
        self.age = [0] * len(self._held_sensors)  # stale reads since it
        self.n_plow = cfg.samples(cfg.i_plow_window_ms)
        self.ic_est = cfg.ic_estimator()
        self.n_avg = cfg.samples(cfg.contact_avg_ms)
        self.n_base = cfg.samples(cfg.w_in_base_ms)
        self.w_hist = [0.0] * max(self.n_avg, self.n_base)  # held input speed, ring buffer
        self.w_base = math.nan  # input-speed level before the command
        self.contact_delay_s = (self.n_avg - 1) / 2 * self.Ts + cfg.speed_delay_ms * 1e-3
        self.cues = cfg.torque_cues()
        self.legacy_cues = cfg.cues == "legacy"
        self.rearm = cfg.cue_contact_rearm
        self.rearm_dip_only = cfg.cue_rearm_dip_only
        self.slope_est = cfg.slope_estimator()
        self.contact_anchor = cfg.ic_slope_anchor == "contact"
        self.n_slope_after = round(cfg.ic_slope_after_contact_ms * 1e-3 / self.Ts)
        # raw slip ring buffer for the estimators (long enough to look back from a late switch)
        self.n_back = 256
        self.s_hist = [1.0] * (max(self.ic_est.n_samples, self.slope_est.n_samples) + self.n_back)
        self.i_hist = [0.0] * self.n_plow
        self.phase = cs.PH_IDLE
        self.k_phase = 0  # releases since the phase began
        self.k_total = 0
        self.eng_index = 0
        self.params = [0.0] * len(PARAM_NAMES)
        self.rec = {f: cs.NOT_OBSERVED for f, _ in cs.REC_FIELDS}
        self.rec["count"] = 0.0
        self.rec["faults"] = 0.0
        self.i_plow = 0.0
        self.t_switch_abs = cs.NOT_OBSERVED
        self.s = 1.0
        self.p_last = math.nan
        self.n_same = 0
        self.last_out: dict[str, float] | None = None
        self._start_engagement_state()

    def _start_engagement_state(self) -> None:
        self.k_eng = 0
        self.k_switch = 0
        self.t_start = 0.0
        self.t_drag = math.nan
        self.t_contact = math.nan
        self.t_lock = math.nan
        self.k_lock_run = 0
        self.k_locked_at = -1
        self.s_sw = math.nan
        self.sd_sw = math.nan
        self.sd_contact = math.nan  # ds/dt after the measured contact (ic_slope_anchor = "contact")
        self.max_jerk = 0.0
        self.torque_peak = 0.0
        self.faults = 0
        self.fault_detail = ""

    def _check_inputs(self, inputs: Mapping[str, float]) -> tuple[FaultCode, str] | None:
        """Sensors are checked by the sequencer's own monitor (a stale or frozen sensor is an
        engagement fault it handles); the learner's signals the usual way."""
        for name in self.inputs:
            if name in self._checked_here:
                continue
            if not math.isfinite(inputs[name]):
                self.counters.nan_inputs += 1
                return FaultCode.NAN_INPUT, f"non-finite input {name}={inputs[name]}"
        return None

    def _hold_inputs(self, inputs: Mapping[str, float]) -> tuple[float, float, float]:
        """Pressure and speeds with each stale (non-finite) reading replaced by the last valid one."""
        c = self.counters
        out = []
        for i, name in enumerate(self._held_sensors):
            v = inputs[name]
            if math.isfinite(v):
                self.held[i] = v
                self.age[i] = 0
            else:
                self.age[i] += 1
                c.stale_reads += 1
                c.stale_max_ms = max(c.stale_max_ms, self.age[i] * self.Ts * 1e3)
            out.append(self.held[i])
        if any(self.age):
            c.stale_releases += 1
        return out[0], out[1], out[2]

    # -- helpers ---------------------------------------------------------------------------
    def _sensor_fault(self, p: float, w_in: float, w_out: float) -> str | None:
        for name, age, v in zip(self._held_sensors, self.age, (p, w_in, w_out)):
            if age > self.n_stale or not math.isfinite(v):
                return f"{name} stale (no valid reading) for {age * self.Ts * 1e3:g} ms"
        if w_in < self.cfg.w_in_min_rpm:
            return f"input speed {w_in:.1f} rpm below {self.cfg.w_in_min_rpm} rpm"
        if self.n_frozen and self.n_same >= self.n_frozen:
            return f"pressure frozen at {p} bar for {self.n_same} samples"
        return None

    def _block_start(self) -> int:
        """Release at which the block of the next engagement begins (``repeat_every_s``; 0 without)."""
        if self.n_repeat == 0:
            return 0
        return (self.eng_index // self.cfg.n_engagements) * self.n_repeat

    def _w_in_mean(self, n: int) -> float:
        """Mean of the last n input-speed readings (this release's included)."""
        m = len(self.w_hist)
        j = (self.k_total - 1) % m  # this release's slot (k_total already advanced)
        return sum(self.w_hist[(j - i) % m] for i in range(n)) / n

    def _slip_window(self, n: int, back: int) -> list[float]:
        """The n raw slip samples (oldest first) ending ``back`` releases before this one."""
        m = len(self.s_hist)
        end = self.k_total - 1 - back  # slot index (mod m) of the newest sample wanted
        return [self.s_hist[(end - n + 1 + i) % m] for i in range(n)]

    def _enter(self, phase: int) -> None:
        self.phase = phase
        self.k_phase = 0

    def _close(self, t_s: float) -> None:
        """End of an engagement: publish its record (called in the DONE / ABORT phase)."""
        c = self.counters
        c.engagements += 1
        c.aborted_engagements += int(self.phase == cs.PH_ABORT)
        if self.faults:
            c.last_fault = (f"t={t_s:.3f}s engagement {self.eng_index}: " + ", ".join(fault_names(self.faults))
                            + (f" ({self.fault_detail})" if self.fault_detail else ""))
        nan = cs.NOT_OBSERVED

        def v(x):
            return x if math.isfinite(x) else nan

        ts = self.k_switch * self.Ts if self.t_switch_abs >= 0 else math.nan  # switch reached?
        if self.contact_anchor:  # ṡ_init from after the measured contact (NaN: not measured)
            self.sd_sw = self.sd_contact if math.isfinite(self.s_sw) else math.nan
        self.rec.update({
            "count": float(self.eng_index + 1), "t_start": self.t_start, "t_drag": v(self.t_drag),
            "t_contact": v(self.t_contact), "t_switch": v(ts), "t_lock": v(self.t_lock),
            "s_switch": v(self.s_sw), "s_dot_switch": v(self.sd_sw) if math.isfinite(self.sd_sw) else 0.0,
            "max_jerk": self.max_jerk, "eng_time": v(self.t_lock),
            "slip_time": v(self.t_lock - ts) if math.isfinite(self.t_lock) and self.t_lock >= ts else nan,
            "torque_peak": self.torque_peak, "t_observed": self.k_eng * self.Ts, "faults": float(self.faults),
        })
        if not math.isfinite(self.sd_sw):
            self.rec["s_switch"] = nan  # both or neither
        self.eng_index += 1
        self._enter(cs.PH_IDLE)

    # -- the release -----------------------------------------------------------------------
    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        cfg = self.cfg
        p, w_in, w_out = self._hold_inputs(inputs)
        torque = inputs[cs.TORQUE]
        i_applied = inputs[cs.I_CMD]
        # slip and its filtered derivatives (1 ms)
        if math.isfinite(w_in) and math.isfinite(w_out) and w_in >= cfg.w_in_min_rpm:
            self.s = (w_in - w_out) / w_in
        s_f, s_d, s_dd = self.diff.update(self.s)
        self.s_hist[self.k_total % len(self.s_hist)] = self.s
        self.w_hist[self.k_total % len(self.w_hist)] = w_in
        # frozen-pressure counter (fresh readings only)
        if self.age[0] == 0:
            if p == self.p_last:
                self.n_same += 1
            else:
                self.n_same = 0
            self.p_last = p
        self.i_hist[self.k_total % self.n_plow] = i_applied
        self.k_total += 1
        self.k_phase += 1
        reset = 0.0
        p_ref = 0.0
        phase = self.phase

        if phase == cs.PH_IDLE:
            if self.k_phase <= self.n_reset and self.k_total > 1:
                reset = 1.0
            ready = (
                self.k_phase > self.n_rest and self.k_total > self.n_first + self._block_start()
                and int(inputs[self._for]) == self.eng_index
                and (cfg.n_engagements == 0 or self.n_repeat > 0 or self.eng_index < cfg.n_engagements)
                and self._sensor_fault(p, w_in, w_out) is None
            )
            if ready:
                self.counters.engagements_started += 1
                self.params = [float(inputs[s]) for s in self._learn_in]
                self._start_engagement_state()
                self.t_start = t_s
                self.diff.reset(self.s)
                self.w_base = self._w_in_mean(self.n_base)
                self.cues.reset(self.w_base, releasable_from_s=self.params[0] if self.rearm_dip_only else 0.0)
                s_f, s_d, s_dd = self.s, 0.0, 0.0
                self.k_switch = round(t_switch(self.params[0]) / self.Ts)
                self.t_switch_abs = cs.NOT_OBSERVED
                self._enter(cs.PH_FILL)
                phase = cs.PH_FILL

        if phase in (cs.PH_FILL, cs.PH_SLIP):
            self.k_eng += 1
            k = self.k_eng - 1  # samples since the command: t_eng = k Ts
            t_eng = k * self.Ts
            fault = self._sensor_fault(p, w_in, w_out)
            if fault is not None:
                self.faults |= FAULT_SENSOR
                self.counters.sensor_faults += 1
                self.counters.stale_aborts += int(max(self.age) > self.n_stale)
                self.fault_detail = f"t={t_s:.3f}s {fault}"
                self.counters.last_fault = f"t={t_s:.3f}s engagement {self.eng_index}: {fault}"
                self._enter(cs.PH_ABORT)
                phase = cs.PH_ABORT
            else:
                self.max_jerk = max(self.max_jerk, abs(s_dd))
                if math.isfinite(torque):
                    self.torque_peak = max(self.torque_peak, abs(torque))
                if self.legacy_cues:
                    if math.isnan(self.t_drag) and 1.0 - s_f >= cfg.drag_slip:
                        self.t_drag = max(t_eng - self.tau_g, 0.0)
                    if math.isnan(self.t_contact) and self.w_base - self._w_in_mean(self.n_avg) >= cfg.contact_w_in_dip_rpm:
                        self.t_contact = max(t_eng - self.contact_delay_s, 0.0)
                elif math.isnan(self.t_contact) or (self.rearm and phase == cs.PH_FILL and math.isnan(self.t_lock)):
                    n_rel = self.cues.releases
                    self.cues.update(t_eng, w_in)
                    self.counters.contact_releases += self.cues.releases - n_rel
                    self.t_drag, self.t_contact = self.cues.t_drag, self.cues.t_contact
                if k == self.k_switch + self.ic_est.lag_samples and self.t_switch_abs >= 0:  # s, ds/dt at t_switch
                    self.s_sw, self.sd_sw = self.ic_est.estimate(self._slip_window(self.ic_est.n_samples, 0))
                if (self.contact_anchor and math.isnan(self.sd_contact) and math.isfinite(self.t_contact)
                        and self.t_switch_abs >= 0):
                    k_at = max(self.k_switch, round(self.t_contact / self.Ts) + self.n_slope_after)  # window centre
                    back = k - (k_at + self.slope_est.lag_samples)  # its newest sample: this many releases ago
                    if 0 <= back <= self.n_back:
                        self.sd_contact = self.slope_est.estimate(self._slip_window(self.slope_est.n_samples, back))[1]
        if phase in (cs.PH_FILL, cs.PH_SLIP) and math.isnan(self.t_lock):
            if self.s <= cfg.lock_slip:
                self.k_lock_run += 1
                if self.k_lock_run >= self.n_lock:
                    self.t_lock = t_eng - (self.n_lock - 1) * self.Ts
                    self.k_locked_at = k
            else:
                self.k_lock_run = 0
        if phase == cs.PH_FILL:
            p_ref = pressure_reference(t_eng, self.params[0], self.params[1])
            if not math.isnan(self.t_lock):  # locked up during the fill (overfilled): no slip phase
                if k - self.k_locked_at >= self.n_hold:
                    if math.isnan(self.t_drag):
                        self.faults |= FAULT_NO_DRAG
                    self._close(t_s)
                    phase = cs.PH_DONE
            elif k >= self.k_switch and self.k_lock_run == 0:  # (slipping: not about to lock up)
                self.i_plow = sum(self.i_hist) / self.n_plow
                self.t_switch_abs = t_s
                self._enter(cs.PH_SLIP)
                phase = cs.PH_SLIP
        if phase == cs.PH_SLIP:
            p_ref = self.params[1]
            t_after = t_eng - self.k_switch * self.Ts
            if math.isnan(self.t_lock):
                if math.isnan(self.t_contact) and t_after > cfg.contact_timeout_s:
                    self.faults |= FAULT_CONTACT_TIMEOUT
                    self.counters.contact_timeouts += 1
                    self._enter(cs.PH_ABORT)
                    phase = cs.PH_ABORT
                elif t_after > cfg.slip_duration_s + cfg.lock_timeout_s:
                    self.faults |= FAULT_LOCK_TIMEOUT
                    self.counters.lock_timeouts += 1
                    self._enter(cs.PH_ABORT)
                    phase = cs.PH_ABORT
            elif k - self.k_locked_at >= self.n_hold:
                if math.isnan(self.t_drag):
                    self.faults |= FAULT_NO_DRAG
                self._close(t_s)
                phase = cs.PH_DONE
        if phase == cs.PH_ABORT:
            if self.k_phase > self.n_abort:
                self._close(t_s)
                phase = cs.PH_DONE

        in_eng = phase in (cs.PH_FILL, cs.PH_SLIP, cs.PH_ABORT)
        out = {
            cs.PHASE: float(phase), cs.P_REF: p_ref, cs.RESET: reset, cs.SLIP: self.s,
            cs.P_HELD: p if math.isfinite(p) else 0.0, cs.SLIP_F: s_f,
            cs.SLIP_DOT: s_d, cs.JERK: s_dd, cs.T_ENG: (self.k_eng - 1) * self.Ts if in_eng else 0.0,
            cs.T_SWITCH_ABS: self.t_switch_abs, cs.I_PLOW: self.i_plow, cs.ENG_INDEX: float(self.eng_index),
        }
        for sig, val in zip(cs.ACTIVE_PARAMS, self.params):
            out[sig] = val
        for (f, _), sig in zip(cs.REC_FIELDS, cs.REC_SIGNALS):
            out[sig] = float(self.rec[f])
        if phase == cs.PH_DONE:
            self.phase = cs.PH_IDLE  # DONE lasts one release
        return out


def build_sequencer(cfg: ClutchSequencerConfig) -> ClutchSequencer:
    return ClutchSequencer(cfg)


TASK_TYPE = TaskType(ClutchSequencerConfig, build_sequencer, "wet-clutch engagement phases, detection, record (5.7.2)")
