"""Non-minimal state-space realisations of input-output models (thesis section 2.4.1).

x(t+1) = A x(t) + B u(t) + E w(t),   y(t) = C x(t)          (eq. 2.26)

The state is the time history of the model output, the inputs, the disturbance and (for
C != 1) the white noise, so input/output constraints map block-wise onto the state
(lemma 2.4.2, corollaries 2.4.3–2.4.4).

Noise timing. With n = C/D e and C monic, n(t+1) contains the innovation e(t+1). We take
the noise input of the state equation to be that innovation, w(t) := e(t+1), and keep e(t)
in the state, so that y = C x holds exactly at every sample. The block layout of
theorem 2.4.1 printed in the thesis places c1 on e(t) and has one e-history entry fewer,
which realises (C - 1)/D instead of C/D; the tests check our layout against direct
simulation of (2.1) to 1e-9.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rtctl.control.models.iomodel import IOModel, MIMOIOModel
from rtctl.errors import ModelError


@dataclass(frozen=True)
class Realisation:
    """A state-space realisation with named state blocks.

    ``blocks`` maps block name ("yhat", "u", "n", "e", or "y" in the nominal case) to a
    slice of the state vector; each block holds the current and past values of that
    variable, newest first.
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray
    blocks: dict = field(default_factory=dict)
    kind: str = ""

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    def simulate(self, u, w=None, x0=None) -> tuple[np.ndarray, np.ndarray]:
        """Simulate x(t+1) = A x + B u + E w(t); returns (y, x) with x[t] the state at t."""
        u = np.asarray(u, dtype=float).reshape(len(u), -1)
        T = u.shape[0]
        x = np.zeros(self.n_states) if x0 is None else np.asarray(x0, dtype=float).copy()
        if w is None:
            w = np.zeros((T, self.E.shape[1]))
        w = np.asarray(w, dtype=float).reshape(T, -1)
        xs = np.zeros((T, self.n_states))
        for t in range(T):
            xs[t] = x
            x = self.A @ x + self.B @ u[t] + self.E @ w[t]
        return xs @ self.C.T, xs

    def state_names(self) -> list[str]:
        names = [""] * self.n_states
        for name, sl in self.blocks.items():
            idx = range(self.n_states)[sl]
            ny = self.C.shape[0]
            nu = self.B.shape[1]
            width = nu if name == "u" else ny
            for j, i in enumerate(idx):
                lag = j // width
                base = "y" if name == "y" else ("yhat" if name == "yhat" else name)
                comp = f"{j % width}" if width > 1 else ""
                if name == "u":
                    lag += 1
                names[i] = f"{base}{comp}(t-{lag})" if lag else f"{base}{comp}(t)"
        return names


def _shift_block(A: np.ndarray, start: int, length: int, width: int) -> None:
    """Fill the shift-register rows of a block: row r+1 copies row r (block width ``width``)."""
    for r in range(1, length):
        i0 = start + r * width
        j0 = start + (r - 1) * width
        A[i0 : i0 + width, j0 : j0 + width] = np.eye(width)


def realise(model: IOModel, *, disturbance: bool = True) -> Realisation:
    """State-space realisation of a SISO model.

    ``disturbance=False``: corollary 2.4.2 (nominal), x = [y(t..t-na+1), u(t-1..t-nb+1)].
    ``disturbance=True`` and C = 1: lemma 2.4.1, x = [yhat..., u..., n(t..t-nd'+1)] with
    nd' = max(nd, 1) and w(t) = e(t+1).
    ``disturbance=True`` and C != 1: theorem 2.4.1, x = [yhat..., u..., n..., e(t..t-nc+1)].
    """
    a = model.A[1:]
    b = model.Bd[1:]  # b1..bnb (delay absorbed)
    na, nb = len(a), len(b)
    if na == 0 and nb <= 1:
        na = 1
        a = np.zeros(1)
    na = max(na, 1)
    if len(a) < na:
        a = np.concatenate([a, np.zeros(na - len(a))])
    n_u = max(nb - 1, 0)
    if not disturbance:
        n_n = n_e = 0
    else:
        d = model.D[1:]
        c = model.C[1:]
        n_n = max(len(d), 1)
        n_e = len(c) if len(c) else 0
    n = na + n_u + n_n + n_e
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    # model-output block
    A[0, :na] = -a
    if n_u:
        A[0, na : na + n_u] = b[1:]
    B[0, 0] = b[0] if nb else 0.0
    _shift_block(A, 0, na, 1)
    # input-history block: u(t-1) <- u(t)
    if n_u:
        B[na, 0] = 1.0
        _shift_block(A, na, n_u, 1)
    blocks = {("y" if not disturbance else "yhat"): slice(0, na)}
    if n_u:
        blocks["u"] = slice(na, na + n_u)
    if not disturbance:
        E = np.zeros((n, 0))
        C = np.zeros((1, n))
        C[0, 0] = 1.0
        return Realisation(A, B, E, C, blocks, kind="nominal (corollary 2.4.2)")
    s_n = na + n_u
    dpad = np.concatenate([model.D[1:], np.zeros(n_n - model.nd)])
    A[s_n, s_n : s_n + n_n] = -dpad
    _shift_block(A, s_n, n_n, 1)
    E = np.zeros((n, 1))
    E[s_n, 0] = 1.0
    blocks["n"] = slice(s_n, s_n + n_n)
    if n_e:
        s_e = s_n + n_n
        c = model.C[1:]
        # n(t+1) = -sum d_i n(t+1-i) + e(t+1) + sum_{i>=1} c_i e(t+1-i)
        A[s_n, s_e : s_e + n_e] = c
        E[s_e, 0] = 1.0  # e(t+1) enters the e-history block
        _shift_block(A, s_e, n_e, 1)
        blocks["e"] = slice(s_e, s_e + n_e)
        kind = "disturbance C/D (theorem 2.4.1)"
    else:
        kind = "autoregressive disturbance 1/D (lemma 2.4.1)"
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    C[0, s_n] = 1.0
    return Realisation(A, B, E, C, blocks, kind=kind)


def realise_mimo(model: MIMOIOModel, *, disturbance: bool = True) -> Realisation:
    """State-space realisation of AD y = B u + C e (corollary 2.4.1).

    x = [yhat(t..t-na+1), u(t-1..t-nb+1), n(t..t-na+1), e(t..t-nc+1)] with w(t) = e(t+1).
    """
    ny, nu, na, nb, nc = model.ny, model.nu, max(model.na, 1), model.nb, model.nc
    AD = model.AD if model.na >= 1 else np.concatenate([model.AD, np.zeros((1, ny, ny))])
    n_y = na * ny
    n_u = max(nb - 1, 0) * nu
    n_n = na * ny if disturbance else 0
    n_e = nc * ny if disturbance else 0
    n = n_y + n_u + n_n + n_e
    A = np.zeros((n, n))
    B = np.zeros((n, nu))
    for i in range(1, na + 1):
        A[0:ny, (i - 1) * ny : i * ny] = -AD[i]
    for i in range(2, nb + 1):
        A[0:ny, n_y + (i - 2) * nu : n_y + (i - 1) * nu] = model.B[i]
    if nb >= 1:
        B[0:ny] = model.B[1]
    _shift_block(A, 0, na, ny)
    blocks = {("yhat" if disturbance else "y"): slice(0, n_y)}
    if n_u:
        B[n_y : n_y + nu] = np.eye(nu)
        _shift_block(A, n_y, nb - 1, nu)
        blocks["u"] = slice(n_y, n_y + n_u)
    C = np.zeros((ny, n))
    C[:, :ny] = np.eye(ny)
    if not disturbance:
        return Realisation(A, B, np.zeros((n, 0)), C, blocks, kind="nominal MIMO (corollary 2.4.1)")
    s_n = n_y + n_u
    for i in range(1, na + 1):
        A[s_n : s_n + ny, s_n + (i - 1) * ny : s_n + i * ny] = -AD[i]
    _shift_block(A, s_n, na, ny)
    E = np.zeros((n, ny))
    E[s_n : s_n + ny] = np.eye(ny)
    blocks["n"] = slice(s_n, s_n + n_n)
    if n_e:
        s_e = s_n + n_n
        for i in range(1, nc + 1):
            A[s_n : s_n + ny, s_e + (i - 1) * ny : s_e + i * ny] = model.C[i]
        E[s_e : s_e + ny] = np.eye(ny)
        _shift_block(A, s_e, nc, ny)
        blocks["e"] = slice(s_e, s_e + n_e)
    C[:, s_n : s_n + ny] = np.eye(ny)
    return Realisation(A, B, E, C, blocks, kind="disturbance MIMO (corollary 2.4.1)")


def state_bounds(
    real: Realisation,
    *,
    y: tuple[float, float] | None = None,
    u: tuple[float, float] | None = None,
    n: tuple[float, float] | None = None,
    e: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Map input/output bounds onto a box on the state (lemma 2.4.2, cor. 2.4.3–2.4.4).

    Bounds are (low, high) scalars or per-channel arrays; unbounded blocks get ±inf.
    ``y`` bounds the model-output block ("yhat", or "y" in the nominal realisation).
    """
    lo = np.full(real.n_states, -np.inf)
    hi = np.full(real.n_states, np.inf)
    for name, bnd in (("y", y), ("u", u), ("n", n), ("e", e)):
        if bnd is None:
            continue
        key = name if name in real.blocks else ("yhat" if name == "y" and "yhat" in real.blocks else None)
        if key is None:
            raise ModelError(f"the realisation has no '{name}' block to bound (blocks: {list(real.blocks)})")
        sl = real.blocks[key]
        width = real.n_inputs if key == "u" else real.C.shape[0]
        blo = np.broadcast_to(np.asarray(bnd[0], dtype=float), (width,))
        bhi = np.broadcast_to(np.asarray(bnd[1], dtype=float), (width,))
        if np.any(blo > bhi):
            raise ModelError(f"bound on '{name}' has low > high: {bnd}")
        count = len(range(real.n_states)[sl]) // width
        lo[sl] = np.tile(blo, count)
        hi[sl] = np.tile(bhi, count)
    return lo, hi


def io_state_from_history(real: Realisation, hist: dict) -> np.ndarray:
    """Assemble x(t) from histories {"yhat"/"y": [newest..], "u": [u(t-1)..], "n": [...], "e": [...]}."""
    x = np.zeros(real.n_states)
    for name, sl in real.blocks.items():
        vals = np.asarray(hist.get(name, []), dtype=float).ravel()
        k = len(range(real.n_states)[sl])
        if vals.size < k:
            raise ModelError(f"history for block '{name}' needs {k} values, got {vals.size}")
        x[sl] = vals[:k]
    return x
