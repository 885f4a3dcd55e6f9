"""Diophantine analysis of multivariable EPSAC (thesis section 2.3, eq. 2.23-2.24).

MIMO (model AD y = B u + C e, eq. 2.23–2.24, ``MIMOIOModel``, delay in B): the same recursion
with polynomial matrices, in the left form I = E_k AD + q^-k F_k, E_k C = Ē_k + q^-k F̄_k,
E_k B = G_k Δ + q^-(k+1) H_k, giving y(t+k|t) = G_k Δu(t+k|t) + F_k y(t) + H_k u(t-1) + F̄_k e(t)
with C e(t) = AD y(t) - B u(t); see :func:`mimo_predictor` and :func:`mimo_closed_loop`.

Polynomial matrices are 3-D arrays (degree+1, rows, cols), :mod:`rtctl.control.models.polynomial_matrix`.
Offline analysis (allocates), except ``MIMOPolynomialController.step``, which is real-time safe.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rtctl.control.linear.diophantine import _check_k, _gain_rows, penalty_matrices
from rtctl.control.linear.epsac import EPSACConfig, Horizons
from rtctl.control.models.iomodel import MIMOIOModel
from rtctl.control.models.polynomial import DELTA, mul, roots_in_z, shift
from rtctl.control.models.polynomial_matrix import pm_add, pm_adjugate, pm_det, pm_mul, pm_scale, pm_shift
from rtctl.errors import ModelError


@dataclass(frozen=True)
class MIMODiophantine:
    """The matrix Diophantine identities for one k (left form).

    I = E_k AD + q^-k F_k;  E_k C = Ē_k + q^-k F̄_k;  E_k B = G_k Δ + q^-(k+1) H_k.
    deg E_k = deg Ē_k = k - 1, deg G_k = k (G_k[i] = step response of AD^-1 B at lag i).
    """

    k: int
    E: np.ndarray
    F: np.ndarray
    Fbar: np.ndarray
    G: np.ndarray
    H: np.ndarray


def mimo_diophantine(model: MIMOIOModel, k: int) -> MIMODiophantine:
    """E_k, F_k, F̄_k, G_k, H_k of the MIMO predictor (the matrix version of eq. 2.10/2.14)."""
    k = _check_k(k)
    ny = model.ny
    AD, B, C = model.AD, model.B, model.C
    E = np.zeros((k, ny, ny))
    E[0] = np.eye(ny)
    for m in range(1, k):  # E AD ≡ I mod q^-k  ->  E_m = -Σ_{j>=1} E_{m-j} AD_j
        acc = np.zeros((ny, ny))
        for j in range(1, min(m, model.na) + 1):
            acc -= E[m - j] @ AD[j]
        E[m] = acc
    EA = pm_mul(E, AD)
    rest = pm_add(np.eye(ny)[None], -EA)
    if np.abs(rest[:k]).max(initial=0.0) > 1e-9 * (1 + np.abs(EA).max()):
        raise ModelError("matrix Diophantine recursion failed (AD[0] must be I)")
    F = rest[k:] if rest.shape[0] > k else np.zeros((1, ny, ny))
    EC = pm_mul(E, C)
    Fbar = EC[k:] if EC.shape[0] > k else np.zeros((1, ny, ny))
    EB = pm_mul(E, B)
    Gk = np.cumsum(_pad_pm(EB, k + 1)[: k + 1], axis=0)  # first k+1 coefficients of E_k B / Δ
    rem = pm_add(EB, -_delta_right(Gk))
    if np.abs(rem[: k + 1]).max(initial=0.0) > 1e-9 * (1 + np.abs(EB).max()):
        raise ModelError("matrix Diophantine split of E_k B failed")
    H = rem[k + 1 :] if rem.shape[0] > k + 1 else np.zeros((1,) + B.shape[1:])
    return MIMODiophantine(k, E, F, Fbar, Gk, H)


def _pad_pm(P: np.ndarray, n: int) -> np.ndarray:
    if P.shape[0] >= n:
        return P
    return np.concatenate([P, np.zeros((n - P.shape[0],) + P.shape[1:])])


def _delta_right(G: np.ndarray) -> np.ndarray:
    """G Δ = G - q^-1 G."""
    return pm_add(G, -pm_shift(G, 1))


@dataclass(frozen=True)
class MIMOPredictor:
    """y(t+k|t) = G_k Δu(t+k|t) + F_k y(t) + H_k u(t-1) + F̄_k e(t), k = 1..N2."""

    model: MIMOIOModel
    N2: int
    terms: tuple  # MIMODiophantine for k = 1..N2

    def step_matrix(self, horizons: Horizons) -> np.ndarray:
        """Effect of ΔU = [Δu(t); ..; Δu(t+Nu-1)] (inputs interleaved) on [y(t+N1); ..; y(t+N2)]."""
        ny, nu = self.model.ny, self.model.nu
        if horizons.N2 > self.N2:
            raise ModelError(f"horizon N2 = {horizons.N2} exceeds the predictor's N2 = {self.N2}")
        S = np.zeros((horizons.n_pred * ny, horizons.Nu * nu))
        for row, k in enumerate(range(horizons.N1, horizons.N2 + 1)):
            Gk = self.terms[k - 1].G
            for j in range(horizons.Nu):
                if k - j >= 0:
                    S[row * ny : (row + 1) * ny, j * nu : (j + 1) * nu] = Gk[k - j]
        return S

    def innovations(self, u_past, y_past) -> np.ndarray:
        """e(0..t) from C e = AD y - B u (from rest); ``u_past`` = u(0..t-1), ``y_past`` = y(0..t)."""
        m = self.model
        u = np.asarray(u_past, dtype=float).reshape(-1, m.nu)
        y = np.asarray(y_past, dtype=float).reshape(-1, m.ny)
        T = y.shape[0]
        u_full = np.concatenate([u, np.zeros((1, m.nu))])
        e = np.zeros((T, m.ny))
        for t in range(T):
            acc = y[t].copy()
            for i in range(1, m.na + 1):
                if t - i >= 0:
                    acc += m.AD[i] @ y[t - i]
            for i in range(1, m.nb + 1):
                if t - i >= 0:
                    acc -= m.B[i] @ u_full[t - i]
            for i in range(1, m.nc + 1):
                if t - i >= 0:
                    acc -= m.C[i] @ e[t - i]
            e[t] = acc
        return e

    def base_response(self, u_past, y_past) -> np.ndarray:
        """y_base(t+k|t), k = 1..N2 (shape (N2, ny)), input held at u(t-1), future e = 0."""
        m = self.model
        u = np.asarray(u_past, dtype=float).reshape(-1, m.nu)
        y = np.asarray(y_past, dtype=float).reshape(-1, m.ny)
        t = u.shape[0]
        e = self.innovations(u, y)

        def apply(P, sig, t_now):
            acc = np.zeros(P.shape[1])
            for i in range(P.shape[0]):
                if t_now - i >= 0:
                    acc += P[i] @ sig[t_now - i]
            return acc

        out = np.zeros((self.N2, m.ny))
        for k in range(1, self.N2 + 1):
            d = self.terms[k - 1]
            out[k - 1] = apply(d.F, y, t) + apply(d.Fbar, e, t) + (apply(d.H, u, t - 1) if t >= 1 else 0.0)
        return out


def mimo_predictor(model: MIMOIOModel, N2: int) -> MIMOPredictor:
    N2 = _check_k(N2, "N2")
    return MIMOPredictor(model, N2, tuple(mimo_diophantine(model, k) for k in range(1, N2 + 1)))


@dataclass(frozen=True)
class MIMOClosedLoop:
    """Unconstrained MIMO predictive law and its polynomial-matrix form.

    Law: Δu(t) = Γ (R - Y_base) - M u(t-1), R, Y_base stacked over k = N1..N2 (Γ is
    nu x ny·n_pred, Γ_k its blocks). With c = det C, Ĉ = adj C (so C^-1 = Ĉ/c):

        K w(t+N2) = J y(t) + I u(t),
        I = c Δ I + Σ Γ_k (c q^-1 H_k - F̄_k Ĉ B) + c q^-1 M,
        J = Σ Γ_k (c F_k + F̄_k Ĉ AD) - c Σ Γ_k α^k,
        K = c Σ_i κ_i q^-(N2-i),  κ_i = (1-α) Σ_{k>=max(i,N1)} Γ_k α^(k-i).

    ``phi_c`` = det [[AD, -B], [J, I]] (closed-loop characteristic polynomial).
    """

    model: MIMOIOModel
    config: EPSACConfig
    Gamma: np.ndarray
    M: np.ndarray
    kappa: np.ndarray  # (N2, nu, ny): κ_i, i = 1..N2
    c: np.ndarray  # det C
    K: np.ndarray
    K_setpoint: np.ndarray
    J: np.ndarray
    I: np.ndarray
    phi_c: np.ndarray
    poles: np.ndarray
    stable: bool
    predictor: MIMOPredictor = field(repr=False)

    def delta_u(self, y_base: np.ndarray, r: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """Δu(t) from stacked y_base (n_pred, ny), reference r (n_pred, ny) and u(t-1)."""
        err = (np.asarray(r, dtype=float) - np.asarray(y_base, dtype=float)).reshape(-1)
        return self.Gamma @ err - self.M @ np.asarray(u_prev, dtype=float)


def mimo_closed_loop(model: MIMOIOModel, config: EPSACConfig, *, Lambda=None) -> MIMOClosedLoop:
    """MIMO unconstrained law with penalty λ on every input (or Λ on the interleaved ΔU).

    Uses ``config.horizons``, ``penalty``/``lam`` (the same four penalties as the SISO case,
    per input channel) and ``ref_alpha`` (the same first-order trajectory per output).
    """
    if not isinstance(config, EPSACConfig):
        raise ModelError("config must be an EPSACConfig (it validates horizons, penalty and lam)")
    if not isinstance(model, MIMOIOModel):
        raise ModelError("model must be a MIMOIOModel")
    hz = config.horizons
    N1, N2 = hz.N1, hz.N2
    ny, nu = model.ny, model.nu
    alpha = config.ref_alpha
    pred = mimo_predictor(model, N2)
    S = pred.step_matrix(hz)
    Lam, P_u = penalty_matrices(config, Lambda, n_inputs=nu)
    Gam, Mmat = _gain_rows(S, Lam, P_u, nu, "mimo_closed_loop")
    c = pm_det(model.C)
    Chat = pm_adjugate(model.C)
    ChB = pm_mul(Chat, model.B)
    ChAD = pm_mul(Chat, model.AD)
    I_terms = [pm_scale(mul(c, DELTA), np.eye(nu)[None]), pm_scale(shift(c, 1), Mmat[None])]
    J_terms = []
    a_sum = np.zeros((nu, ny))
    kappa = np.zeros((N2, nu, ny))
    for row, k in enumerate(range(N1, N2 + 1)):
        Gk = Gam[:, row * ny : (row + 1) * ny]
        d = pred.terms[k - 1]
        I_terms.append(pm_mul(Gk[None], pm_add(pm_scale(shift(c, 1), d.H), -pm_mul(d.Fbar, ChB))))
        J_terms.append(pm_mul(Gk[None], pm_add(pm_scale(c, d.F), pm_mul(d.Fbar, ChAD))))
        a_sum += Gk * alpha**k
        for i in range(1, k + 1):
            kappa[i - 1] += (1.0 - alpha) * Gk * alpha ** (k - i)
    I_pm = pm_add(*I_terms)
    J_pm = pm_add(*J_terms, -pm_scale(c, a_sum[None]))
    K_pm = pm_scale(c, kappa[::-1])
    K_set = pm_scale(c, kappa.sum(axis=0)[None])
    n_big = max(model.AD.shape[0], model.B.shape[0], J_pm.shape[0], I_pm.shape[0])
    big = np.zeros((n_big, ny + nu, ny + nu))
    big[: model.AD.shape[0], :ny, :ny] = model.AD
    big[: model.B.shape[0], :ny, ny:] = -model.B
    big[: J_pm.shape[0], ny:, :ny] = J_pm
    big[: I_pm.shape[0], ny:, ny:] = I_pm
    phi = pm_det(big)
    poles = roots_in_z(phi)
    return MIMOClosedLoop(
        model=model, config=config, Gamma=Gam, M=Mmat, kappa=kappa, c=c, K=K_pm, K_setpoint=K_set, J=J_pm, I=I_pm,
        phi_c=phi, poles=poles, stable=bool(np.all(np.abs(poles) < 1.0)), predictor=pred,
    )


class MIMOPolynomialController:
    """Runs I u(t) = K w(t+N2) - J y(t) with polynomial matrices from rest (I[0] = identity).

    As in :class:`PolynomialController`, K = c Σκ_i q^-(N2-i) is applied as c·s(t) with
    s(t) = Σ κ_i w(t+i|t). ``step(y, w)``: ``w`` of shape (ny,) (set-point held over the
    horizon) or (N2, ny) (preview w(t+1..t+N2)). Real-time safe.
    """

    def __init__(self, cl: MIMOClosedLoop):
        self.cl = cl
        m = cl.model
        self.N2 = cl.config.horizons.N2
        if not np.allclose(cl.I[0], np.eye(m.nu), atol=1e-12):
            raise ModelError("I[0] must be the identity for the polynomial law")
        self._kappa_sum = cl.kappa.sum(axis=0)
        self._u = np.zeros((max(cl.I.shape[0] - 1, 1), m.nu))
        self._y = np.zeros((cl.J.shape[0], m.ny))
        self._s = np.zeros((cl.c.size, m.nu))

    def step(self, y, w) -> np.ndarray:
        cl = self.cl
        y = np.asarray(y, dtype=float).reshape(-1)
        w = np.asarray(w, dtype=float)
        self._y[1:] = self._y[:-1]
        self._y[0] = y
        if w.ndim == 1:
            s = self._kappa_sum @ w
        else:
            if w.shape[0] < self.N2:
                raise ModelError(f"set-point preview has {w.shape[0]} samples, needs N2 = {self.N2}")
            s = np.einsum("kij,kj->i", cl.kappa, w[: self.N2])
        self._s[1:] = self._s[:-1]
        self._s[0] = s
        u = cl.c @ self._s
        u -= np.einsum("kij,kj->i", cl.J, self._y[: cl.J.shape[0]])
        nI = cl.I.shape[0] - 1
        if nI:
            u -= np.einsum("kij,kj->i", cl.I[1:], self._u[:nI])
        self._u[1:] = self._u[:-1]
        self._u[0] = u
        return u.copy()

    def commit_applied(self, u) -> None:
        """Replace the input just computed by the one actually applied."""
        self._u[0] = np.asarray(u, dtype=float).reshape(-1)
