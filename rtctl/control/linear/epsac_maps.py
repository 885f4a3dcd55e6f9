"""EPSAC's per-step data as precomputed linear maps (thesis section 2.2, eq. 2.3–2.6).

Everything EPSAC computes before the QP is linear in what it stores and what it measures:

* the model output ŷ(t) = -Σ a_i ŷ(t-i) + Σ b_i u(t-i)  (q^-d B/A, eq. 2.1, B[0] = 0);
* the disturbance estimate n(t) = y(t) - ŷ(t) and its white-noise estimate
  e(t) = n(t) + Σ d_i n(t-i) - Σ c_i e(t-i)  (D n = C e);
* the base (free) response y_base(t+k|t) = ŷ(t+k|t) + n(t+k|t), k = 1..N2 (eq. 2.3–2.4):
  the model recursion driven by the stored past and the base future input u_base, plus the
  disturbance recursion D n = C e with the future white noise set to 0;
* the reference trajectory r(t+k|t) (α-filtered set-point);
* the QP gradient f and the constraint right-hand side N of M·δU ≤ N (eq. 2.5–2.6); the
  Hessian H and M are constant.

So instead of filtering every step (``scipy.signal.lfilter``), ``StepMap`` stacks them into
one matrix S built once from the model: out = S·x with x = [z, y(t), u_base(t..t+N2-1),
w(t+1..t+N2), 1], where z is the memory of EPSACMemory (u, ŷ, n, e, newest first). The maps
are derived here by running the recursions on coefficient vectors (``free_response_map``);
the tests check them against ``lfilter`` and against ``epsac.build_qp``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.control.models.iomodel import IOModel


def memory_depth(model: IOModel) -> int:
    """Samples of u, ŷ, n, e the predictor keeps (newest first)."""
    return max(model.na, model.nb, model.nc, model.nd, 1) + 1


@dataclass(frozen=True)
class FreeResponseMap:
    """ŷ(t), and y_base(t+k|t), k = 1..N2, as linear maps (eq. 2.3–2.4).

    With z = [u(t-1..t-L), ŷ(t-1..t-L), n(t-1..t-L), e(t-1..t-L)] (L = ``depth``):
    ŷ(t) = yhat_z·z, d·n-part of e(t): e(t) = n(t) + e_z·z, and
    y_base = Y_z z + y_n n(t) + y_e e(t) + Y_ub u_base(t..t+N2-1).
    """

    depth: int
    yhat_z: np.ndarray  # (4L,)
    e_z: np.ndarray  # (4L,)
    Y_z: np.ndarray  # (N2, 4L)
    y_n: np.ndarray  # (N2,)
    y_e: np.ndarray  # (N2,)
    Y_ub: np.ndarray  # (N2, N2)


def free_response_map(model: IOModel, N2: int) -> FreeResponseMap:
    """Run the model and disturbance recursions on coefficient vectors over the basis
    [z (4L), n(t), e(t), u_base(t..t+N2-1)] to get the maps of ``FreeResponseMap``."""
    L = memory_depth(model)
    nz = 4 * L
    dim = nz + 2 + N2
    i_n, i_e, i_ub = nz, nz + 1, nz + 2

    def unit(i: int) -> np.ndarray:
        v = np.zeros(dim)
        v[i] = 1.0
        return v

    zero = np.zeros(dim)
    # past samples (k < 0) live in z; future inputs are the base input
    u = {-j: unit(j - 1) for j in range(1, L + 1)}
    yhat = {-j: unit(L + j - 1) for j in range(1, L + 1)}
    n = {-j: unit(2 * L + j - 1) for j in range(1, L + 1)}
    e = {-j: unit(3 * L + j - 1) for j in range(1, L + 1)}
    for k in range(N2 + 1):
        u[k] = unit(i_ub + k) if k < N2 else zero  # u(t+N2) never reaches y(t+N2): B[0] = 0
    a, b = model.A, model.Bd
    c, d = model.C, model.D

    def yhat_at(k: int) -> np.ndarray:
        acc = np.zeros(dim)
        for i in range(1, len(a)):
            acc -= a[i] * yhat[k - i]
        for i in range(1, len(b)):
            acc += b[i] * u[k - i]
        return acc

    yhat[0] = yhat_at(0)
    n[0] = unit(i_n)
    e[0] = unit(i_e)
    # e(t) = n(t) + Σ d_i n(t-i) - Σ c_i e(t-i): the part besides n(t)
    e_rest = np.zeros(dim)
    for i in range(1, len(d)):
        e_rest += d[i] * n[-i]
    for i in range(1, len(c)):
        e_rest -= c[i] * e[-i]
    Yb = np.zeros((N2, dim))
    for k in range(1, N2 + 1):
        yhat[k] = yhat_at(k)
        e[k] = zero  # future white noise: its best prediction is 0
        acc = np.zeros(dim)  # D n = C e  →  n(t+k) = e(t+k) + Σ c_i e(t+k-i) - Σ d_i n(t+k-i)
        for i in range(1, len(c)):
            acc += c[i] * e[k - i]
        for i in range(1, len(d)):
            acc -= d[i] * n[k - i]
        n[k] = acc
        Yb[k - 1] = yhat[k] + n[k]
    return FreeResponseMap(
        depth=L, yhat_z=yhat[0][:nz].copy(), e_z=e_rest[:nz].copy(), Y_z=Yb[:, :nz].copy(),
        y_n=Yb[:, i_n].copy(), y_e=Yb[:, i_e].copy(), Y_ub=Yb[:, i_ub:].copy(),
    )


def reference_map(N1: int, N2: int, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """r(t+k|t), k = N1..N2, = r_y·y(t) + R_w·w(t+1..t+N2) for r(t) = y(t),
    r(t+k) = α r(t+k-1) + (1-α) w(t+k) (``epsac.reference_trajectory``)."""
    r_y = np.zeros(N2)
    R_w = np.zeros((N2, N2))
    prev_y, prev_w = 1.0, np.zeros(N2)
    for k in range(N2):
        prev_y = alpha * prev_y
        prev_w = alpha * prev_w
        prev_w[k] += 1.0 - alpha
        r_y[k], R_w[k] = prev_y, prev_w
    return r_y[N1 - 1 :], R_w[N1 - 1 :]


@dataclass(frozen=True)
class QPVectorMap:
    """f and N of ``epsac.build_qp`` as affine maps of (y_base, r, u_base(t..t+Nu-1), u(t-1)):
    f = F_yb y_base + F_r r + F_ub u_base + f_up u(t-1) and N = N_yb y_base + N_ub u_base +
    n_up u(t-1) + n_0 (rows in build_qp's order: u_max, u_min, du_max, du_min, y_max, y_min).
    H and M are constant."""

    H: np.ndarray
    M: np.ndarray
    n_output_rows: int
    F_yb: np.ndarray
    F_r: np.ndarray
    F_ub: np.ndarray
    f_up: np.ndarray
    N_yb: np.ndarray
    N_ub: np.ndarray
    n_up: np.ndarray
    n_0: np.ndarray


def qp_vector_map(G: np.ndarray, config) -> QPVectorMap:
    """The affine structure of eq. 2.5–2.6 and M·δU ≤ N (section 2.2) for ``config``
    (an ``EPSACConfig``); mirrors ``epsac.build_qp`` term by term. The penalty is compared by
    its value (``Penalty`` is a str enum), so this module does not import ``epsac``, which
    imports it (no import cycle)."""
    n_pred, Nu = G.shape
    lam = config.lam
    I = np.eye(Nu)
    Dm = I - np.eye(Nu, k=-1)  # ΔU = Dm U - e1 u(t-1)
    e1 = I[:, 0]
    # cost: err = r - y_base, H = 2G'G, f = -2G'err (+ penalty terms)
    H = 2.0 * G.T @ G
    F_yb, F_r = 2.0 * G.T, -2.0 * G.T
    F_ub, f_up = np.zeros((Nu, Nu)), np.zeros(Nu)
    if config.penalty == "u":
        H = H + 2.0 * lam * I
        F_ub = 2.0 * lam * I
    elif config.penalty == "delta_u":
        H = H + 2.0 * lam * I
    elif config.penalty == "increment":
        H = H + 2.0 * lam * Dm.T @ Dm
        F_ub = 2.0 * lam * Dm.T @ Dm
        f_up = -2.0 * lam * Dm.T @ e1
    rows = []  # (M block, N_yb, N_ub, n_up, n_0) per constraint kind
    cons = config.constraints
    zy = np.zeros((Nu, n_pred))
    if cons.u_max is not None:
        rows.append((I, zy, -I, np.zeros(Nu), np.full(Nu, cons.u_max)))
    if cons.u_min is not None:
        rows.append((-I, zy, I, np.zeros(Nu), np.full(Nu, -cons.u_min)))
    if cons.du_max is not None:  # du_max - (Dm u_base - e1 u(t-1))
        rows.append((Dm, zy, -Dm, e1, np.full(Nu, cons.du_max)))
    if cons.du_min is not None:
        rows.append((-Dm, zy, Dm, -e1, np.full(Nu, -cons.du_min)))
    n_out = 0
    eye_p, zu = np.eye(n_pred), np.zeros((n_pred, Nu))
    if cons.y_max is not None:
        rows.append((G, -eye_p, zu, np.zeros(n_pred), np.full(n_pred, cons.y_max)))
        n_out += n_pred
    if cons.y_min is not None:
        rows.append((-G, eye_p, zu, np.zeros(n_pred), np.full(n_pred, -cons.y_min)))
        n_out += n_pred
    if rows:
        M = np.vstack([r[0] for r in rows])
        N_yb = np.vstack([r[1] for r in rows])
        N_ub = np.vstack([r[2] for r in rows])
        n_up = np.concatenate([r[3] for r in rows])
        n_0 = np.concatenate([r[4] for r in rows])
    else:
        M, N_yb, N_ub, n_up, n_0 = np.zeros((0, Nu)), np.zeros((0, n_pred)), np.zeros((0, Nu)), np.zeros(0), np.zeros(0)
    return QPVectorMap(H, M, n_out, F_yb, F_r, F_ub, f_up, N_yb, N_ub, n_up, n_0)


class StepMap:
    """One matrix S with out = S·x for everything an EPSAC step needs before the QP.

    x = [z (4L), y(t), u_base(t..t+N2-1), w(t+1..t+N2), 1]; out = [ŷ(t), n(t), e(t),
    y_base(t+N1..t+N2), r(t+N1..t+N2), f (Nu), N (rows of the QP), N (data rows)].
    Slices name the parts. Rows of M that are identically zero (constraints on y(t+k) that
    no δu can reach: k below the dead time) are not QP rows: they are conditions on the data,
    N_data ≥ 0, checked by EPSAC itself; ``M``/``n_output_rows`` describe the QP without them.

    ``S_hold`` is S for the common case — u_base = hold u(t-1), a constant set-point w — on
    the short vector x_hold = [z, y(t), w, 1] (the u_base and w columns folded in).
    """

    def __init__(self, model: IOModel, config, G: np.ndarray):
        hz = config.horizons
        N1, N2, Nu = hz.N1, hz.N2, hz.Nu
        fr = free_response_map(model, N2)
        self.free = fr
        L = fr.depth
        nz = 4 * L
        self.sl_z = slice(0, nz)
        self.i_y = nz
        self.sl_ub = slice(nz + 1, nz + 1 + N2)
        self.sl_w = slice(nz + 1 + N2, nz + 1 + 2 * N2)
        self.i_one = nz + 1 + 2 * N2
        n_x = self.i_one + 1
        i_u_prev = 0  # z[0] = u(t-1)
        qv = qp_vector_map(G, config)
        self.qp = qv
        m = qv.M.shape[0]
        n_pred = hz.n_pred
        # rows of [ŷ(t), n(t), e(t)] over x
        yhat = np.zeros(n_x)
        yhat[self.sl_z] = fr.yhat_z
        nrow = -yhat
        nrow[self.i_y] += 1.0
        erow = nrow.copy()
        erow[self.sl_z] += fr.e_z
        Yb_all = np.zeros((N2, n_x))
        Yb_all[:, self.sl_z] = fr.Y_z
        Yb_all += np.outer(fr.y_n, nrow) + np.outer(fr.y_e, erow)
        Yb_all[:, self.sl_ub] += fr.Y_ub
        Yb = Yb_all[N1 - 1 : N2]
        r_y, R_w = reference_map(N1, N2, config.ref_alpha)
        R = np.zeros((n_pred, n_x))
        R[:, self.i_y] = r_y
        R[:, self.sl_w] = R_w
        Ub = np.zeros((Nu, n_x))  # u_base(t..t+Nu-1)
        Ub[:, nz + 1 : nz + 1 + Nu] = np.eye(Nu)
        Up = np.zeros(n_x)
        Up[i_u_prev] = 1.0
        One = np.zeros(n_x)
        One[self.i_one] = 1.0
        F = qv.F_yb @ Yb + qv.F_r @ R + qv.F_ub @ Ub + np.outer(qv.f_up, Up)
        Nm = qv.N_yb @ Yb + qv.N_ub @ Ub + np.outer(qv.n_up, Up) + np.outer(qv.n_0, One)
        zero = np.all(qv.M == 0.0, axis=1)
        n_data = int(zero.sum())
        self.M = np.ascontiguousarray(qv.M[~zero])
        self.H = qv.H
        self.n_output_rows = qv.n_output_rows - n_data
        self.S = np.ascontiguousarray(np.vstack([yhat, nrow, erow, Yb, R, F, Nm[~zero], Nm[zero]]))
        o = 3
        m_qp = m - n_data
        self.sl_yb = slice(o, o + n_pred)
        self.sl_r = slice(o + n_pred, o + 2 * n_pred)
        self.sl_f = slice(o + 2 * n_pred, o + 2 * n_pred + Nu)
        self.sl_N = slice(o + 2 * n_pred + Nu, o + 2 * n_pred + Nu + m_qp)
        self.sl_data = slice(o + 2 * n_pred + Nu + m_qp, o + 2 * n_pred + Nu + m)
        self.n_data = n_data
        self.n_x = n_x
        self.n_out = self.S.shape[0]
        # the hold / constant set-point case on x_hold = [z, y, w, 1]
        Sh = np.zeros((self.n_out, nz + 3))
        Sh[:, :nz] = self.S[:, :nz]
        Sh[:, i_u_prev] += self.S[:, self.sl_ub].sum(axis=1)
        Sh[:, nz] = self.S[:, self.i_y]
        Sh[:, nz + 1] = self.S[:, self.sl_w].sum(axis=1)
        Sh[:, nz + 2] = self.S[:, self.i_one]
        self.S_hold = Sh
        self.n_x_hold = nz + 3
        self.S.flags.writeable = False
        self.S_hold.flags.writeable = False
