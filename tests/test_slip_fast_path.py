"""The slip NEPSAC's fast path (issue 17 item 5) against the generic one: generated NARX
horizon code, one SVD for the rank test, the disturbance prediction as a plain recursion."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal as sps

from rtctl.control.nonlinear.nepsac import NEPSAC, _free_response
from rtctl.control.ident.poly_narx import PolyNARX
from rtctl.control.ident.poly_narx_codegen import CompiledNARXModel
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.slip import ClutchSlipConfig, ClutchSlipTask, slip_prediction_model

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


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The slip task's inputs of a heavy-load engagement (28.6 kg m²: the current reaches 0.25 A)."""
    from rtctl.apps.clutch.scenarios import clutch_scenario
    from rtctl.rig.run import run_scenario
    from rtctl.runtime.recorder import load_run

    d = tmp_path_factory.mktemp("slip")
    init = {"p_wid[s]": 0.0745, "p_low[bar]": 4.8, "s_init[1]": 0.985, "s_dot_init[1/s]": -1.2}
    r = run_scenario(clutch_scenario(clock="sim", n_engagements=1, plant={"J_out_kgm2": 28.6}, initial=init,
                                     output_dir=str(d)), run_dir=d / "run")
    g = load_run(r.result.run_dir).signals["g1ms"]
    names = (cs.SLIP, cs.PHASE, cs.T_SWITCH_ABS, cs.S_INIT, cs.S_DOT_INIT, cs.I_PLOW, cs.I_CMD)
    return [(float(g.t_s[k]), {n: float(g[n][k]) for n in names}) for k in range(0, len(g.t_s), 10)]


def _replay(recorded, code: str, solver: str):
    cfg = ClutchSlipConfig(name="slip", type="clutch_slip", period_ms=10.0, model="specs/clutch_slip_model.json",
                           lam=10.0, model_code=code, solver=solver)
    task = ClutchSlipTask(cfg)
    task.configure()
    return np.array([task.step(t, inp)[cs.I_CMD] for t, inp in recorded])


@pytest.mark.parametrize("code,solver", [("compiled", "active_set"), ("compiled", "daqp")])
def test_slip_task_fast_path_gives_the_same_control_moves(recorded, code, solver):
    a, b = _replay(recorded, "generic", "active_set"), _replay(recorded, code, solver)  # the former path, a fast one
    assert np.ptp(a) > 0.05 and np.sum(np.isclose(a, 0.25)) >= 5  # the current moves and rests on (5.36)'s bound
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)


def test_rounding_level_differences_can_flip_a_nepsac_termination_test(recorded):
    """Generic model + DAQP: the QP solutions differ from the active set's at rounding level, and
    in a few releases that flips NEPSAC's accept/superposition test (a discontinuous decision):
    there the current differs by up to ~3e-4 A, until the internal state re-aligns. Measured, not
    hidden: the tight agreement above is of the tested recording, not a guarantee."""
    a, b = _replay(recorded, "generic", "active_set"), _replay(recorded, "generic", "daqp")
    d = np.abs(a - b)
    assert np.max(d) < 1e-3 and np.mean(d > 1e-9) < 0.1, (np.max(d), np.mean(d > 1e-9))
