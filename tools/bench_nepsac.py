"""Benchmark: NEPSAC iterations and compute time per step on the aircraft (section 5.3).

    python tools/bench_nepsac.py [--seconds 30] [--lam 0.001 0.01 0.1] [--budget-ms 50] [--json]
    python tools/bench_nepsac.py --clutch-slip [--engagements 4] [--json]    # or: rtctl bench nepsac --clutch-slip

``--clutch-slip``: the wet clutch's slip task (NEPSAC, N2 = 5, Nu = 4, 10 ms) in three variants
side by side in one run — ``generic`` (generic batched NARX, Python primal active-set QP: the
former path), ``compiled`` (generated NARX horizon code, same QP) and ``fast`` (generated code,
DAQP: the task's default): a simulated-clock clutch run records the slip task's
inputs; both tasks are then fed the same inputs release by release, alternately, each release
timed with ``time.perf_counter_ns``; their currents are compared.

The nepsac-flight scenario (take-off with M = 0 for 8 s, then NEPSAC height control to 60 m,
Nu = 1, N2 = 100, Ts = 50 ms, |M| ≤ 100 N·m, α = 0.99) is run for each λ; every NEPSAC step is
timed with ``time.perf_counter_ns``. Reported per λ: iterations (LM steps) and batched model
simulations per step, and time per step (median, p99, max). A second run per λ passes
``time.monotonic_ns`` as the controller's clock with a time budget (default one sampling
period) and reports how many steps the budget cut short.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace

import numpy as np

from plants.aircraft import Aircraft, AircraftParams, aircraft_prediction_model
from rtctl.control.nepsac import NEPSAC
from rtctl.reproduce.nepsac_flight import T_ON_S, TS_S, Z_REF_M, base_config


def run_once(lam: float, seconds: float, budget_ns: int | None) -> dict:
    params = AircraftParams()
    cfg = base_config(lam)
    if budget_ns is not None:
        cfg = replace(cfg, budget_ns=budget_ns)
    plant = Aircraft(params)
    ctl = NEPSAC(aircraft_prediction_model(params, TS_S), cfg, clock_ns=time.monotonic_ns if budget_ns else None)
    k_on = int(round(T_ON_S / TS_S))
    n = k_on + int(round(seconds / TS_S))
    y = plant.output()["aircraft.z_e[m]"]
    times, its, evals, cut, conv = [], [], [], 0, 0
    for k in range(n):
        if k < k_on:
            u = 0.0
            ctl.track(u, y)
        else:
            t0 = time.perf_counter_ns()
            res = ctl.step(y, Z_REF_M)
            times.append(time.perf_counter_ns() - t0)
            u = res.u
            its.append(res.iterations)
            evals.append(res.evaluations)
            cut += res.budget_exhausted
            conv += res.converged
        y = plant.step(TS_S, {"aircraft.M[N*m]": u, "aircraft.F_x[N]": params.F_x_N})["aircraft.z_e[m]"]
    t_ms = np.array(times) / 1e6
    its_a = np.array(its)
    return {
        "steps": len(times),
        "iterations_median": float(np.median(its_a)),
        "iterations_p99": float(np.percentile(its_a, 99)),
        "iterations_max": int(its_a.max()),
        "simulations_median": float(np.median(evals)),
        "time_ms_median": float(np.median(t_ms)),
        "time_ms_p99": float(np.percentile(t_ms, 99)),
        "time_ms_max": float(t_ms.max()),
        "budget_exhausted_steps": int(cut),
        "converged_fraction": conv / len(times),
        "final_height_m": float(y),
    }


def clutch_slip_side_by_side(engagements: int) -> dict:
    import tempfile
    from pathlib import Path

    from rtctl.clutch_scenarios import clutch_scenario
    from rtctl.run import run_scenario
    from rtctl.runtime.recorder import load_run
    from rtctl.tasklib import clutch_signals as cs
    from rtctl.tasklib.clutch_slip import ClutchSlipConfig, ClutchSlipTask

    init = {"p_wid[s]": 0.0745, "p_low[bar]": 4.8, "s_init[1]": 0.985, "s_dot_init[1/s]": -1.2}
    with tempfile.TemporaryDirectory() as tmp:
        scen = clutch_scenario(clock="sim", n_engagements=engagements, initial=init, output_dir=tmp)
        r = run_scenario(scen, run_dir=Path(tmp) / "run")
        g = load_run(r.result.run_dir).signals["g1ms"]
    names = (cs.SLIP, cs.PHASE, cs.T_SWITCH_ABS, cs.S_INIT, cs.S_DOT_INIT, cs.I_PLOW, cs.I_CMD)
    ticks = np.arange(0, len(g.t_s), 10)  # the 10 ms releases
    tasks = {}
    variants = {"generic": ("generic", "active_set"), "compiled": ("compiled", "active_set"), "fast": ("compiled", "daqp")}
    for code, (model_code, solver) in variants.items():
        cfg = ClutchSlipConfig(name="slip", type="clutch_slip", period_ms=10.0, model="specs/clutch_slip_model.json",
                               lam=10.0, model_code=model_code, solver=solver)
        tasks[code] = ClutchSlipTask(cfg)
        tasks[code].configure()
    t_ns = {k: [] for k in tasks}
    u = {k: [] for k in tasks}
    for k in ticks:
        inp = {n: float(g[n][k]) for n in names}
        slip = int(inp[cs.PHASE]) == cs.PH_SLIP and inp[cs.T_SWITCH_ABS] >= 0
        order = list(variants) if (k // 10) % 2 == 0 else list(variants)[::-1]
        for code in order:
            t0 = time.perf_counter_ns()
            out = tasks[code].step(float(g.t_s[k]), inp)
            dt = time.perf_counter_ns() - t0
            if slip:
                t_ns[code].append(dt)
                u[code].append(out[cs.I_CMD])
    res = {}
    for code in tasks:
        x = np.array(t_ns[code]) / 1e6
        res[code] = {"slip_releases": int(x.size), "time_ms_median": float(np.median(x)),
                     "time_ms_p99": float(np.percentile(x, 99)), "time_ms_max": float(x.max())}
    a = np.array(u["generic"])
    for code in ("compiled", "fast"):
        b = np.array(u[code])
        res[f"{code}_max_abs_current_difference_A"] = float(np.max(np.abs(a - b))) if a.size else None
        res[f"{code}_speed_up_median"] = res["generic"]["time_ms_median"] / res[code]["time_ms_median"]
        res[f"{code}_speed_up_p99"] = res["generic"]["time_ms_p99"] / res[code]["time_ms_p99"]
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="controlled time after the take-off [s]")
    ap.add_argument("--lam", type=float, nargs="+", default=[0.001, 0.01, 0.1])
    ap.add_argument("--budget-ms", type=float, default=TS_S * 1e3, help="time budget per step for the second run")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--clutch-slip", action="store_true", help="the clutch slip task: compiled vs generic model, side by side")
    ap.add_argument("--engagements", type=int, default=4, help="--clutch-slip: engagements of the recorded run")
    args = ap.parse_args()
    if args.clutch_slip:
        res = clutch_slip_side_by_side(args.engagements)
        if args.json:
            print(json.dumps({"machine": platform.processor() or platform.machine(), "clutch_slip": res}, indent=1))
            return
        print(f"clutch slip task (NEPSAC N2 = 5, Nu = 4), same inputs, alternating, {res['generic']['slip_releases']} slip releases")
        print(f"{'model':>9s} {'t med[ms]':>9s} {'t p99[ms]':>9s} {'t max[ms]':>9s}")
        for code in ("generic", "compiled", "fast"):
            s_ = res[code]
            print(f"{code:>9s} {s_['time_ms_median']:9.3f} {s_['time_ms_p99']:9.3f} {s_['time_ms_max']:9.3f}")
        for code in ("compiled", "fast"):
            print(f"{code}: speed-up median {res[f'{code}_speed_up_median']:.2f}x, p99 {res[f'{code}_speed_up_p99']:.2f}x; "
                  f"max |current - generic| {res[f'{code}_max_abs_current_difference_A']:.3g} A")
        return
    budget_ns = int(args.budget_ms * 1e6)
    rows = {}
    for lam in args.lam:
        rows[str(lam)] = {"free": run_once(lam, args.seconds, None), "budget": run_once(lam, args.seconds, budget_ns)}
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(), "budget_ms": args.budget_ms,
                          "seconds": args.seconds, "results": rows}, indent=1))
        return
    print(f"NEPSAC on the aircraft, {args.seconds:g} s controlled, Ts = {TS_S * 1e3:g} ms, budget run: {args.budget_ms:g} ms")
    hdr = (f"{'lambda':>7s} {'run':>6s} {'steps':>5s} {'it med':>6s} {'it p99':>6s} {'it max':>6s} "
           f"{'sims':>5s} {'t med[ms]':>9s} {'t p99[ms]':>9s} {'t max[ms]':>9s} {'cut':>4s} {'conv':>5s}")
    print(hdr)
    for lam, r in rows.items():
        for name, s in r.items():
            print(f"{lam:>7s} {name:>6s} {s['steps']:5d} {s['iterations_median']:6.1f} {s['iterations_p99']:6.1f} "
                  f"{s['iterations_max']:6d} {s['simulations_median']:5.1f} {s['time_ms_median']:9.2f} "
                  f"{s['time_ms_p99']:9.2f} {s['time_ms_max']:9.2f} {s['budget_exhausted_steps']:4d} "
                  f"{s['converged_fraction']:5.2f}")


if __name__ == "__main__":
    main()
