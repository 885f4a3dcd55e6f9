"""Benchmark: NEPSAC iterations and compute time per step on the aircraft (section 5.3).

    rtctl bench nepsac [--seconds 30] [--lam 0.001 0.01 0.1] [--budget-ms 50] [--json]

The wet clutch's slip NEPSAC, side by side in three variants: ``rtctl bench clutch-slip``.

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
from rtctl.control.nonlinear.nepsac import NEPSAC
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="controlled time after the take-off [s]")
    ap.add_argument("--lam", type=float, nargs="+", default=[0.001, 0.01, 0.1])
    ap.add_argument("--budget-ms", type=float, default=TS_S * 1e3, help="time budget per step for the second run")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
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
