"""Piecewise-affine systems (thesis eq. 5.9): modes, regions, the global constraints.

A PWA system x(t+1) = A_i x + B_i u + f_i, y = C_i x + g_i, M_xi x + M_ui u <= M_i if
[x; u] ∈ χ_i is a :class:`PWASystem` of :class:`PWAMode` objects with x ∈ X, u ∈ U. Mode
regions live in the state-input space R^(n+m); a pair belongs to the first mode (in order)
whose region contains it, so closed regions sharing a boundary are fine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import PolytopeUnion

__all__ = ["PWAMode", "PWASystem", "as_union", "full_dimensional", "lift_input", "lift_state"]


@dataclass(frozen=True)
class PWAMode:
    """One mode of (5.9): dynamics, output map, region χ_i ⊂ R^(n+m) and mode constraints.

    ``constraints`` (the rows M_xi x + M_ui u <= M_i of (5.9c)) is a polytope in R^(n+m) or
    None (no mode-specific constraints).
    """

    A: np.ndarray
    B: np.ndarray
    f: np.ndarray
    C: np.ndarray
    g: np.ndarray
    region: Polytope
    constraints: Polytope | None = None
    name: str = ""

    def __post_init__(self):
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        if A.shape[0] != A.shape[1]:
            raise ModelError(f"mode {self.name!r}: A must be square, got {A.shape}")
        n = A.shape[0]
        B = np.asarray(self.B, dtype=float).reshape(n, -1)
        m = B.shape[1]
        f = np.asarray(self.f, dtype=float).ravel()
        C = np.atleast_2d(np.asarray(self.C, dtype=float))
        g = np.asarray(self.g, dtype=float).ravel()
        if f.shape != (n,):
            raise ModelError(f"mode {self.name!r}: f must have {n} entries, got {f.shape}")
        if C.shape[1] != n or g.shape != (C.shape[0],):
            raise ModelError(f"mode {self.name!r}: C must be (p, {n}) and g (p,), got {C.shape}, {g.shape}")
        for k, v in (("A", A), ("B", B), ("f", f), ("C", C), ("g", g)):
            if not np.all(np.isfinite(v)):
                raise ModelError(f"mode {self.name!r}: {k} must be finite")
        if not isinstance(self.region, Polytope) or self.region.dim != n + m:
            raise ModelError(f"mode {self.name!r}: region χ must be a Polytope in R^{n + m} (state-input space)")
        if self.constraints is not None and (
            not isinstance(self.constraints, Polytope) or self.constraints.dim != n + m
        ):
            raise ModelError(f"mode {self.name!r}: constraints must be a Polytope in R^{n + m}")
        for k, v in (("A", A), ("B", B), ("f", f), ("C", C), ("g", g)):
            object.__setattr__(self, k, v)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    def __call__(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x @ self.A.T + u @ self.B.T + self.f


@dataclass(frozen=True)
class PWASystem:
    """A PWA system (5.9) with global constraints x ∈ X, u ∈ U.

    ``u_memory`` (m, n) selects u(t-1) from the state, as the non-minimal input-output state
    [y(t), y(t-1), .., u(t-1), ..] does; tunnel and feasibility sets need it.
    """

    modes: tuple[PWAMode, ...]
    X: Polytope
    U: Polytope
    u_memory: np.ndarray | None = None
    state_names: tuple[str, ...] = ()
    kind: str = ""
    _domains: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self):
        modes = tuple(self.modes)
        if not modes:
            raise ModelError("a PWA system needs at least one mode")
        n, m = modes[0].n, modes[0].m
        for md in modes:
            if (md.n, md.m) != (n, m):
                raise ModelError(f"mode {md.name!r} has (n, m) = ({md.n}, {md.m}), expected ({n}, {m})")
        if not isinstance(self.X, Polytope) or self.X.dim != n:
            raise ModelError(f"X must be a Polytope in R^{n}")
        if not isinstance(self.U, Polytope) or self.U.dim != m:
            raise ModelError(f"U must be a Polytope in R^{m}")
        object.__setattr__(self, "modes", modes)
        if self.u_memory is not None:
            S = np.asarray(self.u_memory, dtype=float).reshape(m, n)
            for md in modes:
                resid = max(np.abs(S @ md.A).max(), np.abs(S @ md.B - np.eye(m)).max(), np.abs(S @ md.f).max())
                if resid > 1e-12:
                    raise ModelError(
                        f"u_memory must select u(t-1) from the state in every mode (S A_i = 0, S B_i = I, "
                        f"S f_i = 0); mode {md.name!r} has residual {resid:.3g}"
                    )
            object.__setattr__(self, "u_memory", S)
        names = tuple(self.state_names)
        if names and len(names) != n:
            raise ModelError(f"state_names has {len(names)} entries, the state has {n}")
        object.__setattr__(self, "state_names", names)
        for i in range(len(modes)):
            for j in range(i):
                I = modes[i].region & modes[j].region
                if full_dimensional(I):
                    raise ModelError(
                        f"mode regions {modes[j].name or j!r} and {modes[i].name or i!r} overlap in a full-dimensional "
                        "set: the regions χ_i of a PWA system must partition the state-input space"
                    )
        UxU = lift_input(self.U, n)
        doms = []
        for md in modes:
            D = md.region & UxU
            if md.constraints is not None:
                D = D & md.constraints
            doms.append(D)
        object.__setattr__(self, "_domains", tuple(doms))

    @property
    def n(self) -> int:
        return self.modes[0].n

    @property
    def m(self) -> int:
        return self.modes[0].m

    def domain(self, i: int) -> Polytope:
        """D_i = χ_i ∩ mode constraints ∩ (R^n × U) in the state-input space."""
        return self._domains[i]

    def mode_of(self, x: np.ndarray, u: np.ndarray, tol: float = 1e-9) -> np.ndarray | int:
        """Index of the first mode whose region χ_i contains (x, u); -1 where none does."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        Uu = np.atleast_2d(np.asarray(u, dtype=float)).reshape(len(X), -1)
        Z = np.hstack([X, Uu])
        idx = np.full(len(Z), -1, dtype=int)
        for i, md in enumerate(self.modes):
            todo = idx < 0
            if not todo.any():
                break
            hit = md.region.contains(Z[todo], tol)
            idx[np.flatnonzero(todo)[hit]] = i
        return int(idx[0]) if np.ndim(x) == 1 else idx

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x(t+1) = f_PWA(x, u) (rows of x, u are independent samples)."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        Uu = np.atleast_2d(np.asarray(u, dtype=float)).reshape(len(X), -1)
        idx = np.atleast_1d(self.mode_of(X, Uu))
        if np.any(idx < 0):
            j = int(np.flatnonzero(idx < 0)[0])
            raise ModelError(f"state-input pair {np.r_[X[j], Uu[j]].tolist()} lies in no mode region")
        out = np.empty_like(X)
        for i in np.unique(idx):
            sel = idx == i
            out[sel] = self.modes[i](X[sel], Uu[sel])
        return out[0] if np.ndim(x) == 1 else out

    def output(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """y = C_i x + g_i with the mode of (x, u)."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        Uu = np.atleast_2d(np.asarray(u, dtype=float)).reshape(len(X), -1)
        idx = np.atleast_1d(self.mode_of(X, Uu))
        if np.any(idx < 0):
            raise ModelError("state-input pair lies in no mode region")
        Y = np.stack([X[j] @ self.modes[i].C.T + self.modes[i].g for j, i in enumerate(idx)])
        return Y[0] if np.ndim(x) == 1 else Y

    def _memory(self) -> np.ndarray:
        if self.u_memory is None:
            raise ModelError(
                "tunnel and feasibility sets hold the last applied input, so the state must store u(t-1): "
                "give u_memory"
            )
        return self.u_memory


def lift_input(U: Polytope, n: int) -> Polytope:
    """R^n × U."""
    m = U.dim
    return Polytope(np.hstack([np.zeros((len(U.b), n)), U.A]), U.b,
                    np.hstack([np.zeros((len(U.be), n)), U.Ae]).reshape(-1, n + m), U.be)


def lift_state(P: Polytope, m: int) -> Polytope:
    """P × R^m."""
    n = P.dim
    return Polytope(np.hstack([P.A, np.zeros((len(P.b), m))]), P.b,
                    np.hstack([P.Ae, np.zeros((len(P.be), m))]).reshape(-1, n + m), P.be)


def as_union(S: Polytope | PolytopeUnion, n: int) -> PolytopeUnion:
    if isinstance(S, PolytopeUnion):
        if S.dim != n:
            raise ModelError(f"set must live in R^{n}, got R^{S.dim}")
        return S
    if isinstance(S, Polytope):
        if S.dim != n:
            raise ModelError(f"set must live in R^{n}, got R^{S.dim}")
        return PolytopeUnion([S], dim=n)
    raise ModelError(f"expected a Polytope or PolytopeUnion, got {type(S).__name__}")


def full_dimensional(P: Polytope, r_min: float = 1e-9) -> bool:
    if P.is_empty() or not P.is_full_dimensional():
        return False
    return P.chebyshev_ball()[1] > r_min

