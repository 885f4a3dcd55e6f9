"""Benchmark: compute time per control step of PAMPC, OSQP-EPSAC and active-set EPSAC on the
2-mass non-collocated MSD (thesis section 4.4.3, fig. 4.6(a)).

All controllers run in one loop, each against its own copy of the continuous plant
(``plants.msd.TwoMassMSD``, Ts = 10 ms, y2 in cm, -1.82 V <= u <= 2.86 V), on a repeated
set-point profile (0.3, -0.2, 0.5, 0.1 cm, 0.5 s each) so that constraints become active
after every step. Within a sample the controllers are stepped in a rotating order; only
``controller.step`` is timed (time.perf_counter_ns).

Controllers
    pampc_offline   PAMPC Nu=5, N1=4, N2=28, τ=6, Λ learnt offline for the 0.3 cm step and
                    carried over (remark 4.2.1, first variant)
    pampc_online    the same with Λ re-initialised to 1e-6 every sample (second variant)
    epsac_osqp      EPSAC with the same horizons, cost λΣΔu² (λ = 1e-6) and constraints, OSQP
    epsac_as        the same, active-set QP (eq. 2.7–2.8)
    qpmpc_osqp      the thesis's QP-MPC comparison: Nu=14, N1=1, N2=15, Λ=0, τ=1, OSQP
    qpmpc_as        the same, active-set QP

Usage: python rtctl/bench/pampc.py [--repeats N] [--json]   (or: rtctl bench pampc -- ...)
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from plants.msd import TwoMassParams
from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Penalty, Solver
from rtctl.control.linear.pampc import PAMPC, DisturbanceFilter, PenaltyVariant, offline_penalty, with_disturbance_filter
from rtctl.reproduce.pampc_msd2 import HORIZONS, TAU, U_MAX_V, U_MIN_V, Loop, model_for, pampc_config, qp_controller

PROFILE_CM = (0.3, -0.2, 0.5, 0.1)
SEG = 50  # samples per set-point


def build(model):
    cfg_off = pampc_config(variant=PenaltyVariant.OFFLINE)
    lam = offline_penalty(model, cfg_off, np.full(100, 0.3)).lam
    eps_cfg = EPSACConfig(horizons=HORIZONS, penalty=Penalty.INCREMENT, lam=1e-6, ref_alpha=math.exp(-1.0 / TAU),
                          constraints=Constraints(u_min=U_MIN_V, u_max=U_MAX_V))
    return {
        "pampc_offline": PAMPC(model, replace(cfg_off, lam_fixed=tuple(lam))),
        "pampc_online": PAMPC(model, pampc_config(variant=PenaltyVariant.ONLINE)),
        "epsac_osqp": EPSAC(model, replace(eps_cfg, solver=Solver.OSQP)),
        "epsac_as": EPSAC(model, replace(eps_cfg, solver=Solver.ACTIVE_SET)),
        "qpmpc_osqp": qp_controller(model, Solver.OSQP),
        "qpmpc_as": qp_controller(model, Solver.ACTIVE_SET),
    }


def run(repeats: int) -> dict:
    model = with_disturbance_filter(model_for(), DisturbanceFilter.INTEGRATOR)
    ctls = build(model)
    w = np.tile(np.repeat(PROFILE_CM, SEG), repeats)
    n = w.size
    loops = {k: Loop(c, TwoMassParams(), n) for k, c in ctls.items()}
    names = list(loops)
    for k in range(n):
        off = k % len(names)
        for name in names[off:] + names[:off]:
            loops[name].tick(k, float(w[k]))
    # samples where the constrained QP of the same horizons had an active constraint
    active = np.array([st.qp_iterations > 0 for st in loops["epsac_as"].steps])
    import os

    out = {"samples": int(n), "active_samples": int(active.sum()), "python": platform.python_version(),
           "machine": platform.machine(), "loadavg_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
           "controllers": {}}
    for name, lp in loops.items():
        t_us = lp.t_ns / 1e3
        viol = int(np.sum((lp.u > U_MAX_V + 1e-6) | (lp.u < U_MIN_V - 1e-6)))
        extra = {}
        if name.startswith("pampc"):
            its = np.array([st.iterations for st in lp.steps])
            extra = {"adaptation_iterations_median": float(np.median(its)), "adaptation_iterations_max": int(its.max())}
        out["controllers"][name] = {
            "median_us": float(np.median(t_us)), "p99_us": float(np.percentile(t_us, 99)),
            "median_active_us": float(np.median(t_us[active])) if active.any() else None,
            "p99_active_us": float(np.percentile(t_us[active], 99)) if active.any() else None,
            "max_us": float(t_us.max()), "input_violations": viol, **extra,
        }
    ref = out["controllers"]
    out["ratios_median"] = {
        "pampc_offline/epsac_as": ref["pampc_offline"]["median_us"] / ref["epsac_as"]["median_us"],
        "pampc_offline/epsac_osqp": ref["pampc_offline"]["median_us"] / ref["epsac_osqp"]["median_us"],
        "pampc_online/epsac_as": ref["pampc_online"]["median_us"] / ref["epsac_as"]["median_us"],
        "pampc_online/epsac_osqp": ref["pampc_online"]["median_us"] / ref["epsac_osqp"]["median_us"],
        "pampc_offline/qpmpc_as": ref["pampc_offline"]["median_us"] / ref["qpmpc_as"]["median_us"],
        "pampc_offline/qpmpc_osqp": ref["pampc_offline"]["median_us"] / ref["qpmpc_osqp"]["median_us"],
    }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="repetitions of the 4-step set-point profile")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        print("bench_pampc: --repeats must be >= 1", file=sys.stderr)
        return 2
    res = run(args.repeats)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"2-mass MSD, {res['samples']} samples ({res['active_samples']} with active constraints), "
          f"Python {res['python']} on {res['machine']}, load average {res['loadavg_1min']:.2f} on {res['cpus']} CPUs "
          "(p99 is sensitive to load)")
    hdr = f"{'controller':15s} {'median µs':>10s} {'p99 µs':>10s} {'med act µs':>11s} {'p99 act µs':>11s} {'max µs':>10s} {'viol':>5s}"
    print(hdr)
    print("-" * len(hdr))
    for name, c in res["controllers"].items():
        fmt = lambda v: f"{v:10.1f}" if v is not None else f"{'-':>10s}"  # noqa: E731
        print(f"{name:15s} {fmt(c['median_us'])} {fmt(c['p99_us'])} {fmt(c['median_active_us']):>11s} "
              f"{fmt(c['p99_active_us']):>11s} {fmt(c['max_us'])} {c['input_violations']:5d}")
    print("median ratios: " + ", ".join(f"{k} = {v:.3f}" for k, v in res["ratios_median"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
