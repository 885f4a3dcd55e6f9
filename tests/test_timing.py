"""Timing statistics against a second, independent computation on hand-made arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.runtime.timing import (
    GroupTimingRaw,
    ReleaseStatus,
    compute_group_stats,
    compute_stats,
    format_table,
    load_raw,
    load_stats,
    percentiles,
    save_raw,
    save_stats,
)

TICK = 1_000_000


def _raw(rng: np.random.Generator, n: int = 5000, period_ticks: int = 10, deadline_ns: int | None = None) -> GroupTimingRaw:
    period = period_ticks * TICK
    tick = np.arange(n, dtype=np.int64) * period_ticks
    ideal = tick * TICK
    start = ideal + rng.integers(0, 50_000, n)  # wake-up latency
    t1_start = start + rng.integers(1_000, 3_000, n)
    t1_end = t1_start + rng.integers(10_000, 200_000, n)
    t2_start = t1_end + 500
    t2_end = t2_start + rng.integers(5_000, 8_000, n)
    # a few releases that run long
    slow = rng.choice(n, 40, replace=False)
    t2_end[slow] += period
    end = t2_end + 700
    status = np.zeros((n, 2), np.int8)
    status[rng.choice(n, 25, replace=False), 0] = ReleaseStatus.SAFE
    status[rng.choice(n, 15, replace=False), 1] = ReleaseStatus.SKIPPED
    status[rng.choice(n, 10, replace=False), 1] = ReleaseStatus.LATE
    return GroupTimingRaw(
        group="g",
        period_ticks=period_ticks,
        tick_ns=TICK,
        deadline_ns=deadline_ns if deadline_ns is not None else period,
        tasks=("t1", "t2"),
        tick=tick,
        start_ns=start,
        end_ns=end,
        task_start_ns=np.stack([t1_start, t2_start], axis=1),
        task_end_ns=np.stack([t1_end, t2_end], axis=1),
        task_status=status,
        skipped=np.array([0, 15]),
        late=np.array([0, 10]),
        safe=np.array([25, 0]),
        overrun_events=40,
        releases_skipped=3,
        releases_late=10,
    )


def _expect(x: np.ndarray) -> tuple[float, float, float, float]:
    xs = np.sort(np.asarray(x, dtype=float))
    # second computation: explicit linear interpolation between order statistics
    def q(p: float) -> float:
        h = (len(xs) - 1) * p
        lo = math.floor(h)
        hi = min(lo + 1, len(xs) - 1)
        return xs[lo] + (h - lo) * (xs[hi] - xs[lo])

    return q(0.5), q(0.99), q(0.999), xs[-1]


def test_percentiles_match_order_statistics():
    rng = np.random.default_rng(1)
    for n in (1, 2, 7, 1000, 12345):
        x = rng.exponential(20_000.0, n)
        p = percentiles(x)
        e = _expect(x)
        assert p.count == n
        assert p.p50 == pytest.approx(e[0]) and p.p99 == pytest.approx(e[1])
        assert p.p999 == pytest.approx(e[2]) and p.max == e[3] and p.min == x.min()
        assert p.mean == pytest.approx(x.mean())


def test_percentiles_of_nothing_are_nan():
    p = percentiles(np.zeros(0))
    assert p.count == 0 and math.isnan(p.p99) and math.isnan(p.max)


def test_group_and_task_stats_against_hand_computation():
    rng = np.random.default_rng(7)
    raw = _raw(rng)
    g, tasks = compute_group_stats(raw)
    ideal = raw.tick * TICK
    period = raw.period_ns

    # group: wake-up jitter, whole release, response
    assert g.releases == len(raw)
    assert g.jitter.p99 == pytest.approx(_expect(raw.start_ns - ideal)[1])
    assert g.exec.max == (raw.end_ns - raw.start_ns).max()
    assert g.response.p50 == pytest.approx(_expect(raw.end_ns - ideal)[0])
    assert g.deadline_misses == int(sum(e - i > period for e, i in zip(raw.end_ns, ideal)))
    assert g.deadline_misses == 40 and g.overruns == 40
    assert (g.skipped, g.late, g.safe) == (3, 10, 25)
    assert g.overrun_events == 40

    # task 1: the SAFE rows publish (count in jitter/response) but do not run (not in exec)
    t1 = tasks["t1"]
    st = raw.task_status[:, 0]
    pub = st != ReleaseStatus.SKIPPED
    ran = (st == ReleaseStatus.RAN) | (st == ReleaseStatus.LATE)
    assert t1.releases == len(raw)
    assert t1.exec.count == len(raw) - 25
    assert t1.exec.p99 == pytest.approx(_expect((raw.task_end_ns[:, 0] - raw.task_start_ns[:, 0])[ran])[1])
    assert t1.jitter.max == (raw.task_start_ns[:, 0] - ideal)[pub].max()
    assert t1.deadline_misses == 0 and t1.overruns == 0
    assert (t1.skipped, t1.late, t1.safe) == (0, 0, 25)

    # task 2: SKIPPED rows are excluded everywhere
    t2 = tasks["t2"]
    st = raw.task_status[:, 1]
    pub = st != ReleaseStatus.SKIPPED
    resp = (raw.task_end_ns[:, 1] - ideal)[pub]
    assert t2.releases == len(raw) - 15
    assert t2.response.p999 == pytest.approx(_expect(resp)[2])
    assert t2.deadline_misses == int((resp > period).sum())
    assert t2.overruns == t2.deadline_misses  # deadline = period
    assert (t2.skipped, t2.late, t2.safe) == (15, 10, 0)


def test_configured_deadline_shorter_than_period():
    rng = np.random.default_rng(3)
    raw = _raw(rng, deadline_ns=100_000)
    g, tasks = compute_group_stats(raw)
    resp = raw.end_ns - raw.tick * TICK
    assert g.deadline_misses == int((resp > 100_000).sum())
    assert g.deadline_misses > g.overruns  # overruns still count against the next release


def test_stats_and_raw_round_trip(tmp_path):
    rng = np.random.default_rng(11)
    raws = {"g": _raw(rng, n=300)}
    stats = compute_stats(raws, clock="real", tick_ns=TICK)
    save_stats(stats, tmp_path / "timing.json")
    back = load_stats(tmp_path / "timing.json")
    assert back == stats
    save_raw(raws, tmp_path / "raw.npz")
    raw2 = load_raw(tmp_path / "raw.npz")["g"]
    for k in ("tick", "start_ns", "end_ns", "task_start_ns", "task_end_ns", "task_status", "skipped"):
        np.testing.assert_array_equal(getattr(raw2, k), getattr(raws["g"], k))
    assert raw2.tasks == ("t1", "t2") and raw2.releases_skipped == 3


def test_empty_group_stats_survive_json(tmp_path):
    z = np.zeros(0, np.int64)
    raw = GroupTimingRaw(
        group="g", period_ticks=1, tick_ns=TICK, deadline_ns=TICK, tasks=("t",), tick=z, start_ns=z, end_ns=z,
        task_start_ns=np.zeros((0, 1), np.int64), task_end_ns=np.zeros((0, 1), np.int64),
        task_status=np.zeros((0, 1), np.int8), skipped=np.zeros(1, np.int64), late=np.zeros(1, np.int64),
        safe=np.zeros(1, np.int64),
    )
    stats = compute_stats({"g": raw}, clock="sim", tick_ns=TICK)
    save_stats(stats, tmp_path / "t.json")
    back = load_stats(tmp_path / "t.json")
    assert back.groups["g"].releases == 0 and math.isnan(back.groups["g"].jitter.p50)
    assert "-" in format_table(back)


def test_table_has_units_and_rows():
    stats = compute_stats({"g": _raw(np.random.default_rng(5), n=500)}, clock="real", tick_ns=TICK)
    table = format_table(stats)
    header = table.splitlines()[1]
    for col in ("period[ms]", "releases", "jitter p50/p99/max[us]", "exec p50/p99/max[us]", "resp p99/max[us]", "dl_miss", "overruns"):
        assert col in header
    assert "[g]" in table and "  t1" in table and "  t2" in table
    g = stats.groups["g"]
    # the group row shows p99 jitter in µs with one decimal
    assert f"{g.jitter.p99 / 1e3:.1f}" in table
