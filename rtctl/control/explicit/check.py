"""Agreement of a table evaluator with ``ExplicitTable.evaluate`` (offline checks).

``interior_points`` samples X_F; ``boundary_points`` puts points exactly on region facets
(from a random point of a region, along a random direction, to the first facet it meets),
where two regions (or a region and the outside of X_F) meet and where a generated region
test and the generic one could disagree. ``agreement`` runs both evaluators on the same
points and reports the largest |Δu| (where both are inside X_F) and the number of region,
certified-flag and inside/outside mismatches.
"""

from __future__ import annotations

import numpy as np

from rtctl.control.explicit.table import ExplicitTable


def uniform_points(P, n: int, rng) -> np.ndarray:
    """Uniform points of a bounded polytope: exact rejection from the bounding box when the
    set fills at least 0.1 % of it (much faster than hit-and-run), hit-and-run otherwise."""
    lo, hi = P.bounding_box()
    fill = P.volume() / float(np.prod(hi - lo)) if np.all(hi > lo) else 0.0
    return P.sample(n, rng, method="rejection" if fill >= 1e-3 else "hit_and_run")


def interior_points(table: ExplicitTable, n: int, seed: int = 0) -> np.ndarray:
    """``n`` uniform points of the table's feasible set X_F."""
    return uniform_points(table.feasible_set, n, np.random.default_rng(seed))


def boundary_points(table: ExplicitTable, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points on facets of the table's regions (rays from random region points)."""
    rng = np.random.default_rng(seed)
    X = uniform_points(table.feasible_set, n, rng)
    _, reg, _ = table.evaluate_batch(X)
    out = np.empty_like(X)
    for i, (x, r) in enumerate(zip(X, reg)):
        s, e = table.offsets[r], table.offsets[r + 1]
        H, K = table.H[s:e], table.K[s:e]
        d = rng.normal(size=x.size)
        Hd = H @ d
        step = np.where(Hd > 1e-12, (K - H @ x) / np.where(Hd > 1e-12, Hd, 1.0), np.inf)
        out[i] = x + max(float(step.min()), 0.0) * d
    return out


def agreement(table: ExplicitTable, evaluator, points: np.ndarray, method: str | None = None) -> dict:
    """Compare ``evaluator.evaluate_raw`` with ``table.evaluate(θ, method)`` on ``points``."""
    method = method or getattr(evaluator, "method", "vector")
    worst, reg_mis, cert_mis, nan_mis = 0.0, 0, 0, 0
    for th in points:
        ref = table.evaluate(th, method)
        u, r, c = evaluator.evaluate_raw([float(v) for v in th])
        u = np.asarray(u, dtype=float)
        if r != ref.region:
            reg_mis += 1
        if bool(c) != ref.inside_certified:
            cert_mis += 1
        if np.any(np.isnan(u) != np.isnan(ref.u)):
            nan_mis += 1  # one says outside X_F, the other inside
            continue
        d = np.abs(u - ref.u)
        d = d[~np.isnan(d)]
        worst = max(worst, float(d.max()) if d.size else 0.0)
    return {"n_points": int(len(points)), "max_abs_du": worst, "region_mismatches": reg_mis,
            "certified_mismatches": cert_mis, "nan_mismatches": nan_mis}
