"""The report's PNG plots (matplotlib's Agg canvas through ``Figure``: no display, no global state).

Timing (every run): release-jitter histograms and execution-time distributions per task (one
file per rate group; with ``--baseline cyclictest`` the cyclictest latency histogram next to
the group's wake-up jitter), response times, deadline misses, overruns and faults over time.
When the signals are there: transport latency per CAN frame id, one figure per subsystem
(a panel per unit, as the rerun view: :mod:`rtctl.viz.layout`), clutch engagement overlays
and the evolution of learned parameters.

Signal conventions the plots look for (data-driven; nothing is plotted for absent signals):

- latency: a signal whose name contains ``latency`` with a time unit ([ns], [us], [ms], [s]),
  e.g. ``can.latency_0x101[us]`` — one histogram per signal (frame id = the rest of its name);
- clutch engagements: ``clutch.p[bar]`` and the slip (``clutch.slip[1]``, or derived from
  ``clutch.w_in[rpm]``/``clutch.w_out[rpm]``), engagements separated by the rising edges of
  ``clutch.bench_reset[1]`` (else by a mode output named ``*phase[1]`` returning to its first
  value; else the run is one engagement);
- learned parameters: names containing ``learn``, ``param``, ``damping`` or ``estimate``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from rtctl.report.data import ReportData
from rtctl.runtime.timing import ReleaseStatus
from rtctl.signals import parse_signal
from rtctl.viz.layout import DERIVED, signal_views

__all__ = ["write_plots", "engagements"]

_TIME_UNITS = {"ns": 1e-3, "us": 1.0, "ms": 1e3, "s": 1e6}  # -> microseconds
_PARAM_WORDS = ("learn", "param", "damping", "estimate")
_DPI = 110


def _save(fig: Figure, path: Path) -> Path:
    """Fixed margins instead of tight_layout (which costs seconds per figure on a loaded machine)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=0.95 / w, right=1 - 0.25 / w, bottom=0.55 / h, top=1 - 0.6 / h, hspace=0.5, wspace=0.25)
    fig.savefig(path, dpi=_DPI)
    return path


def _hist(ax, x_us: np.ndarray, label: str, color=None) -> None:
    x = np.asarray(x_us, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        ax.text(0.5, 0.5, "no samples", transform=ax.transAxes, ha="center")
        return
    lo, hi = float(x.min()), float(x.max())
    if hi <= lo:
        hi = lo + 1.0
    bins = np.linspace(lo, hi, min(100, max(10, int(math.sqrt(x.size)))) + 1)
    ax.hist(x, bins=bins, histtype="stepfilled", alpha=0.45, label=label, color=color, log=True)
    ax.hist(x, bins=bins, histtype="step", color=color, log=True)


def _pct_label(x_us: np.ndarray) -> str:
    x = np.asarray(x_us, dtype=float)
    if x.size == 0:
        return "n=0"
    p50, p99 = np.percentile(x, [50, 99])
    return f"n={x.size}, p50 {p50:.1f}, p99 {p99:.1f}, max {x.max():.1f} us"


def _rows(data: ReportData, g: str):
    """(label, jitter_us, exec_us, response_us, mask_ran) for the group release and each task."""
    raw = data.raw[g]
    ideal = raw.tick.astype(np.int64) * raw.tick_ns
    out = [(f"[{g}] release", (raw.start_ns - ideal) / 1e3, (raw.end_ns - raw.start_ns) / 1e3, (raw.end_ns - ideal) / 1e3)]
    for j, t in enumerate(raw.tasks):
        st = raw.task_status[:, j]
        pub = st != int(ReleaseStatus.SKIPPED)
        ran = (st == int(ReleaseStatus.RAN)) | (st == int(ReleaseStatus.LATE))
        ts, te = raw.task_start_ns[:, j].astype(np.int64), raw.task_end_ns[:, j].astype(np.int64)
        out.append((t, ((ts - ideal) / 1e3)[pub], ((te - ts) / 1e3)[ran], ((te - ideal) / 1e3)[pub]))
    return out


def plot_jitter(data: ReportData, g: str, out: Path, baseline: dict | None) -> Path:
    rows = _rows(data, g)
    raw = data.raw[g]
    fig = Figure(figsize=(8.5, 1.9 * len(rows) + 0.9))
    axes = fig.subplots(len(rows), 1, squeeze=False)[:, 0]
    for ax, (label, jit, _, _) in zip(axes, rows):
        _hist(ax, jit, f"{label}: {_pct_label(jit)}", color="C0")
        if baseline is not None and label.startswith("[") and baseline.get("group") == g:
            cyc = np.asarray(baseline["samples_ns"]) / 1e3
            _hist(ax, cyc, f"cyclictest: {_pct_label(cyc)}", color="C3")
        ax.set_ylabel("releases")
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("release jitter = start - ideal release [us]")
    note = " (simulated clock: the group release is at its ideal time by construction)" if data.clock == "sim" else ""
    fig.suptitle(f"release jitter, group {g} (period {raw.period_ns / 1e6:g} ms){note}", fontsize=10)
    return _save(fig, out / f"jitter_{g}.png")


def plot_exec(data: ReportData, g: str, out: Path) -> Path:
    rows = _rows(data, g)
    raw = data.raw[g]
    fig = Figure(figsize=(11, 1.9 * len(rows) + 0.9))
    axes = fig.subplots(len(rows), 2, squeeze=False)
    dl_us = raw.deadline_ns / 1e3
    for (ax, ax2), (label, _, ex, _) in zip(axes, rows):
        _hist(ax, ex, f"{label}: {_pct_label(ex)}", color="C2")
        ax.set_ylabel("releases")
        ax.legend(loc="upper right", fontsize=7)
        x = np.sort(np.asarray(ex, dtype=float))
        if x.size:
            ccdf = 1.0 - np.arange(x.size) / x.size
            ax2.step(np.maximum(x, 1e-3), ccdf, where="post", color="C2")
            ax2.axvline(dl_us, color="C3", ls="--", lw=1, label=f"deadline {dl_us:g} us")
            ax2.set_xscale("log")
            ax2.set_yscale("log")
            ax2.set_ylim(1.0 / max(x.size, 2) / 2, 1.05)
            ax2.legend(loc="lower left", fontsize=7)
        ax2.set_ylabel("P(exec > x)")
        ax2.set_title(label, fontsize=8)
    axes[-1, 0].set_xlabel("execution time [us]")
    axes[-1, 1].set_xlabel("execution time [us] (exceedance, log-log)")
    fig.suptitle(f"execution time per task, group {g} (period {raw.period_ns / 1e6:g} ms, {data.clock} clock)", fontsize=10)
    return _save(fig, out / f"exec_{g}.png")


def _by_period(data: ReportData) -> list[str]:
    return sorted(data.raw, key=lambda g: (data.raw[g].period_ns, g))


def plot_timeline(data: ReportData, out: Path) -> Path:
    groups = _by_period(data)
    fig = Figure(figsize=(11, 3.2 * len(groups) + 0.8))
    axes = fig.subplots(len(groups), 2, squeeze=False, gridspec_kw={"width_ratios": [3, 2]})
    faults_by = {}
    for e in data.events.get("fault", []):
        faults_by.setdefault((e["group"], e["task"]), []).append(e["t_s"])
    for (ax, ax2), g in zip(axes, groups):
        raw = data.raw[g]
        ideal = raw.tick.astype(np.int64) * raw.tick_ns
        t = ideal / 1e9
        nxt = ideal + raw.period_ns
        dl = raw.deadline_ns
        series = [(f"[{g}] release", raw.end_ns.astype(np.int64), np.ones(len(raw), bool))]
        for j, name in enumerate(raw.tasks):
            series.append((name, raw.task_end_ns[:, j].astype(np.int64), raw.task_status[:, j] != int(ReleaseStatus.SKIPPED)))
        for k, (name, end, pub) in enumerate(series):
            resp = (end - ideal) / 1e3
            ax.plot(t[pub], np.maximum(resp[pub], 1e-2), ".", ms=1.5, color=f"C{k}", label=name)
            bad = pub & ((end - ideal > dl) | (end > nxt))
            if bad.any():
                ax.plot(t[bad], resp[bad], "x", color="C3", ms=5)
            cum = np.cumsum(bad)
            ax2.step(t, cum, where="post", color=f"C{k}", label=f"{name}: {int(cum[-1]) if len(cum) else 0} misses/overruns")
            ft = faults_by.get((g, name), [])
            if ft:
                ax2.step(ft, np.arange(1, len(ft) + 1), where="post", ls=":", color=f"C{k}", label=f"{name}: {len(ft)} faults")
        ax.axhline(dl / 1e3, color="C3", ls="--", lw=1, label=f"deadline {dl / 1e3:g} us")
        sk = [e for e in data.events.get("policy", []) if e["group"] == g and e["action"] == "group_skipped"]
        if sk:
            ax.vlines([e["t_s"] for e in sk], 0, 1, transform=ax.get_xaxis_transform(), color="0.6", lw=0.5, alpha=0.3)
        ax.set_yscale("log")
        ax.set_ylabel("response time [us]")
        ax.set_title(f"group {g}: response time per release (x: miss/overrun, grey: skipped releases)", fontsize=8)
        ax.legend(fontsize=6, loc="upper right", markerscale=4)
        ax2.set_ylim(bottom=0, top=max(1.0, ax2.get_ylim()[1]))
        ax2.set_ylabel("cumulative count")
        ax2.set_title(f"group {g}: misses + overruns (solid), faults (dotted)", fontsize=8)
        ax2.legend(fontsize=6, loc="upper left")
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(f"deadline misses, overruns and faults over time ({data.clock} clock)", fontsize=10)
    return _save(fig, out / "misses_overruns.png")


def latency_signals(names: Sequence[str]) -> list[str]:
    return [s for s in names if "latency" in s and parse_signal(s).unit in _TIME_UNITS]


def plot_latency(data: ReportData, out: Path) -> Path | None:
    sigs = latency_signals(data.signal_names)
    if not sigs:
        return None
    fig = Figure(figsize=(8.5, 1.8 * len(sigs) + 0.9))
    axes = fig.subplots(len(sigs), 1, squeeze=False)[:, 0]
    for ax, s in zip(axes, sigs):
        _, v = data.signal(s)
        us = np.asarray(v, float) * _TIME_UNITS[parse_signal(s).unit]
        _hist(ax, us, f"{s}: {_pct_label(us[np.isfinite(us)])}", color="C4")
        ax.legend(fontsize=7, loc="upper right")
        ax.set_ylabel("samples")
    axes[-1].set_xlabel("latency [us]")
    fig.suptitle("transport latency per frame id", fontsize=10)
    return _save(fig, out / "can_latency.png")


def _signal_or_derived(data: ReportData, name: str) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        return data.signal(name)
    except KeyError:
        pass
    d = DERIVED.get(name)
    if d is None:
        return None
    try:
        cols = [data.signal(i) for i in d.inputs]
    except KeyError:
        return None
    if any(len(c[0]) != len(cols[0][0]) for c in cols):
        return None
    return cols[0][0], d.fn(*(c[1] for c in cols))


def _mode_switches(data: ReportData, sub: str) -> list[float]:
    return sorted({e["t_s"] for e in data.events.get("mode", []) if e.get("from") is not None and e["signal"].startswith(sub + ".")})


def plot_subsystems(data: ReportData, out: Path) -> list[Path]:
    paths = []
    for view in signal_views(data.signal_names, data.modes):
        fig = Figure(figsize=(11, 2.1 * len(view.panels) + 0.8))
        axes = fig.subplots(len(view.panels), 1, squeeze=False, sharex=True)[:, 0]
        switches = _mode_switches(data, view.name)
        for ax, p in zip(axes, view.panels):
            for k, s in enumerate(p.signals):
                tv = _signal_or_derived(data, s)
                if tv is None:
                    continue
                t, v = tv
                mode = s in data.modes
                label = s + (" (derived)" if s in DERIVED and s not in data.signal_names else "")
                ax.plot(t, v, drawstyle="steps-post" if mode else "default", lw=1.0, color=f"C{k}", label=label)
            if switches:
                ax.vlines(switches, 0, 1, transform=ax.get_xaxis_transform(), color="0.7", lw=0.6, ls=":")
            ax.set_ylabel(f"[{p.unit}]")
            ax.legend(fontsize=7, loc="upper right")
        axes[-1].set_xlabel("time [s]")
        extra = " (dotted: mode switches)" if switches else ""
        fig.suptitle(f"{view.title}: recorded signals{extra}", fontsize=10)
        paths.append(_save(fig, out / f"signals_{view.name}.png"))
    return paths


def engagements(t: np.ndarray, reset: np.ndarray | None, phase: np.ndarray | None) -> list[tuple[int, int]]:
    """Row ranges [a, b) of the engagements of a clutch run (see the module docstring)."""
    n = len(t)
    starts: list[int] = []
    if reset is not None and np.any(reset > 0.5):
        r = np.asarray(reset) > 0.5
        edges = np.flatnonzero(r & ~np.concatenate(([False], r[:-1])))
        starts = [0] + [int(i) for i in edges if i > 0]
    elif phase is not None and len(phase):
        p0 = phase[0]
        back = np.flatnonzero((phase == p0) & np.concatenate(([False], phase[:-1] != p0)))
        starts = [0] + [int(i) for i in back]
    else:
        starts = [0]
    bounds = starts + [n]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b - a > 1]


def plot_clutch(data: ReportData, out: Path) -> Path | None:
    p = _signal_or_derived(data, "clutch.p[bar]")
    slip = _signal_or_derived(data, "clutch.slip[1]")
    if p is None or slip is None or len(p[0]) != len(slip[0]):
        return None
    t = p[0]
    reset = _signal_or_derived(data, "clutch.bench_reset[1]")
    phase_sig = next((s for s in sorted(data.modes) if s.startswith("clutch.") and s.endswith("phase[1]")), None)
    phase = data.signal(phase_sig)[1] if phase_sig else None
    segs = engagements(t, None if reset is None or len(reset[0]) != len(t) else reset[1], phase if phase is not None and len(phase) == len(t) else None)
    fig = Figure(figsize=(11, 6.5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    cmap = colormaps["viridis"]
    for k, (a, b) in enumerate(segs):
        c = cmap(k / max(len(segs) - 1, 1))
        tt = t[a:b] - t[a]
        ax1.plot(tt, p[1][a:b], color=c, lw=0.9)
        ax2.plot(tt, slip[1][a:b], color=c, lw=0.9)
    ax1.set_ylabel("clutch.p [bar]")
    ax2.set_ylabel("slip [1]")
    ax2.set_xlabel("time since the engagement started [s]")
    ax1.set_title(f"{len(segs)} engagement(s): pressure and slip overlaid (colour: first = dark, last = yellow)", fontsize=9)
    fig.suptitle("clutch engagements (cf. thesis figs. 5.13-5.15)", fontsize=10)
    return _save(fig, out / "clutch_engagements.png")


def plot_parameters(data: ReportData, out: Path) -> Path | None:
    sigs = [s for s in data.signal_names if any(w in parse_signal(s).name.lower() for w in _PARAM_WORDS)]
    if not sigs:
        return None
    fig = Figure(figsize=(11, 1.9 * len(sigs) + 0.8))
    axes = fig.subplots(len(sigs), 1, squeeze=False, sharex=True)[:, 0]
    for ax, s in zip(axes, sigs):
        t, v = data.signal(s)
        ax.plot(t, v, lw=1.0, drawstyle="steps-post")
        ax.set_ylabel(f"[{parse_signal(s).unit}]")
        ax.set_title(s, fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("parameter evolution (learned / estimated parameters)", fontsize=10)
    return _save(fig, out / "parameters.png")


def write_plots(data: ReportData, out: Path, baseline: dict | None = None) -> list[Path]:
    """Every plot that applies to ``data``, written into ``out``; returns their paths."""
    paths: list[Path] = []
    for g in _by_period(data):
        if len(data.raw[g]):
            paths.append(plot_jitter(data, g, out, baseline))
            paths.append(plot_exec(data, g, out))
    paths.append(plot_timeline(data, out))
    for fn in (plot_latency, plot_clutch, plot_parameters):
        p = fn(data, out)
        if p is not None:
            paths.append(p)
    paths.extend(plot_subsystems(data, out))
    return paths

