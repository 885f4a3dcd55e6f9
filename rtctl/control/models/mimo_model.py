"""Multi-input multi-output nonlinear prediction models (thesis eq. 6.2–6.4): arrays in, arrays out.

A plant-wide model at the controllers' sampling time ``Ts_s``::

    x(k+1) = F(x(k), u(k), d, θ),      y(k) = h(x(k))          (strictly proper, eq. 6.3–6.4)

with ``u`` the n_u manipulated inputs (zero-order hold), ``d`` measured disturbances held over
the horizon (e.g. load torques) and ``θ`` model parameters a learner may update (eq. 6.14).
Distributed and centralised NEPSAC (:mod:`rtctl.control.distributed.dnmpc`, :mod:`rtctl.control.distributed.cnmpc`)
simulate batches of input trajectories — the base and its finite-difference perturbations —
from the same state, each batch member with its own θ if asked (for regressors).

:class:`ContinuousMIMOModel` integrates ``rhs(X, U, D, TH) -> dX/dt`` on ``(n, B)`` numpy
arrays by fixed-step RK4 with ``n_substeps`` per sample (python-control's ``f(t, x, u,
params)`` style, batched). Small models may subclass :class:`MIMOModel` and implement
:meth:`MIMOModel._simulate` with scalar arithmetic, which is several times faster for the
batches of 2–3 that NEPSAC uses (see :mod:`plants.hydrostat`). Nothing here reads a clock or
keeps state: the caller owns ``x``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rtctl.errors import ModelError

RhsFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
OutFn = Callable[[np.ndarray], np.ndarray]


class MIMOModel:
    """Common interface: :meth:`simulate`, :meth:`advance`, :meth:`output`."""

    n_states: int
    n_inputs: int
    n_outputs: int
    n_disturbances: int
    n_params: int
    Ts_s: float
    x0: np.ndarray
    theta0: np.ndarray
    d0: np.ndarray
    input_units: tuple[str, ...]
    output_units: tuple[str, ...]

    # -- hooks -----------------------------------------------------------------------------
    def _simulate(self, x: np.ndarray, U: np.ndarray, d: np.ndarray, TH: np.ndarray) -> np.ndarray:  # pragma: no cover
        """Y (B, N, n_y) from x (n_x,), U (B, N, n_u), d (n_d,), TH (B, n_p)."""
        raise NotImplementedError

    def _output(self, X: np.ndarray) -> np.ndarray:  # pragma: no cover
        """y (n_y, B) from X (n_x, B)."""
        raise NotImplementedError

    def _advance(self, x: np.ndarray, u: np.ndarray, d: np.ndarray, th: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    # -- public ----------------------------------------------------------------------------
    def simulate(self, x, U, d=None, theta=None) -> np.ndarray:
        """Outputs y(t+1..t+N) for each input trajectory ``U[b]`` of shape (N, n_u).

        ``theta`` is (n_p,) for all members or (B, n_p) one per member. Non-finite values are
        returned as they come; exceptions propagate (the controllers contain them).
        """
        U = np.asarray(U, dtype=float)
        if U.ndim != 3 or U.shape[2] != self.n_inputs:
            raise ModelError(f"U must have shape (B, N, {self.n_inputs}), got {U.shape}")
        B = U.shape[0]
        x = np.asarray(x, dtype=float).reshape(self.n_states)
        d = self.d0 if d is None else np.asarray(d, dtype=float).reshape(self.n_disturbances)
        th = self.theta0 if theta is None else np.asarray(theta, dtype=float)
        TH = np.broadcast_to(th.reshape(-1, self.n_params) if th.ndim == 2 else th.reshape(1, self.n_params), (B, self.n_params))
        return self._simulate(x, U, d, TH)

    def advance(self, x, u, d=None, theta=None) -> np.ndarray:
        """x(k+1) from x(k) with u(k) held over one sample."""
        x = np.asarray(x, dtype=float).reshape(self.n_states)
        u = np.asarray(u, dtype=float).reshape(self.n_inputs)
        d = self.d0 if d is None else np.asarray(d, dtype=float).reshape(self.n_disturbances)
        th = self.theta0 if theta is None else np.asarray(theta, dtype=float).reshape(self.n_params)
        return self._advance(x, u, d, th)

    def output(self, x) -> np.ndarray:
        """y(k) = h(x(k)), shape (n_y,)."""
        X = np.asarray(x, dtype=float).reshape(self.n_states, 1)
        return np.asarray(self._output(X), dtype=float).reshape(self.n_outputs)


def _check_vec(v, name: str, n: int | None = None) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if n is not None and a.size != n:
        raise ModelError(f"{name} must have {n} entries, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{name} must be finite, got {a}")
    return a


@dataclass(frozen=True, eq=False)
class ContinuousMIMOModel(MIMOModel):
    """dX/dt = rhs(X, U, D, TH) on (n, B) arrays, y = out(X); RK4 with ZOH inputs.

    ``rhs`` receives X (n_x, B), U (n_u, B), D (n_d, 1) and TH (n_p, B) and returns (n_x, B);
    ``out`` receives X (n_x, B) and returns (n_y, B).
    """

    rhs: RhsFn
    out: OutFn
    x0: np.ndarray
    Ts_s: float
    n_inputs: int
    n_outputs: int
    theta0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    d0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_substeps: int = 1
    input_units: tuple[str, ...] = ()
    output_units: tuple[str, ...] = ()
    n_states: int = field(init=False)
    n_params: int = field(init=False)
    n_disturbances: int = field(init=False)

    def __post_init__(self):
        if not (isinstance(self.Ts_s, (int, float)) and math.isfinite(self.Ts_s) and self.Ts_s > 0):
            raise ModelError(f"Ts_s must be a finite number > 0, got {self.Ts_s}")
        if int(self.n_substeps) != self.n_substeps or self.n_substeps < 1:
            raise ModelError(f"n_substeps must be a positive integer, got {self.n_substeps}")
        for k in ("n_inputs", "n_outputs"):
            v = getattr(self, k)
            if int(v) != v or v < 1:
                raise ModelError(f"{k} must be a positive integer, got {v}")
        object.__setattr__(self, "x0", _check_vec(self.x0, "x0"))
        object.__setattr__(self, "theta0", _check_vec(self.theta0, "theta0"))
        object.__setattr__(self, "d0", _check_vec(self.d0, "d0"))
        object.__setattr__(self, "n_states", int(self.x0.size))
        object.__setattr__(self, "n_params", int(self.theta0.size))
        object.__setattr__(self, "n_disturbances", int(self.d0.size))
        y = np.asarray(self.out(self.x0.reshape(-1, 1)), dtype=float)
        if y.shape != (self.n_outputs, 1):
            raise ModelError(f"out(X) must return shape (n_outputs, B) = ({self.n_outputs}, 1), got {y.shape}")

    def _rk4(self, X, Uk, D, TH, h):
        f = self.rhs
        k1 = f(X, Uk, D, TH)
        k2 = f(X + (0.5 * h) * k1, Uk, D, TH)
        k3 = f(X + (0.5 * h) * k2, Uk, D, TH)
        k4 = f(X + h * k3, Uk, D, TH)
        return X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def _simulate(self, x, U, d, TH):
        B, N, _ = U.shape
        X = np.repeat(x.reshape(-1, 1), B, axis=1)
        D = d.reshape(-1, 1)
        THT = np.ascontiguousarray(TH.T)
        h = self.Ts_s / self.n_substeps
        Y = np.empty((B, N, self.n_outputs))
        for k in range(N):
            Uk = np.ascontiguousarray(U[:, k, :].T)
            for _ in range(self.n_substeps):
                X = self._rk4(X, Uk, D, THT, h)
            Y[:, k, :] = self._output(X).T
        return Y

    def _advance(self, x, u, d, th):
        X = x.reshape(-1, 1)
        h = self.Ts_s / self.n_substeps
        for _ in range(self.n_substeps):
            X = self._rk4(X, u.reshape(-1, 1), d.reshape(-1, 1), th.reshape(-1, 1), h)
        return X[:, 0].copy()

    def _output(self, X):
        return np.asarray(self.out(X), dtype=float)
