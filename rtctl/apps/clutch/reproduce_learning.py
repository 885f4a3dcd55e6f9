"""``rtctl reproduce clutch-learning [--seeds N] [--workers W] [--config FILE]``: the
appendix-B comparison of the 2L-NMPC with 2L-ILC, iterative optimisation, GA and PGPE on the
simulated wet clutch (:mod:`rtctl.apps.clutch.learn`).

Each method runs nominal (40 °C, 8.4 kg m²) from its poor start, then 70 °C and 28.6 kg m²
hot-started from its nominal result, for seeds 0 .. N−1 (sensor noise for all; the searches'
random draws for GA and PGPE), one campaign case per (method, seed) on the Dask engine.

Keys (per method, each ``{"median", "range": [min, max], "n", "seeds"}`` over the seeds; ``n``
< ``seeds`` when some seeds have no value, e.g. did not converge within the budget):
``max_abs_jerk`` [1/s²] and ``engagement_time_s`` after convergence (nominal), ``trials_to_converge``
(the shared criterion, :mod:`rtctl.apps.clutch.convergence`, in engagements at the real load),
``unsafe_trials`` (nominal + hot + heavy; GA/PGPE: failed reduced-load pre-tests included),
``hot_trials_to_reconverge``, ``heavy_trials_to_reconverge``. Then ``orderings`` (the thesis's
claims, true/false as measured), ``thesis`` (table B.1 and the trial counts of B.4), ``safety``
(worst constraint excess and pre-tests per method), ``wall_s`` / ``workers`` and ``failed_cases``.

Plots: convergence.png, after_convergence.png, comparison_table.png; details.json holds
every record. ``--config``: budgets and method settings (:mod:`rtctl.apps.clutch.learn.settings`);
the default budget is the full comparison (slow: tens of minutes per seed on two cores).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from rtctl.apps.clutch.learn.compare import THESIS, orderings, reduce_keys, run_comparison
from rtctl.apps.clutch.learn.methods import METHODS
from rtctl.apps.clutch.learn.plots import plot_after_convergence, plot_convergence, plot_table, table_rows
from rtctl.apps.clutch.learn.settings import load_budget
from rtctl.errors import ConfigError


def run(out_dir: Path, progress: Callable[[str], None], *, seeds: int | None = None, workers: int | None = None,
        config: str | None = None, methods: str | None = None) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    seeds = 3 if seeds is None else int(seeds)
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}", key="seeds")
    chosen = tuple(METHODS) if not methods else tuple(m.strip() for m in methods.split(","))
    bad = [m for m in chosen if m not in METHODS]
    if bad:
        raise ConfigError(f"unknown method(s) {bad} (known: {', '.join(METHODS)})", key="methods")
    budget = load_budget(config)  # every bad value refused here, before anything runs
    results, info = run_comparison(budget, seeds, str(out_dir / "runs"), methods=chosen, workers=workers,
                                   progress=progress)
    keys = reduce_keys(results)
    ok = [r for r in results if r.get("ok")]
    safety = {}
    for m in chosen:
        recs = [r["record"] for r in ok if r["method"] == m]
        if recs:
            safety[m] = {
                "worst_p_above_14_bar": max((r[c].get("worst_p_above_14_bar") or 0.0) for r in recs for c in ("nominal", "hot", "heavy")),
                "worst_i_outside_5_36_A": max((r[c].get("worst_i_outside_5_36_A") or 0.0) for r in recs for c in ("nominal", "hot", "heavy")),
                "safety_pretests": sum(r[c].get("safety_pretests", 0) for r in recs for c in ("nominal", "hot", "heavy")),
                "trials_run": sum(r[c].get("trials_run", r[c]["trials"]) for r in recs for c in ("nominal", "hot", "heavy")),
            }
    plot_convergence(out_dir / "convergence.png", results)
    plot_after_convergence(out_dir / "after_convergence.png", results)
    plot_table(out_dir / "comparison_table.png", keys)
    (out_dir / "comparison_table.md").write_text("\n".join("| " + " | ".join(r) + " |" for r in table_rows(keys)) + "\n")
    (out_dir / "details.json").write_text(json.dumps(results, indent=1, default=float))
    out = {m: keys[m] for m in chosen if m in keys}
    out["orderings"] = orderings(keys)
    out["thesis"] = THESIS
    out["safety"] = safety
    out["wall_s"] = info["wall_s"]
    out["workers"] = info["workers"]
    out["seeds"] = seeds
    out["failed_cases"] = [{"method": r.get("method"), "seed": r.get("seed"), "error": r.get("error")}
                           for r in results if not r.get("ok")]
    return out
