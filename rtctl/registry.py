"""Names that the generic code looks up and the applications extend (DESIGN.md, "Layout").

Generic code never imports an application. Each lookup table below maps a name to an object
that is imported on first use, python-can's ``BACKENDS`` style: a generic table holds its own
entries, and an application adds its names through one module, ``rtctl/apps/<app>/registry.py``:
an application is a subpackage of :mod:`rtctl.apps` that has one. The registry modules are found
by listing that package's directory (no import of the applications' code, and no scan of the
installed distributions' metadata, which would cost every CLI start ~100 ms). A registry
module holds only strings, so loading it imports nothing heavy; it may define these tables:

- ``TASK_TYPES``: ``[[task]] type`` -> ``"module:attr"`` of a :class:`rtctl.tasklib.common.TaskType`
- ``METRIC_KINDS``: campaign ``[[metric]] kind`` -> ``"module:attr"`` of a ``MetricKind``
- ``REPRODUCE_CASES``: ``rtctl reproduce CASE`` -> ``"module"`` with ``run(out_dir, progress)``
- ``BENCHES``: ``rtctl bench NAME`` -> ``"module"`` with ``main(argv)``
- ``COMMAND_MODULES``: modules with ``add_commands(subparsers)`` (extra CLI commands)
- ``RUN_REVIEWS``: ``"module:attr"`` of a :class:`RunReview` (what a run of the application
  adds to the run summary, the verdict and the lockstep comparison)
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import pkgutil
from collections.abc import Iterator, Mapping
from types import ModuleType
from typing import Any, Protocol

APPS_PACKAGE = "rtctl.apps"
APP_TABLES = ("TASK_TYPES", "METRIC_KINDS", "REPRODUCE_CASES", "BENCHES", "COMMAND_MODULES", "RUN_REVIEWS")


class RegistryError(LookupError):
    """An application registry that repeats a name."""


def load_ref(ref: str) -> Any:
    """``"pkg.module:attr"`` -> the attribute; ``"pkg.module"`` -> the module."""
    module, _, attr = ref.partition(":")
    mod = importlib.import_module(module)
    return getattr(mod, attr) if attr else mod


@functools.cache
def app_registries() -> tuple[tuple[str, ModuleType], ...]:
    """``(app name, registry module)`` of every application, in name order."""
    apps = importlib.import_module(APPS_PACKAGE)  # the package itself: a docstring
    out = []
    for info in sorted(pkgutil.iter_modules(apps.__path__), key=lambda i: i.name):
        if info.ispkg and importlib.util.find_spec(f"{APPS_PACKAGE}.{info.name}.registry") is not None:
            out.append((info.name, importlib.import_module(f"{APPS_PACKAGE}.{info.name}.registry")))
    return tuple(out)


def app_entries(table: str) -> dict[str, str]:
    """One table merged over the applications (a name registered by two of them is an error)."""
    if table not in APP_TABLES:
        raise ValueError(f"unknown registry table {table!r} (known: {', '.join(APP_TABLES)})")
    out: dict[str, str] = {}
    owner: dict[str, str] = {}
    for app, mod in app_registries():
        entries = getattr(mod, table, {})
        if not isinstance(entries, Mapping):
            entries = {ref: ref for ref in entries}  # a list of refs (COMMAND_MODULES, RUN_REVIEWS)
        for name, ref in entries.items():
            if name in out:
                raise RegistryError(f"{table}: '{name}' is registered by both '{owner[name]}' and '{app}'")
            out[name] = ref
            owner[name] = app
    return out


class NameTable(Mapping):
    """Name -> object: the generic entries (objects or refs) plus the applications' ``table``.

    Refs are imported on first use and kept. A ``Mapping``: ``name in t``, ``t[name]``,
    ``sorted(t)`` list every name without importing any of them.
    """

    def __init__(self, what: str, builtin: Mapping[str, Any], table: str):
        self.what = what
        self._builtin = dict(builtin)
        self._table = table
        self._loaded: dict[str, Any] = {}

    @functools.cached_property
    def _entries(self) -> dict[str, Any]:
        apps = app_entries(self._table)
        clash = sorted(set(apps) & set(self._builtin))
        if clash:
            raise RegistryError(f"{self._table}: application names {clash} repeat built-in {self.what}s")
        return {**self._builtin, **apps}

    def __getitem__(self, name: str) -> Any:
        if name not in self._loaded:
            entry = self._entries[name]
            self._loaded[name] = load_ref(entry) if isinstance(entry, str) else entry
        return self._loaded[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def unknown(self, name: str) -> str:
        """The message for a name that is not in the table (lists the known ones)."""
        return f"unknown {self.what} {name!r} (known: {', '.join(sorted(self))})"


class RunReview(Protocol):
    """What an application adds to a finished run's summary, verdict and comparisons."""

    name: str

    def applies(self, run) -> bool:
        """Whether ``run`` (a loaded run directory) is a run of this application."""

    def summary_lines(self, run) -> list[str]:
        """Lines for the run summary and the report (the application's own table)."""

    def verdict(self, run) -> dict[str, Any]:
        """Figures of the run's verdict (e.g. engagements completed out of started, violations)."""

    def verdict_items(self, run) -> list:
        """The run verdict's items of this application (:class:`rtctl.rig.verdict.VerdictItem`)."""

    def records(self, run) -> list[dict[str, Any]]:
        """Per-event records that two equal runs share exactly (lockstep vs in-process)."""


def run_reviews(run) -> list[RunReview]:
    """The registered reviews that apply to ``run``."""
    reviews = [load_ref(ref) for ref in app_entries("RUN_REVIEWS").values()]
    return [r for r in reviews if r.applies(run)]
