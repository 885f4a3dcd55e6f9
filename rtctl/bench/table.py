"""Benchmark: explicit table (vectorised and tree point location) vs OSQP vs active-set QP.

Per-call latency of the three ways to get u(t) for the same parameters, measured in the same
run (each θ goes through all four paths back to back, so they see the same machine load),
reported as median, p99 and max in microseconds, plus the mp-QP compile time and the worst
disagreement between the paths. Works on any table file (its QP is rebuilt from the table's
provenance) or on the built-in MSD (3.25) cases:

    python rtctl/bench/table.py                          # all MSD cases
    python rtctl/bench/table.py --case msd-nu2-setpoint  # one case
    python rtctl/bench/table.py --table clutch.table     # any compiled table
    python rtctl/bench/table.py --json                   # machine-readable

The OSQP path is the project's OSQPBackend as EPSAC uses it (set up once, vectors updated and
warm started per call; it also silences OSQP's per-solve print by redirecting fd 1, which is
part of the measured cost). The active-set path is rtctl.control.qp.ActiveSetQP.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import sys
import time
from contextlib import contextmanager

import numpy as np

from rtctl.geometry.polytope import Polytope
from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons
from rtctl.control.explicit.build import build_table
from rtctl.control.explicit.table import ExplicitTable
from rtctl.control.models.iomodel import IOModel
from rtctl.control.qp import ActiveSetQP, OSQPBackend
from rtctl.control.models.realisation import realise, state_bounds
from rtctl.control.linear.ssmpc import StateConstraints

MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, Ts_s=0.01, u_unit="N", y_unit="mm")


def msd_case(Nu: int, setpoint: bool, lam: float = 0.1) -> tuple[ExplicitTable, float]:
    """MSD (3.25), nominal realisation, N2 = 8, |y| ≤ 2 mm, |u| ≤ 1 N, λ Σu²; returns (table, compile s)."""
    real = realise(MSD, disturbance=False)
    lo, hi = state_bounds(real, y=(-2, 2), u=(-1, 1))
    cfg = EPSACConfig(horizons=Horizons(1, 8, Nu), penalty="u", lam=lam, constraints=Constraints(u_min=-1, u_max=1))
    Th = Polytope.box(np.r_[lo, -1.5], np.r_[hi, 1.5]) if setpoint else Polytope.box(lo, hi)
    t0 = time.perf_counter()
    table = build_table(MSD, cfg, Th, setpoint=None if setpoint else 0.0, state_constraints=StateConstraints.box(lo, hi))
    return table, time.perf_counter() - t0


CLUTCH_FILL = IOModel(A=[1, -2.736, 2.515, -0.7764], B=[0, 0.234], delay=1, D=[1, -1], Ts_s=0.001, u_unit="A", y_unit="bar")


def clutch_fill_case() -> tuple[ExplicitTable, float]:
    """Provisional clutch-fill EPSAC (5.33)/(5.34): N1 = 2, Nu = 1, N2 = 10, λ = 1e-3,
    C/D = 1/(1 - q^-1), 0 ≤ I ≤ 0.8 A, 0 ≤ P ≤ 14 bar on y(t+N1..t+N2); θ = [P̂(t), P̂(t-1),
    P̂(t-2), I(t-1), n(t), w] with n ∈ [-1, 1] bar and w ∈ [0, 14] bar. The certified
    clutch-fill table of the reproduction replaces this through --table."""
    real = realise(CLUTCH_FILL, disturbance=True)
    lo, hi = state_bounds(real, y=(0, 14), u=(0, 0.8), n=(-1, 1))
    cfg = EPSACConfig(horizons=Horizons(2, 10, 1), penalty="u", lam=1e-3,
                      constraints=Constraints(u_min=0, u_max=0.8, y_min=0, y_max=14))
    t0 = time.perf_counter()
    table = build_table(CLUTCH_FILL, cfg, Polytope.box(np.r_[lo, 0.0], np.r_[hi, 14.0]), disturbance=True, setpoint=None)
    return table, time.perf_counter() - t0


CASES = {
    f"msd-nu{nu}{'-setpoint' if sp else ''}": (lambda nu=nu, sp=sp: msd_case(nu, sp))
    for sp in (False, True)
    for nu in (1, 2, 3)
}
CASES["clutch-fill"] = clutch_fill_case


@contextmanager
def _stdout_to_devnull():
    """Keep C-level prints (OSQP) out of the report: fd 1 to /dev/null, C buffers flushed."""
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def bench(table: ExplicitTable, n_points: int = 2000, seed: int = 0, warmup: int = 50) -> dict:
    """Time the four paths on ``n_points`` uniform samples of the table's X_F."""
    cqp = table.condensed_qp()
    pts = table.feasible_set.sample(n_points + warmup, np.random.default_rng(seed))
    osqp, act = OSQPBackend(), ActiveSetQP()
    names = ("table_vector", "table_tree", "osqp", "active_set")
    times = {k: np.zeros(n_points) for k in names}
    u = {k: np.zeros(n_points) for k in names}
    clock = time.perf_counter_ns
    fail_status: list[str] = []
    with _stdout_to_devnull():
        for i, th in enumerate(pts):
            j = i - warmup
            t0 = clock()
            r1 = table.evaluate(th, "vector")
            t1 = clock()
            r2 = table.evaluate(th, "tree")
            t2 = clock()
            H, q, M, N = cqp.qp_at(th)
            s1 = osqp.solve(H, q, M, N)
            t3 = clock()
            H, q, M, N = cqp.qp_at(th)
            s2 = act.solve(H, q, M, N)
            t4 = clock()
            if j < 0:
                continue
            times["table_vector"][j], times["table_tree"][j] = t1 - t0, t2 - t1
            times["osqp"][j], times["active_set"][j] = t3 - t2, t4 - t3
            u["table_vector"][j], u["table_tree"][j] = r1.u[0], r2.u[0]
            u["osqp"][j] = s1.x[0] if s1.ok else np.nan
            if not s1.ok:
                fail_status.append(s1.status.value)
            u["active_set"][j] = s2.x[0] if s2.ok else np.nan
    out = {
        "n_points": n_points,
        "n_regions": table.n_regions,
        "n_params": table.n_params,
        "qp_size": {"n_U": int(cqp.Phi.shape[0]), "n_rows": int(cqp.Xi.shape[0])},
        "compile_time_s": table.metadata.get("mpqp", {}).get("compile_time_s"),
        "latency_us": {
            k: {
                "median": float(np.median(v) / 1e3),
                "p99": float(np.percentile(v, 99) / 1e3),
                "max": float(v.max() / 1e3),
            }
            for k, v in times.items()
        },
        "max_abs_diff_vs_osqp": {k: float(np.nanmax(np.abs(u[k] - u["osqp"]))) for k in ("table_vector", "table_tree", "active_set")},
        "solver_failures": {k: int(np.isnan(u[k]).sum()) for k in names},
        "osqp_failure_status": sorted({str(st) for st in fail_status}),
    }
    return out


def outside_check(table: ExplicitTable, n_points: int = 1000, seed: int = 1, widen: float = 1.3) -> dict:
    """Sample θ in the parameter box widened by ``widen`` along the state coordinates and
    compare the table's "outside X_F" with OSQP's status (points within 1e-6 of the QP's
    feasibility boundary, by an LP margin, are skipped). Points outside Θ where the QP is
    feasible are counted apart: the table's domain is X_F ∩ Θ and it never extrapolates."""
    from scipy.optimize import linprog

    cqp = table.condensed_qp()
    lo, hi = table.parameter_set.bounding_box()
    c = 0.5 * (lo + hi)
    n_s = table.metadata.get("layout", {}).get("n_states", len(lo))
    half = 0.5 * (hi - lo)
    half[:n_s] *= widen
    rng = np.random.default_rng(seed)
    pts = rng.uniform(c - half, c + half, size=(n_points, len(lo)))
    osqp = OSQPBackend()
    counts = {"both_feasible": 0, "both_infeasible": 0, "disagree": 0, "near_boundary_skipped": 0,
              "outside_theta_qp_feasible": 0}
    Theta = table.parameter_set
    m, nu = cqp.Xi.shape
    with _stdout_to_devnull():
        for th in pts:
            lp = linprog(np.r_[np.zeros(nu), -1.0], A_ub=np.hstack([cqp.Xi, np.ones((m, 1))]),
                         b_ub=cqp.f + cqp.Pi @ th, bounds=[(None, None)] * nu + [(None, 1.0)], method="highs")
            if abs(lp.fun) < 1e-6:
                counts["near_boundary_skipped"] += 1
                continue
            feas_tab = table.evaluate(th).region >= 0
            feas_qp = osqp.solve(*cqp.qp_at(th)).ok
            if not Theta.contains(th, tol=0.0) and not feas_tab and feas_qp:
                # the table covers X_F ∩ Θ only; beyond the caller's Θ it reports "outside" by design
                counts["outside_theta_qp_feasible"] += 1
            elif feas_tab and feas_qp:
                counts["both_feasible"] += 1
            elif not feas_tab and not feas_qp:
                counts["both_infeasible"] += 1
            else:
                counts["disagree"] += 1
    return counts


def _print(name: str, res: dict, build_s: float | None) -> None:
    comp = f"{build_s:.3f} s" if build_s is not None else f"{res['compile_time_s']:.3f} s (stored)"
    print(f"\n{name}: {res['n_regions']} regions, θ ∈ R^{res['n_params']}, QP {res['qp_size']['n_U']} vars x "
          f"{res['qp_size']['n_rows']} rows, mp-QP compile {comp}, {res['n_points']} calls")
    print(f"  {'path':<14}{'median us':>11}{'p99 us':>10}{'max us':>10}{'max|du| vs OSQP':>18}")
    for k, v in res["latency_us"].items():
        d = res["max_abs_diff_vs_osqp"].get(k)
        ds = f"{d:.2e}" if d is not None else "-"
        print(f"  {k:<14}{v['median']:>11.1f}{v['p99']:>10.1f}{v['max']:>10.1f}{ds:>18}")
    fails = {k: v for k, v in res["solver_failures"].items() if v}
    if fails:
        print(f"  non-optimal returns (excluded from max|du|): {fails}, OSQP status {res['osqp_failure_status']}")
    if "outside" in res:
        print(f"  feasibility (table vs OSQP) on widened box: {res['outside']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--case", choices=sorted(CASES), action="append", help="built-in case (repeatable; default: all)")
    g.add_argument("--table", action="append", help="a compiled table file (repeatable)")
    ap.add_argument("-n", "--points", type=int, default=2000, help="calls per path (default 2000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--outside", type=int, default=0, help="also check N points of a widened box for table/OSQP feasibility agreement")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the text table")
    args = ap.parse_args(argv)
    results = {}
    jobs = []
    if args.table:
        jobs = [(path, lambda path=path: (ExplicitTable.load(path), None)) for path in args.table]
    else:
        jobs = [(c, CASES[c]) for c in (args.case or sorted(CASES))]
    for name, make in jobs:
        table, build_s = make()
        res = bench(table, args.points, args.seed)
        res["build_time_s"] = build_s
        if args.outside:
            res["outside"] = outside_check(table, args.outside, args.seed + 1)
        results[name] = res
        if not args.json:
            _print(name, res, build_s)
    if args.json:
        print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
