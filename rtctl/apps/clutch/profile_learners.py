"""GA and PGPE as :class:`~rtctl.apps.clutch.learning.Learner`s of the 100 ms learning supervisor
(thesis B.3.1, B.3.2), on the open-loop current profile the 1 ms profile task plays
(:mod:`rtctl.apps.clutch.profile_task`).

A scenario names the method: ``learner = "ga"`` (table ``[task.ga]``) or ``learner = "pgpe"``
(``[task.pgpe]``) in the ``learning_supervisor`` task. Each engagement's record
(``clutch.prec.*``: the trial bench's score of that engagement) becomes a
:class:`ProfileRecord`; the learner scores it with the trial bench's code
(:func:`rtctl.apps.clutch.learn.evaluate.score_engagement`: (B.5); PGPE's return is ln (B.5),
:func:`rtctl.apps.clutch.learn.pgpe.log_return`), tells the search (the same
:class:`~rtctl.apps.clutch.learn.ga.GASearch` / :class:`~rtctl.apps.clutch.learn.pgpe.PGPESearch`
the trial bench drives) and asks it for the next profile. An unsafe engagement — divergence
or a (5.34)/(5.36) violation — is scored (fitness 0 / the log floor), counted, noted and thus
discarded by the search; nothing raises on it.

The reduced-load safety pre-test (thesis B.4.2: "each set of control signal parameters were
first tested under conditions with a reduced load ... not included in any of the results, nor
counted in the number of trials"), as the trial bench's
:class:`~rtctl.apps.clutch.learn.evaluate.ProfileEvaluator` runs it, but on the one plant of the
run, as a bench does it: with ``pretest = true`` (the default for both, as the comparison's
:mod:`~rtctl.apps.clutch.learn.methods` runs them) every candidate the search asks for is first
issued with the load selection ``<learner>.load_scale[1]`` = ``pretest_load_factor`` (default
0.5); the profile task commands it to the plant at the engagement's bench reset
(``clutch.load_scale[1]``: output inertia J_out × factor). An unsafe pre-test discards the
candidate: it is scored as the bench scores it
(:func:`~rtctl.apps.clutch.learn.evaluate.score_unsafe_pretest`: fitness 0, unsafe), told to the
search and counted as ``pretest_unsafe[1]``, never as a trial, and it is never played at the full
load. A safe pre-test is not told to the search: the same candidate is issued next at the full
load (load 1), and that engagement is the trial the search is told. Pre-tests are counted apart
(``pretests[1]``); ``trials[1]`` and ``unsafe_trials[1]`` count the full-load engagements of the
search's candidates (what "trials to converge" counts). The sequence of candidates, verdicts and
scores equals the bench's ``ProfileEvaluator(pretest=True)`` driving the same search
(tests/test_clutch_profile_runtime.py).

After the search's budget (``generations`` / ``updates``) the learner plays its answer — the
GA's best-so-far chromosome, PGPE's μ — at every further engagement, at the full load, as the
comparison's final engagements are run; with ``pretest = true`` an answer that has not passed a
pre-test in this run (PGPE's μ, or a GA answer that never had a safe trial) is pre-tested first,
and played at the full load only once a pre-test of it was safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.learn.current_profile import NAMES, PROFILE_SPECS, as_dict, from_unit
from rtctl.apps.clutch.learn.evaluate import REDUCED_LOAD_FACTOR, ProfileScore, score_engagement, score_unsafe_pretest
from rtctl.apps.clutch.learn.ga import GAConfig, GASearch
from rtctl.apps.clutch.learn.pgpe import PGPEConfig, PGPESearch, log_return
from rtctl.apps.clutch.learn.reward import RewardConfig
from rtctl.apps.clutch.learning import Learner
from rtctl.errors import ConfigError

LOG_FLOOR_JERK_PER_S2, LOG_FLOOR_ENT_S = 1000.0, 2.5  # PGPE's return of an unsafe engagement (as methods.py)


@dataclass(frozen=True)
class ProfileRecord:
    """One profile engagement as its record reports it (NaN: not observed)."""

    index: int
    params: Mapping[str, float]
    max_abs_jerk: float = math.nan
    engagement_time_s: float = math.nan
    t_contact_s: float = math.nan
    diverged: bool = False
    unsafe: bool = False
    violations: Mapping[str, int] = field(default_factory=dict)
    worst_excess: Mapping[str, float] = field(default_factory=dict)
    samples: int = 0
    load_scale: float = 1.0  # the load it ran at (clutch.prec.load_scale[1]; < 1: a reduced-load pre-test)

    @property
    def faults(self) -> int:
        return int(self.unsafe)

    @property
    def fault_list(self) -> list[str]:
        return [k for k, v in self.violations.items() if v] + (["diverged"] if self.diverged else [])


def profile_record(inputs: Mapping[str, float], index: int, params: Mapping[str, float]) -> ProfileRecord:
    """The :class:`ProfileRecord` of engagement ``index`` from the ``clutch.prec.*`` signals."""
    def f(name: str) -> float:
        v = float(inputs[cs.prec(name)])
        return math.nan if v == cs.NOT_OBSERVED else v

    return ProfileRecord(
        index=index, params=dict(params), max_abs_jerk=f("max_jerk"), engagement_time_s=f("eng_time"),
        t_contact_s=f("t_contact"), diverged=bool(inputs[cs.prec("diverged")] > 0.5),
        unsafe=bool(inputs[cs.prec("unsafe")] > 0.5),
        violations={"i_5_34": int(inputs[cs.prec("n_i_5_34")]), "p_5_34": int(inputs[cs.prec("n_p_5_34")]),
                    "i_5_36": int(inputs[cs.prec("n_i_5_36")])},
        worst_excess={"p_above_14_bar": float(inputs[cs.prec("p_above_14")]),
                      "i_outside_5_36_A": float(inputs[cs.prec("i_outside_5_36")])},
        samples=int(inputs[cs.prec("samples")]),
        load_scale=float(inputs.get(cs.PREC_LOAD_SCALE, 1.0)),
    )


def rekey_config_error(exc: ConfigError, section: str) -> ConfigError:
    """A search config's error keyed ``ga.population`` -> ``population`` (the scenario's parser
    then names it ``task[i].ga.population``)."""
    key = exc.key[len(section) + 1:] if exc.key and exc.key.startswith(section + ".") else exc.key
    return ConfigError(exc.message, key=key)


@dataclass(frozen=True)
class GALearnerConfig(GAConfig):
    """``[task.ga]``: the GA's keys (:class:`~rtctl.apps.clutch.learn.ga.GAConfig`), its seed,
    the reward (B.5), an optional hot start (``init``: five parameters; ``init_spread``) and the
    reduced-load safety pre-test (``pretest``, ``pretest_load_factor`` [1]: the pre-test's
    output inertia as a fraction of the plant's, 0 < f <= 1; see the module doc)."""

    seed: int = 0
    reward: RewardConfig = field(default_factory=RewardConfig)
    init: tuple[float, ...] = ()
    init_spread: float = 1.0
    pretest: bool = True
    pretest_load_factor: float = REDUCED_LOAD_FACTOR

    def __post_init__(self):
        try:
            super().__post_init__()
        except ConfigError as e:
            raise rekey_config_error(e, "ga") from None
        _check_init(self.init, self.init_spread)
        _check_pretest(self.pretest_load_factor)

    def search_config(self) -> GAConfig:
        return GAConfig(**{f: getattr(self, f) for f in GAConfig.__dataclass_fields__})


@dataclass(frozen=True)
class PGPELearnerConfig(PGPEConfig):
    """``[task.pgpe]``: PGPE's keys (:class:`~rtctl.apps.clutch.learn.pgpe.PGPEConfig`), its seed,
    the reward (B.5) and the initial μ (``init``: five parameters; default the profile's
    initial values, :data:`~rtctl.apps.clutch.learn.current_profile.PROFILE_SPECS`) and the
    reduced-load safety pre-test (``pretest``, ``pretest_load_factor``, as ``[task.ga]``)."""

    seed: int = 0
    reward: RewardConfig = field(default_factory=RewardConfig)
    init: tuple[float, ...] = ()
    pretest: bool = True
    pretest_load_factor: float = REDUCED_LOAD_FACTOR

    def __post_init__(self):
        try:
            super().__post_init__()
        except ConfigError as e:
            raise rekey_config_error(e, "pgpe") from None
        _check_init(self.init, 1.0)
        _check_pretest(self.pretest_load_factor)

    def search_config(self) -> PGPEConfig:
        return PGPEConfig(**{f: getattr(self, f) for f in PGPEConfig.__dataclass_fields__})


def _check_init(init, spread: float) -> None:
    if init and (len(init) != len(NAMES) or not all(math.isfinite(v) for v in init)):
        raise ConfigError(f"needs {len(NAMES)} finite values ({', '.join(NAMES)}), got {list(init)}", key="init")
    for s, v in zip(PROFILE_SPECS, init):
        if not s.low <= v <= s.high:
            raise ConfigError(f"{s.name} = {v} outside its range [{s.low}, {s.high}]", key="init")
    if not 0 < spread <= 1:
        raise ConfigError(f"must be in (0, 1], got {spread}", key="init_spread")


def _check_pretest(factor: float) -> None:
    if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not (
            math.isfinite(factor) and 0.0 < factor <= 1.0):
        raise ConfigError(f"the pre-test's output-inertia factor must be in (0, 1], got {factor}",
                          key="pretest_load_factor")


class _ProfileLearner(Learner):
    """Common part: record -> score (trial bench's code) -> search.tell -> search.ask, with the
    reduced-load pre-test of every candidate when ``pretest`` is on (module doc).

    ``stage`` is what the engagement just issued is: ``"pretest"`` (the candidate at the reduced
    load), ``"trial"`` (a candidate at the full load) or ``"answer"`` (the search is done)."""

    diagnostic_names = ("last_reward[1]", "last_log_reward[1]", "best_log_reward[1]", "unsafe_engagements[1]",
                        "search_steps[1]", "pretests[1]", "pretest_unsafe[1]", "trials[1]", "unsafe_trials[1]")
    command_names = (cs.LEARNER_LOAD,)

    def __init__(self, reward: RewardConfig, pretest: bool, pretest_load_factor: float):
        super().__init__(PROFILE_SPECS)
        self.reward = reward
        self.pretest = bool(pretest)
        self.pretest_load_factor = float(pretest_load_factor)
        self.scores: list[ProfileScore] = []  # one per candidate told to the search (and per answer play)
        self.unsafe_engagements = 0  # unsafe engagements, pre-tests and full load (the bench evaluator's `unsafe`)
        self.pretests = 0
        self.pretest_unsafe = 0
        self.trials = 0  # full-load engagements of the search's candidates
        self.unsafe_trials = 0
        self.best_log_reward = -math.inf
        self.stage = "trial"
        self._passed: set[bytes] = set()  # candidates whose pre-test was safe (answer plays)

    def initial(self) -> dict[str, float]:
        return self._issue(self._next())

    def _search_done(self) -> bool:
        return self.search.done  # GASearch / PGPESearch

    def commands(self) -> dict[str, float]:
        """The load selection of the engagement issued last: the pre-test's factor or 1."""
        return {cs.LEARNER_LOAD: self.pretest_load_factor if self.stage == "pretest" else 1.0}

    def _issue(self, theta: np.ndarray) -> dict[str, float]:
        """Issue ``theta`` for the next engagement: first at the reduced load when a pre-test is due."""
        if self._search_done():
            self.stage = "pretest" if self.pretest and theta.tobytes() not in self._passed else "answer"
        else:
            self.stage = "pretest" if self.pretest else "trial"
        return as_dict(theta)

    def _propose(self, record: ProfileRecord) -> tuple[dict[str, float], str]:
        theta = np.array([record.params[n] for n in NAMES])
        if self.stage == "pretest":
            self.pretests += 1
            if not record.unsafe:  # safe: the same candidate at the full load next
                self._passed.add(theta.tobytes())
                params = as_dict(theta)
                self.stage = "answer" if self._search_done() else "trial"
                return params, (f"engagement {record.index}: pre-test at load {record.load_scale:g} safe; "
                                "the candidate is played at the full load next")
            self.pretest_unsafe += 1
            self.unsafe_engagements += 1
            sc = score_unsafe_pretest(theta, record.max_abs_jerk, record.engagement_time_s, record.worst_excess,
                                      self.reward)
            self.scores.append(sc)
            note = (f"engagement {record.index}: pre-test at load {record.load_scale:g} unsafe "
                    f"({', '.join(record.fault_list)}): scored (fitness {sc.fitness:g}), discarded, "
                    "never played at the full load")
            if self._search_done():  # an answer that failed its pre-test is pre-tested again, never played
                return as_dict(theta), note
            note += self._tell(sc)
            return self._issue(self._next()), note
        sc = score_engagement(theta, record.max_abs_jerk, record.engagement_time_s, record.unsafe,
                              record.worst_excess, self.reward)
        self.scores.append(sc)
        note = f"engagement {record.index}: reward {sc.reward:.4g} (ln {sc.log_reward:.4g})"
        if self.stage == "trial":
            self.trials += 1
            self.unsafe_trials += int(sc.unsafe)
        if sc.unsafe:
            self.unsafe_engagements += 1
            note += f"; unsafe ({', '.join(record.fault_list) or 'reward not finite'}): scored, discarded"
        elif math.isfinite(sc.log_reward):
            self.best_log_reward = max(self.best_log_reward, sc.log_reward)
        note += self._tell(sc)
        return self._issue(self._next()), note

    def diagnostics(self) -> dict[str, float]:
        last = self.scores[-1] if self.scores else None

        def fin(x):
            return float(x) if x is not None and math.isfinite(x) else cs.NOT_OBSERVED

        return {"last_reward[1]": fin(last.reward if last else None),
                "last_log_reward[1]": fin(last.log_reward if last else None),
                "best_log_reward[1]": fin(self.best_log_reward), "unsafe_engagements[1]": float(self.unsafe_engagements),
                "search_steps[1]": float(self._steps()), "pretests[1]": float(self.pretests),
                "pretest_unsafe[1]": float(self.pretest_unsafe), "trials[1]": float(self.trials),
                "unsafe_trials[1]": float(self.unsafe_trials)}


class GALearner(_ProfileLearner):
    """The GA of B.3.1: one chromosome per engagement, a generation per ``population`` engagements."""

    def __init__(self, cfg: GALearnerConfig | None = None):
        cfg = cfg or GALearnerConfig()
        super().__init__(cfg.reward, cfg.pretest, cfg.pretest_load_factor)
        self.config = cfg
        init = np.array(cfg.init, float) if cfg.init else None
        self.search = GASearch(cfg.search_config(), cfg.seed, init=init, init_spread=cfg.init_spread)

    def _next(self) -> np.ndarray:
        return self.search.result.best_theta.copy() if self.search.done else self.search.ask()

    def _tell(self, sc: ProfileScore) -> str:
        if self.search.done:
            return "; search done: the best chromosome is played"
        if self.search.tell(sc):
            lo, med, hi = self.search.result.fitness_stats[-1]
            return f"; generation {self.search.generation - 1} closed: fitness min {lo:.3g}, median {med:.3g}, max {hi:.3g}"
        return ""

    def _steps(self) -> int:
        return self.search.generation


class PGPELearner(_ProfileLearner):
    """PGPE of B.3.2 (symmetric sampling by default): one sample per engagement, an update per
    pair (or per sample), μ played after ``updates`` updates."""

    def __init__(self, cfg: PGPELearnerConfig | None = None):
        cfg = cfg or PGPELearnerConfig()
        super().__init__(cfg.reward, cfg.pretest, cfg.pretest_load_factor)
        self.config = cfg
        init = np.array(cfg.init, float) if cfg.init else np.array([s.initial for s in PROFILE_SPECS])
        self.log_floor = cfg.reward.log_reward(LOG_FLOOR_JERK_PER_S2, LOG_FLOOR_ENT_S)
        self.search = PGPESearch(cfg.search_config(), cfg.seed, init=init, log_floor=self.log_floor)

    def _next(self) -> np.ndarray:
        return from_unit(self.search.mu) if self.search.done else self.search.ask()

    def _tell(self, sc: ProfileScore) -> str:
        if self.search.done:
            return "; search done: μ is played"
        ret = log_return(sc, self.log_floor)
        if self.search.tell(sc):
            return f"; return {ret:.4g}; update {self.search.updates - 1}: σ mean {float(np.mean(self.search.sigma)):.3g}"
        return f"; return {ret:.4g}"

    def _steps(self) -> int:
        return self.search.updates
