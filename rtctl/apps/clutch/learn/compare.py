"""The comparison of appendix B: all five methods over seeds, as a campaign on the Dask engine.

:func:`run_comparison` submits one case per (method, seed) to :class:`rtctl.campaign.executor.
DaskPool` (a LocalCluster of ``workers`` processes, or a scheduler by address), collects the
records of :func:`.methods.run_method` and reduces them to the reproduction keys
(:func:`reduce_keys`) and the thesis's orderings (:func:`orderings`). A case that fails (an
exception inside a method) is reported under ``failed_cases``; it never stops the others.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from rtctl.apps.clutch.learn.methods import METHODS, Budget, run_method

KEYS = ("max_abs_jerk", "engagement_time_s", "trials_to_converge", "unsafe_trials", "hot_trials_to_reconverge",
        "heavy_trials_to_reconverge")
MODEL_BASED = ("2l_nmpc", "2l_ilc", "io")
MODEL_FREE = ("ga", "pgpe")
# thesis table B.1 and section B.4 (trials to converge: GA 13 generations of 50)
THESIS = {
    "max_abs_jerk": {"2l_nmpc": 3.6683, "2l_ilc": 2.8945, "io": 3.4133, "ga": 3.9256, "pgpe": 3.618},
    "engagement_time_s": {"2l_nmpc": 1.199, "2l_ilc": 1.39, "io": 1.277, "ga": 1.434, "pgpe": 1.317},
    "trials_to_converge": {"2l_nmpc": 10, "2l_ilc": 30, "io": 10, "ga": 650, "pgpe": 85},
}


@dataclass(frozen=True)
class Case:
    method: str
    seed: int
    budget: Budget
    run_dir: str

    @property
    def key(self) -> str:
        return f"clutch-learning-{self.method}-seed{self.seed}"


def run_case(case: Case) -> dict:
    """One (method, seed) on a worker: the method's record, or the error it raised."""
    t0 = time.perf_counter()
    try:
        rec = run_method(case.method, case.seed, case.budget, case.run_dir)
        return {"method": case.method, "seed": case.seed, "ok": True, "record": rec, "wall_s": time.perf_counter() - t0}
    except Exception as exc:  # contained: reported, the campaign goes on
        return {"method": case.method, "seed": case.seed, "ok": False, "error": f"{type(exc).__name__}: {exc}",
                "wall_s": time.perf_counter() - t0}


def run_comparison(budget: Budget, seeds: int, run_dir: str, *, methods=METHODS, workers: int | None = None,
                   scheduler: str | None = None, progress=lambda s: None) -> tuple[list[dict], dict]:
    from rtctl.campaign.executor import DaskPool

    cases = [Case(m, s, budget, run_dir) for s in range(int(seeds)) for m in methods]
    out = []
    t0 = time.perf_counter()
    with DaskPool(workers=workers, scheduler=scheduler) as pool:
        info = pool.info()
        progress(f"{len(cases)} cases on {info.describe()}")
        for o in pool.run(run_case, cases, key=lambda c: c.key, stop=lambda: None, tick=lambda: None):
            res = o.result if o.result is not None else {"ok": False, "error": o.error, "method": o.case_id}
            out.append(res)
            progress(f"{res.get('method')} seed {res.get('seed')}: {'ok' if res.get('ok') else res.get('error')} "
                     f"({res.get('wall_s', float('nan')):.0f} s)")
    wall = time.perf_counter() - t0
    return out, {"wall_s": wall, "workers": info.workers, "cases": len(cases)}


def _stat(vals: list) -> dict:
    v = [x for x in vals if x is not None and math.isfinite(x)]
    return {"median": float(np.median(v)) if v else None, "range": [float(min(v)), float(max(v))] if v else None,
            "n": len(v), "seeds": len(vals)}


def reduce_keys(results: list[dict]) -> dict:
    """Per method: each key's median and [min, max] over seeds (``n``: seeds with a value;
    a trials-to-converge of None = not converged within the budget)."""
    out = {}
    for m in METHODS:
        recs = [r["record"] for r in results if r.get("ok") and r["method"] == m]
        if not recs:
            continue
        out[m] = {
            "max_abs_jerk": _stat([r["nominal"]["max_abs_jerk"] for r in recs]),
            "engagement_time_s": _stat([r["nominal"]["engagement_time_s"] for r in recs]),
            "trials_to_converge": _stat([r["nominal"]["trials_to_converge"] for r in recs]),
            "unsafe_trials": _stat([float(sum(r[c]["unsafe_trials"] for c in ("nominal", "hot", "heavy"))) for r in recs]),
            "hot_trials_to_reconverge": _stat([r["hot"]["trials_to_converge"] for r in recs]),
            "heavy_trials_to_reconverge": _stat([r["heavy"]["trials_to_converge"] for r in recs]),
            "final_unsafe_of_last_5": _stat([float(r["nominal"].get("final_unsafe", 0)) for r in recs]),
        }
    return out


def _conv(keys: dict, m: str) -> float:
    """Median trials to converge; not converged (or no value) counts as infinitely many."""
    s = keys.get(m, {}).get("trials_to_converge", {})
    if not s or s["median"] is None or s["n"] < s["seeds"]:
        return math.inf
    return s["median"]


def orderings(keys: dict) -> dict:
    """The thesis's claims (table B.1/B.2, section B.5), true or false as measured, with the
    numbers (median trials; a method that did not converge on every seed counts as ∞)."""
    def med(m, k):
        s = keys.get(m, {}).get(k)
        return s["median"] if s and s["median"] is not None else math.nan

    mb = [_conv(keys, m) for m in MODEL_BASED]
    mf = [_conv(keys, m) for m in MODEL_FREE]
    jerk_mb = np.nanmean([med(m, "max_abs_jerk") for m in MODEL_BASED])
    jerk_mf = np.nanmean([med(m, "max_abs_jerk") for m in MODEL_FREE])
    t_mb = np.nanmean([med(m, "engagement_time_s") for m in MODEL_BASED])
    t_mf = np.nanmean([med(m, "engagement_time_s") for m in MODEL_FREE])
    fmt = lambda x: None if not math.isfinite(x) else float(x)  # noqa: E731
    c = {m: fmt(_conv(keys, m)) for m in METHODS}
    return {
        "model_based_converge_in_fewer_trials": {
            "holds": bool(max(mb) < min(mf)), "slowest_model_based": fmt(max(mb)), "fastest_model_free": fmt(min(mf)),
            "trials": c},
        "nmpc_and_io_converge_faster_than_ilc": {
            "holds": bool(max(_conv(keys, "2l_nmpc"), _conv(keys, "io")) < _conv(keys, "2l_ilc")), "trials": c},
        "pgpe_converges_in_fewer_trials_than_ga": {
            "holds": bool(_conv(keys, "pgpe") < _conv(keys, "ga")), "trials": c},
        "model_based_lower_jerk_and_shorter_engagement": {
            "holds": bool(jerk_mb < jerk_mf and t_mb < t_mf),
            "mean_of_medians": {"jerk_model_based": fmt(jerk_mb), "jerk_model_free": fmt(jerk_mf),
                                "time_model_based_s": fmt(t_mb), "time_model_free_s": fmt(t_mf)},
            "note": "mean over the methods of each class of their median over seeds (the thesis compares its table B.1 so)"},
    }
