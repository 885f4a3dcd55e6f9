"""`rtctl bench rig --trace`: who had the 1 ms chain's CPU during each of the group's stall events.

With root and tracefs (``/sys/kernel/tracing``), :class:`SchedTrace` records, on one CPU only
and on CLOCK_MONOTONIC (``trace_clock = mono``, the run's clock), the kernel's
``sched_switch``, ``sched_wakeup`` and ``local_timer_entry`` events for the run, then restores
the tracing settings. :func:`explain_events` puts each stall event of the fastest group
(:mod:`rtctl.rig.stall_events`) beside the trace of its window (1 ms before its first miss to
the end of its last one):

- ``timer_gap_us``: the longest interval without a local-timer interrupt on the CPU. The
  group's, the ECU's and cyclictest's timers fire every millisecond, so a gap of several ms
  means the guest CPU did not run at all (a host stall: nothing in the guest can cause it);
- ``holds``: an RT task of the rig woken (its timer fired) that got the CPU more than 100 us
  later, and the task that kept it meanwhile (a lower-priority task still running after an
  RT wake-up was in a kernel path that does not preempt: the kernel's preemption model);
- ``cpu_us``: CPU time per task (``comm:pid/prio``, kernel priority: 0-99 real time, 100-139
  normal) in the window;
- ``cause``: ``host stall`` (a timer gap > 1.5 ms), ``kernel hold by <task>`` (a hold > 0.3
  ms by a normal-priority task outside the rig), ``preempted by <task>`` (a real-time task
  outside the rig, e.g. cyclictest), ``rig: ...`` (a hold by a higher-priority process of the rig,
  or most of the window's CPU went to the rig's own processes) or ``unclear``.

The analysis goes into ``stall_trace.json`` in the run directory. Without tracefs or root
the bench says so and runs without it.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

TRACEFS = Path("/sys/kernel/tracing")
EVENTS = ("sched:sched_switch", "sched:sched_wakeup", "irq_vectors:local_timer_entry")
BUFFER_KB = 65536
HOST_GAP_US = 1500.0
HOLD_US = 300.0

_LINE = re.compile(r"^\s*(?P<comm>.{1,16}?)-(?P<pid>\d+)\s+\[(?P<cpu>\d+)\]\s+\S+\s+(?P<t>\d+\.\d+): (?P<ev>\w+): (?P<rest>.*)$")
_SWITCH = re.compile(r"prev_comm=(?P<pc>.*) prev_pid=(?P<pp>\d+) prev_prio=(?P<ppr>\d+) prev_state=(?P<ps>\S+) ==> "
                     r"next_comm=(?P<nc>.*) next_pid=(?P<np>\d+) next_prio=(?P<npr>\d+)")
_WAKEUP = re.compile(r"comm=(?P<c>.*) pid=(?P<p>\d+) prio=(?P<pr>\d+)")


class SchedTrace:
    """Kernel scheduling events of one CPU for the duration of a run (see the module docstring)."""

    def __init__(self, cpu: int, root: Path = TRACEFS):
        self.cpu = cpu
        self.root = root
        self.error = ""
        self._saved: dict[str, str] = {}
        self.text = ""

    def _w(self, name: str, value: str) -> None:
        (self.root / name).write_text(value)

    def start(self) -> bool:
        try:
            if not (self.root / "trace").exists():
                raise OSError(f"{self.root} is not a mounted tracefs")
            for f in ("trace_clock", "tracing_cpumask", "buffer_size_kb", "set_event"):
                self._saved[f] = (self.root / f).read_text()
            self._w("tracing_on", "0")
            self._w("trace", "")
            self._w("trace_clock", "mono")
            self._w("tracing_cpumask", format(1 << self.cpu, "x"))
            self._w("buffer_size_kb", str(BUFFER_KB))
            self._w("set_event", "\n".join(EVENTS) + "\n")
            self._w("tracing_on", "1")
            return True
        except OSError as exc:
            self.error = f"kernel trace unavailable: {exc}"
            self._restore()
            return False

    def stop(self) -> str:
        if self.error:
            return ""
        try:
            self._w("tracing_on", "0")
            self.text = (self.root / "trace").read_text(errors="replace")
        except OSError as exc:
            self.error = f"kernel trace not read: {exc}"
        self._restore()
        return self.text

    def _restore(self) -> None:
        try:
            self._w("set_event", "")
            self._w("trace", "")
            clock = re.search(r"\[(\w+)\]", self._saved.get("trace_clock", "")) if self._saved else None
            if clock:
                self._w("trace_clock", clock.group(1))
            for f in ("tracing_cpumask", "buffer_size_kb"):
                if f in self._saved:
                    self._w(f, self._saved[f].split()[0])
        except OSError:
            pass


def parse(text: str, t0_ns: int) -> tuple[list, list, list]:
    """(switches, wakeups, timer interrupts): times in ns since ``t0_ns`` (CLOCK_MONOTONIC)."""
    switches, wakeups, timers = [], [], []
    for line in text.splitlines():
        m = _LINE.match(line)
        if m is None:
            continue
        t = round(float(m["t"]) * 1e9) - t0_ns
        ev = m["ev"]
        if ev == "sched_switch":
            s = _SWITCH.match(m["rest"])
            if s:
                switches.append((t, int(s["pp"]), f"{s['nc']}:{s['np']}/p{s['npr']}", int(s["np"])))
        elif ev == "sched_wakeup":
            w = _WAKEUP.match(m["rest"])
            if w:
                wakeups.append((t, int(w["p"]), f"{w['c']}:{w['p']}/p{w['pr']}", int(w["pr"])))
        elif ev == "local_timer_entry":
            timers.append(t)
    return switches, wakeups, timers


def explain_events(events, text: str, t0_ns: int, rt_pids: set[int], deadline_ns: int) -> list[dict]:
    """One dict per stall event (see the module docstring); ``events``: :class:`StallEvent` of the group,
    ``rt_pids``: the rig's processes (their wake-up holds are listed)."""
    import bisect

    sw, wk, tm = parse(text, t0_ns)
    sw_t = [s[0] for s in sw]
    out = []
    for e in events:
        a = round(e.t_s * 1e9) - 1_000_000
        b = round(e.t_s * 1e9) + (e.misses + 1) * deadline_ns + round(e.wake_lateness_us * 1e3)
        i0, i1 = max(bisect.bisect_left(sw_t, a) - 1, 0), bisect.bisect_right(sw_t, b)
        cpu = Counter()
        run = sw[i0:i1 + 1]
        for (t1, _, who, _), (t2, *_rest) in zip(run, run[1:]):
            lo, hi = max(t1, a), min(t2, b)
            if hi > lo:
                cpu[who] += (hi - lo) / 1e3
        ticks = [t for t in tm if a <= t <= b]
        edges = [a, *ticks, b]
        gap = max(y - x for x, y in zip(edges, edges[1:])) / 1e3
        holds = []
        for t, pid, who, _ in wk:
            if not (a <= t <= b and pid in rt_pids):
                continue
            j = bisect.bisect_left(sw_t, t)
            nxt = next((s for s in sw[j:j + 2000] if s[3] == pid), None)
            if nxt is not None and (nxt[0] - t) / 1e3 > 100.0:
                prev = sw[j - 1] if j > 0 else None
                holds.append({"task": who, "woken_at_ms": round(t / 1e6, 3), "waited_us": round((nxt[0] - t) / 1e3),
                              "cpu_held_by": prev[2] if prev else "?", "holder_in_rig": bool(prev and prev[3] in rt_pids)})
        rig_us = sum(v for k, v in cpu.items() if int(k.rsplit(":", 1)[1].split("/")[0]) in rt_pids)
        if gap > HOST_GAP_US:
            cause = f"host stall (no timer interrupt for {gap / 1e3:.1f} ms)"
        elif holds and max(h["waited_us"] for h in holds) > HOLD_US:
            h = max(holds, key=lambda h: h["waited_us"])
            rt_holder = int(h["cpu_held_by"].rsplit("/p", 1)[-1] or 999) < 100 if "/p" in h["cpu_held_by"] else False
            if h["holder_in_rig"]:
                cause = f"rig: {h['task']} waited {h['waited_us']} us for {h['cpu_held_by']}"
            elif rt_holder:  # a real-time task outside the rig above it (cyclictest at FIFO 99)
                cause = f"preempted by {h['cpu_held_by']} ({h['waited_us']} us)"
            else:
                cause = f"kernel hold by {h['cpu_held_by']} ({h['waited_us']} us)"
        elif cpu and rig_us > 0.5 * sum(cpu.values()):
            cause = "rig"
        else:
            cause = "unclear"
        out.append({"t_s": round(e.t_s, 4), "misses": e.misses, "kind": e.kind, "cause": cause,
                    "timer_gap_us": round(gap), "holds": holds[:6],
                    "cpu_us": {k: round(v) for k, v in cpu.most_common(6)}})
    return out


def write(run_dir: Path, rows: list[dict], error: str = "") -> Path:
    p = Path(run_dir) / "stall_trace.json"
    p.write_text(json.dumps({"error": error, "events": rows}, indent=2))
    return p
