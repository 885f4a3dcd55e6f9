"""One learning run per method and seed: nominal (40 °C, 8.4 kg m²) from the method's poor
start, then 70 °C and 28.6 kg m², each hot-started from the method's nominal result (thesis
5.7.4 / B.4). Every method returns the same record (:func:`run_method`), judged by the shared
convergence criterion (:mod:`rtctl.apps.clutch.convergence`) on the parameters it learns:

* ``2l_nmpc``: the 2L-NMPC scenario (rtctl/scenarios/clutch_2l.toml) on the simulated clock,
  the full rate-group runtime, p_wid, p_low, s_init, ṡ_init per engagement;
* ``2l_ilc``: :mod:`.ilc_clutch`, the same four high-level parameters per trial;
* ``io``: :mod:`.io_clutch`, p1, s_trans, v_trans and the planned fill duration per trial;
* ``ga``: :mod:`.ga`, the best-so-far profile per generation (trials = generations × population);
* ``pgpe``: :mod:`.pgpe`, μ per update (trials = 2 × pairs_per_update per symmetric update).

The figures of an engagement after convergence (``max_abs_jerk``, ``engagement_time_s``) are the
medians over the last ``FINAL_WINDOW`` engagements of the run, safe or not (``final_unsafe`` says
how many of them were unsafe); for GA/PGPE the engagements of the final answer, re-run
``FINAL_WINDOW`` times with fresh noise seeds.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from rtctl.apps.clutch import convergence
from rtctl.apps.clutch.learn.bench import Conditions, run_trial
from rtctl.apps.clutch.learn.current_profile import PROFILE_SPECS, CurrentProfile, as_dict, ranges
from rtctl.apps.clutch.learn.evaluate import ProfileEvaluator
from rtctl.apps.clutch.learn.ga import GAConfig, run_ga
from rtctl.apps.clutch.learn.ilc_clutch import ILC2LConfig, run_2l_ilc
from rtctl.apps.clutch.learn.io_clutch import IO_RANGES, IOConfig, run_io
from rtctl.apps.clutch.learn.pgpe import PGPEConfig, run_pgpe
from rtctl.apps.clutch.learn.reward import RewardConfig
from rtctl.apps.clutch.learning import TwoLevelConfig

METHODS = ("2l_nmpc", "2l_ilc", "io", "ga", "pgpe")
FINAL_WINDOW = 5
NOMINAL = dict(temperature_C=40.0, J_out_kgm2=8.4)
HOT = dict(temperature_C=70.0, J_out_kgm2=8.4)
HEAVY = dict(temperature_C=40.0, J_out_kgm2=28.6)


@dataclass(frozen=True)
class Budget:
    """Trials per run (nominal / each robustness run) and the searches' sizes."""

    trials_nominal: int = 40
    trials_robust: int = 20
    ga: GAConfig = field(default_factory=lambda: GAConfig(population=50, generations=20))
    ga_robust_generations: int = 8
    ga_hot_spread: float = 0.3
    pgpe: PGPEConfig = field(default_factory=PGPEConfig)
    pgpe_robust_updates: int = 30
    pgpe_hot_sigma: float = 0.05
    reward: RewardConfig = field(default_factory=RewardConfig)
    ilc: ILC2LConfig = field(default_factory=ILC2LConfig)
    io: IOConfig = field(default_factory=IOConfig)
    nmpc_engagements_nominal: int = 25
    nmpc_engagements_robust: int = 12


def _ranges_2l() -> dict:
    specs = TwoLevelConfig().specs()
    return {s.name: (s.low, s.high) for s in specs}


def _med(x):
    x = [v for v in x if v is not None and math.isfinite(v)]
    return float(np.median(x)) if x else None


def _summary(history: list, rngs: dict, trials_per_step: int, trials: list) -> dict:
    k = convergence.engagements_to_converge(history, rngs)
    last = trials[-FINAL_WINDOW:]
    return {
        "final_unsafe": int(sum(1 for t in last if t["unsafe"])),
        "trials_to_converge": None if k is None else int(k * trials_per_step),
        "steps_to_converge": k,
        "unsafe_trials": int(sum(1 for t in trials if t["unsafe"])),
        "trials": len(trials),
        "max_abs_jerk": _med([t["max_abs_jerk"] for t in last]),
        "engagement_time_s": _med([t["engagement_time_s"] for t in last]),
        "worst_p_above_14_bar": max([t["worst_excess"].get("p_above_14_bar", 0.0) for t in trials] or [0.0]),
        "worst_i_outside_5_36_A": max([t["worst_excess"].get("i_outside_5_36_A", 0.0) for t in trials] or [0.0]),
        "final_params": history[-1] if history else None,
    }


def _final_engagements(theta, cond_kw, seed) -> list:
    out = []
    for j in range(FINAL_WINDOW):
        tr = run_trial(CurrentProfile.from_vector(theta).current_A, Conditions(**cond_kw, noise_seed=seed * 1000 + 900 + j))
        out.append(tr.summary())
    return out


def _run_model_free(method: str, b: Budget, seed: int) -> dict:
    out = {}
    rngs = ranges()
    state = None
    for cname, ckw in (("nominal", NOMINAL), ("hot", HOT), ("heavy", HEAVY)):
        cond = Conditions(**ckw, noise_seed=seed)
        ev = ProfileEvaluator(cond, b.reward, pretest=True)
        if method == "ga":
            # hot start: the population drawn within ± ga_hot_spread/2 of each range around the nominal
            # answer, the mutation step scaled alike (a step of the full-range size would leave it)
            cfg = b.ga if cname == "nominal" else GAConfig(**{
                **asdict(b.ga), "generations": b.ga_robust_generations,
                "mutation_sigma": b.ga.mutation_sigma * b.ga_hot_spread,
                "mutation_sigma_min": min(b.ga.mutation_sigma_min, b.ga.mutation_sigma * b.ga_hot_spread)})
            res = run_ga(ev, cfg, seed, init=state, init_spread=b.ga_hot_spread if state is not None else 1.0)
            hist = [as_dict(t) for t in res.best_per_generation]
            step = cfg.population
            final = res.best_theta
            curve = res.fitness_stats
        else:
            cfg = b.pgpe if cname == "nominal" else PGPEConfig(**{**asdict(b.pgpe), "updates": b.pgpe_robust_updates})
            init = state if state is not None else np.array([s.initial for s in PROFILE_SPECS])
            res = run_pgpe(ev, cfg, seed, init=init, log_floor=b.reward.log_reward(1000.0, 2.5),
                           sigma0=b.pgpe_hot_sigma if state is not None else None)
            hist = [as_dict(t) for t in res.mu_per_update]
            step = (2 if cfg.symmetric else 1) * int(cfg.pairs_per_update)
            final = res.final_theta
            curve = [float(r) for r in res.rewards]
        trials = [dict(s.as_dict(), unsafe=s.unsafe, worst_excess=s.worst_excess) for s in res.scores]
        summ = _summary(hist, rngs, step, trials)
        fin = _final_engagements(final, ckw, seed)
        summ["max_abs_jerk"] = _med([t["max_abs_jerk"] for t in fin])
        summ["engagement_time_s"] = _med([t["engagement_time_s"] for t in fin])
        summ["final_unsafe"] = sum(1 for t in fin if t["unsafe"])
        summ.update(trials_run=ev.trials, safety_pretests=ev.pretests, unsafe_trials=ev.unsafe)
        summ["history"] = hist
        summ["curve"] = curve
        summ["trial_jerk"] = [t["max_abs_jerk"] for t in trials]
        summ["trial_time"] = [t["engagement_time_s"] for t in trials]
        out[cname] = summ
        if cname == "nominal":
            state = np.asarray(final, float)
    return out


def _run_ilc(b: Budget, seed: int) -> dict:
    out, start = {}, None
    rngs = _ranges_2l()
    for cname, ckw in (("nominal", NOMINAL), ("hot", HOT), ("heavy", HEAVY)):
        n = b.trials_nominal if cname == "nominal" else b.trials_robust
        r = run_2l_ilc(b.ilc, Conditions(**ckw, noise_seed=seed), n, start=start)
        s = _summary(r.params, rngs, 1, r.trials)
        s.update(history=r.params, curve=[list(t) for t in r.tracking_rms], design_check=r.design_check,
                 trial_jerk=[t["max_abs_jerk"] for t in r.trials], trial_time=[t["engagement_time_s"] for t in r.trials])
        out[cname] = s
        if cname == "nominal":
            start = r.final_state
    return out


def _run_io(b: Budget, seed: int) -> dict:
    out, start = {}, None
    for cname, ckw in (("nominal", NOMINAL), ("hot", HOT), ("heavy", HEAVY)):
        n = b.trials_nominal if cname == "nominal" else b.trials_robust
        r = run_io(b.io, Conditions(**ckw, noise_seed=seed), n, start=start)
        s = _summary(r.params, IO_RANGES, 1, r.trials)
        s.update(infeasible_solves=sum(1 for j in r.j_max_planned if j is None), undone_steps=r.undone_steps)
        s.update(history=r.params, curve=[list(t) for t in r.prediction_error], models=r.models,
                 trial_jerk=[t["max_abs_jerk"] for t in r.trials], trial_time=[t["engagement_time_s"] for t in r.trials])
        out[cname] = s
        if cname == "nominal":
            start = r.final_state
    return out


def _run_nmpc(b: Budget, seed: int, run_dir) -> dict:
    from pathlib import Path

    from rtctl.apps.clutch.metrics import constraint_check, engagements
    from rtctl.apps.clutch.scenarios import clutch_scenario
    from rtctl.rig.run import run_scenario
    from rtctl.runtime.recorder import load_run

    out = {}
    rngs = _ranges_2l()
    initial = None
    base = Path(run_dir) / f"2l_nmpc_seed{seed}"
    for cname, ckw in (("nominal", NOMINAL), ("hot", HOT), ("heavy", HEAVY)):
        n = b.nmpc_engagements_nominal if cname == "nominal" else b.nmpc_engagements_robust
        plant = {**ckw, "noise_seed": int(seed)}
        scen = clutch_scenario(output_dir=str(base), name=f"learn-{cname}", n_engagements=n, plant=plant, initial=initial)
        r = run_scenario(scen, run_dir=base / cname)
        run = load_run(r.result.run_dir)
        engs = engagements(run)
        chk = constraint_check(run)
        trials = [{"max_abs_jerk": e.max_abs_jerk, "engagement_time_s": e.engagement_time_s,
                   "unsafe": bool(e.faults), "worst_excess": {}} for e in engs]
        hist = [e.params for e in engs]
        s = _summary(hist, rngs, 1, trials)
        # unsafe: an engagement with a fault, or the run's (5.34)/(5.36) samples (not split per engagement)
        s["constraint_violation_samples"] = int(chk["violations"])
        s["worst_p_above_14_bar"] = max(0.0, float(chk["p_max_bar"]) - 14.0) if math.isfinite(chk["p_max_bar"]) else None
        s.update(history=hist, curve=[], trial_jerk=[t["max_abs_jerk"] for t in trials],
                 trial_time=[t["engagement_time_s"] for t in trials])
        out[cname] = s
        if cname == "nominal" and hist:
            initial = dict(hist[-1])
    return out


def run_method(method: str, seed: int, budget: Budget, run_dir: str) -> dict:
    """One method, one seed: {"nominal": ..., "hot": ..., "heavy": ...} (see module doc)."""
    if method == "2l_nmpc":
        return _run_nmpc(budget, seed, run_dir)
    if method == "2l_ilc":
        return _run_ilc(budget, seed)
    if method == "io":
        return _run_io(budget, seed)
    if method in ("ga", "pgpe"):
        return _run_model_free(method, budget, seed)
    raise ValueError(f"unknown learning method '{method}' (known: {', '.join(METHODS)})")
