"""The two-level ILC (thesis B.2.1, fig. 5.8 with ILC as the low level) in the rate-group
runtime: the 1 ms ILC task and the ``2l_ilc`` learner of the 100 ms supervisor.

* The ILC task (``type = "clutch_ilc"``, :class:`ClutchILCTask`) holds the low level,
  :class:`~rtctl.apps.clutch.learn.ilc_clutch.ILCLowLevel` (the object the trial bench's
  :func:`~rtctl.apps.clutch.learn.ilc_clutch.run_2l_ilc` drives): at an engagement's start it
  builds the feedforward for the high-level parameters the supervisor published
  (``<learner>.p_wid[s]``, ``p_low[bar]``, ``s_init[1]``, ``s_dot_init[1/s]``: the pressure
  reference (5.22) and the bang-bang slip reference (5.25)-(5.32), plus the learned
  corrections), plays it, scores the engagement as the trial bench does ((5.36) from
  t_switch) and, in the release that closes it, runs (B.1) per phase on the engagement's
  ~1500 samples of pressure and slip error (they stay in the task: the next engagement's
  feedforward is the updated one) and computes the cues of :func:`~rtctl.apps.clutch.learn.cues.trial_record`
  (torque-cue drag and contact, s and ṡ at t_switch). The cues and the tracking rms are the
  record ``clutch.ilcrec.*``. (B.2) is checked when the task is built, as on the bench
  (:func:`~rtctl.apps.clutch.learn.ilc_clutch.check_designs`): a failing L is refused by key.
* The learner (``learner = "2l_ilc"``, ``[task.ilc]``: ``high_level_every``, ``block_cues``,
  ``drag_bracket``, ``[task.ilc.two_level]``, default the clutch-2l scenario's laws) is
  :class:`~rtctl.apps.clutch.learn.ilc_clutch.ILCHighLevel`: it takes every engagement's
  record and every ``high_level_every`` engagements applies the 2L-NMPC's laws (5.23) (with the
  drag bracket), (5.24) and the slip initial conditions to the block's median cues. It
  publishes the parameters and, as diagnostics, the last tracking rms, the count of
  high-level updates and of unsafe engagements.

The low level's keys (``alpha_fill``, ``q_fill_Hz``, ``alpha_slip``, ``q_slip_Hz``,
``slope_anchor``) are the task's, the high level's the learner's; together they are the
trial bench's :class:`~rtctl.apps.clutch.learn.ilc_clutch.ILC2LConfig`. As on the bench the
record's cues are the bench's (an engagement with a non-finite sensor reading is scored
unsafe and recorded; its cues are whatever the samples give, as on the bench).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.learn.bench import TrialResult, applied_current
from rtctl.apps.clutch.learn.cues import trial_record
from rtctl.apps.clutch.learn.ilc_clutch import (ILC2LConfig, ILCCurrent, ILCHighLevel, ILCLowLevel, check_designs,
                                                scenario_two_level)
from rtctl.apps.clutch.learning import EngagementRecord, Learner, TwoLevelConfig
from rtctl.apps.clutch.profile_learners import profile_record
from rtctl.apps.clutch.profile_task import ClutchProfileConfig, OpenLoopEngagementTask
from rtctl.apps.clutch.reference import t_switch
from rtctl.errors import ConfigError
from rtctl.tasklib.common import TaskType

ILCREC = "clutch.ilcrec"
PARAM_NAMES = ("p_wid[s]", "p_low[bar]", "s_init[1]", "s_dot_init[1/s]")
# the record: trial_record's EngagementRecord fields, then the tracking rms of ILCLowLevel.learn
CUE_FIELDS = (("t_drag", "s", "t_drag_s"), ("t_contact", "s", "t_contact_s"), ("t_switch", "s", "t_switch_s"),
              ("t_lock", "s", "t_lock_s"), ("s_switch", "1", "s_switch"), ("s_dot_switch", "1/s", "s_dot_switch"),
              ("max_jerk", "1/s2", "max_abs_jerk"), ("eng_time", "s", "engagement_time_s"),
              ("t_observed", "s", "t_observed_s"))
RMS_FIELDS = (("rms_fill", "bar"), ("rms_slip", "1"), ("rms_fill_all", "bar"))


def ilcrec(name: str, unit: str) -> str:
    return f"{ILCREC}.{name}[{unit}]"


RECORD_SIGNALS = (*(ilcrec(n, u) for n, u, _ in CUE_FIELDS), *(ilcrec(n, u) for n, u in RMS_FIELDS))


def _obs(x: float) -> float:
    return float(x) if math.isfinite(x) else cs.NOT_OBSERVED


def _rekey(exc: ConfigError, keys: Mapping[str, str]) -> ConfigError:
    return ConfigError(exc.message, key=keys.get(exc.key, exc.key))


# -- the 1 ms ILC task ---------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ClutchILCConfig(ClutchProfileConfig):
    """The low level's keys (:class:`ILC2LConfig`'s): learning gains, Q cut-offs, where ṡ is read."""

    alpha_fill: float = ILC2LConfig.alpha_fill
    q_fill_Hz: float = ILC2LConfig.q_fill_Hz
    alpha_slip: float = ILC2LConfig.alpha_slip
    q_slip_Hz: float = ILC2LConfig.q_slip_Hz
    slope_anchor: str = ILC2LConfig.slope_anchor

    def __post_init__(self):
        super().__post_init__()
        keys = {"ilc_fill.alpha": "alpha_fill", "ilc_fill.q_cutoff_Hz": "q_fill_Hz", "ilc_slip.alpha": "alpha_slip",
                "ilc_slip.q_cutoff_Hz": "q_slip_Hz", "ilc.slope_anchor": "slope_anchor"}
        try:
            object.__setattr__(self, "design_check", check_designs(self.ilc_config()))  # (B.2), as the bench
        except ConfigError as e:
            raise _rekey(e, keys) from None

    def ilc_config(self) -> ILC2LConfig:
        return ILC2LConfig(alpha_fill=self.alpha_fill, q_fill_Hz=self.q_fill_Hz, alpha_slip=self.alpha_slip,
                           q_slip_Hz=self.q_slip_Hz, slope_anchor=self.slope_anchor)


class ClutchILCTask(OpenLoopEngagementTask):
    """Plays the 2L-ILC's feedforward per engagement, learns (B.1) from it, records its cues."""

    def __init__(self, cfg: ClutchILCConfig):
        super().__init__(cfg, tuple(cs.learned(cfg.learner, n) for n in PARAM_NAMES),
                         tuple(f"clutch.ilc.{n}" for n in PARAM_NAMES), RECORD_SIGNALS)
        self.ilc_cfg = cfg.ilc_config()
        self.low = ILCLowLevel(self.ilc_cfg)
        self.cur: ILCCurrent | None = None

    def configure(self) -> None:
        super().configure()
        self.low = ILCLowLevel(self.ilc_cfg)  # a run starts from the static inverse
        self.cur = None
        self.rms = (math.nan, math.nan, math.nan)

    def _latch(self, inputs: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, float | None]:
        params = {n: float(inputs[s]) for n, s in zip(PARAM_NAMES, self._params_in)}
        self.cur = self.low.current(params)
        return (applied_current(self.cur.current_A, self.cfg.t_max_s), np.array([params[n] for n in PARAM_NAMES]),
                self.cur.slip_phase_start_s)

    def _extra_record(self, r: TrialResult) -> np.ndarray:
        cur = self.cur
        self.rms = self.low.learn(cur, r)  # (B.1): the next engagement plays the updated feedforward
        rec = trial_record(self.eng_index, cur.params, r, t_switch(cur.params["p_wid[s]"]),
                           slope_anchor=self.ilc_cfg.slope_anchor)
        return np.array([*(_obs(getattr(rec, f)) for _, _, f in CUE_FIELDS), *(_obs(v) for v in self.rms)])


def build_ilc_task(cfg: ClutchILCConfig) -> ClutchILCTask:
    return ClutchILCTask(cfg)


TASK_TYPE = TaskType(ClutchILCConfig, build_ilc_task,
                     "2L-ILC low level: (B.1) feedforward per engagement, scored as the trial bench; record with its cues")


# -- the learner ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ILCRecord(EngagementRecord):
    """An ILC engagement's record: :func:`trial_record`'s cues, the tracking rms, the score's verdict."""

    rms_fill_bar: float = math.nan
    rms_slip: float = math.nan
    rms_fill_all_bar: float = math.nan
    unsafe: bool = False

    def cues(self) -> EngagementRecord:
        """The record as :func:`trial_record` gave it on the task's side (what the high level reads)."""
        return EngagementRecord(**{f: getattr(self, f) for f in EngagementRecord.__dataclass_fields__})


def ilc_record(inputs: Mapping[str, float], index: int, params: Mapping[str, float]) -> ILCRecord:
    def f(name: str, unit: str) -> float:
        v = float(inputs[ilcrec(name, unit)])
        return math.nan if v == cs.NOT_OBSERVED else v

    base = profile_record(inputs, index, params)
    return ILCRecord(index=index, params=dict(params), **{a: f(n, u) for n, u, a in CUE_FIELDS},
                     rms_fill_bar=f("rms_fill", "bar"), rms_slip=f("rms_slip", "1"),
                     rms_fill_all_bar=f("rms_fill_all", "bar"), unsafe=base.unsafe)


@dataclass(frozen=True)
class ILC2LLearnerConfig:
    """``[task.ilc]``: the high level's keys of :class:`ILC2LConfig`."""

    high_level_every: int = ILC2LConfig.high_level_every
    block_cues: int = ILC2LConfig.block_cues
    drag_bracket: bool = ILC2LConfig.drag_bracket
    two_level: TwoLevelConfig = field(default_factory=scenario_two_level)

    def __post_init__(self):
        try:
            self.ilc_config()
        except ConfigError as e:
            key = e.key[len("ilc."):] if e.key and e.key.startswith("ilc.") else e.key
            raise ConfigError(e.message, key=key) from None

    def ilc_config(self) -> ILC2LConfig:
        return ILC2LConfig(high_level_every=self.high_level_every, block_cues=self.block_cues,
                           drag_bracket=self.drag_bracket, two_level=self.two_level)


class ILC2LLearner(Learner):
    """The 2L-ILC's high level between engagements (:class:`ILCHighLevel`)."""

    diagnostic_names = ("rms_fill[bar]", "rms_slip[1]", "rms_fill_all[bar]", "high_level_updates[1]",
                        "unsafe_engagements[1]")

    def __init__(self, cfg: ILC2LLearnerConfig | None = None):
        self.config = cfg or ILC2LLearnerConfig()
        self.high = ILCHighLevel(self.config.ilc_config())
        super().__init__(self.high.learner.specs)
        self.unsafe_engagements = 0
        self.last: ILCRecord | None = None

    def initial(self) -> dict[str, float]:
        return dict(self.high.params)

    def _propose(self, record: ILCRecord) -> tuple[dict[str, float], str]:
        self.last = record
        self.unsafe_engagements += int(record.unsafe)
        note = f"engagement {record.index}: tracking rms fill {record.rms_fill_bar:.3g} bar, slip {record.rms_slip:.3g}"
        if record.unsafe:
            note += "; unsafe: scored, recorded"
        if self.high.observe(record.cues()):
            note += "; high level: " + ", ".join(f"{k} = {v:.5g}" for k, v in self.high.params.items())
        return dict(self.high.params), note

    def diagnostics(self) -> dict[str, float]:
        r = self.last
        return {"rms_fill[bar]": _obs(r.rms_fill_bar) if r else cs.NOT_OBSERVED,
                "rms_slip[1]": _obs(r.rms_slip) if r else cs.NOT_OBSERVED,
                "rms_fill_all[bar]": _obs(r.rms_fill_all_bar) if r else cs.NOT_OBSERVED,
                "high_level_updates[1]": float(self.high.updates),
                "unsafe_engagements[1]": float(self.unsafe_engagements)}


ILC_RECORD_SIGNALS = (*cs.PREC_SIGNALS, *RECORD_SIGNALS)
