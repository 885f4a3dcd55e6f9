"""One signal, several producers selected by a mode signal (SignalSelect).

The expected values are computed independently from the LET rule (a consumer at tick tau
reads the newest release k of a producer with period P and (k+1)P <= tau) and checked on the
simulated clock; the real clock must give the same selected values and the same switches.
"""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.runtime.driver import Driver, DriverHealth
from rtctl.runtime.recorder import load_run
from rtctl.runtime.scheduler import RateGroup, Scheduler, SchedulerConfig, SignalSelect, build_signal_plan
from rtctl.tasks import OverrunPolicy, Task

real_clock = pytest.mark.filterwarnings("ignore::rtctl.platform.rt_os.RtOsWarning")
SIG = "valve.i[A]"
MODE = "seq.mode[1]"


class Fn(Task):
    def __init__(self, name, inputs, outputs, fn, **kw):
        super().__init__(name, tuple(inputs), tuple(outputs), **kw)
        self.fn = fn

    def step(self, t, inputs):
        return self.fn(round(t * 1000), inputs)


class Valve(Driver):
    """Consumes the selected signal; its sensor echoes the last command."""

    def __init__(self):
        super().__init__("valve", ("valve.echo[A]",), (SIG,))
        self.last = 0.0

    def read(self, t):
        return {"valve.echo[A]": self.last}

    def write(self, t, commands):
        self.last = commands[SIG]

    def health(self):
        return DriverHealth(ok=True, counters={})


def mode_at(tick: int) -> float:
    return 0.0 if tick < 10 else 1.0 if tick < 30 else 2.0 if tick < 50 else 7.0


def groups(tick_ms: int = 1):
    """fast: mode sequencer, producer A, the valve; slow (5 ticks): producer B."""
    ms = lambda tick: tick // tick_ms  # noqa: E731  (tasks get t in s; ticks from it)
    seq = Fn("seq", (), (MODE,), lambda k, i: {MODE: mode_at(ms(k))}, overrun_policy=OverrunPolicy.LATE)
    a = Fn("fill", (), (SIG, "fill.k[1]"), lambda k, i: {SIG: 100.0 + ms(k), "fill.k[1]": ms(k)},
           overrun_policy=OverrunPolicy.LATE)
    b = Fn("slip", (), (SIG,), lambda k, i: {SIG: 1000.0 + ms(k)}, overrun_policy=OverrunPolicy.LATE)
    return [RateGroup("fast", 1, [seq, a], [Valve()]), RateGroup("slow", 5, [b])]


SELECT = SignalSelect(SIG, MODE, {1: "fill", 2: "slip"}, default=-0.5)


def expected(ticks: np.ndarray) -> np.ndarray:
    out = np.full(len(ticks), -0.5)
    for j, tau in enumerate(ticks):
        m = mode_at(int(tau))
        if m == 1:
            out[j] = 100.0 + tau  # same group, same release
        elif m == 2:
            k = tau // 5 - 1  # LET from the 5-tick group
            out[j] = 1000.0 + 5 * k if k >= 0 else 0.0
    return out


EXPECTED_SWITCHES = [(0, "none", "default", 0.0), (10, "default", "fill", 1.0), (30, "fill", "slip", 2.0),
                     (50, "slip", "default", 7.0)]


def _switches(run_or_result):
    sw = run_or_result.meta["signal_switches"] if hasattr(run_or_result, "meta") else run_or_result.switches
    return [(s["tick"], s["from"], s["to"], s["mode"]) for s in sw if s["signal"] == SIG]


def test_selected_signal_follows_the_mode_with_let_values_sim(tmp_path):
    res = Scheduler(SchedulerConfig(duration_s=0.08, clock="sim"), groups(), [SELECT]).run(tmp_path / "sim")
    run = load_run(res.run_dir)
    fast = run.signals["fast"]
    np.testing.assert_array_equal(fast[SIG], expected(fast.tick))
    # the driver got the selected value in the same release (its echo is one release late)
    np.testing.assert_array_equal(fast["valve.echo[A]"][1:], expected(fast.tick)[:-1])
    # the producers' own columns are recorded in their groups; the source index too
    np.testing.assert_array_equal(fast["valve.i.by_fill[A]"], 100.0 + fast.tick)
    np.testing.assert_array_equal(run.signals["slow"]["valve.i.by_slip[A]"], 1000.0 + run.signals["slow"].tick)
    src = fast["valve.i.source[1]"]
    assert set(np.unique(src)) == {-1.0, 0.0, 1.0}
    assert _switches(res) == EXPECTED_SWITCHES == _switches(run)
    assert run.meta["signals"][SIG]["select"]["producers"] == {"1": "fill", "2": "slip"}


@real_clock
def test_selected_signal_and_switches_identical_under_the_real_clock(tmp_path):
    # 2 ms tick so a loaded machine rarely delays a publication past its LET deadline; a run
    # with stale reads is repeated (up to 3 times): the equality must hold for a clean run
    cfg_sim = SchedulerConfig(duration_s=0.16, clock="sim", tick_ns=2_000_000)
    ref = load_run(Scheduler(cfg_sim, groups(2), [SELECT]).run(tmp_path / "sim").run_dir)
    for attempt in range(3):
        cfg = SchedulerConfig(duration_s=0.16, clock="real", tick_ns=2_000_000, base_priority=20,
                              start_delay_ns=50_000_000)
        res = Scheduler(cfg, groups(2), [SELECT]).run(tmp_path / f"real{attempt}")
        assert res.status == "completed"
        run = load_run(res.run_dir)
        late = sum(g.stale_reads + g.ring_underruns for g in run.stats.groups.values())
        if late == 0:
            break
    assert late == 0, f"every real-clock attempt had reads before the producer published ({late})"
    for g in ("fast", "slow"):
        np.testing.assert_array_equal(run.signals[g].tick, ref.signals[g].tick)
        for sig, vals in ref.signals[g].values.items():
            np.testing.assert_array_equal(run.signals[g][sig], vals, err_msg=f"{g} {sig}")
    assert _switches(run) == _switches(ref) == EXPECTED_SWITCHES


def test_selection_validation_names_the_problem():
    gs = groups()
    with pytest.raises(ValueError, match=r"'valve\.i\[A\]' has two producers.*declare a SignalSelect"):
        build_signal_plan(gs)
    with pytest.raises(ValueError, match="task 'nope' is not in any rate group"):
        build_signal_plan(gs, selects=[SignalSelect(SIG, MODE, {1: "fill", 2: "nope"}, 0.0)])
    with pytest.raises(ValueError, match="produced by task 'slip'.*does not name"):
        build_signal_plan(gs, selects=[SignalSelect(SIG, MODE, {1: "fill"}, 0.0)])
    with pytest.raises(ValueError, match="task 'seq' does not output it"):
        build_signal_plan(gs, selects=[SignalSelect(SIG, MODE, {1: "fill", 2: "slip", 3: "seq"}, 0.0)])
    with pytest.raises(ValueError, match=r"'nomode\[1\]' consumed by select.*has no producer"):
        build_signal_plan(gs, selects=[SignalSelect(SIG, "nomode[1]", {1: "fill", 2: "slip"}, 0.0)])
    with pytest.raises(ValueError, match="unknown rate group 'mid'"):
        build_signal_plan(gs, selects=[SignalSelect(SIG, MODE, {1: "fill", 2: "slip"}, 0.0, group="mid")])
    echo = Fn("echo_t", (), ("valve.echo[A]",), lambda k, i: {"valve.echo[A]": 0.0})
    with pytest.raises(ValueError, match="sensor of driver 'valve'"):
        build_signal_plan([*gs, RateGroup("other", 2, [echo])],
                          selects=[SignalSelect("valve.echo[A]", MODE, {1: "echo_t"}, 0.0)])
    with pytest.raises(ValueError, match="default must be a finite number"):
        SignalSelect(SIG, MODE, {1: "fill"}, float("nan"))
    with pytest.raises(ValueError, match="mode values must be integers"):
        SignalSelect(SIG, MODE, {1.5: "fill"}, 0.0)
    with pytest.raises(ValueError, match="its own mode signal"):
        SignalSelect(SIG, SIG, {1: "fill"}, 0.0)


# -- scenario level ([[select]]) -------------------------------------------------------------

SCENARIO = """
[scenario]
name = "select-demo"
duration_s = 0.1
clock = "sim"

[[plant]]
name = "msd"
model = "msd_discrete"
period_ms = 10.0
held_inputs = { "msd.n[mm]" = 0.0 }

[[task]]
name = "phase"
type = "profile"
period_ms = 10.0
output = "msd.mode[1]"
times_s = [0.0, 0.03, 0.06]
values = [1.0, 2.0, 0.0]

[[task]]
name = "push"
type = "profile"
period_ms = 10.0
output = "msd.u[N]"
times_s = [0.0]
values = [0.3]

[[task]]
name = "pull"
type = "profile"
period_ms = 20.0
output = "msd.u[N]"
times_s = [0.0]
values = [-0.2]

[[select]]
signal = "msd.u[N]"
mode = "msd.mode[1]"
default = 0.0
producers = [{ mode = 1, task = "push" }, { mode = 2, task = "pull" }]
"""


def test_scenario_select_runs_and_records_every_switch(tmp_path):
    from rtctl.rig.run import run_scenario
    from rtctl.rig.scenario import parse_scenario
    import tomllib

    scen = parse_scenario(tomllib.loads(SCENARIO), "select.toml")
    run = run_scenario(scen, run_dir=tmp_path / "run")
    data = load_run(run.result.run_dir)
    t, u = data.signal("msd.u[N]")
    k = np.round(t * 1000).astype(int)
    # the plant's 10 ms group selects; pull (20 ms) reaches it by LET from tick 20 on
    want = np.where(k < 30, 0.3, np.where(k < 60, -0.2, 0.0))
    np.testing.assert_array_equal(u, want)
    assert [(s["tick"], s["to"]) for s in data.meta["signal_switches"]] == [(0, "push"), (30, "pull"), (60, "default")]


def test_scenario_errors_name_the_file_and_key():
    from rtctl.errors import ConfigError
    from rtctl.rig.scenario import parse_scenario
    import tomllib

    no_select = SCENARIO[: SCENARIO.index("[[select]]")]
    with pytest.raises(ConfigError, match=r"select\.toml.*produced twice.*declare a \[\[select\]\]"):
        parse_scenario(tomllib.loads(no_select), "select.toml")
    bad = SCENARIO.replace('task = "pull"', 'task = "pul"')
    with pytest.raises(ConfigError, match=r"select\[0\]\.producers\[1\]\.task.*'pul' is not defined|not among its producers"):
        parse_scenario(tomllib.loads(bad), "select.toml")
    bad = SCENARIO.replace('mode = "msd.mode[1]"', 'mode = "msd.phase[1]"')
    with pytest.raises(ConfigError, match=r"msd\.phase\[1\].*nothing produces it"):
        parse_scenario(tomllib.loads(bad), "select.toml")
    bad = SCENARIO.replace("{ mode = 2,", "{ mode = 1,")
    with pytest.raises(ConfigError, match=r"select\[0\].*unique"):
        parse_scenario(tomllib.loads(bad), "select.toml")
