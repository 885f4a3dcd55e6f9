"""Explicit tables as generated code: straight-line Python and C99 (thesis eq. 3.19–3.20).

An explicit table evaluated through generic numpy calls is not faster than a good dense QP
solver (a numpy call costs about a microsecond whatever its size); straight-line code with
the table's numbers as literals is. This module writes the table's online part — point
location, the affine law u = F_r θ + G_r of the first input(s), the clip to the input box
and the certified-set test — as

* **Python** (``python_source``/``write_python``): one function ``evaluate(theta)`` of plain
  float arithmetic on ``float`` literals, no numpy, returning ``(u, region, inside)`` with u a
  tuple of floats; loaded by :func:`rtctl.control.explicit.evaluate.load_evaluator`;
* **C99** (``c_sources``/``write_c``): one ``.c``/``.h`` pair, no allocation, no libraries
  beyond ``<math.h>``, the scalar type (``double`` or ``float``) chosen at export, like MPT3's
  ``toC``: ``int <prefix>_evaluate(const real theta[P], real u[NU], int *inside_certified)``
  returns the region (-1 outside X_F, u = NaN).

Both reproduce ``ExplicitTable.evaluate``: the same region tests ``H_r θ ≤ K_r + point_tol``
in the same region order (sequential for small tables, reproducing ``method="vector"``: the
first region that contains θ; the table's own search tree as nested branches for large
ones, reproducing ``method="tree"``), the same law and clip, and the certified-set answer of
the union test, decided per region by a small decision tree (``table_plan``, which states
the one approximation: piece rows within 1e-12 of a region facet count as that facet).
Non-finite θ is outside, as in the generic evaluator, without a separate test: every region
is bounded, so for θ with an infinite or NaN entry some row of every region evaluates to
+inf or NaN and its comparison fails (IEEE semantics; hence no ``-ffast-math`` for the C).
Rows are summed left to right with zero coefficients left out, so results differ from
numpy's by round-off only (the tests check 1e-12).

Every generated file carries the table's content hash (``CONTENT_SHA256``) and a hash of its
own generated body (``CODE_SHA256``): the loader refuses a file generated from another table
(stale) or edited by hand. A size budget (``budget_kb``; CLI ``--code-budget-kb``) stops
tables too large for straight-line code with an error naming the option. The certified-set
test is per region (the located region's own pieces for a recursive certificate, as
``ExplicitTable.evaluate``); generated Python over its budget keeps the best-ranked pieces as
code and calls ``_REST(theta, region)`` — bound by the loader to
``ExplicitTable.certified_in_region`` — for θ none of them holds (same answer; ``CODE_PIECES``
/ ``CERT_PIECES`` / ``USES_REST`` in the module say how much is code). The C export always
carries every piece.
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.control.explicit.codegen_options import C_REALS, DEFAULT_BUDGET_KB, LANGUAGES  # noqa: F401 (re-exported)
from rtctl.control.explicit.table import ExplicitTable, TableFileError
from rtctl.control.explicit.plan import CertNode, RegionCode, TablePlan, plan_table
from rtctl.errors import ModelError, RtctlError

PY_FORMAT = "rtctl-table-python"
C_FORMAT = "rtctl-table-c"
CODE_VERSION = 2  # 2: per-region certified pieces; size-limited Python asks the table for the rest
_BODY_MARK_PY = "# ---- generated code below; CODE_SHA256 covers it ----\n"
_BODY_MARK_C = "/* ---- generated code below; CODE_SHA256 covers it ---- */\n"


class CodeBudgetExceeded(RtctlError, ValueError):
    """The generated code would be larger than the size budget."""


class GeneratedCodeError(TableFileError):
    """A generated code file cannot be used (unreadable, not rtctl-generated). Names the file."""

    def __init__(self, message: str, *, file: str | None = None):
        self.file = file
        RtctlError.__init__(self, f"generated code {file}: {message}" if file else message)


class StaleGeneratedCode(GeneratedCodeError):
    """A generated file does not belong to the table (other content hash) or was edited."""


# ------------------------------------------------------------------------------------------
# expression writers
# ------------------------------------------------------------------------------------------


class _Lang:
    """Literal and operator spelling of one target language."""

    def __init__(self, name: str, real: str = "double"):
        self.name = name
        self.real = real

    def lit(self, x: float) -> str:
        x = float(x)
        if not np.isfinite(x):
            raise ModelError(f"code generation: non-finite coefficient {x}")
        if self.name == "c" and self.real == "float":
            return repr(float(np.float32(x))) + "f"
        return repr(x)

    def var(self, j: int) -> str:
        return f"t{j}"

    def affine(self, coeffs: np.ndarray, const: float | None) -> str:
        """Σ c_j t_j (+ const), left to right, zero coefficients left out (0·t = 0 for finite t)."""
        parts: list[str] = []
        for j, c in enumerate(coeffs):
            c = float(c)
            if c == 0.0:
                continue
            mag = abs(c)
            term = self.var(j) if mag == 1.0 else f"{self.lit(mag)}*{self.var(j)}"
            if not parts:
                parts.append(term if c > 0 else f"-{term}")
            else:
                parts.append(f" + {term}" if c > 0 else f" - {term}")
        if const is not None and (const != 0.0 or not parts):
            if not parts:
                parts.append(self.lit(const))
            else:
                parts.append(f" + {self.lit(const)}" if const >= 0 else f" - {self.lit(-const)}")
        return "".join(parts) if parts else self.lit(0.0)

    def row_test(self, a: np.ndarray, rhs: float) -> str:
        return f"{self.affine(a, None)} <= {self.lit(rhs)}"

    @property
    def AND(self) -> str:
        return " and " if self.name == "python" else " && "

    @property
    def OR(self) -> str:
        return " or " if self.name == "python" else " || "

    def conj(self, A: np.ndarray, rhs: np.ndarray) -> str:
        """All rows hold (a constant true for no rows)."""
        tests = [self.row_test(A[i], rhs[i]) for i in range(len(rhs))]
        if not tests:
            return "True" if self.name == "python" else "1"
        return self.AND.join(tests)

    def cert_expr(self, node: CertNode, keep=None, rest: str = "") -> str:
        """The certified-set decision tree as one lazily evaluated expression. ``keep(piece)``
        (Python only) selects the pieces written as code; an "any" leaf that drops some ends
        with the ``rest`` call (the table's own test), so the answer never changes."""
        f, t = ("False", "True") if self.name == "python" else ("0", "1")
        if node.kind == "true":
            return t
        if node.kind == "false":
            return f
        if node.kind == "any":
            ids = node.ids or [None] * len(node.pieces)
            terms = [f"({self.conj(A, b)})" for (A, b), pid in zip(node.pieces, ids) if keep is None or keep(pid)]
            if len(terms) < len(node.pieces):
                terms.append(rest)
            return "(" + self.OR.join(terms) + ")"
        test = self.row_test(node.a, node.rhs)
        left, right = self.cert_expr(node.left, keep, rest), self.cert_expr(node.right, keep, rest)
        if self.name == "python":
            if left == t and right == f:
                return f"({test})"
            return f"({left} if {test} else {right})"
        if left == t and right == f:
            return f"({test})"
        return f"(({test}) ? {left} : {right})"


def _lines_law_py(lang: _Lang, plan: TablePlan, rc: RegionCode, r: int, ind: str, keep=None) -> list[str]:
    out = []
    names = []
    for i in range(plan.n_inputs):
        v = f"u{i}"
        names.append(v)
        if not np.any(rc.F[i]):
            c = float(np.clip(rc.G[i], plan.u_lo, plan.u_hi))
            out.append(f"{ind}{v} = {lang.lit(c)}")
            continue
        out.append(f"{ind}{v} = {lang.affine(rc.F[i], float(rc.G[i]))}")
        if np.isfinite(plan.u_lo):
            out.append(f"{ind}if {v} < {lang.lit(plan.u_lo)}:")
            out.append(f"{ind}    {v} = {lang.lit(plan.u_lo)}")
        if np.isfinite(plan.u_hi):
            out.append(f"{ind}{'elif' if np.isfinite(plan.u_lo) else 'if'} {v} > {lang.lit(plan.u_hi)}:")
            out.append(f"{ind}    {v} = {lang.lit(plan.u_hi)}")
    tv = ", ".join(lang.var(j) for j in range(plan.n_params))
    cert = lang.cert_expr(rc.cert, keep, f"_REST(({tv},), {r})")
    out.append(f"{ind}return ({', '.join(names)},), {r}, {cert}")
    return out


def _lines_law_c(lang: _Lang, plan: TablePlan, rc: RegionCode, r: int, ind: str) -> list[str]:
    out = []
    for i in range(plan.n_inputs):
        if not np.any(rc.F[i]):
            out.append(f"{ind}u[{i}] = {lang.lit(float(np.clip(rc.G[i], plan.u_lo, plan.u_hi)))};")
            continue
        out.append(f"{ind}u[{i}] = {lang.affine(rc.F[i], float(rc.G[i]))};")
        if np.isfinite(plan.u_lo):
            out.append(f"{ind}if (u[{i}] < {lang.lit(plan.u_lo)}) u[{i}] = {lang.lit(plan.u_lo)};")
        if np.isfinite(plan.u_hi):
            out.append(f"{ind}if (u[{i}] > {lang.lit(plan.u_hi)}) u[{i}] = {lang.lit(plan.u_hi)};")
    out.append(f"{ind}*inside_certified = {lang.cert_expr(rc.cert)};")
    out.append(f"{ind}return {r};")
    return out


def _tree_lines(plan: TablePlan, node: int, ind: str, leaf_body) -> list[str]:
    """Nested branches over the table's search tree: node test a·θ ≤ b → left, else right."""
    tr = plan.tree
    lang = leaf_body.lang
    if node < 0:
        leaf = -node - 1
        lo, hi = tr["tree_leaf_offsets"][leaf], tr["tree_leaf_offsets"][leaf + 1]
        return leaf_body(tr["tree_leaf_regions"][lo:hi].tolist(), ind)
    test = lang.row_test(tr["tree_a"][node], float(tr["tree_b"][node]))
    left = _tree_lines(plan, int(tr["tree_left"][node]), ind + "    ", leaf_body)
    right = _tree_lines(plan, int(tr["tree_right"][node]), ind + "    ", leaf_body)
    if lang.name == "python":
        return [f"{ind}if {test}:", *left, f"{ind}else:", *right]
    return [f"{ind}if ({test}) {{", *left, f"{ind}}} else {{", *right, f"{ind}}}"]


def _check_budget(text: str, what: str, budget_kb: float, plan: TablePlan) -> None:
    size = len(text.encode())
    if size > budget_kb * 1024:
        raise CodeBudgetExceeded(
            f"table sha256 {plan.sha256[:16]}…: the generated {what} code is {size / 1024:.0f} kB "
            f"({len(plan.regions)} regions, {plan.location} point location), over the budget of {budget_kb:g} kB "
            "(--code-budget-kb / budget_kb): use the generic evaluator for this table or raise the budget"
        )


def _code_hash(body: str) -> str:
    return hashlib.sha256(body.encode()).hexdigest()


# ------------------------------------------------------------------------------------------
# Python
# ------------------------------------------------------------------------------------------


def python_source(table: ExplicitTable, *, location: str = "auto", budget_kb: float = DEFAULT_BUDGET_KB,
                  plan: TablePlan | None = None, hot_pieces: int | None = None) -> str:
    """The generated Python module for ``table`` (see the module docstring).

    The certified-set test is written as code for every piece when that fits ``budget_kb``;
    otherwise for the ``hot_pieces`` best-ranked pieces (``TablePlan.piece_rank``; by default
    as many as fit), and θ that none of them holds is answered by the table's own test
    (``ExplicitTable.certified_in_region``, bound by the loader): same answer, numpy cost."""
    plan = plan or plan_table(table, location)
    n_pieces = int(plan.stats.get("certified_pieces", 0))
    if hot_pieces is not None or n_pieces == 0 or plan.piece_rank is None:
        text = _python_text(plan, n_pieces if hot_pieces is None else int(hot_pieces), n_pieces)
        _check_budget(text, "python", budget_kb, plan)
        return text
    text = _python_text(plan, n_pieces, n_pieces)
    if _fits(text, budget_kb):
        return text
    lo, hi = 0, n_pieces - 1  # largest k that fits: bisection on the generated size
    best = _python_text(plan, 0, n_pieces)
    _check_budget(best, "python", budget_kb, plan)  # not even the region tests and laws fit
    while lo < hi:
        mid = (lo + hi + 1) // 2
        cand = _python_text(plan, mid, n_pieces)
        if _fits(cand, budget_kb):
            lo, best = mid, cand
        else:
            hi = mid - 1
    return best


def _fits(text: str, budget_kb: float) -> bool:
    return len(text.encode()) <= budget_kb * 1024


def _python_text(plan: TablePlan, hot: int, n_pieces: int) -> str:
    """The module with the certified-set code of the ``hot`` best-ranked pieces."""
    lang = _Lang("python")
    rank = plan.piece_rank
    keep = None if hot >= n_pieces or rank is None else (lambda pid: pid is not None and rank[pid] < hot)
    p = plan.n_params
    tv = ", ".join(lang.var(j) for j in range(p))
    nan_u = "(" + ", ".join(["_NAN"] * plan.n_inputs) + ",)"
    body: list[str] = [
        "_NAN = float(\"nan\")",
        f"_OUTSIDE = ({nan_u}, -1, False)",
        "_REST = None  # (theta, region) -> bool: the table's certified-set test, bound by the loader",
        "",
    ]
    if plan.location == "tree":  # one function per region (leaves share them): test, law, certified set
        for r, rc in enumerate(plan.regions):
            body += ["", f"def _r{r}({tv}):", f"    \"\"\"Region {r}: None unless θ is in it.\"\"\"",
                     f"    if {lang.conj(rc.rows, rc.rhs)}:"]
            body += _lines_law_py(lang, plan, rc, r, "        ", keep)
        body.append("")

    def leaf_body(regs, ind):
        out = []
        for r in regs:
            out.append(f"{ind}res = _r{r}({tv})")
            out.append(f"{ind}if res is not None:")
            out.append(f"{ind}    return res")
        out.append(f"{ind}return _OUTSIDE")
        return out

    leaf_body.lang = lang
    body += [
        "",
        "def evaluate(theta):",
        f"    \"\"\"(u, region, inside_certified) for θ = ({', '.join(plan.parameter_names)}); outside X_F: (NaN, -1, False).\"\"\"",
        f"    {tv}{',' if p == 1 else ''} = theta",
    ]
    if plan.location == "sequential":
        for r, rc in enumerate(plan.regions):
            body.append(f"    if {lang.conj(rc.rows, rc.rhs)}:")
            body += _lines_law_py(lang, plan, rc, r, "        ", keep)
        body.append("    return _OUTSIDE")
    else:
        body += _tree_lines(plan, 0, "    ", leaf_body)
    body_text = "\n".join(body) + "\n"
    uses_rest = "_REST((" in body_text
    header = (
        f'"""Explicit table {plan.sha256[:16]}… as straight-line Python (generated by rtctl; do not edit).\n\n'
        f"evaluate(theta) -> (u: tuple of {plan.n_inputs} float, region: int, inside_certified: bool), the same as\n"
        f"ExplicitTable.evaluate(theta, method=\"{'vector' if plan.location == 'sequential' else 'tree'}\"). "
        "Load it with rtctl.control.explicit.evaluate.load_evaluator"
        + (" (it binds _REST: the certified-set test of the pieces not written here)" if uses_rest else "")
        + ".\n\"\"\"\n\n"
        f'FORMAT = "{PY_FORMAT}"\n'
        f"CODE_VERSION = {CODE_VERSION}\n"
        f'CONTENT_SHA256 = "{plan.sha256}"\n'
        f'CODE_SHA256 = "{_code_hash(body_text)}"\n'
        f"N_PARAMS = {p}\n"
        f"N_INPUTS = {plan.n_inputs}\n"
        f"N_REGIONS = {len(plan.regions)}\n"
        f'LOCATION = "{plan.location}"\n'
        f"PARAMETERS = {tuple(plan.parameter_names)!r}\n"
        f"CERT_PIECES = {n_pieces}\n"
        f"CODE_PIECES = {min(hot, n_pieces)}  # certified pieces written as code (best-ranked first)\n"
        f"USES_REST = {uses_rest}\n\n"
    )
    return header + _BODY_MARK_PY + body_text


# ------------------------------------------------------------------------------------------
# C99
# ------------------------------------------------------------------------------------------


def c_identifier(name: str) -> str:
    """A C identifier prefix from a file stem (non-word characters → '_')."""
    s = re.sub(r"\W", "_", name)
    if not s or s[0].isdigit():
        s = "t_" + s
    return s


def c_sources(table: ExplicitTable, *, prefix: str = "rtctl_table", real: str = "double", location: str = "auto",
              budget_kb: float = DEFAULT_BUDGET_KB, header_name: str | None = None,
              plan: TablePlan | None = None) -> tuple[str, str]:
    """(.c text, .h text) for ``table`` with scalar type ``real`` ('double' or 'float')."""
    if real not in C_REALS:
        raise ModelError(f"C scalar type must be one of {C_REALS}, got {real!r} (--c-real)")
    if c_identifier(prefix) != prefix:
        raise ModelError(f"C prefix {prefix!r} is not an identifier (try {c_identifier(prefix)!r})")
    plan = plan or plan_table(table, location)
    lang = _Lang("c", real)
    p, nu = plan.n_params, plan.n_inputs
    P = prefix.upper()
    rt = f"{prefix}_real"
    hname = header_name or f"{prefix}.h"
    body: list[str] = [f'#include "{hname}"', "#include <math.h>", ""]
    if plan.location == "tree":  # one function per region (leaves share them): test, law, certified set
        tv = ", ".join(f"{rt} t{j}" for j in range(p))
        for r, rc in enumerate(plan.regions):
            body += [f"/* region {r}: -1 unless θ is in it */",
                     f"static int region{r}({tv}, {rt} u[{nu}], int *inside_certified)", "{",
                     f"    if ({lang.conj(rc.rows, rc.rhs)}) {{"]
            body += _lines_law_c(lang, plan, rc, r, "        ")
            body += ["    }", "    return -1;", "}", ""]
    args = ", ".join(f"t{j}" for j in range(p))

    def leaf_body(regs, ind):
        out = []
        for r in regs:
            out.append(f"{ind}if ((k = region{r}({args}, u, inside_certified)) >= 0) return k;")
        out.append(f"{ind}goto outside;")
        return out

    leaf_body.lang = lang
    body += [
        f"int {prefix}_evaluate(const {rt} theta[{P}_N_PARAMS], {rt} u[{P}_N_INPUTS], int *inside_certified)",
        "{",
        *[f"    const {rt} t{j} = theta[{j}];" for j in range(p)],
        *(["    int k;"] if plan.location == "tree" else []),
    ]
    if plan.location == "sequential":
        for r, rc in enumerate(plan.regions):
            body.append(f"    if ({lang.conj(rc.rows, rc.rhs)}) {{")
            body += _lines_law_c(lang, plan, rc, r, "        ")
            body.append("    }")
    else:
        body += _tree_lines(plan, 0, "    ", leaf_body)
    body += [
        *(["outside:"] if plan.location == "tree" else []),
        *[f"    u[{i}] = ({rt})NAN;" for i in range(nu)],
        "    *inside_certified = 0;",
        "    return -1;",
        "}",
        "",
        f"const char *{prefix}_content_sha256(void) {{ return {P}_CONTENT_SHA256; }}",
        "",
    ]
    c_body = "\n".join(body)
    h = "\n".join([
        f"/* Explicit table {plan.sha256[:16]}… as C99 (generated by rtctl; do not edit). */",
        f"#ifndef {P}_H",
        f"#define {P}_H",
        "",
        f'#define {P}_FORMAT "{C_FORMAT}"',
        f'#define {P}_CONTENT_SHA256 "{plan.sha256}"',
        f"#define {P}_N_PARAMS {p}",
        f"#define {P}_N_INPUTS {nu}",
        f"#define {P}_N_REGIONS {len(plan.regions)}",
        f'#define {P}_LOCATION "{plan.location}"',
        f"typedef {real} {rt};",
        "",
        f"/* θ = ({', '.join(plan.parameter_names)}).",
        "   Returns the critical region (-1 outside the feasible set: u = NaN) and sets",
        "   *inside_certified to 1 when θ lies in the certified set. No allocation, no state. */",
        f"int {prefix}_evaluate(const {rt} theta[{P}_N_PARAMS], {rt} u[{P}_N_INPUTS], int *inside_certified);",
        f"const char *{prefix}_content_sha256(void);",
        "",
        f"#endif /* {P}_H */",
        "",
    ])
    c_head = (
        f"/* Explicit table {plan.sha256[:16]}… as C99 (generated by rtctl; do not edit).\n"
        f"   FORMAT {C_FORMAT} CODE_VERSION {CODE_VERSION} REAL {real}\n"
        f"   CONTENT_SHA256 {plan.sha256}\n"
        f"   CODE_SHA256 {_code_hash(c_body)}\n"
        "   Compile without -ffast-math (NaN tests and evaluation order matter). */\n"
    )
    c_text = c_head + _BODY_MARK_C + c_body
    _check_budget(c_text + h, "C", budget_kb, plan)
    return c_text, h


# ------------------------------------------------------------------------------------------
# files
# ------------------------------------------------------------------------------------------


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_python(table: ExplicitTable, path: str | os.PathLike, *, location: str = "auto",
                 budget_kb: float = DEFAULT_BUDGET_KB) -> Path:
    """Write the generated Python module to ``path``."""
    path = Path(path)
    _write(path, python_source(table, location=location, budget_kb=budget_kb))
    return path


def write_c(table: ExplicitTable, path: str | os.PathLike, *, prefix: str | None = None, real: str = "double",
            location: str = "auto", budget_kb: float = DEFAULT_BUDGET_KB) -> tuple[Path, Path]:
    """Write ``path`` (.c) and the header next to it (same stem, .h); prefix from the stem."""
    path = Path(path)
    h_path = path.with_suffix(".h")
    prefix = prefix or c_identifier(path.stem)
    c_text, h_text = c_sources(table, prefix=prefix, real=real, location=location, budget_kb=budget_kb,
                               header_name=h_path.name)
    _write(h_path, h_text)
    _write(path, c_text)
    return path, h_path


def emit(table: ExplicitTable, languages, base: str | os.PathLike, *, out: str | os.PathLike | None = None,
         real: str = "double", location: str = "auto", budget_kb: float = DEFAULT_BUDGET_KB) -> list[Path]:
    """Write the table as each of ``languages`` next to ``base`` (its stem + .py / .c + .h),
    or to ``out`` when exactly one language is asked for. Returns the files written."""
    languages = list(dict.fromkeys(languages))
    for lang in languages:
        if lang not in LANGUAGES:
            raise ModelError(f"--emit must be one of {LANGUAGES}, got {lang!r}")
    if out is not None and len(languages) != 1:
        raise ModelError("-o/--output names one file: give one --emit language with it")
    base = Path(base)
    plan = plan_table(table, location)
    files: list[tuple[Path, str]] = []  # all generated (and budget-checked) before any is written
    for lang in languages:
        if lang == "python":
            path = Path(out) if out is not None else base.with_suffix(".py")
            files.append((path, python_source(table, budget_kb=budget_kb, plan=plan)))
        else:
            path = Path(out) if out is not None else base.with_suffix(".c")
            c_text, h_text = c_sources(table, prefix=c_identifier(path.stem), real=real, budget_kb=budget_kb,
                                       header_name=path.with_suffix(".h").name, plan=plan)
            files += [(path.with_suffix(".h"), h_text), (path, c_text)]
    for path, text in files:
        _write(path, text)
    return [path for path, _ in files]


@dataclass(frozen=True)
class GeneratedInfo:
    """What a generated file says about itself."""

    path: str
    language: str
    content_sha256: str
    code_sha256: str
    code_ok: bool  # its body still hashes to CODE_SHA256 (not edited)
    real: str | None = None  # C scalar type
    code_version: int | None = None  # the generator's CODE_VERSION


def read_generated(path: str | os.PathLike) -> GeneratedInfo:
    """Parse the header of a generated .py or .c file (TableFileError naming it otherwise)."""
    name = os.fspath(path)
    try:
        text = Path(name).read_text()
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError) as exc:
        raise GeneratedCodeError(f"cannot read it: {exc}", file=name) from None
    if name.endswith(".py"):
        lang, mark = "python", _BODY_MARK_PY
        m_fmt = re.search(r'^FORMAT = "([^"]+)"', text, re.M)
        m_c = re.search(r'^CONTENT_SHA256 = "([0-9a-f]{64})"', text, re.M)
        m_k = re.search(r'^CODE_SHA256 = "([0-9a-f]{64})"', text, re.M)
        m_v = re.search(r"^CODE_VERSION = (\d+)", text, re.M)
        real = None
        ok_fmt = m_fmt is not None and m_fmt.group(1) == PY_FORMAT
    elif name.endswith(".c"):
        lang, mark = "c", _BODY_MARK_C
        m_fmt = re.search(r"FORMAT (\S+) CODE_VERSION", text)
        m_c = re.search(r"CONTENT_SHA256 ([0-9a-f]{64})", text)
        m_k = re.search(r"CODE_SHA256 ([0-9a-f]{64})", text)
        m_v = re.search(r"CODE_VERSION (\d+)", text)
        m_r = re.search(r"REAL (double|float)", text)
        real = m_r.group(1) if m_r else None
        ok_fmt = m_fmt is not None and m_fmt.group(1) == C_FORMAT
    else:
        raise GeneratedCodeError("generated code must be a .py or a .c file", file=name)
    if not ok_fmt or m_c is None or m_k is None or mark not in text:
        raise GeneratedCodeError(f"not rtctl-generated {lang} table code (no {lang} table header)", file=name)
    body = text.split(mark, 1)[1]
    return GeneratedInfo(name, lang, m_c.group(1), m_k.group(1), _code_hash(body) == m_k.group(1), real,
                         int(m_v.group(1)) if m_v else None)


def check_generated(table: ExplicitTable, path: str | os.PathLike) -> GeneratedInfo:
    """Refuse a generated file that belongs to another table or was edited (names the file).

    For a .c file the header next to it (same stem, .h) must carry the same content hash."""
    info = read_generated(path)
    if info.content_sha256 != table.content_sha256:
        raise StaleGeneratedCode(
            f"generated from table sha256 {info.content_sha256[:16]}…, but this table is "
            f"{table.content_sha256[:16]}…: stale, regenerate it (rtctl emit TABLE --emit {info.language})",
            file=info.path,
        )
    if info.code_version != CODE_VERSION:
        raise StaleGeneratedCode(
            f"written by table code generator version {info.code_version}, this rtctl reads version {CODE_VERSION}: "
            f"regenerate it (rtctl emit TABLE --emit {info.language})", file=info.path)
    if not info.code_ok:
        raise StaleGeneratedCode("its code no longer matches its CODE_SHA256 (edited by hand?): regenerate it", file=info.path)
    if info.language == "c":
        h = Path(info.path).with_suffix(".h")
        if not h.is_file():
            raise GeneratedCodeError(f"the header {h.name} is missing next to it", file=info.path)
        m = re.search(r'_CONTENT_SHA256 "([0-9a-f]{64})"', h.read_text())
        if m is None or m.group(1) != table.content_sha256:
            raise StaleGeneratedCode(f"its table hash differs from this table's {table.content_sha256[:16]}… (stale header)",
                                     file=str(h))
    return info
