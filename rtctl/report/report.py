"""``rtctl report RUN_DIR``: timing/jitter table, fault and event summary, PNG plots, HTML, JSON.

Everything goes into ``RUN_DIR/report/`` (plots ``*.png``, ``report.json``, with ``--html``
``report.html``: one self-contained file, plots inlined as data URIs). The folder is built
next to the old one and swapped in at the end, so a failing report leaves the previous one
(and the run) untouched; the run's own files are only read.
"""

from __future__ import annotations

import base64
import html
import json
import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.report.data import ReportData, load_report_data
from rtctl.runtime.recorder import _finite, _json_default
from rtctl.runtime.timing import Percentiles, format_table, stats_to_dict
from rtctl.tasks import decode_fault

__all__ = ["ReportResult", "make_report", "fault_table", "event_summary"]

REPORT_DIR = "report"


@dataclass
class ReportResult:
    data: ReportData
    out_dir: Path
    plots: list[Path]
    text: str
    summary: dict
    html: Path | None


def fault_table(data: ReportData) -> dict[str, dict[str, int]]:
    """Faulty releases per task, by ``<fault>/<action>`` (from the per-release fault codes)."""
    out: dict[str, dict[str, int]] = {}
    for g, raw in data.raw.items():
        for j, t in enumerate(raw.tasks):
            vals, counts = np.unique(raw.task_fault[:, j], return_counts=True)
            for v, c in zip(vals.tolist(), counts.tolist()):
                if v:
                    code, action = decode_fault(v)
                    out.setdefault(t, {})[f"{code.name.lower()}/{action.name.lower()}"] = int(c)
    return out


def event_summary(data: ReportData) -> dict:
    ev = data.events
    modes: dict[str, int] = {}
    for e in ev.get("mode", []):
        if e.get("from") is not None:
            modes[e["signal"]] = modes.get(e["signal"], 0) + 1
    over = ev.get("overrun", [])
    return {
        "mode_switches": modes,
        "faults": len(ev.get("fault", [])),
        "overruns_and_misses": len(over),
        "policy_actions": len(ev.get("policy", [])),
        "first_overruns": over[:20],
    }


def _baseline_rows(data: ReportData, base: dict) -> dict:
    g = data.stats.groups[base["group"]]
    j = g.jitter
    ratio = {k: (getattr(j, k) / base[f"{k}_us"] / 1e3 if base[f"{k}_us"] > 0 else math.nan) for k in ("p50", "p99", "max")}
    spin_us = float((data.meta.get("config") or {}).get("spin_ns", 0)) / 1e3
    return {"rtctl_group": base["group"], "rtctl_jitter_us": {k: getattr(j, k) / 1e3 for k in ("p50", "p99", "max")},
            "ratio": ratio, "spin_us": spin_us}


def _text(data: ReportData, faults: dict, events: dict, base: dict | None, plots: list[Path], html_path: Path | None) -> str:
    if data.source == "run directory":
        from rtctl.rig.run import report_text

        lines = [report_text(data.run_dir)]
    else:
        lines = [f"run {data.run_dir}  status: {data.status}  (from {data.source})", format_table(data.stats)]
    if faults:
        lines.append("faulty releases (per-release fault codes): " + "; ".join(
            f"{t}: " + ", ".join(f"{k}={v}" for k, v in d.items()) for t, d in faults.items()))
    ms = ", ".join(f"{s} x{n}" for s, n in events["mode_switches"].items()) or "none"
    lines.append(f"events: {events['overruns_and_misses']} overruns/deadline misses, {events['faults']} faults, "
                 f"{events['policy_actions']} overrun-policy actions; mode switches: {ms}")
    for e in events["first_overruns"][:5]:
        ctx = ", ".join(f"{k}={v}" for k, v in e["context"].items())
        lines.append(f"  t={e['t_s']:.3f}s {e['task'] or e['group']}: response {e['response_ns'] / 1e3:.1f} us"
                     f" (deadline {e['deadline_ns'] / 1e3:g} us)" + (f", context {ctx}" if ctx else ""))
    if base is not None:
        r = base["compare"]
        lines.append(
            f"baseline cyclictest ({base['period_us']} us period, priority {base['priority']}, CPU {base['cpu']}, "
            f"{base['samples']} samples): p50/p99/max {base['p50_us']:.1f}/{base['p99_us']:.1f}/{base['max_us']:.1f} us; "
            f"rtctl [{r['rtctl_group']}] wake-up jitter p50/p99/max "
            + "/".join(f"{r['rtctl_jitter_us'][k]:.1f}" for k in ("p50", "p99", "max"))
            + " us; ratio rtctl/cyclictest " + "/".join(f"{r['ratio'][k]:.2f}" for k in ("p50", "p99", "max"))
            + f" (rtctl busy-spins the last {r['spin_us']:g} us before a release, cyclictest only sleeps)"
        )
    lines.extend(f"note: {n}" for n in data.notes)
    lines.append(f"plots: {len(plots)} PNG in {plots[0].parent if plots else '-'}" + (f"; html: {html_path}" if html_path else ""))
    return "\n".join(lines)


def _pct_cells(p: Percentiles, keys=("p50", "p99", "max")) -> str:
    return "/".join("-" if not math.isfinite(getattr(p, k)) else f"{getattr(p, k) / 1e3:.1f}" for k in keys)


def _verdict_dict(data: ReportData) -> dict | None:
    if data.source != "run directory":
        return None
    try:
        from rtctl.rig.verdict import verdict_dict
        from rtctl.runtime.recorder import load_run

        return verdict_dict(load_run(data.run_dir))
    except (OSError, ValueError, KeyError):
        return None


def _verdict_section(data: ReportData) -> str:
    """The run's verdict (rtctl.rig.verdict) at the top of the page, a broken budget in red."""
    if data.source != "run directory":
        return ""
    try:
        from rtctl.rig.verdict import verdict_html
        from rtctl.runtime.recorder import load_run

        return verdict_html(load_run(data.run_dir))
    except (OSError, ValueError, KeyError) as exc:
        return f"<p>verdict not available: {html.escape(str(exc))}</p>"


def _html(data: ReportData, faults: dict, events: dict, base: dict | None, plots: list[Path], text: str) -> str:
    esc = html.escape
    rows = []
    for g in data.stats.groups.values():
        items = [(f"[{g.name}]", g)] + [(f"&nbsp;&nbsp;{esc(t)}", data.stats.tasks[t]) for t in g.tasks if t in data.stats.tasks]
        for label, s in items:
            bad = s.deadline_misses or s.overruns
            rows.append(
                f"<tr class='{'bad' if bad else ''}'><td>{label if label.startswith('&') else esc(label)}</td>"
                f"<td>{s.period_ns / 1e6:g}</td><td>{s.releases}</td><td>{_pct_cells(s.jitter)}</td>"
                f"<td>{_pct_cells(s.exec)}</td><td>{_pct_cells(s.response, ('p99', 'max'))}</td>"
                f"<td>{s.deadline_misses}</td><td>{s.overruns}</td><td>{s.skipped}/{s.late}/{s.safe}</td></tr>"
            )
    table = (
        "<table><tr><th>name</th><th>period [ms]</th><th>releases</th><th>jitter p50/p99/max [us]</th>"
        "<th>exec p50/p99/max [us]</th><th>resp p99/max [us]</th><th>deadline misses</th><th>overruns</th>"
        "<th>skip/late/safe</th></tr>" + "".join(rows) + "</table>"
    )
    fault_rows = "".join(f"<tr><td>{esc(t)}</td><td>{esc(k)}</td><td>{v}</td></tr>" for t, d in faults.items() for k, v in d.items())
    counters = "".join(
        f"<tr><td>{esc(t)}</td><td>{esc(', '.join(f'{k}={v}' for k, v in c.items() if v and k != 'last_fault'))}</td>"
        f"<td>{esc(str(c.get('last_fault', '')))}</td></tr>"
        for t, c in sorted(data.task_counters.items())
        if isinstance(c, dict) and any(v for k, v in c.items() if k != "last_fault")
    )
    over_rows = "".join(
        f"<tr><td>{e['t_s']:.4f}</td><td>{esc(str(e['task'] or e['group']))}</td><td>{e['response_ns'] / 1e3:.1f}</td>"
        f"<td>{e['deadline_ns'] / 1e3:g}</td><td>{esc(', '.join(f'{k}={v}' for k, v in e['context'].items()))}</td></tr>"
        for e in events["first_overruns"]
    )
    mode_rows = "".join(
        f"<tr><td>{e['t_s']:.4f}</td><td>{esc(e['signal'])}</td><td>{e['from']}</td><td>{e['to']}</td></tr>"
        for e in data.events.get("mode", [])[:200]
    )
    base_html = ""
    if base is not None:
        r = base["compare"]
        base_html = (
            f"<h2>Baseline: cyclictest</h2><p><code>{esc(base['command'])}</code></p><table><tr><th></th><th>p50 [us]</th>"
            f"<th>p99 [us]</th><th>max [us]</th></tr><tr><td>cyclictest ({base['samples']} samples)</td><td>{base['p50_us']:.1f}</td>"
            f"<td>{base['p99_us']:.1f}</td><td>{base['max_us']:.1f}</td></tr><tr><td>rtctl [{esc(r['rtctl_group'])}] wake-up jitter</td>"
            + "".join(f"<td>{r['rtctl_jitter_us'][k]:.1f}</td>" for k in ("p50", "p99", "max"))
            + "</tr><tr><td>ratio rtctl / cyclictest</td>" + "".join(f"<td>{r['ratio'][k]:.2f}</td>" for k in ("p50", "p99", "max"))
            + "</tr></table>"
        )
    imgs = "".join(
        f"<figure><img alt='{esc(p.name)}' src='data:image/png;base64,{base64.b64encode(p.read_bytes()).decode()}'>"
        f"<figcaption>{esc(p.name)}</figcaption></figure>"
        for p in plots
    )
    sysinfo = data.rt_os.get("system", {}) if isinstance(data.rt_os, dict) else {}
    warn = "".join(f"<li>{esc(str(w))}</li>" for w in (data.rt_os.get("warnings", []) if isinstance(data.rt_os, dict) else []))
    notes = "".join(f"<li>{esc(n)}</li>" for n in data.notes)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>rtctl report: {esc(data.run_dir.name)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5em 2em; color: #222; }}
h1 {{ font-size: 1.4em; }} h2 {{ font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }}
table {{ border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }}
td, th {{ border: 1px solid #bbb; padding: 2px 8px; text-align: right; }} th {{ background: #eee; }}
td:first-child {{ text-align: left; font-family: monospace; }} tr.bad td {{ background: #fde2e2; }}
figure {{ margin: 1em 0; }} img {{ max-width: 100%; border: 1px solid #ddd; }} figcaption {{ font-size: 0.8em; color: #666; }}
pre {{ background: #f6f6f6; padding: 0.6em; font-size: 0.75em; overflow-x: auto; }}
.meta td {{ text-align: left; }}
</style></head><body>
<h1>rtctl run report: {esc(data.run_dir.name)}</h1>
{_verdict_section(data)}
<table class="meta"><tr><td>status</td><td>{esc(data.status)}</td></tr><tr><td>clock</td><td>{esc(data.clock)}</td></tr>
<tr><td>duration</td><td>{data.duration_s:g} s recorded</td></tr><tr><td>source</td><td>{esc(data.source)}</td></tr>
<tr><td>machine</td><td>{esc(str(sysinfo.get('platform', sysinfo.get('machine', ''))))} {esc(str(sysinfo.get('cpu_count', '')))} CPU(s)</td></tr></table>
{f'<h2>Notes</h2><ul>{notes}</ul>' if notes else ''}{f'<h2>Real-time OS warnings</h2><ul>{warn}</ul>' if warn else ''}
<h2>Timing per rate group and task</h2>{table}
<p>jitter = start - ideal release; exec = end - start; response = end - ideal release; times in microseconds;
percentiles over every release (numpy, linear). Red rows had deadline misses or overruns.</p>
{base_html}
<h2>Faults</h2>{'<table><tr><th>task</th><th>fault / action</th><th>releases</th></tr>' + fault_rows + '</table>' if fault_rows else '<p>no release carried a fault code (see the verdict and the task counters below for aborted engagements and stale reads)</p>'}
{'<table><tr><th>task</th><th>counters</th><th>last fault</th></tr>' + counters + '</table>' if counters else ''}
<h2>Overruns and deadline misses (first 20, with the task's context)</h2>
{'<table><tr><th>t [s]</th><th>task</th><th>response [us]</th><th>deadline [us]</th><th>context</th></tr>' + over_rows + '</table>' if over_rows else '<p>none</p>'}
<h2>Mode switches</h2>{'<table><tr><th>t [s]</th><th>signal</th><th>from</th><th>to</th></tr>' + mode_rows + '</table>' if mode_rows else '<p>none recorded</p>'}
<h2>Plots</h2>{imgs}
<h2>Text report</h2><pre>{esc(text)}</pre>
</body></html>
"""


def make_report(run_dir: str | Path, *, html_out: bool = False, baseline: str | None = None,
                baseline_duration_s: float | None = None) -> ReportResult:
    """Build the report of ``run_dir`` (``ValueError``/``ConfigError`` before anything is written)."""
    data = load_report_data(run_dir)
    if not any(len(r) for r in data.raw.values()):
        raise ValueError(f"run directory {data.run_dir} has no timing data (no release was recorded)")
    base = None
    if baseline is not None:
        from rtctl.report.baseline import baseline_for_run, baseline_plan
        from rtctl.errors import ConfigError

        if baseline != "cyclictest":
            raise ConfigError(f"--baseline {baseline!r}: the known baseline is 'cyclictest'")
        baseline_plan(data.meta, baseline_duration_s)  # checks before the measurement
        base = baseline_for_run(data.meta, baseline_duration_s)
        base["compare"] = _baseline_rows(data, base)
    final = data.run_dir / REPORT_DIR
    tmp = Path(tempfile.mkdtemp(prefix=".report-", dir=data.run_dir))
    try:
        from rtctl.report.plots import write_plots

        plots = write_plots(data, tmp, base)
        faults = fault_table(data)
        events = event_summary(data)
        html_path = final / "report.html" if html_out else None
        text = _text(data, faults, events, base, [final / p.name for p in plots], html_path)
        summary = {
            "run_dir": str(data.run_dir), "source": data.source, "status": data.status, "clock": data.clock,
            "duration_s": data.duration_s, "timing": stats_to_dict(data.stats), "faults": faults, "events": events,
            "task_counters": data.task_counters, "notes": data.notes, "verdict": _verdict_dict(data),
            "baseline": None if base is None else {k: v for k, v in base.items() if k != "samples_ns"},
            "plots": [str(final / p.name) for p in plots], "html": str(html_path) if html_path else None,
        }
        if base is not None:
            np.savez(tmp / "cyclictest.npz", samples_ns=base["samples_ns"])
        (tmp / "report.json").write_text(json.dumps(_finite(summary), indent=2, default=_json_default) + "\n")
        if html_out:
            (tmp / "report.html").write_text(_html(data, faults, events, base, plots, text))
        old = None
        if final.exists():
            old = final.with_name(f".report-old-{tmp.name}")
            final.rename(old)
        tmp.rename(final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ReportResult(data, final, [final / p.name for p in plots], text, summary, html_path)
