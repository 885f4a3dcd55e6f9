"""``rtctl reproduce car-pwa``: the car on the PWA hill (thesis section 5.5, eq. 5.14–5.20).

PWA model (5.15)–(5.18) as printed (:func:`plants.car_pwa.thesis_pwa_system`), state
x = [y(t) m, y(t-1) m, u(t-1) N], −7 ≤ y ≤ 1 m, |u| ≤ 3 N, Ts = 0.5 s, m = 1 kg.

Keys:

* ``persistent_1_10`` — corollary 5.4.2 with remark 5.4.2 for Nu = 1, N2 = 10:
  ∀ i: R_i(X_F^PWA(X,1,10)) ∩ L_9^PWA(X) ⊆ X_F^PWA(X,1,10) (5.20). Sets follow
  :mod:`rtctl.certify.pwa` (the tunnel set holds the stored input u(t-1), so X_F^PWA(X,1,10)
  is the feasible set of the Nu = 1 MPC itself).
* ``recursive_1_4`` — Nu = 1, N2 = 4, λ = 1 (Λ = I): explicit PWA MPC (algorithm 7 by
  mode-sequence enumeration) + positively invariant subset O^PWA(X_F^PWA) by algorithm 6
  (corollary 5.4.3): certified iff algorithm 6 converged to a nonempty set verified invariant.
* ``invariant_regions_1_4`` — number of regions of O^PWA(X_F^PWA) (the thesis's withheld value).

``thesis_reading`` repeats the keys with the thesis's own reading of the set formulas:
X_F^PWA(X,1,10) = K_1(X, L_9(X)) with lemma 3.2.1's tunnel set (a free input held constant),
which is the feasible set of a controller with a second free move (our exact X_F(X,2,10));
its tunnel sets come from the exact ones, L_i = K_1(X, L_{i-1}) (``thesis_route="one_move"``,
checked against the lifted recursion in the tests). ``recursive_1_4`` and
``invariant_regions_1_4`` do not depend on the reading (algorithm 6 runs on the explicit
controller's own partition, no tunnel set). ``fails_only_on_sliver`` (both readings) flags a
failed test whose violating set is negligible with no counterexample surviving simulation.

``details`` holds the discretisation check of (5.15) against our ZOH of (5.14), the
persistent-test counterexample (checked a second way by simulating every held input on a
fine grid), the thesis reading checked on sampled states by simulation (mode sequences and
LPs, :func:`rtctl.certify.held_input.pwa_feasible`), the explicit controller's statistics,
the cross-check of its feasible set against X_F^PWA(X,1,4) from the set recursion, and
timings (compile times).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from plants.car_pwa import CarParams, discretisation_check, thesis_pwa_system
from rtctl.certify.pwa import (
    PWAFeasibilitySets,
    PWAMPCConfig,
    explicit_pwa_mpc,
    persistent_feasibility,
    pwa_invariant_subset,
)
from rtctl.certify.feasibility import Reading
from rtctl.certify.held_input import pwa_feasible
from rtctl.geometry.union import PolytopeUnion

AXES = ("y(t) [m]", "y(t-1) [m]", "u(t-1) [N]")


def held_input_feasible(sys, x: np.ndarray, n_steps: int, n_grid: int = 200_001) -> bool:
    """Second method for x ∈ X_F^PWA(X, 1, n_steps): simulate every input of a fine grid of U
    held for n_steps steps and check the state constraints (no set computation)."""
    lo, hi = sys.U.bounding_box()
    u = np.linspace(lo[0], hi[0], n_grid)[:, None]
    X = np.repeat(np.asarray(x, dtype=float)[None, :], n_grid, axis=0)
    ok = sys.X.contains(X, 1e-9)
    for _ in range(n_steps):
        X = sys.step(X, u)
        ok &= sys.X.contains(X, 1e-9)
    return bool(ok.any())


def _plot_persistent(cert, out_dir: Path) -> str:
    from rtctl.certify.plot import plot_polytopes

    lhs = PolytopeUnion([P for L in cert.lhs_by_mode for P in L], dim=3)
    sets = [cert.feasibility_set, lhs]
    labels = ["X_F^PWA(X,1,10) (darker)", "∪_i A_i(χ_i ∩ X_F) ⊕ B_i U ⊕ f_i ∩ L_9 (lighter)"]
    colors = ["tab:red", "tab:cyan"]
    if cert.outside is not None and len(cert.outside):
        sets.append(cert.outside)
        labels.append("left side outside X_F (the test fails here)")
        colors.append("black")
    path = plot_polytopes(
        sets, labels=labels, colors=colors, path=out_dir / "fig5_5_car_persistent.png",
        title="Fig. 5.5: persistent feasibility test (5.20), Nu = 1, N2 = 10"
              + (" — fulfilled" if cert.certified else " — FAILS"),
        axis_labels=AXES, alpha=0.2, figsize=(7.0, 6.0),
    )
    return path.name


def _plot_invariant(inv, out_dir: Path) -> str:
    from matplotlib import colormaps

    from rtctl.certify.plot import plot_polytopes

    regs = [pc.region for pc in inv.regions]
    cmap = colormaps["tab20"]
    path = plot_polytopes(
        regs, colors=[cmap(i % 20) for i in range(len(regs))], path=out_dir / "fig5_6_car_invariant.png",
        title=f"Fig. 5.6: O^PWA(X_F^PWA), Nu = 1, N2 = 4: {len(regs)} regions", axis_labels=AXES,
        alpha=0.25, figsize=(7.0, 6.0),
    )
    return path.name


def run(out_dir: Path, progress: Callable[[str], None]) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    params = CarParams()
    sys = thesis_pwa_system(params)
    timing: dict = {}
    details: dict = {}

    progress("discretisation check of (5.15) against the ZOH of (5.14)")
    details["discretisation"] = discretisation_check(params)

    # -- persistent feasibility, Nu = 1, N2 = 10 -------------------------------------------
    t = time.perf_counter()
    progress("persistent test (5.20): tunnel sets L_i^PWA, X_F^PWA(X,1,10), reach sets per mode")
    fs = PWAFeasibilitySets(sys, progress=progress)
    cert = persistent_feasibility(sys, 1, 10, sets=fs)
    timing["persistent_1_10_s"] = round(time.perf_counter() - t, 3)
    details["persistent_1_10"] = cert.summary()
    details["persistent_1_10"]["pieces"] = {"X_F": len(cert.feasibility_set), "L_9": len(cert.next_set)}
    if cert.counterexample is not None:
        cx = cert.counterexample
        details["persistent_1_10"]["counterexample_check_by_simulation"] = {
            "x_in_X_F_1_10": held_input_feasible(sys, cx.x, 10) if cx.x is not None else None,
            "x_next_in_L_9": bool(sys.X.contains(cx.x_next) and held_input_feasible_fixed(sys, cx.x_next, 9)),
            "x_next_in_X_F_1_10": held_input_feasible(sys, cx.x_next, 10),
        }
    progress(f"persistent_1_10 = {cert.certified}: {cert.reason}")

    t = time.perf_counter()
    progress("thesis reading (free held input): corollary 5.4.2 with X_F(X,1,10) = K_1(X, L_9)")
    ft = PWAFeasibilitySets(sys, progress=progress, reading=Reading.THESIS, exact=fs)
    lit = persistent_feasibility(sys, 1, 10, sets=ft)
    timing["persistent_thesis_reading_s"] = round(time.perf_counter() - t, 3)
    details["persistent_1_10_thesis_reading"] = lit.summary()
    t = time.perf_counter()
    details["thesis_reading_check_by_simulation"] = simulate_membership(sys, ft.feasibility(1, 10), 2, 10)
    timing["thesis_reading_check_s"] = round(time.perf_counter() - t, 3)

    # -- explicit PWA MPC, Nu = 1, N2 = 4, and its invariant subset ---------------------------
    t = time.perf_counter()
    cfg = PWAMPCConfig(N2=4, Nu=1, N1=1, lam=1.0)
    progress("explicit PWA MPC (algorithm 7 by mode-sequence enumeration), Nu = 1, N2 = 4, λ = 1")
    ctrl = explicit_pwa_mpc(sys, cfg, progress=progress)
    timing["explicit_pwa_mpc_s"] = round(time.perf_counter() - t, 3)
    vol_cells = float(sum(c.region.volume() for c in ctrl.cells))
    t = time.perf_counter()
    XF4 = fs.feasibility(1, 4)
    vol_XF4 = float(sum(P.volume() for P in XF4))
    timing["X_F_1_4_sets_s"] = round(time.perf_counter() - t, 3)
    details["explicit_1_4"] = {
        **{k: (round(v, 3) if isinstance(v, float) else v) for k, v in ctrl.stats.items()},
        "volume_cells": vol_cells,
        "volume_X_F_1_4_by_set_recursion": vol_XF4,
        "volume_relative_difference": abs(vol_cells - vol_XF4) / vol_XF4,
    }
    t = time.perf_counter()
    progress("algorithm 6 on the closed loop (corollary 5.4.3)")
    inv = pwa_invariant_subset(ctrl, progress=progress)
    timing["invariant_subset_s"] = round(time.perf_counter() - t, 3)
    details["invariant_1_4"] = {**inv.summary(), "volume_X_F": vol_cells,
                                "removed_pieces": len(inv.removed),
                                "regions_after_merging_same_law": len(inv.merged()) if inv.certified else None,
                                "removed_volume": float(sum(P.volume() for P, _ in inv.removed))}
    progress(f"O^PWA: {inv.n_regions} regions, {inv.message}")

    t = time.perf_counter()
    plots = [_plot_persistent(cert, out_dir), _plot_invariant(inv, out_dir)]
    timing["plots_s"] = round(time.perf_counter() - t, 3)
    timing["compile_time_s"] = round(
        timing["persistent_1_10_s"] + timing["explicit_pwa_mpc_s"] + timing["invariant_subset_s"], 3)
    details["plots"] = plots
    details["timing_s"] = timing
    details["notes"] = (
        "PWA sets hold the stored input u(t-1) in the tunnel part (rtctl.certify.sets convention); "
        "the thesis's lemma-3.2.1 reading is reported under thesis_reading. The explicit law is exact: cells whose "
        "multiplicity could not be resolved into polyhedra carry several laws and the cheapest is applied "
        "online; algorithm 6 keeps a point of such a cell only if every candidate keeps it inside."
    )
    return {
        "persistent_1_10": bool(cert.certified),
        "recursive_1_4": bool(inv.certified),
        "invariant_regions_1_4": int(inv.n_regions) if inv.certified else None,
        "fails_only_on_sliver": {"persistent_1_10": cert.fails_only_on_sliver},
        "thesis_reading": {
            "persistent_1_10": bool(lit.certified),
            "recursive_1_4": bool(inv.certified),
            "invariant_regions_1_4": int(inv.n_regions) if inv.certified else None,
            "fails_only_on_sliver": {"persistent_1_10": lit.fails_only_on_sliver},
            "violation_1_10": None if lit.violation is None else lit.violation.as_dict(),
            "note": "recursive_1_4 and invariant_regions_1_4 are reading-independent (algorithm 6 on the "
                    "explicit controller's partition)",
        },
        "details": details,
    }


def simulate_membership(sys, XF, q: int, N2: int, n_points: int = 40, seed: int = 3) -> dict:
    """Sampled states of the bounding box of X: membership of XF against held-input simulation
    (q free moves, mode sequences and LPs); disagreements are reported with their distance to
    the boundary of XF (only states within round-off of it may disagree)."""
    rng = np.random.default_rng(seed)
    lo, hi = sys.X.bounding_box()
    X = rng.uniform(lo, hi, size=(n_points, sys.n))
    inside = XF.contains(X, 1e-9)
    sim = np.array([pwa_feasible(sys, x, q, N2, tol=1e-9) for x in X])
    dist = np.array([min(float(np.max(P.A @ x - P.b)) for P in XF) if len(XF) else np.inf for x in X])
    bad = inside != sim
    return {"points": n_points, "inside": int(inside.sum()), "agree": int((~bad).sum()),
            "disagreements_max_boundary_distance": float(np.max(np.abs(dist[bad]))) if bad.any() else None}


def held_input_feasible_fixed(sys, x: np.ndarray, n_steps: int) -> bool:
    """x ∈ L_n^PWA(X) by simulation: hold the stored input u(t-1) for n_steps steps."""
    S = sys.u_memory
    x = np.asarray(x, dtype=float)
    u = S @ x
    if not (sys.X.contains(x, 1e-9) and sys.U.contains(u, 1e-9)):
        return False
    for _ in range(n_steps):
        x = sys.step(x, u)
        if not sys.X.contains(x, 1e-9):
            return False
    return True
