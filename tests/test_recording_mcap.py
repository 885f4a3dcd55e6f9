"""run.mcap: written while the run goes, read back exactly, valid after Ctrl-C / SIGTERM / crash / SIGKILL.

The file is read with the mcap library's own indexed reader (``make_reader``: summary, chunk
indexes, CRCs) and compared value by value with the run directory (npz), which the
scheduler writes from the same logs by a different path.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rtctl.rig.run import run_scenario
from rtctl.runtime.mcap_reader import load_recording
from rtctl.runtime.recorder import load_run
from rtctl.runtime.scheduler import GroupError, RateGroup, Scheduler, SchedulerConfig
from rtctl.runtime.timing import ReleaseStatus
from rtctl.rig.scenario import default_scenario_path, parse_scenario
from rtctl.signals import parse_signal
from rtctl.tasks import FaultAction, FaultCode, OverrunPolicy, Task, decode_fault

ROOT = Path(__file__).resolve().parent.parent
real_clock = pytest.mark.filterwarnings("ignore::rtctl.platform.rt_os.RtOsWarning")


def _faulty_scenario(duration_s: float = 10.0):
    data = tomllib.loads(default_scenario_path().read_text())
    data["scenario"]["duration_s"] = duration_s
    data["plant"][0]["sensor_faults"] = [
        {"signal": "msd.y[mm]", "t_s": 3.0, "duration_s": 0.05},  # NaN for 5 samples
        {"signal": "msd.y[mm]", "t_s": 6.0, "duration_s": 0.02, "value": 500.0},  # out of range
        {"signal": "msd.y[mm]", "t_s": 7.0, "duration_s": 0.01, "value": math.inf},
    ]
    return parse_scenario(data, "inline-with-faults.toml")


def _indexed_messages(path: Path) -> dict[str, list[dict]]:
    """Every message by topic, read with mcap's indexed reader (CRCs checked)."""
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None and summary.chunk_indexes
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            out.setdefault(channel.topic, []).append(json.loads(message.data))
        stats = summary.statistics
        by_topic = {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()}
        assert by_topic == {k: len(v) for k, v in out.items()}
        assert stats.message_count == sum(by_topic.values())
    return out


def _value(msg: dict, sig: str) -> float:
    v = msg[sig]
    return {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}[msg["nonfinite"][sig]] if v is None else v


def test_mcap_holds_exactly_the_logged_values_timing_faults_and_units(tmp_path):
    run = run_scenario(_faulty_scenario(), clock="sim", run_dir=tmp_path / "run")
    d = load_run(run.result.run_dir)
    path = tmp_path / "run" / "run.mcap"
    msgs = _indexed_messages(path)
    assert set(msgs) >= {"/signals/g10ms", "/timing/g10ms", "/events/fault", "/events/mode"}

    # signals: every row, every value, bit for bit (NaN/inf included)
    sig = d.signals["g10ms"]
    rows = sorted(msgs["/signals/g10ms"], key=lambda m: m["tick"])
    assert [m["tick"] for m in rows] == sig.tick.tolist()
    assert [m["t_s"] for m in rows] == sig.t_s.tolist()
    for name, col in sig.values.items():
        got = np.array([_value(m, name) for m in rows])
        np.testing.assert_array_equal(got, col, err_msg=name)
    y = sig["msd.y[mm]"]
    assert np.isnan(y).sum() == 5 and np.isinf(y).sum() == 1  # the faults are in the file as such

    # timing: every release record equals timing_raw.npz
    raw = d.raw["g10ms"]
    tim = sorted(msgs["/timing/g10ms"], key=lambda m: m["tick"])
    assert [m["start_ns"] for m in tim] == raw.start_ns.tolist()
    assert [m["end_ns"] for m in tim] == raw.end_ns.tolist()
    assert [m["deadline_ns"] - m["release_ns"] for m in tim] == [raw.deadline_ns] * len(raw)
    for j, task in enumerate(raw.tasks):
        assert [m["tasks"][task]["start_ns"] for m in tim] == raw.task_start_ns[:, j].tolist()
        assert [m["tasks"][task]["end_ns"] for m in tim] == raw.task_end_ns[:, j].tolist()
        assert [m["tasks"][task]["status"] for m in tim] == ["ran"] * len(raw)
        assert [m["tasks"][task]["exec_ns"] for m in tim] == (raw.task_end_ns[:, j] - raw.task_start_ns[:, j]).tolist()

    # faults: one event per faulty release, at the releases where the sensor was bad
    faults = msgs["/events/fault"]
    bad_t = sig.t_s[~np.isfinite(y) | (np.abs(y) > 10)].tolist()
    assert [e["t_s"] for e in faults] == bad_t
    assert [e["fault"] for e in faults] == ["nan_input"] * 5 + ["out_of_range"] * 2 + ["nan_input"]
    assert {e["action"] for e in faults} == {"held"} and {e["task"] for e in faults} == {"epsac"}
    j = raw.tasks.index("epsac")
    codes = [decode_fault(v) for v in raw.task_fault[:, j] if v]
    assert codes == [(FaultCode.NAN_INPUT, FaultAction.HELD)] * 5 + [(FaultCode.OUT_OF_RANGE, FaultAction.HELD)] * 2 + [
        (FaultCode.NAN_INPUT, FaultAction.HELD)
    ]

    # units and metadata
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        ch = next(c for c in summary.channels.values() if c.topic == "/signals/g10ms")
        schema = json.loads(summary.schemas[ch.schema_id].data)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    for name in sig.values:
        assert ch.metadata[name] == parse_signal(name).unit
        assert schema["properties"][name]["description"].startswith(f"unit: {parse_signal(name).unit};")
    assert set(meta) >= {"rtctl.rig.run", "rtctl.signals", "rtctl.metadata", "rtctl.epoch", "rtctl.final"}
    assert json.loads(meta["rtctl.final"]["status"]) == "completed"
    assert json.loads(meta["rtctl.metadata"]["scenario"])["name"] == "msd-epsac"
    scen_meta = json.loads(meta["rtctl.metadata"]["scenario"])
    assert scen_meta["toml"] is None  # an inline scenario has no file text; its parsed config is there
    epsac = next(t for t in scen_meta["config"]["tasks"] if t["name"] == "epsac")
    assert epsac["model"]["A"] == [1.0, -1.902, 0.9264] and epsac["horizons"]["N2"] == 8
    assert json.loads(meta["rtctl.signals"]["msd.u[N]"])["producer"] == "epsac"

    # rtctl's own reader gives the same arrays
    rec = load_recording(path)
    assert rec.complete and rec.status == "completed"
    for name, col in sig.values.items():
        np.testing.assert_array_equal(rec.signals["g10ms"].values[name], col)
    np.testing.assert_array_equal(rec.timing["g10ms"].task_fault, raw.task_fault)
    np.testing.assert_array_equal(rec.timing["g10ms"].task_start_ns, raw.task_start_ns)


class Phases(Task):
    """phase = (k // 7) % 3 (a mode output); burns 3 ms on releases k % 25 == 24 (> the 1 ms deadline).

    Test-only: reads the clock to burn time. ``diag.k[1]`` is the context output.
    """

    def __init__(self):
        super().__init__("phases", (), ("p.phase[1]", "p.k[1]", "p.aux[V]"), mode_outputs=("p.phase[1]",),
                         context_outputs=("p.k[1]", "p.phase[1]"))
        self.k = -1

    def step(self, t, inputs):
        self.k += 1
        if self.k % 25 == 24:
            end = time.perf_counter() + 0.003
            while time.perf_counter() < end:
                pass
        return {"p.phase[1]": float((self.k // 7) % 3), "p.k[1]": float(self.k), "p.aux[V]": 0.5 * self.k}


def test_mode_switches_and_overrun_context_are_recorded_at_their_releases(tmp_path):
    cfg = SchedulerConfig(duration_s=0.2, clock="sim", record_interval_s=0.013)  # drains cut the run in many batches
    res = Scheduler(cfg, [RateGroup("g", 1, [Phases()])]).run(tmp_path / "run")
    rec = load_recording(tmp_path / "run" / "run.mcap")
    d = load_run(res.run_dir)
    k = d.signals["g"]["p.k[1]"]
    phase = d.signals["g"]["p.phase[1]"]
    assert rec.chunks >= 10
    modes = rec.events["mode"]
    switch_rows = [0] + [i for i in range(1, len(phase)) if phase[i] != phase[i - 1]]
    assert [e["tick"] for e in modes] == switch_rows
    assert [e["to"] for e in modes] == [int(phase[i]) for i in switch_rows]
    assert [e["from"] for e in modes] == [None] + [int(phase[i - 1]) for i in switch_rows[1:]]
    assert all(isinstance(e["to"], int) for e in modes)

    # every release whose response exceeded the 1 ms deadline has an overrun event with its context
    raw = d.raw["g"]
    resp = raw.task_end_ns[:, 0] - raw.tick * raw.tick_ns
    missed = np.flatnonzero(resp > raw.deadline_ns)
    assert set((np.arange(200) % 25 == 24).nonzero()[0]) <= set(missed.tolist())  # the burns did miss
    over = [e for e in rec.events["overrun"] if e["task"] is not None]
    assert [e["tick"] for e in over] == missed.tolist()
    # a release whose publication (after the task) ran late on a loaded machine is a group event
    g_resp = raw.end_ns - raw.tick * raw.tick_ns
    g_only = np.flatnonzero((g_resp > raw.deadline_ns) & ~(resp > raw.deadline_ns))
    assert [e["tick"] for e in rec.events["overrun"] if e["task"] is None] == g_only.tolist()
    for e in over:
        i = e["tick"]
        assert e["task"] == "phases" and e["deadline_miss"] and e["response_ns"] == int(resp[i])
        assert e["context"] == {"p.k[1]": float(k[i]), "p.phase[1]": float(phase[i])}
    assert d.meta["recording"]["events"]["overrun"] == len(over) + len(g_only)


@real_clock
def test_skip_policy_actions_are_recorded_as_group_skips(tmp_path):
    class Burn(Task):
        def __init__(self):
            super().__init__("burn", (), ("b.y[1]",), overrun_policy=OverrunPolicy.SKIP)
            self.k = 0

        def step(self, t, inputs):
            self.k += 1
            if self.k % 4 == 0:
                end = time.perf_counter() + 0.012
                while time.perf_counter() < end:
                    pass
            return {"b.y[1]": float(self.k)}

    cfg = SchedulerConfig(duration_s=0.4, clock="real", start_delay_ns=50_000_000, base_priority=20, cpu_affinity=None)
    res = Scheduler(cfg, [RateGroup("g", 5, [Burn()])]).run(tmp_path / "run")
    rec = load_recording(tmp_path / "run" / "run.mcap")
    skips = [e for e in rec.events["policy"] if e["action"] == "group_skipped"]
    assert res.stats.groups["g"].skipped > 0
    assert sum(e["releases"] for e in skips) == res.stats.groups["g"].skipped
    tim = rec.timing["g"]
    assert int(tim.skipped_before.sum()) == res.stats.groups["g"].skipped
    # each overrun (end after the next release) is in the overrun events
    over_ticks = {e["tick"] for e in rec.events["overrun"] if e["overrun"]}
    raw = load_run(res.run_dir).raw["g"]
    assert over_ticks == set(raw.tick[raw.end_ns > raw.tick * raw.tick_ns + raw.period_ns].tolist())


def _rtctl(*args, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "rtctl", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, **kw)


def _wait_for_chunks(path: Path, n: int, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise AssertionError(f"run ended early: {proc.stderr.read().decode()[-2000:]}")
        if path.is_file() and path.stat().st_size > 0:
            try:
                if load_recording(path).chunks >= n:
                    return
            except ValueError:
                pass
        time.sleep(0.2)
    raise AssertionError(f"waited {timeout_s:g} s for {n} complete chunks in {path} (a running sim run drains every 0.5 s of run time)")


def _recorded_end_s(path: Path) -> float | None:
    """How far the recording has got, in the run's own time (None while nothing is readable)."""
    try:
        return load_recording(path).end_s
    except (ValueError, OSError):
        return None


def _stop_with(proc: subprocess.Popen, sig: int, mcap: Path, timeout_s: float = 120.0) -> bytes:
    """Stop a running ``rtctl run`` with ``sig``; its stderr.

    One signal, then wait for the exit. OSQP (the EPSAC task's solver) replaces Python's SIGINT
    handler during each solve, so a Ctrl-C that lands at the end of a solve can be lost (see
    rtctl/control/qp.py); a user presses it again, and so does this test, but only once the
    recording shows the run went on (more than two drains of run time recorded after the
    signal): a second Ctrl-C while the run writes what it recorded would cut that short.
    Under load, writing takes many seconds, so the wait is for the exit, not a fixed time.
    """
    name = signal.Signals(sig).name
    went_on = 2 * 0.5  # s of run time: two drains (record_interval_s)
    t_end = time.monotonic() + timeout_s
    sent = 0
    while True:
        proc.send_signal(sig)
        sent += 1
        at_send = _recorded_end_s(mcap)
        while True:
            try:
                return proc.communicate(timeout=1.0)[1]
            except subprocess.TimeoutExpired:
                pass
            if time.monotonic() > t_end:
                raise AssertionError(f"the run did not exit within {timeout_s:g} s of the first {name} ({sent} sent); "
                                     f"recorded up to t = {_recorded_end_s(mcap)} s")
            now = _recorded_end_s(mcap)
            if at_send is not None and now is not None and now > at_send + went_on:
                break  # it kept running: the signal was not taken
        assert sig == signal.SIGINT, f"the run went on after {name} (recorded t = {at_send} s -> {now} s)"
        assert sent < 15, f"{sent} Ctrl-C did not stop the run (recorded t = {now} s)"


def _long_sim_scenario(tmp_path: Path) -> Path:
    text = default_scenario_path().read_text().replace("duration_s = 10.0", "duration_s = 3600.0")
    p = tmp_path / "long.toml"
    p.write_text(text)
    return p


def test_sigkill_leaves_an_mcap_whose_completed_chunks_replay_reads(tmp_path):
    scen = _long_sim_scenario(tmp_path)
    out = tmp_path / "killed"
    proc = _rtctl("run", str(scen), "--clock", "sim", "--out", str(out), "-q")
    try:
        _wait_for_chunks(out / "run.mcap", 4, proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert json.loads((out / "run.json").read_text())["status"] == "running"  # the supervisor never finished
    rec = load_recording(out / "run.mcap")
    assert not rec.complete and rec.chunks >= 4 and rec.status == "cut short"
    n = len(rec.signals["g10ms"].tick)
    np.testing.assert_array_equal(rec.signals["g10ms"].tick, 10 * np.arange(n))  # no hole, no half row
    assert len(rec.timing["g10ms"]) == n
    # the simulated run is deterministic: the same scenario, run for as long, gives the same values
    ref_scen = parse_scenario(tomllib.loads(scen.read_text()), str(scen))
    ref = run_scenario(ref_scen, clock="sim", duration_s=n / 100, run_dir=tmp_path / "ref")
    refd = load_run(ref.result.run_dir)
    for name, col in refd.signals["g10ms"].values.items():
        np.testing.assert_array_equal(rec.signals["g10ms"].values[name], col, err_msg=name)
    # and rtctl replay reads it (warning on stderr, exit 0)
    rrd = tmp_path / "killed.rrd"
    p = _rtctl("replay", str(out / "run.mcap"), "--rerun-save", str(rrd))
    _, err = p.communicate(timeout=120)
    assert p.returncode == 0, err.decode()
    assert "cut short" in err.decode() and rrd.is_file() and rrd.stat().st_size > 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_ctrl_c_finish_the_mcap(tmp_path, sig):
    """A run stopped by SIGTERM or Ctrl-C has a complete run.mcap (summary, footer) equal to its npz."""
    scen = _long_sim_scenario(tmp_path)
    out = tmp_path / "stopped"
    proc = _rtctl("run", str(scen), "--clock", "sim", "--out", str(out), "-q")
    try:
        _wait_for_chunks(out / "run.mcap", 3, proc)
        err = _stop_with(proc, sig, out / "run.mcap")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, err.decode()[-2000:]  # "interrupted" is not "completed"
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "interrupted"
    rec = load_recording(out / "run.mcap")
    assert rec.complete and rec.status == "interrupted"
    d = load_run(out)
    for name, col in d.signals["g10ms"].values.items():  # everything up to the stop, in both
        np.testing.assert_array_equal(rec.signals["g10ms"].values[name], col)
    _indexed_messages(out / "run.mcap")  # the summary section is there and consistent


@real_clock
def test_crashed_group_process_leaves_a_complete_mcap(tmp_path):
    class Crash(Task):
        def __init__(self):
            super().__init__("crash", (), ("c.y[1]",))
            self.k = 0

        def step(self, t, inputs):
            self.k += 1
            if self.k == 30:
                os._exit(3)
            return {"c.y[1]": float(self.k)}

    class Count(Task):
        def __init__(self):
            super().__init__("count", (), ("f.y[1]",))
            self.k = 0

        def step(self, t, inputs):
            self.k += 1
            return {"f.y[1]": float(self.k)}

    cfg = SchedulerConfig(duration_s=2.0, clock="real", start_delay_ns=50_000_000, base_priority=20)
    with pytest.raises(GroupError) as ei:
        Scheduler(cfg, [RateGroup("fast", 1, [Count()]), RateGroup("crashy", 10, [Crash()])]).run(tmp_path / "run")
    rec = load_recording(tmp_path / "run" / "run.mcap")
    assert rec.complete and rec.status == "failed"
    assert "crashy" in rec.metadata["rtctl.final"]["errors"]
    d = load_run(ei.value.result.run_dir)
    for g in ("fast", "crashy"):
        np.testing.assert_array_equal(rec.signals[g].tick, d.signals[g].tick)
    assert len(rec.signals["crashy"].tick) == 29


def test_recording_can_be_switched_off(tmp_path):
    cfg = SchedulerConfig(duration_s=0.05, clock="sim", record_mcap=False)
    res = Scheduler(cfg, [RateGroup("g", 1, [Phases()])]).run(tmp_path / "run")
    assert not (tmp_path / "run" / "run.mcap").exists() and res.status == "completed"
    assert load_run(res.run_dir).meta["recording"]["mcap"] is None


class TableTask(Task):
    """An explicit table in the loop: u from the table, its region and certified-set membership
    as outputs (region: overrun context; certified: a mode, so leaving the set is an event)."""

    def __init__(self, path: Path):
        super().__init__("fill", ("p.y[bar]",), ("fill.i[A]", "fill.region[1]", "fill.certified[1]"),
                         mode_outputs=("fill.certified[1]",), context_outputs=("fill.region[1]",))
        self.path = path
        self.table = None

    def recording_metadata(self):
        from rtctl.control.explicit.table import ExplicitTable
        from rtctl.runtime.mcap_writer import table_metadata

        return {"tables": {"fill": table_metadata(ExplicitTable.load(self.path), str(self.path))}}

    def configure(self):
        from rtctl.control.explicit.table import ExplicitTable

        self.table = ExplicitTable.load(self.path)

    def step(self, t, inputs):
        r = self.table.evaluate(np.array([inputs["p.y[bar]"]]))
        return {"fill.i[A]": float(r.u[0]), "fill.region[1]": float(r.region), "fill.certified[1]": float(r.inside_certified)}


class Ramp(Task):
    def __init__(self):
        super().__init__("ramp", (), ("p.y[bar]",))

    def step(self, t, inputs):
        return {"p.y[bar]": -2.0 + 20.0 * t}  # crosses the certified set [-1, 1] at t = 0.05 and 0.15 s


def test_table_certificate_and_certified_set_switches_are_recorded(tmp_path):
    from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons
    from rtctl.control.explicit.build import build_table
    from rtctl.control.explicit.table import ExplicitTable
    from rtctl.control.models.iomodel import IOModel
    from rtctl.geometry.polytope import Polytope

    model = IOModel(A=[1, -0.9], B=[0, 0.5], delay=0, Ts_s=0.001, u_unit="A", y_unit="bar")
    cfg = EPSACConfig(horizons=Horizons(1, 3, 1), penalty="u", lam=0.1, constraints=Constraints(u_min=0, u_max=0.8))
    table = build_table(model, cfg, Polytope.box([-5], [5]), setpoint=1.0)
    table = table.with_certificate("persistent", True, "test: certified on |y| <= 1", [Polytope.box([-1], [1])])
    path = tmp_path / "fill.table"
    table.save(path)
    saved = ExplicitTable.load(path)
    res = Scheduler(SchedulerConfig(duration_s=0.2, clock="sim"), [RateGroup("g1ms", 1, [Ramp(), TableTask(path)])]).run(tmp_path / "run")
    rec = load_recording(res.run_dir / "run.mcap")
    tab = rec.metadata["rtctl.metadata"]["tasks"]["fill"]["tables"]["fill"]
    assert tab["file"] == str(path) and tab["content_sha256"] == saved.content_sha256
    assert tab["metadata"]["certificate"]["kind"] == "persistent" and tab["metadata"]["certificate"]["certified"]
    assert tab["metadata"]["horizons"] == saved.metadata["horizons"]
    cert = load_run(res.run_dir).signals["g1ms"]["fill.certified[1]"]
    switches = [(e["tick"], e["from"], e["to"]) for e in rec.events["mode"]]
    expect = [(0, None, int(cert[0]))] + [(i, int(cert[i - 1]), int(cert[i])) for i in range(1, len(cert)) if cert[i] != cert[i - 1]]
    assert switches == expect and [s[2] for s in switches] == [0, 1, 0]  # outside, inside, outside again


def test_driver_mode_outputs_are_recorded_and_validated(tmp_path):
    from rtctl.runtime.driver import Driver

    class Bus(Driver):
        mode_outputs = ("bus.ok[1]",)

        def __init__(self):
            super().__init__("bus", ("bus.ok[1]",), ())
            self.k = 0

        def read(self, t):
            self.k += 1
            return {"bus.ok[1]": 0.0 if 40 <= self.k < 60 else 1.0}  # the bus is lost for 20 releases

        def write(self, t, commands):
            pass

    res = Scheduler(SchedulerConfig(duration_s=0.1, clock="sim"), [RateGroup("g", 1, (), [Bus()])]).run(tmp_path / "run")
    modes = load_recording(res.run_dir / "run.mcap").events["mode"]
    assert [(e["tick"], e["from"], e["to"], e["producer"]) for e in modes] == [(0, None, 1, "bus"), (39, 1, 0, "bus"), (59, 0, 1, "bus")]

    class BadBus(Bus):
        mode_outputs = ("bus.up[1]",)

    with pytest.raises(ValueError, match="driver 'bus': mode_outputs names 'bus.up\\[1\\]', which is not one of its sensors"):
        Scheduler(SchedulerConfig(duration_s=0.1, clock="sim"), [RateGroup("g", 1, (), [BadBus()])])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_a_drain_is_delivered_after_it(sig):
    from rtctl.runtime.interrupts import signals_deferred as _signals_held

    def interrupt(signum, frame):
        raise KeyboardInterrupt(signum)

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        done = []
        with pytest.raises(KeyboardInterrupt):
            with _signals_held() as noted:
                os.kill(os.getpid(), sig)
                # the kernel may hand the signal to another thread of this process, whose C handler
                # runs when that thread is scheduled (late on a loaded machine): wait until the
                # held-back handler has noted it, then finish the "drain"
                deadline = time.monotonic() + 60.0
                while not noted and time.monotonic() < deadline:
                    time.sleep(0.001)
                assert noted == [sig], f"signal {sig} sent to this process was not noted within 60 s"
                done.append("drain finished")
        assert done == ["drain finished"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler and signal.getsignal(signal.SIGTERM) is interrupt
    finally:
        signal.signal(signal.SIGTERM, old)


def test_a_ctrl_c_that_osqp_catches_is_raised_again():
    """OSQP swallows a SIGINT that arrives during its iterations (status "interrupted"); the
    backend raises it again, so a Ctrl-C stops a loop of solves instead of failing one QP.

    The SIGINT is sent while a solve is under way (an event set around OSQP's solve), and the
    attempt repeats until OSQP itself reported the interrupt at least once: a signal that
    lands between two solves is raised by Python directly and does not test the re-raise."""
    import threading

    import osqp

    from rtctl.control.qp import OSQPBackend

    class Spy:  # OSQP's solver object, with "a solve is running" and the statuses it returned
        def __init__(self, solver):
            self._solver, self.running, self.statuses = solver, threading.Event(), []

        def solve(self, *args, **kw):
            self.running.set()
            try:
                res = self._solver.solve(*args, **kw)
            finally:
                self.running.clear()
            self.statuses.append(res.info.status_val)
            return res

        def __getattr__(self, name):
            return getattr(self._solver, name)

    rng = np.random.default_rng(0)
    n = 80
    R = rng.standard_normal((n, n))
    H = R @ R.T + np.eye(n)
    M = rng.standard_normal((2 * n, n))
    N = np.ones(2 * n)
    caught_by_osqp = 0
    for attempt in range(20):
        qp = OSQPBackend(eps=1e-10, polish=False)
        qp.solve(H, rng.standard_normal(n), M, N)  # set up (slow under load) before any signal
        spy = qp._solver = Spy(qp._solver)
        sent = []

        def ctrl_c():
            if spy.running.wait(60.0):
                sent.append(time.monotonic())
                os.kill(os.getpid(), signal.SIGINT)

        sender = threading.Thread(target=ctrl_c)
        sender.start()
        try:
            with pytest.raises(KeyboardInterrupt):
                t_end = time.monotonic() + 60.0
                while time.monotonic() < t_end:
                    qp.solve(H, rng.standard_normal(n), M, N)
                raise AssertionError(f"no KeyboardInterrupt within 60 s of the loop's start (SIGINT sent: {bool(sent)})")
        finally:
            sender.join()
        assert sent, "no solve was seen running within 60 s"
        if spy.statuses and spy.statuses[-1] == osqp.SolverStatus.OSQP_SIGINT:
            caught_by_osqp += 1
            break
    assert caught_by_osqp, "in 20 attempts OSQP never caught the SIGINT: the re-raise was not exercised"
