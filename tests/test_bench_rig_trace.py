"""`rtctl bench rig --trace` (rtctl/bench/rig_trace.py): stall events told from a kernel trace."""

from rtctl.bench.rig_trace import HOST_GAP_US, SchedTrace, explain_events
from rtctl.rig.stall_events import StallEvent

T0 = 100_000_000_000  # ns, CLOCK_MONOTONIC of the run's t0
GROUP, ECU, OTHER = 11, 12, 99


def _line(t_ns, comm, pid, ev, rest):
    return f"  {comm}-{pid}     [001] d..2. {(T0 + t_ns) / 1e9:.6f}: {ev}: {rest}"


def _switch(t_ns, a, b):
    (ac, ap, apr), (bc, bp, bpr) = a, b
    return _line(t_ns, ac, ap, "sched_switch", f"prev_comm={ac} prev_pid={ap} prev_prio={apr} prev_state=S ==> "
                 f"next_comm={bc} next_pid={bp} next_prio={bpr}")


def _wakeup(t_ns, cur, task):
    c, p, pr = task
    return _line(t_ns, cur[0], cur[1], "sched_wakeup", f"comm={c} pid={p} prio={pr} target_cpu=001")


def _timer(t_ns, cur):
    return _line(t_ns, cur[0], cur[1], "local_timer_entry", "vector=236")


G, E, O = ("rtctl-g1ms", GROUP, 10), ("ecu-clutch", ECU, 9), ("python", OTHER, 130)
MS = 1_000_000


def _trace(hold_ms: float, timers_in_hold: bool, holder=O):
    """The group runs each ms; at 10 ms its timer fires while ``holder`` has the CPU, which it keeps
    for ``hold_ms``; timer interrupts keep coming during the hold or (a host stall) do not."""
    lines, t = [], 0
    for k in range(10):
        lines += [_timer(k * MS, O), _wakeup(k * MS + 2000, O, G), _switch(k * MS + 5000, O, G),
                  _switch(k * MS + 200_000, G, O)]
    start = 10 * MS
    lines += [_switch(start - 100_000, O, holder) if holder is not O else _timer(start - 100_000, O)]
    if not timers_in_hold:
        lines.append(_wakeup(start + round(hold_ms * MS), holder, G))
    else:
        lines.append(_timer(start, holder))
        lines.append(_wakeup(start + 2000, holder, G))
        for j in range(1, int(hold_ms * 4)):
            lines.append(_timer(start + j * 250_000, holder))
    lines.append(_switch(start + round(hold_ms * MS) + 10_000, holder, G))
    lines.append(_switch(start + round(hold_ms * MS) + 300_000, G, O))
    for k in range(1, 4):
        lines.append(_timer(start + round(hold_ms * MS) + k * MS, O))
    return "\n".join(lines)


def _explain(text, lateness_us):
    ev = StallEvent(0.010, 3, lateness_us, "woke_late")
    (row,) = explain_events([ev], text, T0, {GROUP, ECU}, MS)
    return row


def test_no_timer_interrupt_for_ms_is_a_host_stall():
    row = _explain(_trace(3.0, timers_in_hold=False), 3000.0)
    assert row["cause"].startswith("host stall") and row["timer_gap_us"] > 2500


def test_a_task_that_keeps_the_cpu_after_the_groups_timer_fired_is_a_kernel_hold():
    row = _explain(_trace(2.0, timers_in_hold=True), 2000.0)
    assert row["cause"].startswith("kernel hold by python:99") and row["timer_gap_us"] < HOST_GAP_US
    assert row["holds"][0]["task"].startswith("rtctl-g1ms") and row["holds"][0]["waited_us"] > 1900
    row = _explain(_trace(2.0, timers_in_hold=True, holder=E), 2000.0)  # the rig's own ECU above the group
    assert row["cause"].startswith("rig: rtctl-g1ms") and "ecu-clutch" in row["cause"]


def test_without_tracefs_the_trace_says_why(tmp_path):
    tr = SchedTrace(1, root=tmp_path)
    assert not tr.start() and "tracefs" in tr.error and tr.stop() == ""
