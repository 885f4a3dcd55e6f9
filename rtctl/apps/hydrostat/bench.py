"""Benchmark: per-sample compute of distributed vs centralised NMPC (thesis remark 6.2.1).

    python rtctl/apps/hydrostat/bench.py [--M 2 4 8 16 32] [--samples 20] [--drivetrain-samples 300] [--json]

1. The two-motor drivetrain: DNMPC (both agents of algorithm 9, one exchange) and CNMPC
   (multivariable NEPSAC, joint QP) in closed loop on two instances of the plant, alternating
   sample by sample; CPU time of the thread (thread_time_ns) per sample: mean, p50, p99, max,
   DNMPC as the total work Σ t_i and the slowest agent max t_i.
2. The chain of M coupled subsystems (plants/hydrostat_chain.py) for each M, CPU time: DNMPC
   total work Σ t_i, slowest agent max t_i, sequential latency with a CAN hop per message,
   CNMPC; simulated trajectory samples × states; linear fits t = a + b·M with the log-log slope.

Run both controllers side by side in one process; the machine is shared, so maxima and means
carry other processes' load — compare ratios from one run, and CPU times.
"""

from __future__ import annotations

import argparse
import json

from rtctl.apps.hydrostat.scaling import DEFAULT_M, PROFILE_PARTS, linear_fit, measure_drivetrain, profile_drivetrain, scaling


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--M", type=int, nargs="+", default=list(DEFAULT_M))
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--drivetrain-samples", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    side = measure_drivetrain(a.drivetrain_samples, repeats=3)
    where = profile_drivetrain(a.drivetrain_samples)
    rows = scaling(a.M, a.samples)
    out = {"drivetrain": side, "profile": where, "scaling": rows, "fit": {k: linear_fit(rows, k) for k in
                                                       ("dnmpc_work_ms", "dnmpc_slowest_agent_ms", "cnmpc_ms")}}
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"drivetrain, {side['samples']} samples, CPU per sample [ms]:  mean     p50     p99     max")
    for k in ("dnmpc_work", "dnmpc_slowest_agent", "cnmpc"):
        s = side[k]
        print(f"  {k:20s}                     {s['mean_ms']:7.2f} {s['p50_ms']:7.2f} {s['p99_ms']:7.2f} {s['max_ms']:7.2f}")
    print(f"  CNMPC/DNMPC: mean {side['cnmpc_over_dnmpc_mean']:.2f}, max {side['cnmpc_over_dnmpc_max']:.2f}, "
          f"simulated trajectory samples x states {side['cnmpc_over_dnmpc_traj_states']:.2f} "
          f"({side['dnmpc_traj_states']:.0f} / {side['cnmpc_traj_states']:.0f}; "
          f"{side['cnmpc_traj_states_if_base_resimulated']:.0f} if CNMPC re-simulated each accepted candidate)")
    mo = side["min_over_repeats"]
    print(f"  per-sample minimum over {mo['repeats']} identical runs: DNMPC mean {mo['dnmpc_work_mean_ms']:.3f} max "
          f"{mo['dnmpc_work_max_ms']:.3f}, CNMPC mean {mo['cnmpc_mean_ms']:.3f} max {mo['cnmpc_max_ms']:.3f} ms; "
          f"CNMPC/DNMPC mean {mo['cnmpc_over_dnmpc_mean']:.2f}, max {mo['cnmpc_over_dnmpc_max']:.2f}")
    th = side["thesis_cnmpc"]
    print(f"  thesis-reading CNMPC (to |du| <= {th['config']['tol_u_pct']:g} %, {th['config']['qp_solver']} QP, not like for "
          f"like): mean {th['cpu']['mean_ms']:.2f} max {th['cpu']['max_ms']:.2f} ms, /DNMPC mean {th['over_dnmpc_mean']:.2f} "
          f"max {th['over_dnmpc_max']:.2f}, iterations mean {th['iterations']['mean']:.1f} max {th['iterations']['max']}, "
          f"safety-cap hits {th['cap_hits']}, traj x states {th['traj_states']:.0f}")
    print("drivetrain, where the time goes (exclusive CPU per sample, us, profiled run):")
    print("  part                   DNMPC    CNMPC   CNMPC/DNMPC")
    for k in ("total", *PROFILE_PARTS):
        dv, cv = where["dnmpc"][f"{k}_us"], where["cnmpc"][f"{k}_us"]
        print(f"  {k:20s} {dv:7.1f}  {cv:7.1f}   {cv / dv if dv > 0 else float('nan'):6.2f}")
    print("chain of M subsystems, CPU per sample [ms] (mean):")
    print("   M   DNMPC work   slowest agent   latency (CAN hops)   CNMPC   CNMPC/work   traj x states DNMPC / CNMPC")
    for r in rows:
        print(f"  {r['M']:2d}   {r['dnmpc_work_ms']:9.2f}   {r['dnmpc_slowest_agent_ms']:13.2f}   "
              f"{r['dnmpc_latency_can_ms']:18.2f}   {r['cnmpc_ms']:6.2f}   {r['cnmpc_over_dnmpc_work']:10.2f}   "
              f"{r['dnmpc_traj_states']:10.0f} / {r['cnmpc_traj_states']:.0f}")
    for k, f in out["fit"].items():
        print(f"  fit {k:22s}: {f['intercept_ms']:8.2f} + {f['ms_per_subsystem']:6.2f}·M ms, R² {f['r2_linear']:.3f}, "
              f"log-log slope {f['loglog_slope']:.2f}")


if __name__ == "__main__":
    main()
