"""Discrete input-output models from continuous state space (exact zero-order hold).

``zoh_iomodel`` samples x' = Ac x + Bc u, y = c x with a zero-order hold at ``Ts_s`` and
returns the SISO :class:`IOModel` y = B/A u (B[0] = 0, since a ZOH-sampled strictly proper
system has no direct feedthrough). Used for the 2-mass MSD of section 4.4 (the thesis's model
is "a discretization of the system", n_A = 4 poles and n_B = 3 zeros at 10 ms).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from rtctl.control.models.iomodel import IOModel
from rtctl.errors import ModelError


def zoh_iomodel(
    Ac, Bc, c_row, Ts_s: float, *, output_scale: float = 1.0, u_unit: str = "1", y_unit: str = "1",
) -> IOModel:
    """Exact ZOH of a single-input single-output state-space model as B(q^-1)/A(q^-1).

    ``c_row`` selects the output (a 1-D row, or a 1 x n matrix); ``output_scale`` multiplies
    it (unit change, e.g. 100 for m -> cm). A is the characteristic polynomial of the sampled
    state matrix, B = c adj(zI - Ad) Bd in powers of q^-1 with B[0] = 0.
    """
    Ac = np.atleast_2d(np.asarray(Ac, dtype=float))
    Bc = np.asarray(Bc, dtype=float).reshape(-1, 1)
    c = np.asarray(c_row, dtype=float).reshape(1, -1) * output_scale
    n = Ac.shape[0]
    if Ac.shape != (n, n) or Bc.shape[0] != n or c.shape[1] != n:
        raise ModelError(f"zoh_iomodel: inconsistent shapes Ac {Ac.shape}, Bc {Bc.shape}, c {c.shape}")
    if not (Ts_s > 0):
        raise ModelError(f"zoh_iomodel: Ts_s must be > 0, got {Ts_s}")
    big = np.zeros((n + 1, n + 1))
    big[:n, :n] = Ac * Ts_s
    big[:n, n:] = Bc * Ts_s
    Phi = sla.expm(big)
    Ad, Bd = Phi[:n, :n], Phi[:n, n:]
    A = np.real(np.poly(Ad))  # det(zI - Ad) = z^n + a1 z^(n-1) + ...  ->  1 + a1 q^-1 + ...
    # Markov parameters h_k = c Ad^(k-1) Bd give B = A * H (first n+1 terms, exact)
    h = np.zeros(n + 1)
    x = Bd[:, 0].copy()
    for k in range(1, n + 1):
        h[k] = float(c[0] @ x)
        x = Ad @ x
    B = np.convolve(A, h)[: n + 1]
    B[0] = 0.0
    return IOModel(A=A, B=B, Ts_s=Ts_s, u_unit=u_unit, y_unit=y_unit)
