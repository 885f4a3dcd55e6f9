"""The verdict of a run: what a control engineer checks first, each item against its budget.

:func:`run_verdict` reads a run directory and returns :class:`VerdictItem` rows:

- the application's own items (:meth:`rtctl.registry.RunReview.verdict_items`; the wet clutch:
  engagements completed out of started and stale aborts, samples outside (5.34)/(5.36) beyond
  the sensor noise band and NaN samples);
- **deadlines**: per rate group; the fastest group may miss as many releases as cyclictest beside
  the same run woke up more than one period late, plus :data:`FAST_GROUP_SLACK`
  (``cyclictest.json`` in the run directory, written by ``rtctl bench rig``; without it the
  allowance is the slack alone); every slower group: no miss and no skipped release;
- **CAN latency** (rig runs): one-way latency per frame id at every receiver, ECUs included:
  frames of a 1 ms cycle p99 <= 1 ms and max <= 5 ms (a real 500 kbit/s bus takes about
  0.25 ms per frame), every other frame p99 <= 2 ms; and every frame delivered (no frame
  lost, none late);
- **processes**: no ECU or node process ended during the run.

``verdict_lines`` is the first block of ``rtctl run``'s summary and ``rtctl report``'s text;
``verdict_html`` the first section of ``report.html`` (a broken budget in red).
"""

from __future__ import annotations

import html
import json
from dataclasses import asdict, dataclass
from pathlib import Path

FAST_GROUP_SLACK = 5
FAST_FRAME_RATE_HZ = 500.0  # a frame id received at least this often is a 1 ms frame
FAST_P99_US, FAST_MAX_US, SLOW_P99_US = 1000.0, 5000.0, 2000.0


@dataclass
class VerdictItem:
    name: str
    ok: bool
    text: str


def _can_json(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "can" / "can.json").read_text())
    except (OSError, ValueError):
        return {}


def cyclictest_late(run_dir: Path) -> dict | None:
    """``{"late": n, "samples": m, "threshold_us": t}`` from ``cyclictest.json`` beside the run, if any."""
    try:
        d = json.loads((Path(run_dir) / "cyclictest.json").read_text())
        return {"late": int(d["late"]), "samples": int(d["samples"]), "threshold_us": float(d["threshold_us"])}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def miss_events(run, group: str, gap_s: float = 0.02) -> int | None:
    """Deadline misses of ``group`` grouped into events (misses less than ``gap_s`` apart are one
    stall: a group that runs every release late after a host stall of n ms misses ~n releases,
    where cyclictest, which skips the periods it overslept, counts one late wake-up)."""
    ev = group_stall_events(run, group, gap_s)
    return None if ev is None else len(ev)


def group_stall_events(run, group: str, gap_s: float = 0.02):
    """:func:`rtctl.rig.stall_events.stall_events` of ``group`` in ``run`` (None: no releases)."""
    from rtctl.rig.stall_events import stall_events

    raw = run.raw.get(group)
    if raw is None or not len(raw.ideal_ns):
        return None
    return stall_events(raw.ideal_ns, raw.start_ns, raw.end_ns, run.stats.groups[group].deadline_ns, gap_s=gap_s)


def _events_text(events) -> str:
    """The events of a deadlines item, e.g. " in 6 stall events (4 woke > 1 period late ...; 2 overran ...)"."""
    if events is None:
        return ""
    woke = [e for e in events if e.kind == "woke_late"]
    over = [e for e in events if e.kind == "overran"]
    parts = [f"{len(woke)} woke > 1 period late, as cyclictest counts a late wake-up: {sum(e.misses for e in woke)} misses"] if woke else []
    parts += [f"{len(over)} overran after a wake-up in time: {sum(e.misses for e in over)} misses"] if over else []
    return f" in {len(events)} stall events" + (f" ({'; '.join(parts)})" if parts else "")


def latency_rows(run) -> list[dict]:
    from rtctl.rig.can_report import frame_latency_rows

    return frame_latency_rows(run)


def run_verdict(run) -> list[VerdictItem]:
    items: list[VerdictItem] = []
    run_dir = Path(run.run_dir)
    from rtctl.registry import run_reviews

    for review in run_reviews(run):  # the application's own items first (the clutch: engagements, constraints)
        items.extend(review.verdict_items(run))
    groups = sorted(run.stats.groups.values(), key=lambda g: g.period_ns)
    if run.stats.clock == "real" and groups:
        cyc = cyclictest_late(run_dir)
        allowed = FAST_GROUP_SLACK + (cyc["late"] if cyc else 0)
        parts, ok = [], True
        for i, g in enumerate(groups):
            if i == 0:
                good = g.deadline_misses <= allowed
                parts.append(f"{g.name} {g.deadline_misses} missed" + _events_text(group_stall_events(run, g.name))
                             + f" (allowed {allowed}: "
                             + (f"cyclictest {cyc['late']} of {cyc['samples']} wake-ups > {cyc['threshold_us']:g} us late + {FAST_GROUP_SLACK})"
                                if cyc else f"{FAST_GROUP_SLACK}, no cyclictest beside this run)"))
            else:
                good = g.deadline_misses == 0 and g.skipped == 0
                parts.append(f"{g.name} {g.deadline_misses} missed, {g.skipped} skipped")
            ok &= good
        items.append(VerdictItem("deadlines", ok, "; ".join(parts)))
    rows = latency_rows(run)
    if rows:
        dur = max(float(run.meta.get("duration_s") or 0.0), 1e-9)
        worst, bad, lost = [], [], 0
        for r in rows:
            lat = r.get("latency") or {}
            p99, mx, n = lat.get("p99_us"), lat.get("max_us"), int(lat.get("n") or 0)
            lost += int(r.get("frames_lost", 0) or 0) + int(r.get("late", 0) or 0)
            if p99 is None:
                continue
            fast = n / dur >= FAST_FRAME_RATE_HZ
            over = p99 > (FAST_P99_US if fast else SLOW_P99_US) or (fast and mx > FAST_MAX_US)
            hop = ((r.get("hops") or {}).get("p99_age_from"))
            label = f"{r.get('name', r['id'])} at {r['receiver']} p99 {p99:.0f} / max {mx:.0f} us" + (f" (age p99 from hop '{hop}')" if hop else "")
            worst.append((p99 / (FAST_P99_US if fast else SLOW_P99_US), label))
            if over:
                bad.append(label)
        worst.sort(reverse=True)
        text = (f"{len(bad)} of {len(worst)} frame ids over budget (1 ms frames p99 <= {FAST_P99_US:.0f} us, max <= {FAST_MAX_US:.0f} us; "
                f"others p99 <= {SLOW_P99_US:.0f} us); worst: {worst[0][1] if worst else '-'}; {lost} frames lost or late")
        if bad:
            text += "; over: " + "; ".join(bad[:4])
        items.append(VerdictItem("CAN latency", not bad and lost == 0, text))
    can = _can_json(run_dir)
    if can:
        ended = can.get("ended_during_run") or []
        items.append(VerdictItem("processes", not ended,
                                 "every ECU and node ran to the end" if not ended else
                                 "; ".join(f"{e['kind']} {e['name']} ended at t = {e['t_run_s']:.2f} s (exit {e['exit_code']})" for e in ended)))
    return items


def verdict_ok(items: list[VerdictItem]) -> bool:
    return all(i.ok for i in items)


def verdict_lines(run) -> list[str]:
    items = run_verdict(run)
    if not items:
        return []
    head = "VERDICT: " + ("PASS" if verdict_ok(items) else "FAIL (" + ", ".join(i.name for i in items if not i.ok) + ")")
    return [head, *(f"  [{'ok' if i.ok else 'FAIL'}] {i.name}: {i.text}" for i in items)]


def verdict_html(run) -> str:
    items = run_verdict(run)
    if not items:
        return ""
    esc = html.escape
    ok = verdict_ok(items)
    rows = "".join(
        f"<tr class='{'' if i.ok else 'bad'}'><td>{esc(i.name)}</td><td style='text-align:left'>"
        f"<b style='color:{'#1a7f37' if i.ok else '#c00'}'>{'ok' if i.ok else 'FAIL'}</b> {esc(i.text)}</td></tr>"
        for i in items
    )
    return (f"<h2 style='color:{'#1a7f37' if ok else '#c00'}'>Verdict: {'PASS' if ok else 'FAIL'}</h2>"
            f"<table class='verdict'>{rows}</table>")


def verdict_dict(run) -> dict:
    items = run_verdict(run)
    return {"ok": verdict_ok(items), "items": [asdict(i) for i in items]}
