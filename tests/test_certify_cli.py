"""rtctl certify / compile end to end on spec files, including bad input (acceptance 6)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.control.explicit.table import ExplicitTable

ROOT = Path(__file__).resolve().parent.parent
MSD = (ROOT / "specs" / "msd.toml").read_text()


def _rtctl(*args):
    return subprocess.run([sys.executable, "-m", "rtctl.cli", *map(str, args)], capture_output=True, text=True, timeout=600)


def _spec(tmp_path, text, name="spec.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_certify_msd_prints_and_writes_the_certificate(tmp_path):
    p = _rtctl("certify", ROOT / "specs" / "msd.toml", "--output-dir", tmp_path, "-q")
    assert p.returncode == 0, p.stderr
    assert "CERTIFIED (persistent)" in p.stdout and "i_L=30" in p.stdout
    cert = json.loads((tmp_path / "msd" / "certificate.json").read_text())
    assert cert["certified"] and cert["persistent"]["volumes"]["X_F"] > 0
    assert (tmp_path / "msd" / "persistent_test.png").stat().st_size > 1000


def test_compile_writes_a_table_that_knows_its_certified_set(tmp_path):
    out = tmp_path / "msd.table"
    p = _rtctl("compile", _spec(tmp_path, MSD.replace("setpoint = 0.0", "setpoint_min = -1.5\nsetpoint_max = 1.5")), "-o", out, "-q")
    assert p.returncode == 0, p.stderr
    table = ExplicitTable.load(out)
    assert table.certificate["kind"] == "persistent" and table.certificate["certified"]
    # inside the certified set (origin, any set-point in range) and outside (y far out)
    assert table.evaluate(table.theta([0.0, 0.0, 0.0], w=1.0)).inside_certified
    res = table.evaluate(table.theta([1.99, -1.99, 1.0], w=0.0))
    assert not res.inside_certified
    assert res.region < 0 or np.isfinite(res.u).all()


def test_unbounded_constraints_are_an_error_for_compile_and_not_certified_for_certify(tmp_path):
    spec = _spec(tmp_path, MSD.replace("y_min = -2.0\n", ""))
    p = _rtctl("compile", spec, "-o", tmp_path / "t", "-q")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "y_min" in p.stderr
    p = _rtctl("certify", spec, "--output-dir", tmp_path, "-q")
    assert p.returncode == 1 and "NOT CERTIFIED" in p.stdout and "unbounded" in p.stdout.lower()


def test_region_budget_is_a_clear_error(tmp_path):
    text = MSD.replace("setpoint = 0.0", "setpoint_min = -1.5\nsetpoint_max = 1.5\nmax_regions = 2")
    p = _rtctl("compile", _spec(tmp_path, text), "-o", tmp_path / "t", "-q")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "region" in p.stderr.lower() and not (tmp_path / "t").exists()


def test_unstable_model_fails_the_persistent_test_with_a_counterexample(tmp_path):
    # pole at z = 1.8 and |u| <= 0.05 N: the persistent test of corollary 3.3.2 fails
    text = MSD.replace("A = [1.0, -1.902, 0.9264]", "A = [1.0, -2.6, 1.44]").replace("u_max = 1.0", "u_max = 0.05").replace("u_min = -1.0", "u_min = -0.05")
    text += '\n[certificate]\nkind = "persistent"\n'
    p = _rtctl("certify", _spec(tmp_path, text), "--output-dir", tmp_path, "-q")
    assert p.returncode == 1 and "NOT CERTIFIED" in p.stdout and "counterexample" in p.stdout
    cert = json.loads((tmp_path / "msd" / "certificate.json").read_text())
    assert not cert["certified"] and "outside X_F" in cert["reason"]
    ce = np.array(cert["persistent"]["counterexample"]["x_next"])
    assert ce.shape == (3,)


@pytest.mark.parametrize("mutate, culprit", [
    (lambda s: s.replace("[cost]", "[cots]"), "cots"),
    (lambda s: s.replace('penalty = "none"', 'penalty = "nonsense"'), "cost.penalty"),
    (lambda s: s.replace("N2 = 8", "N2 = 0"), "N2"),
])
def test_bad_spec_names_the_culprit(tmp_path, mutate, culprit):
    p = _rtctl("certify", _spec(tmp_path, mutate(MSD)), "-q")
    assert p.returncode == 2 and culprit in p.stderr and len(p.stderr.strip().splitlines()) == 1
