"""Which signals are shown together: one view per subsystem, one panel per unit (data-driven).

The layout is computed from the signal names alone, so the clutch and hydrostat views appear
as soon as their plants' signals do, and any other plant gets views of its own:

1. the subsystem of ``"clutch.p[bar]"`` is its first name component, ``clutch`` (titles:
   ``hydro`` -> hydrostat); known applications come first (clutch, hydrostat), then
   subsystems with plant sensors, then the others alphabetically; the timing view is separate
   (:func:`timing_panels`);
2. inside a subsystem, one panel per unit, so measured, ground-truth (``*_true``) and set-point
   signals of the same quantity share axes (pressure [bar], speeds [rpm], strokes [%]); when
   a panel holds references (``*_ref``, ``*_sp``, ``*_set``), what they track (and its
   ``*_true``/``*_meas``) stays together and the rest of that unit gets a panel of its own;
3. mode outputs (``Task.mode_outputs``) of a subsystem get a "modes" panel of their own;
4. a reference produced elsewhere (``fill.p_ref[bar]``, ``slip.slip_ref[1]``: a name ending in
   ``_ref``, ``_sp`` or ``_set``) also joins the panel of every signal ``<sub>.<base>[unit]``
   with the same base name and unit, so "pressure vs reference" is one panel;
5. derived signals (:data:`DERIVED`) are added when their inputs are recorded: the clutch slip
   ``clutch.slip[1]`` = (w_in - w_out) / w_in from the two shaft speeds (SIGNALS.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

import numpy as np

from rtctl.signals import parse_signal

__all__ = ["Panel", "View", "DERIVED", "signal_views", "timing_panels", "subsystem_of", "SUBSYSTEM_TITLES"]

SUBSYSTEM_TITLES = {"clutch": "clutch", "hydro": "hydrostat"}
_FIRST = ("clutch", "hydro")
_REF_SUFFIXES = ("_ref", "_sp", "_set")


def _slip(w_in: np.ndarray, w_out: np.ndarray) -> np.ndarray:
    """Normalised slip s = (w_in - w_out) / w_in (SIGNALS.md); NaN where w_in = 0."""
    w_in = np.asarray(w_in, dtype=float)
    out = np.full(w_in.shape, np.nan)
    np.divide(w_in - np.asarray(w_out, dtype=float), w_in, out=out, where=w_in != 0)
    return out


@dataclass(frozen=True)
class Derived:
    inputs: tuple[str, ...]
    fn: Callable[..., np.ndarray]
    doc: str


DERIVED: dict[str, Derived] = {
    "clutch.slip[1]": Derived(("clutch.w_in[rpm]", "clutch.w_out[rpm]"), _slip, "(w_in - w_out) / w_in"),
}


@dataclass(frozen=True)
class Panel:
    """One plot: signals sharing a unit (or the modes of a subsystem)."""

    title: str
    unit: str
    signals: tuple[str, ...]


@dataclass(frozen=True)
class View:
    """One subsystem: its title and panels."""

    name: str  # subsystem key, "clutch"
    title: str
    panels: tuple[Panel, ...]


def subsystem_of(signal: str) -> str:
    return parse_signal(signal).name.split(".", 1)[0]


def _short(signal: str) -> str:
    s = parse_signal(signal)
    return s.name.split(".", 1)[1] if "." in s.name else s.name


def _ref_base(signal: str) -> str | None:
    short = parse_signal(signal).name.rsplit(".", 1)[-1]
    for suf in _REF_SUFFIXES:
        if short.endswith(suf) and len(short) > len(suf):
            return short[: -len(suf)]
    return None


def _base(signal: str) -> str:
    """Leaf name without a reference or ground-truth/measurement suffix: w1_ref, w1_true -> w1."""
    short = parse_signal(signal).name.rsplit(".", 1)[-1]
    for suf in (*_REF_SUFFIXES, "_true", "_meas"):
        if short.endswith(suf) and len(short) > len(suf):
            return short[: -len(suf)]
    return short


def available_derived(signals: Iterable[str]) -> dict[str, Derived]:
    have = set(signals)
    return {name: d for name, d in DERIVED.items() if name not in have and all(i in have for i in d.inputs)}


def signal_views(signals: Iterable[str], modes: Iterable[str] = (), first: Iterable[str] = ()) -> list[View]:
    """The views of a set of recorded signals (see the module docstring); subsystems named in
    ``first`` (e.g. those with plant sensors) come right after the known applications."""
    sigs = list(dict.fromkeys(signals))
    sigs += list(available_derived(sigs))
    modes = set(modes)
    by_sub: dict[str, dict[str, list[str]]] = {}
    mode_sigs: dict[str, list[str]] = {}
    for s in sigs:
        sub = subsystem_of(s)
        if s in modes:
            mode_sigs.setdefault(sub, []).append(s)
        else:
            by_sub.setdefault(sub, {}).setdefault(parse_signal(s).unit, []).append(s)
    # rule 4: references join the panels of what they refer to
    leaf = {}
    for s in sigs:
        p = parse_signal(s)
        leaf.setdefault((p.name.rsplit(".", 1)[-1], p.unit), []).append(s)
    for s in sigs:
        base = _ref_base(s)
        if base is None or s in modes:
            continue
        unit = parse_signal(s).unit
        for target in leaf.get((base, unit), []):
            sub = subsystem_of(target)
            panel = by_sub.get(sub, {}).get(unit)
            if panel is not None and s not in panel:
                panel.append(s)
    first = set(first)
    # rule 2b: a unit panel with references splits off what no reference tracks (a pump speed
    # beside the motor speeds and their set-points would flatten them)
    split: dict[str, list[list[str]]] = {}
    for sub, units in by_sub.items():
        for unit, ss in units.items():
            tracked = {b for x in ss if (b := _ref_base(x)) is not None}
            a = [x for x in ss if _base(x) in tracked]
            b = [x for x in ss if _base(x) not in tracked]
            split.setdefault(sub, []).extend([a, b] if a and b else [ss])
    subs = sorted(set(by_sub) | set(mode_sigs),
                  key=lambda k: (_FIRST.index(k) if k in _FIRST else len(_FIRST), k not in first, k))
    views = []
    for sub in subs:
        panels = [
            Panel(f"{SUBSYSTEM_TITLES.get(sub, sub)} [{parse_signal(ss[0]).unit}]: {', '.join(_label(s, sub) for s in ss)}",
                  parse_signal(ss[0]).unit, tuple(ss))
            for ss in split.get(sub, [])
        ]
        if sub in mode_sigs:
            ss = mode_sigs[sub]
            panels.append(Panel(f"{SUBSYSTEM_TITLES.get(sub, sub)} modes: {', '.join(_label(s, sub) for s in ss)}", "1", tuple(ss)))
        views.append(View(sub, SUBSYSTEM_TITLES.get(sub, sub), tuple(panels)))
    return views


def _label(signal: str, sub: str) -> str:
    return _short(signal) if subsystem_of(signal) == sub else parse_signal(signal).name


def timing_panels(groups: Mapping[str, tuple[str, ...]]) -> list[Panel]:
    """Timing view: per group, execution time and release jitter [us] of each task, and misses."""
    panels = []
    for g, tasks in groups.items():
        names = tasks or ("release",)
        panels.append(Panel(f"{g}: execution time [us]", "us", tuple(f"{g}/{t}/exec_us" for t in names)))
        panels.append(Panel(f"{g}: release jitter [us]", "us", tuple(f"{g}/{t}/jitter_us" for t in names)))
        panels.append(Panel(f"{g}: deadline misses + overruns (cumulative)", "1", tuple(f"{g}/{t}/misses" for t in names)))
    return panels
