"""The import graph of ``rtctl/``, ``drivers/`` and ``plants/`` (DESIGN.md, "Layers and the
direction of imports").

Every ``import``/``from ... import`` in every module of the three trees is read from the source
(module level and inside functions alike: a deferred import is still a dependency) and resolved
to the module it loads. Checked: imports point downward only through the layers of
:data:`LAYERS`, the graph has no cycle, and nothing outside ``rtctl.apps`` imports an
application (generic code finds application names through :mod:`rtctl.registry`).
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TREES = ("rtctl", "drivers", "plants")

# Bottom first. A module belongs to the layer of its longest matching prefix; it may import its
# own layer and the ones below. plants/ is physics (below the runtime), except the ECU process
# and the plant registry, which sit on the bus side (drivers/).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("rtctl", "rtctl.errors", "rtctl.signals", "rtctl.config", "rtctl.tomlwrite", "rtctl.tasks", "rtctl.registry"),
    ("rtctl.platform",),
    ("rtctl.geometry",),
    ("rtctl.control",),
    ("rtctl.certify",),
    ("plants",),
    ("rtctl.runtime",),
    ("drivers",),
    ("plants.ecu", "plants.registry"),
    ("rtctl.tasklib",),
    ("rtctl.viz", "rtctl.report", "rtctl.rig", "rtctl.campaign", "rtctl.reproduce"),
    ("rtctl.bench",),
    ("rtctl.apps",),
    ("rtctl.cli", "rtctl.__main__"),
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for tree in TREES for p in sorted((ROOT / tree).rglob("*.py"))}


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is a module of the trees."""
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
            target = _resolve(name, known) if name.split(".")[0] in TREES else None
            if target is not None and target != mod:
                out.add(target)
    return out


def _graph() -> dict[str, set[str]]:
    known = _modules()
    return {m: _imports(m, p, known) for m, p in known.items()}


def layer_of(mod: str) -> int:
    best_len, best = -1, -1
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (mod == p or mod.startswith(p + ".")) and len(p) > best_len:
                best_len, best = len(p), i
    return best


def upward_arrows(graph: dict[str, set[str]]) -> list[str]:
    return [f"{m} (layer {layer_of(m)}) -> {t} (layer {layer_of(t)})"
            for m, deps in sorted(graph.items()) for t in sorted(deps) if layer_of(t) > layer_of(m)]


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
    """The walker itself: edges that exist in the source are found (module level, deferred, all three trees)."""
    assert "rtctl.geometry.polytope" in GRAPH["rtctl.control.explicit.mpqp"]
    assert "rtctl.control.explicit.mpqp" in GRAPH["rtctl.certify.pwa_mpc"]  # imported inside a function
    assert "rtctl.geometry.polytope" in GRAPH["rtctl.geometry"]  # package __init__ re-export
    assert "drivers.frames" in GRAPH["drivers.dbc_gen"]
    assert "plants.base" in GRAPH["drivers.inprocess"]
    assert "drivers.frames" in GRAPH["plants.registry"]  # deferred
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_every_module_has_a_layer():
    assert [m for m in GRAPH if layer_of(m) < 0] == []


def test_the_layer_check_can_fail():
    assert upward_arrows({"rtctl.control.x": {"rtctl.certify.y"}, "rtctl.certify.y": set()}) == [
        "rtctl.control.x (layer 3) -> rtctl.certify.y (layer 4)"]
    assert upward_arrows({"drivers.frames": {"plants.registry"}, "plants.registry": set()})


def test_imports_point_downward_only():
    assert upward_arrows(GRAPH) == []


def test_no_import_cycles():
    assert _cycles(GRAPH) == []


def test_generic_code_never_imports_an_application():
    bad = {m: sorted(t for t in deps if t.startswith("rtctl.apps"))
           for m, deps in GRAPH.items() if not m.startswith("rtctl.apps")}
    assert {m: d for m, d in bad.items() if d} == {}


def test_an_application_registry_imports_nothing():
    """``rtctl/apps/<app>/registry.py`` holds strings only: loading it (every CLI start) is free."""
    for path in sorted((ROOT / "rtctl" / "apps").glob("*/registry.py")):
        tree = ast.parse(path.read_text())
        assert not [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))], path


def test_every_registered_name_resolves():
    from rtctl.bench import BENCHES
    from rtctl.campaign.metrics import METRIC_KINDS
    from rtctl.campaign.metrics.kind import MetricKind
    from rtctl.registry import app_entries, app_registries, load_ref
    from rtctl.reproduce import CASES
    from rtctl.tasklib import TASK_TYPES, TaskType

    assert {name for name, _ in app_registries()} == {"clutch", "hydrostat"}
    assert all(isinstance(TASK_TYPES[n], TaskType) for n in TASK_TYPES)
    assert {"clutch_fill", "clutch_slip", "hydro_dnmpc_agent", "epsac"} <= set(TASK_TYPES)
    assert all(isinstance(METRIC_KINDS[n], MetricKind) for n in METRIC_KINDS)
    assert all(callable(CASES[n].run) for n in CASES)
    assert all(callable(BENCHES[n].main) for n in BENCHES)
    assert all(hasattr(load_ref(m), "add_commands") for m in app_entries("COMMAND_MODULES"))
    for ref in app_entries("RUN_REVIEWS"):
        review = load_ref(ref)
        assert all(callable(getattr(review, f)) for f in ("applies", "summary_lines", "verdict", "verdict_items", "records"))


def test_an_unknown_name_lists_the_known_ones():
    from rtctl.tasklib import TASK_TYPES

    msg = TASK_TYPES.unknown("clutch_fil")
    assert "unknown task type 'clutch_fil'" in msg and "clutch_fill" in msg and "epsac" in msg


def test_the_cli_help_imports_no_numerics():
    """``rtctl --help`` (and so the start of every ECU and node process, which parse the CLI)
    imports none of numpy, scipy, matplotlib, cantools."""
    code = ("import sys, rtctl.cli; rtctl.cli.build_parser(); "
            "print(sorted(m for m in ('numpy', 'scipy', 'matplotlib', 'cantools', 'can') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("mod", sorted(m for m in GRAPH if m.startswith(("rtctl.geometry", "rtctl.control", "rtctl.certify",
                                                                           "rtctl.apps", "drivers", "plants"))))
def test_every_module_imports(mod):
    importlib.import_module(mod)


def test_an_old_import_path_still_works_with_a_warning():
    """The alias table of the layout change (rtctl/_moved.py): one release, one table, no shims."""
    import warnings

    from rtctl._moved import MOVED

    code = ("import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
            "try:\n    import rtctl.control.epsac\nexcept DeprecationWarning as w:\n    print(w)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert "rtctl.control.epsac moved to rtctl.control.linear.epsac" in out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from rtctl.control.epsac import EPSAC as old
        from rtctl.control.explicit_table import build_table as split_part  # a split module: both parts
        from rtctl.control.linear.epsac import EPSAC as new
        from rtctl.control.explicit.build import build_table
    assert old is new and split_part is build_table
    known = _modules()
    for old_name, new_name in MOVED.items():
        assert old_name not in known, f"{old_name} exists again beside its alias"
        for part in (new_name,) if isinstance(new_name, str) else new_name:
            assert part in known, f"alias {old_name} -> {part}: no such module"
