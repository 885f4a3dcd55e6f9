"""Open-loop current-profile engagements in the rate-group runtime (thesis B.3, fig. B.4).

:class:`OpenLoopEngagementTask` is the common part of the runtime's open-loop engagements (the
IO plan task, :mod:`rtctl.apps.clutch.io_runtime`, is the other one). :class:`ClutchProfileTask`
is the low-level task of the model-free baselines (GA, PGPE): in the plant's 1 ms group it plays
the five-parameter current profile of :mod:`rtctl.apps.clutch.learn.current_profile` —
clipped to the parameter ranges and, sample by sample, to the actuator limits of (5.34) —
during each engagement, samples the plant, scores the engagement exactly as the trial bench
does (:func:`rtctl.apps.clutch.learn.bench.score_trial`: max |jerk|, engagement time, (5.34)
and (5.36), divergence) and publishes the score as the engagement record ``clutch.prec.*``
(:data:`rtctl.apps.clutch.signals.PREC_FIELDS`). The 100 ms learning supervisor turns that
record into the next profile (:mod:`rtctl.apps.clutch.profile_learners`); the start handshake
is the sequencer's: the next engagement starts once ``<learner>.for_engagement[1]`` equals its
index, so the sim and the real clock run the same sequence.

An engagement, as the trial bench runs one (:func:`~rtctl.apps.clutch.learn.bench.run_trial`):

* PRE (1): a bench-reset pulse in the first release, then 0 A for ``T_PRE_S`` in all
  (the bench's pre-roll; the input speed over its last ``W_IN_BASE_S`` is the torque cue's
  reference, ``TrialResult.w_in_base_rpm``, as on the bench);
* PLAY (2): the profile's sample k is commanded in the k-th release of the phase; the plant's
  reading one release later is sample k (what the bench records after its step k). The phase
  ends after the sample at lock-up + the jerk window + 5 ms (the bench's stop rule,
  :func:`~rtctl.apps.clutch.learn.bench.trial_should_stop`) or after ``t_max_s`` (no lock-up:
  diverged);
* DONE (3): the samples are scored (one O(n) pass in that release: a zero-phase filter over
  at most ``t_max_s`` of samples; the overrun policy of the scenario is ``late``) and the record
  is published; then IDLE (0): 0 A for at least ``rest_s``, until the handshake.

Contact (where (5.36) starts) and lock-up come from the plant's ground truth
(``clutch.contact_true[1]``, ``clutch.locked_true[1]``, and ``clutch.p_line_true[bar]`` for (5.34)), as on the trial bench: the score is the
evaluator's, not a measurement a learner could make on the rig. A non-finite sensor reading
is stored as it is: the engagement is then scored as diverged (unsafe), recorded and discarded
by the learner; it never stops the task.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.learn.bench import (T_MAX_S, T_PRE_S, TS_S, W_IN_BASE_S, TrialResult, applied_current,
                                          score_trial, trial_should_stop)
from rtctl.apps.clutch.learn.current_profile import HIGH, LOW, NAMES, CurrentProfile
from rtctl.errors import ModelError
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import FaultCode, FaultPolicy, OverrunPolicy, Task, TaskCounters

PH_IDLE, PH_PRE, PH_PLAY, PH_DONE = 0, 1, 2, 3


@dataclass(frozen=True, kw_only=True)
class ClutchProfileConfig(TaskCommon):
    learner: str = "learn"  # prefix of the supervisor's parameter signals
    first_start_s: float = 0.5  # the first engagement starts no earlier (the supervisor's first publication)
    rest_s: float = 0.2  # 0 A between engagements, at least this long
    t_max_s: float = T_MAX_S  # an engagement not locked up by then has diverged (the bench's limit)
    n_engagements: int = 0  # 0: keep engaging until the run ends
    overrun_policy: OverrunPolicy = OverrunPolicy.LATE
    fault_policy: FaultPolicy = FaultPolicy.HOLD

    def __post_init__(self):
        if abs(self.period_s - TS_S) > 1e-12:
            raise ModelError(f"task '{self.name}': period_ms must be {TS_S * 1e3:g} (the trial bench's sample time), "
                             f"got {self.period_ms}")
        for k in ("first_start_s", "rest_s", "t_max_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ModelError(f"task '{self.name}': {k} must be > 0, got {v}")
        if self.n_engagements < 0:
            raise ModelError(f"task '{self.name}': n_engagements must be >= 0, got {self.n_engagements}")


class ProfileCounters(TaskCounters):
    def __init__(self):
        super().__init__()
        self.engagements = 0
        self.unsafe_engagements = 0
        self.diverged_engagements = 0
        self.nonfinite_sensor_samples = 0
        self.reduced_load_engagements = 0  # profile task: engagements at load_scale < 1 (safety pre-tests)
        self.unsafe_reduced_load_engagements = 0


class OpenLoopEngagementTask(Task):
    """An open-loop current signal per engagement, scored as the trial bench scores a trial.

    Subclasses say which current (``_latch``: from the learner's signals at the engagement's
    start), which of its values to publish while it runs (``latched_signals``) and what the record
    carries besides the score (``extra_record_signals``, ``_extra_record``)."""

    SENSORS = (cs.P, cs.W_IN, cs.W_OUT, cs.TORQUE, cs.CONTACT_TRUE, cs.LOCKED_TRUE, cs.P_LINE_TRUE)

    def __init__(self, cfg: ClutchProfileConfig, plan_inputs: tuple[str, ...], latched_signals: tuple[str, ...],
                 extra_record_signals: tuple[str, ...] = ()):
        self.cfg = cfg
        self._params_in = tuple(plan_inputs)
        self._for = cs.learned(cfg.learner, "for_engagement[1]")
        self._latched = tuple(latched_signals)
        self._extra = tuple(extra_record_signals)
        outputs = (cs.I_CMD, cs.RESET, cs.PROFILE_PHASE, cs.T_ENG, cs.ENG_INDEX, *self._latched, *cs.PREC_SIGNALS,
                   *self._extra)
        super().__init__(cfg.name, (*self.SENSORS, *self._params_in, self._for), outputs,
                         fault_policy=cfg.fault_policy, overrun_policy=cfg.overrun_policy,
                         mode_outputs=(cs.PROFILE_PHASE,))
        self.counters = ProfileCounters()

    # -- the method's part ---------------------------------------------------------------
    @abstractmethod
    def _latch(self, inputs: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, float | None]:
        """(current at 1 ms as :func:`~rtctl.apps.clutch.learn.bench.applied_current` gives it, the
        values of ``latched_signals``, where (5.36) starts: s from the command, or None = at the
        true contact)."""

    def _extra_record(self, r: TrialResult) -> np.ndarray:
        """Values of ``extra_record_signals`` for the closed engagement ``r``."""
        return np.zeros(0)

    def configure(self) -> None:
        cfg = self.cfg
        self.n_max = int(round(cfg.t_max_s / TS_S))
        self.n_pre = int(round(T_PRE_S / TS_S))
        self.n_first = int(round(cfg.first_start_s / TS_S))
        self.n_rest = max(1, int(round(cfg.rest_s / TS_S)))
        self.t_grid = np.arange(self.n_max) * TS_S
        self.u = np.zeros(self.n_max)
        self.buf = {k: np.full(self.n_max, np.nan) for k in ("p", "pt", "s", "tq", "ct", "lk", "wi")}
        self.phase = PH_IDLE
        self.k_phase = 0
        self.k_total = 0
        self.eng_index = 0
        self.k_cmd = 0
        self.lock_k: int | None = None
        self.t_start = 0.0
        self.rec = {f: cs.NOT_OBSERVED for f, _ in cs.PREC_FIELDS}
        self.rec["count"] = 0.0
        self.theta = np.zeros(len(self._latched))
        self.extra = np.full(len(self._extra), cs.NOT_OBSERVED)
        self.slip_start_s: float | None = None
        self.w_pre: list[float] = []
        # warm the scoring path (filter design, zero-phase filter) here, not in the first closing release
        n = 200
        warm = TrialResult(self.t_grid[:n].copy(), np.zeros(n), np.zeros(n), np.linspace(1.0, 0.0, n), np.zeros(n),
                           np.zeros(n), (np.arange(n) > n // 2).astype(float), np.full(n, 800.0))
        score_trial(warm, n // 2 + 1, None)

    def _check_inputs(self, inputs: Mapping[str, float]) -> tuple[FaultCode, str] | None:
        """Sensor readings go into the engagement's samples as they are (a non-finite one makes the
        engagement diverged, scored and discarded); the learner's signals are checked as usual."""
        for name in (*self._params_in, self._for):
            if not math.isfinite(inputs[name]):
                self.counters.nan_inputs += 1
                return FaultCode.NAN_INPUT, f"non-finite input {name}={inputs[name]}"
        return None

    def _enter(self, phase: int) -> None:
        self.phase = phase
        self.k_phase = 0

    def _start(self, inputs: Mapping[str, float]) -> None:
        """Latch the current the supervisor published for this engagement."""
        self.u[:], self.theta, self.slip_start_s = self._latch(inputs)
        for b in self.buf.values():
            b.fill(np.nan)
        self.k_cmd = 0
        self.lock_k = None
        self.w_pre = []

    def _store(self, k: int, inputs: Mapping[str, float]) -> None:
        b = self.buf
        w_in = inputs[cs.W_IN]
        b["p"][k], b["pt"][k], b["tq"][k], b["wi"][k] = inputs[cs.P], inputs[cs.P_LINE_TRUE], inputs[cs.TORQUE], w_in
        b["ct"][k], b["lk"][k] = inputs[cs.CONTACT_TRUE], inputs[cs.LOCKED_TRUE]
        b["s"][k] = (w_in - inputs[cs.W_OUT]) / w_in if w_in > 1.0 else math.nan  # as run_trial
        if not all(math.isfinite(inputs[s]) for s in (cs.P, cs.W_IN, cs.W_OUT)):
            self.counters.nonfinite_sensor_samples += 1
        if self.lock_k is None and b["lk"][k] > 0.5:
            self.lock_k = k

    def _close(self, n: int, t_s: float) -> None:
        b = self.buf
        w_base = float(np.mean(self.w_pre[-int(round(W_IN_BASE_S / TS_S)):])) if self.w_pre else math.nan
        r = TrialResult(self.t_grid[:n].copy(), self.u[:n].copy(), b["p"][:n].copy(), b["s"][:n].copy(),
                        b["tq"][:n].copy(), np.nan_to_num(b["ct"][:n]), np.nan_to_num(b["lk"][:n]), b["wi"][:n].copy(),
                        w_in_base_rpm=w_base, p_true_bar=b["pt"][:n].copy())
        score_trial(r, self.lock_k, self.slip_start_s)
        c = self.counters
        c.engagements += 1
        c.unsafe_engagements += int(r.unsafe)
        c.diverged_engagements += int(r.diverged)
        if r.unsafe:
            bad = [k for k, v in r.violations.items() if v] + (["diverged"] if r.diverged else [])
            c.last_fault = f"t={t_s:.3f}s engagement {self.eng_index}: unsafe ({', '.join(bad)})"

        def v(x):
            return float(x) if math.isfinite(x) else cs.NOT_OBSERVED

        self.rec.update({
            "count": float(self.eng_index + 1), "t_start": self.t_start, "max_jerk": v(r.max_abs_jerk),
            "eng_time": v(r.engagement_time_s), "t_contact": v(r.t_contact_s), "diverged": float(r.diverged),
            "unsafe": float(r.unsafe), "n_i_5_34": float(r.violations["i_5_34"]),
            "n_p_5_34": float(r.violations["p_5_34"]), "n_i_5_36": float(r.violations["i_5_36"]),
            "p_above_14": float(r.worst_excess["p_above_14_bar"]),
            "i_outside_5_36": float(r.worst_excess["i_outside_5_36_A"]), "samples": float(n),
        })
        self.last_trial = r
        if self._extra:
            self.extra = np.asarray(self._extra_record(r), float)
        self.eng_index += 1

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        cfg = self.cfg
        self.k_total += 1
        self.k_phase += 1
        i_cmd, reset = 0.0, 0.0
        if self.phase == PH_DONE:
            self._enter(PH_IDLE)
            self.k_phase = 1
        if self.phase == PH_IDLE:
            ready = (self.k_phase > self.n_rest and self.k_total > self.n_first
                     and int(inputs[self._for]) == self.eng_index
                     and (cfg.n_engagements == 0 or self.eng_index < cfg.n_engagements))
            if ready:
                self._start(inputs)
                self._enter(PH_PRE)
                self.k_phase = 1
        if self.phase == PH_PRE:
            if self.k_phase == 1:
                reset = 1.0  # the bench's reset, with 0 A, in the pre-roll's first step
            else:  # the reading after pre-roll step k_phase - 1 (the bench's w_pre; the last one in the
                self.w_pre.append(float(inputs[cs.W_IN]))  # release that starts PLAY, k_phase = n_pre + 1)
            if self.k_phase > self.n_pre:
                self._enter(PH_PLAY)
                self.t_start = t_s
        if self.phase == PH_PLAY:
            if self.k_cmd > 0:  # this reading follows the step with sample k_cmd - 1
                k = self.k_cmd - 1
                self._store(k, inputs)
                if trial_should_stop(k, self.lock_k) or k + 1 >= self.n_max:
                    self._close(k + 1, t_s)
                    self._enter(PH_DONE)
            if self.phase == PH_PLAY:
                i_cmd = float(self.u[self.k_cmd])
                self.k_cmd += 1
        out = {cs.I_CMD: i_cmd, cs.RESET: reset, cs.PROFILE_PHASE: float(self.phase),
               cs.T_ENG: self.k_cmd * TS_S if self.phase == PH_PLAY else 0.0, cs.ENG_INDEX: float(self.eng_index)}
        return self._with_record(out)

    def _with_record(self, out: dict[str, float]) -> dict[str, float]:
        """``out`` plus the latched parameters, the last engagement's record and the extra record signals."""
        for sig, v in zip(self._latched, self.theta):
            out[sig] = float(v)
        for (f, _), sig in zip(cs.PREC_FIELDS, cs.PREC_SIGNALS):
            out[sig] = float(self.rec[f])
        for sig, v in zip(self._extra, self.extra):
            out[sig] = float(v)
        return out

    def safe_outputs(self) -> dict[str, float]:
        out = {s: 0.0 for s in self.outputs}
        return self._with_record(out) if hasattr(self, "rec") else out


class ClutchProfileTask(OpenLoopEngagementTask):
    """Plays fig. B.4's current profile per engagement and publishes the trial bench's score.

    The load: the learner's ``<learner>.load_scale[1]`` is latched with the profile at the
    engagement's start and commanded as the plant's load selection ``clutch.load_scale[1]``
    from that release on (the plant reads it at the pre-roll's bench reset only: the output
    inertia of this engagement is J_out × load_scale). Below 1 the engagement is the
    reduced-load safety pre-test of thesis B.4.2; the record says which load it ran at
    (``clutch.prec.load_scale[1]``), and the task counts such engagements apart
    (``reduced_load_engagements``, ``unsafe_reduced_load_engagements``)."""

    def __init__(self, cfg: ClutchProfileConfig):
        super().__init__(cfg, (*(cs.learned(cfg.learner, n) for n in NAMES), cs.learned(cfg.learner, cs.LEARNER_LOAD)),
                         (*(cs.profile_param(n) for n in NAMES), cs.LOAD_SCALE), (cs.PREC_LOAD_SCALE,))

    def configure(self) -> None:
        super().configure()
        self.theta = np.r_[np.zeros(len(NAMES)), 1.0]  # the full load until the first engagement latches one

    def _latch(self, inputs: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, float | None]:
        """The profile the supervisor published, clipped to the ranges (as the bench's evaluator),
        and its load; (5.36) from the true contact (an open-loop profile has no phases)."""
        theta = np.clip(np.array([float(inputs[s]) for s in self._params_in[:len(NAMES)]]), LOW, HIGH)
        load = float(inputs[self._params_in[-1]])
        return applied_current(CurrentProfile.from_vector(theta).current_A, self.cfg.t_max_s), np.r_[theta, load], None

    def _extra_record(self, r: TrialResult) -> np.ndarray:
        load = float(self.theta[-1])
        if load < 1.0:
            self.counters.reduced_load_engagements += 1
            self.counters.unsafe_reduced_load_engagements += int(r.unsafe)
        return np.array([load])


def build_profile_task(cfg: ClutchProfileConfig) -> ClutchProfileTask:
    return ClutchProfileTask(cfg)


TASK_TYPE = TaskType(ClutchProfileConfig, build_profile_task,
                     "open-loop current profile of fig. B.4 per engagement, scored as the trial bench (GA, PGPE)")
