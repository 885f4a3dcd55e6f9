"""Wall time of one campaign with 1, 2, ... local workers, side by side (speed-up), and a
check that every worker count gives the same results table (deterministic columns) — plus
the worst cases found.

    python rtctl/bench/campaign.py [CAMPAIGN] [--workers 1,2] [--limit N] [--out DIR] [--json]
    rtctl bench campaign msd-robustness --workers 1,2

Each worker count runs the whole campaign with ``rtctl campaign`` in a fresh output
directory (the command's own wall time, cluster start-up included). Wall times on a shared
machine are noisy: the load average is printed next to them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _deterministic(campaign, rows: list[dict]) -> list[list[str]]:
    cols = ["case", "case_id", *campaign.param_columns]
    cols += [c for m in campaign.metrics if m.deterministic for c in m.columns]
    cols += ["status"]
    return [[repr(r.get(c)) for c in cols] for r in rows]


def main(argv=None) -> int:
    from rtctl.campaign.spec import load_campaign
    from rtctl.campaign.store import read_table

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("campaign", nargs="?", default="msd-robustness")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    ap.add_argument("--limit", type=int)
    ap.add_argument("--out", help="keep the results here (default: a temporary directory)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    counts = [int(x) for x in args.workers.split(",") if x.strip()]
    campaign = load_campaign(args.campaign, limit=args.limit)
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="rtctl-bench-campaign-"))
    results = []
    tables = {}
    for n in counts:
        out = base / f"workers{n}"
        cmd = [sys.executable, "-m", "rtctl", "campaign", args.campaign, "--workers", str(n), "--out", str(out), "--json", "-q"]
        if args.limit:
            cmd += ["--limit", str(args.limit)]
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode not in (0, 1):
            print(p.stderr, file=sys.stderr)
            return p.returncode
        s = json.loads(p.stdout)
        rows = read_table(s["results"])
        tables[n] = _deterministic(campaign, rows)
        case_wall = sum(r["wall_s"] for r in rows if isinstance(r.get("wall_s"), (int, float)))
        results.append({"workers": n, "wall_s": round(wall, 2), "campaign_wall_s": s["wall_s"], "cases": s["cases"],
                        "ok": s["ok"], "failed": s["failed"], "sum_case_wall_s": round(case_wall, 2),
                        "load_before": round(load0, 2), "load_after": round(os.getloadavg()[0], 2),
                        "summary": s["summary"]})
    t1 = results[0]["wall_s"]
    for r in results:
        r["speedup_vs_first"] = round(t1 / r["wall_s"], 2)
    same = all(tables[n] == tables[counts[0]] for n in counts)
    report = {"campaign": campaign.name, "cpus": len(os.sched_getaffinity(0)), "runs": results,
              "tables_identical": same, "out": str(base)}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"campaign {campaign.name}: {len(campaign.cases)} cases; {report['cpus']} CPU(s) (shared machine: see load)")
        print(f"{'workers':>7s} {'wall [s]':>9s} {'speed-up':>8s} {'ok':>5s} {'failed':>6s} {'sum of case walls [s]':>21s}  load before/after")
        for r in results:
            print(f"{r['workers']:7d} {r['wall_s']:9.1f} {r['speedup_vs_first']:8.2f} {r['ok']:5d} {r['failed']:6d} "
                  f"{r['sum_case_wall_s']:21.1f}  {r['load_before']}/{r['load_after']}")
        print(f"results tables identical across worker counts (deterministic columns): {same}")
        print(f"summaries (worst cases): {', '.join(r['summary'] for r in results)}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
