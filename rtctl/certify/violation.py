"""How large is the set on which a persistent-feasibility test fails?

A failed subset test R(X_F(Nu, N2)) ∩ X_F(Nu−1, N2−1) ⊆ X_F(Nu, N2) (theorem 3.3.6, eq. 5.13)
leaves a *violating set*: the part of the left side outside X_F. :func:`assess_violation`
measures it — its volume and the largest Chebyshev radius of its pieces, both also relative
to X_F — and checks sampled points of it by simulation with held inputs
(:mod:`rtctl.certify.held_input`, no set recursion): a point is a *surviving* counterexample
when a predecessor state and first move reach it, its tail is feasible, and no input sequence
keeps the constraints even when they are relaxed by ``SIMULATION_TOL`` (a distance: rows are
unit-norm; ten times the geometry layer's tolerance, so only round-off is forgiven).

The test stays failed (``certified`` is never changed here). ``fails_only_on_sliver`` is true
when the violating set is negligible on all three counts: relative volume at most
``SLIVER_RELATIVE_VOLUME``, relative radius at most ``SLIVER_RELATIVE_RADIUS``, and no
surviving counterexample among the simulated points — i.e. the failure is an artefact of the
set computation. A genuine but thin violating set keeps the flag false and says so through
``negligible_size`` and the surviving point.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rtctl.geometry.polytope import Polytope

__all__ = [
    "SIMULATION_TOL",
    "SLIVER_RELATIVE_RADIUS",
    "SLIVER_RELATIVE_VOLUME",
    "ViolationReport",
    "assess_violation",
]

#: Violating volume / vol(X_F) at or below which the violating set counts as negligible.
SLIVER_RELATIVE_VOLUME: float = 1e-6
#: Largest Chebyshev radius of a violating piece / Chebyshev radius of X_F, likewise.
SLIVER_RELATIVE_RADIUS: float = 1e-3
#: Constraint relaxation (a distance) of the simulation check: what counts as round-off.
SIMULATION_TOL: float = 1e-6


@dataclass(frozen=True)
class ViolationReport:
    """Size of the violating set of a failed persistent test and its simulation check."""

    volume: float
    relative_volume: float
    max_chebyshev_radius: float
    relative_radius: float
    pieces: int
    points_simulated: int
    surviving_counterexamples: int | None  # None: no simulation check for this system
    simulation_tol: float
    surviving_point: np.ndarray | None = None

    @property
    def counterexample_survives(self) -> bool | None:
        return None if self.surviving_counterexamples is None else self.surviving_counterexamples > 0

    @property
    def negligible_size(self) -> bool:
        return self.relative_volume <= SLIVER_RELATIVE_VOLUME and self.relative_radius <= SLIVER_RELATIVE_RADIUS

    @property
    def fails_only_on_sliver(self) -> bool:
        """Negligible volume and radius and no counterexample surviving the simulation."""
        return bool(self.negligible_size and self.surviving_counterexamples == 0)

    def as_dict(self) -> dict:
        return {
            "volume": float(self.volume),
            "relative_volume": float(self.relative_volume),
            "max_chebyshev_radius": float(self.max_chebyshev_radius),
            "relative_radius": float(self.relative_radius),
            "pieces": int(self.pieces),
            "points_simulated": int(self.points_simulated),
            "surviving_counterexamples": self.surviving_counterexamples,
            "counterexample_survives": self.counterexample_survives,
            "surviving_point": None if self.surviving_point is None else [float(v) for v in self.surviving_point],
            "simulation_tol": float(self.simulation_tol),
            "negligible_size": self.negligible_size,
            "fails_only_on_sliver": self.fails_only_on_sliver,
            "tolerances": {"relative_volume": SLIVER_RELATIVE_VOLUME, "relative_radius": SLIVER_RELATIVE_RADIUS,
                           "simulation_tol": SIMULATION_TOL},
        }


def _sample_points(pieces: Sequence[tuple[Polytope, Any]], max_points: int, rng: np.random.Generator):
    """Chebyshev centres of the widest pieces first, then random points of the widest pieces."""
    balls = [(P.chebyshev_ball(), ctx, P) for P, ctx in pieces]
    order = sorted(range(len(balls)), key=lambda i: -balls[i][0][1])
    pts = [(balls[i][0][0], balls[i][1]) for i in order[:max_points] if np.all(np.isfinite(balls[i][0][0]))]
    k = 0
    while len(pts) < max_points and order and k < 4 * max_points:
        (_, r), ctx, P = balls[order[k % len(order)]]
        k += 1
        if r > 0 and P.is_bounded():
            pts.append((P.sample(1, rng)[0], ctx))
    return pts


def assess_violation(
    pieces: Sequence[tuple[Polytope, Any]],
    XF_volume: float,
    XF_radius: float,
    survives: Callable[[np.ndarray, Any, float], bool] | None,
    *,
    max_points: int = 12,
    seed: int = 0,
    extra_points: Sequence[tuple[np.ndarray, Any]] = (),
) -> ViolationReport:
    """Measure the violating set ``pieces`` (interior-disjoint, each with a context passed to
    ``survives``) against X_F and simulate sampled points.

    ``survives(x_next, context, tol)`` decides one point by simulation (see the module
    docstring); None when the system has no simulation check (then the flag stays false).
    ``extra_points`` (e.g. the certificate's counterexample) are simulated too.
    """
    full = [(P, c) for P, c in pieces if not P.is_empty() and P.is_full_dimensional()]
    vol = float(sum(P.volume() for P, _ in full))
    r = max((float(P.chebyshev_ball()[1]) for P, _ in full), default=0.0)
    rel_v = vol / XF_volume if XF_volume > 0 else np.inf
    rel_r = r / XF_radius if XF_radius > 0 else np.inf
    sim_tol = SIMULATION_TOL
    if survives is None:
        return ViolationReport(vol, rel_v, r, rel_r, len(full), 0, None, sim_tol)
    pts = list(extra_points) + _sample_points(full, max_points, np.random.default_rng(seed))
    hits = [x for x, ctx in pts if survives(x, ctx, sim_tol)]
    return ViolationReport(vol, rel_v, r, rel_r, len(full), len(pts), len(hits), sim_tol,
                           hits[0] if hits else None)
