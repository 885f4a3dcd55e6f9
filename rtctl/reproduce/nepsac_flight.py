"""``rtctl reproduce nepsac-flight``: NEPSAC height control of the longitudinal aircraft (section 5.3).

Scenario (section 5.3 with the plant of section 3.5.2): automatic take-off at full throttle
F_x = 3000 N with M = 0 until t = 8 s (the aircraft is airborne from 3.3 s), then NEPSAC
controls the height z_e to z_r = 60 m with the moment M, |M| ≤ 100 N·m, Nu = 1, N2 = 100,
Ts = 0.05 s, until t = 60 s. The plant is :class:`plants.aircraft.Aircraft` (RK4 at 5 ms); the
prediction model is the same right-hand side integrated by one RK4 step per sample, run in
parallel with the plant (independent model), disturbance model C/D = 1/(1 − q⁻¹).

How "λ" is read. Section 5.3 speaks of "the control penalty λ" being raised from 0.001 to
0.01 to 0.1 by remark 5.2.1 until the in-sample cost decreases monotonically; theorem 5.2.1
identifies that control penalty with the Levenberg–Marquardt damping Λ = λ·I of eq. 5.7 and
remark 5.2.1. That is the primary reading here (top-level keys); lemma 5.2.1's
Λ = λ·diag(GᵀG) is the variant under ``diag_damping``. λ is held fixed within each run (no
online adaptation, so the three values are three controllers as in the text), with the
"infinite penalty" guard on: a candidate iterate that raises the cost is refused and the
previous iterate kept. ``monotone_fraction[λ]`` is the fraction of sampling instants at which
no candidate raised the in-sample cost V = Σ (r − ȳ)² *materially*: a rise counts only above
``RISE_FRACTION`` = 1e-6 of the in-sample decrease V_0 − V so far (and above the cost's
relative resolution 1e-9 with a finite-difference G); both thresholds are in
``monotone_materiality``.

The Jacobian G. Section 5.2 recomputes G at every sample; section 5.3 says the step/impulse
matrix is "re-computed at certain operating points". The top-level runs recompute G at every
iterate (the Jacobian of eq. 5.2). ``held_jacobian`` repeats the three λ with G computed at the
switch-on and held (``GUpdate.HELD`` never refreshed; ``held_jacobian.refreshed`` recomputes
it every ``REFRESH_SAMPLES`` samples): per λ the raw (unguarded) ``monotone_fraction``,
``converged_fraction`` and ``settling_time_s``, the same with the guard under ``guarded``, and
``optimum_distance`` — with a held G the iteration converges to where G_heldᵀ(R − Ȳ) = λ·δ-terms
vanish, not to the optimum of the true cost, so NEPSAC's input is compared with the grid
global optimum of the true Nu = 1 cost every 10th sample.

What section 5.3 does not give, and what was chosen:

* the reference trajectory: r(t+k|t) = α r(t+k−1|t) + (1 − α) z_r with α = 0.99 (a 5 s first
  order approach). α = 0.99 is a required choice the thesis does not state: with a plain
  step (α = 0) the Nu = 1 controller does not settle — the height oscillates with growing
  amplitude — and below α ≈ 0.985 even the global optimum of the Nu = 1 cost diverges
  (``grid_global_optimum_by_alpha``: a brute-force minimisation of the same cost over a
  101-point grid of M at every sample on the true state, for α = 0.97 .. 0.99). The α = 0
  result is under ``step_reference`` with that second method, which diverges as well, so the
  failure is the Nu = 1 formulation's, not NEPSAC's convergence;
* M = 0 during the take-off (section 5.3 only says the controller is switched on at 8 s);
* settling time: from the switch-on at 8 s until |z_e − z_r| stays within 2 % of the height
  change z_r − z_e(8 s) (``settling_time_s``; the 5 % figure is ``settling_time_5pct_s``);
* ``optimum_check``: at every 10th sample of the λ = 0.1 run, NEPSAC's (local) optimum is
  compared with the global minimiser of the same cost on the same model state (201-point grid
  of M refined by a bounded Brent search).

Plots (out_dir): ``fig5_2_cost_iterations.png`` — in-sample cost and NEPSAC iterates δU against
the iteration for the three λ with the guard off (the raw iteration), at the switch-on sample
of the α = 0.99 design (monotone, converging) and at the first sample of the step-reference
design whose guarded run refused a cost rise (the iterates jump between two inputs and the
cost alternates: the non-convergence of fig. 5.2); ``fig5_3_height_control.png`` — z_e, θ and
M against time (λ = 0.1, with the step-reference global optimum for comparison), and the
flight path. Raw traces are in ``raw_iterations_*`` of the result.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import replace
from typing import Callable

import numpy as np

from plants.aircraft import Aircraft, AircraftParams, aircraft_prediction_model
from rtctl.control.linear.epsac import Constraints, Horizons, reference_trajectory
from rtctl.control.nonlinear.nepsac import NEPSAC, Damping, GUpdate, NEPSACConfig

Z_REF_M = 60.0
TS_S = 0.05
T_ON_S = 8.0
T_END_S = 60.0
F_X_N = 3000.0
M_MAX = 100.0
LAMBDAS = (0.001, 0.01, 0.1)
REF_ALPHA = 0.99
ALPHA_SCAN = (0.97, 0.98, 0.985, 0.99)
RISE_FRACTION = 1e-6  # a cost rise below this fraction of the in-sample decrease is round-off
REFRESH_SAMPLES = 20  # held_jacobian.refreshed: G recomputed every 1 s


def base_config(lam: float, *, damping: Damping = Damping.IDENTITY, ref_alpha: float = REF_ALPHA,
                g_update: GUpdate = GUpdate.EVERY_ITERATION, guard: bool = True,
                g_refresh_samples: int | None = None) -> NEPSACConfig:
    """The section 5.3 controller; Λ = λ·I (eq. 5.7) unless ``damping`` says otherwise."""
    return NEPSACConfig(
        horizons=Horizons(N1=1, N2=100, Nu=1), lam=lam, damping=damping, adapt=False, guard=guard,
        constraints=Constraints(u_min=-M_MAX, u_max=M_MAX), ref_alpha=ref_alpha,
        tol_u=1e-4, max_iter=30, rise_tol=RISE_FRACTION, g_update=g_update, g_refresh_samples=g_refresh_samples,
    )


def simulate(
    config: NEPSACConfig, *, params: AircraftParams = AircraftParams(), t_end_s: float = T_END_S,
    optimum_every: int = 0,
) -> dict:
    """Take-off with M = 0 until T_ON_S, then NEPSAC; returns the trajectories and statistics.

    With ``optimum_every`` > 0, every so many samples NEPSAC's input is compared with the
    global minimiser of the same cost (``_global_nu1_optimum``).
    """
    plant = Aircraft(params)
    model = aircraft_prediction_model(params, TS_S)
    ctl = NEPSAC(model, config)
    n = int(round(t_end_s / TS_S))
    k_on = int(round(T_ON_S / TS_S))
    t = np.arange(n + 1) * TS_S
    z = np.empty(n + 1)
    theta = np.empty(n + 1)
    xe = np.empty(n + 1)
    M = np.zeros(n)
    out = plant.output()
    z[0], theta[0], xe[0] = out["aircraft.z_e[m]"], out["aircraft.theta[rad]"], out["aircraft.x_e[m]"]
    steps = []
    opt_diffs, fix_diffs = [], []
    grid = np.linspace(-M_MAX, M_MAX, 201)
    for k in range(n):
        y = z[k]
        if k < k_on:
            u = 0.0
            ctl.track(u, y)
        else:
            probe = optimum_every > 0 and (k - k_on) % optimum_every == 0
            x_before, t_before = ctl.x.copy(), ctl.t
            res = ctl.step(y, Z_REF_M)
            u = res.u
            steps.append(res)
            if probe:
                u_opt = _global_nu1_optimum(model, x_before, t_before, config.horizons, res, grid)
                opt_diffs.append(abs(u - u_opt))
                if res.converged:  # the iteration's limit: its last iterate
                    fix_diffs.append(abs((float(res.iterates[-1][0]) if res.iterates else u) - u_opt))
        M[k] = u
        out = plant.step(TS_S, {"aircraft.M[N*m]": u, "aircraft.F_x[N]": params.F_x_N})
        z[k + 1], theta[k + 1], xe[k + 1] = out["aircraft.z_e[m]"], out["aircraft.theta[rad]"], out["aircraft.x_e[m]"]
    return {"t": t, "z": z, "theta": theta, "x_e": xe, "M": M, "steps": steps, "k_on": k_on,
            "optimum_abs_u_diff": np.array(opt_diffs), "fixed_point_abs_u_diff": np.array(fix_diffs)}


def settling_time(t: np.ndarray, z: np.ndarray, k_on: int, band: float) -> float | None:
    """Time from switch-on until |z − z_r| stays within ``band`` of the height change."""
    tol = band * abs(Z_REF_M - z[k_on])
    outside = np.flatnonzero(np.abs(z[k_on:] - Z_REF_M) > tol)
    if outside.size == 0:
        return 0.0
    last = outside[-1] + k_on
    if last >= len(z) - 1:
        return None  # not settled within the simulated time
    return float(t[last + 1] - t[k_on])


def grid_global_nu1(t_end_s: float, ref_alpha: float, params: AircraftParams = AircraftParams()) -> dict:
    """Second method: at each sample the globally optimal constant M on a 201-point grid."""
    plant = Aircraft(params)
    model = aircraft_prediction_model(params, TS_S)
    hz = Horizons(1, 100, 1)
    grid = np.linspace(-M_MAX, M_MAX, 101)
    seqs = np.repeat(grid[:, None], hz.N2, axis=1)
    n = int(round(t_end_s / TS_S))
    k_on = int(round(T_ON_S / TS_S))
    z = np.empty(n + 1)
    z[0] = plant.output()["aircraft.z_e[m]"]
    for k in range(n):
        if k < k_on:
            u = 0.0
        else:
            r = reference_trajectory(z[k], Z_REF_M, hz, ref_alpha)
            Y = model.simulate(k * TS_S, plant.state, seqs)
            u = float(grid[np.argmin(((r - Y) ** 2).sum(axis=1))])
        z[k + 1] = plant.step(TS_S, {"aircraft.M[N*m]": u, "aircraft.F_x[N]": params.F_x_N})["aircraft.z_e[m]"]
    t = np.arange(n + 1) * TS_S
    return {"t": t, "z": z, "k_on": k_on}


def _global_nu1_optimum(model, x: np.ndarray, t: float, hz: Horizons, res, grid: np.ndarray) -> float:
    """Second method: the global minimiser of NEPSAC's own Nu = 1 cost at this sample.

    The cost V(M) = Σ (r − ŷ(M) − n̂)² on NEPSAC's model state ``x`` at time ``t`` (before
    the step; n̂ = n(t) for C/D = 1/(1 − q⁻¹)) is evaluated on ``grid`` and refined by a bounded Brent search in the best grid cell.
    """
    from scipy.optimize import minimize_scalar


    def cost(vals: np.ndarray) -> np.ndarray:
        Y = model.simulate(t, x, np.repeat(np.atleast_1d(vals)[:, None], hz.N2, axis=1)) + res.n
        return ((res.r - Y[:, hz.N1 - 1 : hz.N2]) ** 2).sum(axis=1)

    V = cost(grid)
    j = int(np.argmin(V))
    step = grid[1] - grid[0]
    lo, hi = max(grid[0], grid[j] - step), min(grid[-1], grid[j] + step)
    sol = minimize_scalar(lambda v: float(cost(np.array([v]))[0]), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-7})
    return float(sol.x) if sol.fun <= V[j] else float(grid[j])


def _raw_iterations(
    sim: dict, lam: float, params: AircraftParams, k: int | None = None, ref_alpha: float = REF_ALPHA
) -> dict:
    """Unguarded NEPSAC iterations at one sample (fig. 5.2): costs and δU per iteration."""
    k = sim["k_on"] if k is None else k
    plant = Aircraft(params)
    for j in range(k):
        plant.step(TS_S, {"aircraft.M[N*m]": float(sim["M"][j]), "aircraft.F_x[N]": params.F_x_N})
    cfg = replace(base_config(lam, ref_alpha=ref_alpha), guard=False, adapt=False, max_iter=15, tol_u=1e-9)
    ctl = NEPSAC(aircraft_prediction_model(params, TS_S, x0=plant.state), cfg, t0_s=k * TS_S,
                 u0=float(sim["M"][k - 1]) if k > 0 else 0.0)
    res = ctl.step(sim["z"][k], Z_REF_M)
    moves = [float(res.U_init[0])] + [float(U[0]) for U in res.iterates]
    return {
        "costs": [float(c) for c in res.cost_trace],
        "delta_u": [float(b - a) for a, b in zip(moves[:-1], moves[1:])],
        "monotone": bool(res.monotone),
        "converged": bool(res.converged),
    }


def _plots(out_dir: pathlib.Path, main: dict, raw: dict, raw_step: dict, grid_step: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    for lam, tr in raw.items():
        ax[0, 0].semilogy(range(len(tr["costs"])), tr["costs"], "o-", label=f"λ = {lam}")
        ax[1, 0].plot(range(1, len(tr["delta_u"]) + 1), tr["delta_u"], "o-", label=f"λ = {lam}")
    for lam, tr in raw_step.items():
        ax[0, 1].semilogy(range(len(tr["costs"])), tr["costs"], "o-", label=f"λ = {lam}")
        ax[1, 1].plot(range(1, len(tr["delta_u"]) + 1), tr["delta_u"], "o-", label=f"λ = {lam}")
    ax[0, 0].set_title(f"(a) in-sample cost V, t = {T_ON_S} s (α = {REF_ALPHA})")
    ax[0, 1].set_title("(a') cost V, step reference (α = 0)")
    ax[1, 0].set_title("(b) NEPSAC iterates δu")
    ax[1, 1].set_title("(b') NEPSAC iterates δu, step reference")
    for a in ax.flat:
        a.set_xlabel("iteration")
        a.grid(True, alpha=0.3)
        a.legend()
    ax[1, 0].set_ylabel("δu [N·m]")
    ax[0, 0].set_ylabel("V [m²]")
    fig.tight_layout()
    p = out_dir / "fig5_2_cost_iterations.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files.append(p.name)

    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    t, z = main["t"], main["z"]
    ax[0, 0].plot(t, z, label="z_e (NEPSAC, α = 0.99)")
    ax[0, 0].plot(grid_step["t"], grid_step["z"], ":", label="z_e (global Nu = 1 optimum, step ref.)")
    ax[0, 0].axhline(Z_REF_M, color="k", lw=0.8, ls="--", label="z_r")
    ax[0, 0].axvline(T_ON_S, color="grey", lw=0.8)
    ax[0, 0].set_ylim(-20, 100)
    ax[0, 0].set_ylabel("height z_e [m]")
    ax[0, 0].legend(fontsize=8)
    ax[0, 1].step(t[:-1], main["M"], where="post")
    ax[0, 1].axhline(M_MAX, color="r", lw=0.8, ls="--")
    ax[0, 1].axhline(-M_MAX, color="r", lw=0.8, ls="--")
    ax[0, 1].set_ylabel("moment M [N·m]")
    ax[1, 0].plot(t, main["theta"])
    ax[1, 0].set_ylabel("pitch θ [rad]")
    ax[1, 1].plot(main["x_e"], z)
    ax[1, 1].set_xlabel("x_e [m]")
    ax[1, 1].set_ylabel("z_e [m]")
    ax[1, 1].set_title("flight path (take-off, then height control)")
    for a in (ax[0, 0], ax[0, 1], ax[1, 0]):
        a.set_xlabel("t [s]")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    p = out_dir / "fig5_3_height_control.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files.append(p.name)
    return files


def _stats(sim: dict) -> dict:
    steps = sim["steps"]
    its = np.array([s.iterations for s in steps])
    return {
        "monotone_fraction": float(np.mean([s.monotone for s in steps])),
        "converged_fraction": float(np.mean([s.converged for s in steps])),
        "guard_fired": int(sum(s.guard_fired for s in steps)),
        "iterations_median": float(np.median(its)),
        "iterations_max": int(its.max()),
        "settling_time_s": settling_time(sim["t"], sim["z"], sim["k_on"], 0.02),
        "max_abs_moment": float(np.max(np.abs(sim["M"]))),
        "nan_outputs": int(sum(not math.isfinite(s.u) for s in steps)),
    }


def _optimum_distance(sim: dict) -> dict:
    """|u − u_opt| of the applied input (the cheapest iterate) and of the iteration's limit
    (the last iterate, converged samples only) against the grid global optimum."""
    out: dict = {}
    for key, name in (("optimum_abs_u_diff", "applied"), ("fixed_point_abs_u_diff", "converged_limit")):
        d = sim[key]
        out[name] = ({"samples": 0} if d.size == 0 else
                     {"samples": int(d.size), "max_abs_u_diff_Nm": float(d.max()),
                      "median_abs_u_diff_Nm": float(np.median(d))})
    return out


def _held_runs(params: AircraftParams, progress: Callable[[str], None], *, refresh: int | None) -> dict:
    """The three λ with G held from the switch-on (raw and guarded)."""
    out: dict = {}
    raw, guarded = {}, {}
    for lam in LAMBDAS:
        progress(f"NEPSAC λ = {lam}, Λ = λ·I, G held from switch-on"
                 + (f" (refreshed every {refresh} samples)" if refresh else "") + ", guard off")
        sim = simulate(base_config(lam, g_update=GUpdate.HELD, guard=False, g_refresh_samples=refresh),
                       params=params, optimum_every=10)
        raw[lam] = (_stats(sim), _optimum_distance(sim))
        progress(f"... guard on")
        guarded[lam] = _stats(simulate(base_config(lam, g_update=GUpdate.HELD, g_refresh_samples=refresh),
                                       params=params))
    for key in ("monotone_fraction", "converged_fraction", "settling_time_s"):
        out[key] = {str(lam): raw[lam][0][key] for lam in LAMBDAS}
    out["guarded"] = {key: {str(lam): guarded[lam][key] for lam in LAMBDAS}
                      for key in ("monotone_fraction", "converged_fraction", "settling_time_s")}
    out["optimum_distance"] = {str(lam): raw[lam][1] for lam in LAMBDAS}
    out["per_lambda"] = {str(lam): raw[lam][0] for lam in LAMBDAS}
    out["per_lambda_guarded"] = {str(lam): guarded[lam] for lam in LAMBDAS}
    out["g_update"] = ("computed at the switch-on (t = 8 s) and held" if refresh is None
                       else f"computed at the switch-on, recomputed every {refresh} samples")
    return out


def run(out_dir: pathlib.Path, progress: Callable[[str], None]) -> dict:
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    params = AircraftParams(F_x_N=F_X_N)
    sims, stats, stats_diag, stats_step = {}, {}, {}, {}
    for lam in LAMBDAS:
        progress(f"NEPSAC λ = {lam} (Λ = λ·I, eq. 5.7), α = {REF_ALPHA}")
        sims[lam] = simulate(base_config(lam), params=params, optimum_every=10 if lam == 0.1 else 0)
        stats[lam] = _stats(sims[lam])
    for lam in LAMBDAS:
        progress(f"NEPSAC λ = {lam} (Λ = λ·diag(GᵀG), lemma 5.2.1)")
        stats_diag[lam] = _stats(simulate(base_config(lam, damping=Damping.DIAG), params=params))
    step_sims = {}
    for lam in LAMBDAS:
        progress(f"NEPSAC λ = {lam}, step reference (α = 0)")
        step_sims[lam] = simulate(base_config(lam, ref_alpha=0.0), params=params)
        stats_step[lam] = _stats(step_sims[lam])
    held = _held_runs(params, progress, refresh=None)
    held["refreshed"] = _held_runs(params, progress, refresh=REFRESH_SAMPLES)
    progress("second method: global Nu = 1 optimum on a grid, step reference and α = 0.97 .. 0.99")
    grid_step = grid_global_nu1(T_END_S, 0.0, params)
    grid_by_alpha = {}
    for a in ALPHA_SCAN:
        g = grid_global_nu1(T_END_S, a, params)
        grid_by_alpha[str(a)] = {
            "settling_time_s": settling_time(g["t"], g["z"], g["k_on"], 0.02),
            "max_abs_height_error_m_last_20s": float(np.max(np.abs(g["z"][-int(20 / TS_S):] - Z_REF_M))),
        }
    dist01 = _optimum_distance(sims[0.1])
    opt = {**dist01["applied"], "converged_limit": dist01["converged_limit"]}
    progress("fig. 5.2: raw iterations at the switch-on sample")
    raw = {lam: _raw_iterations(sims[lam], lam, params) for lam in LAMBDAS}
    # a step-reference sample where the guarded controller refused a rise (bang-bang regime)
    s01 = step_sims[0.1]
    bad = [i for i, s in enumerate(s01["steps"]) if not s.monotone]
    k_bad = s01["k_on"] + (bad[0] if bad else 0)
    raw_step = {lam: _raw_iterations(s01, lam, params, k=k_bad, ref_alpha=0.0) for lam in LAMBDAS}
    files = _plots(out_dir, sims[0.1], raw, raw_step, grid_step)
    main = sims[0.1]
    grid_step_settle = settling_time(grid_step["t"], grid_step["z"], grid_step["k_on"], 0.02)
    return {
        "monotone_fraction": {str(lam): stats[lam]["monotone_fraction"] for lam in LAMBDAS},
        "settling_time_s": stats[0.1]["settling_time_s"],
        "settling_time_5pct_s": settling_time(main["t"], main["z"], main["k_on"], 0.05),
        "max_abs_moment": stats[0.1]["max_abs_moment"],
        "final_height_m": float(main["z"][-1]),
        "per_lambda": {str(lam): stats[lam] for lam in LAMBDAS},
        "diag_damping": {
            "monotone_fraction": {str(lam): stats_diag[lam]["monotone_fraction"] for lam in LAMBDAS},
            "settling_time_s": {str(lam): stats_diag[lam]["settling_time_s"] for lam in LAMBDAS},
            "per_lambda": {str(lam): stats_diag[lam] for lam in LAMBDAS},
        },
        "held_jacobian": held,
        "monotone_materiality": {"rise_fraction_of_in_sample_decrease": RISE_FRACTION,
                                 "relative_cost_resolution": base_config(0.1).cost_rtol},
        "step_reference": {
            "monotone_fraction": {str(lam): stats_step[lam]["monotone_fraction"] for lam in LAMBDAS},
            "per_lambda": {str(lam): stats_step[lam] for lam in LAMBDAS},
            "max_abs_height_error_m_last_20s": {
                str(lam): float(np.max(np.abs(step_sims[lam]["z"][-int(20 / TS_S):] - Z_REF_M))) for lam in LAMBDAS
            },
            "grid_global_optimum_settling_time_s": grid_step_settle,
            "grid_global_optimum_max_abs_height_error_m_last_20s": float(
                np.max(np.abs(grid_step["z"][-int(20 / TS_S):] - Z_REF_M))
            ),
        },
        "grid_global_optimum_alpha_settling_time_s": grid_by_alpha[str(REF_ALPHA)]["settling_time_s"],
        "grid_global_optimum_by_alpha": grid_by_alpha,
        "optimum_check": opt,
        "raw_iterations_switch_on": {str(lam): raw[lam] for lam in LAMBDAS},
        "raw_iterations_step_reference": {"t_s": k_bad * TS_S, **{str(lam): raw_step[lam] for lam in LAMBDAS}},
        "interpretation": {
            "lambda": "Levenberg-Marquardt damping Lambda = lambda*I (eq. 5.7, remark 5.2.1), fixed per run, guard on; "
                      "lambda*diag(G'G) (lemma 5.2.1) under diag_damping",
            "jacobian": "G recomputed at every iterate; held from the switch-on under held_jacobian",
            "ref_alpha": REF_ALPHA,
            "ref_alpha_note": "a required choice the thesis does not state: below about 0.985 even the global "
                              "optimum of the Nu = 1 cost diverges (grid_global_optimum_by_alpha)",
            "takeoff_moment_Nm": 0.0,
            "settling_band": "2% of z_r - z_e(8 s), from the switch-on at 8 s",
        },
        "plots": files,
    }
