"""``rtctl certify`` / ``rtctl compile``: spec → certificate (+ explicit table).

Persistent feasibility (algorithm 10, theorem 3.3.6) needs only the model, the constraints
and the horizons. Recursive feasibility (section 3.4) needs the explicit law: the mp-QP of
theorem 2.4.3 is solved over the constraint box, the closed loop (eq. 3.21) is formed on the
nominal realisation and algorithm 6 extracts a positively invariant subset O(X_F).
``kind = "auto"`` tries persistent first and falls back to recursive when it fails.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rtctl.certify.spec import ControllerSpec
from rtctl.control.models.realisation import realise, state_bounds
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope

Progress = Callable[[str], None]


@dataclass
class CertifyOutcome:
    """Everything ``rtctl certify`` prints and ``rtctl compile`` stores."""

    spec: ControllerSpec
    kind: str  # the certificate issued: persistent / robust-persistent / recursive / none
    certified: bool
    reason: str
    persistent: dict | None = None  # Certificate.summary() of algorithm 10
    recursive: dict | None = None  # InvariantSubsetResult.summary()
    table: object | None = None  # ExplicitTable (with the certificate filled in)
    sets: dict = field(default_factory=dict)  # name -> Polytope or PolytopeUnion, for plots
    timings_s: dict = field(default_factory=dict)

    def summary(self) -> dict:
        out = {
            "spec": self.spec.spec.name,
            "kind": self.kind,
            "certified": self.certified,
            "reason": self.reason,
            "horizons": {"N1": self.spec.horizons.N1, "N2": self.spec.horizons.N2, "Nu": self.spec.horizons.Nu},
            "persistent": self.persistent,
            "recursive": self.recursive,
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
        }
        if self.table is not None:
            out["explicit_regions"] = int(self.table.n_regions)
            out["table_sha256"] = self.table.content_sha256
        return out


def _bounds(lo, hi):
    if lo is None and hi is None:
        return None
    return (-np.inf if lo is None else lo, np.inf if hi is None else hi)


def persistent_certificate(spec: ControllerSpec, progress: Progress):
    from rtctl.certify.algorithm10 import certify_io_model

    c = spec.constraints
    return certify_io_model(
        spec.io_model(), u_bounds=_bounds(c.u_min, c.u_max), y_bounds=_bounds(c.y_min, c.y_max),
        Nu=spec.horizons.Nu, N2=spec.horizons.N2, gamma=spec.disturbance.gamma,
        max_iter=spec.certificate.max_iter, progress=progress,
    )


def parameter_set(spec: ControllerSpec) -> Polytope:
    """The box the mp-QP explores: state bounds from the constraints (+ u(t-1), set-point)."""
    from rtctl.control.linear.ssmpc import condense

    c = spec.constraints
    if None in (c.u_min, c.u_max, c.y_min, c.y_max):
        raise ModelError(
            "an explicit table needs finite u_min, u_max, y_min and y_max: they bound the table's "
            f"parameters (got u in [{c.u_min}, {c.u_max}], y in [{c.y_min}, {c.y_max}])"
        )
    ex = spec.explicit
    real = realise(spec.io_model(), disturbance=ex.disturbance)
    cqp = condense(real, spec.epsac_config(), setpoint=None if ex.setpoint_is_parameter else ex.setpoint)
    # the model output ŷ = y - n ranges over [y_min - n_max, y_max - n_min]: a box of y's own
    # bounds would cut the closed loop's steady states ŷ = w - n off at the box's faces
    y_box = (c.y_min - ex.n_max, c.y_max - ex.n_min) if ex.disturbance else (c.y_min, c.y_max)
    lo, hi = state_bounds(
        real, y=y_box, u=(c.u_min, c.u_max) if "u" in real.blocks else None,
        n=(ex.n_min, ex.n_max) if ex.disturbance else None,
    )
    if ex.disturbance and "e" in real.blocks:
        raise ModelError("an explicit table with a disturbance parameter needs C = 1 (no e(t) history in the state)")
    lo, hi = list(lo), list(hi)
    if cqp.layout.u_prev_extra:
        lo.append(c.u_min)
        hi.append(c.u_max)
    if ex.setpoint_is_parameter:
        lo.append(ex.setpoint_min)
        hi.append(ex.setpoint_max)
    return Polytope.box(lo, hi)


def explicit_table(spec: ControllerSpec, progress: Progress):
    from rtctl.control.explicit.build import build_table
    from rtctl.control.explicit.mpqp import MPQPOptions

    ex = spec.explicit

    def prog(p) -> None:
        progress(f"mp-QP: {p}")

    op = spec.operating_point
    return build_table(
        spec.io_model(), spec.epsac_config(), parameter_set(spec), disturbance=ex.disturbance,
        setpoint=None if ex.setpoint_is_parameter else ex.setpoint,
        extra_metadata={"operating_point": {"u": op.u, "y": op.y, "note": op.note}, "spec_name": spec.spec.name},
        options=MPQPOptions(max_regions=ex.max_regions), progress=prog,
    )


def recursive_certificate(spec: ControllerSpec, table, progress: Progress):
    """Closed loop of the table's law on the nominal realisation (eq. 3.21) + algorithm 6.

    The closed loop lives in the table's parameter space θ. A set-point parameter w is held,
    w(t+1) = w(t): the invariant subset O ⊂ {(x, w)} then certifies every constant set-point
    it contains, so the table's online check is exact for the parameter it is evaluated at.
    With ``disturbance = true`` the state holds n(t); the nominal loop (plant = model, e = 0)
    propagates it by the C/D recursion (held for C/D = 1/Δ: a constant output offset).
    """
    from rtctl.certify.recursive import InvariantOptions, closed_loop_dynamics, invariant_subset

    real = realise(spec.io_model(), disturbance=spec.explicit.disturbance)
    A, B = real.A, real.B
    layout = table.layout()
    if layout.u_prev_extra:  # u(t-1) is a parameter the state lacks: carry it as a state
        n = A.shape[0]
        A = np.block([[A, np.zeros((n, 1))], [np.zeros((1, n + 1))]])
        B = np.vstack([B, [[1.0]]])
    laws = [(table.region(r), table.F[r], table.G[r]) for r in range(table.n_regions)]
    n_held = 1 if layout.setpoint_index is not None else 0
    if n_held and layout.setpoint_index != table.n_params - 1:
        raise ModelError(f"the set-point must be the table's last parameter (index {layout.setpoint_index})")
    pieces = closed_loop_dynamics(A, B, laws, n_u=1, n_held=n_held)
    opts = InvariantOptions(max_iter=spec.certificate.max_iter, min_radius=spec.certificate.min_radius)
    return invariant_subset(pieces, opts, progress=progress)


def _lift(P: Polytope, table, spec: ControllerSpec) -> Polytope:
    """A persistent certificate does not depend on the cost, hence not on the set-point:
    X_F x [w_min, w_max] is certified for a table with the set-point as a parameter."""
    if P.dim == table.n_params:
        return P
    if table.layout().setpoint_index is not None and P.dim == table.n_params - 1:
        ex = spec.explicit
        W = Polytope.box([ex.setpoint_min], [ex.setpoint_max])
        A = np.block([[P.A, np.zeros((P.A.shape[0], 1))], [np.zeros((W.A.shape[0], P.dim)), W.A]])
        return Polytope(A, np.concatenate([P.b, W.b]))
    raise ModelError(f"certified set lives in R^{P.dim}, the table's parameters in R^{table.n_params}")


def certify(spec: ControllerSpec, *, want_table: bool, progress: Progress) -> CertifyOutcome:
    kind_wanted = spec.certificate.kind
    out = CertifyOutcome(spec, "none", False, "")
    if kind_wanted in ("auto", "persistent"):
        t0 = time.perf_counter()
        progress("persistent feasibility (algorithm 10)")
        res = persistent_certificate(spec, progress)
        out.timings_s["persistent"] = time.perf_counter() - t0
        cert = res.certificate
        out.persistent = cert.summary()
        for name in ("feasibility_set", "lhs", "next_set"):
            s = getattr(cert, name, None)
            if s is not None:
                out.sets[name] = s
        if cert.certified:
            out.kind, out.certified, out.reason = cert.kind, True, cert.reason or "persistent feasibility test fulfilled"
        else:
            out.reason = f"persistent test: {cert.reason}"
    need_table = want_table or (not out.certified and kind_wanted in ("auto", "recursive"))
    if need_table:
        t0 = time.perf_counter()
        progress("explicit solution (mp-QP, theorem 2.4.3)")
        try:
            table = explicit_table(spec, progress)
        except ModelError as exc:
            if want_table:
                raise
            out.reason += f"; recursive certificate not attempted: {exc}"
            return out
        out.timings_s["mp-QP"] = time.perf_counter() - t0
        progress(f"explicit table: {table.n_regions} regions")
        out.table = table
        if not out.certified and kind_wanted in ("auto", "recursive"):
            if spec.disturbance.gamma > 0:
                out.reason += "; recursive certificate is nominal only (gamma > 0 not supported there)"
            else:
                t0 = time.perf_counter()
                progress("recursive feasibility (closed loop eq. 3.21, algorithm 6)")
                inv = recursive_certificate(spec, table, progress)
                out.timings_s["algorithm 6"] = time.perf_counter() - t0
                out.recursive = inv.summary()
                out.sets["invariant_subset"] = inv.union if inv.regions else None
                inv_labels = [pc.label for pc in inv.regions]
                if inv.certified:
                    out.kind, out.certified = "recursive", True
                    out.reason = f"positively invariant subset with {inv.n_regions} regions (algorithm 6)"
                    ex = spec.explicit
                    if ex.setpoint_is_parameter:
                        y0 = spec.operating_point.y
                        rng = f"[{ex.setpoint_min + y0:g}, {ex.setpoint_max + y0:g}]"
                        out.reason += (f" in (state, w), set-point held: certifies every constant set-point "
                                       f"w in {rng} at the states it contains")
                else:
                    out.reason += f"; recursive: {inv.message}"
        sets = []
        regions = None
        if out.certified and out.kind == "recursive" and out.sets.get("invariant_subset") is not None:
            sets = list(out.sets["invariant_subset"].polytopes)
            regions = list(inv_labels)
        elif out.certified:
            sets = [_lift(out.sets.get("feasibility_set", table.feasible_set), table, spec)]
        out.table = table.with_certificate(
            out.kind.replace("-", "_") if out.certified else "none", out.certified, out.reason, sets,
            details={"persistent": out.persistent, "recursive": out.recursive}, regions=regions,
        )
    if not out.reason:
        out.reason = "no certificate requested"
    return out
