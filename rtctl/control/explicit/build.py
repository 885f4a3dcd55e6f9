"""Building an explicit table (offline): EPSAC problem -> realisation (2.25-2.31) -> condensed
QP -> mp-QP (2.4) -> :class:`~rtctl.control.explicit.table.ExplicitTable`, with the point
location tree built over the region hyperplanes."""

from __future__ import annotations

from typing import Callable

import numpy as np

from rtctl.control.explicit.mpqp import MPQPOptions, MPQPProblem, MPQPProgress, MPQPSolution, solve_mpqp
from rtctl.control.explicit.table import FORMAT, VERSION, ExplicitTable, _jsonable
from rtctl.control.linear.epsac import EPSACConfig
from rtctl.control.linear.ssmpc import StateConstraints, condense
from rtctl.control.models.iomodel import IOModel
from rtctl.control.models.realisation import realise
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope


# ------------------------------------------------------------------------------------------
# search tree
# ------------------------------------------------------------------------------------------


def build_tree(region_vertices: list[np.ndarray], H: np.ndarray, K: np.ndarray, offsets: np.ndarray,
               leaf_size: int = 4, max_candidates: int = 48, tol: float = 1e-6, seed: int = 0) -> dict:
    """Binary space partition over the region hyperplanes (offline).

    Each inner node holds a hyperplane a'θ = β taken from the facets of the regions it
    contains, chosen to minimise the larger child; a region goes to a child if one of its
    vertices lies on that side by more than -tol (regions cut by or touching the hyperplane go
    to both, so a point within tol of a region finds it either way). Leaves list candidate
    regions. Returns arrays: ``tree_a`` (n_nodes, p), ``tree_b``, ``tree_left``/``tree_right``
    (child node index, or -(leaf+1) for a leaf), ``tree_leaf_offsets``, ``tree_leaf_regions``.
    """
    p = H.shape[1]
    rng = np.random.default_rng(seed)
    R = len(region_vertices)
    V_all = np.vstack(region_vertices)
    v_off = np.zeros(R + 1, dtype=np.int64)
    v_off[1:] = np.cumsum([len(v) for v in region_vertices])
    nodes_a: list[np.ndarray] = []
    nodes_b: list[float] = []
    left: list[int] = []
    right: list[int] = []
    leaves: list[np.ndarray] = []

    def make_leaf(regs: np.ndarray) -> int:
        leaves.append(np.asarray(regs, dtype=np.int64))
        return -len(leaves)  # -(leaf + 1)

    def split(regs: np.ndarray, depth: int) -> int:
        if len(regs) <= leaf_size or depth > 60:
            return make_leaf(regs)
        rows = np.concatenate([np.arange(offsets[r], offsets[r + 1]) for r in regs])
        pick = rows if len(rows) <= max_candidates else rng.choice(rows, max_candidates, replace=False)
        vidx = np.concatenate([np.arange(v_off[r], v_off[r + 1]) for r in regs])
        starts = np.concatenate([[0], np.cumsum([v_off[r + 1] - v_off[r] for r in regs])[:-1]])
        S = V_all[vidx] @ H[pick].T - K[pick]  # (vertices, candidates)
        side_l = np.minimum.reduceat(S, starts, axis=0) < tol  # (regions, candidates)
        side_r = np.maximum.reduceat(S, starts, axis=0) > -tol
        nl, nr = side_l.sum(axis=0), side_r.sum(axis=0)
        score = np.maximum(nl, nr) * (2 * len(regs) + 1) + nl + nr
        best = int(np.argmin(score))
        if max(nl[best], nr[best]) > 0.85 * len(regs):  # too little progress: duplicates would bloat the tree
            return make_leaf(regs)
        i = pick[best]
        me = len(nodes_a)
        nodes_a.append(H[i].copy())
        nodes_b.append(float(K[i]))
        left.append(0)
        right.append(0)
        left[me] = split(regs[side_l[:, best]], depth + 1)
        right[me] = split(regs[side_r[:, best]], depth + 1)
        return me

    root = split(np.arange(R), 0)
    if root < 0:  # the whole table is one leaf: a trivial root that sends everything left
        nodes_a.append(np.zeros(p))
        nodes_b.append(0.0)
        left.append(root)
        right.append(root)
    leaf_offsets = np.zeros(len(leaves) + 1, dtype=np.int64)
    leaf_offsets[1:] = np.cumsum([len(x) for x in leaves])
    return {
        "tree_a": np.array(nodes_a, dtype=float).reshape(-1, p),
        "tree_b": np.array(nodes_b, dtype=float),
        "tree_left": np.array(left, dtype=np.int64),
        "tree_right": np.array(right, dtype=np.int64),
        "tree_leaf_offsets": leaf_offsets,
        "tree_leaf_regions": np.concatenate(leaves) if leaves else np.zeros(0, dtype=np.int64),
    }


def table_from_solution(sol: MPQPSolution, metadata: dict, *, n_inputs: int = 1, point_tol: float = 1e-8,
                  tree_leaf_size: int = 4) -> ExplicitTable:
    """Pack an mp-QP solution (with caller-supplied provenance) into a table."""
    regs = sol.regions
    if not regs:
        raise ModelError("the mp-QP solution has no regions")
    p = sol.problem.n_theta
    H = np.vstack([r.A for r in regs])
    K = np.concatenate([r.b for r in regs])
    offsets = np.zeros(len(regs) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(r.b) for r in regs])
    act = [np.asarray(r.active, dtype=np.int64) for r in regs]
    aoff = np.zeros(len(regs) + 1, dtype=np.int64)
    aoff[1:] = np.cumsum([len(a) for a in act])
    verts = [Polytope(r.A, r.b).vertices for r in regs]
    tree = build_tree(verts, H, K, offsets, leaf_size=tree_leaf_size)
    XF = sol.feasible_set
    arrays = {
        "H": H, "K": K, "offsets": offsets,
        "F": np.stack([r.F for r in regs]), "G": np.stack([r.G for r in regs]),
        "cost_Q": np.stack([r.Q for r in regs]), "cost_q": np.stack([r.q for r in regs]),
        "cost_r": np.array([r.r for r in regs]),
        "active": np.concatenate(act) if aoff[-1] else np.zeros(0, dtype=np.int64), "active_offsets": aoff,
        "xf_A": np.asarray(XF.A).reshape(-1, p), "xf_b": np.asarray(XF.b),
        "theta_A": np.asarray(sol.theta_set.A).reshape(-1, p), "theta_b": np.asarray(sol.theta_set.b),
        **tree,
    }
    meta = {
        "format": FORMAT, "version": VERSION, "n_inputs": int(n_inputs), "point_tol": float(point_tol),
        "n_regions": len(regs), "mpqp": _jsonable(sol.stats),
        "certificate": {"kind": "none", "certified": False, "reason": "not certified yet", "sets": [], "details": {}},
        **_jsonable(metadata),
    }
    return ExplicitTable(arrays, meta)


def build_table(
    model: IOModel,
    config: EPSACConfig,
    parameter_set: Polytope,
    *,
    disturbance: bool = False,
    setpoint: float | None = 0.0,
    state_constraints: StateConstraints | None = None,
    options: MPQPOptions | None = None,
    progress: Callable[[MPQPProgress], None] | None = None,
    tree_leaf_size: int = 4,
    extra_metadata: dict | None = None,
) -> ExplicitTable:
    """Input-output model + EPSAC settings → realisation → condensed QP → mp-QP → table.

    ``parameter_set`` bounds θ (its layout: the state of ``realise(model, disturbance=...)``,
    then u(t-1) if the state lacks it and the problem needs it, then w if ``setpoint`` is
    None); it must be bounded and full-dimensional. ``extra_metadata`` (JSON values) is
    stored with the table's provenance (e.g. the operating point of an incremental model).
    """
    real = realise(model, disturbance=disturbance)
    cqp = condense(real, config, setpoint=setpoint, state_constraints=state_constraints)
    prob = MPQPProblem.from_condensed(cqp, parameter_set)
    opts = options or MPQPOptions()
    sol = solve_mpqp(prob, opts, progress)
    cons = config.constraints
    meta = {
        "model": {
            "A": model.A, "B": model.B, "C": model.C, "D": model.D, "delay": int(model.delay),
            "Ts_s": float(model.Ts_s), "u_unit": model.u_unit, "y_unit": model.y_unit,
        },
        "realisation": {
            "kind": real.kind, "disturbance": bool(disturbance), "state_names": real.state_names(),
            "A": real.A, "B": real.B, "C": real.C,
        },
        "parameters": list(cqp.layout.names),
        "layout": {
            "n_states": cqp.layout.n_states, "u_prev_index": cqp.layout.u_prev_index,
            "u_prev_extra": cqp.layout.u_prev_extra, "setpoint_index": cqp.layout.setpoint_index,
        },
        "horizons": {"N1": config.horizons.N1, "N2": config.horizons.N2, "Nu": config.horizons.Nu},
        "penalty": config.penalty.value, "lam": float(config.lam), "ref_alpha": float(config.ref_alpha),
        "setpoint": "parameter" if setpoint is None else float(setpoint),
        "constraints": {k: getattr(cons, k) for k in ("u_min", "u_max", "du_min", "du_max", "y_min", "y_max")},
        "state_constraints": None if state_constraints is None else {
            "H": state_constraints.H, "h": state_constraints.h, "k_min": int(state_constraints.k_min),
        },
        "mpqp_options": {k: getattr(opts, k) for k in opts.__dataclass_fields__},
        **(extra_metadata or {}),
    }
    return table_from_solution(sol, meta, n_inputs=real.n_inputs, tree_leaf_size=tree_leaf_size)
