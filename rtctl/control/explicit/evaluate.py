"""One loader for explicit-table evaluators: generic (numpy), generated Python, compiled C.

    from rtctl.control.explicit.evaluate import load_evaluator

    ev = load_evaluator(table)                                  # "auto": generated Python if it fits the budget
    ev = load_evaluator(table, prefer="generic")                # ExplicitTable.evaluate itself
    ev = load_evaluator(table, generated_path="fill_table.py")  # a file from `rtctl compile/emit --emit python`
    ev = load_evaluator(table, prefer="c", generated_path="fill_table.c")  # gcc + ctypes (verification)

    res = ev.evaluate(theta)           # TableResult(u: ndarray, region: int, inside_certified: bool)
    u, region, inside = ev.evaluate_raw(theta)   # hot path: u as a tuple of floats, θ a list of floats

``table`` is an :class:`~rtctl.control.explicit.table.ExplicitTable` or a path to a table
file. Every evaluator gives the same result as ``ExplicitTable.evaluate(theta, ev.method)``
— same region, same u (to round-off), same certified-set answer (the tests check 1e-12 on
random parameters and on region boundaries). A generated file is checked against the table
before it is used: one generated from another table (content hash) or edited by hand is
refused with :class:`~rtctl.control.explicit.codegen.StaleGeneratedCode` naming the file.

``prefer``:

* ``"auto"`` (default): ``generated_path`` if given (Python or C by its suffix); otherwise the
  table is generated as Python in memory when it fits the size budget — straight-line Python
  is faster than the generic evaluator on every table within the budget (``rtctl bench qp``)
  — and the generic evaluator is used when it does not (``ev.reason`` says why). A large
  certified set is written as code for as many of its best-ranked pieces as fit; θ that
  none of them holds is answered by the table's own test (same answer, numpy cost);
* ``"generic"``: numpy point location (``location="tree"`` selects the tree method);
* ``"python"``: generated Python (from ``generated_path`` or in memory; over budget → error);
* ``"c"``: the C export compiled with gcc and called through ctypes (each call costs the
  ctypes overhead, so this is for verification and benchmarks, not the runtime's hot path).

Real-time use: ``load_evaluator`` (code generation with its LPs — seconds for a certified
table; pass ``generated_path`` to skip it — or compilation) belongs in a task's ``configure``; then ``ev.warm()`` runs every region's code once; ``evaluate``/``evaluate_raw``
are real-time safe. A consumer keeps one small adapter around ``ev.evaluate_raw`` so that
swapping the generic evaluator for the generated one is a one-line change.
"""

from __future__ import annotations

import os
import tempfile
import types
from pathlib import Path

import numpy as np

from rtctl.control.explicit.table import ExplicitTable, TableResult
from rtctl.control.explicit.codegen import (
    DEFAULT_BUDGET_KB,
    CodeBudgetExceeded,
    check_generated,
    python_source,
    write_c,
)
from rtctl.control.explicit.plan import plan_table
from rtctl.errors import ModelError

PREFER = ("auto", "generic", "python", "c")


class TableEvaluator:
    """Common part: provenance, θ checks, ``evaluate`` built on ``evaluate_raw``."""

    kind = "generic"

    def __init__(self, table: ExplicitTable, method: str, reason: str = ""):
        self.table = table
        self.method = method  # the ExplicitTable.evaluate method this evaluator reproduces
        self.reason = reason
        self.content_sha256 = table.content_sha256
        self.n_params = table.n_params
        self.n_inputs = table.n_inputs
        self.parameter_names = table.parameter_names

    def evaluate_raw(self, theta) -> tuple[tuple[float, ...], int, bool]:
        raise NotImplementedError

    def evaluate(self, theta) -> TableResult:
        """Same as ``ExplicitTable.evaluate(theta, self.method)``. Real-time safe."""
        u, r, c = self.evaluate_raw(self._floats(theta))
        return TableResult(np.array(u, dtype=float), r, bool(c))

    def _floats(self, theta) -> list:
        th = theta.tolist() if isinstance(theta, np.ndarray) else list(theta)
        if isinstance(th, float) or len(th) != self.n_params:
            n = 1 if isinstance(th, float) else len(th)
            raise ModelError(f"θ has {n} entries, the table has {self.n_params} ({', '.join(self.parameter_names)})")
        return th

    def warm(self) -> None:
        """Configure phase: evaluate one point of every region (and one outside), so that
        every branch has run once before the first real-time call."""
        for r in range(self.table.n_regions):
            c, _ = self.table.region(r).chebyshev_ball()
            self.evaluate_raw([float(v) for v in c])
        self.evaluate_raw([float("nan")] * self.n_params)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.kind} table {self.content_sha256[:12]} method={self.method}>"


class GenericEvaluator(TableEvaluator):
    """``ExplicitTable.evaluate`` (numpy)."""

    kind = "generic"

    def evaluate(self, theta) -> TableResult:
        return self.table.evaluate(theta, self.method)

    def evaluate_raw(self, theta) -> tuple[tuple[float, ...], int, bool]:
        res = self.table.evaluate(theta, self.method)
        return tuple(res.u.tolist()), res.region, res.inside_certified


class PythonEvaluator(TableEvaluator):
    """Generated straight-line Python (``table_codegen.python_source``)."""

    kind = "python"

    def __init__(self, table: ExplicitTable, module: types.ModuleType, source: str, reason: str = ""):
        super().__init__(table, "vector" if module.LOCATION == "sequential" else "tree", reason)
        self.module = module
        self.source = source
        self.code_pieces = int(getattr(module, "CODE_PIECES", 0))
        self.cert_pieces = int(getattr(module, "CERT_PIECES", 0))
        if getattr(module, "USES_REST", False):
            module._REST = table.certified_in_region  # pieces not written as code: the table's own test
        self._fn = module.evaluate

    def evaluate_raw(self, theta) -> tuple[tuple[float, ...], int, bool]:
        """θ as a list/tuple of floats (a numpy array works, at numpy-scalar speed)."""
        return self._fn(theta)

    def evaluate(self, theta) -> TableResult:
        u, r, c = self._fn(self._floats(theta))
        return TableResult(np.array(u, dtype=float), r, c)


class CEvaluator(TableEvaluator):
    """The C export, compiled with gcc, through ctypes (verification, benchmarks)."""

    kind = "c"

    def __init__(self, table: ExplicitTable, ctable, c_path: Path, location: str, reason: str = ""):
        super().__init__(table, "vector" if location == "sequential" else "tree", reason)
        self.ctable = ctable
        self.c_path = c_path
        self.real = ctable.real

    def evaluate_raw(self, theta) -> tuple[tuple[float, ...], int, bool]:
        return self.ctable.evaluate_raw(theta)


def _module_from_source(source: str, name: str) -> types.ModuleType:
    mod = types.ModuleType(name)
    mod.__file__ = name
    exec(compile(source, name, "exec"), mod.__dict__)  # generated by python_source, hash-checked
    return mod


def _as_table(table) -> ExplicitTable:
    if isinstance(table, ExplicitTable):
        return table
    if isinstance(table, (str, os.PathLike)):
        return ExplicitTable.load(table)
    raise ModelError(f"table must be an ExplicitTable or a table file path, got {type(table).__name__}")


def _location_of_c(c_path: Path) -> str:
    import re

    m = re.search(r'_LOCATION "(sequential|tree)"', c_path.with_suffix(".h").read_text())
    return m.group(1) if m else "sequential"


def _load_python_file(table: ExplicitTable, path: Path, reason: str) -> PythonEvaluator:
    check_generated(table, path)
    source = path.read_text()
    ev = PythonEvaluator(table, _module_from_source(source, str(path)), source, reason)
    ev.reason = f"{reason}: {_coverage(ev)}"
    return ev


def _coverage(ev: PythonEvaluator) -> str:
    if ev.cert_pieces == 0 or ev.code_pieces >= ev.cert_pieces:
        return f"certified-set test as code ({ev.cert_pieces} pieces)"
    return (f"certified-set code for the {ev.code_pieces} best-ranked of {ev.cert_pieces} pieces, "
            "the rest through the table's own test")


def _load_c(table: ExplicitTable, c_path: Path, build_dir: Path | None, reason: str) -> CEvaluator:
    from rtctl.control.explicit.cbuild import CTable, build_shared

    check_generated(table, c_path)
    out = Path(build_dir) if build_dir else Path(tempfile.mkdtemp(prefix="rtctl-ctable-"))
    lib = build_shared(c_path, out, with_bench=True)
    ct = CTable(lib, c_path)
    if ct.content_sha256 != table.content_sha256:  # the library reports the hash compiled into it
        raise ModelError(f"{lib}: compiled hash {ct.content_sha256[:16]}… differs from the table's")
    return CEvaluator(table, ct, c_path, _location_of_c(c_path), reason)


def load_evaluator(
    table,
    prefer: str = "auto",
    generated_path: str | os.PathLike | None = None,
    *,
    location: str = "auto",
    budget_kb: float = DEFAULT_BUDGET_KB,
    build_dir: str | os.PathLike | None = None,
    c_real: str = "double",
) -> TableEvaluator:
    """An evaluator for ``table`` (see the module docstring). Not real-time safe.

    ``location`` ("auto" | "sequential" | "tree") applies to code generated here and to the
    generic method ("tree" → method="tree", else "vector"); ``budget_kb`` is the size budget
    for code generated here; ``build_dir``/``c_real`` apply to ``prefer="c"`` without a file.
    """
    if prefer not in PREFER:
        raise ModelError(f"prefer must be one of {PREFER}, got {prefer!r}")
    tab = _as_table(table)
    generic_method = "tree" if location == "tree" else "vector"
    if prefer == "generic":
        return GenericEvaluator(tab, generic_method, "asked for the generic evaluator")
    if generated_path is not None:
        path = Path(generated_path)
        if not path.is_file():
            raise FileNotFoundError(f"generated table code {path} not found")
        if path.suffix == ".py" and prefer in ("auto", "python"):
            return _load_python_file(tab, path, f"generated Python {path}")
        if path.suffix == ".c" and prefer in ("auto", "c"):
            return _load_c(tab, path, build_dir, f"generated C {path}")
        raise ModelError(f"generated_path {path} does not fit prefer={prefer!r} (a .py for python, a .c for c)")
    if prefer == "c":
        out = Path(build_dir) if build_dir else Path(tempfile.mkdtemp(prefix="rtctl-ctable-"))
        out.mkdir(parents=True, exist_ok=True)
        c_path, _ = write_c(tab, out / "rtctl_table.c", real=c_real, location=location, budget_kb=budget_kb)
        return _load_c(tab, c_path, out, "C generated for this table")
    plan = plan_table(tab, location)
    try:
        source = python_source(tab, budget_kb=budget_kb, plan=plan)
    except CodeBudgetExceeded as exc:
        if prefer == "python":
            raise
        return GenericEvaluator(tab, generic_method, f"generic: {exc}")
    name = f"<rtctl table {tab.content_sha256[:16]}>"
    ev = PythonEvaluator(tab, _module_from_source(source, name), source, "Python generated in memory")
    ev.reason = f"Python generated in memory ({len(source.encode()) / 1024:.0f} kB): {_coverage(ev)}"
    return ev
