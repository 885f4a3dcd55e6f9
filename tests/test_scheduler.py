"""Scheduler: validation, deterministic data flow (sim), real clock, overrun policies, failures.

Real-clock tests assert counts and recorded values, never latency numbers (shared, noisy
machines); measurements live in rtctl/bench/.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time
import warnings
from pathlib import Path
from typing import Callable, Mapping

import numpy as np
import pytest

from rtctl.runtime.driver import Driver, DriverHealth
from rtctl.platform.clock import ticks_for_period
from rtctl.runtime.recorder import load_run
from rtctl.platform.rt_os import (
    FeatureResult,
    RtOsWarning,
    RtReport,
    apply_mlockall,
    apply_sched_fifo,
    warn_failed_features,
)
from rtctl.runtime.scheduler import GroupError, RateGroup, Scheduler, SchedulerConfig, build_signal_plan
from rtctl.runtime.timing import ReleaseStatus
from rtctl.tasks import OverrunPolicy, Task

real_clock = pytest.mark.filterwarnings("ignore::rtctl.platform.rt_os.RtOsWarning")
TICK = 1_000_000


# -- helpers -------------------------------------------------------------------------------


class Fn(Task):
    """Outputs ``fn(tick, inputs)``; records what it saw (visible after sim runs)."""

    def __init__(self, name, inputs, outputs, fn: Callable[[int, Mapping[str, float]], dict], **kw):
        super().__init__(name, tuple(inputs), tuple(outputs), **kw)
        self.fn = fn
        self.seen: list[tuple[float, dict]] = []

    def step(self, t, inputs):
        self.seen.append((t, dict(inputs)))
        return self.fn(round(t * 1000), inputs)


def tick_of(out: str):
    return lambda tick, inputs: {out: float(tick)}


class Integrator(Driver):
    """In-process plant x[k+1] = x[k] + u[k]; records the commands it got."""

    def __init__(self, name="plant"):
        super().__init__(name, ("plant.x[m]",), ("plant.u[m]",))
        self.x = 0.0
        self.writes: list[tuple[float, float]] = []

    def read(self, t):
        return {"plant.x[m]": self.x}

    def write(self, t, commands):
        self.writes.append((t, commands["plant.u[m]"]))
        self.x += commands["plant.u[m]"]

    def health(self):
        return DriverHealth(ok=True, counters={"writes": len(self.writes)})


class Burner(Task):
    """Burns ``burn_s`` of CPU on every ``every``-th release (test-only: reads the clock)."""

    def __init__(self, name, out, burn_s, every, policy, safe_value=-1.0):
        super().__init__(name, (), (out,), overrun_policy=policy)
        self.burn_s, self.every, self.safe_value, self.k = burn_s, every, safe_value, 0

    def step(self, t, inputs):
        self.k += 1
        if self.k % self.every == 0:
            end = time.perf_counter() + self.burn_s
            while time.perf_counter() < end:
                pass
        return {self.outputs[0]: float(self.k)}

    def safe_outputs(self):
        return {self.outputs[0]: self.safe_value}


def sim(groups, duration_s, tmp_path, **kw):
    cfg = SchedulerConfig(duration_s=duration_s, clock="sim", **kw)
    return Scheduler(cfg, groups).run(tmp_path / "sim")


def _since_t0_s(run_dir) -> float:
    """Seconds from the run's t0 (its own time base, on CLOCK_MONOTONIC) to now."""
    return (time.monotonic_ns() - json.loads((Path(run_dir) / "run.json").read_text())["t0_monotonic_ns"]) / 1e9


def real(groups, duration_s, tmp_path, name="real", **kw):
    # Low SCHED_FIFO priorities: tests must not disturb a benchmark running on the same machine.
    kw.setdefault("base_priority", 20)
    cfg = SchedulerConfig(duration_s=duration_s, clock="real", start_delay_ns=50_000_000, **kw)
    return Scheduler(cfg, groups).run(tmp_path / name)


# -- validation ----------------------------------------------------------------------------


def test_period_must_be_whole_ticks():
    with pytest.raises(ValueError, match="not a positive integer multiple of the base tick"):
        ticks_for_period(1_500_000, TICK)
    assert ticks_for_period(10_000_000, TICK) == 10
    with pytest.raises(ValueError, match="period_ticks must be an integer >= 1"):
        RateGroup("g", 2.5)
    with pytest.raises(ValueError, match="period_ticks must be an integer >= 1"):
        RateGroup("g", 0)
    with pytest.raises(ValueError, match="rate group name"):
        RateGroup("bad/name", 1)


def test_duplicate_producer_rejected_naming_signal():
    a = Fn("a", (), ("x.y[mm]",), tick_of("x.y[mm]"))
    b = Fn("b", (), ("x.y[mm]",), tick_of("x.y[mm]"))
    with pytest.raises(ValueError, match=r"signal 'x\.y\[mm\]' has two producers: task 'a'.*task 'b'"):
        Scheduler(SchedulerConfig(duration_s=0.01), [RateGroup("g1", 1, [a]), RateGroup("g2", 10, [b])])


def test_driver_and_task_producing_same_signal_rejected():
    t = Fn("t", (), ("plant.x[m]",), tick_of("plant.x[m]"))
    with pytest.raises(ValueError, match=r"plant\.x\[m\].*two producers: driver 'plant'"):
        build_signal_plan([RateGroup("g", 1, [t], [Integrator()])])


def test_missing_producer_rejected_naming_signal_and_consumer():
    t = Fn("ctl", ("plant.y[mm]",), ("u[1]",), tick_of("u[1]"))
    with pytest.raises(ValueError, match=r"signal 'plant\.y\[mm\]' consumed by task 'ctl' \(group 'g'\) has no producer"):
        build_signal_plan([RateGroup("g", 1, [t])])
    # a driver actuator nobody commands
    with pytest.raises(ValueError, match=r"plant\.u\[m\].*driver 'plant'.*no producer"):
        build_signal_plan([RateGroup("g", 1, [], [Integrator()])])


def test_other_config_errors():
    t = Fn("t", (), ("a[1]",), tick_of("a[1]"))
    with pytest.raises(ValueError, match="initial value given for signal 'b\\[1\\]'"):
        Scheduler(SchedulerConfig(duration_s=0.01, initial_values={"b[1]": 1.0}), [RateGroup("g", 1, [t])])
    with pytest.raises(ValueError, match="duplicate task name 't'"):
        t2 = Fn("t", (), ("c[1]",), tick_of("c[1]"))
        Scheduler(SchedulerConfig(duration_s=0.01), [RateGroup("g", 1, [t]), RateGroup("h", 2, [t2])])
    with pytest.raises(ValueError, match="duplicate rate group name"):
        t3 = Fn("t3", (), ("d[1]",), tick_of("d[1]"))
        Scheduler(SchedulerConfig(duration_s=0.01), [RateGroup("g", 1, [t]), RateGroup("g", 2, [t3])])
    with pytest.raises(ValueError, match="duration_s"):
        SchedulerConfig(duration_s=0)
    with pytest.raises(ValueError, match="clock must be"):
        SchedulerConfig(duration_s=1, clock="wall")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="priorities name an unknown rate group"):
        Scheduler(SchedulerConfig(duration_s=0.01, priorities={"nope": 50}), [RateGroup("g", 1, [t])])
    with pytest.raises(ValueError, match="1..99"):
        SchedulerConfig(duration_s=0.01, priorities={"g": 120})
    with pytest.raises(TypeError):
        SchedulerConfig(duration_s=0.01, spin_us=5)  # type: ignore[call-arg]  # no **kwargs swallowing


# -- deterministic data flow (sim clock) ---------------------------------------------------


def test_same_group_order_earlier_producer_same_release_later_producer_previous(tmp_path):
    a = Fn("a", ("b.y[1]",), ("a.y[1]",), lambda k, i: {"a.y[1]": i["b.y[1]"] + 1})
    b = Fn("b", ("a.y[1]",), ("b.y[1]",), lambda k, i: {"b.y[1]": i["a.y[1]"] * 10})
    sim([RateGroup("g", 1, [a, b])], 0.004, tmp_path)
    assert [s["b.y[1]"] for _, s in a.seen] == [0, 10, 110, 1110]  # previous release of b
    assert [s["a.y[1]"] for _, s in b.seen] == [1, 11, 111, 1111]  # same release of a
    run = load_run(tmp_path / "sim")
    np.testing.assert_array_equal(run.signals["g"]["a.y[1]"], [1, 11, 111, 1111])
    np.testing.assert_array_equal(run.signals["g"]["b.y[1]"], [10, 110, 1110, 11110])


def test_driver_read_update_write_in_one_release(tmp_path):
    plant = Integrator()
    ctl = Fn("ctl", ("plant.x[m]",), ("plant.u[m]",), lambda k, i: {"plant.u[m]": 1.0 + 0.5 * i["plant.x[m]"]})
    sim([RateGroup("g", 2, [ctl], [plant])], 0.008, tmp_path)
    # releases at ticks 0, 2, 4, 6: the command computed from this release's read is written
    assert [t for t, _ in plant.writes] == [0.0, 0.002, 0.004, 0.006]
    xs = [s["plant.x[m]"] for _, s in ctl.seen]
    assert xs == [0.0, 1.0, 2.5, 4.75]
    assert [u for _, u in plant.writes] == [1.0 + 0.5 * x for x in xs]


def test_tasks_get_ideal_release_time_from_integer_ticks(tmp_path):
    f = Fn("f", (), ("f[1]",), tick_of("f[1]"))
    s = Fn("s", (), ("s[1]",), tick_of("s[1]"))
    sim([RateGroup("fast", 1, [f]), RateGroup("slow", 7, [s])], 0.05, tmp_path, tick_ns=1_000_000)
    assert [t for t, _ in f.seen] == [(k * 1_000_000) / 1e9 for k in range(50)]
    assert [t for t, _ in s.seen] == [(tick * 1_000_000) / 1e9 for tick in range(0, 50, 7)]


def _let_groups(policy: OverrunPolicy = OverrunPolicy.SKIP):
    """1/10/100-tick groups; every output is its release tick, every task reports what it read."""
    fast = Fn(
        "fast_t", ("mid.k[1]", "slow.k[1]"), ("fast.k[1]", "fast.saw_mid[1]", "fast.saw_slow[1]"),
        lambda k, i: {"fast.k[1]": k, "fast.saw_mid[1]": i["mid.k[1]"], "fast.saw_slow[1]": i["slow.k[1]"]},
        overrun_policy=policy,
    )
    mid = Fn(
        "mid_t", ("fast.k[1]", "slow.k[1]"), ("mid.k[1]", "mid.saw_fast[1]", "mid.saw_slow[1]"),
        lambda k, i: {"mid.k[1]": k, "mid.saw_fast[1]": i["fast.k[1]"], "mid.saw_slow[1]": i["slow.k[1]"]},
        overrun_policy=policy,
    )
    slow = Fn(
        "slow_t", ("fast.k[1]", "mid.k[1]"), ("slow.k[1]", "slow.saw_fast[1]", "slow.saw_mid[1]"),
        lambda k, i: {"slow.k[1]": k, "slow.saw_fast[1]": i["fast.k[1]"], "slow.saw_mid[1]": i["mid.k[1]"]},
        overrun_policy=policy,
    )
    # listed slow first on purpose: the sim runs groups fastest-first whatever the list order
    return [RateGroup("slow", 100, [slow]), RateGroup("mid", 10, [mid]), RateGroup("fast", 1, [fast])]


INIT = {"fast.k[1]": -1.0, "mid.k[1]": -1.0, "slow.k[1]": -1.0}


def _let_expected(producer_period: int, tick: np.ndarray) -> np.ndarray:
    """LET: at tick tau the consumer reads release k with (k+1)*P <= tau, newest; -1 before."""
    k = tick // producer_period - 1
    return np.where(k >= 0, k * producer_period, -1.0)


def test_cross_group_let_semantics_multi_rate(tmp_path):
    sim(_let_groups(), 0.35, tmp_path, initial_values=INIT)
    run = load_run(tmp_path / "sim")
    f, m, s = run.signals["fast"], run.signals["mid"], run.signals["slow"]
    assert len(f.tick) == 350 and len(m.tick) == 35 and len(s.tick) == 4
    np.testing.assert_array_equal(f.tick, np.arange(350))
    np.testing.assert_array_equal(f["fast.saw_mid[1]"], _let_expected(10, f.tick))
    np.testing.assert_array_equal(f["fast.saw_slow[1]"], _let_expected(100, f.tick))
    np.testing.assert_array_equal(m["mid.saw_fast[1]"], _let_expected(1, m.tick))
    np.testing.assert_array_equal(m["mid.saw_slow[1]"], _let_expected(100, m.tick))
    np.testing.assert_array_equal(s["slow.saw_fast[1]"], _let_expected(1, s.tick))
    np.testing.assert_array_equal(s["slow.saw_mid[1]"], _let_expected(10, s.tick))
    # spot checks in words: at tick 100 the fast task sees the slow output of release 0 (tick 0),
    # at tick 99 still the initial value; the mid release at tick 20 sees fast tick 19.
    assert f["fast.saw_slow[1]"][99] == -1 and f["fast.saw_slow[1]"][100] == 0
    assert m["mid.saw_fast[1]"][2] == 19
    assert run.stats.groups["fast"].stale_reads == 0


def test_sim_run_dir_complete_and_loadable(tmp_path):
    plant = Integrator()
    ctl = Fn("ctl", ("plant.x[m]",), ("plant.u[m]",), lambda k, i: {"plant.u[m]": 0.1})
    res = sim([RateGroup("loop", 1, [ctl], [plant])], 0.1, tmp_path)
    assert res.status == "completed" and res.stats.groups["loop"].releases == 100
    assert res.stats.groups["loop"].jitter.max == 0  # by construction
    assert res.stats.tasks["ctl"].exec.count == 100 and res.stats.tasks["ctl"].exec.p50 > 0
    d = tmp_path / "sim"
    names = sorted(p.name for p in d.iterdir())
    assert names == sorted(
        ["run.json", "run.mcap", "signals_loop.npz", "timing.json", "timing_raw.npz", "rt_os.json", "task_counters.json", "driver_health.json"]
    )
    run = load_run(d)
    assert run.status == "completed"
    assert run.task_counters["ctl"]["exceptions"] == 0
    assert run.driver_health["plant"]["counters"]["writes"] == 100
    t, x = run.signal("plant.x[m]")
    np.testing.assert_allclose(x, 0.1 * np.arange(100))
    np.testing.assert_allclose(t, np.arange(100) / 1000)
    assert set(run.signals["loop"].columns) == {"tick[1]", "time[s]", "plant.x[m]", "plant.u[m]"}
    with pytest.raises(KeyError, match="not in this run"):
        run.signal("nope[1]")


def test_failing_task_is_contained_failing_driver_fails_the_group(tmp_path):
    bad = Fn("bad", (), ("b[1]",), lambda k, i: {"b[1]": 1.0 / (k - 5)})  # ZeroDivisionError at tick 5
    res = sim([RateGroup("g", 1, [bad])], 0.01, tmp_path)
    assert res.status == "completed" and res.counters["bad"]["exceptions"] == 1

    class Broken(Integrator):
        def read(self, t):
            if t >= 0.005:
                raise OSError("bus off")
            return super().read(t)

    ctl = Fn("ctl", ("plant.x[m]",), ("plant.u[m]",), lambda k, i: {"plant.u[m]": 1.0})
    with pytest.raises(GroupError, match=r"rate group 'loop' failed during run at tick 5: OSError: bus off") as ei:
        sim([RateGroup("loop", 1, [ctl], [Broken()])], 0.01, tmp_path / "b")
    run = load_run(ei.value.result.run_dir)
    assert run.status == "failed" and len(run.signals["loop"].tick) == 5


# -- real clock ----------------------------------------------------------------------------


@real_clock
def test_real_clock_run_dir_complete_and_equal_to_sim(tmp_path):
    # LATE: a release delayed by the machine still runs, so the logs have the same rows; LET
    # makes the values the same unless a producer had not published when a consumer read.
    res = real(_let_groups(OverrunPolicy.LATE), 1.2, tmp_path, initial_values=INIT)
    assert res.status == "completed"
    run = load_run(tmp_path / "real")
    for name in ("run.json", "timing.json", "timing_raw.npz", "rt_os.json", "task_counters.json", "driver_health.json"):
        assert (tmp_path / "real" / name).is_file()
    assert run.rt_os["clock"] == "real" and set(run.rt_os["groups"]) == {"fast", "mid", "slow"}
    assert run.stats.groups["fast"].releases == 1200 and run.stats.groups["slow"].releases == 12
    assert run.task_counters["fast_t"]["exceptions"] == 0
    violations = sum(g.stale_reads + g.ring_underruns for g in run.stats.groups.values())
    if violations:
        pytest.skip(f"machine too loaded for the equality check: {violations} reads before the producer published")
    sim(_let_groups(OverrunPolicy.LATE), 1.2, tmp_path, initial_values=INIT)
    ref = load_run(tmp_path / "sim")
    for g in ("fast", "mid", "slow"):
        np.testing.assert_array_equal(run.signals[g].tick, ref.signals[g].tick)
        for sig, vals in ref.signals[g].values.items():
            np.testing.assert_array_equal(run.signals[g][sig], vals, err_msg=f"{g} {sig}")


def _overrun_run(tmp_path, policy: OverrunPolicy, name: str):
    # 5 ms group, every 4th release burns 12 ms: releases k+1 and k+2 are due before it ends
    b = Burner("burn", "burn.y[1]", 0.012, 4, policy)
    res = real([RateGroup("g", 5, [b])], 0.4, tmp_path, name=name, cpu_affinity=None)
    return res, load_run(res.run_dir)


@real_clock
def test_overrun_skip_skips_missed_releases(tmp_path):
    res, run = _overrun_run(tmp_path, OverrunPolicy.SKIP, "skip")
    t = res.stats.tasks["burn"]
    g = res.stats.groups["g"]
    assert t.skipped > 0 and t.late == 0 and t.safe == 0
    assert g.overrun_events > 0 and g.skipped == t.skipped
    assert g.releases + g.skipped == 80  # every release either ran or was skipped
    ticks = run.signals["g"].tick
    assert np.any(np.diff(ticks) > 5)  # holes where releases were skipped
    assert np.all(run.raw["g"].task_status == ReleaseStatus.RAN)


@real_clock
def test_overrun_late_runs_missed_releases_late(tmp_path):
    res, run = _overrun_run(tmp_path, OverrunPolicy.LATE, "late")
    t = res.stats.tasks["burn"]
    assert t.late > 0 and t.skipped == 0
    np.testing.assert_array_equal(run.signals["g"].tick, np.arange(0, 400, 5))  # nothing skipped
    raw = run.raw["g"]
    late = raw.task_status[:, 0] == ReleaseStatus.LATE
    assert late.sum() == t.late
    assert np.all(raw.start_ns[late] > raw.tick[late] * TICK)  # started after their release time
    # the outputs keep counting: every release ran
    np.testing.assert_array_equal(run.signals["g"]["burn.y[1]"], np.arange(1, 81))


@real_clock
def test_overrun_safe_publishes_safe_outputs(tmp_path):
    res, run = _overrun_run(tmp_path, OverrunPolicy.SAFE, "safe")
    t = res.stats.tasks["burn"]
    assert t.safe > 0 and t.skipped == 0 and t.late == 0
    y = run.signals["g"]["burn.y[1]"]
    assert int(np.count_nonzero(y == -1.0)) == t.safe  # the safe outputs are in the log
    safe_rows = run.raw["g"].task_status[:, 0] == ReleaseStatus.SAFE
    assert np.all(y[safe_rows] == -1.0) and np.all(y[~safe_rows] > 0)


@real_clock
def test_real_group_crash_reported_with_group_name(tmp_path):
    def die(k, i):
        if k >= 30:  # not == 30: under load a skipped release can step over tick 30
            os._exit(3)
        return {"c[1]": 1.0}

    fast = Fn("ok", (), ("f[1]",), tick_of("f[1]"))
    crash = Fn("crash", (), ("c[1]",), die)
    with pytest.raises(GroupError, match=r"rate group 'crashy' failed during run: group process exited with code 3") as ei:
        real([RateGroup("fast", 1, [fast]), RateGroup("crashy", 10, [crash])], 2.0, tmp_path)
    # nothing hung: back within the run and its stop timeout (5 s) of the run's t0, plus 5 s to
    # write the files under load (start-up, which load stretches, is before t0)
    assert _since_t0_s(ei.value.result.run_dir) < 2.0 + 5.0 + 5.0
    run = load_run(ei.value.result.run_dir)
    assert run.status == "failed" and "crashy" in run.meta["errors"]
    assert 1 <= len(run.signals["crashy"].tick) <= 3  # recorded before the crash (ticks 0, 10, 20 unless skipped), kept
    # Every release the fast group made before the stop is kept. How many it made depends on
    # the host: a higher SCHED_FIFO process on its CPU (a second suite's rig test) can hold it
    # off for the whole 30 ms, so 0 releases is a valid outcome; losing a recorded one is not.
    fast_ticks = run.signals["fast"].tick
    fast_releases = json.loads((ei.value.result.run_dir / "timing.json").read_text())["groups"]["fast"]["releases"]
    assert len(fast_ticks) == fast_releases < 2000, f"fast group: {fast_releases} releases, {len(fast_ticks)} recorded"
    assert np.all(np.diff(fast_ticks) > 0)
    assert "unavailable" in json.dumps(run.task_counters["crash"])


@real_clock
def test_real_driver_exception_and_configure_error(tmp_path):
    class Broken(Integrator):
        def read(self, t):
            if t >= 0.05:
                raise OSError("bus off")
            return super().read(t)

    ctl = Fn("ctl", ("plant.x[m]",), ("plant.u[m]",), lambda k, i: {"plant.u[m]": 1.0})
    with pytest.raises(GroupError, match=r"rate group 'loop' failed during run at tick \d+: OSError: bus off") as ei:
        real([RateGroup("loop", 1, [ctl], [Broken()])], 1.0, tmp_path, name="drv")
    assert "Traceback" in ei.value.detail
    # the first release at t >= 50 ms raises: tick 50, or a later one when a host stall made the
    # scheduler skip late releases; every release before it is recorded
    fail_tick = int(re.search(r"at tick (\d+)", str(ei.value)).group(1))
    assert fail_tick >= 50
    run = load_run(ei.value.result.run_dir)
    ticks = run.signals["loop"].tick
    assert ticks[0] == 0 and ticks[-1] < fail_tick and np.all(np.diff(ticks) > 0)
    assert run.driver_health["plant"]["counters"]["writes"] == len(ticks)

    class BadSetup(Fn):
        def configure(self):
            raise RuntimeError("solver setup failed")

    ok = Fn("ok", (), ("o[1]",), tick_of("o[1]"))
    bad = BadSetup("bad", (), ("b[1]",), tick_of("b[1]"))
    with pytest.raises(GroupError, match=r"'slow' failed during configure: RuntimeError: solver setup failed"):
        real([RateGroup("fast", 1, [ok]), RateGroup("slow", 10, [bad])], 1.0, tmp_path, name="cfg")


@real_clock
def test_real_hung_group_is_terminated(tmp_path):
    def hang(k, i):
        if k == 20:
            while True:
                pass
        return {"h[1]": 1.0}

    fast = Fn("ok", (), ("f[1]",), tick_of("f[1]"))
    with pytest.raises(GroupError, match=r"'hung' failed during run: group process did not stop in time"):
        real(
            [RateGroup("fast", 1, [fast]), RateGroup("hung", 10, [Fn("h", (), ("h[1]",), hang)])],
            0.3, tmp_path, stop_timeout_s=0.5,
        )
    assert _since_t0_s(tmp_path / "real") < 0.3 + 0.5 + 5.0  # terminated at the stop timeout, not waited for
    run = load_run(tmp_path / "real")
    fast_stats = run.stats.groups["fast"]
    assert fast_stats.releases + fast_stats.skipped == 300  # the fast group finished its run
    assert "hung" in run.meta["errors"]


@real_clock
def test_real_ctrl_c_stops_cleanly_and_keeps_the_recording(tmp_path):
    supervisor = os.getpid()

    def ctrl_c_at_200(k, i):
        if k == 200:  # what a terminal's Ctrl-C does to the supervisor (the groups ignore SIGINT)
            os.kill(supervisor, signal.SIGINT)
        return {"f[1]": float(k)}

    fast = Fn("ok", (), ("f[1]",), ctrl_c_at_200)
    slow = Fn("s", (), ("s[1]",), tick_of("s[1]"))
    # the Ctrl-C comes from the run itself at its 200th release, so the test is in the run's
    # time base: it must end the 30 s run long before its end (start-up time, which load
    # stretches, is not part of it)
    res = real([RateGroup("fast", 1, [fast]), RateGroup("slow", 10, [slow])], 30.0, tmp_path)
    assert res.status == "interrupted"
    run = load_run(res.run_dir)
    ticks = run.signals["fast"].tick
    # stopped after tick 200 and long before the end (rows, not ticks: a loaded machine may skip releases)
    assert 200 <= ticks[-1] < 15_000 and run.status == "interrupted", f"last recorded tick {ticks[-1]} of 30000"
    np.testing.assert_array_equal(run.signals["fast"]["f[1]"], run.signals["fast"].tick)
    assert run.task_counters["ok"]["exceptions"] == 0  # the groups reported before exiting


# -- OS features degrade with one warning per feature ---------------------------------------


def test_rt_features_fail_without_privileges_and_warn_once_per_feature():
    if os.geteuid() != 0:
        fifo, lock = apply_sched_fifo(80), FeatureResult(True, False, "as found")
    else:  # drop root in a child to see the unprivileged path
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            try:
                os.setgid(65534)
                os.setuid(65534)
                res = [apply_sched_fifo(80).applied, apply_sched_fifo(80).detail, apply_mlockall().applied]
                os.write(w, json.dumps(res).encode())
            finally:
                os._exit(0)
        os.waitpid(pid, 0)
        applied, detail, lock_applied = json.loads(os.read(r, 65536))
        os.close(r)
        os.close(w)
        fifo = FeatureResult(80, applied, detail)
        lock = FeatureResult(True, lock_applied, "")
        assert not applied and "CAP_SYS_NICE" in detail
    reports = {}
    for g in ("fast", "slow"):
        rep = RtReport()
        rep.add("sched_fifo", fifo)
        rep.add("mlockall", FeatureResult(True, False, "ENOMEM"))
        reports[g] = rep
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        msgs = warn_failed_features(reports)
    rt = [w for w in caught if issubclass(w.category, RtOsWarning)]
    assert len(rt) == 2 and len(msgs) == 2  # one per feature, not per group
    assert any("sched_fifo not applied for fast, slow" in m for m in msgs)
    del lock
