"""Piecewise-affine systems: feasibility sets, persistent test and explicit PWA MPC.

Thesis section 5.4. A PWA system (5.9)

    x(t+1) = A_i x(t) + B_i u(t) + f_i,   y(t) = C_i x(t) + g_i,
    M_xi x(t) + M_ui u(t) <= M_i,          if [x(t); u(t)] ∈ χ_i,   i ∈ I

is a :class:`PWASystem` of :class:`PWAMode` objects, with the global constraints x ∈ X,
u ∈ U. Mode regions χ_i live in the state-input space R^(n+m); a state-input pair belongs to
the first mode (in order) whose region contains it, so closed regions that share a boundary
are fine.

Sets (definition 5.4.1, corollary 5.4.1; :mod:`rtctl.certify.pwa_sets`) are :class:`~rtctl.geometry.union.PolytopeUnion`
objects, computed mode by mode and piece by piece:

* pre set Q^PWA(T) = ∪_i ∪_j proj_x {(x, u) ∈ χ_i, mode constraints, u ∈ U :
  A_i x + B_i u + f_i ∈ T_j} (5.11);
* reach set of mode i, R_i(S) = {A_i x + B_i u + f_i : (x, u) ∈ χ_i ∩ (S × U), mode
  constraints} (the left side of (5.13); the thesis prints A_i((χ_i ∩ X_F) ⊕ B_i U ⊕ f_i),
  which applies A_i to the input and offset terms too — we use the map itself);
* controllable sets K_i^PWA(X, T) by algorithm 1 with Q^PWA, tunnel sets L_i^PWA(X) and
  X_F^PWA(X, Nu, N2) = K_Nu^PWA(X, L_{N2-Nu}^PWA(X)) (5.12).

The tunnel set follows the convention of :mod:`rtctl.certify.sets`: the state stores the last
applied input u(t-1) = S x (``u_memory``) and L_i holds it, so X_F^PWA(X, Nu, N2) is exactly
the feasible set of problem (5.10) with Nu free moves, the last held to N2, and x(t..t+N2) ∈ X;
X_F^PWA(X, 0, N) = L_N^PWA(X) (remark 5.4.2).

Persistent feasibility (corollary 5.4.2, eq. 5.13): for every mode i,
R_i(X_F^PWA(X, Nu, N2)) ∩ X_F^PWA(X, Nu-1, N2-1) ⊆ X_F^PWA(X, Nu, N2).

Explicit PWA MPC (algorithm 7). What is implemented is *mode-sequence enumeration*, not the
dynamic programming recursion of [86] (Borrelli, Baotić, Bemporad, Morari 2005):

1. enumerate, depth first, the mode sequences σ = (σ_0 .. σ_{N2-1}) for which the set of
   (x, U) with every predicted state-input pair [x(t+k); u(t+k)] ∈ χ_{σ_k}, the mode
   constraints, x(t+k) ∈ X (k = 0..N2) and u ∈ U is full-dimensional (prefixes that are
   already infeasible are pruned with one LP each);
2. for each sequence solve one mp-QP (theorem 2.4.3, :func:`rtctl.control.mpqp.solve_mpqp`)
   in θ = x(t) for the cost of (5.10) along that sequence, with the region constraints;
3. merge: where critical regions of different sequences overlap, the optimum is the one of
   least cost. The cost difference of two candidates is a quadratic function of x, so the
   exact partition has quadric boundaries in general. Overlaps are resolved exactly where the
   difference is affine (one hyperplane split) or of one sign on the overlap (exact min/max of
   the quadratic over the polytope by face enumeration); elsewhere the overlap is split along
   tangent planes of the quadric {ΔJ = 0} up to ``resolve_depth`` times. Pieces still
   undecided after that keep all their candidates: the table evaluates their costs online and
   applies the cheapest, which is exact (this is how [86] stores multiple laws per region).

The DP of [86] goes backwards over the *control* horizon and its cost-to-go needs a free move
at every stage; with Nu < N2 (held input) the tail is not an independent optimal control
problem, and for Nu = 1 the DP has a single stage whose cost-to-go is exactly the
enumeration over the held-input tail done here. Both give the same optimal law; the
enumeration is simply explicit about the sequences.

The invariant subset O^PWA(X_F^PWA) of corollary 5.4.3 is algorithm 6
(:func:`rtctl.certify.recursive.invariant_subset`) on the closed loop of the explicit law;
pieces with several candidate laws must stay in the set under all of them (sound, possibly
conservative).

This module is the public face of the PWA layer; the code is in one module per idea:
:mod:`~rtctl.certify.pwa_system` (the system), :mod:`~rtctl.certify.pwa_sets` (pre/reach
sets, tunnel and feasibility sets on the recursions shared with LTI systems),
:mod:`~rtctl.certify.pwa_persistent` (the persistent test (5.13)) and
:mod:`~rtctl.certify.pwa_mpc` (explicit PWA MPC and its invariant subset).
"""

from rtctl.certify.pwa_mpc import (
    ExplicitPWAController,
    PWACandidate,
    PWACell,
    PWAMPCConfig,
    enumerate_mode_sequences,
    explicit_pwa_mpc,
    pwa_invariant_subset,
    sequence_qp,
)
from rtctl.certify.pwa_persistent import PWACertificate, PWACounterexample, persistent_feasibility
from rtctl.certify.pwa_sets import (
    MAX_ITER,
    PWAFeasibilitySets,
    UnionSequence,
    controllable_sets,
    disjoint_pieces,
    pre_set,
    reach_set,
    reach_sets_by_mode,
    simplify,
)
from rtctl.certify.pwa_system import PWAMode, PWASystem

__all__ = [
    "MAX_ITER",
    "ExplicitPWAController",
    "PWACandidate",
    "PWACell",
    "PWACertificate",
    "PWACounterexample",
    "PWAFeasibilitySets",
    "PWAMPCConfig",
    "PWAMode",
    "PWASystem",
    "UnionSequence",
    "controllable_sets",
    "disjoint_pieces",
    "enumerate_mode_sequences",
    "explicit_pwa_mpc",
    "pre_set",
    "pwa_invariant_subset",
    "persistent_feasibility",
    "reach_set",
    "reach_sets_by_mode",
    "sequence_qp",
    "simplify",
]
