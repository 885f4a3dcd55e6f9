"""``rtctl emit TABLE --emit python|c`` and ``rtctl emit TABLE --check FILE`` (+ the
``--emit`` options of ``rtctl compile``).

Generated code goes next to the table (its stem + ``.py`` / ``.c`` + ``.h``) or to ``-o``.
``--check`` refuses a file generated from another table or edited (exit 2, naming the file)
and otherwise compares it with the generic evaluator on random parameters of X_F and on
region boundaries (a .c file is compiled with gcc for that); exit 1 if they disagree.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

DOUBLE_TOL = 1e-12  # agreement of generated double code with the generic evaluator
FLOAT_TOL = 1e-4  # float C export: u to about float precision of the law's terms


@dataclass(frozen=True)
class EmitOptions:
    languages: tuple[str, ...]
    c_real: str
    location: str
    budget_kb: float
    output: str | None = None


def add_emit_arguments(p: argparse.ArgumentParser, *, required: bool) -> None:
    from rtctl.control.explicit.codegen_options import C_REALS, DEFAULT_BUDGET_KB, LANGUAGES, LOCATIONS

    p.add_argument("--emit", action="append", choices=LANGUAGES, required=required,
                   help="write the table as generated code (repeatable: --emit python --emit c)")
    p.add_argument("--c-real", choices=C_REALS, default="double", help="C scalar type (default double)")
    p.add_argument("--location", choices=LOCATIONS, default="auto",
                   help="point location in the generated code (auto: sequential up to 16 regions, else the tree)")
    p.add_argument("--code-budget-kb", type=float, default=DEFAULT_BUDGET_KB,
                   help=f"size budget of the generated code (default {DEFAULT_BUDGET_KB:g} kB)")


def emit_options(args) -> EmitOptions:
    return EmitOptions(tuple(args.emit or ()), args.c_real, args.location, args.code_budget_kb,
                       getattr(args, "code_output", None))


def emit_code(table, base: Path, opts: EmitOptions, progress) -> list[Path]:
    from rtctl.control.explicit.codegen import CodeBudgetExceeded, emit

    if opts.budget_kb <= 0:
        raise ValueError(f"--code-budget-kb must be > 0, got {opts.budget_kb:g}")
    progress(f"generating {', '.join(opts.languages)} code ({opts.location} point location)")
    try:
        files = emit(table, opts.languages, base, out=opts.output, real=opts.c_real, location=opts.location,
                     budget_kb=opts.budget_kb)
    except CodeBudgetExceeded as exc:
        raise CodeBudgetExceeded(f"table file {base}: {exc}") from None
    for f in files:
        print(f"  wrote {f} ({f.stat().st_size / 1024:.1f} kB, table sha256 {table.content_sha256[:16]}…)")
    return files


def check_code(table, files: list[str], n_points: int, seed: int) -> int:
    """Hash check (raises → exit 2) and functional agreement (exit 1 on disagreement)."""
    import tempfile

    from rtctl.control.explicit.check import agreement, boundary_points, interior_points
    from rtctl.control.explicit.codegen import check_generated
    from rtctl.control.explicit.evaluate import load_evaluator

    inner = interior_points(table, n_points, seed)
    edge = boundary_points(table, n_points, seed + 1)
    status = 0
    for f in files:
        info = check_generated(table, f)
        with tempfile.TemporaryDirectory(prefix="rtctl-check-") as tmp:
            ev = load_evaluator(table, generated_path=f, build_dir=tmp)
            tol = FLOAT_TOL if info.real == "float" else DOUBLE_TOL
            results = [(name, agreement(table, ev, pts)) for name, pts in (("random", inner), ("boundary", edge))]
        for name, a in results:
            if info.real == "float":  # float rounding moves boundary points across facets: only u must agree
                ok = a["max_abs_du"] <= tol and (name == "boundary" or a["nan_mismatches"] == 0)
            else:
                ok = a["max_abs_du"] <= tol and a["region_mismatches"] == a["certified_mismatches"] == a["nan_mismatches"] == 0
            status |= 0 if ok else 1
            print(f"{f}: {'ok' if ok else 'DISAGREES'} on {a['n_points']} {name} points — max|Δu| {a['max_abs_du']:.3g} "
                  f"(tol {tol:g}), region mismatches {a['region_mismatches']}, certified-flag mismatches "
                  f"{a['certified_mismatches']}, inside/outside mismatches {a['nan_mismatches']}")
    return status


def _cmd_emit(args) -> int:
    from rtctl.control.explicit.table import ExplicitTable

    table = ExplicitTable.load(args.table)
    if args.check:
        if args.emit:
            raise ValueError("give either --emit or --check, not both")
        return check_code(table, args.check, args.points, args.seed)
    if not args.emit:
        raise ValueError("nothing to do: give --emit python|c (or --check FILE)")

    def progress(msg: str) -> None:
        if not args.quiet:
            print(f"  .. {msg}", file=sys.stderr, flush=True)

    emit_code(table, Path(args.table), emit_options(args), progress)
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("emit", help="write an explicit table as generated Python/C, or --check a generated file")
    s.add_argument("table")
    add_emit_arguments(s, required=False)
    s.add_argument("-o", "--output", dest="code_output", help="output file (one --emit language)")
    s.add_argument("--check", nargs="+", metavar="FILE", help="verify generated file(s) against the table")
    s.add_argument("-n", "--points", type=int, default=2000, help="points per check (default 2000)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(fn=_cmd_emit)
