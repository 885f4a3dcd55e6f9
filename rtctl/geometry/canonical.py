"""Canonical description of a polytope: affine hull, implicit equalities, relative Chebyshev
ball, boundedness (:class:`Canon`), its generators (:class:`VRep`), and uniform sampling in
the affine hull (hit-and-run)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import QhullError

from rtctl.errors import SolverError
from rtctl.geometry.lp import chebyshev_lp, implicit_rows
from rtctl.geometry.representation import (
    cdd_h_to_v,
    hrep_to_vrep_bounded,
    hrep_to_vrep_preconditioned,
    is_bounded_fulldim,
)
from rtctl.geometry.rows import affine_param, readonly

__all__ = ["Canon", "VRep", "compute_canon", "compute_vrep", "hit_and_run"]


@dataclass(frozen=True)
class Canon:
    """Affine hull x0 + N z and the inequalities Az z <= bz that are strict somewhere."""

    empty: bool
    x0: np.ndarray | None = None
    N: np.ndarray | None = None  # n x k, orthonormal
    W: np.ndarray | None = None  # n x (n-k), orthonormal complement (equality normals)
    Az: np.ndarray | None = None
    bz: np.ndarray | None = None
    centre: np.ndarray | None = None  # relative Chebyshev centre (z coordinates), None: not computed
    radius: float | None = None  # relative Chebyshev radius, None: not computed
    bounded: bool = True
    rows: np.ndarray | None = None  # row of the polytope's A that each row of Az comes from

    @property
    def k(self) -> int:
        return -1 if self.empty else self.N.shape[1]


@dataclass(frozen=True)
class VRep:
    vertices: np.ndarray
    rays: np.ndarray
    lines: np.ndarray
    keep: np.ndarray | None = None  # irredundant rows of canon.Az, when known

    def __post_init__(self):
        for name in ("vertices", "rays", "lines"):
            object.__setattr__(self, name, readonly(getattr(self, name)))



def compute_canon(A, b, Ae, be, tol, ball=None) -> Canon:
    """Affine hull, implicit equalities, relative Chebyshev ball and boundedness.

    ``ball``: the ambient Chebyshev ball of {A x <= b}, when known and Ae is empty.
    """
    n = A.shape[1]
    if len(Ae):
        ball = None
    idx = np.arange(len(A))
    while True:
        par = affine_param(Ae, be, n, tol)
        if par is None:
            return Canon(empty=True)
        x0, N, W = par
        k = N.shape[1]
        Az = A @ N
        bz = b - A @ x0
        norms = np.linalg.norm(Az, axis=1)
        const = norms <= 1e-10
        if np.any(bz[const] < -tol):
            return Canon(empty=True)
        live = ~const
        Az, bz = Az[live] / norms[live, None], bz[live] / norms[live]
        A_live, b_live, idx = A[live], b[live], idx[live]
        if k == 0:
            return Canon(False, x0, N, W, Az, bz, np.zeros(0), 0.0, True, idx)
        if ball is not None and len(Az) == len(A):
            centre, r = ball
        else:
            centre, r = chebyshev_lp(Az, bz)
        ball = None
        if r < -tol or centre is None:
            return Canon(empty=True)
        if r > tol:
            bounded = r < np.inf and is_bounded_fulldim(Az, tol)
            return Canon(False, x0, N, W, Az, bz, centre, r, bounded, idx)
        imp = implicit_rows(Az, bz, tol)
        if len(imp) == 0:  # thin but strictly feasible everywhere: keep as full-dimensional
            bounded = is_bounded_fulldim(Az, tol)
            return Canon(False, x0, N, W, Az, bz, centre, max(r, 0.0), bounded, idx)
        rest = np.setdiff1d(np.arange(len(bz)), imp)
        Ae = np.vstack([Ae, A_live[imp]])
        be = np.r_[be, b_live[imp]]
        A, b, idx = A_live[rest], b_live[rest], idx[rest]


def compute_vrep(c: Canon, centre: np.ndarray | None, n: int, tol: float) -> VRep:
    if c.empty:
        return VRep(np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, n)), np.zeros(0, dtype=int))
    k = c.k
    if k == 0:
        return VRep(c.x0[None, :].copy(), np.zeros((0, n)), np.zeros((0, n)), np.zeros(0, dtype=int))
    if c.bounded:
        try:
            Vz, keep = hrep_to_vrep_bounded(c.Az, c.bz, centre, tol)
        except (QhullError, SolverError):
            try:
                Vz, keep = hrep_to_vrep_preconditioned(c.Az, c.bz, tol)
            except (QhullError, SolverError):
                Vz, keep = cdd_h_to_v(c.Az, c.bz, tol)[0], None
        return VRep(c.x0 + Vz @ c.N.T, np.zeros((0, n)), np.zeros((0, n)), keep)
    Vz, Rz, Lz = cdd_h_to_v(c.Az, c.bz, tol)
    R = Rz @ c.N.T
    L = Lz @ c.N.T
    return VRep(c.x0 + Vz @ c.N.T, R, L, None)



def hit_and_run(c: Canon, centre: np.ndarray, n_points: int, rng: np.random.Generator, thin: int | None) -> np.ndarray:
    k = c.k
    thin = int(thin) if thin is not None else max(5, 2 * k)
    burn = 20 * k + 50
    z = np.array(centre, dtype=float)
    Az, bz = c.Az, c.bz
    out = np.empty((n_points, k))
    total = burn + n_points * thin
    got = 0
    for it in range(total):
        u = rng.normal(size=k)
        u /= np.linalg.norm(u)
        au = Az @ u
        slack = np.maximum(bz - Az @ z, 0.0)
        with np.errstate(divide="ignore"):
            t = slack / au
        tmax = np.min(t[au > 1e-14], initial=np.inf)
        tmin = np.max(t[au < -1e-14], initial=-np.inf)
        if not (np.isfinite(tmax) and np.isfinite(tmin)):
            raise SolverError("hit-and-run met an unbounded direction")
        z = z + rng.uniform(tmin, tmax) * u
        if it >= burn and (it - burn) % thin == thin - 1:
            out[got] = z
            got += 1
    return c.x0 + out[:got] @ c.N.T
