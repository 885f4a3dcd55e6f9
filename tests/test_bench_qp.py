"""`rtctl bench qp SPEC --json` prints exactly the keys issue 11 names, with consistent
figures (timings are not asserted: the machine is shared; agreement figures are)."""

import json
import subprocess
import sys
from pathlib import Path

from rtctl.certify.pipeline import certify
from rtctl.certify.spec import load_spec

ROOT = Path(__file__).resolve().parent.parent
KEYS = {"table_generic", "table_python", "table_c", "daqp", "osqp", "active_set", "epsac_step"}


def test_bench_qp_json_keys_and_agreement(tmp_path):
    table = certify(load_spec(ROOT / "specs" / "msd.toml"), want_table=True, progress=lambda m: None).table
    path = tmp_path / "msd.table"
    table.save(path)
    p = subprocess.run([sys.executable, "-m", "rtctl", "bench", "qp", str(ROOT / "specs" / "msd.toml"), "--table", str(path),
                        "-n", "150", "--seconds", "2", "--json"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert set(res) == KEYS
    assert set(res["epsac_step"]) == {"daqp", "osqp", "active_set"}
    for k, v in [*((k, res[k]) for k in KEYS - {"epsac_step"}), *res["epsac_step"].items()]:
        assert 0 < v["median_us"] <= v["p99_us"], k
    for k in ("table_python", "table_c", "daqp", "active_set"):
        assert res[k]["max_abs_diff"] <= 1e-9, k
    assert res["osqp"]["max_abs_diff"] <= 1e-6
    assert res["epsac_step"]["osqp"]["max_abs_diff"] <= 1e-6 and res["epsac_step"]["active_set"]["max_abs_diff"] <= 1e-9
