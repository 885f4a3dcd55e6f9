"""The wet clutch's slip task (NEPSAC, N2 = 5, Nu = 4, 10 ms) in three variants side by side
in one run (issue 17 item 5):

    rtctl bench clutch-slip [--engagements 4] [--json]

``generic`` (generic batched NARX, Python primal active-set QP: the former path), ``compiled``
(generated NARX horizon code, same QP) and ``fast`` (generated code, DAQP: the task's default).
A simulated-clock clutch run records the slip task's inputs; the three tasks are then fed the
same inputs release by release, alternately, each release timed with ``time.perf_counter_ns``;
their currents are compared.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np


def clutch_slip_side_by_side(engagements: int) -> dict:
    import tempfile
    from pathlib import Path

    from rtctl.apps.clutch.scenarios import clutch_scenario
    from rtctl.rig.run import run_scenario
    from rtctl.runtime.recorder import load_run
    from rtctl.apps.clutch import signals as cs
    from rtctl.apps.clutch.slip import ClutchSlipConfig, ClutchSlipTask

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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rtctl bench clutch-slip", description=__doc__.splitlines()[0])
    ap.add_argument("--engagements", type=int, default=4, help="engagements of the recorded run")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    res = clutch_slip_side_by_side(args.engagements)
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(), "clutch_slip": res}, indent=1))
        return 0
    print(f"clutch slip task (NEPSAC N2 = 5, Nu = 4), same inputs, alternating, {res['generic']['slip_releases']} slip releases")
    print(f"{'model':>9s} {'t med[ms]':>9s} {'t p99[ms]':>9s} {'t max[ms]':>9s}")
    for code in ("generic", "compiled", "fast"):
        s_ = res[code]
        print(f"{code:>9s} {s_['time_ms_median']:9.3f} {s_['time_ms_p99']:9.3f} {s_['time_ms_max']:9.3f}")
    for code in ("compiled", "fast"):
        print(f"{code}: speed-up median {res[f'{code}_speed_up_median']:.2f}x, p99 {res[f'{code}_speed_up_p99']:.2f}x; "
              f"max |current - generic| {res[f'{code}_max_abs_current_difference_A']:.3g} A")
    return 0
