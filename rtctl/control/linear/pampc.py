"""PAMPC: penalty adaptive predictive control (thesis chapter 4).

The cost (eq. 4.1) is (R - Y)'(R - Y) + ΔU' Λ ΔU over the control increments
ΔU = [Δu(t|t) .. Δu(t+Nu-1|t)], Y = Ȳ + G ΔU with G the step-response matrix and Ȳ the EPSAC
base response (past inputs held, disturbance predicted through C/D). Instead of a QP, the
diagonal penalty Λ is adapted so that the unconstrained solution (eq. 4.2)

    ΔU = (G'G + Λ)^-1 G'(R - Ȳ)

satisfies the input constraints u_min <= u(t+k|t) <= u_max, k = 0..Nu-1 (beyond Nu the input
is held, so these are all of them): the earliest violated move v is fixed to its limit, the
other moves are re-solved with it fixed (eq. 4.4–4.5), and λ_v is the penalty that makes the
fixed value the optimum (eq. 4.6). This repeats, move by move, until no constraint is
violated (theorem 4.2.1: each update increases one λ_v, so Λ is non-decreasing within a
sample). Because each update keeps all rows of eq. 4.3, the final ΔU *is* the unconstrained
solution with the adapted Λ: with Λ frozen the controller is the linear EPSAC law and its
closed loop is φ_c = A·I + q^-d·B·J (eq. 4.7, polynomials of section 2.3).

Variants (remark 4.2.1), ``PenaltyVariant``:

* ``OFFLINE`` — Λ is carried over from one sample to the next (and from one repetition to the
  next); :func:`offline_penalty` repeats the nominal task on the model until a repetition
  needs no adaptation, giving the fixed Λ of the repetitive nominal use — unless that Λ
  freezes the controller (λ_1 at the cap: the input never moves, so nothing is ever
  violated), which is refused as not converged.
* ``ONLINE`` — Λ is re-initialised to ``lam_init`` at every sample and adapted online
  (unknown disturbances, model error).
* ``FIXED`` — no adaptation: the linear controller with ``lam_fixed`` (constraints are only
  checked and reported, never enforced).

Tunnelling (section 4.3.1, theorem 4.3.1): the input disturbance u_d(t) = (A/B) n(t) is
estimated from the model mismatch n(t) = y(t) - ŷ(t), predicted over the control horizon by a
learning kernel (here: the constant kernel, "no memory", as in the thesis test), and the
constraints are tunnelled to U_t = U_c - U_d. The inverse A/B needs a minimum-phase B; with
``unstable_zeros = ERROR`` a non-minimum-phase B raises :class:`ModelError` naming B. A
ZOH-sampled plant of relative degree >= 3 (the 2-mass MSD has 4) always has a sampling zero
outside the unit circle, so ``DC_GAIN`` (an extension, not in the thesis) replaces each zero
with |z| >= ``zero_radius`` by its static gain: u_d = A / (B_s · B_u(1)) n, a stable filter
that recovers a constant input disturbance exactly after the transient of B_u.

Disturbance filters of section 4.3.1: :func:`with_disturbance_filter` with
``DisturbanceFilter.INTEGRATOR`` (C/D = 1/(1 - q^-1)) or ``PLANT_INTEGRATOR``
(D = A·(1 - q^-1), C = (1 - ρ q^-1)^nA). Dead-beat tuning rule: :func:`deadbeat_horizons`
(theorem 4.3.2).

The closed-loop polynomials are computed here from the Diophantine equations (2.10), (2.14)
for a *diagonal* Λ (section 2.3 writes them for λ·I); the reference trajectory
r(t+k|t) = α^k y(t) + (1 - α^k) w of EPSAC enters J (feedback) and K.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from rtctl.control.linear.frequency import Margins, bandwidth, stability_margins
from rtctl.control.linear.epsac import EPSAC, EPSACConfig, Horizons, Solver, g_matrix, reference_trajectory
from rtctl.control.models.iomodel import IOModel
from rtctl.control.models.polynomial import DELTA, add, mul, poly_div_long, roots_in_z, shift, trim
from rtctl.errors import ModelError


class PenaltyVariant(str, enum.Enum):
    """Remark 4.2.1: carried-over (offline/repetitive) or re-initialised (online) Λ, or frozen."""

    OFFLINE = "offline"
    ONLINE = "online"
    FIXED = "fixed"


class UnstableZeros(str, enum.Enum):
    """What tunnelling does when A/B is unstable (B has zeros on/outside the unit circle)."""

    ERROR = "error"  # the thesis's requirement: "the plant must be inverse stable"
    DC_GAIN = "dc_gain"  # replace each unstable zero factor by its static gain (extension)


class LimitRule(str, enum.Enum):
    """The value a violated move Δu_v is fixed to (step 3 of section 4.2).

    With constraints on the absolute input, the limit of Δu_v is u_bound - u(t+v-2|t), and
    u(t+v-2|t) itself moves when eq. 4.5 re-solves the other moves. ``LITERAL`` is the
    thesis's rule read as printed (eq. 4.5–4.6) and the default; ``CONSISTENT`` is a variant.
    """

    LITERAL = "literal"  # limit evaluated at the current iterate (re-checked next iteration)
    CONSISTENT = "consistent"  # limit such that u(t+v-1|t) is on its bound after eq. 4.5;
    # falls back to LITERAL when no finite increase of λ_v achieves that


class DisturbanceFilter(str, enum.Enum):
    """The C/D designs of section 4.3.1."""

    INTEGRATOR = "integrator"  # C/D = 1/(1 - q^-1)
    PLANT_INTEGRATOR = "plant_integrator"  # C/D = (1 - ρ q^-1)^nA / (A (1 - q^-1))


@dataclass(frozen=True)
class TunnelConfig:
    """Tunnelling of the input constraints by the predicted input disturbance (thm 4.3.1)."""

    enabled: bool = False
    unstable_zeros: UnstableZeros = UnstableZeros.ERROR
    zero_radius: float = 1.0  # zeros with |z| >= zero_radius count as unstable

    def __post_init__(self):
        object.__setattr__(self, "unstable_zeros", UnstableZeros(self.unstable_zeros))
        if not (0.0 < self.zero_radius <= 1.0):
            raise ModelError(f"tunnel zero_radius must be in (0, 1], got {self.zero_radius}")


@dataclass(frozen=True)
class PAMPCConfig:
    """PAMPC settings. ``tau`` is the reference-trajectory time constant in samples
    (α = exp(-1/τ); τ = 0 steps straight to the set-point)."""

    horizons: Horizons
    u_min: float
    u_max: float
    lam_init: float = 1e-6  # Λ ≈ 0·I (must be > 0: keeps G'G + Λ positive definite)
    tau: float = 0.0
    variant: PenaltyVariant = PenaltyVariant.ONLINE
    lam_fixed: tuple[float, ...] | None = None  # initial (OFFLINE) or frozen (FIXED) diagonal
    lam_max: float = 1e12  # stands in for the "infinite penalty" of theorem 4.2.1
    max_iter: int = 1000  # adaptation iterations per sample (then clip, flagged)
    tol: float = 1e-9  # constraint tolerance in input units
    rule: LimitRule = LimitRule.LITERAL  # the thesis's rule (eq. 4.5-4.6 as printed)
    tunnel: TunnelConfig = field(default_factory=TunnelConfig)

    def __post_init__(self):
        object.__setattr__(self, "variant", PenaltyVariant(self.variant))
        object.__setattr__(self, "rule", LimitRule(self.rule))
        if not isinstance(self.horizons, Horizons):
            raise ModelError(f"horizons must be a Horizons(N1, N2, Nu), got {type(self.horizons).__name__}")
        for k in ("u_min", "u_max"):
            v = getattr(self, k)
            if not math.isfinite(v):
                raise ModelError(f"PAMPC needs finite input constraints: {k} = {v}")
        if self.u_min >= self.u_max:
            raise ModelError(f"u_min = {self.u_min} must be smaller than u_max = {self.u_max}")
        if not (self.lam_init > 0) or not math.isfinite(self.lam_init):
            raise ModelError(f"lam_init must be > 0 (Λ ≈ 0 means a small positive value), got {self.lam_init}")
        if not (self.lam_max > self.lam_init):
            raise ModelError(f"lam_max = {self.lam_max} must exceed lam_init = {self.lam_init}")
        if self.tau < 0 or not math.isfinite(self.tau):
            raise ModelError(f"tau (reference time constant, samples) must be >= 0, got {self.tau}")
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ModelError(f"max_iter must be a positive integer, got {self.max_iter}")
        if not (self.tol >= 0):
            raise ModelError(f"tol must be >= 0, got {self.tol}")
        if self.lam_fixed is not None:
            lam = tuple(float(v) for v in self.lam_fixed)
            if len(lam) != self.horizons.Nu:
                raise ModelError(f"lam_fixed has {len(lam)} entries, needs Nu = {self.horizons.Nu}")
            bad = [v for v in lam if not (v > 0) or not math.isfinite(v)]
            if bad:
                raise ModelError(f"lam_fixed entries must be finite and > 0, got {list(lam)}")
            object.__setattr__(self, "lam_fixed", lam)
        elif self.variant is PenaltyVariant.FIXED:
            raise ModelError("variant 'fixed' needs lam_fixed (the frozen diagonal of Λ)")

    @property
    def alpha(self) -> float:
        return 0.0 if self.tau == 0 else math.exp(-1.0 / self.tau)

    def initial_lam(self) -> np.ndarray:
        if self.lam_fixed is not None:
            return np.array(self.lam_fixed, dtype=float)
        return np.full(self.horizons.Nu, float(self.lam_init))


# --------------------------------------------------------------------------------------------
# model helpers: G matrix, filters, dead-beat rule, inverse for tunnelling
# --------------------------------------------------------------------------------------------
def step_matrix(model: IOModel, horizons: Horizons) -> np.ndarray:
    """G of eq. 4.2: effect of the increments ΔU on y(t+N1..t+N2), G[k, j] = s(k - j)."""
    L = np.tril(np.ones((horizons.Nu, horizons.Nu)))  # δU = L ΔU (base input held at u(t-1))
    return g_matrix(model, horizons) @ L


def with_disturbance_filter(model: IOModel, kind: DisturbanceFilter, rho: float = 0.0) -> IOModel:
    """The model with the C/D of section 4.3.1 (``rho`` only for ``PLANT_INTEGRATOR``)."""
    kind = DisturbanceFilter(kind)
    if not (0.0 <= rho < 1.0):
        raise ModelError(f"filter parameter rho must be in [0, 1), got {rho}")
    if kind is DisturbanceFilter.INTEGRATOR:
        return replace(model, C=np.array([1.0]), D=DELTA.copy())
    C = np.array([1.0])
    for _ in range(model.na):
        C = mul(C, [1.0, -rho])
    return replace(model, C=C, D=mul(model.A, DELTA))


def deadbeat_horizons(model: IOModel, N2: int | None = None) -> Horizons:
    """Theorem 4.3.2: N1 = n_B + d, Nu = n_A + 1, N2 >= n_A + n_B + d (default: equality).

    The thesis's n_B + d is the degree of q^-d·B here (B = b1 q^-1 + ..., so the unit delay
    is part of it): for the 2-mass MSD (4 poles, 3 zeros, d = 0) N1 = 4, Nu = 5, N2 >= 8.
    """
    nbd = model.nb
    n2_min = model.na + nbd
    if N2 is None:
        N2 = n2_min
    if N2 < n2_min:
        raise ModelError(f"dead-beat needs N2 >= n_A + n_B + d = {n2_min}, got N2 = {N2}")
    return Horizons(N1=nbd, N2=N2, Nu=model.na + 1)


@dataclass(frozen=True)
class InputDisturbanceFilter:
    """u_d(t - δ) = num/den · n(t): the (stable part of the) inverse A/B of tunnelling.

    δ = leading zeros of q^-d B (the model dead time); ``dropped_zeros`` are the zeros of B
    replaced by their static gain (empty for an exact inverse).
    """

    num: np.ndarray
    den: np.ndarray
    dead_time: int
    dropped_zeros: np.ndarray


def input_disturbance_filter(model: IOModel, tunnel: TunnelConfig) -> InputDisturbanceFilter:
    """Build A/B (or A/(B_s·B_u(1))) for the input-disturbance estimate of section 4.3.1."""
    Bd = model.Bd
    delta = model.dead_time
    Bt = trim(Bd[delta:])  # q^-d B = q^-δ Bt, Bt[0] != 0
    zeros = roots_in_z(Bt)
    bad = np.abs(zeros) >= tunnel.zero_radius
    if np.any(bad) and tunnel.unstable_zeros is UnstableZeros.ERROR:
        raise ModelError(
            f"tunnelling needs a stable inverse A/B, but B has zeros at |z| >= {tunnel.zero_radius}: "
            f"{np.round(zeros[bad], 6).tolist()} (the model is non-minimum phase); "
            "set tunnel.unstable_zeros = 'dc_gain' to invert only the stable part of B"
        )
    den = np.array([Bt[0]])
    for z in zeros[~bad]:
        den = np.convolve(den, [1.0, -z])
    gain_u = 1.0
    for z in zeros[bad]:
        gain_u *= 1.0 - z
    den = np.real(den) * np.real(gain_u)
    return InputDisturbanceFilter(num=model.A.copy(), den=den, dead_time=delta, dropped_zeros=zeros[bad])


# --------------------------------------------------------------------------------------------
# the penalty adaptation within one sample (eq. 4.2–4.6)
# --------------------------------------------------------------------------------------------
@dataclass
class Adaptation:
    """Result of :func:`adapt_penalty` for one sample."""

    dU: np.ndarray  # adapted increments ΔU
    lam: np.ndarray  # adapted diagonal of Λ
    trace: np.ndarray  # Λ after each iteration, row 0 = initial (iterations + 1, Nu)
    iterations: int  # number of λ updates
    converged: bool  # all constraints met within tol
    capped: bool  # some λ_v hit lam_max (required penalty "infinite")
    fixed_order: list[int]  # the index v fixed at each iteration


def adapt_penalty(
    GtG: np.ndarray,
    GtE: np.ndarray,
    lam0: np.ndarray,
    u_prev: float,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    rule: LimitRule | None = None,
    lam_max: float = 1e12,
    max_iter: int = 200,
    tol: float = 1e-9,
) -> Adaptation:
    """PAMPC steps 2–4 (eq. 4.2–4.6) within one sampling interval.

    ``GtG`` = G'G, ``GtE`` = G'(R - Ȳ); ``lo``/``hi`` are the (possibly tunnelled) bounds on
    u(t+k|t), k = 0..Nu-1, and ``u_prev`` = u(t-1). Moves are checked in time order; the
    earliest violated move v is fixed (step 3), the others re-solved by eq. 4.5, and λ_v
    follows from eq. 4.6. The value Δu_v is fixed to depends on ``rule`` (:class:`LimitRule`).
    Real-time safe (Nu x Nu solves only).
    """
    rule = LimitRule.LITERAL if rule is None else LimitRule(rule)
    nu = GtG.shape[0]
    lam = np.array(lam0, dtype=float).copy()
    dU = np.linalg.solve(GtG + np.diag(lam), GtE)  # eq. 4.2
    trace = [lam.copy()]
    order: list[int] = []
    capped = False
    converged = False
    idx = np.arange(nu)
    for _ in range(max_iter + 1):
        U = u_prev + np.cumsum(dU)
        over = U > hi + tol
        under = U < lo - tol
        viol = np.flatnonzero(over | under)
        if viol.size == 0:
            converged = True
            break
        if len(order) >= max_iter:
            break
        v = int(viol[0])
        bound = hi[v] if over[v] else lo[v]
        u_before = u_prev if v == 0 else U[v - 1]
        du_v = None
        if rule is LimitRule.CONSISTENT:
            # Δu_v such that u(t+v-1|t) lands on its bound *after* the re-solve (4.5): along
            # λ_v the solution moves as x - β x_v S^-1 e_v (Sherman–Morrison), linear in β.
            S = GtG + np.diag(lam)
            sv = np.linalg.solve(S, np.eye(nu)[v])
            c = dU[v] * np.sum(sv[: v + 1])
            if c != 0.0:
                beta = (U[v] - bound) / c
                if 0.0 <= beta < (1.0 - 1e-12) / sv[v]:
                    du_v = dU[v] * (1.0 - beta * sv[v])
        if du_v is None:  # the thesis's literal rule: Δu_v = limit - u(t+v-2|t) at this iterate
            du_v = bound - u_before
            if du_v * dU[v] <= 0.0:  # u(t+v-2|t) itself on/over the bound: Δu_v -> 0
                du_v = 0.0
        rest = idx != v
        # eq. 4.5: the other moves with Δu_v fixed
        Sr = GtG[np.ix_(rest, rest)] + np.diag(lam[rest])
        dU = dU.copy()
        dU[rest] = np.linalg.solve(Sr, GtE[rest] - du_v * GtG[rest, v])
        dU[v] = du_v
        # eq. 4.6: the penalty that makes Δu_v optimal
        resid = GtE[v] - GtG[v] @ dU
        if du_v == 0.0 or not (resid / du_v < lam_max):
            lam[v] = lam_max  # theorem 4.2.1's infinite penalty
            capped = True
        else:
            lam[v] = resid / du_v
        trace.append(lam.copy())
        order.append(v)
    return Adaptation(dU, lam, np.array(trace), len(order), converged, capped, order)


# --------------------------------------------------------------------------------------------
# the controller
# --------------------------------------------------------------------------------------------
@dataclass
class PAMPCStep:
    """What one PAMPC step computed."""

    u: float
    dU: np.ndarray
    lam: np.ndarray
    lam_trace: np.ndarray
    iterations: int
    converged: bool
    capped: bool
    clipped: bool  # applied input clipped to the bounds (only if the adaptation did not converge)
    lo: np.ndarray  # bounds used for u(t..t+Nu-1|t) (tunnelled when enabled)
    hi: np.ndarray
    u_d: float  # input-disturbance estimate (0 without tunnelling)
    y_base: np.ndarray
    r: np.ndarray
    yhat: float
    n: float


class PAMPC:
    """Penalty adaptive MPC on a SISO input-output model (the EPSAC predictor of section 2.2).

    ``step(y, w)`` is the real-time part; ``w`` is the set-point (scalar or N2 preview).
    """

    def __init__(self, model: IOModel, config: PAMPCConfig, *, u0: float = 0.0, y0: float = 0.0,
                 predictor: Callable[[np.ndarray, int], np.ndarray] | None = None):
        self.model = model
        self.config = config
        hz = config.horizons
        self._pred = EPSAC(model, EPSACConfig(horizons=hz, solver=Solver.UNCONSTRAINED), u0=u0, y0=y0)
        self.G = step_matrix(model, hz)
        self.GtG = self.G.T @ self.G
        self._u0 = u0
        self._predictor = predictor or constant_kernel
        self.tunnel_filter = input_disturbance_filter(model, config.tunnel) if config.tunnel.enabled else None
        self.reset()

    def reset(self) -> None:
        self._pred.reset()
        self.lam = self.config.initial_lam()
        if self.tunnel_filter is not None:
            f = self.tunnel_filter
            self._n_hist = np.zeros(len(f.num))
            self._ud_hist = np.zeros(max(len(f.den) - 1, 1))
            self._ud_series: list[float] = []

    @property
    def alpha(self) -> float:
        return self.config.alpha

    def _input_disturbance(self, n_t: float) -> float:
        f = self.tunnel_filter
        self._n_hist[1:] = self._n_hist[:-1]
        self._n_hist[0] = n_t
        ud = (f.num @ self._n_hist - f.den[1:] @ self._ud_hist[: len(f.den) - 1]) / f.den[0]
        if len(f.den) > 1:
            self._ud_hist[1:] = self._ud_hist[:-1]
            self._ud_hist[0] = ud
        self._ud_series.append(float(ud))
        return float(ud)

    def step(self, y: float, w) -> PAMPCStep:
        cfg = self.config
        hz = cfg.horizons
        pred = self._pred
        yhat, n, e = pred.disturbance_update(y)
        u_prev = float(pred.mem.u[0])
        u_base = np.full(hz.N2, u_prev)
        y_base = pred.base_response(yhat, n, e, u_base)[hz.N1 - 1 : hz.N2]
        r = reference_trajectory(y, w, hz, cfg.alpha)
        GtE = self.G.T @ (r - y_base)
        lo = np.full(hz.Nu, cfg.u_min)
        hi = np.full(hz.Nu, cfg.u_max)
        u_d = 0.0
        if self.tunnel_filter is not None:
            u_d = self._input_disturbance(n)
            Ud = np.asarray(self._predictor(np.asarray(self._ud_series), hz.Nu), dtype=float)
            lo, hi = lo - Ud, hi - Ud
        if cfg.variant is PenaltyVariant.FIXED:
            lam0 = self.lam
            dU = np.linalg.solve(self.GtG + np.diag(lam0), GtE)
            ad = Adaptation(dU, lam0.copy(), lam0[None].copy(), 0, True, False, [])
            U = u_prev + np.cumsum(dU)
            ad.converged = bool(np.all(U <= hi + cfg.tol) and np.all(U >= lo - cfg.tol))
        else:
            lam0 = self.lam if cfg.variant is PenaltyVariant.OFFLINE else np.full(hz.Nu, cfg.lam_init)
            ad = adapt_penalty(self.GtG, GtE, lam0, u_prev, lo, hi, rule=cfg.rule,
                               lam_max=cfg.lam_max, max_iter=cfg.max_iter, tol=cfg.tol)
            if cfg.variant is PenaltyVariant.OFFLINE:
                self.lam = ad.lam.copy()
        u = u_prev + float(ad.dU[0])
        clipped = False
        if cfg.variant is not PenaltyVariant.FIXED and not ad.converged:
            uc = min(max(u, lo[0]), hi[0])
            clipped = uc != u
            u = uc
        pred.commit(u, yhat, n, e)
        return PAMPCStep(u=u, dU=ad.dU, lam=ad.lam, lam_trace=ad.trace, iterations=ad.iterations,
                         converged=ad.converged, capped=ad.capped, clipped=clipped, lo=lo, hi=hi,
                         u_d=u_d, y_base=y_base, r=r, yhat=yhat, n=n)


def constant_kernel(ud_history: np.ndarray, Nu: int) -> np.ndarray:
    """The learning kernel of the thesis test: a constant with no memory, u_d(t+k) = u_d(t)."""
    last = float(ud_history[-1]) if ud_history.size else 0.0
    return np.full(Nu, last)


# --------------------------------------------------------------------------------------------
# repetitive nominal use: the offline Λ (remark 4.2.1, first variation)
# --------------------------------------------------------------------------------------------
@dataclass
class OfflinePenalty:
    """The outcome of :func:`offline_penalty`; ``lam`` is a result only when ``converged``."""

    lam: np.ndarray  # the Λ that needs no further adaptation (supremum of the adaptations)
    repetitions: int
    converged: bool  # the last repetition needed no adaptation and the controller is not frozen
    first_sample_trace: np.ndarray  # Λ within the first sampling interval of repetition 1
    lam_history: np.ndarray  # Λ after each sample of repetition 1 (samples, Nu)
    frozen: bool = False  # with this Λ the repetition's input never moves: refused
    capped_entries: tuple[int, ...] = ()  # 1-based indices v of λ_v at lam_max
    reason: str = ""


def simulate_nominal(model: IOModel, controller, w: Sequence[float]) -> tuple[np.ndarray, np.ndarray, list]:
    """Closed loop of ``controller`` (``step(y, w) -> .u``) with the model itself, from rest."""
    A, Bd = model.A, model.Bd
    T = len(w)
    y = np.zeros(T)
    u = np.zeros(T)
    steps = []
    for t in range(T):
        acc = 0.0
        for i in range(1, len(A)):
            if t - i >= 0:
                acc -= A[i] * y[t - i]
        for i in range(1, len(Bd)):
            if t - i >= 0:
                acc += Bd[i] * u[t - i]
        y[t] = acc
        st = controller.step(y[t], w[t])
        u[t] = st.u
        steps.append(st)
    return y, u, steps


def offline_penalty(model: IOModel, config: PAMPCConfig, w: Sequence[float], max_repetitions: int = 20,
                    *, frozen_tol: float = 1e-6) -> OfflinePenalty:
    """Repeat the nominal task (set-point profile ``w`` from rest) with Λ carried over until
    a repetition needs no adaptation; return that Λ (remark 4.2.1, first variation).

    A Λ under which the repetition's applied input never leaves its initial value (by more
    than ``frozen_tol`` times the input range) while the set-point asks for a move is a
    *frozen* controller — typically λ_1 at ``lam_max``, so Δu(t|t) ≈ 0 for ever. It needs no
    adaptation because it never acts; it is refused: ``converged=False``, ``frozen=True``,
    the entries at the cap named in ``capped_entries`` and ``reason``.
    """
    cfg = replace(config, variant=PenaltyVariant.OFFLINE)
    w = np.asarray(w, dtype=float)
    lam = cfg.initial_lam()
    first_trace = np.zeros((0, cfg.horizons.Nu))
    history = np.zeros((0, cfg.horizons.Nu))
    for rep in range(1, max_repetitions + 1):
        ctl = PAMPC(model, replace(cfg, lam_fixed=tuple(lam)))
        _, u, steps = simulate_nominal(model, ctl, w)
        adapted = any(s.iterations > 0 for s in steps)
        if rep == 1:
            first_trace = steps[0].lam_trace
            history = np.array([s.lam for s in steps])
        lam = ctl.lam.copy()
        if not adapted:
            capped = tuple(int(v) + 1 for v in np.flatnonzero(lam >= cfg.lam_max))
            moves = float(np.max(np.abs(u - ctl._u0), initial=0.0))
            frozen = bool(np.any(w != 0.0)) and moves <= frozen_tol * (cfg.u_max - cfg.u_min)
            if frozen:
                names = ", ".join(f"λ{v}" for v in capped) or "none"
                reason = (f"frozen controller: with the carried-over Λ the repetition's input stays at "
                          f"u = {ctl._u0:g} (max |Δ| = {moves:.3g}); entries at the cap lam_max = "
                          f"{cfg.lam_max:g}: {names}")
                return OfflinePenalty(lam, rep, False, first_trace, history, True, capped, reason)
            reason = f"repetition {rep} needed no adaptation" + (
                f" (entries at the cap: {', '.join(f'λ{v}' for v in capped)})" if capped else "")
            return OfflinePenalty(lam, rep, True, first_trace, history, False, capped, reason)
    capped = tuple(int(v) + 1 for v in np.flatnonzero(lam >= cfg.lam_max))
    return OfflinePenalty(lam, max_repetitions, False, first_trace, history, False, capped,
                          f"still adapting after {max_repetitions} repetitions")


# --------------------------------------------------------------------------------------------
# closed form of the adapted (fixed-Λ) controller: K, J, I (eq. 2.18) and φ_c (eq. 4.7)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ControllerPolynomials:
    """I(q^-1) u(t) = K(q^-1) w(t) - J(q^-1) y(t) for a set-point held over the horizon."""

    K: np.ndarray
    J: np.ndarray
    I: np.ndarray
    gamma: np.ndarray  # first row of (G'G + Λ)^-1 G', k = N1..N2
    J_over_A: np.ndarray  # J = A·J_over_A
    psi: np.ndarray  # φ_c = A·C·ψ, ψ = AΔ + q^-1 Σγ_k H_{k+1} - (Σγ_k α^k) q^-d B
    k_dc: float  # K = k_dc·A·C


def gain_row(model: IOModel, horizons: Horizons, lam: np.ndarray) -> np.ndarray:
    G = step_matrix(model, horizons)
    return np.linalg.solve(G.T @ G + np.diag(np.asarray(lam, dtype=float)), G.T)[0]


def controller_polynomials(model: IOModel, horizons: Horizons, lam, alpha: float = 0.0) -> ControllerPolynomials:
    """Polynomial form of EPSAC/PAMPC with a fixed diagonal Λ (section 2.3, eq. 2.17–2.18).

    With B̄ = q^-d B, C/D = E_k + q^-k F_k/D (2.10) and B̄/(AΔ) = G + q^-(k+1) H_{k+1}/(AΔ)
    (2.14, here indexed by k+1 because the base input is held from u(t-1)):
        I = A C Δ + q^-1 C Σ γ_k H_{k+1} - B̄ Σ γ_k F_k
        J = A Σ γ_k F_k - A C Σ γ_k α^k        (the reference trajectory starts at y(t))
        K = A C Σ γ_k (1 - α^k)
    """
    gamma = gain_row(model, horizons, lam)
    A, Bd, C, D = model.A, model.Bd, model.C, model.D
    AD = mul(A, DELTA)
    sumF = np.zeros(1)
    sumH = np.zeros(1)
    s_alpha = 0.0
    s_one = 0.0
    for g, k in zip(gamma, range(horizons.N1, horizons.N2 + 1)):
        _, F = poly_div_long(C, D, k)
        _, H = poly_div_long(Bd, AD, k + 1)
        sumF = add(sumF, g * F)
        sumH = add(sumH, g * H)
        s_alpha += g * alpha**k
        s_one += g * (1.0 - alpha**k)
    AC = mul(A, C)
    I = add(mul(AC, DELTA), shift(mul(C, sumH), 1), -mul(Bd, sumF))
    Jr = add(sumF, -s_alpha * C)
    J = mul(A, Jr)
    K = s_one * AC
    psi = add(AD, shift(sumH, 1), -s_alpha * Bd)
    return ControllerPolynomials(K=K, J=J, I=I, gamma=gamma, J_over_A=Jr, psi=psi, k_dc=s_one)


def closed_loop_polynomial(model: IOModel, polys: ControllerPolynomials) -> np.ndarray:
    """φ_c = A·I + q^-d·B·J (eq. 4.7 / 2.21)."""
    return add(mul(model.A, polys.I), mul(model.Bd, polys.J))


def simulate_polynomial(model: IOModel, polys: ControllerPolynomials, w: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Closed loop of the polynomial controller I u = K w - J y with the model, from rest."""
    A, Bd = model.A, model.Bd
    I, J, K = polys.I, polys.J, polys.K
    T = len(w)
    y = np.zeros(T)
    u = np.zeros(T)
    w = np.asarray(w, dtype=float)

    def past(p, x, t, start):
        return sum(p[i] * x[t - i] for i in range(start, len(p)) if t - i >= 0)

    for t in range(T):
        y[t] = -past(A, y, t, 1) + past(Bd, u, t, 1)
        u[t] = (past(K, w, t, 0) - past(J, y, t, 0) - past(I, u, t, 1)) / I[0]
    return y, u


@dataclass(frozen=True)
class ClosedLoopAnalysis:
    """Linear analysis of the adapted (fixed-Λ) controller (eq. 4.7, 2.19–2.22).

    Margins and bandwidth come from :mod:`rtctl.control.linear.frequency` (analytic crossovers);
    ``L`` = q^-d B J/(A I) is the loop (controller C = J/I times the plant), T_y/w =
    q^-d B K/φ_c the set-point-to-output map for a set-point held over the horizon. Both are
    passed with the exactly cancelling factors removed (J = A·J_over_A, K/φ_c = k_dc/(ψ)),
    which keeps the polynomial degrees low for the analytic root finding.
    """

    polys: ControllerPolynomials
    phi_c: np.ndarray
    poles: np.ndarray
    stable: bool
    margins: Margins
    bandwidth_hz: float  # -3 dB frequency of T_y/w

    @property
    def modulus_margin(self) -> float:
        return self.margins.modulus_margin


def analyse_closed_loop(model: IOModel, horizons: Horizons, lam, alpha: float = 0.0) -> ClosedLoopAnalysis:
    """Closed-loop polynomial (eq. 4.7), its roots, margins and bandwidth for a fixed Λ."""
    polys = controller_polynomials(model, horizons, lam, alpha)
    phi = closed_loop_polynomial(model, polys)
    poles = roots_in_z(phi)
    Ts = model.Ts_s
    # the common factors A (in J) and A·C (in K and φ_c) cancel exactly: pass the reduced forms
    margins = stability_margins(mul(model.Bd, polys.J_over_A), polys.I, Ts)
    bw = bandwidth(polys.k_dc * model.Bd, polys.psi, Ts) / (2 * math.pi)
    return ClosedLoopAnalysis(polys, phi, poles, bool(np.all(np.abs(poles) < 1.0)), margins, bw)
