"""Identification of the wet clutch (rtctl.apps.clutch.identification, ``rtctl identify``): calibration against
the thesis's fill model (5.33), the slip model's held-out fit, the committed model files, and
the slip model as a NEPSAC prediction model."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plants.clutch import ClutchParams
from rtctl.apps.clutch import identification as cid
from rtctl.control.ident import sysid
from rtctl.control.linear.epsac import Constraints, Horizons
from rtctl.control.nonlinear.nepsac import NEPSAC, NEPSACConfig

ROOT = Path(__file__).resolve().parent.parent
FILL_FILE = ROOT / "specs" / "clutch_fill_model.toml"
SLIP_FILE = ROOT / "specs" / "clutch_slip_model.json"


@pytest.fixture(scope="module")
def fill_ident():
    return cid.identify_fill(ClutchParams(), cid.FillExperiment())


def test_thesis_fill_model_poles_and_gain_are_computed_from_its_coefficients():
    A = np.array([1.0, -2.736, 2.515, -0.7764])
    c = sysid.compare_models(cid.THESIS_FILL_MODEL, cid.THESIS_FILL_MODEL)
    assert c.ref_dc_gain == pytest.approx(0.234 / A.sum())
    assert np.allclose(np.sort_complex(c.ref_poles), np.sort_complex(np.roots(A)))
    assert np.all(np.abs(c.ref_poles) < 1)  # a stable model


def test_calibration_arx_fit_within_10_percent_of_the_thesis_model(fill_ident):
    c = fill_ident.vs_thesis["arx"]
    assert c.max_pole_rel_err_z <= 0.10, c.as_dict()
    assert c.dc_gain_rel_err <= 0.10, c.as_dict()
    # the identification was done where the issue says: chamber filled, piston floating, no contact
    p = ClutchParams()
    lo, hi = fill_ident.chamber_range_bar
    assert p.preload_pressure_bar < lo and hi < p.contact_pressure_bar
    assert fill_ident.noise_std_bar == pytest.approx(p.p_noise_bar, rel=0.1)  # the fit had the sensor noise


def test_fill_estimators_agree(fill_ident):
    # Levy on the FRF is the same criterion as the periodic ARX on the cleaned lines (Parseval)
    assert fill_ident.arx_vs_levy_max_coef_diff < 1e-9
    # the output-error fit is a different criterion: agreement is the cross-check of the estimate
    assert fill_ident.arx_vs_oe.max_pole_rel_err_z < 0.02 and fill_ident.arx_vs_oe.dc_gain_rel_err < 0.02
    assert fill_ident.frf_rel_err_arx < 0.05


def test_committed_fill_model_is_what_the_plant_gives(fill_ident):
    m = cid.load_fill_model(FILL_FILE)
    assert m.Ts_s == 1e-3 and m.delay == 1 and m.u_unit == "A" and m.y_unit == "bar"
    assert np.allclose(m.A, fill_ident.model.A, rtol=0, atol=1e-9) and np.allclose(m.B, fill_ident.model.B, atol=1e-9)
    import tomllib

    doc = tomllib.loads(FILL_FILE.read_text())
    assert doc["calibration"]["dc_gain_rel_err"] == pytest.approx(fill_ident.vs_thesis["arx"].dc_gain_rel_err, abs=1e-9)
    assert doc["provenance"]["command"].startswith("rtctl identify fill")
    assert doc["plant"] == dataclasses.asdict(ClutchParams())


def test_slip_model_held_out_fit_beats_its_linear_initial_guess():
    exp = cid.SlipExperiment(n_train=16, n_valid=6, seed=3)
    ident = cid.identify_slip(ClutchParams(), exp)
    assert ident.valid_nrmse < 0.04, ident.valid_nrmse  # held-out free-run NRMSE threshold
    assert ident.valid_vaf_pct > 99.5
    assert ident.valid_nrmse < 0.6 * ident.valid_nrmse_linear
    assert ident.valid_5step_rmse < 0.01 and ident.valid_5step_rmse < ident.valid_5step_rmse_linear
    assert ident.bibo["bounded_while_slip_ge_0"] == ident.bibo["cases"]


def test_committed_slip_model_reproduces_its_held_out_fit():
    """Regenerate the held-out engagements from the file's provenance and re-measure the fit."""
    model = cid.load_slip_model(SLIP_FILE)
    meta = model.meta
    exp_d = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["experiment"].items()}
    exp = cid.SlipExperiment(**exp_d)
    params = ClutchParams(**meta["plant"])
    assert params == ClutchParams()  # identified at the nominal plant
    valid = cid.slip_records(params, exp, exp.n_valid, exp.seed + 1000, "valid")
    nrmse, vaf, _ = cid._held_out(model, valid)
    assert nrmse == pytest.approx(meta["fit"]["held_out_nrmse"], rel=1e-6)
    assert nrmse < 0.03 and vaf > 99.8
    assert cid.k_step_rmse(model, valid) == pytest.approx(meta["fit"]["held_out_5step_rmse"], rel=1e-6)
    assert meta["valid"]["u_min_A"] == 0.15 and meta["valid"]["u_max_A"] == 0.25
    assert meta["bibo"]["bounded_while_slip_ge_0"] == meta["bibo"]["cases"]
    assert meta["bibo"] == cid.bibo_check(model, valid)  # the stored check is what the model does


def test_slip_model_works_as_a_nepsac_prediction_model():
    model = cid.load_slip_model(SLIP_FILE)
    nm = model.nepsac_model(y0=0.98, u0=0.17)
    cfg = NEPSACConfig(horizons=Horizons(N1=1, N2=5, Nu=4), lam=1.0,
                       constraints=Constraints(u_min=0.15, u_max=0.25, y_min=0.0, y_max=1.0))
    ctl = NEPSAC(nm, cfg, u0=0.17)
    x = nm.x0.copy()  # the "plant" is the model itself: tracking must then be near perfect
    ref = lambda k: max(0.98 - 0.02 * k, 0.2)  # noqa: E731
    errs = []
    for k in range(40):
        y = nm.output(0.0, x)
        res = ctl.step(y, [ref(k + j) for j in range(1, 6)])
        assert 0.15 - 1e-9 <= res.u <= 0.25 + 1e-9 and np.isfinite(res.u)
        x = nm.advance(0.0, x, res.u)
        errs.append(abs(nm.output(0.0, x) - ref(k + 1)))
    assert max(errs[10:]) < 0.01


def _rtctl(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "rtctl", *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=300)


def test_cli_identify_fill_writes_a_loadable_model(tmp_path):
    out = tmp_path / "fill.toml"
    r = _rtctl("identify", "fill", "-o", str(out), "--periods", "4")
    assert r.returncode == 0, r.stderr
    assert "calibration (poles and DC gain within 10 % of (5.33)): PASS" in r.stdout
    m = cid.load_fill_model(out)
    assert m.na == 3 and m.delay == 1
    assert "git_commit" in out.read_text()


def test_cli_identify_bad_parameter_is_one_line_exit_2():
    r = _rtctl("identify", "slip", "--param", "J_out_kgm=8.4")
    assert r.returncode == 2
    assert r.stderr.strip().startswith("rtctl: error: plant 'wet_clutch': unknown parameter params.J_out_kgm")
    assert len(r.stderr.strip().splitlines()) == 1
    r = _rtctl("identify", "fill", "--param", "temperature_C")
    assert r.returncode == 2 and "KEY=VALUE" in r.stderr
