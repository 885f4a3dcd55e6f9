"""Benchmark: ``EPSAC.step`` per QP backend vs today's filtering path, on the default MSD loop.

    rtctl bench epsac [--seconds 20] [--json]

The controller is the default scenario's (rtctl/scenarios/msd_epsac.toml: Nu = 1, N2 = 8,
C/D = 1/(1 - q^-1), |u| ≤ 1 N, |y| ≤ 2 mm) on the discrete MSD plant (3.25), with the
scenario's set-point and disturbance profiles. Four controllers run side by side in one
process, each on its own plant copy, in blocks of 100 steps taken in turn (order rotating),
so they see the same machine load while each has its own code in cache (the reported
figures); a second pass interleaves them step by step ("interleaved_median_us"). They are: EPSAC (precomputed step map, prepared solver) with DAQP, OSQP and the active set, and
"today's path" — ``epsac_reference.FilteringEPSAC`` with OSQP (lfilter per step, QP built
and solved one-off), which is what EPSAC computed before. Every step is timed with
``perf_counter_ns`` after each controller's ``warm_up``. Reported: median, p99, max per path,
the speed-up of each path over today's, and the largest |Δu| and |Δy| between the closed
loops (they must coincide: same controller, different arithmetic).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from plants.msd import MSDDiscrete
from rtctl.control.linear.epsac import EPSAC
from rtctl.control.linear.epsac_reference import FilteringEPSAC
from rtctl.rig.scenario import default_scenario_path, load_scenario

PATHS = ("today_filter_osqp", "daqp", "osqp", "active_set")


def default_controller():
    """(model, EPSACConfig with the scenario's solver, profiles) of the default scenario."""
    from rtctl.signals import parse_signal
    from rtctl.tasklib.epsac_task import EPSACTaskConfig
    from rtctl.tasklib.profile import ProfileConfig

    scen = load_scenario(default_scenario_path())
    ep = next(t for t in scen.tasks if isinstance(t, EPSACTaskConfig))
    profiles = {t.output: t for t in scen.tasks if isinstance(t, ProfileConfig)}
    model = ep.model.build(parse_signal(ep.output).unit, parse_signal(ep.measurement).unit)
    return model, ep, profiles


def _profile(cfg, t_s: float) -> float:
    k = int(np.searchsorted(np.asarray(cfg.times_s), t_s, side="right")) - 1
    return float(cfg.values[max(k, 0)])


BLOCK = 100  # steps per block in the blocked timing


def _controllers(model, ep):
    from dataclasses import replace

    base_cfg = ep.epsac_config()
    ctrls = {
        "today_filter_osqp": FilteringEPSAC(model, replace(base_cfg, solver="osqp"), u0=ep.u0),
        "daqp": EPSAC(model, replace(base_cfg, solver="daqp"), u0=ep.u0),
        "osqp": EPSAC(model, replace(base_cfg, solver="osqp"), u0=ep.u0),
        "active_set": EPSAC(model, replace(base_cfg, solver="active_set"), u0=ep.u0),
    }
    for c in ctrls.values():
        c.warm_up()
    return ctrls


def _loops(model, ep, profiles, n_steps: int, blocked: bool):
    """Closed loops of all controllers; blocked: each runs BLOCK steps in turn (order rotating),
    else all controllers per step. Returns per-step ns, u and y per controller."""
    ctrls = _controllers(model, ep)
    plants = {k: MSDDiscrete() for k in ctrls}
    ys = {k: p.output()["msd.y[mm]"] for k, p in plants.items()}
    times = {k: np.zeros(n_steps) for k in ctrls}
    U = {k: np.zeros(n_steps) for k in ctrls}
    Y = {k: np.zeros(n_steps) for k in ctrls}
    w_cfg, n_cfg = profiles[ep.setpoint], profiles["msd.n[mm]"]
    clock = time.perf_counter_ns
    names = list(ctrls)

    def one(k, i):
        t_s = (i * model.Ts_s) % 10.0  # the scenario's 10 s profile, repeated
        w, dist = _profile(w_cfg, t_s), _profile(n_cfg, t_s)
        c = ctrls[k]
        t0 = clock()
        u = c.step(ys[k], w).u
        times[k][i] = clock() - t0
        U[k][i] = u
        ys[k] = plants[k].step(model.Ts_s, {"msd.u[N]": u, "msd.n[mm]": dist})["msd.y[mm]"]
        Y[k][i] = ys[k]

    if blocked:
        for b0 in range(0, n_steps, BLOCK):
            r = (b0 // BLOCK) % len(names)
            for k in names[r:] + names[:r]:
                for i in range(b0, min(b0 + BLOCK, n_steps)):
                    one(k, i)
    else:
        for i in range(n_steps):
            for k in names:
                one(k, i)
    return times, U, Y


def run(seconds: float) -> dict:
    model, ep, profiles = default_controller()
    n_steps = int(round(seconds / model.Ts_s))
    times, U, Y = _loops(model, ep, profiles, n_steps, blocked=True)
    times_i, _, _ = _loops(model, ep, profiles, n_steps, blocked=False)
    ref = "today_filter_osqp"
    med = {k: float(np.median(v) / 1e3) for k, v in times.items()}
    return {
        "n_steps": n_steps,
        "load_average_1min": os.getloadavg()[0],
        "step_us": {k: {"median_us": med[k], "p99_us": float(np.percentile(v, 99) / 1e3), "max_us": float(v.max() / 1e3),
                        "interleaved_median_us": float(np.median(times_i[k]) / 1e3)}
                    for k, v in times.items()},
        "speedup_vs_today_median": {k: med[ref] / med[k] for k in times if k != ref},
        "speedup_vs_today_interleaved_median": {k: float(np.median(times_i[ref]) / np.median(times_i[k])) for k in times if k != ref},
        "max_abs_du_vs_daqp": {k: float(np.max(np.abs(U[k] - U["daqp"]))) for k in times if k != "daqp"},
        "max_abs_dy_vs_daqp": {k: float(np.max(np.abs(Y[k] - Y["daqp"]))) for k in times if k != "daqp"},
        "u_saturated_fraction": float(np.mean(np.abs(U["daqp"]) >= 1.0 - 1e-9)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="closed-loop time (default 20 s = 2000 steps)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    res = run(args.seconds)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"EPSAC.step on the default MSD controller, {res['n_steps']} steps per path, blocked "
          f"(load average {res['load_average_1min']:.2f}); [interleaved median, speed-up]")
    print(f"  {'path':<20}{'median us':>11}{'p99 us':>10}{'max us':>10}{'speed-up':>10}{'max|du| vs daqp':>17}   interleaved")
    for k, v in res["step_us"].items():
        sp = res["speedup_vs_today_median"].get(k)
        spi = res["speedup_vs_today_interleaved_median"].get(k)
        du = res["max_abs_du_vs_daqp"].get(k)
        print(f"  {k:<20}{v['median_us']:>11.1f}{v['p99_us']:>10.1f}{v['max_us']:>10.1f}"
              f"{(f'{sp:.1f}x' if sp else '-'):>10}{(f'{du:.2e}' if du is not None else '-'):>17}"
              f"   [{v['interleaved_median_us']:.1f}{f', {spi:.1f}x' if spi else ''}]")
    print(f"  closed loops: max|Δy| vs daqp {res['max_abs_dy_vs_daqp']}; u saturated {100 * res['u_saturated_fraction']:.0f} % of steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
