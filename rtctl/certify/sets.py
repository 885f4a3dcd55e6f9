"""Invariant, controllable, tunnel and feasibility sets (thesis sections 3.2–3.3, appendix A).

All sets are :class:`~rtctl.geometry.polytope.Polytope` objects in the state space of a
linear system with polytopic constraints and (optionally) an additive disturbance,

    x(t+1) = A x(t) + B u(t) + E w(t),   x ∈ X,  u ∈ U,  w ∈ W          (eq. 3.6, A.1–A.2)

described by a :class:`ConstrainedSystem`. The robust ("tilde") sets use ``E, W``; with
``W = None`` they are the nominal sets of the thesis.

Conventions (checked against the MPC constraint polytope (2.38) in the tests):

* ``K_i(X, T)`` (definition 3.2.10, algorithm 1): x(t) ∈ X, i admissible moves,
  x(t+1..t+i-1) ∈ X, x(t+i) ∈ T. ``K_0(X, T) = T``; ``K_{i+1} = Q(K_i) ∩ X``.
* ``C_i(X) = K_i(X, X)`` (definition 3.2.11, algorithm 2).
* ``L_i(X)`` (definition 3.2.12): the states x(t) ∈ X from which *holding the last applied
  input* u(t-1) — which the non-minimal state of chapter 2 stores — keeps
  x(t+1..t+i) ∈ X (all disturbances). This is lemma 3.2.1's augmented system
  [x; u] with dynamics [[A, B], [0, I]] restricted to its invariant graph u = u(t-1), i.e.
  the i-step positively invariant set (A.6) of x(t+1) = (A + B S) x(t) with S x = u(t-1).
  With this reading every formula of the chapter holds with the printed indices:
  ``X_F(X, Nu, N2) = K_Nu(X, L_{N2-Nu}(X))`` (theorem 3.3.1, eqs. 3.27, 3.37) is exactly
  the feasible set of problem 3.1.2 (Nu free moves, the last one held until N2, constraints
  on x(t..t+N2)), ``X_F(X, 0, N) = L_N(X)`` (corollary 3.3.2), and theorem 3.3.5's
  ``N2 - Nu >= i_L*`` gives algorithm 3's ``N2 = i_L* + 1``.
  The literal projection of lemma 3.2.1 (a *free* held input, Δu(t+k) = 0 for k >= 1) is
  :func:`tunnel_set_free_input`; it equals ``K_1(X, L_{i-1}(X)) = X_F(X, 1, i)``.
* Determinedness index i*: the first i with S_i = S_{i+1} (eq. 3.11c, 3.13b); then
  S_j = S_i for all j >= i, because S_{i+1} is a function of S_i only.

Robust sets: the robust pre set is the projection of {(x, u) : u ∈ U, A x + B u ∈ T ⊖ E W}
(Pontryagin difference before the preimage), the robust reach set is A S ⊕ B U ⊕ E W, the
robust tunnel set uses the Pontryagin difference at every step. An output disturbance
(y = C x + n, n ∈ W_y) is handled by lemma 3.3.1: replace X with the robust output
admissible set :func:`output_admissible_set` (eq. 3.26c).

Iterations are capped: a sequence that has not converged within ``max_iter`` steps is
returned with ``converged=False`` and the message "not finitely determined within N
iterations" (never an infinite loop). Long computations report through ``progress``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from rtctl.certify.feasibility import (
    FeasibilityRecursion,
    HoldDynamics,
    HoldPiece,
    NotFinitelyDetermined,
    Reading,
    check_index,
    hold_step,
)
from rtctl.errors import ModelError, SolverError
from rtctl.geometry.polytope import Polytope

__all__ = [
    "ConstrainedSystem",
    "FeasibilitySets",
    "NotFinitelyDetermined",
    "Reading",
    "SetSequence",
    "admissible_set",
    "admissible_sets",
    "controllable_set",
    "controllable_sets",
    "exact_hold_dynamics",
    "feasibility_set",
    "free_hold_dynamics",
    "is_control_invariant",
    "max_control_invariant_set",
    "output_admissible_set",
    "positively_invariant_sets",
    "pre_set",
    "reach_set",
    "tunnel_set",
    "tunnel_set_free_input",
    "tunnel_sets_free_input",
    "tunnel_sets",
    "with_input_memory",
]

Progress = Callable[[str], None]

#: Default cap on set iterations.
MAX_ITER: int = 100
#: Tolerance (a distance, rows are unit-norm) for the convergence test S_i = S_{i+1}.
CONVERGENCE_TOL: float = 1e-7


def _quiet(_msg: str) -> None:
    return None


# ---------------------------------------------------------------------------------------
# the constrained system
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ConstrainedSystem:
    """x(t+1) = A x + B u + E w with x ∈ X, u ∈ U, w ∈ W (eq. 3.6, A.1–A.2).

    ``u_memory`` is the (m, n) selector S with u(t-1) = S x(t) when the state stores the last
    applied input (the non-minimal realisations of chapter 2 do: block "u"); the tunnel and
    feasibility sets need it (see :func:`with_input_memory` otherwise). ``E, W`` define an
    additive state disturbance (both or neither); ``W`` must be bounded.
    """

    A: np.ndarray
    B: np.ndarray
    X: Polytope
    U: Polytope
    E: np.ndarray | None = None
    W: Polytope | None = None
    u_memory: np.ndarray | None = None
    state_names: tuple[str, ...] = ()
    _EW: Polytope | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        B = np.asarray(self.B, dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ModelError(f"A must be square, got shape {A.shape}")
        n = A.shape[0]
        B = B.reshape(n, -1) if B.ndim < 2 else B
        if B.shape[0] != n:
            raise ModelError(f"B must have {n} rows (A is {n}x{n}), got shape {B.shape}")
        m = B.shape[1]
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise ModelError("A and B must be finite")
        if not isinstance(self.X, Polytope) or self.X.dim != n:
            raise ModelError(f"X must be a Polytope in R^{n}")
        if not isinstance(self.U, Polytope) or self.U.dim != m:
            raise ModelError(f"U must be a Polytope in R^{m}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        if (self.E is None) != (self.W is None):
            raise ModelError("give both E and W for a disturbed system, or neither")
        EW = None
        if self.E is not None:
            E = np.asarray(self.E, dtype=float).reshape(n, -1)
            if not isinstance(self.W, Polytope) or self.W.dim != E.shape[1]:
                raise ModelError(f"W must be a Polytope in R^{E.shape[1]} (E is {E.shape})")
            if self.W.is_empty():
                raise ModelError("the disturbance set W is empty")
            if not self.W.is_bounded():
                raise ModelError("the disturbance set W must be bounded")
            object.__setattr__(self, "E", E)
            EW = E @ self.W
        object.__setattr__(self, "_EW", EW)
        if self.u_memory is not None:
            S = np.asarray(self.u_memory, dtype=float).reshape(m, n)
            # the state must really store the last input: S x(t+1) = u(t)
            resid = max(np.abs(S @ A).max(initial=0.0), np.abs(S @ B - np.eye(m)).max(initial=0.0))
            if self.E is not None:
                resid = max(resid, np.abs(S @ self.E).max(initial=0.0))
            if resid > 1e-12:
                raise ModelError(
                    "u_memory S must select u(t-1) from the state: need S A = 0, S B = I, S E = 0 "
                    f"(residual {resid:.3g})"
                )
            object.__setattr__(self, "u_memory", S)
        names = tuple(self.state_names)
        if names and len(names) != n:
            raise ModelError(f"state_names has {len(names)} entries, the state has {n}")
        object.__setattr__(self, "state_names", names)

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    @property
    def robust(self) -> bool:
        """True iff an additive state disturbance is present."""
        return self.W is not None

    @property
    def disturbance_image(self) -> Polytope | None:
        """E W ⊂ R^n (None for a nominal system)."""
        return self._EW

    @property
    def hold_matrix(self) -> np.ndarray:
        """A + B S: the dynamics when the last input is held (needs ``u_memory``)."""
        return self.A + self.B @ self._memory()

    def nominal(self) -> ConstrainedSystem:
        """The same system without disturbance."""
        return replace(self, E=None, W=None)

    def with_X(self, X: Polytope) -> ConstrainedSystem:
        """The same system with state constraint set ``X``."""
        return replace(self, X=X)

    def _memory(self) -> np.ndarray:
        if self.u_memory is None:
            raise ModelError(
                "tunnel and feasibility sets hold the last applied input, so the state must store "
                "u(t-1): give u_memory, or augment the system with with_input_memory()"
            )
        return self.u_memory

    def tighten(self, target: Polytope) -> Polytope:
        """T ⊖ E W (T itself for a nominal system)."""
        if self._EW is None:
            return target
        return target - self._EW


def with_input_memory(sys: ConstrainedSystem) -> ConstrainedSystem:
    """Augment the state with u(t-1): z = [x; u(t-1)], X_z = X × U (for states without it)."""
    n, m = sys.n, sys.m
    Az = np.zeros((n + m, n + m))
    Az[:n, :n] = sys.A
    Bz = np.vstack([sys.B, np.eye(m)])
    Ez = None if sys.E is None else np.vstack([sys.E, np.zeros((m, sys.E.shape[1]))])
    Xz = _product(sys.X, sys.U)
    S = np.hstack([np.zeros((m, n)), np.eye(m)])
    names = tuple(sys.state_names) + tuple(f"u{j}(t-1)" if m > 1 else "u(t-1)" for j in range(m)) if sys.state_names else ()
    return ConstrainedSystem(Az, Bz, Xz, sys.U, Ez, sys.W, S, names)


def _product(P: Polytope, Q: Polytope) -> Polytope:
    """P × Q (H-rep block diagonal)."""
    n, m = P.dim, Q.dim
    A = np.block([[P.A, np.zeros((len(P.b), m))], [np.zeros((len(Q.b), n)), Q.A]])
    Ae = np.block([[P.Ae, np.zeros((len(P.be), m))], [np.zeros((len(Q.be), n)), Q.Ae]])
    return Polytope(A, np.r_[P.b, Q.b], Ae.reshape(-1, n + m), np.r_[P.be, Q.be])


def output_admissible_set(
    X: Polytope, C: np.ndarray, Y: Polytope, W: Polytope | None = None
) -> Polytope:
    """Robust output admissible set {x ∈ X | C x + n ∈ Y ∀ n ∈ W} (definition 3.2.6).

    = X ∩ C^-1 (Y ⊖ W): the output constraint tightened by the output-disturbance set
    (lemma 3.3.1, eq. 3.26c).
    """
    C = np.atleast_2d(np.asarray(C, dtype=float))
    if C.shape[1] != X.dim or C.shape[0] != Y.dim:
        raise ModelError(f"C must be ({Y.dim}, {X.dim}), got {C.shape}")
    Yt = Y if W is None else Y - W
    return (X & Yt.preimage(C)).remove_redundancy()


# ---------------------------------------------------------------------------------------
# one-step operators
# ---------------------------------------------------------------------------------------


def _lifted(sys: ConstrainedSystem, target: Polytope, within: Polytope | None) -> Polytope:
    """{(x, u) | u ∈ U, A x + B u ∈ target ⊖ E W, x ∈ within} in R^(n+m)."""
    n, m = sys.n, sys.m
    T = sys.tighten(target)
    if T.is_empty():
        return Polytope.empty(n + m)
    AB = np.hstack([sys.A, sys.B])
    rows = [T.A @ AB, np.hstack([np.zeros((len(sys.U.b), n)), sys.U.A])]
    rhs = [T.b, sys.U.b]
    erows = [T.Ae @ AB, np.hstack([np.zeros((len(sys.U.be), n)), sys.U.Ae])]
    erhs = [T.be, sys.U.be]
    if within is not None:
        rows.append(np.hstack([within.A, np.zeros((len(within.b), m))]))
        rhs.append(within.b)
        erows.append(np.hstack([within.Ae, np.zeros((len(within.be), m))]))
        erhs.append(within.be)
    return Polytope(np.vstack(rows), np.concatenate(rhs), np.vstack(erows), np.concatenate(erhs))


def pre_set(sys: ConstrainedSystem, target: Polytope, *, within: Polytope | None = None) -> Polytope:
    """Robust pre set Q̃(T) (definition 3.2.5), intersected with ``within`` if given.

    The orthogonal projection of {(x, u) : u ∈ U, A x + B u ∈ T ⊖ E W} onto x (section
    3.2.2). Without ``within`` the result may be unbounded (singular A), which the projection
    handles by Fourier–Motzkin; with a bounded ``within`` it is computed from vertices.
    """
    if target.dim != sys.n:
        raise ModelError(f"target must be a set in R^{sys.n}, got R^{target.dim}")
    L = _lifted(sys, target, within)
    if L.is_empty():
        return Polytope.empty(sys.n)
    return L.project(range(sys.n))


def reach_set(sys: ConstrainedSystem, S: Polytope) -> Polytope:
    """Robust reach set R̃(S) = A S ⊕ B U ⊕ E W (definition 3.2.7, eq. A.4)."""
    if S.dim != sys.n:
        raise ModelError(f"S must be a set in R^{sys.n}, got R^{S.dim}")
    if S.is_empty():
        return Polytope.empty(sys.n)
    R = (sys.A @ S) + (sys.B @ sys.U)
    if sys.disturbance_image is not None:
        R = R + sys.disturbance_image
    return R


def is_control_invariant(sys: ConstrainedSystem, S: Polytope, tol: float = CONVERGENCE_TOL) -> bool:
    """Theorem 3.2.2: S ⊆ Q̃(S) (robust control invariance); S must lie in X to count."""
    if S.is_empty():
        return True
    return S.subset_of(pre_set(sys, S, within=S), tol)


# ---------------------------------------------------------------------------------------
# set sequences
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SetSequence:
    """S_0, S_1, ... of a set recursion, stopped at convergence or at the iteration cap.

    ``index`` is the determinedness index i* (S_i* = S_i*+1) when ``converged``; the sets
    after i* are all equal to S_i*, so :meth:`at` answers for any i once converged.
    """

    name: str
    sets: tuple[Polytope, ...]
    converged: bool
    index: int | None
    max_iter: int

    @property
    def limit(self) -> Polytope:
        """S_∞ = S_i*; raises :class:`NotFinitelyDetermined` if the recursion did not converge."""
        if not self.converged:
            raise NotFinitelyDetermined(self.message)
        return self.sets[self.index]

    @property
    def message(self) -> str:
        if self.converged:
            return f"{self.name} finitely determined: index {self.index}"
        return f"{self.name} not finitely determined within {self.max_iter} iterations"

    def at(self, i: int) -> Polytope:
        """S_i (S_i* for i >= i* once converged); IndexError if not computed."""
        if i < 0:
            raise IndexError(f"negative index {i}")
        if i < len(self.sets):
            return self.sets[i]
        if self.converged:
            return self.sets[self.index]
        raise IndexError(f"{self.name}: only S_0..S_{len(self.sets) - 1} were computed")


def _iterate(
    name: str,
    S0: Polytope,
    step: Callable[[Polytope], Polytope],
    max_iter: int,
    progress: Progress | None,
    *,
    stop: int | None = None,
    tol: float = CONVERGENCE_TOL,
) -> SetSequence:
    """S_{i+1} = step(S_i) until S_{i+1} = S_i, ``max_iter`` new sets, or S_stop reached."""
    if int(max_iter) != max_iter or max_iter < 0:
        raise ModelError(f"max_iter must be a non-negative integer, got {max_iter}")
    progress = progress or _quiet
    sets = [S0.remove_redundancy()]
    limit = max_iter if stop is None else min(max_iter, stop)
    for i in range(limit):
        nxt = step(sets[-1]).remove_redundancy()
        if nxt.equals(sets[-1], tol):
            progress(f"{name}: S_{i + 1} = S_{i} — finitely determined, index {i}")
            return SetSequence(name, tuple(sets), True, i, max_iter)
        sets.append(nxt)
        progress(f"{name}: S_{i + 1} computed ({nxt.n_constraints} facets, volume {_vol(nxt):.6g})")
    return SetSequence(name, tuple(sets), False, None, max_iter)


def _vol(P: Polytope) -> float:
    try:
        return P.volume()
    except (SolverError, ValueError):
        return float("nan")


def controllable_sets(
    sys: ConstrainedSystem,
    target: Polytope,
    max_iter: int = MAX_ITER,
    *,
    progress: Progress | None = None,
    stop: int | None = None,
) -> SetSequence:
    """Robust controllable sets K̃_i(X, T), i = 0, 1, ... (algorithm 1).

    K̃_0 = T, K̃_{i+1} = Q̃(K̃_i) ∩ X; ``index`` is i_K* when K̃_i = K̃_{i+1} (eq. 3.11c).
    ``stop`` ends the recursion early after K̃_stop (``converged`` is then False unless the
    sequence converged before).
    """
    if target.dim != sys.n:
        raise ModelError(f"target must be a set in R^{sys.n}, got R^{target.dim}")
    return _iterate(
        "controllable sets K_i(X, T)", target, lambda K: pre_set(sys, K, within=sys.X), max_iter, progress, stop=stop
    )


def controllable_set(sys: ConstrainedSystem, target: Polytope, i: int) -> Polytope:
    """K̃_i(X, T) (definition 3.2.10)."""
    check_index(i, "i")
    return controllable_sets(sys, target, max_iter=i, stop=i).at(i)


def admissible_sets(
    sys: ConstrainedSystem, max_iter: int = MAX_ITER, *, progress: Progress | None = None, stop: int | None = None
) -> SetSequence:
    """Robust i-step admissible sets C̃_i(X) = K̃_i(X, X) (definition 3.2.11, eq. 3.13a)."""
    seq = _iterate(
        "admissible sets C_i(X)", sys.X, lambda C: pre_set(sys, C, within=sys.X), max_iter, progress, stop=stop
    )
    return replace(seq, name="admissible sets C_i(X)")


def admissible_set(sys: ConstrainedSystem, i: int) -> Polytope:
    """C̃_i(X)."""
    check_index(i, "i")
    return admissible_sets(sys, max_iter=i, stop=i).at(i)


def max_control_invariant_set(
    sys: ConstrainedSystem, max_iter: int = MAX_ITER, *, progress: Progress | None = None
) -> SetSequence:
    """Maximal robust control invariant set C̃_∞(X) (algorithm 2): ``.limit``, ``.index`` = i_C*."""
    seq = admissible_sets(sys, max_iter, progress=progress)
    return replace(seq, name="maximal control invariant set C_inf(X)")


def positively_invariant_sets(
    A: np.ndarray,
    X: Polytope,
    max_iter: int = MAX_ITER,
    *,
    E: np.ndarray | None = None,
    W: Polytope | None = None,
    progress: Progress | None = None,
    stop: int | None = None,
) -> SetSequence:
    """i-step robust positively invariant sets O_i(X) of x(t+1) = A x + E w (eq. A.6).

    O_0 = X, O_{i+1} = X ∩ A^-1(O_i ⊖ E W); nominally O_i = {x | Z A^k x <= z, k = 0..i}.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    if A.shape != (X.dim, X.dim):
        raise ModelError(f"A must be {X.dim}x{X.dim}, got {A.shape}")
    EW = None
    if E is not None or W is not None:
        if E is None or W is None:
            raise ModelError("give both E and W, or neither")
        EW = np.asarray(E, dtype=float).reshape(X.dim, -1) @ W
    dyn = HoldDynamics(X, (HoldPiece(X, A, np.zeros(X.dim)),), EW, None)
    return _iterate("positively invariant sets O_i(X)", X, lambda O: _hold_once(dyn, O), max_iter, progress, stop=stop)


def _tunnel_base(sys: ConstrainedSystem) -> Polytope:
    """L_0 = X ∩ {x | u(t-1) = S x ∈ U}: the held input must be admissible."""
    S = sys._memory()
    return sys.X & sys.U.preimage(S)


def exact_hold_dynamics(sys: ConstrainedSystem) -> HoldDynamics:
    """The stored input u(t-1) = S x held: x+ = (A + B S) x + E w on L_0 (definition 3.2.12)."""
    base = _tunnel_base(sys).remove_redundancy()
    piece = HoldPiece(base, sys.hold_matrix, np.zeros(sys.n))
    return HoldDynamics(base, (piece,), sys.disturbance_image, None)


def free_hold_dynamics(sys: ConstrainedSystem) -> HoldDynamics:
    """Lemma 3.2.1: z = [x; u], z+ = [[A, B], [0, I]] z + [E; 0] w on X × U (a free held input)."""
    n, m = sys.n, sys.m
    Az = np.block([[sys.A, sys.B], [np.zeros((m, n)), np.eye(m)]])
    Xz = _product(sys.X, sys.U)
    EW = None
    if sys.E is not None:
        EW = np.vstack([sys.E, np.zeros((m, sys.E.shape[1]))]) @ sys.W
    return HoldDynamics(Xz, (HoldPiece(Xz, Az, np.zeros(n + m)),), EW, tuple(range(n)))


def _hold_once(dyn: HoldDynamics, S: Polytope) -> Polytope:
    pieces = hold_step(dyn, [S])
    return pieces[0] if pieces else Polytope.empty(S.dim)


def tunnel_sets(
    sys: ConstrainedSystem, max_iter: int = MAX_ITER, *, progress: Progress | None = None, stop: int | None = None
) -> SetSequence:
    """Robust tunnel sets L̃_i(X), i = 0, 1, ... (definition 3.2.12, lemma 3.2.1, remark 3.2.2).

    L̃_{i+1} = L̃_0 ∩ (A + B S)^-1 (L̃_i ⊖ E W): the i-step robust positively invariant set of
    the augmented system [x; u] → [[A, B], [0, I]] [x; u] on its graph u = u(t-1) = S x.
    ``index`` is the determinedness index i_L* of the maximal tunnel set L̃_∞(X).
    """
    dyn = exact_hold_dynamics(sys)
    seq = _iterate("tunnel sets L_i(X)", dyn.base, lambda L: _hold_once(dyn, L), max_iter, progress, stop=stop)
    return replace(seq, name="tunnel sets L_i(X)")


def tunnel_set(sys: ConstrainedSystem, i: int) -> Polytope:
    """L̃_i(X): hold the last applied input, x(t+1..t+i) ∈ X for all disturbances."""
    check_index(i, "i")
    return tunnel_sets(sys, max_iter=i, stop=i).at(i)


def tunnel_sets_free_input(
    sys: ConstrainedSystem, max_iter: int = MAX_ITER, *, progress: Progress | None = None, stop: int | None = None
) -> SetSequence:
    """Lemma 3.2.1 read literally, with remark 3.2.2's index: a *free* input held constant.

    The i-step robust positively invariant sets O_i of the augmented system z = [x; u],
    z(t+1) = [[A, B], [0, I]] z + [E; 0] w in X × U (eq. A.6), projected onto x. The
    determinedness index is that of the O_i recursion (O_i = O_{i+1}); comparing consecutive
    projections would not do, since they are not a recursion of their own. Needs no input
    memory; when the state stores u(t-1) the projections equal K̃_1(X, L̃_{i-1}(X)) =
    X̃_F(X, 1, i) for i >= 1.
    """
    dyn = free_hold_dynamics(sys)
    seq = _iterate("positively invariant sets O_i(X)", dyn.base, lambda O: _hold_once(dyn, O), max_iter, progress,
                   stop=stop)
    n = sys.n
    proj = tuple(Polytope.empty(n) if O.is_empty() else O.project(range(n)) for O in seq.sets)
    return SetSequence("tunnel sets with a free held input (lemma 3.2.1)", proj, seq.converged, seq.index, max_iter)


def tunnel_set_free_input(sys: ConstrainedSystem, i: int) -> Polytope:
    """∃ u ∈ U held for i steps keeping x(t..t+i) ∈ X: the i-th set of :func:`tunnel_sets_free_input`."""
    check_index(i, "i")
    return tunnel_sets_free_input(sys, max_iter=i, stop=i).at(i)


# ---------------------------------------------------------------------------------------
# feasibility sets
# ---------------------------------------------------------------------------------------


class FeasibilitySets(FeasibilityRecursion[Polytope]):
    """Cached tunnel sets L̃_i and feasibility sets X̃_F(X, Nu, N2) of one system.

    X̃_F(X, Nu, N2) = K̃_Nu(X, L̃_{N2-Nu}(X)) (theorem 3.3.1) is computed as
    K̃_1(X, X̃_F(X, Nu-1, N2-1)) and memoised, so scanning horizons (algorithms 4–5, the
    persistent test) reuses every set. N1 plays no role (section 3.3.1). ``reading``
    (:class:`~rtctl.certify.feasibility.Reading`): ``"exact"`` holds the stored input u(t-1)
    (the Nu-move MPC's own feasible set, the default), ``"thesis"`` lemma 3.2.1's free held
    input composed as in fig. 3.1 (``thesis_route``: the lifted recursion of lemma 3.2.1, or
    ``"one_move"`` through the exact reading's sets, optionally the cache ``exact``). The
    recursions are those of :class:`~rtctl.certify.feasibility.FeasibilityRecursion`, shared
    with PWA systems.
    """

    kind = "LTI sets"

    def __init__(self, sys: ConstrainedSystem, *, progress: Progress | None = None, max_iter: int = MAX_ITER,
                 reading: Reading | str = Reading.EXACT, thesis_route: str = "lifted",
                 exact: FeasibilitySets | None = None):
        super().__init__(reading=reading, progress=progress, max_iter=max_iter, thesis_route=thesis_route,
                         exact=exact)
        if self.reading is Reading.EXACT or thesis_route == "one_move":
            sys._memory()
        if exact is not None and exact.sys is not sys:
            raise ModelError("the exact-reading cache belongs to another system")
        self.sys = sys

    def _exact_companion(self) -> FeasibilitySets:
        return FeasibilitySets(self.sys, progress=self._progress, max_iter=self.max_iter)

    def _state_set(self) -> Polytope:
        return self.sys.X.remove_redundancy()

    def _hold_dynamics(self, reading: Reading) -> HoldDynamics:
        return exact_hold_dynamics(self.sys) if reading is Reading.EXACT else free_hold_dynamics(self.sys)

    def _collect(self, pieces: list[Polytope], dim: int, *, disjoint: bool) -> Polytope:
        if not pieces:
            return Polytope.empty(dim)
        if len(pieces) != 1:
            raise ModelError(f"an LTI set recursion produced {len(pieces)} pieces (expected one polytope)")
        return pieces[0].remove_redundancy()

    def _members(self, s: Polytope) -> tuple[Polytope, ...]:
        return (s,)

    def _same(self, new: Polytope, old: Polytope, *, nested: bool) -> bool:
        return new.equals(old, CONVERGENCE_TOL)

    def _pre(self, target: Polytope) -> Polytope:
        return pre_set(self.sys, target, within=self.sys.X).remove_redundancy()

    def _describe(self, s: Polytope) -> str:
        return f"{s.n_constraints} facets"

    def _sequence(self, name, sets, converged, index, cap) -> SetSequence:
        return SetSequence(name, sets, converged, index, cap)


def feasibility_set(sys: ConstrainedSystem, Nu: int, N2: int, *, progress: Progress | None = None,
                    reading: Reading | str = Reading.EXACT) -> Polytope:
    """Robust feasibility set X̃_F(X, Nu, N2) = K̃_Nu(X, L̃_{N2-Nu}(X)) (theorem 3.3.1)."""
    return FeasibilitySets(sys, progress=progress, reading=reading).feasibility(Nu, N2)
