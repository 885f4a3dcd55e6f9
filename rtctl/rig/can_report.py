"""The CAN part of a run report: latency per frame id, faults, bus load, CPU per process.

Reads ``driver_health.json`` (the CAN drivers' details: frames received by the controller
side) and ``can/can.json`` (written by :class:`~rtctl.rig.can_rig.CanRig`: what each ECU received,
simulated bus load, CPU time per process).
"""

from __future__ import annotations

import json
from pathlib import Path

_FAULT_KEYS = ("crc_errors", "bad_length", "repeated", "wrong_sequence", "counter_jumps", "frames_lost", "late")


def load_can_json(run_dir: str | Path) -> dict | None:
    p = Path(run_dir) / "can" / "can.json"
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except ValueError:
        return None


def frame_latency_rows(run) -> list[dict]:
    """One row per (receiver, frame id): frames, latency p50/p99/max [us], E2E faults."""
    rows = []
    for drv, h in sorted(run.driver_health.items()):
        det = (h or {}).get("details") or {}
        for fid, f in (det.get("rx_frames") or {}).items():
            rows.append({"receiver": f"driver {drv}", "kind": det.get("latency_kind", ""), "id": fid, **f})
    can = load_can_json(run.run_dir) or {}
    for ecu, rep in sorted((can.get("ecus") or {}).items()):
        for fid, f in (rep.get("rx_frames") or {}).items():
            rows.append({"receiver": f"ECU {ecu}", "kind": rep.get("latency_kind", ""), "id": fid, **f})
    return rows


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.0f}"


def can_report_lines(run) -> list[str]:
    can = load_can_json(run.run_dir)
    rows = frame_latency_rows(run)
    if can is None and not rows:
        return []
    out = [f"CAN: {can.get('bus', '') if can else ''}"]
    if rows:
        kinds = sorted({r["kind"] for r in rows if r["kind"]})
        out.append(f"  latency per frame id ({'; '.join(kinds)}), at the receiver; hops p99 [us]: transport = sender call -> "
                   f"receiver's queue, io = queue -> taken in, read = -> consumer's read; age = sender call -> read, "
                   f"'p99 from' = the hop that dominates the frames at or above the age's p99:")
        out.append(f"  {'receiver':22s} {'id':6s} {'frame':18s} {'frames':>7s} {'p50 us':>7s} {'p99 us':>7s} {'max us':>7s}"
                   f" {'transp':>7s} {'io':>7s} {'read':>7s} {'age99':>7s} {'p99 from':9s} faults")
        for r in rows:
            lat = r.get("latency") or {}
            hops = r.get("hops") or {}
            faults = ", ".join(f"{k}={r[k]}" for k in _FAULT_KEYS if r.get(k))
            hp = [_fmt((hops.get(h) or {}).get("p99_us")) for h in ("transport", "io", "read", "age")]
            out.append(f"  {r['receiver'][:22]:22s} {r['id']:6s} {r.get('name', '')[:18]:18s} {r.get('rx', 0):7d} "
                       f"{_fmt(lat.get('p50_us')):>7s} {_fmt(lat.get('p99_us')):>7s} {_fmt(lat.get('max_us')):>7s}"
                       f" {hp[0]:>7s} {hp[1]:>7s} {hp[2]:>7s} {hp[3]:>7s} {str(hops.get('p99_age_from') or '-'):9s} {faults or '-'}")
    for drv, h in sorted(run.driver_health.items()):
        det = (h or {}).get("details") or {}
        unk = det.get("unknown_ids")
        if unk:
            out.append(f"  driver {drv}: unknown ids {unk}")
    if can:
        if can.get("cpu_plan_line"):
            out.append("  " + can["cpu_plan_line"])
        for e in can.get("ended_during_run") or []:
            out.append(f"  {e['kind']} {e['name']} (pid {e['pid']}) ENDED DURING THE RUN at t = {e['t_run_s']:.2f} s, "
                       f"exit code {e['exit_code']}: the other processes went on")
        for ecu, rep in sorted((can.get("ecus") or {}).items()):
            st = rep.get("stats") or {}
            inj = {k: v for k, v in (st.get("faults_injected") or {}).items() if v}
            extra = f", injected faults {inj}" if inj else ""
            code = rep.get("exit_code")
            ended = "" if code in (None, 0) else f", exit code {code}"
            if "error" in rep:
                out.append(f"  ECU {ecu}: {rep['error']}{ended}")
                continue
            timing = (rep.get("timing") or {}).get("wakeup_lateness_us") or {}
            tl = f", wake-up lateness p99 {timing['p99']:.0f} us" if timing.get("p99") is not None else ""
            out.append(f"  ECU {ecu}: {st.get('steps', 0)} steps, {st.get('overruns', 0)} overruns, "
                       f"{st.get('command_timeouts', 0)} command time-outs ({st.get('safe_command_ticks', 0)} steps on safe commands, "
                       f"including after the controller stopped){tl}{extra}{ended}")
        sim = can.get("simtime")
        if sim:
            loads = ", ".join(f"{fid} {100 * f['load']:.1f} %" for fid, f in sim["frames"].items())
            out.append(f"  bus load ({sim['bitrate']} bit/s, {sim['stuffing']}-case stuffing): {loads}; total {100 * sim['total_load']:.1f} %")
        cpu = can.get("cpu") or {}
        if cpu:
            out.append("  CPU per process: " + ", ".join(
                f"{name} {c['cpu_percent']:.0f} % ({c['cpu_s']:.1f} s)" for name, c in sorted(cpu.items(), key=lambda kv: -kv[1]["cpu_s"])))
    return out
