"""Certification algorithm 10 (thesis appendix A), end to end from an input-output model.

1. realise the nominal model y = q^-d B/A u as the non-minimal state space (corollary 2.4.2);
2. map the input/output bounds onto state constraints X (corollary 2.4.4); with an output
   disturbance |n| <= γ replace X by the robust output admissible set (lemma 3.3.1,
   eq. 3.26c: the current-output entry tightened by γ);
3. tunnel set L_{N2-Nu}(X) (lemma 3.2.1, eq. A.6 on the held-input system);
4.–5. pre sets and X_F(X, Nu, N2) = K_Nu(X, L_{N2-Nu}(X)) (algorithm 1, theorem 3.3.1);
6. X_F(X, Nu-1, N2-1) = K_{Nu-1}(X, L_{N2-Nu}(X));
7. reach set R(X_F(X, Nu, N2)) (eq. A.4);
8. subset test R(X_F(Nu, N2)) ∩ X_F(Nu-1, N2-1) ⊆ X_F(Nu, N2) (theorem 3.3.6);
9. a positive result certifies the loop persistently feasible (and practically stable).

Step 7 of the printed algorithm names R(X_F(X, Nu-1, N2-1)); step 8 and theorem 3.3.6 use
R(X_F(X, Nu, N2)), which is what is computed. The method is independent of the cost, N1 and
the solver. A realisation without u(t-1) in its state (numerator of degree 1) is augmented
with it (:func:`~rtctl.certify.sets.with_input_memory`), since the held input must be known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.certify.certificates import Certificate, persistent_feasibility
from rtctl.certify.feasibility import Reading
from rtctl.geometry.polytope import Polytope
from rtctl.certify.sets import MAX_ITER, ConstrainedSystem, FeasibilitySets, Progress, output_admissible_set, with_input_memory
from rtctl.control.models.iomodel import IOModel
from rtctl.control.models.realisation import Realisation, realise, state_bounds
from rtctl.errors import ModelError

__all__ = ["Algorithm10Result", "certify_io_model", "io_constrained_system"]


@dataclass(frozen=True)
class Algorithm10Result:
    """The certificate and everything behind it (system in state coordinates, cached sets)."""

    certificate: Certificate
    system: ConstrainedSystem
    realisation: Realisation
    sets: FeasibilitySets
    gamma: float


def _bounds(name: str, b) -> tuple[float, float] | None:
    if b is None:
        return None
    try:
        lo, hi = (float(v) for v in b)
    except (TypeError, ValueError):
        raise ModelError(f"{name} must be a (low, high) pair, got {b!r}") from None
    if math.isnan(lo) or math.isnan(hi):
        raise ModelError(f"{name} must not be NaN, got {b!r}")
    if lo > hi:
        raise ModelError(f"{name} has low > high: {b!r} (the constraint set would be empty)")
    return lo, hi


def io_constrained_system(
    model: IOModel,
    *,
    u_bounds: tuple[float, float] | None,
    y_bounds: tuple[float, float] | None,
    gamma: float = 0.0,
) -> tuple[ConstrainedSystem, Realisation]:
    """Steps 1–2 of algorithm 10: the nominal realisation and its (tightened) constraints.

    Unbounded sides (None or ±inf) are left open; a certificate is then refused.
    """
    if not isinstance(model, IOModel):
        raise ModelError(f"model must be an IOModel, got {type(model).__name__}")
    ub = _bounds("u_bounds", u_bounds)
    yb = _bounds("y_bounds", y_bounds)
    if not (math.isfinite(gamma) and gamma >= 0):
        raise ModelError(f"gamma (output-disturbance bound) must be finite and >= 0, got {gamma}")
    real = realise(model, disturbance=False)
    lo, hi = state_bounds(real, y=yb, u=ub if "u" in real.blocks else None)
    X = Polytope.box(lo, hi)
    U = Polytope.box([ub[0] if ub else -np.inf], [ub[1] if ub else np.inf])
    if gamma > 0:
        if yb is None:
            raise ModelError("gamma > 0 needs output bounds y_bounds to tighten")
        if yb[1] - yb[0] < 2 * gamma:
            raise ModelError(f"the output-disturbance bound gamma = {gamma} exceeds half the output range {yb}")
        X = output_admissible_set(X, real.C, Polytope.box([yb[0]], [yb[1]]), Polytope.box([-gamma], [gamma]))
    S = None
    if "u" in real.blocks:
        S = np.zeros((1, real.n_states))
        S[0, range(real.n_states)[real.blocks["u"]][0]] = 1.0
    sys = ConstrainedSystem(real.A, real.B, X, U, u_memory=S, state_names=tuple(real.state_names()))
    if S is None:
        sys = with_input_memory(sys)
    return sys, real


def certify_io_model(
    model: IOModel,
    *,
    u_bounds: tuple[float, float] | None,
    y_bounds: tuple[float, float] | None,
    Nu: int,
    N2: int,
    gamma: float = 0.0,
    compute_indices: bool = True,
    max_iter: int = MAX_ITER,
    progress: Progress | None = None,
    reading: Reading | str = Reading.EXACT,
) -> Algorithm10Result:
    """Algorithm 10: certify the MPC (Nu, N2) of ``model`` under the given bounds.

    ``gamma`` > 0 bounds an additive output disturbance |n(t)| <= γ (robust certificate of
    lemma 3.3.1; the MPC is then assumed to use the tightened output constraints).
    ``reading`` selects the tunnel set (:class:`~rtctl.certify.feasibility.Reading`): the
    exact feasible set of the controller (default) or the thesis's fig. 3.1 composition.
    """
    sys, real = io_constrained_system(model, u_bounds=u_bounds, y_bounds=y_bounds, gamma=gamma)
    F = FeasibilitySets(sys, progress=progress, max_iter=max_iter, reading=reading)
    kind = "robust-persistent" if gamma > 0 else "persistent"
    bounded = sys.X.is_bounded() and sys.U.is_bounded() and not sys.X.is_empty()
    cert = persistent_feasibility(
        sys, Nu, N2, sets=F, compute_indices=compute_indices and bounded, max_iter=max_iter,
        progress=progress, kind=kind,
    )
    return Algorithm10Result(cert, sys, real, F, float(gamma))
