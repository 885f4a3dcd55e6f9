"""(B.4): the LP-per-K1 solution against a brute-force search on a toy problem, and its
constraints checked by direct simulation."""

import itertools

import numpy as np
import pytest

from rtctl.apps.clutch.learn.io_ocp import OCPConstraints, OCPModels, is_feasible, simulate, solve_ocp

M = OCPModels(a_f=0.5, b_f=10.0, c_f=-1.0, a_s=0.3, b_s=-10.0, u_c=0.2, g_z=5.0, p_pre_bar=1.0)


def _cons(N, p1=3.0, z_final=0.3):
    return OCPConstraints(N=N, Ts_s=0.1, gamma=2.0, u_fill=(0.0, 0.8), u_slip=(0.15, 0.25), p_bounds=(0.0, 6.0),
                          p1_bar=p1, x_trans=(0.12, -0.2), z_final=z_final, eps_z=50.0)


def test_solution_satisfies_b4_by_simulation():
    c = _cons(9)
    sol = solve_ocp(M, c, range(2, 6))
    assert sol is not None
    ok, jm = is_feasible(M, c, sol.u, sol.K1)
    assert ok and jm == pytest.approx(sol.j_max, abs=1e-6)
    # a perturbed solution breaks an equality (the check can fail)
    bad = sol.u.copy()
    bad[0] += 0.01
    assert not is_feasible(M, c, bad, sol.K1)[0]


def test_against_brute_force_on_a_toy_problem():
    """N = 6, K1 = 2: the fill inputs are pinned by (B.4k-l); the four slip inputs on a
    21-level grid, terminal equalities within a tolerance. The LP optimum and the grid's agree
    to the grid's resolution."""
    c = _cons(6)
    sol = solve_ocp(M, c, [2])
    assert sol is not None and sol.K1 == 2
    Ts = c.Ts_s
    p_1 = c.z_final / (M.g_z * Ts) + 2.0 * M.p_pre_bar + M.c_f * 0  # z(2) = g Ts (p0 - pre) + g Ts (p1 - pre), p0 = 0
    p_1 = c.z_final / (M.g_z * Ts) + 2.0 * M.p_pre_bar
    u0 = (p_1 - M.c_f) / M.b_f
    u1 = (c.p1_bar - M.a_f * p_1 - M.c_f) / M.b_f
    assert sol.u[:2] == pytest.approx([u0, u1], abs=1e-7)
    best = np.inf
    arg = None
    for us in itertools.product(np.linspace(0.15, 0.25, 21), repeat=4):
        u = np.r_[u0, u1, us]
        p, s, v = simulate(M, u, 2, Ts, c.x_trans)
        if np.all(s >= -1e-9) and np.all(s <= 1.0) and abs(s[-1]) < 2e-3 and abs(v[-1]) < 2e-2:
            jm = float(np.max(np.abs(np.diff(v))) / Ts)
            if jm < best:
                best, arg = jm, us
    assert np.isfinite(best)
    assert best == pytest.approx(sol.j_max, abs=0.06 * max(sol.j_max, 1.0))


def test_rls_equals_batch_least_squares_without_forgetting():
    from rtctl.apps.clutch.learn.io_clutch import RLS

    rng = np.random.default_rng(0)
    Phi = np.c_[rng.normal(size=200), rng.normal(size=200), np.ones(200)]
    y = Phi @ np.array([0.6, 30.0, -3.0]) + 0.01 * rng.normal(size=200)
    r = RLS([0.0, 0.0, 0.0], p0=1e8, lam=1.0)
    r.update_batch(Phi, y, 1.0)
    ls = np.linalg.lstsq(Phi, y, rcond=None)[0]
    assert r.theta == pytest.approx(ls, rel=1e-5, abs=1e-6)


def test_io_and_2l_ilc_runs_are_bit_for_bit_repeatable():
    from rtctl.apps.clutch.learn.bench import Conditions
    from rtctl.apps.clutch.learn.ilc_clutch import ILC2LConfig, run_2l_ilc
    from rtctl.apps.clutch.learn.io_clutch import IOConfig, run_io

    a, b = run_io(IOConfig(), Conditions(noise_seed=2), 2), run_io(IOConfig(), Conditions(noise_seed=2), 2)
    assert a.params == b.params and a.trials == b.trials and a.prediction_error == b.prediction_error
    c, d = run_2l_ilc(ILC2LConfig(high_level_every=1), Conditions(), 3), run_2l_ilc(ILC2LConfig(high_level_every=1), Conditions(), 3)
    assert c.params == d.params and c.trials == d.trials
    assert c.params[1] != c.params[0]  # the high level moved after the first trial
    assert c.design_check["b2_gain_fill"]["model"] < 1 and c.design_check["b2_gain_slip"]["heavy_28.6"] < 1
