"""Benchmark: explicit table (generic, generated Python, C) vs online QP solvers, one spec.

    rtctl bench qp SPEC [--json] [--table TABLE] [-n 1400] [--seconds 5] [--seed 0]

For the spec's controller, in one run on the same random parameters θ (uniform in X_F):
the table through the generic evaluator (``ExplicitTable.evaluate``), the generated Python
(``evaluate_raw`` on a list of floats), the C export (compiled with gcc, timed inside C by
its timing driver; the per-call cost through ctypes is reported apart), and the table's QP
(rebuilt from its provenance) solved from θ by DAQP, OSQP and the thesis's active set
(q = Ωθ + ω and N = f + Πθ formed per call, solvers prepared once). Timing, in one run:
blocks of 100 θ, each path over the block in turn (the order rotating from block to block),
so all paths see the same machine load while each runs with its own code in cache — the
reported median/p99 — and a second pass calling all paths for each θ back to back
("interleaved_median_us": every call after the others have evicted its caches). Then ``EPSAC.step`` per backend on the
spec's controller in closed loop with its own model as the plant (set-point alternating
between 20 % and 80 % of the output range), interleaved per step. Every path is warmed up
first. Reported: median and p99 per call, and the largest disagreement (|Δu| against the
generic table; for EPSAC against the DAQP loop).

``--json`` prints one object with keys table_generic, table_python, table_c, daqp, osqp,
active_set and epsac_step (an object by backend), each holding median_us and p99_us (and
max_abs_diff and interleaved_median_us; table_c: ctypes_median_us/ctypes_p99_us/sweep_mean_us).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rtctl.control.qp import BACKENDS, make_backend


BLOCK = 100  # points per block in the blocked timing


def _maxdiff(a: np.ndarray, ref: np.ndarray) -> float:
    """Largest |a - ref| where both are finite; inf when one is NaN (outside X_F) and the other not."""
    if np.any(np.isnan(a) != np.isnan(ref)):
        return float("inf")
    ok = ~np.isnan(ref)
    return float(np.max(np.abs(a[ok] - ref[ok]), initial=0.0))


def _stats(ns: np.ndarray) -> dict:
    return {"median_us": float(np.median(ns) / 1e3), "p99_us": float(np.percentile(ns, 99) / 1e3)}


def _table(spec, table_path: str | None, quiet: bool):
    from rtctl.certify.pipeline import certify
    from rtctl.control.explicit.table import ExplicitTable

    if table_path:
        return ExplicitTable.load(table_path)
    progress = (lambda m: None) if quiet else (lambda m: print(f"  .. {m}", file=sys.stderr, flush=True))
    return certify(spec, want_table=True, progress=progress).table


def bench_table(table, n_points: int, seed: int, work: Path, *, points: np.ndarray | None = None,
                generated_path=None, c_budget_kb: float | None = None) -> dict:
    """Table paths and QP solvers on ``n_points`` uniform θ in X_F (or on ``points``). The
    generated Python is the one a task loads (``generated_path``, else generated at the
    default budget); the C export is written with ``c_budget_kb`` (default budget if None)."""
    from rtctl.control.explicit.codegen_options import DEFAULT_BUDGET_KB
    from rtctl.control.explicit.cbuild import CTable, build_shared
    from rtctl.control.explicit.codegen import write_c
    from rtctl.control.explicit.evaluate import load_evaluator

    py = load_evaluator(table, prefer="python", generated_path=generated_path)
    c_path, h_path = write_c(table, work / "bench_table.c", budget_kb=c_budget_kb or DEFAULT_BUDGET_KB)
    c_kb = (c_path.stat().st_size + h_path.stat().st_size) / 1024
    ct = CTable(build_shared(c_path, work, with_bench=True), c_path)
    cqp = table.condensed_qp()
    H, M = cqp.Phi, cqp.Xi
    solvers = {}
    for name in BACKENDS:
        s = make_backend(name)
        s.prepare(H, M)
        solvers[name] = s
    from rtctl.control.explicit.check import uniform_points

    if points is None:
        pts = uniform_points(table.feasible_set, n_points, np.random.default_rng(seed))
    else:
        pts = np.ascontiguousarray(points, dtype=float)
        n_points = len(pts)
    lists = [p.tolist() for p in pts]
    Om, om, f0, Pi = cqp.Omega, cqp.omega, cqp.f, cqp.Pi
    clock = time.perf_counter_ns
    gen, fn, cfn = table.evaluate, py.evaluate_raw, ct.evaluate_raw

    def timed_generic(i):
        th = pts[i]
        t0 = clock()
        r = gen(th)
        return clock() - t0, r.u[0]

    def timed_python(i):
        th = lists[i]
        t0 = clock()
        r = fn(th)
        return clock() - t0, r[0][0]

    def timed_ctypes(i):
        th = lists[i]
        t0 = clock()
        r = cfn(th)
        return clock() - t0, r[0][0]

    def timed_solver(s):
        def run(i):
            th = pts[i]
            t0 = clock()
            r = s.solve_prepared(Om @ th + om, f0 + Pi @ th)
            dt = clock() - t0
            return dt, (r.x[0] if r.ok else np.nan)
        return run

    paths = {"table_generic": timed_generic, "table_python": timed_python, "ctypes": timed_ctypes,
             **{name: timed_solver(s) for name, s in solvers.items()}}
    ns = {k: np.zeros(n_points) for k in paths}  # blocked: each path over a block of points, paths rotating
    ns_inter = {k: np.zeros(n_points) for k in paths}  # interleaved: all paths per point
    u = {k: np.zeros(n_points) for k in paths}
    names = list(paths)
    for i in range(min(n_points, 200)):  # warm-up
        for f in paths.values():
            f(i)
    for b0 in range(0, n_points, BLOCK):
        k = (b0 // BLOCK) % len(names)
        for name in names[k:] + names[:k]:
            f, out_ns, out_u = paths[name], ns[name], u[name]
            for i in range(b0, min(b0 + BLOCK, n_points)):
                out_ns[i], out_u[i] = f(i)
    for i in range(n_points):
        for name, f in paths.items():
            ns_inter[name][i] = f(i)[0]
    cb = ct.bench(pts)
    ref = u["table_generic"]
    inter = {k: float(np.median(v) / 1e3) for k, v in ns_inter.items()}
    out = {
        "table_generic": {**_stats(ns["table_generic"]), "max_abs_diff": 0.0, "interleaved_median_us": inter["table_generic"]},
        "table_python": {**_stats(ns["table_python"]), "max_abs_diff": _maxdiff(u["table_python"], ref),
                         "interleaved_median_us": inter["table_python"]},
        "table_c": {
            **_stats(cb["ns_per_eval"]), "max_abs_diff": _maxdiff(cb["u"][:, 0], ref),
            "ctypes_median_us": _stats(ns["ctypes"])["median_us"], "ctypes_p99_us": _stats(ns["ctypes"])["p99_us"],
            "sweep_mean_us": cb["sweep_ns_per_eval"] / 1e3,
        },
    }
    for name in BACKENDS:
        d = np.abs(u[name] - ref)
        out[name] = {**_stats(ns[name]), "max_abs_diff": float(np.nanmax(d)), "failures": int(np.isnan(d).sum()),
                     "interleaved_median_us": inter[name]}
    info = {"n_points": n_points, "n_regions": table.n_regions, "n_params": table.n_params,
            "qp": {"n_vars": int(H.shape[0]), "n_rows": int(M.shape[0])}, "location": py.module.LOCATION,
            "python_code_kb": len(py.source.encode()) / 1024, "c_code_kb": c_kb,
            "python_code_pieces": py.code_pieces, "certified_pieces": py.cert_pieces, "python_reason": py.reason,
            "certified_fraction": float(np.mean([table.evaluate(p).inside_certified for p in pts]))}
    return out, info


class _ModelPlant:
    """The spec's input-output model as the plant (y = q^-d B/A u, no noise)."""

    def __init__(self, model):
        self.a, self.b = model.A[1:], model.Bd[1:]
        self.y = np.zeros(len(self.a))
        self.u = np.zeros(len(self.b))

    def step(self, u: float) -> float:
        self.u[1:] = self.u[:-1]
        self.u[0] = u
        y = float(-self.a @ self.y + self.b @ self.u)
        self.y[1:] = self.y[:-1]
        self.y[0] = y
        return y


def bench_epsac(spec, seconds: float) -> dict:
    from rtctl.control.linear.epsac import EPSAC

    model = spec.io_model()
    base = spec.epsac_config()
    ctrls = {name: EPSAC(model, replace(base, solver=name)) for name in BACKENDS}
    for c in ctrls.values():
        c.warm_up()
    plants = {k: _ModelPlant(model) for k in ctrls}
    c = spec.constraints
    lo = c.y_min if c.y_min is not None else -1.0
    hi = c.y_max if c.y_max is not None else 1.0
    n_steps = max(int(round(seconds / model.Ts_s)), 200)
    period = max(n_steps // 10, 20)
    ns = {k: np.zeros(n_steps) for k in ctrls}
    U = {k: np.zeros(n_steps) for k in ctrls}
    y = {k: 0.0 for k in ctrls}
    clock = time.perf_counter_ns
    for i in range(n_steps):
        w = lo + (hi - lo) * (0.8 if (i // period) % 2 else 0.2)
        for k, ctl in ctrls.items():
            t0 = clock()
            u = ctl.step(y[k], w).u
            ns[k][i] = clock() - t0
            U[k][i] = u
            y[k] = plants[k].step(u)
    return {k: {**_stats(v), "max_abs_diff": float(np.max(np.abs(U[k] - U["daqp"])))} for k, v in ns.items()}, n_steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec")
    ap.add_argument("--table", help="use this compiled table instead of compiling the spec")
    ap.add_argument("-n", "--points", type=int, default=1400, help="random parameters (default 1400)")
    ap.add_argument("--seconds", type=float, default=5.0, help="closed-loop time for EPSAC.step (default 5 s, >= 200 steps)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--code-budget-kb", type=float, default=None,
                    help="size budget of the C export (default 512 kB; the C carries the whole certified-set test)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from rtctl.certify.spec import load_spec

    spec = load_spec(args.spec)
    table = _table(spec, args.table, args.json)
    with tempfile.TemporaryDirectory(prefix="rtctl-bench-qp-") as tmp:
        res, info = bench_table(table, args.points, args.seed, Path(tmp), c_budget_kb=args.code_budget_kb)
    res["epsac_step"], n_steps = bench_epsac(spec, args.seconds)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    load = os.getloadavg()[0]
    print(f"{args.spec}: {info['n_regions']} regions, θ ∈ R^{info['n_params']}, QP {info['qp']['n_vars']} var x "
          f"{info['qp']['n_rows']} rows, {info['n_points']} random θ in X_F ({100 * info['certified_fraction']:.0f} % certified), "
          f"generated Python {info['python_code_kb']:.0f} kB ({info['location']}; {info['python_reason']}), "
          f"C {info['c_code_kb']:.0f} kB; load average {load:.2f}")
    print(f"  {'path':<16}{'median us':>11}{'p99 us':>10}{'max|du|':>11}   note")
    notes = {"table_c": f"timed in C; through ctypes {res['table_c']['ctypes_median_us']:.2f} us median",
             "table_python": f"{res['daqp']['median_us'] / res['table_python']['median_us']:.1f}x faster than DAQP"}
    print(f"  {'':<16}{'':>11}{'':>10}{'':>11}   (blocked timing; interleaved median in brackets)")
    for k in ("table_generic", "table_python", "table_c", *BACKENDS):
        v = res[k]
        il = f"[{v['interleaved_median_us']:.3f}] " if "interleaved_median_us" in v else ""
        print(f"  {k:<16}{v['median_us']:>11.3f}{v['p99_us']:>10.3f}{v['max_abs_diff']:>11.2e}   {il}{notes.get(k, '')}")
    print(f"  EPSAC.step on the spec's controller ({n_steps} closed-loop steps per backend, |du| vs the DAQP loop):")
    for k, v in res["epsac_step"].items():
        print(f"  {k:<16}{v['median_us']:>11.3f}{v['p99_us']:>10.3f}{v['max_abs_diff']:>11.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
