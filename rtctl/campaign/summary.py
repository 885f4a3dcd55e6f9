"""The campaign summary: counts, metric distributions, worst cases, plots.

``summary.txt`` (also printed by ``rtctl campaign``) and ``summary.html`` hold: how many
cases ran, failed, were not run and why; per metric column the distribution over the ok
cases (min, p5, p50, p95, max and how many were not finite); the failed cases with their
error; for every ranked column (``[summary] rank_by``, default every metric column whose
metric has ``worst`` set) the ``worst_n`` worst cases with the parameter values and the one
line that re-runs each alone. Plots (``plots/``): ``distributions.png``, a histogram per metric
column, and ``metrics_vs_params.png``, every metric column against every varied numeric
parameter (failed cases marked).
Timing columns (measured on the wall clock) are marked "not repeatable".
"""

from __future__ import annotations

import html
import math
import re
from pathlib import Path

import numpy as np

from rtctl.campaign.progress import format_duration
from rtctl.campaign.spec import Campaign, match_column
from rtctl.campaign.store import CampaignStore, finite_values


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return f"{v:.6g}"
    return str(v)


def rerun_command(store: CampaignStore, case_id: str) -> str:
    return f"rtctl run {store.case_dir(case_id) / 'scenario.toml'}"


def ranked_columns(c: Campaign) -> list[tuple[str, str]]:
    """(column, direction) pairs to rank the worst cases by."""
    direction = {col: m.worst for m in c.metrics for col in m.columns}
    if c.summary.rank_by:
        cols = [match_column(r, c.metric_columns) for r in c.summary.rank_by]
        return [(col, direction[col] if direction[col] != "none" else "high") for col in cols if col]
    return [(col, d) for col, d in direction.items() if d != "none"]


def worst_cases(rows: list[dict], column: str, direction: str, n: int) -> list[dict]:
    """The ``n`` ok cases with the worst value (inf counts as worst, NaN is left out)."""
    ok = [r for r in rows if r["status"] == "ok" and isinstance(r.get(column), (int, float)) and not math.isnan(r[column])]
    ok.sort(key=lambda r: (-r[column] if direction == "high" else r[column], r["case"]))
    return ok[:n]


def _distribution(rows: list[dict], column: str) -> dict:
    ok = [r for r in rows if r["status"] == "ok"]
    vals = finite_values(ok, column)
    d = {"n": len(vals), "not_finite": len(ok) - len(vals)}
    if vals:
        a = np.asarray(vals)
        d.update(zip(("min", "p5", "p50", "p95", "max"), (float(x) for x in np.percentile(a, [0, 5, 50, 95, 100]))))
        d["mean"] = float(a.mean())
    return d


def write_summary(c: Campaign, store: CampaignStore, outcome) -> str:
    rows = outcome.rows
    repeatable = {col: m.deterministic for m in c.metrics for col in m.columns}
    lines = [
        f"campaign '{c.name}' ({c.file})",
        f"  base scenario {c.scenario_file}; {c.code_version}",
        f"  {outcome.cases} case(s): {outcome.ok} ok, {outcome.failed} failed, {outcome.not_run} not run"
        + (f"; {outcome.reused} kept from an earlier session" if outcome.reused else ""),
        f"  this session: {outcome.ran} case(s) in {format_duration(outcome.wall_s)} ({outcome.wall_s:.1f} s wall)"
        + (f" on {outcome.pool.describe()}" if outcome.pool else ""),
    ]
    if outcome.stopped:
        lines.append(f"  stopped: {outcome.stopped}")
    lines.append(f"  results table: {outcome.table}")
    lines.append("")
    lines.append("metric distributions over the ok cases:")
    w = max([len(col) for col in c.metric_columns] + [6])
    lines.append(f"  {'column':{w}s} {'n':>5s} {'min':>11s} {'p5':>11s} {'p50':>11s} {'p95':>11s} {'max':>11s}  not finite")
    dists = {}
    for col in c.metric_columns:
        d = dists[col] = _distribution(rows, col)
        mark = "" if repeatable[col] else "  (timing: not repeatable)"
        lines.append(f"  {col:{w}s} {d['n']:5d} " + " ".join(f"{_fmt(d.get(k)):>11s}" for k in ("min", "p5", "p50", "p95", "max"))
                     + f"  {d['not_finite']}{mark}")
    failed = [r for r in rows if r["status"] == "failed"]
    if failed:
        lines.append("")
        lines.append(f"failed cases ({len(failed)}):")
        for r in failed:
            err = (r.get("error") or "").strip().splitlines()
            lines.append(f"  case {r['case']} {_params_text(c, r)}: {err[0] if err else '(no error text)'}")
            lines.append(f"    re-run: {rerun_command(store, r['case_id'])}")
    ranked = ranked_columns(c)
    if c.summary.worst_n and ranked:
        lines.append("")
        lines.append(f"worst cases (top {c.summary.worst_n} per column):")
        for col, direction in ranked:
            worst = worst_cases(rows, col, direction, c.summary.worst_n)
            if not worst:
                continue
            lines.append(f"  {col} ({'highest' if direction == 'high' else 'lowest'} is worst):")
            for r in worst:
                lines.append(f"    {_fmt(r[col]):>11s}  case {r['case']} {_params_text(c, r)}")
                lines.append(f"                 {rerun_command(store, r['case_id'])}")
    plots = _plots(c, store, rows) if c.summary.plots else []
    if plots:
        lines.append("")
        lines.append(f"plots: {store.root / 'plots'} ({len(plots)} PNG files); page: {store.root / 'summary.html'}")
    text = "\n".join(lines) + "\n"
    store.write_text("summary.txt", text)
    store.write_text("summary.html", _html(c, text, plots, store))
    return text


def _params_text(c: Campaign, r: dict) -> str:
    return "(" + ", ".join(f"{p} = {_fmt(r.get(p))}" for p in c.param_columns if r.get(p) is not None) + ")"


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_")


def _numeric_params(c: Campaign, rows: list[dict]) -> list[str]:
    out = []
    for p in c.param_columns:
        vals = [r.get(p) for r in rows if r.get(p) is not None]
        if vals and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals) and len(set(vals)) > 1:
            out.append(p)
    return out


def _plots(c: Campaign, store: CampaignStore, rows: list[dict]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = store.root / "plots"
    d.mkdir(parents=True, exist_ok=True)
    files = []
    ok = [r for r in rows if r["status"] == "ok"]
    bad = [r for r in rows if r["status"] == "failed"]
    cols = c.metric_columns
    ncol = min(3, len(cols))
    nrow = -(-len(cols) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 2.8 * nrow), squeeze=False)
    for ax, col in zip(axes.ravel(), cols):
        vals = finite_values(ok, col)
        if vals:
            ax.hist(vals, bins=min(30, max(5, int(math.sqrt(len(vals))) + 1)), color="tab:blue", alpha=0.8)
        ax.set_title(col, fontsize=9)
        ax.set_ylabel("cases", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(cols):]:
        ax.axis("off")
    fig.suptitle(f"{c.name}: metric distributions ({len(ok)} ok cases)", fontsize=10)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.25 / nrow, top=1 - 0.3 / nrow, hspace=0.5, wspace=0.3)
    p = d / "distributions.png"
    fig.savefig(p, dpi=80)
    plt.close(fig)
    files.append(p)
    params = _numeric_params(c, rows)
    if params:
        fig, axes = plt.subplots(len(cols), len(params), figsize=(3.4 * len(params), 2.4 * len(cols)), squeeze=False)
        for i, col in enumerate(cols):
            for j, par in enumerate(params):
                ax = axes[i, j]
                pts = [(r[par], r[col]) for r in ok if isinstance(r.get(col), (int, float)) and math.isfinite(r[col]) and r.get(par) is not None]
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, y, ".", color="tab:blue", ms=4, label="ok")
                infs = [r[par] for r in ok if isinstance(r.get(col), float) and math.isinf(r[col]) and r.get(par) is not None]
                fx = [r[par] for r in bad if r.get(par) is not None]
                for xs, marker, colour, label in ((infs, "^", "tab:orange", "inf"), (fx, "x", "tab:red", "failed")):
                    if xs:
                        ax.plot(xs, [1.0] * len(xs), marker, color=colour, ms=6, label=label, transform=ax.get_xaxis_transform(), clip_on=False)
                if i == len(cols) - 1:
                    ax.set_xlabel(par, fontsize=8)
                if j == 0:
                    ax.set_ylabel(col, fontsize=8)
                ax.tick_params(labelsize=7)
                if (infs or fx) and i == 0 and j == 0:
                    ax.legend(fontsize=7)
        fig.suptitle(f"{c.name}: each metric column (rows) vs each varied parameter (columns); x on top = failed, ^ = inf", fontsize=10)
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.3 / len(cols), top=1 - 0.25 / len(cols), hspace=0.35, wspace=0.3)
        p = d / "metrics_vs_params.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        files.append(p)
    return files


def _html(c: Campaign, text: str, plots: list[Path], store: CampaignStore) -> str:
    imgs = "\n".join(f'<p><img src="plots/{html.escape(p.name)}" alt="{html.escape(p.stem)}"></p>' for p in plots)
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>campaign {html.escape(c.name)}</title></head>"
            f"<body><h1>campaign {html.escape(c.name)}</h1><pre>{html.escape(text)}</pre>\n{imgs}\n</body></html>\n")
