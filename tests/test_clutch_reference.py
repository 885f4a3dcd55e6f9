"""Reference profiles (5.22) and (5.25)-(5.32) against second computations.

* the bang-bang switching time and jerk against a numerical solve of the two equations
  (5.29) (scipy ``fsolve``), and the profile against numerical double integration of its
  second derivative (``solve_ivp``): s and ṡ reach 0 at ΔT;
* minimality: a linear program over piecewise-constant second derivatives on a 1 ms grid
  (min max|s̈| subject to s(ΔT) = ṡ(ΔT) = 0) finds the same smallest |jerk|.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve, linprog

from rtctl.apps.clutch.reference import BangBangSlip, pressure_reference, t_switch
from rtctl.errors import ModelError

CASES = [(1.0, -0.5), (1.0, 0.0), (0.95, -2.5), (0.8, 0.3), (0.9, -0.9), (0.6, -1.7), (1.0, -4.0)]


@pytest.mark.parametrize("s0, v0", CASES)
def test_bang_bang_matches_a_numerical_solve_of_5_29(s0, v0):
    ref = BangBangSlip(s0, v0, 1.0)
    dT = 1.0

    def eqs(z):
        T1, J = z
        return [v0 - J * T1 + J * (dT - T1),
                s0 + v0 * T1 - J * T1**2 / 2 + (v0 - J * T1) * (dT - T1) + J * (dT - T1) ** 2 / 2]

    T1, J = fsolve(eqs, [ref.T1 + 0.05 * (0.5 - ref.T1), ref.J * 1.05], xtol=1e-13)
    assert np.allclose(eqs([T1, J]), 0, atol=1e-10)
    assert abs(T1 - ref.T1) < 1e-8 and abs(J - ref.J) < 1e-8 * max(1, abs(J))
    assert 0 <= ref.T1 <= dT


@pytest.mark.parametrize("s0, v0", CASES)
def test_profile_equals_the_double_integral_of_its_jerk(s0, v0):
    ref = BangBangSlip(s0, v0, 1.0)

    def f(t, z):
        return [z[1], -ref.J if t <= ref.T1 else ref.J]

    sol = solve_ivp(f, (0, 1.0), [s0, v0], max_step=1e-4, rtol=1e-10, atol=1e-12, dense_output=True)
    for t in np.linspace(0, 0.999, 37):
        s, sd, sdd = ref.evaluate(t)
        z = sol.sol(t)
        assert abs(s - z[0]) < 1e-6 and abs(sd - z[1]) < 1e-5
        assert abs(abs(sdd) - ref.max_abs_jerk) < 1e-12
    assert np.allclose(sol.y[:, -1], 0, atol=1e-5)  # s(ΔT) = ṡ(ΔT) = 0 (5.26)
    assert ref.evaluate(1.0) == (0.0, 0.0, 0.0)
    t = np.linspace(-0.1, 1.2, 50)
    np.testing.assert_allclose(ref.slip(t), [ref.evaluate(x)[0] for x in t], atol=1e-12)


@pytest.mark.parametrize("s0, v0", CASES[:4])
def test_bang_bang_is_the_minimum_max_jerk_profile(s0, v0):
    # LP: variables a_0..a_{N-1} (piecewise-constant s̈) and m; min m s.t. |a_k| <= m and the
    # exact end conditions of the piecewise-quadratic trajectory
    N, dt = 500, 1.0 / 500
    k = np.arange(N)
    row_v = np.full(N, dt)  # ṡ(ΔT) = v0 + Σ a_k dt
    row_s = dt * dt * (N - k - 0.5)  # s(ΔT) = s0 + v0 ΔT + Σ a_k dt² (N - k - 1/2)
    A_eq = np.vstack([np.r_[row_v, 0.0], np.r_[row_s, 0.0]])
    b_eq = np.array([-v0, -s0 - v0 * 1.0])
    I = np.eye(N)
    A_ub = np.vstack([np.hstack([I, -np.ones((N, 1))]), np.hstack([-I, -np.ones((N, 1))])])
    res = linprog(np.r_[np.zeros(N), 1.0], A_ub=A_ub, b_ub=np.zeros(2 * N), A_eq=A_eq, b_eq=b_eq,
                  bounds=[(None, None)] * (N + 1), method="highs")
    assert res.status == 0
    ref = BangBangSlip(s0, v0, 1.0)
    assert abs(res.x[-1] - ref.max_abs_jerk) < 2e-3 * max(1.0, ref.max_abs_jerk)


def test_bang_bang_rejects_non_finite_input():
    with pytest.raises(ModelError, match="s_dot_init must be finite"):
        BangBangSlip(1.0, math.nan)
    with pytest.raises(ModelError, match="dT_s must be > 0"):
        BangBangSlip(1.0, -0.5, 0.0)


def test_pressure_reference_5_22():
    p_wid, p_low = 0.15, 4.0
    assert pressure_reference(-0.001, p_wid, p_low) == 0.0
    assert pressure_reference(0.0, p_wid, p_low) == 12.0 == pressure_reference(p_wid, p_wid, p_low)
    assert abs(pressure_reference(p_wid + 0.025, p_wid, p_low) - (12 - 9.5 / 2)) < 1e-12  # half-way down
    assert abs(pressure_reference(p_wid + 0.05, p_wid, p_low) - 2.5) < 1e-12  # bottom of the dip
    assert abs(pressure_reference(p_wid + 0.075, p_wid, p_low) - (2.5 + (p_low - 2.5) / 2)) < 1e-12
    assert abs(pressure_reference(t_switch(p_wid), p_wid, p_low) - p_low) < 1e-12
    assert pressure_reference(1.0, p_wid, p_low) == p_low
    # continuous and within [min(2.5, p_low), 12]
    t = np.arange(0, 0.5, 1e-4)
    p = np.array([pressure_reference(x, p_wid, p_low) for x in t])
    assert np.max(np.abs(np.diff(p))) < 0.05 and p.min() >= 2.5 - 1e-12 and p.max() <= 12.0
