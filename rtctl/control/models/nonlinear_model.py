"""Nonlinear prediction models for NEPSAC (thesis section 5.1–5.2): callables in, arrays out.

A prediction model is a discrete-time SISO map at the controller's sampling time ``Ts_s``::

    x(k+1) = F(t_k, x(k), u(k)),      y(k) = h(t_k, x(k))          (strictly proper)

``u(k)`` is held constant over ``[t_k, t_k + Ts_s)`` (zero-order hold) and the output has no
direct feedthrough (the nonlinear counterpart of EPSAC's ``B[0] = 0``), so ``y(t+1)`` is the
first output the input ``u(t)`` can move.

Three ways to give one, all python-control style (``control/nlsys.py``: systems as pure
functions ``f(t, x, u, params)`` with an explicit time base):

* :class:`ContinuousModel` — ``updfcn(t, x, u, params) -> dx/dt`` and an output map
  ``outfcn(t, x, u, params) -> y``, integrated by fixed-step RK4 with ``n_substeps`` per
  sample;
* :class:`DiscreteModel` — ``updfcn(t, x, u, params) -> x(k+1)`` and the output map;
* :func:`narx_model` — a nonlinear input-output model ``y(t+1) = f_y(y(t).., u(t)..)``
  turned into a state-space one by the shift register of remark 5.1.1;
  :func:`from_iomodel` does that for a linear :class:`~rtctl.control.models.iomodel.IOModel`.

Batches: NEPSAC simulates several input sequences at once (the base and its finite-difference
perturbations). A model flagged ``vectorized=True`` receives ``x`` of shape ``(n_states, B)``
and ``u`` of shape ``(1, B)`` and must return ``(n_states, B)`` (resp. ``(B,)`` outputs);
otherwise it receives 1-D ``x`` of shape ``(n_states,)`` and ``u`` of shape ``(1,)`` and is
called once per batch member. Nothing here reads a clock or keeps module state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from rtctl.errors import ModelError

UpdateFn = Callable[[float, np.ndarray, np.ndarray, Any], np.ndarray]
OutputFn = Callable[[float, np.ndarray, np.ndarray, Any], Any]


class NonlinearModel:
    """Common part: batched simulation over a horizon from a given state.

    Subclasses implement :meth:`_step_batch` (``(nx, B)`` states, ``(B,)`` inputs) and
    :meth:`_output_batch`. Every method is pure: the model keeps no trajectory state; the
    caller (NEPSAC) owns the current state ``x``.
    """

    n_states: int
    Ts_s: float
    x0: np.ndarray
    params: Any
    vectorized: bool
    u_unit: str
    y_unit: str
    name: str

    # -- hooks -----------------------------------------------------------------------------
    def _step_batch(self, t: float, X: np.ndarray, u: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def _output_batch(self, t: float, X: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    # -- public ----------------------------------------------------------------------------
    def advance(self, t: float, x: np.ndarray, u: float) -> np.ndarray:
        """x(k+1) from x(k) at time t with u(k) held over one sample."""
        X = np.asarray(x, dtype=float).reshape(self.n_states, 1)
        return self._step_batch(float(t), X, np.array([float(u)]))[:, 0].copy()

    def output(self, t: float, x: np.ndarray) -> float:
        """y(k) = h(t_k, x(k))."""
        X = np.asarray(x, dtype=float).reshape(self.n_states, 1)
        return float(self._output_batch(float(t), X)[0])

    def simulate(self, t0: float, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Outputs y(t0+Ts) .. y(t0+N·Ts) for each input sequence u(t0) .. u(t0+(N-1)Ts).

        ``U`` has shape ``(B, N)`` (or ``(N,)`` for one sequence, then the result is 1-D).
        All sequences start from the same state ``x0``. Non-finite values are returned as they
        come (the caller decides); exceptions of the user callables propagate.
        """
        U = np.asarray(U, dtype=float)
        single = U.ndim == 1
        U2 = U[None, :] if single else U
        B, N = U2.shape
        X = np.repeat(np.asarray(x0, dtype=float).reshape(self.n_states, 1), B, axis=1)
        Y = np.empty((B, N))
        Ts = self.Ts_s
        for k in range(N):
            t = t0 + k * Ts
            X = self._step_batch(t, X, U2[:, k])
            Y[:, k] = self._output_batch(t + Ts, X)
        return Y[0] if single else Y

    # -- helpers for subclasses ------------------------------------------------------------
    def _call_update(self, fn: UpdateFn, t: float, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        if self.vectorized:
            out = np.asarray(fn(t, X, u[None, :], self.params), dtype=float)
            return out.reshape(self.n_states, X.shape[1])
        out = np.empty_like(X)
        for b in range(X.shape[1]):
            out[:, b] = np.asarray(fn(t, X[:, b], u[b : b + 1], self.params), dtype=float).reshape(self.n_states)
        return out

    def _call_output(self, fn: OutputFn, t: float, X: np.ndarray) -> np.ndarray:
        B = X.shape[1]
        if self.vectorized:
            return np.asarray(fn(t, X, np.zeros((1, B)), self.params), dtype=float).reshape(B)
        return np.array([float(np.asarray(fn(t, X[:, b], np.zeros(1), self.params)).reshape(-1)[0]) for b in range(B)])


def _check_common(x0, Ts_s: float) -> np.ndarray:
    if not (isinstance(Ts_s, (int, float)) and math.isfinite(Ts_s) and Ts_s > 0):
        raise ModelError(f"Ts_s must be a finite number > 0, got {Ts_s}")
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.size == 0:
        raise ModelError("x0 must have at least one state")
    if not np.all(np.isfinite(x0)):
        raise ModelError(f"x0 must be finite, got {x0}")
    return x0


def _check_no_feedthrough(model: NonlinearModel, outfcn: OutputFn) -> None:
    """The output map must not depend on u (strictly proper model, as EPSAC's B[0] = 0)."""
    X = model.x0.reshape(model.n_states, 1)
    probes = []
    for u in (0.0, 1.0, -3.0):
        U = np.full((1, 1), u) if model.vectorized else np.full(1, u)
        x = X if model.vectorized else X[:, 0]
        probes.append(float(np.asarray(outfcn(0.0, x, U, model.params), dtype=float).reshape(-1)[0]))
    if not np.allclose(probes, probes[0], rtol=1e-12, atol=1e-12):
        raise ModelError(
            "outfcn depends on u (direct feedthrough): NEPSAC needs a strictly proper model, "
            "y(k) = h(t, x(k)) — move the input's effect into the state update"
        )


@dataclass(frozen=True, eq=False)
class ContinuousModel(NonlinearModel):
    """dx/dt = updfcn(t, x, u, params), y = outfcn(t, x, u, params); RK4, ZOH input.

    ``n_substeps`` RK4 steps of ``Ts_s / n_substeps`` per sample.
    """

    updfcn: UpdateFn
    outfcn: OutputFn
    x0: np.ndarray
    Ts_s: float
    params: Any = None
    n_substeps: int = 1
    vectorized: bool = False
    u_unit: str = "1"
    y_unit: str = "1"
    name: str = "model"
    n_states: int = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "x0", _check_common(self.x0, self.Ts_s))
        object.__setattr__(self, "n_states", int(self.x0.size))
        if int(self.n_substeps) != self.n_substeps or self.n_substeps < 1:
            raise ModelError(f"n_substeps must be a positive integer, got {self.n_substeps}")
        _check_no_feedthrough(self, self.outfcn)

    def _step_batch(self, t: float, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        n = int(self.n_substeps)
        h = self.Ts_s / n
        f = self.updfcn
        for i in range(n):
            ti = t + i * h
            k1 = self._call_update(f, ti, X, u)
            k2 = self._call_update(f, ti + 0.5 * h, X + (0.5 * h) * k1, u)
            k3 = self._call_update(f, ti + 0.5 * h, X + (0.5 * h) * k2, u)
            k4 = self._call_update(f, ti + h, X + h * k3, u)
            X = X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return X

    def _output_batch(self, t: float, X: np.ndarray) -> np.ndarray:
        return self._call_output(self.outfcn, t, X)


@dataclass(frozen=True, eq=False)
class DiscreteModel(NonlinearModel):
    """x(k+1) = updfcn(t_k, x(k), u(k), params), y(k) = outfcn(t_k, x(k), u, params)."""

    updfcn: UpdateFn
    outfcn: OutputFn
    x0: np.ndarray
    Ts_s: float
    params: Any = None
    vectorized: bool = False
    u_unit: str = "1"
    y_unit: str = "1"
    name: str = "model"
    n_states: int = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "x0", _check_common(self.x0, self.Ts_s))
        object.__setattr__(self, "n_states", int(self.x0.size))
        _check_no_feedthrough(self, self.outfcn)

    def _step_batch(self, t: float, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self._call_update(self.updfcn, t, X, u)

    def _output_batch(self, t: float, X: np.ndarray) -> np.ndarray:
        return self._call_output(self.outfcn, t, X)


@dataclass(frozen=True)
class NARXParams:
    """What :func:`narx_model` stores in ``params``: the user's f_y, its lags and params."""

    fy: Callable[[np.ndarray, np.ndarray, Any], Any]
    n_y: int
    n_u: int
    user: Any


def _narx_update(t, x, u, p: NARXParams):
    # x = [y(t) .. y(t-n_y+1), u(t-1) .. u(t-n_u+1)]  (remark 5.1.1), u = u(t)
    x = np.asarray(x, dtype=float)
    n_y, n_u = p.n_y, p.n_u
    y_lags = x[:n_y]
    u_lags = np.concatenate([np.atleast_2d(u) if x.ndim == 2 else np.atleast_1d(u), x[n_y:]], axis=0)
    y_next = np.asarray(p.fy(y_lags, u_lags, p.user), dtype=float)
    new = np.empty_like(x)
    new[0] = y_next
    new[1:n_y] = x[: n_y - 1]
    if n_u > 1:
        new[n_y] = u_lags[0]
        new[n_y + 1 :] = x[n_y : n_y + n_u - 2]
    return new


def _narx_output(t, x, u, p: NARXParams):
    return np.asarray(x)[0]


def narx_model(
    fy: Callable[[np.ndarray, np.ndarray, Any], Any],
    n_y: int,
    n_u: int,
    Ts_s: float,
    *,
    y0: float = 0.0,
    u0: float = 0.0,
    params: Any = None,
    vectorized: bool = False,
    u_unit: str = "1",
    y_unit: str = "1",
    name: str = "narx",
) -> DiscreteModel:
    """Nonlinear input-output model ``y(t+1) = fy(y_lags, u_lags, params)`` (remark 5.1.1).

    ``y_lags = [y(t), .., y(t-n_y+1)]`` and ``u_lags = [u(t), .., u(t-n_u+1)]`` (arrays of
    shape ``(n_y,)``/``(n_u,)``, or ``(n_y, B)``/``(n_u, B)`` when ``vectorized``). The state
    is the shift register ``x(t) = [y(t), .., y(t-n_y+1), u(t-1), .., u(t-n_u+1)]`` and the
    output is its first element, so the model is strictly proper by construction. The
    initial state holds ``y0`` and ``u0`` in every lag.
    """
    for k, v in (("n_y", n_y), ("n_u", n_u)):
        if int(v) != v or v < 1:
            raise ModelError(f"{k} must be a positive integer, got {v}")
    x0 = np.concatenate([np.full(int(n_y), float(y0)), np.full(int(n_u) - 1, float(u0))])
    p = NARXParams(fy, int(n_y), int(n_u), params)
    return DiscreteModel(
        _narx_update, _narx_output, x0, Ts_s, params=p, vectorized=vectorized,
        u_unit=u_unit, y_unit=y_unit, name=name,
    )


def _linear_fy(y_lags, u_lags, coeffs):
    a, b = coeffs
    return -(a @ y_lags) + b @ u_lags


def from_iomodel(model, *, u0: float = 0.0, y0: float | None = None) -> DiscreteModel:
    """The deterministic part ŷ = q^-d B/A u of an :class:`IOModel` as a NEPSAC model.

    ``y(t+1) = -a1 y(t) - .. - a_na y(t-na+1) + b1 u(t) + .. + b_nb u(t-nb+1)`` with the
    delay absorbed in ``q^-d B``. Starts at rest at ``u0`` (``y0`` defaults to the static
    gain times ``u0``, as EPSAC's memory does).
    """
    A = np.asarray(model.A, dtype=float)
    Bd = np.asarray(model.Bd, dtype=float)
    a = A[1:] if A.size > 1 else np.zeros(1)
    b = Bd[1:]
    if y0 is None:
        g = model.dc_gain()
        y0 = g * u0 if math.isfinite(g) else 0.0
    return narx_model(
        _linear_fy, max(a.size, 1), max(b.size, 1), model.Ts_s, y0=y0, u0=u0,
        params=(a, b), vectorized=True, u_unit=model.u_unit, y_unit=model.y_unit, name="iomodel",
    )
