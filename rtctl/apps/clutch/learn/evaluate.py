"""Score one five-parameter current profile on the simulated clutch (GA and PGPE trials).

:class:`ProfileEvaluator` clips the parameters to their physical ranges (and, through
:class:`CurrentProfile`, the current to (5.34)), optionally runs the reduced-load safety
pre-test first (thesis B.4.2: "each set of control signal parameters were first tested under
conditions with a reduced load"; counted separately, never as a trial), runs the trial and
turns it into (B.5). A trial that diverges or violates (5.34)/(5.36) — at the pre-test or at
the real load — is returned with ``unsafe`` set and ``fitness`` = UNSAFE_REWARD; its raw
reward is kept for the record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rtctl.apps.clutch.learn.bench import Conditions, TrialResult, run_trial
from rtctl.apps.clutch.learn.current_profile import HIGH, LOW, CurrentProfile
from rtctl.apps.clutch.learn.reward import UNSAFE_REWARD, RewardConfig

REDUCED_LOAD_FACTOR = 0.5


@dataclass
class ProfileScore:
    theta: np.ndarray  # the clipped parameters that ran
    fitness: float  # what the search uses
    reward: float  # (B.5) of the trial (NaN if it diverged)
    unsafe: bool
    pretest_unsafe: bool
    max_abs_jerk: float
    engagement_time_s: float
    worst_excess: dict
    ran_full_load: bool
    log_reward: float = math.nan  # ln (B.5), computed without underflow

    def as_dict(self) -> dict:
        f = lambda x: float(x) if math.isfinite(x) else None  # noqa: E731
        return {"theta": [float(v) for v in self.theta], "fitness": f(self.fitness), "reward": f(self.reward),
                "unsafe": self.unsafe, "pretest_unsafe": self.pretest_unsafe, "max_abs_jerk": f(self.max_abs_jerk),
                "engagement_time_s": f(self.engagement_time_s), "worst_excess": self.worst_excess,
                "ran_full_load": self.ran_full_load}


class ProfileEvaluator:
    """Trials of current profiles at ``cond``; counts trials, pre-tests and unsafe trials.

    ``pretest_load_factor``: the pre-test's output inertia, × ``cond.J_out_kgm2``. ``trial``:
    what runs one engagement, ``trial(current_A, conditions) -> TrialResult`` (default
    :func:`~rtctl.apps.clutch.learn.bench.run_trial` on a fresh plant; a test replays a run's
    plant into it)."""

    def __init__(self, cond: Conditions, reward: RewardConfig, *, pretest: bool = True,
                 pretest_load_factor: float = REDUCED_LOAD_FACTOR,
                 trial: Callable[[np.ndarray, Conditions], TrialResult] = run_trial):
        self.cond = cond
        self.reward = reward
        self.pretest = pretest
        self.pretest_load_factor = pretest_load_factor
        self.trial = trial
        self.trials = 0  # engagements at the real load (what "trials to converge" counts)
        self.pretests = 0
        self.unsafe = 0
        self.last_trial: TrialResult | None = None

    def __call__(self, theta) -> ProfileScore:
        th = np.clip(np.asarray(theta, float), LOW, HIGH)
        if not np.all(np.isfinite(th)):
            th = np.where(np.isfinite(th), th, 0.5 * (LOW + HIGH))  # a search that produced NaN: scored at mid-range
        prof = CurrentProfile.from_vector(th).current_A
        if self.pretest:
            self.pretests += 1
            pre = self.trial(prof, self.cond.reduced_load(self.pretest_load_factor))
            if pre.unsafe:
                self.unsafe += 1
                return score_unsafe_pretest(th, pre.max_abs_jerk, pre.engagement_time_s, pre.worst_excess, self.reward)
        self.trials += 1
        tr = self.trial(prof, self.cond)
        self.last_trial = tr
        sc = score_engagement(th, tr.max_abs_jerk, tr.engagement_time_s, tr.unsafe, tr.worst_excess, self.reward)
        if sc.unsafe:
            self.unsafe += 1
        return sc


def score_unsafe_pretest(theta, max_abs_jerk: float, engagement_time_s: float, worst_excess: dict,
                         reward: RewardConfig) -> ProfileScore:
    """The score of a candidate whose reduced-load pre-test was unsafe (thesis B.4.2): fitness
    UNSAFE_REWARD, ``unsafe`` and ``pretest_unsafe`` set, not run at the full load; the raw
    (B.5) of the pre-test kept for the record. The trial bench's evaluator and the runtime's
    profile learners (:mod:`rtctl.apps.clutch.profile_learners`) both score through this."""
    return ProfileScore(np.asarray(theta, float), UNSAFE_REWARD, reward.reward(max_abs_jerk, engagement_time_s), True,
                        True, max_abs_jerk, engagement_time_s, dict(worst_excess), False,
                        reward.log_reward(max_abs_jerk, engagement_time_s))


def score_engagement(theta, max_abs_jerk: float, engagement_time_s: float, unsafe: bool, worst_excess: dict,
                     reward: RewardConfig) -> ProfileScore:
    """(B.5) of one full-load engagement of profile ``theta`` from its measured figures — the
    trial bench's evaluator and the runtime's profile learners (:mod:`rtctl.apps.clutch.profile_learners`)
    both score through this. An engagement that was unsafe ((5.34)/(5.36), divergence) or whose
    reward is not finite gets the fitness UNSAFE_REWARD; its raw reward is kept."""
    r = reward.reward(max_abs_jerk, engagement_time_s)
    lr = reward.log_reward(max_abs_jerk, engagement_time_s)
    unsafe = bool(unsafe) or not math.isfinite(lr)
    return ProfileScore(np.asarray(theta, float), UNSAFE_REWARD if unsafe else r, r, unsafe, False, max_abs_jerk,
                        engagement_time_s, dict(worst_excess), True, lr)
