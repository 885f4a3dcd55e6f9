"""State-space form of the EPSAC problem (thesis theorem 2.4.2, eq. 2.35–2.37).

With the non-minimal realisation x(t+1) = A x + B u + E w, y = C x of section 2.4.1, the
EPSAC cost (2.5) with any penalty of (2.6) and its input, rate and output constraints become
the condensed QP in the absolute future inputs U = [u(t) .. u(t+Nu-1)] (eq. 2.37):

    U*(θ) = argmin_U  ½ U'ΦU + U'(Ωθ + ω)        s.t.  Ξ U ≤ f + Πθ

where the parameter θ stacks the state x(t) (which already holds the disturbance estimate
n(t) when the realisation was built with ``disturbance=True``), u(t-1) when the state does not
hold it but the problem needs it, and — when ``setpoint`` is None — the set-point w, so that
one explicit table tracks any set-point. The constant terms of the cost (θ'Ψθ + ψ'θ + c,
dropped by the thesis because they do not move U*) are kept so the optimal cost can be
reported.

EPSAC itself optimises δU = U − U_base; for its default base (u_base = hold u(t-1)) the two
problems have the same minimiser U* = U_base + δU* (theorem 2.4.2), which the tests check.

Beyond EPSAC's output constraints on y(t+N1..t+N2), ``StateConstraints`` imposes
x(t+k) ∈ X for k = k_min..N2 (eq. 2.35 with lemma 2.4.2); with k_min = 0 the feasible set is
the X_F(X, Nu, N2) = K_Nu(X, L_{N2-Nu}(X)) of theorem 3.3.1. Rows of Ξ that are identically
zero (constraints on θ alone, e.g. x(t) ∈ X or y(t+1) when the dead time is 2) are kept in
the QP — an online solver then reports infeasibility for θ outside them — and are listed in
``theta_rows`` so that the mp-QP can move them into the parameter set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rtctl.control.linear.epsac import EPSACConfig, Penalty
from rtctl.control.qp import ActiveSetQP, OSQPBackend, QPResult
from rtctl.control.models.realisation import Realisation
from rtctl.errors import ModelError


@dataclass(frozen=True)
class StateConstraints:
    """x(t+k) ∈ X = {x : H x ≤ h} for k = k_min .. N2 (eq. 2.35)."""

    H: np.ndarray
    h: np.ndarray
    k_min: int = 0

    def __post_init__(self):
        H = np.atleast_2d(np.asarray(self.H, dtype=float))
        h = np.asarray(self.h, dtype=float).ravel()
        if H.shape[0] != h.shape[0]:
            raise ModelError(f"state constraints: H has {H.shape[0]} rows but h has {h.shape[0]} entries")
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(h))):
            raise ModelError("state constraints H, h must be finite (omit unbounded directions instead)")
        if int(self.k_min) != self.k_min or self.k_min < 0:
            raise ModelError(f"state constraints k_min must be a non-negative integer, got {self.k_min}")
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)

    @classmethod
    def box(cls, lo, hi, k_min: int = 0) -> "StateConstraints":
        """Box lo ≤ x ≤ hi; infinite bounds are left out (e.g. from ``state_bounds``)."""
        lo = np.asarray(lo, dtype=float).ravel()
        hi = np.asarray(hi, dtype=float).ravel()
        if lo.shape != hi.shape:
            raise ModelError(f"state box: lo has {lo.size} entries, hi has {hi.size}")
        if np.any(lo > hi):
            raise ModelError(f"state box has lo > hi at index {int(np.flatnonzero(lo > hi)[0])}")
        n = lo.size
        rows, rhs = [], []
        for i in range(n):
            if math.isfinite(hi[i]):
                r = np.zeros(n)
                r[i] = 1.0
                rows.append(r)
                rhs.append(hi[i])
            if math.isfinite(lo[i]):
                r = np.zeros(n)
                r[i] = -1.0
                rows.append(r)
                rhs.append(-lo[i])
        H = np.array(rows) if rows else np.zeros((0, n))
        return cls(H, np.array(rhs), k_min)


@dataclass(frozen=True)
class ParamLayout:
    """Where each quantity sits in the parameter vector θ."""

    n_states: int
    names: tuple[str, ...]
    u_prev_index: int | None  # index of u(t-1) in θ (inside x, or an extra entry)
    u_prev_extra: bool  # u(t-1) is an extra entry after x (the state does not hold it)
    setpoint_index: int | None  # index of the set-point w in θ (None: fixed set-point)

    @property
    def n(self) -> int:
        return len(self.names)

    def theta(self, x, w: float | None = None, u_prev: float | None = None) -> np.ndarray:
        """Assemble θ from the state, the set-point and (if needed) u(t-1)."""
        x = np.asarray(x, dtype=float).ravel()
        if x.size != self.n_states:
            raise ModelError(f"state has {x.size} entries, the realisation has {self.n_states}")
        parts = [x]
        if self.u_prev_extra:
            if u_prev is None:
                raise ModelError("this problem needs u(t-1) as a parameter: pass u_prev")
            parts.append([float(u_prev)])
        if self.setpoint_index is not None:
            if w is None:
                raise ModelError("the set-point is a parameter of this problem: pass w")
            parts.append([float(w)])
        elif w is not None:
            raise ModelError("the set-point is fixed in this problem; do not pass w")
        return np.concatenate(parts)


@dataclass(frozen=True)
class CondensedQP:
    """min ½U'ΦU + U'(Ωθ + ω) + θ'Ψθ + ψ'θ + c  s.t.  ΞU ≤ f + Πθ   (eq. 2.37)."""

    Phi: np.ndarray
    Omega: np.ndarray
    omega: np.ndarray
    Psi: np.ndarray
    psi: np.ndarray
    c: float
    Xi: np.ndarray
    f: np.ndarray
    Pi: np.ndarray
    row_labels: tuple[str, ...]
    layout: ParamLayout
    Nu: int
    # prediction of the outputs y(t+N1..t+N2) = Yth θ + Gss U (for checks and plots)
    Yth: np.ndarray = field(repr=False, default=None)
    Gss: np.ndarray = field(repr=False, default=None)

    @property
    def n_params(self) -> int:
        return self.layout.n

    @property
    def theta_rows(self) -> np.ndarray:
        """Indices of constraint rows that do not involve U (pure parameter constraints)."""
        return np.flatnonzero(np.all(self.Xi == 0.0, axis=1))

    def qp_at(self, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(H, q, M, N) of the QP for one parameter value: min ½U'HU + q'U s.t. MU ≤ N."""
        th = self._check_theta(theta)
        return self.Phi, self.Omega @ th + self.omega, self.Xi, self.f + self.Pi @ th

    def cost(self, U, theta) -> float:
        """The full cost V(U, θ) of eq. 2.5 (constant terms included)."""
        U = np.asarray(U, dtype=float).ravel()
        th = self._check_theta(theta)
        return float(0.5 * U @ self.Phi @ U + U @ (self.Omega @ th + self.omega) + th @ self.Psi @ th + self.psi @ th + self.c)

    def solve(self, theta, solver: OSQPBackend | ActiveSetQP | None = None) -> QPResult:
        """Solve the QP at θ (OSQP by default). Not real-time safe unless a solver is passed."""
        solver = OSQPBackend() if solver is None else solver
        H, q, M, N = self.qp_at(theta)
        return solver.solve(H, q, M, N)

    def _check_theta(self, theta) -> np.ndarray:
        th = np.asarray(theta, dtype=float).ravel()
        if th.size != self.layout.n:
            raise ModelError(f"θ has {th.size} entries, this problem has {self.layout.n} ({', '.join(self.layout.names)})")
        return th


def prediction_matrices(real: Realisation, N2: int, Nu: int) -> tuple[np.ndarray, np.ndarray]:
    """x(t+k) = Px[k] x(t) + Pu[k] U for k = 0..N2 (eq. 2.36, inputs held after Nu, w = 0).

    Returns Px of shape (N2+1, n, n) and Pu of shape (N2+1, n, Nu*m).
    """
    A, B = real.A, real.B
    n, m = B.shape
    Px = np.zeros((N2 + 1, n, n))
    Pu = np.zeros((N2 + 1, n, Nu * m))
    Px[0] = np.eye(n)
    for k in range(1, N2 + 1):
        Px[k] = A @ Px[k - 1]
        j = min(k - 1, Nu - 1)  # u(t+k-1) = U_j (held after the control horizon)
        Pu[k] = A @ Pu[k - 1]
        Pu[k][:, j * m : (j + 1) * m] += B
    return Px, Pu


def condense(
    real: Realisation,
    config: EPSACConfig,
    *,
    setpoint: float | None = 0.0,
    state_constraints: StateConstraints | None = None,
) -> CondensedQP:
    """Build the condensed QP (2.37) of the EPSAC problem ``config`` on realisation ``real``.

    ``setpoint``: a fixed set-point w (0 = the regulation problem 3.1.2), or None to make w
    the last entry of θ. The reference trajectory is r(t+k) = α^k y(t) + (1-α^k) w with
    y(t) = C x(t) (EPSAC's filter, ``config.ref_alpha``). The EPSAC penalty δu uses EPSAC's
    default base input, u_base = hold u(t-1).
    """
    if real.n_inputs != 1 or real.C.shape[0] != 1:
        raise ModelError("condense() handles SISO realisations (EPSAC is SISO here)")
    if setpoint is not None and not math.isfinite(setpoint):
        raise ModelError(f"setpoint must be finite or None (parameter), got {setpoint}")
    hz = config.horizons
    N1, N2, Nu = hz.N1, hz.N2, hz.Nu
    n = real.n_states
    cons = config.constraints
    lam = config.lam
    needs_u_prev = (
        config.penalty in (Penalty.DELTA_U, Penalty.INCREMENT) or cons.du_min is not None or cons.du_max is not None
    )
    names = list(real.state_names())
    if "u" in real.blocks:
        u_prev_index: int | None = range(n)[real.blocks["u"]][0]
        u_prev_extra = False
    elif needs_u_prev:
        u_prev_index = len(names)
        u_prev_extra = True
        names.append("u(t-1)")
    else:
        u_prev_index, u_prev_extra = None, False
    setpoint_index = None
    if setpoint is None:
        setpoint_index = len(names)
        names.append("w")
    layout = ParamLayout(n, tuple(names), u_prev_index, u_prev_extra, setpoint_index)
    p = layout.n

    # θ-selectors: x = Sx θ, u(t-1) = Lu θ, w = Lw θ + w0
    Sx = np.zeros((n, p))
    Sx[:, :n] = np.eye(n)
    Lu = np.zeros(p)
    if u_prev_index is not None:
        Lu[u_prev_index] = 1.0
    Lw = np.zeros(p)
    w0 = 0.0
    if setpoint_index is not None:
        Lw[setpoint_index] = 1.0
    else:
        w0 = float(setpoint)

    Px, Pu = prediction_matrices(real, N2, Nu)
    Cm = real.C
    ks = np.arange(N1, N2 + 1)
    Yth = np.vstack([Cm @ Px[k] @ Sx for k in ks])  # (n_pred, p)
    Gss = np.vstack([Cm @ Pu[k] for k in ks])  # (n_pred, Nu)
    # reference r = Rth θ + r0
    alpha = config.ref_alpha
    ak = alpha ** ks.astype(float)
    y_now = (Cm @ Sx).ravel()
    Rth = np.outer(ak, y_now) + np.outer(1.0 - ak, Lw)
    r0 = (1.0 - ak) * w0
    # tracking error e = r - y = (Rth - Yth) θ + r0 - Gss U
    Eth = Rth - Yth
    Phi = 2.0 * Gss.T @ Gss
    Omega = -2.0 * Gss.T @ Eth
    omega = -2.0 * Gss.T @ r0
    Psi = Eth.T @ Eth
    psi = 2.0 * Eth.T @ r0
    c = float(r0 @ r0)
    Dm = np.eye(Nu) - np.eye(Nu, k=-1)  # ΔU = Dm U - e1 u(t-1)
    e1 = np.zeros(Nu)
    e1[0] = 1.0
    ones = np.ones(Nu)
    if config.penalty is Penalty.U:
        Phi = Phi + 2.0 * lam * np.eye(Nu)
    elif config.penalty is Penalty.DELTA_U:  # λ |U - 1 u(t-1)|²
        Phi = Phi + 2.0 * lam * np.eye(Nu)
        Omega = Omega - 2.0 * lam * np.outer(ones, Lu)
        Psi = Psi + lam * Nu * np.outer(Lu, Lu)
    elif config.penalty is Penalty.INCREMENT:  # λ |Dm U - e1 u(t-1)|²
        Phi = Phi + 2.0 * lam * Dm.T @ Dm
        Omega = Omega - 2.0 * lam * np.outer(Dm.T @ e1, Lu)
        Psi = Psi + lam * np.outer(Lu, Lu)
    if np.linalg.matrix_rank(Phi) < Nu:
        raise ModelError(
            f"the condensed Hessian Φ is singular (rank {np.linalg.matrix_rank(Phi)} < Nu = {Nu}): "
            "increase N2, decrease Nu or add a control penalty lam > 0"
        )

    rows_Xi: list[np.ndarray] = []
    rows_f: list[np.ndarray] = []
    rows_Pi: list[np.ndarray] = []
    labels: list[str] = []

    def add(Xi_b, f_b, Pi_b, lab):
        rows_Xi.append(np.atleast_2d(Xi_b))
        rows_f.append(np.atleast_1d(f_b).astype(float))
        rows_Pi.append(np.atleast_2d(Pi_b))
        labels.extend(lab)

    eye = np.eye(Nu)
    zP = np.zeros((Nu, p))
    if cons.u_max is not None:
        add(eye, np.full(Nu, cons.u_max), zP, [f"u_max[{j}]" for j in range(Nu)])
    if cons.u_min is not None:
        add(-eye, np.full(Nu, -cons.u_min), zP, [f"u_min[{j}]" for j in range(Nu)])
    E1L = np.outer(e1, Lu)
    if cons.du_max is not None:
        add(Dm, np.full(Nu, cons.du_max), E1L, [f"du_max[{j}]" for j in range(Nu)])
    if cons.du_min is not None:
        add(-Dm, np.full(Nu, -cons.du_min), -E1L, [f"du_min[{j}]" for j in range(Nu)])
    if cons.y_max is not None:
        add(Gss, np.full(len(ks), cons.y_max), -Yth, [f"y_max[k={k}]" for k in ks])
    if cons.y_min is not None:
        add(-Gss, np.full(len(ks), -cons.y_min), Yth, [f"y_min[k={k}]" for k in ks])
    if state_constraints is not None:
        sc = state_constraints
        if sc.H.shape[1] != n:
            raise ModelError(f"state constraints have {sc.H.shape[1]} columns, the state has {n} entries")
        for k in range(sc.k_min, N2 + 1):
            add(sc.H @ Pu[k], sc.h, -sc.H @ Px[k] @ Sx, [f"x[k={k}] row {i}" for i in range(sc.H.shape[0])])
    if rows_Xi:
        Xi = np.vstack(rows_Xi)
        f = np.concatenate(rows_f)
        Pi = np.vstack(rows_Pi)
    else:
        Xi, f, Pi = np.zeros((0, Nu)), np.zeros(0), np.zeros((0, p))
    Xi = np.where(np.abs(Xi) < 1e-14 * max(1.0, np.abs(Xi).max(initial=0.0)), 0.0, Xi)
    return CondensedQP(
        Phi=Phi, Omega=Omega, omega=omega, Psi=Psi, psi=psi, c=c, Xi=Xi, f=f, Pi=Pi,
        row_labels=tuple(labels), layout=layout, Nu=Nu, Yth=Yth, Gss=Gss,
    )
