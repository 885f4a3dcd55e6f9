"""Diophantine analysis of EPSAC: predictor, closed form and closed loop (thesis section 2.3).

SISO (model y = q^-d B/A u + C/D e, eq. 2.1, ``IOModel``):

* :func:`noise_diophantine` — E_k, F_k of eq. 2.10, C/D = E_k + q^-k F_k/D.
* :func:`model_diophantine` — G_{k-d+1}, H_{k-d+1} of eq. 2.14,
  B/(AΔ) = G_{k-d+1} + q^-(k-d+1) H_{k-d+1}/(AΔ), Δ = 1 - q^-1.
* :func:`predictor` — the predictor of eq. 2.15,
  y(t+k|t) = G_{k-d+1} Δu(t+k-d|t) + H_{k-d+1}/A u(t-1) + F_k/C (y(t) - q^-d B/A u(t)),
  i.e. EPSAC's split into y_optimize (the step response convolved with the future
  increments) and y_base (past inputs with the input held at u(t-1), plus the disturbance
  prediction through C/D with future noise 0).
* :func:`closed_loop` — the closed-form EPSAC law (eq. 2.17), its polynomial form
  K r(t+N2) = J y(t) + I u(t) (eq. 2.18), T_y/r, T_y/n, φ_c (eq. 2.19–2.21) and the
  controller C_MPC = J/I (eq. 2.22), as a :class:`ClosedLoop`.

Which controller the closed form describes. EPSAC (``rtctl.control.linear.epsac``) with the default
base input u_base(t+k|t) = u(t-1) held over the horizon and no active constraint. With that
base, δu(t+j) = u(t+j) - u(t-1) = Δu(t) + ... + Δu(t+j); EPSAC's pulse/step parametrisation
of δU and the thesis's increments ΔU span the same future inputs (u free for j < Nu, held
after), so the unconstrained optimum is the same input. Every quadratic penalty of eq. 2.6
then gives a linear time-invariant law, and all four are supported (L is the Nu x Nu lower
triangular matrix of ones, so that δU = L ΔU):

==========  ============================  =============================================
penalty     γ of eq. 2.6                  cost in ΔU
==========  ============================  =============================================
none        0                             |R - Ȳ - GΔU|²
increment   λ Σ Δu(t+j)²  (the thesis's)   + λ ΔU'ΔU                     (Λ = λ I)
delta_u     λ Σ δu(t+j)²                   + λ ΔU'L'LΔU                  (Λ = λ L'L)
u           λ Σ u(t+j)²                    + λ |u(t-1)1 + LΔU|²  -> an extra term -μ u(t-1)
==========  ============================  =============================================

plus an explicit penalty matrix Λ on ΔU (``Lambda=``, e.g. the adapted diagonal penalty of
PAMPC, eq. 4.1). The penalty sums run over j = 0..Nu-1 as in EPSAC; the thesis's eq. 2.16
sums λ[Δu(t+k-N1)]² over k = N1..N2, which is the same whenever Nu <= N2 - N1 + 1. Any N1 <= N2
is allowed (the thesis takes N1 = d + 1; rows with k <= d only add constants). The
reference trajectory of EPSAC, r(t|t) = y(t), r(t+k) = α r(t+k-1) + (1-α) w(t+k), is
included: it adds -Σγ_k α^k A C to J.

Structure of the closed loop (derived in the :class:`ClosedLoop` docstring and checked by the
tests): φ_c = A·I + q^-d B·J = A·C·Ψ with Ψ = AΔ + q^-1 Σγ_k H_k + μ q^-1 A - (Σγ_k α^k) q^-d B.
The factor A is the independent model that EPSAC runs in parallel with the plant (hidden from
every input-output map; an unstable A makes EPSAC internally unstable), C the noise-filter
(observer) polynomial, Ψ the tracking dynamics; D does not enter φ_c.

The multivariable form (eq. 2.23-2.24) is :mod:`rtctl.control.linear.diophantine_mimo`.

Polynomials are arrays in q^-1 as in ``rtctl.control.models.polynomial``; polynomial matrices are
3-D arrays (degree+1, rows, cols). Everything here is offline analysis (allocates), except
``PolynomialController.step`` / ``MIMOPolynomialController.step``, which are real-time safe.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from scipy import signal as sps

from rtctl.control.linear.epsac import EPSACConfig, Horizons, Penalty
from rtctl.control.models.iomodel import IOModel
from rtctl.control.models.polynomial import DELTA, add, clean_trailing, mul, poly_div_long, roots_in_z, shift
from rtctl.errors import ModelError

__all__ = [
    "noise_diophantine",
    "model_diophantine",
    "DiophantinePredictor",
    "predictor",
    "penalty_matrices",
    "ClosedLoop",
    "closed_loop",
    "PolynomialController",
    "StateSpaceLoop",
    "state_space_closed_loop",
    "match_poles",
    "MIMODiophantine",
    "mimo_diophantine",
    "MIMOPredictor",
    "mimo_predictor",
    "MIMOClosedLoop",
    "mimo_closed_loop",
    "MIMOPolynomialController",
]


# ---------------------------------------------------------------------------------------------
# SISO Diophantine equations
# ---------------------------------------------------------------------------------------------
def _check_k(k: int, name: str = "k") -> int:
    if int(k) != k or k < 1:
        raise ModelError(f"prediction step {name} must be a positive integer, got {k}")
    return int(k)


def noise_diophantine(C, D, k: int) -> tuple[np.ndarray, np.ndarray]:
    """E_k, F_k of eq. 2.10: C/D = E_k + q^-k F_k/D.

    deg E_k = k - 1 (the first k impulse-response samples of C/D); F_k is returned with
    max(nd - 1, nc - k) + 1 coefficients (eq. 2.10's n_f). Then n(t+k|t) = F_k/D e(t)
    = F_k/C n(t) (eq. 2.11–2.13).
    """
    k = _check_k(k)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float)
    E, F = poly_div_long(C, D, k)
    nf = max(len(D) - 2, len(C) - 1 - k, 0)
    return E, _fit(F, nf + 1)


def model_diophantine(model: IOModel, k: int) -> tuple[np.ndarray, np.ndarray]:
    """G_{k-d+1}, H_{k-d+1} of eq. 2.14: B/(AΔ) = G_j + q^-j H_j/(AΔ), j = k - d + 1.

    ``B`` is the model's b1 q^-1 + ... (without the delay), d its delay. G_j holds the first j
    step-response samples of B/A (G_j[0] = 0 since B is strictly proper, so its effective
    degree is k - d, one more than the thesis's n_g = k - d - 1 counts); for j <= 0 (k < d)
    G is empty and H_j = q^-(-j) B. Then the model part of y(t+k) is
    G_j Δu(t+k-d) + H_j/A u(t-1) (eq. 2.15).
    """
    k = _check_k(k)
    j = k - model.delay + 1
    B = model.B
    if j <= 0:
        return np.zeros(0), shift(B, -j)
    G, H = poly_div_long(B, mul(model.A, DELTA), j)
    nh = max(model.na, len(B) - 1 - j, 0)
    return G, _fit(H, nh + 1)


def _fit(p: np.ndarray, n: int) -> np.ndarray:
    """Pad with zeros / cut trailing (zero) coefficients to length n."""
    p = np.asarray(p, dtype=float)
    if p.size >= n:
        return p[:n].copy()
    return np.concatenate([p, np.zeros(n - p.size)])


@dataclass(frozen=True)
class DiophantinePredictor:
    """The predictor of eq. 2.15 for k = 1..N2 (lists indexed by k - 1)."""

    model: IOModel
    N2: int
    E: tuple  # E_k (eq. 2.10)
    F: tuple  # F_k (eq. 2.10)
    G: tuple  # G_{k-d+1} (eq. 2.14)
    H: tuple  # H_{k-d+1} (eq. 2.14)

    @property
    def step_coefficients(self) -> np.ndarray:
        """s_0..s_{N2-d}: step response of B/A (the longest G polynomial, zero-padded)."""
        n = max(self.N2 - self.model.delay + 1, 1)
        return _fit(self.G[-1], n)

    def step_matrix(self, horizons: Horizons) -> np.ndarray:
        """Effect of ΔU = [Δu(t) .. Δu(t+Nu-1)] on y(t+N1..t+N2) (Δu = 0 after Nu).

        Row k, column j: the coefficient of Δu(t+j) in G_{k-d+1} Δu(t+k-d), i.e. the step
        response sample s_{k-d-j} of B/A (0 when k - d - j < 0).
        """
        if horizons.N2 > self.N2:
            raise ModelError(f"horizon N2 = {horizons.N2} exceeds the predictor's N2 = {self.N2}")
        S = np.zeros((horizons.n_pred, horizons.Nu))
        for row, k in enumerate(range(horizons.N1, horizons.N2 + 1)):
            g = self.G[k - 1]
            for j in range(horizons.Nu):
                i = k - self.model.delay - j
                if 0 <= i < g.size:
                    S[row, j] = g[i]
        return S

    def base_response(self, u_past, y_past) -> np.ndarray:
        """y_base(t+k|t), k = 1..N2, from full histories from rest (analysis, not real time).

        ``u_past`` = u(0..t-1), ``y_past`` = y(0..t) (all signals zero before 0):
        y_base(t+k) = H_{k-d+1}/A u(t-1) + F_k/C (y(t) - q^-d B/A u(t)), eq. 2.15 with the
        future increments set to 0.
        """
        m = self.model
        u = np.asarray(u_past, dtype=float)
        y = np.asarray(y_past, dtype=float)
        if y.size != u.size + 1:
            raise ModelError(f"y_past must have one sample more than u_past (y(0..t), u(0..t-1)), got {y.size}, {u.size}")
        t = u.size
        # ŷ(t) = q^-d B/A u(t) (only the past of u, since B[0] = 0)
        yhat = sps.lfilter(m.Bd, m.A, np.concatenate([u, [0.0]]))
        n = y - yhat
        out = np.zeros(self.N2)
        for k in range(1, self.N2 + 1):
            free = sps.lfilter(self.H[k - 1], m.A, u)[t - 1] if t >= 1 else 0.0
            dist = sps.lfilter(self.F[k - 1], m.C, n)[t]
            out[k - 1] = free + dist
        return out


def predictor(model: IOModel, N2: int) -> DiophantinePredictor:
    """E_k, F_k, G_{k-d+1}, H_{k-d+1} for k = 1..N2 (eq. 2.10, 2.14, 2.15)."""
    N2 = _check_k(N2, "N2")
    E, F, G, H = [], [], [], []
    for k in range(1, N2 + 1):
        e, f = noise_diophantine(model.C, model.D, k)
        g, h = model_diophantine(model, k)
        E.append(e)
        F.append(f)
        G.append(g)
        H.append(h)
    return DiophantinePredictor(model, N2, tuple(E), tuple(F), tuple(G), tuple(H))


# ---------------------------------------------------------------------------------------------
# SISO closed form
# ---------------------------------------------------------------------------------------------
def penalty_matrices(config: EPSACConfig, Lambda=None, n_inputs: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(Λ, P_u) of the cost in ΔU: ΔU'ΛΔU, plus for the 'u' penalty the cross term matrix.

    For the 'u' penalty the cost adds λ|1 u(t-1) + LΔU|², whose gradient has the extra
    2λ L'1 u(t-1); P_u = λ L'1 (zero otherwise). ``Lambda`` (Nu x Nu, or the diagonal as a
    vector) replaces the configured penalty; with ``n_inputs`` > 1 the blocks are Kronecker
    products with the identity (inputs interleaved per time step).
    """
    Nu = config.horizons.Nu
    L = np.tril(np.ones((Nu, Nu)))
    lam = config.lam
    P_u = np.zeros((Nu, 1))
    if Lambda is not None:
        if config.penalty is not Penalty.NONE:
            raise ModelError(
                f"give either penalty '{config.penalty.value}' with lam or an explicit Lambda, not both"
            )
        Lam = np.asarray(Lambda, dtype=float)
        if Lam.ndim == 1:
            Lam = np.diag(Lam)
        size = Nu * n_inputs
        if Lam.shape != (size, size):
            raise ModelError(f"Lambda must be {size} x {size} (or a length-{size} diagonal), got shape {Lam.shape}")
        if not np.all(np.isfinite(Lam)) or not np.allclose(Lam, Lam.T, atol=1e-12 * (1 + np.abs(Lam).max())):
            raise ModelError("Lambda must be a finite symmetric matrix")
        if np.linalg.eigvalsh(Lam).min() < -1e-12 * (1 + np.abs(Lam).max()):
            raise ModelError("Lambda must be positive semi-definite (penalties >= 0)")
        return Lam, np.zeros((size, n_inputs))
    if config.penalty is Penalty.NONE:
        Lam = np.zeros((Nu, Nu))
    elif config.penalty is Penalty.INCREMENT:
        Lam = lam * np.eye(Nu)
    elif config.penalty is Penalty.DELTA_U:
        Lam = lam * L.T @ L
    else:  # Penalty.U
        Lam = lam * L.T @ L
        P_u = lam * L.T @ np.ones((Nu, 1))
    eye = np.eye(n_inputs)
    return np.kron(Lam, eye), np.kron(P_u, eye)


def _gain_rows(S: np.ndarray, Lam: np.ndarray, P_u: np.ndarray, n_first: int, what: str):
    """Γ = first rows of (S'S + Λ)^-1 S' and M = first rows of (S'S + Λ)^-1 P_u."""
    Hm = S.T @ S + Lam
    try:
        chol = sla.cho_factor(Hm, lower=True)
    except (np.linalg.LinAlgError, ValueError):
        raise ModelError(
            f"{what}: G'G + Λ is singular (rank-deficient step-response matrix G with no penalty): "
            "increase N2, decrease Nu or set lam > 0"
        ) from None
    # condition after symmetric diagonal scaling: large but finite penalties (PAMPC's Λ up to
    # 1e12 standing in for "hold this move") make the raw matrix badly scaled, not singular
    d = 1.0 / np.sqrt(np.diag(Hm))
    cond = np.linalg.cond(Hm * d[:, None] * d[None, :])
    if not np.isfinite(cond) or cond > 1e13:
        raise ModelError(
            f"{what}: G'G + Λ is numerically singular (condition {cond:.3g}): increase N2, decrease Nu or set lam > 0"
        )
    Gam = sla.cho_solve(chol, S.T)[:n_first]
    Mu = sla.cho_solve(chol, P_u)[:n_first]
    return Gam, Mu


def _poly_at(p: np.ndarray, z: complex) -> complex:
    """P(z^-1) = Σ p_i z^-i."""
    return complex(np.polyval(np.asarray(p)[::-1], 1.0 / z))


@dataclass(frozen=True)
class ClosedLoop:
    """The unconstrained EPSAC loop in polynomial form (eq. 2.17–2.22).

    Control law (eq. 2.17): Δu(t) = Σ_k γ_k [r(t+k|t) - y_base(t+k|t)] - μ u(t-1), k = N1..N2.
    Substituting eq. 2.15 and multiplying by A·C gives eq. 2.18,

        K w(t+N2) = J y(t) + I u(t),
        J = A (Σγ_k F_k - (Σγ_k α^k) C),
        I = A C Δ + C q^-1 Σγ_k H_{k-d+1} - q^-d B Σγ_k F_k + μ q^-1 A C,
        K = A C Σ_i κ_i q^-(N2-i),   κ_i = (1-α) Σ_{k>=max(i,N1)} γ_k α^(k-i)   (i = 1..N2),

    with w the set-point preview (for α = 0, κ_k = γ_k and K is the thesis's
    A C Σγ_k q^-(N2-k) acting on r(t+N2)). When EPSAC is given a scalar set-point held over
    the horizon, the law acts on w(t) through ``K_setpoint`` = (Σκ_i) A C instead.

    Closed loop with the plant y = q^-d B/A u + n: T_y/r = q^-d B K/φ_c (eq. 2.19),
    T_y/n = A I/φ_c (eq. 2.20), φ_c = A I + q^-d B J (eq. 2.21) = A C Ψ (``psi``), controller
    C_MPC = J/I (eq. 2.22), loop L = C_MPC q^-d B/A.

    ``poles`` are the roots of φ_c (``stable``: all inside the unit circle, the test of
    eq. 4.7). Since φ_c = A C Ψ, A cancels from T_y/r, T_y/n, T_u/n and T_u/r, but not from the
    input-disturbance response q^-d B I/φ_c unless A divides I: ``stable`` is internal
    stability of EPSAC as implemented (its independent model runs the modes of A), so an
    unstable A gives ``stable = False`` even when every output-disturbance and reference map is
    stable. ``hidden_poles`` are the roots of A that are also roots of I: they are common to
    K, J and I (e.g. when D contains A, section 4.3.1) and cancel from the controller itself;
    ``phi_c_min``/``poles_min``/``stable_min`` describe the loop of the controller with that
    factor removed (a minimal polynomial implementation).
    """

    model: IOModel
    config: EPSACConfig
    Lambda: np.ndarray
    gamma: np.ndarray  # γ_k, k = N1..N2
    mu: float
    kappa: np.ndarray  # κ_i, i = 1..N2 (set-point preview weights)
    K: np.ndarray
    K_setpoint: np.ndarray
    J: np.ndarray
    I: np.ndarray
    phi_c: np.ndarray
    psi: np.ndarray
    poles: np.ndarray
    stable: bool
    hidden_poles: np.ndarray
    phi_c_min: np.ndarray
    poles_min: np.ndarray
    stable_min: bool
    predictor: DiophantinePredictor = field(repr=False)
    constraints_ignored: bool = False

    @property
    def Bd(self) -> np.ndarray:
        return self.model.Bd

    @property
    def T_yr(self) -> tuple[np.ndarray, np.ndarray]:
        """T_y/r = q^-d B K/φ_c (eq. 2.19), from the preview w(t+N2) to y(t)."""
        return mul(self.Bd, self.K), self.phi_c

    @property
    def T_yw(self) -> tuple[np.ndarray, np.ndarray]:
        """From a set-point w(t) held over the horizon (EPSAC with a scalar w) to y(t)."""
        return mul(self.Bd, self.K_setpoint), self.phi_c

    @property
    def T_yn(self) -> tuple[np.ndarray, np.ndarray]:
        """T_y/n = A I/φ_c (eq. 2.20): output disturbance to output (sensitivity S)."""
        return mul(self.model.A, self.I), self.phi_c

    @property
    def T_un(self) -> tuple[np.ndarray, np.ndarray]:
        """Output disturbance to input: -A J/φ_c (control sensitivity)."""
        return -mul(self.model.A, self.J), self.phi_c

    @property
    def controller(self) -> tuple[np.ndarray, np.ndarray]:
        """C_MPC = J/I (eq. 2.22), in the negative-feedback convention u = -C_MPC y + K/I w."""
        return self.J, self.I

    @property
    def loop(self) -> tuple[np.ndarray, np.ndarray]:
        """L = C_MPC q^-d B/A = J q^-d B/(I A)."""
        return mul(self.J, self.Bd), mul(self.I, self.model.A)


def closed_loop(model: IOModel, config: EPSACConfig, *, Lambda=None) -> ClosedLoop:
    """Closed-form unconstrained EPSAC (eq. 2.17–2.22) for ``model`` and ``config``.

    ``config`` is the EPSACConfig the EPSAC controller uses (its Horizons/EPSACConfig
    validation applies: Nu > N2, N1 > N2, lam < 0 raise ModelError); its constraints and
    solver are ignored (the closed form is the law while no constraint is active; flagged in
    ``constraints_ignored``). ``Lambda`` replaces the penalty by an explicit matrix on ΔU.
    The base input is u(t-1) held (EPSAC's default).
    """
    if not isinstance(config, EPSACConfig):
        raise ModelError("config must be an EPSACConfig (it validates horizons, penalty and lam)")
    if not isinstance(model, IOModel):
        raise ModelError("model must be an IOModel (use mimo_closed_loop for a MIMOIOModel)")
    hz = config.horizons
    N1, N2 = hz.N1, hz.N2
    alpha = config.ref_alpha
    pred = predictor(model, N2)
    S = pred.step_matrix(hz)
    Lam, P_u = penalty_matrices(config, Lambda)
    Gam, Mu = _gain_rows(S, Lam, P_u, 1, "closed_loop")
    gamma = Gam[0]
    mu = float(Mu[0, 0])
    A, C, Bd = model.A, model.C, model.Bd
    ks = np.arange(N1, N2 + 1)
    Fsum = add(*[g * pred.F[k - 1] for g, k in zip(gamma, ks)])
    Hsum = add(*[g * pred.H[k - 1] for g, k in zip(gamma, ks)])
    a_sum = float(np.sum(gamma * alpha ** ks))
    kappa = np.zeros(N2)
    for i in range(1, N2 + 1):
        kk = ks[ks >= i]
        kappa[i - 1] = (1.0 - alpha) * float(np.sum(gamma[kk - N1] * alpha ** (kk - i)))
    AC = mul(A, C)
    J = mul(A, add(Fsum, -a_sum * C))
    I = add(mul(AC, DELTA), shift(mul(C, Hsum), 1), -mul(Bd, Fsum), shift(mu * AC, 1))
    K = mul(AC, kappa[::-1])  # Σ_i κ_i q^-(N2-i): coefficient of q^-m is κ_{N2-m}
    K_setpoint = float(kappa.sum()) * AC
    phi_c = clean_trailing(add(mul(A, I), mul(Bd, J)))
    psi = add(mul(A, DELTA), shift(Hsum, 1), shift(mu * A, 1), -a_sum * Bd)
    poles = roots_in_z(phi_c)
    hidden, phi_min = _hidden_modes(A, I, phi_c)
    poles_min = roots_in_z(phi_min)
    return ClosedLoop(
        model=model, config=config, Lambda=Lam, gamma=gamma, mu=mu, kappa=kappa, K=K,
        K_setpoint=K_setpoint, J=J, I=I, phi_c=phi_c, psi=psi, poles=poles,
        stable=bool(np.all(np.abs(poles) < 1.0)), hidden_poles=hidden, phi_c_min=phi_min,
        poles_min=poles_min, stable_min=bool(np.all(np.abs(poles_min) < 1.0)), predictor=pred,
        constraints_ignored=config.constraints.any,
    )


def _hidden_modes(A: np.ndarray, I: np.ndarray, phi_c: np.ndarray, tol: float = 1e-8):
    """Roots of A that are roots of I too (J and K contain A): they cancel from the loop."""
    rA = roots_in_z(A)
    hidden = []
    for z in rA:
        if abs(z) < 1e-12:
            continue
        scale = float(np.sum(np.abs(I) * np.abs(1.0 / z) ** np.arange(I.size)))
        if abs(_poly_at(I, z)) <= tol * max(scale, 1e-300):
            hidden.append(z)
    if not hidden:
        return np.zeros(0, dtype=complex), phi_c
    factor = np.real(np.poly(hidden))  # Π (1 - z_i q^-1) as coefficients in q^-1
    q, r = poly_div_long(phi_c, factor, len(phi_c) - len(factor) + 1)
    if np.abs(r).max(initial=0.0) > 1e-7 * np.abs(phi_c).max():
        return np.zeros(0, dtype=complex), phi_c
    return np.asarray(hidden, dtype=complex), clean_trailing(q)


class PolynomialController:
    """Runs the polynomial law I u(t) = K w(t+N2) - J y(t) (eq. 2.18) from rest.

    K = A C Σκ_i q^-(N2-i) is applied in its factored form: s(t) = Σ_i κ_i w(t+i|t) from the
    preview given at time t, then A C s(t). That is exact from rest (s = 0 before the first
    step, as EPSAC's zero memory implies) and also for previews that change from step to step.
    ``step(y, w)``: ``w`` scalar (a set-point held over the horizon: s = Σκ_i w) or the preview
    w(t+1..t+N2). Real-time safe (fixed-size buffers). I may be unstable (an unstable
    controller in a stable loop): when this law runs beside another controller, call
    :meth:`commit_applied` with the input really applied, or its own history drifts.
    """

    def __init__(self, cl: ClosedLoop):
        self.cl = cl
        self.N2 = cl.config.horizons.N2
        self._AC = mul(cl.model.A, cl.model.C)
        self._kappa_sum = float(cl.kappa.sum())
        self._u = np.zeros(max(cl.I.size - 1, 1))  # u(t-1), u(t-2), ...
        self._y = np.zeros(cl.J.size)  # y(t), y(t-1), ...
        self._s = np.zeros(self._AC.size)  # s(t), s(t-1), ...
        if abs(cl.I[0] - 1.0) > 1e-12:
            raise ModelError(f"I[0] = {cl.I[0]} but the law needs a monic I")

    def reset(self) -> None:
        self._u[:] = 0.0
        self._y[:] = 0.0
        self._s[:] = 0.0

    def step(self, y: float, w) -> float:
        cl = self.cl
        self._y[1:] = self._y[:-1]
        self._y[0] = y
        if np.ndim(w) == 0:
            s = self._kappa_sum * float(w)
        else:
            w_arr = np.asarray(w, dtype=float)
            if w_arr.shape[0] < self.N2:
                raise ModelError(f"set-point preview has {w_arr.shape[0]} samples, needs N2 = {self.N2}")
            s = float(cl.kappa @ w_arr[: self.N2])
        self._s[1:] = self._s[:-1]
        self._s[0] = s
        u = self._AC @ self._s - cl.J @ self._y - cl.I[1:] @ self._u[: cl.I.size - 1]
        self._u[1:] = self._u[:-1]
        self._u[0] = u
        return float(u)

    def commit_applied(self, u: float) -> None:
        """Replace the input just computed by the one actually applied (e.g. saturated, or
        another controller's): the next steps then see the plant's true input history."""
        self._u[0] = float(u)


# ---------------------------------------------------------------------------------------------
# State-space view of the same loop (section 2.4 realisation + the linear EPSAC gain)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StateSpaceLoop:
    """Closed loops of the linear (unconstrained) EPSAC law built on a realisation.

    ``feedback``: the law as state feedback on the realisation of theorem 2.4.1 / lemma 2.4.1
    augmented with v = u(t-1): z = [x; v], z(t+1) = M_fb z(t) (ŷ, n, e measured as states, the
    view of theorem 2.4.2). ``output``: the plant (nominal realisation, corollary 2.4.2)
    in closed loop with EPSAC as implemented — an internal model copy driven by u, the
    disturbance estimate n = y - ŷ filtered by D/C (the innovation of the realisation) and
    v = u(t-1): z = [x_plant; x̂⁻; v].
    """

    M_feedback: np.ndarray
    M_output: np.ndarray
    gain_x: np.ndarray  # Δu(t) = gain_x @ x(t) + gain_v v + gain_w w  (scalar set-point)
    gain_v: float
    gain_w: float


def state_space_closed_loop(model: IOModel, config: EPSACConfig, *, Lambda=None) -> StateSpaceLoop:
    """Closed-loop matrices of the linear EPSAC law computed on the realisation only.

    The prediction matrices come from the realisation (x(t+k) = A^k x + Σ A^i B u), not from
    the Diophantine polynomials: y_base(t+k) = C A^k x(t) + Σ_{i<k} C A^i B v and the step
    response from the Markov parameters C A^i B, so this is an independent computation of
    the same controller. Expected: eig(M_output) = roots of φ_c plus zeros (extra
    shift-register modes), eig(M_feedback) = roots of Ψ and of D plus zeros.
    """
    from rtctl.control.models.realisation import realise  # local: realisation is only needed here

    if not isinstance(config, EPSACConfig):
        raise ModelError("config must be an EPSACConfig")
    hz = config.horizons
    N1, N2, Nu = hz.N1, hz.N2, hz.Nu
    R = realise(model, disturbance=True)
    Ar, Br, Cr, Er = R.A, R.B[:, 0], R.C[0], R.E[:, 0]
    n = Ar.shape[0]
    # free response rows C A^k and input sums Σ_{i<k} C A^i B, k = 1..N2
    Phi = np.zeros((N2, n))
    markov = np.zeros(N2 + 1)  # C A^i B, i = 0..N2
    CAk = Cr.copy()
    for i in range(N2 + 1):
        markov[i] = CAk @ Br
        CAk = CAk @ Ar
        if i < N2:
            Phi[i] = CAk
    step = np.concatenate([[0.0], np.cumsum(markov)])  # step[k] = Σ_{i<k} C A^i B
    S = np.zeros((hz.n_pred, Nu))
    for row, k in enumerate(range(N1, N2 + 1)):
        for j in range(Nu):
            if k - j >= 1:
                S[row, j] = step[k - j]
    Lam, P_u = penalty_matrices(config, Lambda)
    Gam, Mu = _gain_rows(S, Lam, P_u, 1, "state_space_closed_loop")
    gamma, mu = Gam[0], float(Mu[0, 0])
    ks = np.arange(N1, N2 + 1)
    alpha = config.ref_alpha
    # Δu = γ'(α^k y(t) + (1-α^k) w - Phi x - step v) - μ v, with y(t) = C x
    gain_x = (gamma * alpha ** ks) @ np.tile(Cr, (ks.size, 1)) - gamma @ Phi[ks - 1]
    gain_v = -float(gamma @ step[ks]) - mu
    gain_w = float(gamma @ (1.0 - alpha ** ks))
    # (a) state feedback on [x; v]
    M_fb = np.zeros((n + 1, n + 1))
    M_fb[:n, :n] = Ar + np.outer(Br, gain_x)
    M_fb[:n, n] = Br * (1.0 + gain_v)
    M_fb[n, :n] = gain_x
    M_fb[n, n] = 1.0 + gain_v
    # (b) plant (nominal realisation) + EPSAC with its internal realisation copy
    P = realise(model, disturbance=False)
    Ap, Bp, Cp = P.A, P.B[:, 0], P.C[0]
    npl = Ap.shape[0]
    N = npl + n + 1
    # at t: y = Cp xp; x̂ = x̂⁻ + Er (y - Cr x̂⁻); u = v + gain_x x̂ + gain_v v
    # row-vector maps of (xp, x̂⁻, v) -> x̂ and -> u
    Xhat = np.zeros((n, N))
    Xhat[:, npl : npl + n] = np.eye(n) - np.outer(Er, Cr)
    Xhat[:, :npl] = np.outer(Er, Cp)
    U = gain_x @ Xhat
    U[N - 1] += 1.0 + gain_v
    M_out = np.zeros((N, N))
    M_out[:npl, :npl] = Ap
    M_out[:npl] += np.outer(Bp, U)
    M_out[npl : npl + n] = Ar @ Xhat + np.outer(Br, U)
    M_out[N - 1] = U
    return StateSpaceLoop(M_fb, M_out, gain_x, gain_v, gain_w)


def match_poles(poles: np.ndarray, eigs: np.ndarray, zero_tol: float = 1e-6) -> tuple[float, int, float]:
    """Match ``poles`` (roots of φ_c) one-to-one to ``eigs``; the rest must be ≈ 0.

    Returns (max |pole - matched eigenvalue|, number of unmatched eigenvalues, max |unmatched|).
    Raises ModelError if there are more poles than eigenvalues. Optimal assignment
    (Hungarian) so that repeated or close roots are paired consistently.
    """
    from scipy.optimize import linear_sum_assignment

    poles = np.asarray(poles, dtype=complex)
    eigs = np.asarray(eigs, dtype=complex)
    if poles.size > eigs.size:
        raise ModelError(f"{poles.size} poles but only {eigs.size} eigenvalues to match")
    if poles.size == 0:
        return 0.0, eigs.size, float(np.abs(eigs).max(initial=0.0))
    cost = np.abs(poles[:, None] - eigs[None, :])
    ri, ci = linear_sum_assignment(cost)
    err = float(cost[ri, ci].max())
    rest = np.setdiff1d(np.arange(eigs.size), ci)
    return err, rest.size, float(np.abs(eigs[rest]).max(initial=0.0))
