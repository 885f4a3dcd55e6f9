"""``rtctl reproduce clutch-fill-certify``: the wet-clutch fill controller (section 5.7.3).

Model (5.33): P_c/I_c = 0.234 q^-2 / (1 − 2.736 q^-1 + 2.515 q^-2 − 0.7764 q^-3) [bar/A],
Ts = 1 ms, constraints (5.34) 0 ≤ I_c ≤ 0.8 A, 0 ≤ P_c ≤ 14 bar; EPSAC with N1 = 2, Nu = 1,
N2 = 10, λ = 1e-3 and C/D = 1/(1 − q^-1). State (corollary 2.4.2, nominal)
x = [P_c(t), P_c(t−1), P_c(t−2), I_c(t−1)], X = [0, 14]³ × [0, 0.8].

Choices (the thesis does not state them):

* Control penalty: λ Σ Δu² ("increment"); for Nu = 1 it equals EPSAC's λ Σ δu² with the
  default base input (hold u(t−1)), and it gives offset-free tracking.
* Reference: a constant set-point w with r(t+k) = w (ref_alpha = 0). The fill reference
  (5.22) is a 12 bar plateau, a cosine dip to about 2 bar and a ramp to the learned p_low;
  the certificate is for a constant reference, so it is computed at w = 12 bar (the plateau,
  the headline keys) and, in ``details``, at w = 2.5 bar (the dip) and 5 bar
  (specs/clutch_fill.toml). A set-point-parametric table (θ = [x; w], w held in the closed
  loop) would certify all constant references at once; it is 5-dimensional and left to
  ``rtctl compile`` (``setpoint_min``/``setpoint_max``).
* Disturbance model: with C/D = 1/Δ the EPSAC prediction adds the held estimate n(t) =
  y(t) − ŷ(t) to every predicted output; the explicit law of the 1/Δ realisation
  (θ = [ŷ(t..t−2), u(t−1), n(t)]) restricted to n = 0 is the nominal law, and in the nominal
  closed loop (model = plant) n ≡ 0, so the C/D filter does not enter the certified loop.
  ``details.disturbance_model_check`` verifies this numerically (the 1/Δ QP at n = 0, solved
  by OSQP, against the nominal table).
* Explicit law: the EPSAC QP itself (input bounds, output bounds on y(t+2..t+10)) over the
  parameter box θ ∈ X, by theorem 2.4.3 (``rtctl.control.explicit.build.build_table``).

Keys: ``persistent`` (corollary 3.3.2 by algorithm 10), ``recursive`` (algorithm 6 on the
closed loop (3.21) of the explicit law at w = 12 bar: certified or not), ``explicit_regions``
and ``invariant_regions`` (regions of the table and of O(X_F), the withheld value).
``thesis_reading`` repeats them with fig. 3.1's X_F(X,1,10) = K_1(X, L_9(X)) and lemma 3.2.1's
free-held-input tunnel set; only ``persistent`` depends on the reading (the explicit table and
algorithm 6 use the controller's own QP, no tunnel set). ``fails_only_on_sliver`` (both
readings) flags a failed test whose violating set is negligible with no counterexample
surviving simulation.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rtctl.certify.algorithm10 import certify_io_model
from rtctl.certify.feasibility import Reading
from rtctl.geometry.polytope import Polytope
from rtctl.certify.recursive import closed_loop_dynamics, invariant_subset
from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons, Penalty
from rtctl.control.explicit.build import build_table
from rtctl.control.models.iomodel import IOModel
from rtctl.control.models.realisation import realise, state_bounds
from rtctl.control.linear.ssmpc import condense

MODEL = dict(A=[1.0, -2.736, 2.515, -0.7764], B=[0.0, 0.234], D=[1.0, -1.0], delay=1, Ts_s=1e-3,
             u_unit="A", y_unit="bar")
U_BOUNDS = (0.0, 0.8)  # A
Y_BOUNDS = (0.0, 14.0)  # bar
N1, NU, N2 = 2, 1, 10
LAM = 1e-3
SETPOINT = 12.0  # bar: the plateau of the fill reference (5.22)
OTHER_SETPOINTS = (2.5, 5.0)
AXES = ("P_c(t) [bar]", "P_c(t-1) [bar]", "I_c(t-1) [A]")


def epsac_config() -> EPSACConfig:
    return EPSACConfig(
        horizons=Horizons(N1=N1, N2=N2, Nu=NU), penalty=Penalty.INCREMENT, lam=LAM,
        constraints=Constraints(u_min=U_BOUNDS[0], u_max=U_BOUNDS[1], y_min=Y_BOUNDS[0], y_max=Y_BOUNDS[1]),
    )


def state_box(model: IOModel) -> Polytope:
    real = realise(model, disturbance=False)
    lo, hi = state_bounds(real, y=Y_BOUNDS, u=U_BOUNDS)
    return Polytope.box(lo, hi)


def certify_at(model: IOModel, w: float, progress: Callable[[str], None]):
    """Explicit table at set-point w, its closed loop on the nominal realisation, algorithm 6."""
    real = realise(model, disturbance=False)
    t = time.perf_counter()
    table = build_table(model, epsac_config(), state_box(model), setpoint=w)
    t_table = time.perf_counter() - t
    laws = [(table.region(r), table.F[r], table.G[r]) for r in range(table.n_regions)]
    pieces = closed_loop_dynamics(real.A, real.B, laws, n_u=1)
    t = time.perf_counter()
    inv = invariant_subset(pieces, progress=progress)
    return table, inv, t_table, time.perf_counter() - t


def simulate_certified(table, inv, model: IOModel, n_points: int = 1000, n_steps: int = 500, seed: int = 0) -> dict:
    """Closed-loop runs of the table on the nominal model from random states of O(X_F)."""
    real = realise(model, disturbance=False)
    rng = np.random.default_rng(seed)
    regs = [pc.region for pc in inv.regions]
    vols = np.array([P.volume() for P in regs])
    pick = rng.choice(len(regs), size=n_points, p=vols / vols.sum())
    X = np.vstack([regs[i].sample(1, rng) for i in pick])
    X0 = state_box(model)
    O = inv.union
    alive = np.ones(len(X), dtype=bool)
    infeasible = np.zeros(len(X), dtype=bool)
    left = np.zeros(len(X), dtype=bool)
    worst = 0.0
    for _ in range(n_steps):
        U, reg, _ = table.evaluate_batch(X[alive])
        bad = reg < 0
        idx = np.flatnonzero(alive)
        infeasible[idx[bad]] = True
        alive[idx[bad]] = False
        idx = idx[~bad]
        X[idx] = X[idx] @ real.A.T + U[~bad, :1] @ real.B.T
        worst = max(worst, float(np.max(X[idx] @ X0.A.T - X0.b, initial=-np.inf)))
        out = ~O.contains(X[idx], 1e-7)
        left[idx[out]] = True
        alive[idx[out]] = False
    return {"runs": n_points, "steps": n_steps, "became_infeasible": int(infeasible.sum()),
            "left_O": int(left.sum()), "max_state_constraint_violation": worst}


def disturbance_model_check(model: IOModel, table, n_points: int = 200, seed: int = 1) -> dict:
    """The C/D = 1/Δ QP at n(t) = 0 (OSQP) against the nominal table's law."""
    real_d = realise(model, disturbance=True)
    cqp = condense(real_d, epsac_config(), setpoint=SETPOINT)
    rng = np.random.default_rng(seed)
    X = table.feasible_set.sample(n_points, rng)
    diffs = []
    for x in X:
        theta = np.r_[x, 0.0]  # [ŷ(t), ŷ(t-1), ŷ(t-2), u(t-1), n(t) = 0]
        res = cqp.solve(theta)
        if not res.ok:
            diffs.append(np.inf)
            continue
        diffs.append(abs(float(res.x[0]) - float(np.ravel(table.evaluate(x).u)[0])))
    return {"state_names_1_over_delta": real_d.state_names(), "points": n_points,
            "max_abs_u_difference": float(np.max(diffs))}


def _slice(P: Polytope, u1: float) -> Polytope:
    """{(P(t), P(t-1), P(t-2)) | (.., I(t-1) = u1) ∈ P}."""
    E = np.vstack([np.eye(3), np.zeros((1, 3))])
    return P.preimage(E, np.array([0.0, 0.0, 0.0, u1]))


def _plot(table, inv, out_dir: Path) -> list[str]:
    from rtctl.certify.plot import plot_polytopes
    from rtctl.geometry.union import PolytopeUnion

    u_ss = SETPOINT / IOModel(**MODEL).dc_gain()
    XF = table.feasible_set
    sl_XF = _slice(XF, u_ss)
    sl_O = PolytopeUnion([S for S in (_slice(pc.region, u_ss) for pc in inv.regions)
                          if not S.is_empty() and S.is_full_dimensional()], dim=3)
    a = plot_polytopes(
        [sl_XF, sl_O], labels=["X_F (explicit EPSAC)", f"O(X_F) ({inv.n_regions} regions in R^4)"],
        colors=["tab:red", "tab:cyan"], path=out_dir / "fig5_11_clutch_invariant.png",
        title=f"Fig. 5.11: O(X_F) ⊂ X_F at I_c(t-1) = {u_ss:.4f} A (slice), w = {SETPOINT:g} bar",
        axis_labels=("P_c(t) [bar]", "P_c(t-1) [bar]", "P_c(t-2) [bar]"), alpha=0.2, figsize=(7.0, 6.0),
    )
    b = plot_polytopes(
        [XF, inv.union], labels=["X_F", "O(X_F)"], colors=["tab:red", "tab:cyan"], dims=[0, 1, 3],
        path=out_dir / "fig5_11_clutch_invariant_projection.png",
        title=f"O(X_F) and X_F projected on (P_c(t), P_c(t-1), I_c(t-1)), w = {SETPOINT:g} bar",
        axis_labels=AXES, alpha=0.2, figsize=(7.0, 6.0),
    )
    return [a.name, b.name]


def run(out_dir: Path, progress: Callable[[str], None]) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = IOModel(**MODEL)
    timing: dict = {}
    details: dict = {"setpoint_bar": SETPOINT, "penalty": "increment", "lam": LAM}

    t = time.perf_counter()
    progress("persistent test: algorithm 10 (corollary 3.3.2), Nu = 1, N2 = 10")
    r10 = certify_io_model(model, u_bounds=U_BOUNDS, y_bounds=Y_BOUNDS, Nu=NU, N2=N2)
    timing["persistent_s"] = round(time.perf_counter() - t, 3)
    details["persistent"] = r10.certificate.summary()
    progress(f"persistent = {r10.certificate.certified}: {r10.certificate.reason}")
    t = time.perf_counter()
    r10t = certify_io_model(model, u_bounds=U_BOUNDS, y_bounds=Y_BOUNDS, Nu=NU, N2=N2, reading=Reading.THESIS)
    timing["persistent_thesis_reading_s"] = round(time.perf_counter() - t, 3)
    details["persistent_thesis_reading"] = r10t.certificate.summary()
    progress(f"thesis reading: persistent = {r10t.certificate.certified}: {r10t.certificate.reason}")

    progress(f"explicit EPSAC (theorem 2.4.3) at w = {SETPOINT} bar and algorithm 6")
    table, inv, t_table, t_inv = certify_at(model, SETPOINT, progress)
    timing["explicit_table_s"] = round(t_table, 3)
    timing["invariant_subset_s"] = round(t_inv, 3)
    vol_xf = float(table.feasible_set.volume())
    details["recursive"] = {**inv.summary(), "volume_X_F": vol_xf,
                            "regions_after_merging_same_law": len(inv.merged()) if inv.certified else None}
    progress(f"explicit table {table.n_regions} regions; O(X_F): {inv.n_regions} regions, {inv.message}")

    t = time.perf_counter()
    details["simulation_from_O"] = simulate_certified(table, inv, model) if inv.certified else None
    details["disturbance_model_check"] = disturbance_model_check(model, table)
    timing["checks_s"] = round(time.perf_counter() - t, 3)

    others = {}
    for w in OTHER_SETPOINTS:
        progress(f"set-point w = {w} bar")
        tb, iv, tt, ti = certify_at(model, w, progress)
        others[f"w={w:g}"] = {"explicit_regions": tb.n_regions, "recursive": iv.certified,
                              "invariant_regions": iv.n_regions if iv.certified else None,
                              "iterations": iv.iterations, "volume_O": iv.volume(),
                              "volume_X_F": float(tb.feasible_set.volume()),
                              "compile_time_s": round(tt + ti, 3)}
    details["other_setpoints"] = others

    t = time.perf_counter()
    details["plots"] = _plot(table, inv, out_dir)
    timing["plots_s"] = round(time.perf_counter() - t, 3)
    timing["compile_time_s"] = round(timing["explicit_table_s"] + timing["invariant_subset_s"], 3)
    details["timing_s"] = timing
    return {
        "persistent": bool(r10.certificate.certified),
        "recursive": bool(inv.certified),
        "explicit_regions": int(table.n_regions),
        "invariant_regions": int(inv.n_regions) if inv.certified else None,
        "fails_only_on_sliver": {"persistent": r10.certificate.fails_only_on_sliver},
        "thesis_reading": {
            "persistent": bool(r10t.certificate.certified),
            "recursive": bool(inv.certified),
            "explicit_regions": int(table.n_regions),
            "invariant_regions": int(inv.n_regions) if inv.certified else None,
            "fails_only_on_sliver": {"persistent": r10t.certificate.fails_only_on_sliver},
            "i_L": r10t.certificate.indices.get("i_L"),
            "volume_X_F": r10t.certificate.volumes.get("X_F"),
            "note": "recursive, explicit_regions and invariant_regions are reading-independent",
        },
        "details": details,
    }
