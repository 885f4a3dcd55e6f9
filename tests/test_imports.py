"""The import graph of ``rtctl`` (DESIGN.md, "Layers and the direction of imports").

Every ``import``/``from ... import`` in every module of the package is read from the source
(module level and inside functions alike: a deferred import is still a dependency) and
resolved to the module it loads. Checked: ``rtctl.control`` never imports ``rtctl.certify``,
``rtctl.geometry`` imports neither (nor anything above it), and the graph has no cycle.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "rtctl"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is a module of the package."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        cand = ".".join(parts[:k])
        if cand in known:
            return cand
    return None


def _imports(mod: str, path: Path, known: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                anchor = mod.split(".") if is_pkg else mod.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            # "from pkg import sub" loads pkg.sub when sub is a module
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for name in names:
            target = _resolve(name, known) if name.startswith("rtctl") else None
            if target is not None and target != mod:
                out.add(target)
    return out


def _graph() -> dict[str, set[str]]:
    known = _modules()
    return {m: _imports(m, p, known) for m, p in known.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


GRAPH = _graph()


def test_the_walk_sees_the_known_edges():
    """The walker itself: edges that exist in the source are found (module level, deferred)."""
    assert "rtctl.geometry.polytope" in GRAPH["rtctl.control.mpqp"]
    assert "rtctl.control.mpqp" in GRAPH["rtctl.certify.pwa_mpc"]  # imported inside a function
    assert "rtctl.geometry.polytope" in GRAPH["rtctl.geometry"]  # package __init__ re-export
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_control_never_imports_certify():
    bad = {m: sorted(t for t in deps if t.startswith("rtctl.certify"))
           for m, deps in GRAPH.items() if m.startswith("rtctl.control")}
    assert not {m: d for m, d in bad.items() if d}


def test_geometry_is_the_bottom_layer():
    above = ("rtctl.control", "rtctl.certify", "rtctl.runtime", "rtctl.reproduce", "rtctl.tasklib", "rtctl.cli")
    bad = {m: sorted(t for t in deps if t.startswith(above))
           for m, deps in GRAPH.items() if m.startswith("rtctl.geometry")}
    assert not {m: d for m, d in bad.items() if d}


def test_no_import_cycles():
    assert _cycles(GRAPH) == []


@pytest.mark.parametrize("mod", sorted(m for m in GRAPH if m.startswith(("rtctl.geometry", "rtctl.control", "rtctl.certify"))))
def test_every_module_imports(mod):
    importlib.import_module(mod)
