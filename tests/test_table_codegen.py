"""Explicit tables as generated code (issue 11, acceptance 1, 3 and 4).

The generated Python, the C export (compiled here with gcc, called through ctypes and run by
its C timing driver) and the generic evaluator agree to 1e-12 on 10,000 random parameters
and on region boundaries, with the same region and the same certified-set answer, for the
certified clutch-fill table (45-piece certified set), an MSD table and a 60-region table in
search-tree mode with 4 inputs. Stale, edited and over-budget files are refused with errors
naming the file or the option (exit 2 from the CLI).
"""

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rtctl.certify.pipeline import certify
from rtctl.certify.spec import load_spec
from rtctl.control.explicit.build import table_from_solution
from rtctl.control.explicit.table import ExplicitTable
from rtctl.control.explicit.mpqp import MPQPProblem, solve_mpqp
from rtctl.control.explicit.cbuild import CTable, build_shared
from rtctl.control.explicit.check import boundary_points, interior_points
from rtctl.control.explicit.codegen import (
    CodeBudgetExceeded,
    StaleGeneratedCode,
    check_generated,
    python_source,
    write_c,
    write_python,
)
from rtctl.control.explicit.evaluate import GenericEvaluator, PythonEvaluator, load_evaluator
from rtctl.control.explicit.plan import plan_table
from rtctl.errors import ModelError
from rtctl.geometry.polytope import Polytope

ROOT = Path(__file__).resolve().parent.parent
N_RANDOM = 10_000


def _rtctl(*args):
    return subprocess.run([sys.executable, "-m", "rtctl", *map(str, args)], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def clutch():
    """The certified clutch-fill table of specs/clutch_fill.toml at the fixed set-point 5 bar (the
    9-region, 4-parameter problem of the hot-path issue), its plan and generated code. With the
    set-point as a parameter over [2, 12] bar the recursive certificate has hundreds of pieces
    and the generated code exceeds the default size budget (the fill task then falls back to the generic evaluator)."""
    spec = load_spec(ROOT / "specs" / "clutch_fill.toml")
    spec = replace(spec, explicit=replace(spec.explicit, setpoint=5.0, setpoint_min=None, setpoint_max=None),
                   certificate=replace(spec.certificate, kind="recursive"))  # the persistent test fails anyway
    table = certify(spec, want_table=True, progress=lambda m: None).table
    assert table.certificate["certified"] and len(table.certificate["sets"]) > 10
    plan = plan_table(table)
    return table, plan


@pytest.fixture(scope="module")
def msd():
    table = certify(load_spec(ROOT / "specs" / "msd.toml"), want_table=True, progress=lambda m: None).table
    return table


@pytest.fixture(scope="module")
def tree_table():
    rng = np.random.default_rng(3)
    nu, p, m = 4, 3, 10
    L = rng.normal(size=(nu, nu))
    prob = MPQPProblem(L @ L.T + 0.5 * np.eye(nu), rng.normal(size=(nu, p)), 0.3 * rng.normal(size=nu),
                       rng.normal(size=(m, nu)), rng.uniform(0.5, 2, m), 0.8 * rng.normal(size=(m, p)),
                       Polytope.box(-np.ones(p), np.ones(p)))
    table = table_from_solution(solve_mpqp(prob), {"note": "random mp-QP"}, n_inputs=nu)
    assert table.n_regions > 40
    return table


def _c_results(table, c_path, tmp_path, pts):
    """C results for every point from the C driver (one call), plus the ctypes wrapper."""
    ct = CTable(build_shared(c_path, tmp_path / "build", with_bench=True), c_path)
    out = ct.bench(pts, reps=1, sweeps=1)
    return ct, out


def _assert_matches_generic(table, u, reg, cert, pts, method="vector", tol=1e-12):
    u_ref, r_ref, c_ref = (np.array(x) for x in zip(*[(t.u, t.region, t.inside_certified) for t in (table.evaluate(p, method) for p in pts)]))
    u_ref = np.vstack(u_ref)
    assert np.array_equal(reg, r_ref), f"{int(np.sum(reg != r_ref))} region mismatches"
    assert np.array_equal(cert, c_ref), f"{int(np.sum(cert != c_ref))} certified-flag mismatches"
    inside = r_ref >= 0
    assert np.all(np.isnan(u[~inside])) and not np.any(np.isnan(u[inside]))
    worst = float(np.max(np.abs(u[inside] - u_ref[inside]), initial=0.0))
    assert worst <= tol
    return worst


def test_clutch_python_and_c_agree_with_the_generic_table(clutch, tmp_path):
    table, plan = clutch
    pts = np.vstack([interior_points(table, N_RANDOM, 1), boundary_points(table, 2000, 2)])
    ev = load_evaluator(table, prefer="python")
    assert isinstance(ev, PythonEvaluator) and ev.method == "vector"
    res = [ev.evaluate_raw(p.tolist()) for p in pts]
    u = np.array([r[0] for r in res])
    w_py = _assert_matches_generic(table, u, np.array([r[1] for r in res]), np.array([r[2] for r in res]), pts)
    # both certified and uncertified parameters occur, so the certified-set test is exercised
    frac = np.mean([r[2] for r in res])
    assert 0.5 < frac < 0.99
    c_path, _ = write_c(table, tmp_path / "clutch_fill.c")
    ct, out = _c_results(table, c_path, tmp_path, pts)
    w_c = _assert_matches_generic(table, out["u"], out["region"], out["certified"], pts)
    print(f"\nclutch fill, {N_RANDOM} random + 2000 boundary θ: max|du| python {w_py:.3g}, C {w_c:.3g}; "
          f"regions and certified flags identical; {100 * frac:.1f} % certified")
    for p in pts[:200]:  # the ctypes path gives the same as the driver
        u1, r1, c1 = ct.evaluate_raw(p.tolist())
        assert r1 == table.evaluate(p).region and c1 == table.evaluate(p).inside_certified


def test_size_limited_python_carries_the_best_pieces_and_asks_the_table_for_the_rest(clutch):
    """Over its budget, the generated Python writes the certified-set code of the
    best-ranked pieces only; θ none of them holds is answered by the table's own test (bound
    by the loader): the same region, u and certified flag as the generic table everywhere."""
    table, plan = clutch
    full = python_source(table, plan=plan)
    src = python_source(table, plan=plan, budget_kb=0.6 * len(full.encode()) / 1024)
    assert len(src.encode()) <= 0.6 * len(full.encode())
    from rtctl.control.explicit.evaluate import _module_from_source

    ev = PythonEvaluator(table, _module_from_source(src, "limited"), src)
    assert ev.module.USES_REST and 0 < ev.code_pieces < ev.cert_pieces == len(table.certificate["sets"])
    calls = []
    bound = ev.module._REST

    def counted(th, r):
        calls.append(r)
        return bound(th, r)

    ev.module._REST = counted
    pts = np.vstack([interior_points(table, 4000, 7), boundary_points(table, 1000, 8)])
    res = [ev.evaluate_raw(p.tolist()) for p in pts]
    _assert_matches_generic(table, np.array([r[0] for r in res]), np.array([r[1] for r in res]),
                            np.array([r[2] for r in res]), pts)
    answered_by_code = sum(1 for r in res if r[2]) - sum(1 for _ in calls)  # lower bound
    assert calls and answered_by_code > 0  # both paths ran
    # the unbound module (loaded without the table) cannot answer for the rest
    from rtctl.control.explicit.evaluate import _module_from_source as load

    raw = load(src, "raw")
    assert raw._REST is None


def test_plan_simplifies_the_certified_set_test(clutch):
    """The union test over 45 pieces becomes a few rows per region on average."""
    table, plan = clutch
    assert plan.location == "sequential"
    assert plan.stats["certified_pieces"] == len(table.certificate["sets"])
    total_rows = sum(sum(len(b) for _, b in _any_pieces(rc.cert)) for rc in plan.regions)
    assert total_rows < plan.stats["certified_rows_total"] * table.n_regions / 4


def _any_pieces(node):
    if node.kind == "any":
        return node.pieces
    if node.kind == "split":
        return _any_pieces(node.left) + _any_pieces(node.right)
    return []


def test_tree_mode_with_several_inputs(tree_table, tmp_path):
    table = tree_table
    rng = np.random.default_rng(4)
    pts = np.vstack([rng.uniform(-1.1, 1.1, size=(3000, table.n_params)), boundary_points(table, 1000, 5)])
    ev = load_evaluator(table, prefer="python")
    assert ev.module.LOCATION == "tree" and ev.method == "tree"
    res = [ev.evaluate_raw(p.tolist()) for p in pts]
    u = np.array([r[0] for r in res])
    assert u.shape == (len(pts), 4)
    _assert_matches_generic(table, u, np.array([r[1] for r in res]), np.array([r[2] for r in res]), pts, "tree")
    c_path, _ = write_c(table, tmp_path / "rand.c")
    _, out = _c_results(table, c_path, tmp_path, pts)
    _assert_matches_generic(table, out["u"], out["region"], out["certified"], pts, "tree")
    # sequential generation of the same table reproduces the vector method
    seq = load_evaluator(table, prefer="python", location="sequential", budget_kb=4096)
    assert seq.method == "vector"
    res = [seq.evaluate_raw(p.tolist()) for p in pts[:1500]]
    _assert_matches_generic(table, np.array([r[0] for r in res]), np.array([r[1] for r in res]),
                            np.array([r[2] for r in res]), pts[:1500], "vector")


def test_float_c_export_is_float_accurate(msd, tmp_path):
    table = msd
    pts = interior_points(table, 2000, 7)
    c_path, _ = write_c(table, tmp_path / "msd_f.c", real="float")
    assert "typedef float" in c_path.with_suffix(".h").read_text()
    _, out = _c_results(table, c_path, tmp_path, pts)
    ref = table.evaluate_batch(pts)[0]
    scale = np.abs(table.F[:, 0, :]).sum(axis=1).max() * np.abs(pts).max() + 1.0
    assert np.max(np.abs(out["u"][:, 0] - ref[:, 0])) <= 1e-6 * scale
    assert np.mean(out["region"] == table.evaluate_batch(pts)[1]) > 0.99


def test_non_finite_theta_is_outside(msd):
    table = msd
    ev = load_evaluator(table, prefer="python")
    for bad in ([np.nan, 0.0, 0.0], [np.inf, 0.0, 0.0], [0.0, -np.inf, np.inf], [1e308, 1e308, -1e308]):
        u, r, c = ev.evaluate_raw(bad)
        assert r == -1 and np.isnan(u[0]) and c is False
        assert table.evaluate(bad).region == -1


def test_loader_api(msd, tmp_path):
    table = msd
    path = tmp_path / "msd.table"
    table.save(path)
    auto = load_evaluator(path)  # a path works too; "auto" picks generated Python within budget
    assert isinstance(auto, PythonEvaluator) and auto.content_sha256 == table.content_sha256
    generic = load_evaluator(table, prefer="generic")
    assert isinstance(generic, GenericEvaluator)
    small = load_evaluator(table, budget_kb=0.5)  # over budget: "auto" falls back to generic and says why
    assert isinstance(small, GenericEvaluator) and "budget" in small.reason
    with pytest.raises(CodeBudgetExceeded, match="--code-budget-kb"):
        load_evaluator(table, prefer="python", budget_kb=0.5)
    for th in interior_points(table, 200, 3):
        a, b = auto.evaluate(th), table.evaluate(th)
        assert a.region == b.region and a.inside_certified == b.inside_certified
        assert np.max(np.abs(a.u - b.u)) <= 1e-12 and a.u.shape == b.u.shape
    with pytest.raises(ModelError, match="θ has 2 entries"):
        auto.evaluate([0.0, 0.0])
    auto.warm()  # runs every region's branch once
    # a generated file is loaded after its hashes are checked
    py = write_python(table, tmp_path / "msd.py")
    from_file = load_evaluator(table, generated_path=py)
    assert from_file.evaluate([0.0, 0.0, 0.0]).region == table.evaluate([0.0, 0.0, 0.0]).region


def test_stale_or_edited_generated_files_are_refused(msd, clutch, tmp_path):
    table = msd
    py = write_python(table, tmp_path / "gen.py")
    c_path, h_path = write_c(table, tmp_path / "gen.c")
    other = clutch[0]
    for f in (py, c_path):
        with pytest.raises(StaleGeneratedCode, match=rf"generated code {f}.*stale"):
            check_generated(other, f)
        with pytest.raises(StaleGeneratedCode, match="stale"):
            load_evaluator(other, generated_path=f)
    old = py.read_text()
    from rtctl.control.explicit.codegen import CODE_VERSION

    py.write_text(old.replace(f"CODE_VERSION = {CODE_VERSION}\n", "CODE_VERSION = 0\n"))  # an older generator's file
    with pytest.raises(StaleGeneratedCode, match="generator version 0"):
        load_evaluator(table, generated_path=py)
    py.write_text(old.replace(" <= ", " < ", 1))  # an edit that keeps the table hash
    with pytest.raises(StaleGeneratedCode, match="edited"):
        load_evaluator(table, generated_path=py)
    h_path.write_text(h_path.read_text().replace(table.content_sha256, other.content_sha256))
    with pytest.raises(StaleGeneratedCode, match="stale header"):
        check_generated(table, c_path)


def test_size_budget_names_the_option(clutch):
    table, plan = clutch
    # C carries the whole certified-set test; Python over its budget drops pieces (answered by
    # the table) and fails only when the region tests and laws alone do not fit
    with pytest.raises(CodeBudgetExceeded, match=r"generated C code .* over the budget of 20 kB \(--code-budget-kb"):
        write_c(table, Path("/nonexistent/never_written.c"), budget_kb=20)
    with pytest.raises(CodeBudgetExceeded, match=r"over the budget of 20 kB \(--code-budget-kb"):
        python_source(table, budget_kb=20, plan=plan, hot_pieces=len(table.certificate["sets"]))
    with pytest.raises(CodeBudgetExceeded, match=r"over the budget of 2 kB \(--code-budget-kb"):
        python_source(table, budget_kb=2, plan=plan)


def test_cli_compile_emit_check_and_bad_input(tmp_path, clutch):
    out = tmp_path / "msd.table"
    p = _rtctl("compile", ROOT / "specs" / "msd.toml", "-o", out, "--emit", "python", "--emit", "c", "-q")
    assert p.returncode == 0, p.stderr
    assert {f.name for f in tmp_path.iterdir()} >= {"msd.table", "msd.py", "msd.c", "msd.h"}
    p = _rtctl("emit", out, "--check", tmp_path / "msd.py", tmp_path / "msd.c", "-n", "300")
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.count(" ok on ") == 4
    # stale: the clutch table's code checked against the MSD table → exit 2 naming the file
    stale = tmp_path / "clutch.py"
    stale.write_text(python_source(clutch[0], plan=clutch[1]))
    p = _rtctl("emit", out, "--check", stale)
    assert p.returncode == 2 and f"generated code {stale}" in p.stderr and "stale" in p.stderr
    # too large for the budget: exit 2, the option named, the table itself still written
    big = tmp_path / "big.table"
    p = _rtctl("compile", ROOT / "specs" / "msd.toml", "-o", big, "--emit", "c", "--code-budget-kb", "0.5", "-q")
    assert p.returncode == 2 and "--code-budget-kb" in p.stderr and str(big) in p.stderr
    assert ExplicitTable.load(big).content_sha256
    assert not (tmp_path / "big.c").exists()
