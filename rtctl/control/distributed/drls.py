"""Distributed recursive least squares with forgetting (thesis section 6.2.2, eq. 6.14).

Subsystem i's output is linear in its parameters and its neighbours':

    y_i(t) = φ_iᵀ(t) θ_i + φ_{i−}ᵀ(t) θ_{i−} + ν_i(t)                          (6.14)

RLS-1 updates θ_1 with the neighbours' latest θ_2(t−1) and communicates θ_1(t); RLS-2 then
updates θ_2 with θ_1(t); and so on at every sample (the same sequence as algorithm 9):

    ε_i = y_i − φ_iᵀ θ_i(t−1) − φ_{i−}ᵀ θ_{i−}
    K_i = P_i φ_i / (λ + φ_iᵀ P_i φ_i),  θ_i ← θ_i + K_i ε_i,  P_i ← (P_i − K_i φ_iᵀ P_i)/λ

with forgetting factor λ (0.98–1, thesis: 0.99). For a nonlinear model the regressor can be
the model's sensitivity: :func:`one_step_regressor` predicts y_i(t) one sample ahead from a
(measured) state with the current parameters and differentiates the prediction with respect
to them (a pseudo-linear regression; ε_i is then the one-step prediction error). The
hydrostat agents use a physical regression by default instead (the torque balance with the
measured pressures, :mod:`rtctl.apps.hydrostat.tasks`), which the model's other errors
cannot bias.

Guards (acceptance: a diverging RLS gives a bounded, reported fallback, never NaN):
* covariance windup — with poor excitation P grows like λ^−t; its trace is capped at
  ``P_max`` (the covariance is rescaled, ``cov_limited``);
* estimates are projected onto [theta_min, theta_max] (``projected``);
* a non-finite regressor/error, or a non-finite update, leaves θ and P unchanged (``rejected``);
  a non-finite or non-positive-definite P is reset to P0 (``reset``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.control.models.mimo_model import MIMOModel
from rtctl.errors import ModelError


@dataclass(frozen=True)
class RLSConfig:
    forgetting: float = 0.99  # λ (thesis section 6.3.4)
    P0: float = 1.0  # initial covariance P0·I (prior variance of θ)
    P_max: float = 1e3  # cap on trace(P) (windup guard)
    theta_min: float = -math.inf
    theta_max: float = math.inf

    def __post_init__(self):
        for k in ("forgetting", "P0", "P_max", "theta_min", "theta_max"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ModelError(f"RLS {k} must be a number, got {v!r}")
        if not 0.0 < self.forgetting <= 1.0:
            raise ModelError(f"RLS forgetting factor must be in (0, 1] (thesis: 0.98..1), got {self.forgetting}")
        if not (math.isfinite(self.P0) and self.P0 > 0):
            raise ModelError(f"RLS P0 must be a finite number > 0, got {self.P0}")
        if not (math.isfinite(self.P_max) and self.P_max >= self.P0):
            raise ModelError(f"RLS P_max must be finite and >= P0 = {self.P0}, got {self.P_max}")
        if not self.theta_min < self.theta_max:
            raise ModelError(f"RLS theta_min ({self.theta_min}) must be < theta_max ({self.theta_max})")


@dataclass
class RLSStep:
    theta: np.ndarray
    error: float  # prediction error ε before the update
    P_trace: float
    cov_limited: bool = False
    projected: bool = False
    rejected: bool = False
    reset: bool = False


class RLS:
    """Exponentially weighted RLS for one subsystem's parameter vector θ_i."""

    def __init__(self, theta0, config: RLSConfig = RLSConfig()):
        if not isinstance(config, RLSConfig):
            raise ModelError(f"config must be an RLSConfig, got {type(config).__name__}")
        theta0 = np.asarray(theta0, dtype=float).reshape(-1)
        if theta0.size == 0 or not np.all(np.isfinite(theta0)):
            raise ModelError(f"theta0 must be a non-empty finite vector, got {theta0}")
        self.cfg = config
        self.theta0 = np.clip(theta0, config.theta_min, config.theta_max)
        self.reset()
        self.counts = {"cov_limited": 0, "projected": 0, "rejected": 0, "reset": 0}

    def reset(self) -> None:
        self.theta = self.theta0.copy()
        self.P = self.cfg.P0 * np.eye(self.theta.size)

    def update(self, phi, error: float) -> RLSStep:
        """One update with regressor φ_i and prediction error ε_i = y_i − (prediction with θ(t−1))."""
        cfg = self.cfg
        phi = np.asarray(phi, dtype=float).reshape(self.theta.size)
        st = RLSStep(self.theta.copy(), float(error), float(np.trace(self.P)))
        if not (np.all(np.isfinite(phi)) and math.isfinite(error)):
            st.rejected = True
            self.counts["rejected"] += 1
            return st
        P = self.P
        Pphi = P @ phi
        denom = cfg.forgetting + float(phi @ Pphi)
        K = Pphi / denom
        theta = self.theta + K * error
        P_new = (P - np.outer(K, Pphi)) / cfg.forgetting
        P_new = 0.5 * (P_new + P_new.T)
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(P_new))):
            st.rejected = True
            self.counts["rejected"] += 1
            return st
        if np.min(np.linalg.eigvalsh(P_new)) <= 0:
            P_new = cfg.P0 * np.eye(theta.size)
            st.reset = True
            self.counts["reset"] += 1
        tr = float(np.trace(P_new))
        if tr > cfg.P_max:
            P_new *= cfg.P_max / tr
            st.cov_limited = True
            self.counts["cov_limited"] += 1
        clipped = np.clip(theta, cfg.theta_min, cfg.theta_max)
        if np.any(clipped != theta):
            st.projected = True
            self.counts["projected"] += 1
        self.theta = clipped
        self.P = P_new
        st.theta = clipped.copy()
        st.P_trace = float(np.trace(P_new))
        return st


def one_step_regressor(model: MIMOModel, z, u, d, theta, output: int, params, rel_step: float = 1e-3) -> tuple[float, np.ndarray]:
    """(ŷ_output(t), φ): the model's one-sample prediction of one output from state ``z`` with
    inputs ``u`` and parameters ``theta``, and its sensitivity to the parameters ``params``
    (forward differences, step ``rel_step``·max(1, |θ_p|)), in one batched simulation."""
    params = list(params)
    theta = np.asarray(theta, dtype=float).reshape(model.n_params)
    TH = np.repeat(theta[None, :], 1 + len(params), axis=0)
    eps = rel_step * np.maximum(1.0, np.abs(theta[params]))
    for a, p in enumerate(params):
        TH[1 + a, p] += eps[a]
    U = np.repeat(np.asarray(u, dtype=float).reshape(1, 1, model.n_inputs), 1 + len(params), axis=0)
    with np.errstate(all="ignore"):
        Y = model.simulate(z, U, d, TH)[:, 0, output]
    return float(Y[0]), (Y[1:] - Y[0]) / eps


class DistributedRLS:
    """The sequence of section 6.2.2 for agents with linear regressions (eq. 6.14).

    ``step(y, Phi)``: ``y[i]`` the measurement of subsystem i, ``Phi[i]`` its full regressor
    row over the stacked parameters [θ_1, θ_2, ...]; agent i updates its own block with the
    newest blocks of the others (those earlier in the sequence already updated this sample).
    """

    def __init__(self, blocks: list[slice], theta0, config: RLSConfig = RLSConfig()):
        theta0 = np.asarray(theta0, dtype=float).reshape(-1)
        self.blocks = blocks
        self.agents = [RLS(theta0[b], config) for b in blocks]

    @property
    def theta(self) -> np.ndarray:
        return np.concatenate([a.theta for a in self.agents])

    def step(self, y, Phi) -> list[RLSStep]:
        y = np.asarray(y, dtype=float)
        Phi = np.asarray(Phi, dtype=float)
        out = []
        for i, (b, agent) in enumerate(zip(self.blocks, self.agents)):
            th = self.theta
            e = float(y[i] - Phi[i] @ th)  # uses θ_i(t−1) and the others' newest
            out.append(agent.update(Phi[i, b], e))
        return out
