"""DAQP, OSQP and the thesis's active set agree (issue 11, acceptance 3 and 4).

1,000 random feasible QPs (dense random ones and EPSAC's own, constraints active in a good
share) solved by the three backends through both entry points; infeasibility reported by
all; a missing daqp is a configuration error naming the option, exit 2 from the CLI.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons, build_qp, g_matrix
from rtctl.control.models.iomodel import IOModel
from rtctl.control.qp import BACKENDS, QPStatus, import_daqp, make_backend
from rtctl.errors import ModelError

ROOT = Path(__file__).resolve().parent.parent
MSD = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, D=[1, -1], Ts_s=0.01)


def _random_qps(rng, n_qps):
    """Dense random QPs with a known strictly feasible point, and EPSAC QPs of the MSD."""
    cfgs = [EPSACConfig(horizons=Horizons(1, 8, Nu), penalty=pen, lam=lam,
                        constraints=Constraints(u_min=-1, u_max=1, du_min=-0.4, du_max=0.4, y_min=-2, y_max=2))
            for Nu, pen, lam in ((1, "none", 0.0), (2, "increment", 0.05), (3, "u", 0.01))]
    Gs = [g_matrix(MSD, c.horizons) for c in cfgs]
    while True:
        if rng.random() < 0.5:
            n, m = int(rng.integers(1, 6)), int(rng.integers(1, 25))
            L = rng.normal(size=(n, n))
            H = L @ L.T + 0.1 * np.eye(n)
            M = rng.normal(size=(m, n))
            x0 = rng.normal(size=n)
            N = M @ x0 + rng.uniform(0.0, 1.0, m)
            yield H, rng.normal(scale=5.0, size=n), M, N
        else:
            i = int(rng.integers(len(cfgs)))
            cfg, G = cfgs[i], Gs[i]
            y_base = rng.uniform(-1.9, 1.9) + np.cumsum(rng.normal(0, 0.05, cfg.horizons.n_pred))
            u_prev = rng.uniform(-0.9, 0.9)
            qp = build_qp(G, y_base, np.full(cfg.horizons.n_pred, rng.uniform(-3, 3)), np.full(cfg.horizons.Nu, u_prev), u_prev, cfg)
            yield qp.H, qp.f, qp.M, qp.N


def test_three_backends_agree_on_1000_feasible_qps():
    rng = np.random.default_rng(11)
    one_off = {b: make_backend(b) for b in BACKENDS}
    checked, active_cases, worst = 0, 0, 0.0
    for H, f, M, N in _random_qps(rng, 1000):
        res = {b: s.solve(H, f, M, N) for b, s in one_off.items()}
        ok = {b: r.ok for b, r in res.items()}
        if not any(ok.values()):
            continue  # an EPSAC QP that is infeasible for every backend (output far out)
        assert all(ok.values()), {b: r.status for b, r in res.items()}
        x = res["active_set"].x
        for b in ("daqp", "osqp"):
            worst = max(worst, float(np.max(np.abs(res[b].x - x))))
        assert np.all(M @ res["daqp"].x <= N + 1e-9)
        active_cases += res["active_set"].active.size > 0
        checked += 1
        if checked == 1000:
            break
    print(f"\n1000 feasible QPs ({active_cases} with active constraints): max |x_daqp/osqp - x_active_set| = {worst:.3g}")
    assert worst <= 1e-6, worst
    assert active_cases > 300


def test_prepared_solves_equal_one_off_solves():
    rng = np.random.default_rng(5)
    n, m = 3, 12
    L = rng.normal(size=(n, n))
    H, M = L @ L.T + np.eye(n), rng.normal(size=(m, n))
    for b in BACKENDS:
        prepared, one_off = make_backend(b), make_backend(b)
        prepared.prepare(H, M)
        for _ in range(50):
            f = rng.normal(scale=4, size=n)
            N = M @ rng.normal(size=n) + rng.uniform(0, 1, m)
            r1, r2 = prepared.solve_prepared(f, N), one_off.solve(H, f, M, N)
            assert r1.ok and r2.ok
            assert np.max(np.abs(r1.x - r2.x)) <= 1e-8, b


@pytest.mark.parametrize("backend", BACKENDS)
def test_infeasible_is_reported_including_constraints_on_the_data_alone(backend):
    s = make_backend(backend)
    H = np.array([[2.0]])
    M = np.array([[1.0], [-1.0], [0.0]])  # the zero row: a constraint the data must meet (y(t+1) in EPSAC)
    s.prepare(H, M)
    assert s.solve_prepared(np.array([1.0]), np.array([1.0, 1.0, 0.5])).ok
    assert s.solve_prepared(np.array([1.0]), np.array([1.0, 1.0, -0.5])).status is QPStatus.INFEASIBLE
    assert s.solve_prepared(np.array([1.0]), np.array([1.0, -2.0, 0.5])).status is QPStatus.INFEASIBLE
    assert s.solve_prepared(np.array([1.0]), np.array([1.0, 1.0, 0.5])).ok  # and recovers


def test_missing_daqp_is_a_configuration_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "daqp", None)  # makes `import daqp` raise ImportError
    with pytest.raises(ModelError, match="solver = 'daqp'.*daqp package"):
        import_daqp()
    with pytest.raises(ModelError, match="pip install daqp"):
        EPSACConfig(solver="daqp")
    EPSACConfig(solver="osqp")  # the others need no daqp


@pytest.mark.parametrize("what", ["scenario", "spec"])
def test_missing_daqp_cli_exit_2_names_file_and_option(tmp_path, what):
    shadow = tmp_path / "shadow"
    shadow.mkdir()
    (shadow / "daqp.py").write_text("raise ImportError('No module named daqp (test shadow)')\n")
    env = {"PYTHONPATH": f"{shadow}:{ROOT}", "PATH": "/usr/bin:/bin"}
    if what == "scenario":
        f = tmp_path / "s.toml"
        f.write_text((ROOT / "rtctl" / "scenarios" / "msd_epsac.toml").read_text())
        cmd = [sys.executable, "-m", "rtctl", "validate", str(f)]
    else:
        f = tmp_path / "spec.toml"
        f.write_text((ROOT / "specs" / "msd.toml").read_text())
        cmd = [sys.executable, "-m", "rtctl", "certify", str(f), "--output-dir", str(tmp_path), "-q"]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    line = p.stderr.strip().splitlines()[-1]
    assert line.startswith("rtctl: error:") and str(f) in line and "solver = 'daqp'" in line and "daqp package" in line
    # the same file with another backend is fine
    f.write_text(f.read_text().replace('solver = "daqp"', 'solver = "osqp"'))
    if what == "scenario":
        assert subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120).returncode == 0
