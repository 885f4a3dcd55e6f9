"""Benchmark: per-sample compute of distributed vs centralised NMPC (thesis remark 6.2.1).

    python rtctl/apps/hydrostat/bench.py [--M 2 4 8 16 32] [--samples 20] [--drivetrain-samples 300] [--json]

1. The two-motor drivetrain: DNMPC (both agents of algorithm 9, one exchange) and CNMPC
   (multivariable NEPSAC, joint QP) in closed loop on two instances of the plant, alternating
   sample by sample; wall time (perf_counter_ns) and CPU time of the thread (thread_time_ns)
   per sample: mean, p50, p99, max.
2. The chain of M coupled subsystems (plants/hydrostat_chain.py) for each M: mean and max per
   sample, DNMPC with all M agents in sequence and per agent, CNMPC, and linear fits t = a + b·M
   with the log-log slope (1 = linear growth).

Run both controllers side by side in one process; the machine is shared, so maxima and means
carry other processes' load — compare ratios from one run, and CPU times.
"""

from __future__ import annotations

import argparse
import json

from rtctl.apps.hydrostat.scaling import DEFAULT_M, linear_fit, measure_drivetrain, scaling


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--M", type=int, nargs="+", default=list(DEFAULT_M))
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--drivetrain-samples", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    side = measure_drivetrain(a.drivetrain_samples)
    rows = scaling(a.M, a.samples)
    out = {"drivetrain": side, "scaling": rows, "fit": {k: linear_fit(rows, k) for k in
                                                       ("dnmpc_ms", "cnmpc_ms", "dnmpc_cpu_ms", "cnmpc_cpu_ms")}}
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"drivetrain, {side['samples']} samples, per sample [ms]:      mean     p50     p99     max")
    for k in ("dnmpc_wall", "dnmpc_cpu", "cnmpc_wall", "cnmpc_cpu"):
        s = side[k]
        print(f"  {k:12s}                             {s['mean_ms']:7.2f} {s['p50_ms']:7.2f} {s['p99_ms']:7.2f} {s['max_ms']:7.2f}")
    print("chain of M subsystems, per sample [ms] (mean; CPU in brackets):")
    print("   M   DNMPC all agents      per agent     CNMPC                CNMPC/DNMPC")
    for r in rows:
        print(f"  {r['M']:2d}   {r['dnmpc_ms']:8.2f} ({r['dnmpc_cpu_ms']:7.2f})  {r['dnmpc_agent_ms']:7.2f}     "
              f"{r['cnmpc_ms']:8.2f} ({r['cnmpc_cpu_ms']:7.2f})   {r['cnmpc_ms'] / r['dnmpc_ms']:6.2f}")
    for k, f in out["fit"].items():
        print(f"  fit {k:13s}: {f['intercept_ms']:8.2f} + {f['ms_per_subsystem']:6.2f}·M ms, R² {f['r2_linear']:.3f}, "
              f"log-log slope {f['loglog_slope']:.2f}")


if __name__ == "__main__":
    main()
