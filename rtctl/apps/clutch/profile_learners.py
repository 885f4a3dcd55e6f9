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

Differences from the trial bench's runs (:mod:`rtctl.apps.clutch.learn.methods`), by design:
no reduced-load safety pre-test (it needs a second output inertia within one run: the plant
has one), and after the search's budget (``generations`` / ``updates``) the learner plays its
answer — the GA's best-so-far chromosome, PGPE's μ — at every further engagement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.learn.current_profile import NAMES, PROFILE_SPECS, as_dict, from_unit
from rtctl.apps.clutch.learn.evaluate import ProfileScore, score_engagement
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
    )


def rekey_config_error(exc: ConfigError, section: str) -> ConfigError:
    """A search config's error keyed ``ga.population`` -> ``population`` (the scenario's parser
    then names it ``task[i].ga.population``)."""
    key = exc.key[len(section) + 1:] if exc.key and exc.key.startswith(section + ".") else exc.key
    return ConfigError(exc.message, key=key)


@dataclass(frozen=True)
class GALearnerConfig(GAConfig):
    """``[task.ga]``: the GA's keys (:class:`~rtctl.apps.clutch.learn.ga.GAConfig`), its seed,
    the reward (B.5) and an optional hot start (``init``: five parameters; ``init_spread``)."""

    seed: int = 0
    reward: RewardConfig = field(default_factory=RewardConfig)
    init: tuple[float, ...] = ()
    init_spread: float = 1.0

    def __post_init__(self):
        try:
            super().__post_init__()
        except ConfigError as e:
            raise rekey_config_error(e, "ga") from None
        _check_init(self.init, self.init_spread)

    def search_config(self) -> GAConfig:
        return GAConfig(**{f: getattr(self, f) for f in GAConfig.__dataclass_fields__})


@dataclass(frozen=True)
class PGPELearnerConfig(PGPEConfig):
    """``[task.pgpe]``: PGPE's keys (:class:`~rtctl.apps.clutch.learn.pgpe.PGPEConfig`), its seed,
    the reward (B.5) and the initial μ (``init``: five parameters; default the profile's
    initial values, :data:`~rtctl.apps.clutch.learn.current_profile.PROFILE_SPECS`)."""

    seed: int = 0
    reward: RewardConfig = field(default_factory=RewardConfig)
    init: tuple[float, ...] = ()

    def __post_init__(self):
        try:
            super().__post_init__()
        except ConfigError as e:
            raise rekey_config_error(e, "pgpe") from None
        _check_init(self.init, 1.0)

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


class _ProfileLearner(Learner):
    """Common part: record -> score (trial bench's code) -> search.tell -> search.ask."""

    diagnostic_names = ("last_reward[1]", "last_log_reward[1]", "best_log_reward[1]", "unsafe_engagements[1]",
                        "search_steps[1]")

    def __init__(self, reward: RewardConfig):
        super().__init__(PROFILE_SPECS)
        self.reward = reward
        self.scores: list[ProfileScore] = []
        self.unsafe_engagements = 0
        self.best_log_reward = -math.inf

    def initial(self) -> dict[str, float]:
        return as_dict(self._next())

    def _propose(self, record: ProfileRecord) -> tuple[dict[str, float], str]:
        theta = np.array([record.params[n] for n in NAMES])
        sc = score_engagement(theta, record.max_abs_jerk, record.engagement_time_s, record.unsafe,
                              record.worst_excess, self.reward)
        self.scores.append(sc)
        note = f"engagement {record.index}: reward {sc.reward:.4g} (ln {sc.log_reward:.4g})"
        if sc.unsafe:
            self.unsafe_engagements += 1
            note += f"; unsafe ({', '.join(record.fault_list) or 'reward not finite'}): scored, discarded"
        elif math.isfinite(sc.log_reward):
            self.best_log_reward = max(self.best_log_reward, sc.log_reward)
        note += self._tell(sc)
        return as_dict(self._next()), note

    def diagnostics(self) -> dict[str, float]:
        last = self.scores[-1] if self.scores else None

        def fin(x):
            return float(x) if x is not None and math.isfinite(x) else cs.NOT_OBSERVED

        return {"last_reward[1]": fin(last.reward if last else None),
                "last_log_reward[1]": fin(last.log_reward if last else None),
                "best_log_reward[1]": fin(self.best_log_reward), "unsafe_engagements[1]": float(self.unsafe_engagements),
                "search_steps[1]": float(self._steps())}


class GALearner(_ProfileLearner):
    """The GA of B.3.1: one chromosome per engagement, a generation per ``population`` engagements."""

    def __init__(self, cfg: GALearnerConfig | None = None):
        cfg = cfg or GALearnerConfig()
        super().__init__(cfg.reward)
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
        super().__init__(cfg.reward)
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
