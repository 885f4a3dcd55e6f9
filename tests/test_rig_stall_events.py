"""Stall events of a rate group (rtctl/rig/stall_events.py): misses grouped, each event told by its wake-ups."""

import numpy as np
import pytest

from rtctl.rig.stall_events import stall_events

MS = 1_000_000


def _releases(n, exec_ns=150_000):
    ideal = np.arange(n, dtype=np.int64) * MS
    return ideal, ideal.copy(), ideal + exec_ns


def _run_late(ideal, start, end, first, stall_ns, exec_ns=60_000):
    """A stall of ``stall_ns`` from release ``first``: every release from there runs late, back to back,
    as a group with the 'late' policy does, until it has caught up."""
    t = ideal[first] + stall_ns
    for i in range(first, ideal.size):
        s = max(t, ideal[i])
        start[i], end[i] = s, s + exec_ns
        t = end[i]
        if s == ideal[i]:
            break


def test_a_host_stall_is_one_event_of_about_its_length_in_misses_and_it_woke_late():
    ideal, start, end = _releases(200)
    _run_late(ideal, start, end, 50, 5 * MS)
    ev = stall_events(ideal, start, end, MS)
    misses = int(np.sum(end - ideal > MS))
    assert len(ev) == 1 and ev[0].misses == misses and 4 <= misses <= 6
    assert ev[0].kind == "woke_late" and ev[0].wake_lateness_us == pytest.approx(5000.0)
    assert ev[0].t_s == pytest.approx(0.050)


def test_an_overrun_after_a_timely_wake_up_and_the_gap_that_splits_events():
    ideal, start, end = _releases(300)
    end[10] = ideal[10] + 1_200_000  # woke in time, ran 1.2 ms
    _run_late(ideal, start, end, 11, 200_000)  # the next one starts when it ends (0.2 ms late, in time)
    end[20] = ideal[20] + 1_100_000  # 10 ms later: the same event at the default 20 ms gap ...
    end[100] = ideal[100] + 1_100_000  # ... 90 ms later: another one
    ev = stall_events(ideal, start, end, MS)
    assert [e.misses for e in ev] == [2, 1] and all(e.kind == "overran" for e in ev)
    assert [e.misses for e in stall_events(ideal, start, end, MS, gap_s=0.005)] == [1, 1, 1]


def test_a_stall_inside_a_release_shows_at_the_next_wake_up():
    ideal, start, end = _releases(100)
    end[30] = ideal[30] + 2_600_000  # woke in time, a 2.5 ms hold inside it
    _run_late(ideal, start, end, 31, 1_600_000)
    (ev,) = stall_events(ideal, start, end, MS)
    assert ev.kind == "woke_late" and ev.t_s == pytest.approx(0.030) and ev.wake_lateness_us > 1000.0


def test_no_miss_no_event_and_mismatched_arrays_are_refused():
    ideal, start, end = _releases(50)
    assert stall_events(ideal, start, end, MS) == []
    with pytest.raises(ValueError, match="one shape"):
        stall_events(ideal, start[:-1], end, MS)
