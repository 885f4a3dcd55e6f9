"""rerun: .rrd saved headless (live sink and replay) read back with rerun's own reader; the blueprint.

rerun's reader (``rerun.chunk.RrdReader``) is the check: entities, sample counts, values and
the blueprint's view names come from the file as rerun decodes it. The rerun work runs in a
fresh (spawned) process, so the test process never loads rerun-sdk: real-clock tests fork rate
groups from it, and a child that inherits the SDK mlocks all of it (seconds per group).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.rig.run import run_scenario  # noqa: E402
from rtctl.runtime.mcap_reader import load_recording  # noqa: E402
from rtctl.runtime.recorder import load_run  # noqa: E402
from rtctl.runtime.scheduler import RateGroup, Scheduler, SchedulerConfig  # noqa: E402
from rtctl.rig.scenario import default_scenario_path, load_scenario  # noqa: E402
from rtctl.tasks import Task  # noqa: E402
from rtctl.viz.layout import signal_views  # noqa: E402
from rtctl.viz.rerun_view import RerunSink, replay, signal_entity, timing_entity  # noqa: E402
from rtctl.runtime.driver import Driver  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _fresh(fn, *args):
    """``fn(*args)`` in a spawned interpreter (see the module docstring)."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


def _rrd_contents(path: Path) -> tuple[dict[str, np.ndarray], dict[str, int], set[str]]:
    """(values per scalar entity in time order, non-static row count per entity, blueprint view names)."""
    from rerun.chunk import RrdReader  # rerun-sdk is a declared dependency

    r = RrdReader(path)
    vals: dict[str, list] = {}
    times: dict[str, list] = {}
    rows: dict[str, int] = {}
    for c in r.stream().to_chunks():
        if c.is_static:
            continue
        rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
        b = c.to_record_batch()
        if "Scalars:scalars" in b.schema.names:
            vals.setdefault(c.entity_path, []).extend(v[0] for v in b.column("Scalars:scalars").to_pylist())
            times.setdefault(c.entity_path, []).extend(b.column("time").cast("int64").to_pylist())
    out = {}
    for e, v in vals.items():
        order = np.argsort(np.array(times[e]), kind="stable")
        out[e] = np.array(v, dtype=float)[order]
    names: set[str] = set()
    for bp in r.blueprints():
        for c in r.stream(store=bp).to_chunks():
            b = c.to_record_batch()
            for n in b.schema.names:
                if n.endswith(":name") or "display_name" in n.lower() or n.endswith("Name"):
                    for x in b.column(n).to_pylist():
                        names.update(x if isinstance(x, list) else [x])
    return out, rows, {str(n) for n in names if n is not None}


def _live_and_replay(tmp: str):
    tmp_path = Path(tmp)
    live = tmp_path / "live.rrd"
    run_scenario(load_scenario(default_scenario_path()), clock="sim", duration_s=3.0, run_dir=tmp_path / "run",
                 sinks=[RerunSink(save=live, recording_name="t")])
    replayed = tmp_path / "replay.rrd"
    replay(load_recording(tmp_path / "run" / "run.mcap"), save=replayed)
    return {"live": _rrd_contents(live), "replay": _rrd_contents(replayed),
            "signal_entity": {s: signal_entity(s) for s in load_run(tmp_path / "run").signals["g10ms"].values},
            "timing_entity": {f"g10ms/{t}/{q}": timing_entity(f"g10ms/{t}/{q}") for t in ("setpoint", "disturbance", "epsac")
                              for q in ("exec_us", "misses")}}


def test_live_rrd_and_replay_rrd_hold_every_sample_of_every_signal_and_the_blueprint(tmp_path):
    got = _fresh(_live_and_replay, str(tmp_path))
    d = load_run(tmp_path / "run")
    sig = d.signals["g10ms"]
    raw = d.raw["g10ms"]
    for path in ("live", "replay"):
        vals, rows, views = got[path]
        for name, col in sig.values.items():
            e = got["signal_entity"][name]
            assert rows[e] == 300, (path, name)
            np.testing.assert_array_equal(vals[e], col, err_msg=f"{path} {name}")
        for j, task in enumerate(raw.tasks):
            ex = vals[got["timing_entity"][f"g10ms/{task}/exec_us"]]
            np.testing.assert_allclose(ex, (raw.task_end_ns[:, j] - raw.task_start_ns[:, j]) / 1e3, rtol=0, atol=1e-9)
            assert rows[got["timing_entity"][f"g10ms/{task}/misses"]] == 300
        assert rows["/events/mode"] == 1  # epsac.status starts at 0 and never changes here
        assert {"msd", "epsac", "timing", "msd [mm]: y, w, n", "msd [N]: u", "epsac modes: status",
                "g10ms: execution time [us]", "g10ms: release jitter [us]"} <= views, views


class ShaftSpeeds(Driver):
    """A stand-in bench driver producing the clutch sensor names of SIGNALS.md (w_in constant,
    w_out ramping up to it) and consuming the valve current, to exercise the data-driven clutch view."""

    def __init__(self):
        super().__init__("clutch", ("clutch.w_in[rpm]", "clutch.w_out[rpm]", "clutch.p[bar]"), ("clutch.i_cmd[A]",))
        self.k = 0

    def read(self, t):
        return {"clutch.w_in[rpm]": 1500.0, "clutch.w_out[rpm]": min(1500.0, 10.0 * self.k), "clutch.p[bar]": 0.1 * self.k}

    def write(self, t, commands):
        self.k += 1


class Fill(Task):
    def __init__(self):
        super().__init__("fill", ("clutch.p[bar]",), ("clutch.i_cmd[A]", "fill.p_ref[bar]", "clutch.phase[1]"),
                         mode_outputs=("clutch.phase[1]",))

    def step(self, t, inputs):
        return {"clutch.i_cmd[A]": 0.3, "fill.p_ref[bar]": 2.0, "clutch.phase[1]": 0.0 if t < 0.1 else 1.0}


def _clutch_view(tmp: str):
    tmp_path = Path(tmp)
    out = tmp_path / "clutch.rrd"
    cfg = SchedulerConfig(duration_s=0.2, clock="sim")
    Scheduler(cfg, [RateGroup("g1ms", 1, [Fill()], [ShaftSpeeds()])]).run(tmp_path / "run", sinks=[RerunSink(save=out)])
    return _rrd_contents(out), signal_entity("clutch.slip[1]")


def test_clutch_view_is_built_from_signal_names_with_derived_slip(tmp_path):
    (vals, rows, views), slip_entity = _fresh(_clutch_view, str(tmp_path))
    slip = vals[slip_entity]
    w_out = np.minimum(1500.0, 10.0 * np.arange(200))
    np.testing.assert_allclose(slip, (1500.0 - w_out) / 1500.0, rtol=0, atol=1e-15)
    assert {"clutch", "clutch [bar]: p, fill.p_ref", "clutch [rpm]: w_in, w_out", "clutch [A]: i_cmd",
            "clutch [1]: slip", "clutch modes: phase"} <= views, views
    assert rows["/events/mode"] == 2  # initial phase and the switch at t = 0.1 s


def test_layout_with_the_contract_names_of_clutch_and_hydrostat():
    sigs = ["clutch.p[bar]", "clutch.w_in[rpm]", "clutch.w_out[rpm]", "clutch.torque[Nm]", "clutch.i_cmd[A]",
            "clutch.x_piston_true[mm]", "fill.p_ref[bar]", "slip.slip_ref[1]", "clutch.phase[1]",
            "hydro.w1[rpm]", "hydro.w2[rpm]", "hydro.w1_sp[rpm]", "hydro.w2_sp[rpm]", "hydro.pump_true[rpm]",
            "hydro.stroke1[%]", "hydro.stroke2[%]",
            "hydro.p_hp[bar]", "hydro.p_lp[bar]", "msd.y[mm]"]
    views = signal_views(sigs, modes={"clutch.phase[1]"})
    assert [v.title for v in views][:2] == ["clutch", "hydrostat"]
    panels = {p.title.split(":")[0]: p.signals for v in views for p in v.panels if p.signals[0] != "hydro.pump_true[rpm]"}
    assert panels["clutch [bar]"] == ("clutch.p[bar]", "fill.p_ref[bar]")  # pressure vs reference
    assert panels["clutch [1]"] == ("clutch.slip[1]", "slip.slip_ref[1]")  # derived slip vs reference
    assert panels["clutch modes"] == ("clutch.phase[1]",)
    assert panels["clutch [A]"] == ("clutch.i_cmd[A]",) and panels["clutch [Nm]"] == ("clutch.torque[Nm]",)
    # speeds vs set-points together; the pump speed (no set-point) in a panel of its own
    assert panels["hydrostat [rpm]"] == ("hydro.w1[rpm]", "hydro.w2[rpm]", "hydro.w1_sp[rpm]", "hydro.w2_sp[rpm]")
    assert any(p.signals == ("hydro.pump_true[rpm]",) for v in views for p in v.panels)
    assert panels["hydrostat [%]"] == ("hydro.stroke1[%]", "hydro.stroke2[%]")
    assert panels["hydrostat [bar]"] == ("hydro.p_hp[bar]", "hydro.p_lp[bar]")


def test_rerun_options_without_rerun_sdk_fail_in_one_line_before_anything_is_written(tmp_path):
    block = tmp_path / "block"
    block.mkdir()
    (block / "sitecustomize.py").write_text("import sys\nsys.modules['rerun'] = None  # as if rerun-sdk were not installed\n")
    env = dict(os.environ, PYTHONPATH=f"{block}{os.pathsep}{ROOT}")
    for args in (["run", "--clock", "sim", "--duration", "0.1", "--out", str(tmp_path / "run"), "--rerun-save", str(tmp_path / "x.rrd")],
                 ["run", "--clock", "sim", "--duration", "0.1", "--out", str(tmp_path / "run"), "--rerun"]):
        p = subprocess.run([sys.executable, "-m", "rtctl", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("rtctl: error: --rerun") and "needs the rerun-sdk package" in lines[0]
        assert not (tmp_path / "run").exists() and not (tmp_path / "x.rrd").exists()


# -- --rerun-connect URLs: what the installed rerun accepts, asked of rerun itself ---------------
#    rerun 0.46 serves and prints .../proxy; 0.47 prints .../relay and still takes .../proxy.
URL_EVERY_VERSION = ("rerun+http://127.0.0.1:9876/proxy", "rerun://127.0.0.1:9876/proxy",
                     "rerun+https://example.org:443/proxy", "rerun+http://127.0.0.1:9876/proxy/",
                     "rerun+http://[::1]:9876/proxy")
URL_FROM_0_47 = ("rerun+http://127.0.0.1:9876/relay", "rerun://127.0.0.1:9876/relay", "rerun+http://localhost:53919/relay/")
URL_NEVER = ("http://127.0.0.1:9876/proxy", "rerun+http://127.0.0.1:9876", "rerun+http://127.0.0.1:9876/foo",
             "127.0.0.1:9876", "", "rerun+http://127.0.0.1:9876/recording/abc")


def _url_answers(urls):
    """(rerun version, the URL a relay served by this rerun reports, check_url's answer per URL)."""
    import rerun as rr

    from rtctl.errors import ConfigError
    from rtctl.viz.cli import check_url

    rec = rr.RecordingStream("rtctl-url-test")
    serve = getattr(rec, "serve_relay", None) or rec.serve_grpc  # 0.47 / 0.46 (listens on 127.0.0.1)
    served = serve(grpc_port=0)
    out = {}
    for u in (*urls, served):
        try:
            out[u] = ("ok", check_url(u))
        except ConfigError as exc:
            out[u] = ("refused", str(exc))
    rec.disconnect()
    return rr.__version__, served, out


def test_rerun_connect_takes_the_url_forms_the_installed_rerun_takes():
    version, served, got = _fresh(_url_answers, URL_EVERY_VERSION + URL_FROM_0_47 + URL_NEVER)
    major_minor = tuple(int(x) for x in version.split(".")[:2])
    assert major_minor >= (0, 46), version  # the versions pyproject admits
    assert got[served] == ("ok", served), (served, got[served])  # what the viewer/relay prints is taken
    for u in URL_EVERY_VERSION:
        assert got[u] == ("ok", u), (u, got[u])
    example = "rerun+http://127.0.0.1:9876/relay" if major_minor >= (0, 47) else "rerun+http://127.0.0.1:9876/proxy"
    for u in URL_FROM_0_47:
        if major_minor >= (0, 47):
            assert got[u] == ("ok", u), (u, got[u])
        else:
            assert got[u][0] == "refused" and f"rerun {version}" in got[u][1] and example in got[u][1], (u, got[u])
    for u in URL_NEVER:
        kind, msg = got[u]
        assert kind == "refused", (u, got[u])
        assert msg.startswith(f"--rerun-connect {u!r}: rerun {version} does not accept this URL (") and example in msg, msg


def test_a_refused_rerun_connect_url_is_one_line_and_exit_2_before_the_run(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "rtctl", "run", "--clock", "sim", "--duration", "0.1", "--out",
                        str(tmp_path / "run"), "--rerun-connect", "http://127.0.0.1:9876/relay"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl: error: --rerun-connect 'http://127.0.0.1:9876/relay': rerun ")
    assert "scheme" in lines[0] and not (tmp_path / "run").exists()
