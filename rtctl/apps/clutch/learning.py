"""High-level learning for repetitive engagements (thesis section 5.6, algorithm 8).

A :class:`Learner` turns the record of one engagement into the parameters of the next one:
``update(record) -> LearnerStep``. The public method does the common work — it checks the
record, asks the learning law for a proposal (``_propose``, the hook a learning method
implements), clamps every parameter to its physical range and reports what it clamped — so
that any learning method plugs into the same supervisor task: the two-level learning laws
of the thesis (:class:`TwoLevelLearner`, eq. 5.21, 5.23, 5.24 and the slip initial-condition
update) here; the appendix-B baselines GA and PGPE (:mod:`rtctl.apps.clutch.profile_learners`,
five-parameter current profiles) and iterative optimisation (:mod:`rtctl.apps.clutch.io_runtime`,
the optimal input of (B.4)), each with its own parameter list and record.

Parameters are named like signals without the owner prefix, with units: ``p_wid[s]``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Mapping

from rtctl.apps.clutch.reference import t_contact_ideal, t_drag_ideal
from rtctl.errors import ModelError
from rtctl.signals import parse_signal

# Fault flags of an engagement (a bit mask, so that a record travels as signals)
FAULT_CONTACT_TIMEOUT = 1  # contact not detected within the time-out
FAULT_LOCK_TIMEOUT = 2  # lock-up not reached within the slip-phase time-out
FAULT_SENSOR = 4  # pressure or speed sensor NaN/frozen: engagement aborted
FAULT_NO_DRAG = 8  # drag threshold never detected before contact / time-out
FAULT_NAMES = {FAULT_CONTACT_TIMEOUT: "contact_timeout", FAULT_LOCK_TIMEOUT: "lock_timeout",
               FAULT_SENSOR: "sensor_fault", FAULT_NO_DRAG: "no_drag"}


def fault_names(mask: int) -> list[str]:
    return [n for bit, n in FAULT_NAMES.items() if int(mask) & bit]


@dataclass(frozen=True)
class ParamSpec:
    """One learned parameter: name with unit, physical range, initial value."""

    name: str
    low: float
    high: float
    initial: float

    def __post_init__(self):
        parse_signal(self.name)
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ModelError(f"parameter {self.name}: need finite low < high, got [{self.low}, {self.high}]")
        if not self.low <= self.initial <= self.high:
            raise ModelError(f"parameter {self.name}: initial value {self.initial} outside [{self.low}, {self.high}]")


@dataclass(frozen=True)
class EngagementRecord:
    """What one engagement measured (times from the engagement start, s; NaN = not observed).

    ``params``: the parameters it ran with. ``s_switch``/``s_dot_switch``: slip and its
    derivative measured at the start of the slip phase (the slip at t_switch; the derivative
    at t_switch or, with the sequencer's ``ic_slope_anchor = "contact"``, once the torque has
    built up after the measured contact). ``max_abs_jerk``: max |d²s/dt²| (1/s²).
    """

    index: int
    params: Mapping[str, float]
    t_drag_s: float = math.nan
    t_contact_s: float = math.nan
    t_switch_s: float = math.nan
    t_lock_s: float = math.nan
    s_switch: float = math.nan
    s_dot_switch: float = math.nan
    max_abs_jerk: float = math.nan
    engagement_time_s: float = math.nan
    torque_peak_Nm: float = math.nan
    t_observed_s: float = math.nan  # how long the engagement was observed (end of the window)
    faults: int = 0

    @property
    def fault_list(self) -> list[str]:
        return fault_names(self.faults)


@dataclass
class LearnerStep:
    """The next parameters, the unclamped proposal and which parameters were clamped."""

    params: dict[str, float]
    proposal: dict[str, float]
    clamped: list[str] = field(default_factory=list)
    note: str = ""


class Learner(ABC):
    """Engagement record in, next parameters out (algorithm 8's "update parameters")."""

    def __init__(self, specs: tuple[ParamSpec, ...]):
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ModelError(f"learner parameters must have unique names, got {names}")
        self.specs = tuple(specs)
        self._spec = {s.name: s for s in specs}
        self.clamp_count = 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.specs)

    def initial(self) -> dict[str, float]:
        return {s.name: float(s.initial) for s in self.specs}

    def update(self, record: EngagementRecord) -> LearnerStep:
        """The parameters for the next engagement (each clamped to its physical range)."""
        missing = [n for n in self.names if n not in record.params or not math.isfinite(record.params[n])]
        if missing:
            raise ModelError(f"engagement {record.index}: record lacks finite parameter(s) {missing}")
        proposal, note = self._propose(record)
        out: dict[str, float] = {}
        clamped = []
        for s in self.specs:
            v = float(proposal.get(s.name, record.params[s.name]))
            if not math.isfinite(v):
                v = float(record.params[s.name])  # a law that produced NaN keeps the old value
                clamped.append(s.name)
            elif v < s.low or v > s.high:
                v = min(max(v, s.low), s.high)
                clamped.append(s.name)
            out[s.name] = v
        self.clamp_count += len(clamped)
        return LearnerStep(out, {k: float(v) for k, v in proposal.items()}, clamped, note)

    @abstractmethod
    def _propose(self, record: EngagementRecord) -> tuple[dict[str, float], str]:
        """The learning law: the unclamped next parameters (missing keys: unchanged) and a note."""


@dataclass(frozen=True)
class TwoLevelConfig:
    """Gains and ranges of the two-level learning laws (thesis section 5.7.2).

    ``eta1`` (5.23, dimensionless, < 0) and ``eta2`` (5.24, bar/s, < 0). ``eta_slip``: the slip
    initial conditions move that fraction of the way to the values measured at t_switch
    (1 = the thesis: "set equal to the measured values during the last trial"); ``eta_s_init``,
    if set (> 0), is s_init's own fraction, ``eta_slip`` then ṡ_init's alone (the slip at t_switch
    is a level, read to a few 1e-3; its derivative follows the contact's offset to t_switch and
    the pressure build-up, so it is the one that needs the filtering). A detection
    that did not happen (drag, contact) is censored at the end of the observation window, so
    the law still steps in the right direction, bounded by the ranges. An engagement with a
    sensor fault leaves every parameter unchanged.
    """

    eta1: float = -0.12
    eta2: float = -30.0
    eta_slip: float = 1.0
    eta_s_init: float = 0.0  # s_init's filter fraction; 0: eta_slip (both initial conditions alike)
    # (5.24) only when p_low can move contact: p_low enters (5.22) at the start of the rise,
    # p_wid + 50 ms; a contact before that instant is p_wid's doing and leaves p_low unchanged
    p_low_gate: bool = True
    # a late drag (t_drag,est - t_drag,ideal) counts in (5.23) at most this (s; 0 = unlimited).
    # The piston comes closest to the plates at the end of the dip, where (5.23) puts the drag
    # threshold; a pulse a little too short never reaches it in the dip and the cue jumps ~50 ms
    # later, into the rise (a discontinuity at the law's own equilibrium). The limit bounds the
    # step and keeps its direction; an early drag (overfilling: continuous in p_wid) is not limited.
    drag_error_limit_s: float = 0.015
    # (5.23) on the drag cue's jump. Once a late and an early drag have been seen, the p_wid of
    # the longest pulse with a late drag (lo) and of the shortest with an early one (hi) bracket
    # (5.23)'s equilibrium, which no p_wid attains: a pulse that brings the piston to the drag
    # threshold in the dip gives an early drag (~18 ms), one a fraction of a ms shorter a drag
    # ~40 ms late, in the rise, and the contact and the slip at t_switch jump with it (measured
    # on the 2L-ILC: 0.07 ms of p_wid moved the contact 5 ms and ṡ at t_switch 1.5 1/s). With
    # ``drag_bracket`` p_wid bisects the bracket and, once it is narrower than one limited step
    # (|eta1| drag_error_limit_s), stays at lo: the late side, where the piston does not reach the
    # plates in the dip. An early drag at or below lo, or a late one at or above hi, reopens that
    # side; after the first crossing an early drag is limited like a late one. A jump that moves up
    # while p_wid is held is not followed within the run (a late drag, ~40 ms whatever the
    # distance, does not say how far below the jump p_wid is); each 2L-ILC run starts a new
    # bracket. Without it (False) the
    # one-sided limit makes a limit cycle: p_wid creeps up eta1 * limit per update until the drag
    # comes in the dip, drops eta1 * 18 ms in one step, and the contact moves ~15 ms with it
    # (2L-ILC: a 6 ms sawtooth every ~10 updates).
    drag_bracket: bool = False
    p_wid_s: tuple[float, float, float] = (0.02, 0.60, 0.20)  # low, high, initial
    p_low_bar: tuple[float, float, float] = (3.0, 12.0, 6.0)  # >= the plates' contact pressure
    s_init: tuple[float, float, float] = (0.5, 1.0, 1.0)
    s_dot_init_per_s: tuple[float, float, float] = (-5.0, 0.5, 0.0)

    def __post_init__(self):
        if not self.eta1 < 0 or not self.eta2 < 0:
            raise ModelError(f"eta1 and eta2 must be negative (thesis 5.7.2.1), got {self.eta1}, {self.eta2}")
        if not self.drag_error_limit_s >= 0:
            raise ModelError(f"drag_error_limit_s must be >= 0, got {self.drag_error_limit_s}")
        if not isinstance(self.drag_bracket, bool):
            raise ModelError(f"drag_bracket must be true or false, got {self.drag_bracket!r}")
        if not 0 < self.eta_slip <= 1:
            raise ModelError(f"eta_slip must be in (0, 1], got {self.eta_slip}")
        if not (self.eta_s_init == 0 or 0 < self.eta_s_init <= 1):
            raise ModelError(f"eta_s_init must be 0 (= eta_slip) or in (0, 1], got {self.eta_s_init}")

    def specs(self) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec("p_wid[s]", *self.p_wid_s),
            ParamSpec("p_low[bar]", *self.p_low_bar),
            ParamSpec("s_init[1]", *self.s_init),
            ParamSpec("s_dot_init[1/s]", *self.s_dot_init_per_s),
        )


class TwoLevelLearner(Learner):
    """Learning laws of the 2L-NMPC (5.23), (5.24) and the slip initial-condition update."""

    def __init__(self, config: TwoLevelConfig | None = None):
        self.config = config or TwoLevelConfig()
        super().__init__(self.config.specs())
        self.drag_lo_s = math.nan  # drag_bracket: longest p_wid with a late drag (the bracket's low end)
        self.drag_hi_s = math.nan  # shortest p_wid with an early drag (its high end)
        self.drag_crossed = False  # a late and an early drag have both been seen

    def _bracket(self, p_wid: float, e_drag: float) -> float | None:
        """``drag_bracket``: the next p_wid from the bracket, or None (no bracket yet: (5.23))."""
        if e_drag < 0:  # late
            if p_wid >= self.drag_hi_s:
                self.drag_hi_s = math.nan
            if not p_wid <= self.drag_lo_s:
                self.drag_lo_s = p_wid
        elif e_drag > 0:  # early
            if p_wid <= self.drag_lo_s:
                self.drag_lo_s = math.nan
            if not p_wid >= self.drag_hi_s:
                self.drag_hi_s = p_wid
        lo, hi = self.drag_lo_s, self.drag_hi_s
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return None
        self.drag_crossed = True
        if hi - lo <= abs(self.config.eta1) * self.config.drag_error_limit_s:
            return lo
        return 0.5 * (lo + hi)

    def _propose(self, record: EngagementRecord) -> tuple[dict[str, float], str]:
        cfg = self.config
        p = record.params
        if record.faults & FAULT_SENSOR:
            return {}, "sensor fault: parameters kept"
        p_wid, p_low = p["p_wid[s]"], p["p_low[bar]"]
        end = record.t_observed_s
        notes = []
        t_drag = record.t_drag_s
        if not math.isfinite(t_drag):
            t_drag = end if math.isfinite(end) else t_drag_ideal(p_wid)
            notes.append(f"drag not detected: t_drag censored at {t_drag:.3f} s")
        t_contact = record.t_contact_s
        if not math.isfinite(t_contact):
            t_contact = end if math.isfinite(end) else t_contact_ideal(p_wid)
            notes.append(f"contact not detected: t_contact censored at {t_contact:.3f} s")
        e_drag = t_drag_ideal(p_wid) - t_drag
        lim = cfg.drag_error_limit_s
        if lim > 0 and e_drag < -lim:
            notes.append(f"late drag: error {e_drag * 1e3:+.1f} ms limited to {-lim * 1e3:+.1f} ms")
            e_drag = -lim
        elif lim > 0 and e_drag > lim and cfg.drag_bracket and self.drag_crossed:
            notes.append(f"early drag after the crossing: error {e_drag * 1e3:+.1f} ms limited to {lim * 1e3:+.1f} ms")
            e_drag = lim
        out = {"p_wid[s]": p_wid + cfg.eta1 * e_drag}  # (5.23)
        if cfg.drag_bracket and lim > 0:
            nxt = self._bracket(p_wid, e_drag)
            if nxt is not None:
                out["p_wid[s]"] = nxt
                notes.append(f"p_wid from the drag bracket [{self.drag_lo_s:.4f}, {self.drag_hi_s:.4f}] s")
        if cfg.p_low_gate and t_contact < t_drag_ideal(p_wid):
            notes.append(f"contact at {t_contact:.3f} s, before p_low enters the profile ({t_drag_ideal(p_wid):.3f} s): p_low kept")
        else:
            out["p_low[bar]"] = p_low + cfg.eta2 * (t_contact_ideal(p_wid) - t_contact)  # (5.24)
        if math.isfinite(record.s_switch) and math.isfinite(record.s_dot_switch):
            g = cfg.eta_slip
            g_s = cfg.eta_s_init or g
            out["s_init[1]"] = p["s_init[1]"] + g_s * (record.s_switch - p["s_init[1]"])
            out["s_dot_init[1/s]"] = p["s_dot_init[1/s]"] + g * (record.s_dot_switch - p["s_dot_init[1/s]"])
        else:
            notes.append("slip at t_switch not measured: slip initial conditions kept")
        return out, "; ".join(notes)
