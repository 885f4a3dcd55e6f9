"""The two-phase optimal control problem of iterative optimisation (thesis eq. B.4).

    min  K1 + γ j_max   over u(·), j_max, K1       (K1 + K2 = N fixed)
    fill  k = 0 .. K1−1:  p(k+1) = a_f p(k) + b_f u(k) + c_f               (B.4b-c)
                          z̃(k+1) = z̃(k) + g_z (p(k) − p_pre) T_s         (first-principles piston model)
                          u_min ≤ u ≤ u_max,  p_min ≤ p ≤ p_max              (B.4d-e)
    slip  k = K1 .. N−1:  s(k+1) = s(k) + T_s v(k),  v(k+1) = a_s v(k) + b_s (u(k) − u_c)   (B.4f-g)
                          0 ≤ s ≤ s_trans,  −j_max ≤ (v(k+1) − v(k))/T_s ≤ j_max   (B.4h-i)
    transition:           (s, v)(K1) = x_trans,  p(K1) = p1                     (B.4j-k)
                          z̃(K1) = z_final,  (z̃(K1) − z̃(K1−1))/T_s ≤ ε            (B.4l)
    terminal:             s(N) = 0,  v(N) = 0                                    (B.4m)

``v_end_tol`` relaxes ṡ(N) = 0 of (B.4m) to |ṡ(N)| ≤ v_end_tol: on this plant the linear slip
model re-estimated from the data puts the current at which ṡ stops changing (u_c ≈ 0.147 A)
below (5.36)'s 0.15 A, so ṡ(N) = 0 is infeasible inside (5.36) (measured: every LP infeasible).

The models are linear, so for a fixed K1 the problem in (u, j_max) is a linear program; it is
solved exactly by HiGHS (``scipy.optimize.linprog``, already rtctl's LP solver) and K1, an
integer, by enumeration over ``k1_candidates`` (the smallest objective wins). A non-linear
solver (SLSQP, trust-constr, IPOPT) would solve the same convex LP iteratively, with
tolerances, and could not handle the integer K1 either. The states are eliminated (they are
affine in u), so the LP has N + 1 variables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog


@dataclass(frozen=True)
class OCPModels:
    a_f: float
    b_f: float
    c_f: float
    a_s: float
    b_s: float
    u_c: float  # slip model's input offset (current at which ṡ stops changing)
    g_z: float  # piston model gain [1/(bar s)]
    p_pre_bar: float


@dataclass(frozen=True)
class OCPConstraints:
    N: int
    Ts_s: float
    gamma: float
    u_fill: tuple  # (min, max) A
    u_slip: tuple
    p_bounds: tuple  # (min, max) bar
    p1_bar: float
    x_trans: tuple  # (s, v) at the switch
    z_final: float = 1.0
    eps_z: float = 1.0  # bound on the piston model's speed at the switch [1/s]
    s_trans: float = 1.0
    v_end_tol: float = 0.0  # |ṡ(N)| <= this; 0 = (B.4m) exactly


@dataclass
class OCPSolution:
    K1: int
    u: np.ndarray
    j_max: float
    objective: float
    p: np.ndarray
    s: np.ndarray
    v: np.ndarray
    status: str


def _fill_maps(m: OCPModels, K1: int, Ts: float):
    """p(k) = P0[k] + Pu[k] @ u[:K1] for k = 0..K1 (p(0) = 0), z̃ likewise (z̃(0) = 0)."""
    P0 = np.zeros(K1 + 1)
    Pu = np.zeros((K1 + 1, K1))
    for k in range(K1):
        P0[k + 1] = m.a_f * P0[k] + m.c_f
        Pu[k + 1] = m.a_f * Pu[k]
        Pu[k + 1, k] += m.b_f
    Z0 = np.zeros(K1 + 1)
    Zu = np.zeros((K1 + 1, K1))
    for k in range(K1):
        Z0[k + 1] = Z0[k] + m.g_z * Ts * (P0[k] - m.p_pre_bar)
        Zu[k + 1] = Zu[k] + m.g_z * Ts * Pu[k]
    return P0, Pu, Z0, Zu


def _slip_maps(m: OCPModels, K2: int, Ts: float, x0):
    """s(j), v(j) for j = 0..K2 as affine maps of the slip inputs."""
    S0, V0 = np.zeros(K2 + 1), np.zeros(K2 + 1)
    Su, Vu = np.zeros((K2 + 1, K2)), np.zeros((K2 + 1, K2))
    S0[0], V0[0] = x0
    for j in range(K2):
        S0[j + 1] = S0[j] + Ts * V0[j]
        Su[j + 1] = Su[j] + Ts * Vu[j]
        V0[j + 1] = m.a_s * V0[j] - m.b_s * m.u_c
        Vu[j + 1] = m.a_s * Vu[j]
        Vu[j + 1, j] += m.b_s
    return S0, Su, V0, Vu


def solve_fixed_k1(m: OCPModels, c: OCPConstraints, K1: int) -> OCPSolution | None:
    """The LP for one K1 (None when infeasible)."""
    N, Ts = int(c.N), float(c.Ts_s)
    K2 = N - K1
    if K1 < 2 or K2 < 2:
        return None
    nv = N + 1  # u(0..N-1), j_max
    A_ub, b_ub, A_eq, b_eq = [], [], [], []

    def row(coef_u_fill=None, coef_u_slip=None, jm=0.0):
        r = np.zeros(nv)
        if coef_u_fill is not None:
            r[:K1] = coef_u_fill
        if coef_u_slip is not None:
            r[K1:N] = coef_u_slip
        r[N] = jm
        return r

    P0, Pu, Z0, Zu = _fill_maps(m, K1, Ts)
    for k in range(1, K1 + 1):  # p bounds (B.4e)
        A_ub.append(row(Pu[k])); b_ub.append(c.p_bounds[1] - P0[k])
        A_ub.append(row(-Pu[k])); b_ub.append(P0[k] - c.p_bounds[0])
    A_eq.append(row(Pu[K1])); b_eq.append(c.p1_bar - P0[K1])  # (B.4k)
    A_eq.append(row(Zu[K1])); b_eq.append(c.z_final - Z0[K1])  # (B.4l)
    A_ub.append(row((Zu[K1] - Zu[K1 - 1]) / Ts)); b_ub.append(c.eps_z - (Z0[K1] - Z0[K1 - 1]) / Ts)
    S0, Su, V0, Vu = _slip_maps(m, K2, Ts, c.x_trans)  # (B.4j): starts at x_trans
    for j in range(1, K2 + 1):  # (B.4h)
        A_ub.append(row(None, Su[j])); b_ub.append(c.s_trans - S0[j])
        A_ub.append(row(None, -Su[j])); b_ub.append(S0[j])
    for j in range(K2):  # (B.4i): |v(j+1) - v(j)| / Ts <= j_max
        d_u, d_0 = (Vu[j + 1] - Vu[j]) / Ts, (V0[j + 1] - V0[j]) / Ts
        A_ub.append(row(None, d_u, -1.0)); b_ub.append(-d_0)
        A_ub.append(row(None, -d_u, -1.0)); b_ub.append(d_0)
    A_eq.append(row(None, Su[K2])); b_eq.append(-S0[K2])  # (B.4m)
    if c.v_end_tol > 0:
        A_ub.append(row(None, Vu[K2])); b_ub.append(c.v_end_tol - V0[K2])
        A_ub.append(row(None, -Vu[K2])); b_ub.append(c.v_end_tol + V0[K2])
    else:
        A_eq.append(row(None, Vu[K2])); b_eq.append(-V0[K2])
    bounds = [c.u_fill] * K1 + [c.u_slip] * K2 + [(0.0, None)]
    cost = np.zeros(nv)
    cost[N] = c.gamma
    res = linprog(cost, A_ub=np.array(A_ub), b_ub=np.array(b_ub), A_eq=np.array(A_eq), b_eq=np.array(b_eq),
                  bounds=bounds, method="highs")
    if res.status != 0:
        return None
    u = res.x[:N]
    p = P0 + Pu @ u[:K1]
    s = S0 + Su @ u[K1:]
    v = V0 + Vu @ u[K1:]
    return OCPSolution(K1, u, float(res.x[N]), K1 + c.gamma * float(res.x[N]), p, s, v, "optimal")


def solve_ocp(m: OCPModels, c: OCPConstraints, k1_candidates) -> OCPSolution | None:
    """(B.4): the best over the K1 candidates (None when none is feasible)."""
    best = None
    for K1 in k1_candidates:
        sol = solve_fixed_k1(m, c, int(K1))
        if sol is not None and (best is None or sol.objective < best.objective - 1e-12):
            best = sol
    return best


def simulate(m: OCPModels, u: np.ndarray, K1: int, Ts: float, x_trans) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's p (fill), s and v (slip) for an input sequence (the prediction of fig. B.8)."""
    p = np.zeros(K1 + 1)
    for k in range(K1):
        p[k + 1] = m.a_f * p[k] + m.b_f * u[k] + m.c_f
    K2 = len(u) - K1
    s, v = np.zeros(K2 + 1), np.zeros(K2 + 1)
    s[0], v[0] = x_trans
    for j in range(K2):
        s[j + 1] = s[j] + Ts * v[j]
        v[j + 1] = m.a_s * v[j] + m.b_s * (u[K1 + j] - m.u_c)
    return p, s, v


def is_feasible(m: OCPModels, c: OCPConstraints, u: np.ndarray, K1: int, tol: float = 1e-7) -> tuple[bool, float]:
    """Direct check of every constraint of (B.4) for (u, K1) by simulation; (ok, j_max needed)."""
    N, Ts = c.N, c.Ts_s
    if not (np.all(u[:K1] >= c.u_fill[0] - tol) and np.all(u[:K1] <= c.u_fill[1] + tol)
            and np.all(u[K1:] >= c.u_slip[0] - tol) and np.all(u[K1:] <= c.u_slip[1] + tol)):
        return False, math.inf
    p, s, v = simulate(m, u, K1, Ts, c.x_trans)
    z = np.zeros(K1 + 1)
    for k in range(K1):
        z[k + 1] = z[k] + m.g_z * Ts * (p[k] - m.p_pre_bar)
    ok = (np.all(p[1:] <= c.p_bounds[1] + tol) and np.all(p[1:] >= c.p_bounds[0] - tol)
          and abs(p[K1] - c.p1_bar) <= 1e-5 and abs(z[K1] - c.z_final) <= 1e-5
          and (z[K1] - z[K1 - 1]) / Ts <= c.eps_z + tol
          and np.all(s >= -tol) and np.all(s <= c.s_trans + tol) and abs(s[-1]) <= 1e-5 and abs(v[-1]) <= 1e-5)
    jm = float(np.max(np.abs(np.diff(v)) / Ts)) if v.size > 1 else 0.0
    return bool(ok), jm
