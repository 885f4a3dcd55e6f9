"""Plant-wide prediction and the cooperative global cost (thesis eq. 6.6–6.8, 6.11).

Every controller of chapter 6 — each DNMPC agent and the centralised NEPSAC — holds a copy of
the plant-wide model (remark 6.2.1) and evaluates the same global cost

    V = Σ_i (R_i − Y_i)ᵀ (R_i − Y_i)                                         (6.11)

over the prediction window N1..N2 of every output i, where Y_i = Ȳ_i + Σ_j G_ij U_j (6.7):
the base response Ȳ (model response to the base inputs U_base, plus the predicted
disturbance n_i(t+k|t)) and the optimising part, the convolution of the input increments
with the impulse/step responses G_ij. In the nonlinear case G is the Jacobian of the
prediction with respect to the input moves, obtained here by finite differences around the
base trajectory in the same batched simulation (NEPSAC's trick, eq. 5.2–5.3).

An input trajectory is given by its Nu moves per input, ``moves[j, m]`` = u_j(t+m|t); after
the control horizon the last move is held (Δu = 0, eq. 2.5). A pulse perturbs moves
m < Nu − 1, a step the held last one.

:class:`SampleContext` is what a controller knows at sample t (model state, measured
disturbances, parameters, disturbance predictions, references); :class:`PlantwidePredictor`
turns moves into predictions, costs and G columns. Pure numerics, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.control.linear.epsac import Horizons
from rtctl.control.models.mimo_model import MIMOModel
from rtctl.errors import ModelError


@dataclass
class SampleContext:
    """What the controller knows at sample t (all arrays owned by the caller)."""

    x: np.ndarray  # model state x(t)
    d: np.ndarray  # measured disturbances, held over the horizon
    theta: np.ndarray  # model parameters
    noise: np.ndarray  # (n_y, N2): predicted disturbance n_i(t+k|t), k = 1..N2
    R: np.ndarray  # (n_y, n_pred): references r_i(t+k|t), k = N1..N2


def references(y_now: np.ndarray, w: np.ndarray, horizons: Horizons, alpha: float) -> np.ndarray:
    """(n_y, n_pred): r_i(t+k|t) = α r_i(t+k−1|t) + (1 − α) w_i, r_i(t|t) = y_i(t) (eq. 2.5).

    The recursion of :func:`rtctl.control.linear.epsac.reference_trajectory` run on all outputs at
    once (same operations in the same order, so bit-identical to it): O(n_y) numpy work per
    call instead of n_y Python calls, which made M agents' contexts cost O(M²).
    """
    y = np.asarray(y_now, dtype=float).reshape(-1)
    w = np.asarray(w, dtype=float).reshape(-1)
    if y.shape != w.shape:
        raise ModelError(f"references: {y.size} outputs but {w.size} set-points")
    if alpha == 0.0 and all(map(math.isfinite, y.tolist())):  # np.isfinite(y).all() without numpy's call chain
        # 0·r + 1·w = w exactly for finite r: the step to the set-point without the recursion
        return w[:, None].repeat(horizons.N2 - horizons.N1 + 1, axis=1)  # the method: np.repeat's result
    r = np.empty((w.size, horizons.N2))
    prev = y
    for k in range(horizons.N2):
        prev = alpha * prev + (1.0 - alpha) * w
        r[:, k] = prev
    return r[:, horizons.N1 - 1 : horizons.N2]


# Up to this many perturbed inputs, the Nu = 1 Jacobian takes its steps on Python floats and
# perturbs the batch entry by entry (cheaper than numpy's calls on a few numbers); more (CNMPC on
# a long chain) the numpy form: measured crossover about 16 inputs (branch dnmpcfast21).
HELD_SCALAR_INPUTS = 8


class PlantwidePredictor:
    """Predictions, the global cost and G columns of a plant-wide :class:`MIMOModel`."""

    def __init__(self, model: MIMOModel, horizons: Horizons, *, u_min, u_max, fd_step: float = 1e-4,
                 fd_scale: float = 1.0):
        if not isinstance(model, MIMOModel):
            raise ModelError(f"model must be a MIMOModel, got {type(model).__name__}")
        if not isinstance(horizons, Horizons):
            raise ModelError(f"horizons must be a Horizons(N1, N2, Nu), got {horizons!r}")
        nu = model.n_inputs
        lo = np.broadcast_to(np.asarray(u_min, dtype=float), (nu,)).copy()
        hi = np.broadcast_to(np.asarray(u_max, dtype=float), (nu,)).copy()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ModelError(f"input bounds must be finite with u_min < u_max, got {lo} .. {hi}")
        for k, v in (("fd_step", fd_step), ("fd_scale", fd_scale)):
            if not (math.isfinite(v) and v > 0):
                raise ModelError(f"{k} must be a finite number > 0, got {v}")
        self.model = model
        self.hz = horizons
        self.u_min, self.u_max = lo, hi
        self._lo_col, self._hi_col = lo[:, None], hi[:, None]  # clip_moves' bounds as columns, made once
        self.fd_step = float(fd_step)
        self.fd_scale = float(fd_scale)
        self.numpy_arithmetic = bool(getattr(model, "numpy_arithmetic", True))

    @property
    def n_inputs(self) -> int:
        return self.model.n_inputs

    @property
    def n_outputs(self) -> int:
        return self.model.n_outputs

    def expand(self, moves: np.ndarray) -> np.ndarray:
        """(B, n_u, Nu) moves -> (B, N2, n_u) input trajectories, last move held."""
        hz = self.hz
        if hz.Nu == 1:
            return moves.transpose(0, 2, 1).repeat(hz.N2, axis=1)  # ndarray.repeat: np.repeat without its wrapper
        B = moves.shape[0]
        U = np.empty((B, hz.N2, moves.shape[1]))
        U[:, : hz.Nu, :] = moves.transpose(0, 2, 1)
        U[:, hz.Nu :, :] = moves[:, None, :, -1]
        return U

    def predict(self, ctx: SampleContext, moves: np.ndarray) -> np.ndarray:
        """Ȳ (B, n_y, n_pred) of a batch of moves (B, n_u, Nu): model + disturbance."""
        hz = self.hz
        if self.numpy_arithmetic:
            with np.errstate(all="ignore"):
                Y = self.model.simulate(ctx.x, self.expand(moves), ctx.d, ctx.theta)  # (B, N2, n_y)
        else:  # scalar-arithmetic model: numpy's error state does not apply (saves its enter/exit)
            Y = self.model.simulate(ctx.x, self.expand(moves), ctx.d, ctx.theta)
        Y = Y.transpose(0, 2, 1) + ctx.noise[None, :, :]
        return Y[:, :, hz.N1 - 1 : hz.N2]

    def cost(self, ctx: SampleContext, Ybar: np.ndarray) -> np.ndarray:
        """Global tracking cost (6.11) of each member of Ȳ (B, n_y, n_pred); inf if not finite."""
        E = ctx.R[None, :, :] - Ybar
        V = np.einsum("bij,bij->b", E, E)
        if V.shape[0] == 1 and math.isfinite(V[0]):  # one member (a candidate): a scalar test
            return V
        if np.isfinite(V).all():
            return V
        return np.where(np.isfinite(V), V, np.inf)

    def fd_steps(self, moves: np.ndarray, inputs) -> np.ndarray:
        """Finite-difference step per (input, move), into the admissible side of the bounds."""
        inputs = list(inputs)
        sub = moves[inputs]
        eps = self.fd_step * np.maximum(self.fd_scale, np.abs(sub))
        hi = self.u_max[inputs][:, None]
        return np.where(sub + eps > hi, -eps, eps)

    def base_and_jacobian(self, ctx: SampleContext, moves: np.ndarray, inputs,
                          known: tuple[np.ndarray, float] | None = None) -> tuple[np.ndarray, float, np.ndarray]:
        """(Ȳ (n_y, n_pred), V, G) at the base ``moves`` (n_u, Nu).

        G has one column per (input in ``inputs``, move m), in that order, and rows ordered
        output by output (Ȳ.ravel() order): the G_ij blocks of eq. 6.7 for the listed inputs.
        One batched simulation of 1 + len(inputs)·Nu trajectories; with ``known`` = (Ȳ, V) of
        these very ``moves`` in this very context (an LM iterate whose candidate was just
        simulated and accepted), the base is not simulated again: len(inputs)·Nu trajectories,
        and the same Ȳ, V and G (the model is deterministic per batch member).
        """
        Nu = self.hz.Nu
        inputs = list(inputs)
        if Nu == 1:
            if len(inputs) > HELD_SCALAR_INPUTS:
                return self._base_and_jacobian_held(ctx, moves, inputs, known, self.fd_steps(moves, inputs)[:, 0])
            held = self._held_steps(moves, inputs)
            if held is not None:
                return self._base_and_jacobian_held(ctx, moves, inputs, known, held)
        eps = self.fd_steps(moves, inputs)
        n_col = len(inputs) * Nu
        off = 1 if known is None else 0
        batch = moves[None, :, :].repeat(off + n_col, axis=0)
        col = off - 1
        for a, j in enumerate(inputs):
            for m in range(Nu):
                col += 1
                if m < Nu - 1:
                    batch[col, j, m] += eps[a, m]  # pulse: δu_j(t+m) only
                else:
                    batch[col, j, m:] += eps[a, m]  # step: the last move is held
        return self._simulate_batch(ctx, batch, known, n_col, eps.reshape(-1))

    def _held_steps(self, moves: np.ndarray, inputs: list) -> list | None:
        """:meth:`fd_steps` for Nu = 1 on Python floats (same products and comparison, so the
        same steps), or None if a move is not finite (then the numpy form, NaN semantics)."""
        eps = []
        fd_step, fd_scale = self.fd_step, self.fd_scale
        for j in inputs:
            m = float(moves[j, 0])
            if not math.isfinite(m):
                return None
            e = fd_step * max(fd_scale, abs(m))  # np.maximum of two finite numbers: the larger one
            eps.append(-e if m + e > self.u_max[j] else e)
        return eps

    def _base_and_jacobian_held(self, ctx: SampleContext, moves: np.ndarray, inputs: list, known, eps):
        """:meth:`base_and_jacobian` for Nu = 1 (every perturbation a step of the held move):
        the same batch, simulation and G, without the per-move loop of the general form (each
        perturbed entry gets its one addition, so the batch is the same)."""
        n_col = len(inputs)
        off = 1 if known is None else 0
        batch = moves[None, :, :].repeat(off + n_col, axis=0)
        if n_col > HELD_SCALAR_INPUTS:
            batch[np.arange(off, off + n_col), inputs, 0] += eps
        else:
            for a, j in enumerate(inputs):
                batch[off + a, j, 0] += eps[a]
        return self._simulate_batch(ctx, batch, known, n_col, np.array(eps))

    def _simulate_batch(self, ctx: SampleContext, batch: np.ndarray, known, n_col: int, eps_cols: np.ndarray):
        """Simulate the batch (the base first unless ``known`` = (base, V)) and return (base, V, G),
        G the finite differences of the ``n_col`` perturbed trajectories by their steps ``eps_cols``."""
        Y = self.predict(ctx, batch)
        if known is None:
            base = Y[0]
            V = float(self.cost(ctx, base[None])[0])
            Yp = Y[1:]
        else:
            base, V = known
            Yp = Y
        G = (Yp - base[None]).reshape(n_col, -1).T / eps_cols[None, :]
        return base, V, G

    def clip_moves(self, moves: np.ndarray) -> np.ndarray:
        # np.minimum(np.maximum()) is np.clip's arithmetic (NaN propagates) at half its call cost
        return np.minimum(np.maximum(moves, self._lo_col), self._hi_col)


def lm_step(G: np.ndarray, e: np.ndarray, lam: float, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
    """δ = argmin ‖e − G δ‖² + λ ‖δ‖² subject to lo ≤ δ ≤ hi (eq. 5.8 / 6.10 with bounds).

    One variable: the unconstrained optimum clipped, which is exact (remark 5.2.2) — a scalar
    division (section 6.2.1), done on Python floats. Two: the 2×2 normal equations solved in
    closed form (Cramer's rule on the symmetric positive definite GᵀG + λI) — the same optimum as
    ``np.linalg.solve`` to rounding, without its per-call overhead. More: ``np.linalg.solve``.
    The unconstrained optimum is returned if it is inside the box, otherwise the
    box-constrained QP by DAQP (dual active set). Returns (δ, ok); ok is False only if DAQP
    fails (then δ = 0). The tests compare the fast paths with the plain numpy form
    (``tests/hydro_reference_impl.py``).
    """
    n = G.shape[1]
    if n == 1:
        g = G[:, 0]
        return np.array([min(max(float(g @ e) / (float(g @ g) + lam), lo[0]), hi[0])]), True
    if n == 2:
        g0, g1 = G[:, 0], G[:, 1]
        a, b, c = float(g0 @ g0) + lam, float(g0 @ g1), float(g1 @ g1) + lam
        f0, f1 = float(g0 @ e), float(g1 @ e)
        det = a * c - b * b
        x0, x1 = (c * f0 - b * f1) / det, (a * f1 - b * f0) / det
        if lo[0] <= x0 <= hi[0] and lo[1] <= x1 <= hi[1]:
            return np.array([x0, x1]), True
        return _box_qp(np.array([[a, b], [b, c]]), np.array([f0, f1]), lo, hi)
    H = G.T @ G + lam * np.eye(n)
    f = G.T @ e
    x = np.linalg.solve(H, f)
    if np.all(x >= lo) and np.all(x <= hi):
        return x, True
    return _box_qp(H, f, lo, hi)


def _box_qp(H: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
    """min δᵀHδ − 2fᵀδ subject to lo ≤ δ ≤ hi by DAQP."""
    import daqp

    n = H.shape[0]
    xs, _, flag, _ = daqp.solve(2.0 * H, -2.0 * f, np.zeros((0, n)), np.asarray(hi, dtype=float),
                                np.asarray(lo, dtype=float), np.zeros(n, dtype=np.int32))
    if flag != 1 or not np.all(np.isfinite(xs)):
        return np.zeros(n), False
    return np.clip(np.asarray(xs, dtype=float), lo, hi), True
