"""Benchmark: projection of a random 4-D polytope with 30 facets onto 3 coordinates.

    python rtctl/bench/polytope.py [--repeats 50]

Prints median and p99 per call for each projection method, measured side by side.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rtctl.geometry.polytope import Polytope


def random_polytope(rng, n: int, m: int) -> Polytope:
    A = rng.normal(size=(m, n))
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    return Polytope(A, np.ones(m))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    polys = [random_polytope(rng, 4, 30) for _ in range(args.repeats)]
    print(f"{'method':8s} {'median[ms]':>11s} {'p99[ms]':>9s}")
    for method in ("vertex", "fourier", "block"):
        times = []
        for P in polys:
            Q = Polytope(P.A, P.b)  # fresh object: no cached V-rep
            t0 = time.perf_counter()
            Q.project([0, 1, 2], method=method)
            times.append(time.perf_counter() - t0)
        t = np.array(times) * 1e3
        print(f"{method:8s} {np.median(t):11.2f} {np.percentile(t, 99):9.2f}")


if __name__ == "__main__":
    main()
