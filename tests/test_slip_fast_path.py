"""The slip NEPSAC's fast path (issue 17 item 5) against the generic one: generated NARX
horizon code, one SVD for the rank test, the disturbance prediction as a plain recursion."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal as sps

from rtctl.control.nepsac import NEPSAC, _free_response
from rtctl.control.poly_narx import PolyNARX
from rtctl.control.poly_narx_codegen import CompiledNARXModel
from rtctl.tasklib import clutch_signals as cs
from rtctl.tasklib.clutch_slip import ClutchSlipConfig, ClutchSlipTask, slip_prediction_model

NARX = PolyNARX.from_json("specs/clutch_slip_model.json")


@pytest.mark.parametrize("delay", [0, 1])
def test_compiled_horizon_equals_the_generic_batch(delay):
    base = slip_prediction_model(NARX, delay)
    fast = CompiledNARXModel(base, NARX, delay)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x0 = np.concatenate([rng.uniform(0.05, 1.0, 2), rng.uniform(0.15, 0.25, base.n_states - 2)])
        U = rng.uniform(0.15, 0.25, (5, 5))
        a, b = base.simulate(0.0, x0, U), fast.simulate(0.0, x0, U)
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(fast.simulate(0.0, x0, U[0]), a[0], rtol=1e-12, atol=1e-14)


def test_a_wrong_delay_changes_the_prediction():  # the comparison above can fail
    base = slip_prediction_model(NARX, 1)
    wrong = CompiledNARXModel(base, NARX, 0)
    x0 = np.array([0.8, 0.81, 0.16, 0.24, 0.2])
    U = np.full((1, 5), 0.22)
    assert np.max(np.abs(base.simulate(0.0, x0, U) - wrong.simulate(0.0, x0, U))) > 1e-4


def test_free_response_is_lfilter_with_lfiltic():
    rng = np.random.default_rng(1)
    for C, D in (([1.0], [1.0, -1.0]), ([1.0, -0.5], [1.0, -1.7, 0.72]), ([2.0, 0.3, 0.1], [1.5, -0.2])):
        depth = max(len(C), len(D)) - 1
        yh, xh = rng.normal(size=max(depth, 1)).tolist(), rng.normal(size=max(depth, 1)).tolist()
        ref = sps.lfilter(C, D, np.zeros(7), zi=sps.lfiltic(C, D, yh, xh))[0]
        np.testing.assert_allclose(_free_response(C, D, yh, xh, 7), ref, rtol=1e-12, atol=1e-14)


def test_rank_from_one_svd_equals_matrix_rank():
    rng = np.random.default_rng(2)
    for G in (rng.normal(size=(5, 4)), np.outer(rng.normal(size=5), rng.normal(size=4)), np.zeros((5, 4)),
              np.diag([1.0, 1e-11, 1.0, 1.0])[:, :4]):
        assert NEPSAC._rank(G) == np.linalg.matrix_rank(G, tol=NEPSAC._rank_tol(G))


def _episode(code: str):
    cfg = ClutchSlipConfig(name="slip", type="clutch_slip", period_ms=10.0, model="specs/clutch_slip_model.json",
                           lam=10.0, model_code=code)
    task = ClutchSlipTask(cfg)
    task.configure()
    task.u_hist = [0.17] * len(task.u_hist)
    task.last_out = 0.17
    task.y_hist = [0.97] * len(task.y_hist)
    s, u = 0.97, []
    for k in range(100):
        inp = {cs.SLIP: s, cs.PHASE: cs.PH_SLIP, cs.T_SWITCH_ABS: 0.0, cs.S_INIT: 0.97, cs.S_DOT_INIT: -1.0,
               cs.I_PLOW: 0.17, cs.I_CMD: task.last_out}
        u.append(task.step(k * 0.01, inp)[cs.I_CMD])
        s = max(0.0, task.s_ref + 0.002 * np.sin(k))
    return np.array(u)


def test_slip_task_fast_path_gives_the_same_control_moves():
    a, b = _episode("generic"), _episode("compiled")
    assert np.ptp(a) > 0.01  # the episode moves the current
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
