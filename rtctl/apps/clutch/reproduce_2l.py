"""``rtctl reproduce clutch-2l``: the two-level NMPC wet-clutch engagements (thesis 5.7.4,
figs. 5.13-5.15) on the simulated clock.

Runs (rtctl/scenarios/clutch_2l.toml, :mod:`rtctl.apps.clutch.scenarios`):

1. nominal (40 C, 8.4 kg m²) from the deliberately poor initialisation of the scenario
   (p_wid = 0.20 s: overfilling), ``N_NOMINAL`` engagements, with the shadow task that solves
   the fill EPSAC online next to the table (timing of both in one run);
2. hot oil (70 C) and 3. heavy load (28.6 kg m²), each ``N_ROBUST`` engagements started from the
   nominal run's final (converged) parameters.

Keys (definitions):

* ``engagements_to_converge``: :func:`rtctl.apps.clutch.convergence.engagements_to_converge` — the
  first engagement k after which each of p_wid, p_low, s_init and ṡ_init changes per
  engagement by less than 2 % of its range (the learner's bounds) for every remaining
  engagement of the run, at least 5 of them (None if that never happens); ``hot_/heavy_
  engagements_to_reconverge`` the same for the robustness runs (0: the nominal parameters
  already satisfy it). ``parameters_on_clamp_after_convergence``: the parameters that rest on a
  bound in an engagement after convergence (None: the run did not converge).
* ``first_max_abs_jerk``, ``final_max_abs_jerk``: max |d²s/dt²| (1/s²) of the first and the
  last nominal engagement, zero-phase estimate from the recorded slip
  (:mod:`rtctl.apps.clutch.metrics`); ``final_engagement_time_s``: command to lock-up of the last.
* ``fill_task_exec_p99_us`` / ``slip_task_exec_p99_us``: p99 of the execution time of the fill
  task (table) in its fill-phase releases and of the slip task (NEPSAC) in its slip-phase
  releases, nominal run (simulated clock: measured CPU time of each release on this machine;
  the real-clock figures come from ``rtctl bench clutch``).
* ``uncertified_fill_steps``: fill-phase steps whose parameter vector was outside the
  certified set (all three runs; each was handled by the monitor's policy, online QP).
* ``constraint_violations``: samples violating (5.34) or (5.36) in the engagements of the
  three runs (:func:`rtctl.apps.clutch.metrics.constraint_check`): the pressure bound on the
  plant's noise-free line pressure, which an in-process run records; readings beyond the
  transducer's 3-sigma band are reported beside it (``pressure_readings_beyond_noise_band``).

Plots: fig5_13_parameters.png, fig5_14_engagements.png, fig5_15_robustness.png; details.json
holds every engagement and the table-vs-online comparison.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable

import numpy as np

from rtctl.apps.clutch.metrics import constraint_check, engagements, learner_ranges
from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.apps.clutch.convergence import engagements_to_converge, parameters_on_clamp
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import RunData, load_run
from rtctl.apps.clutch import signals as cs

N_NOMINAL = 25
N_ROBUST = 12
PARAMS = ("p_wid[s]", "p_low[bar]", "s_init[1]", "s_dot_init[1/s]")


def converged_after(history: list[dict], ranges: dict | None = None) -> int | None:
    return engagements_to_converge(history, ranges or learner_ranges())


def converged_after_each(history: list[dict], ranges: dict | None = None) -> dict:
    """The criterion for each parameter alone, and the largest change over the last five
    engagements as a fraction of its range (measurement noise)."""
    rg = ranges or learner_ranges()
    out = {}
    for p in PARAMS:
        lo, hi = rg[p]
        ch = [abs(history[j + 1][p] - history[j][p]) / (hi - lo) for j in range(len(history) - 1)]
        out[p] = {"converged_after": engagements_to_converge(history, {p: rg[p]}),
                  "last5_max_change_of_range": float(max(ch[-5:])) if ch else None}
    return out


def uncertified_causes(run: RunData, spec_path: Path | None = None) -> dict:
    """Which θ component is outside the certified set at each uncertified fill step, and when.

    θ = [ŷ(t), ŷ(t−1), ŷ(t−2), u(t−1), n(t), w]. Classes, first match: ``fill_start`` (the
    first 2 ms of the fill: u(t−1) is the idle 0 A and w jumps to 12 bar), ``n_out_of_range``
    (the disturbance estimate n = y − ŷ outside the table's [n_min, n_max]: the model of the
    filled, open clutch predicts the pressure rising while the empty chamber is still filling),
    ``yhat_above_y_max`` (the model output above (5.34)'s 14 bar: the pressure overshoot at the
    end of the chamber fill), ``other``. Also the fill times (ms from the command) at which
    uncertified steps occur.
    """
    import tomllib

    spec = tomllib.loads(Path(spec_path or Path(__file__).resolve().parents[3] / "specs" / "clutch_fill_runtime.toml").read_text())
    n_lo, n_hi = spec["explicit"]["n_min"], spec["explicit"]["n_max"]
    y_max = spec["constraints"]["y_max"]
    g = run.signals["g1ms"]
    m = (g[cs.PHASE] == cs.PH_FILL) & (g["fill.certified[1]"] < 0.5)
    t = g[cs.T_ENG][m]
    n = g["fill.n[bar]"][m]
    yh = g["fill.yhat[bar]"][m]  # recorded absolute, like (5.34)
    out = {"fill_start": 0, "n_out_of_range": 0, "yhat_above_y_max": 0, "other": 0}
    for tk, nk, yk in zip(t, n, yh):
        if tk < 0.002:
            out["fill_start"] += 1
        elif not n_lo <= nk <= n_hi:
            out["n_out_of_range"] += 1
        elif yk > y_max:
            out["yhat_above_y_max"] += 1
        else:
            out["other"] += 1
    out["t_fill_ms"] = sorted({int(round(x * 1e3)) for x in t})
    return out


def _phase_exec_us(run: RunData, task: str, phase: int) -> np.ndarray:
    """Execution times [µs] of ``task`` in the releases where the recorded phase equals ``phase``."""
    for gname, raw in run.raw.items():
        if task in raw.tasks:
            j = raw.tasks.index(task)
            ex = (raw.task_end_ns[:, j] - raw.task_start_ns[:, j]) / 1e3
            g1 = run.signals["g1ms"]
            ph = np.interp(raw.tick, g1.tick, g1[cs.PHASE])  # phase at the release tick (g1ms has every tick)
            return ex[np.round(ph) == phase]
    raise KeyError(task)


def _stats(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"n": 0}
    return {"n": int(x.size), "median_us": float(np.median(x)), "p99_us": float(np.percentile(x, 99)),
            "max_us": float(np.max(x))}


def _run(out_dir: Path, name: str, progress, **kw) -> RunData:
    scen = clutch_scenario(output_dir=str(out_dir / "runs"), name=f"clutch-2l-{name}", **kw)
    progress(f"{name}: {kw.get('n_engagements')} engagements on the simulated clock")
    r = run_scenario(scen, run_dir=out_dir / "runs" / name)
    return load_run(r.result.run_dir)


def _plot_parameters(path: Path, runs: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    labels = {"p_wid[s]": "p_wid [s]", "p_low[bar]": "p_low [bar]", "s_init[1]": "s_init [-]", "s_dot_init[1/s]": "ṡ_init [1/s]"}
    for name, engs in runs.items():
        k = np.arange(1, len(engs) + 1)
        for ax, p in zip(axs, PARAMS):
            ax.plot(k, [e.params[p] for e in engs], "o-", ms=3, label=name)
            ax.set_ylabel(labels[p])
    axs[0].legend()
    axs[-1].set_xlabel("engagement")
    axs[0].set_title("Fig. 5.13: reference parameters learned by the 2L-NMPC")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _traces(run: RunData, e) -> dict:
    g = run.signals["g1ms"]
    t = g.t_s - e.t_start_s
    end = (e.engagement_time_s if math.isfinite(e.engagement_time_s) else 1.5) + 0.2
    m = (t >= -0.05) & (t <= end)
    return {"t": t[m], "i": g[cs.I_CMD][m], "p": g[cs.P][m], "s": g[cs.SLIP][m], "T": g[cs.TORQUE][m]}


def _plot_engagements(path: Path, sets: list[tuple[str, RunData, object]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    for label, run, e in sets:
        tr = _traces(run, e)
        for ax, k in zip(axs, ("i", "p", "s", "T")):
            ax.plot(tr["t"], tr[k], lw=1, label=label)
    for ax, lab in zip(axs, ("current [A]", "pressure [bar]", "slip [-]", "torque [Nm]")):
        ax.set_ylabel(lab)
    axs[0].legend(fontsize=7)
    axs[-1].set_xlabel("time since the engagement command [s]")
    axs[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(out_dir: Path, progress: Callable[[str], None]) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    nominal = _run(out_dir, "nominal", progress, n_engagements=N_NOMINAL, shadow_online=True)
    eng_nom = engagements(nominal)
    final = dict(eng_nom[-1].params)
    hot = _run(out_dir, "hot", progress, n_engagements=N_ROBUST, plant={"temperature_C": 70.0}, initial=final)
    heavy = _run(out_dir, "heavy", progress, n_engagements=N_ROBUST, plant={"J_out_kgm2": 28.6}, initial=final)
    eng_hot, eng_heavy = engagements(hot), engagements(heavy)

    fill = _phase_exec_us(nominal, "fill", cs.PH_FILL)
    fill_online = _phase_exec_us(nominal, "fill_online", cs.PH_FILL)
    slip = _phase_exec_us(nominal, "slip", cs.PH_SLIP)
    g = nominal.signals["g1ms"]
    inside = (g[cs.PHASE] == cs.PH_FILL) & (g["fill.certified[1]"] > 0.5)
    diff = np.abs(g["clutch.i_cmd.by_fill[A]"] - g["fill_online.i[A]"])[inside]

    checks = {name: constraint_check(r) for name, r in (("nominal", nominal), ("hot", hot), ("heavy", heavy))}
    uncert = {name: int(sum(e.uncertified_fill_steps for e in es))
              for name, es in (("nominal", eng_nom), ("hot", eng_hot), ("heavy", eng_heavy))}

    _plot_parameters(out_dir / "fig5_13_parameters.png", {"nominal (poor start)": eng_nom, "70 C": eng_hot, "28.6 kg m²": eng_heavy})
    picks = sorted({0, 1, 3, 7, len(eng_nom) - 1} & set(range(len(eng_nom))))
    _plot_engagements(out_dir / "fig5_14_engagements.png", [(f"engagement {k + 1}", nominal, eng_nom[k]) for k in picks],
                      "Fig. 5.14: engagements during convergence (40 C, 8.4 kg m²)")
    _plot_engagements(out_dir / "fig5_15_robustness.png",
                      [("nominal", nominal, eng_nom[-1]), ("70 C", hot, eng_hot[-1]), ("28.6 kg m²", heavy, eng_heavy[-1])],
                      f"Fig. 5.15: robustness after {N_ROBUST} engagements from the nominal parameters")

    details = {
        "convergence_per_parameter": {name: converged_after_each([e.params for e in es])
                                      for name, es in (("nominal", eng_nom), ("hot", eng_hot), ("heavy", eng_heavy))},
        "engagements": {name: [e.as_dict() for e in es] for name, es in (("nominal", eng_nom), ("hot", eng_hot), ("heavy", eng_heavy))},
        "constraints": checks,
        "uncertified_fill_steps": uncert,
        "uncertified_fill_causes": {name: uncertified_causes(r) for name, r in (("nominal", nominal), ("hot", hot), ("heavy", heavy))},
        "exec_us": {"fill_table_fill_phase": _stats(fill), "fill_online_qp_fill_phase": _stats(fill_online),
                    "slip_nepsac_slip_phase": _stats(slip)},
        "table_vs_online_max_abs_diff_A": float(diff.max()) if diff.size else None,
        "table_vs_online_compared_steps": int(diff.size),
        "counters": {name: r.task_counters for name, r in (("nominal", nominal), ("hot", hot), ("heavy", heavy))},
        "runs": {name: str(r.run_dir) for name, r in (("nominal", nominal), ("hot", hot), ("heavy", heavy))},
    }
    (out_dir / "details.json").write_text(json.dumps(details, indent=1, default=float))
    hist = lambda es: [e.params for e in es]  # noqa: E731
    k_nom = converged_after(hist(eng_nom))
    k_hot, k_heavy = converged_after(hist(eng_hot)), converged_after(hist(eng_heavy))
    rg = learner_ranges()
    on_clamp = None
    if k_nom is not None:
        on_clamp = sorted(set(parameters_on_clamp(hist(eng_nom), rg, k_nom))
                          | set(parameters_on_clamp(hist(eng_hot), rg, k_hot) or [])
                          | set(parameters_on_clamp(hist(eng_heavy), rg, k_heavy) or []))
    return {
        "engagements_to_converge": k_nom,
        "parameters_on_clamp_after_convergence": on_clamp,
        "first_max_abs_jerk": eng_nom[0].max_abs_jerk,
        "final_max_abs_jerk": eng_nom[-1].max_abs_jerk,
        "final_engagement_time_s": eng_nom[-1].engagement_time_s,
        "hot_engagements_to_reconverge": k_hot,
        "heavy_engagements_to_reconverge": k_heavy,
        "fill_task_exec_p99_us": _stats(fill).get("p99_us"),
        "slip_task_exec_p99_us": _stats(slip).get("p99_us"),
        "uncertified_fill_steps": int(sum(uncert.values())),
        "constraint_violations": int(sum(c["violations"] for c in checks.values())),
        "pressure_readings_beyond_noise_band": int(sum(c["p_5_34_measured"] for c in checks.values())),
    }
