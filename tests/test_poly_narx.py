"""Polynomial NARX (rtctl.control.ident.poly_narx): monomials, LM fit recovering a known system,
analytic sensitivities against finite differences, NEPSAC model, files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rtctl.control.ident import poly_narx as pn
from rtctl.control.models.nonlinear_model import NonlinearModel
from rtctl.errors import ModelError


def test_monomials_count_order_and_values():
    E = pn.monomial_exponents(5, 3)
    assert E.shape == (math.comb(5 + 3, 3), 5)
    assert np.array_equal(E[0], np.zeros(5)) and np.array_equal(E[1:6], np.eye(5, dtype=int))
    assert np.all(np.diff(E.sum(axis=1)) >= 0)
    V = np.random.default_rng(0).normal(size=(5, 7))
    direct = np.prod(V[None, :, :] ** E[:, :, None], axis=1)
    assert np.allclose(pn._monomials(E, V), direct, rtol=1e-13, atol=1e-13)
    S = pn.slip_dependent_exponents(2, 3, 3)
    assert S.shape[0] == 16 and np.all(S[:, 1:].sum(axis=1) <= 1)  # at most one non-y(k) factor


def known_model() -> pn.PolyNARX:
    E = pn.slip_dependent_exponents(2, 2, 3)
    rng = np.random.default_rng(1)
    theta = np.zeros(E.shape[0])
    lin = {(0, 1, 0, 0, 0): 1.5, (0, 0, 1, 0, 0): -0.6, (0, 0, 0, 1, 0): 0.05, (0, 0, 0, 0, 1): 0.02}
    for t, e in enumerate(E):
        if tuple(e) in lin:
            theta[t] = lin[tuple(e)]
        elif e.sum() >= 2:
            theta[t] = 0.02 * rng.normal()
    return pn.PolyNARX(n_y=2, n_u=2, Ts_s=0.01, u_center=0.2, u_scale=0.05, exponents=E, theta=theta)


def make_records(model, n, seed, length=120):
    rng = np.random.default_rng(seed)
    recs = []
    for i in range(n):
        u = np.clip(0.2 + 0.05 * rng.uniform(-1, 1, length), 0.15, 0.25)
        y0 = rng.uniform(0.2, 0.6)
        y = np.empty(length)
        y[:2] = y0
        y[2:] = model.simulate([y0, y0], [u[0]], u[1 : length - 1])
        recs.append(pn.Record(u=u, y=y, name=f"r{i}"))
    return recs


def test_lm_fit_recovers_a_known_polynomial_narx_exactly():
    true = known_model()
    recs = make_records(true, 6, 2)
    model, rep = pn.fit_poly_narx(recs, n_y=2, n_u=2, degree=3, Ts_s=0.01, u_center=0.2, u_scale=0.05, terms="slip_dependent")
    assert rep.train_nrmse_linear > 1e-3  # the linear initial guess is not the answer ...
    assert rep.train_nrmse < 1e-8  # ... LM on the simulation error finds it
    assert np.max(np.abs(model.theta - true.theta)) < 1e-6
    held = make_records(true, 2, 9)
    for r in held:
        assert np.max(np.abs(pn.simulate_record(model, r) - r.y[2:])) < 1e-7


def test_sensitivities_match_finite_differences():
    true = known_model()
    r = make_records(true, 1, 3, length=40)[0]
    idx = pn._factor_index(true.exponents)
    th = true.theta + 0.01
    y, J = pn._sim_with_sensitivity(idx, th, 2, 2, 0.2, 0.05, r)
    h = 1e-7
    for t in range(th.size):
        tp = th.copy()
        tp[t] += h
        yp, _ = pn._sim_with_sensitivity(idx, tp, 2, 2, 0.2, 0.05, r)
        assert np.allclose((yp - y) / h, J[:, t], rtol=1e-4, atol=1e-6)


def test_nepsac_model_predicts_like_the_narx_and_is_batched():
    m = known_model()
    nm = m.nepsac_model(y0=0.5, u0=0.2)
    assert isinstance(nm, NonlinearModel) and nm.n_states == 3 and nm.Ts_s == 0.01
    U = np.array([[0.2, 0.22, 0.25, 0.15, 0.18], [0.15, 0.15, 0.16, 0.2, 0.21]])
    Y = nm.simulate(0.0, nm.x0, U)
    for b in range(2):
        assert np.allclose(Y[b], m.simulate([0.5, 0.5], [0.2], U[b]), rtol=1e-12, atol=1e-14)
    x1 = nm.advance(0.0, nm.x0, 0.22)
    assert x1[0] == pytest.approx(m.predict_next([0.5, 0.5], [0.22, 0.2])) and x1[1] == 0.5 and x1[2] == 0.22


def test_json_round_trip_and_bad_files(tmp_path):
    m = known_model()
    m = pn.PolyNARX(**{**{k: getattr(m, k) for k in ("n_y", "n_u", "Ts_s", "u_center", "u_scale", "exponents", "theta")},
                       "meta": {"note": "x"}})
    f = tmp_path / "m.json"
    m.to_json(f)
    back = pn.PolyNARX.from_json(f)
    assert np.array_equal(back.theta, m.theta) and np.array_equal(back.exponents, m.exponents) and back.meta == {"note": "x"}
    d = json.loads(f.read_text())
    d["thetta"] = d.pop("theta")
    f.write_text(json.dumps(d))
    with pytest.raises(ModelError, match="unknown key 'thetta'"):
        pn.PolyNARX.from_json(f)
    f.write_text("{not json")
    with pytest.raises(ModelError, match="not valid JSON"):
        pn.PolyNARX.from_json(f)
    with pytest.raises(ModelError, match="not found"):
        pn.PolyNARX.from_json(tmp_path / "missing.json")
    with pytest.raises(ModelError, match="theta has"):
        pn.PolyNARX(n_y=2, n_u=2, Ts_s=0.01, u_center=0.2, u_scale=0.05, exponents=m.exponents, theta=m.theta[:-1])
