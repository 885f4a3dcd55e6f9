"""``rtctl certify SPEC`` and ``rtctl compile SPEC -o TABLE``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from rtctl.certify.pipeline import CertifyOutcome, certify
from rtctl.certify.spec import load_spec


def _print_outcome(out: CertifyOutcome) -> None:
    s = out.summary()
    verdict = "CERTIFIED" if out.certified else "NOT CERTIFIED"
    hz = s["horizons"]
    print(f"{s['spec']}: {verdict} ({s['kind']}) — N1={hz['N1']} Nu={hz['Nu']} N2={hz['N2']}")
    print(f"  reason: {s['reason']}")
    if out.persistent:
        p = out.persistent
        vols = ", ".join(f"{k}={v:.6g}" for k, v in p.get("volumes", {}).items() if v is not None)
        idx = ", ".join(f"{k}={v}" for k, v in p.get("indices", {}).items())
        print(f"  persistent ({p['test']}): certified={p['certified']}")
        if vols:
            print(f"    volumes: {vols}")
        if idx:
            print(f"    determinedness indices: {idx}")
        if p.get("counterexample"):
            ce = p["counterexample"]
            print(f"    counterexample: x_next={ce.get('x_next')} violation={ce.get('violation'):.3g}")
    if "explicit_regions" in s:
        print(f"  explicit table: {s['explicit_regions']} regions")
    if out.recursive:
        r = out.recursive
        print(f"  recursive (algorithm 6): certified={r['certified']} regions={r['regions']} "
              f"(from {r['initial_regions']}) iterations={r['iterations']} volume={r['volume']:.6g}")
    print("  timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in s["timings_s"].items()))


def _plots(out: CertifyOutcome, out_dir: Path) -> list[Path]:
    from rtctl.certify.plot import plot_polytopes

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    F = out.sets.get("feasibility_set")
    L = out.sets.get("lhs")
    names = None
    if out.persistent:
        names = out.persistent.get("state_names") or None
    dims = list(range(min(3, F.dim))) if F is not None else None
    if F is not None and not F.is_empty():
        polys, labels, colors = [F], ["X_F (feasible set)"], ["red"]
        if L is not None and not L.is_empty():
            polys.append(L)
            labels.append("R(X_F) ∩ X_F(Nu-1, N2-1)")
            colors.append("cyan")
        paths.append(plot_polytopes(polys, labels=labels, colors=colors, path=out_dir / "persistent_test.png",
                                    title=f"{out.spec.spec.name}: persistent feasibility test",
                                    axis_labels=names[: len(dims)] if names else None, dims=dims))
    O = out.sets.get("invariant_subset")
    if O is not None and len(O):
        paths.append(plot_polytopes(list(O.polytopes), colors=["green"] * len(O), path=out_dir / "invariant_subset.png",
                                    title=f"{out.spec.spec.name}: positively invariant subset O(X_F), {len(O)} regions",
                                    dims=list(range(min(3, O.dim)))))
    return paths


def certify_spec(spec_path: Path, out_dir: Path, *, progress: Callable[[str], None]) -> int:
    spec = load_spec(spec_path)
    out = certify(spec, want_table=False, progress=progress)
    _print_outcome(out)
    d = out_dir / spec.spec.name
    paths = _plots(out, d)
    (d / "certificate.json").write_text(json.dumps(out.summary(), indent=2, default=_default))
    print(f"  wrote {d / 'certificate.json'}" + "".join(f", {p.name}" for p in paths))
    return 0 if out.certified else 1


def compile_spec(spec_path: Path, table_path: Path, *, progress: Callable[[str], None], emit=None) -> int:
    """Compile the table; with ``emit`` (rtctl.certify.emit_cli.EmitOptions) also write generated code
    next to it. The table is written first: a code-size error does not lose it."""
    spec = load_spec(spec_path)
    out = certify(spec, want_table=True, progress=progress)
    _print_outcome(out)
    out.table.save(table_path)
    print(f"  wrote table {table_path} ({out.table.n_regions} regions, sha256 {out.table.content_sha256[:16]}…)")
    if emit is not None and emit.languages:
        from rtctl.certify.emit_cli import emit_code

        emit_code(out.table, table_path, emit, progress)
    return 0


def _default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
