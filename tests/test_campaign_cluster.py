"""`rtctl campaign --scheduler ADDRESS` against a Dask cluster this test starts on 127.0.0.1
(`dask scheduler` + two `dask worker` processes) and stops: the same results as the local
pool, bit-for-bit signals; a worker killed mid-campaign loses only its running case, which is
retried once and then reported failed; --resume completes the campaign."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rtctl.campaign.spec import load_campaign
from rtctl.campaign.store import read_table
from tests.test_campaign_run import CAMPAIGN, ENV, ROOT, campaign, deterministic_columns, signals_equal

pytestmark = pytest.mark.slow

CLUSTER_ENV = {
    **ENV,
    # the campaign's worker-loss policy (rtctl.campaign.executor), given to our own scheduler
    "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1",
    "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0",
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in reversed(procs):
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    from distributed import Client

    logs = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []

    def start(name, args):
        log = open(logs / f"{name}.log", "w")
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=log, stderr=subprocess.STDOUT,
                                      env=CLUSTER_ENV, cwd=ROOT, start_new_session=True))

    try:
        start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"])
        for i in range(2):
            start(f"worker{i}", ["worker", address, "--nworkers", "1", "--nthreads", "1", "--host", "127.0.0.1",
                                 "--no-dashboard", "--name", f"w{i}"])
        deadline = time.monotonic() + 120
        client = None
        while client is None:
            try:
                client = Client(address, timeout=5, set_as_default=False)
            except OSError:
                assert time.monotonic() < deadline, "the scheduler did not start"
                time.sleep(0.5)
        client.wait_for_workers(2, timeout=120)
        yield address, client
        client.close()
    finally:
        _stop(procs)


def test_scheduler_gives_the_local_pool_results(cluster, tmp_path):
    address, _ = cluster
    f = tmp_path / "c.toml"
    f.write_text(CAMPAIGN)
    local, remote = tmp_path / "local", tmp_path / "remote"
    p1 = campaign(f, "--workers", 2, "--out", local, "--json")
    p2 = campaign(f, "--scheduler", address, "--out", remote, "--json")
    assert p1.returncode == p2.returncode == 1, (p1.stderr, p2.stderr)  # the 4 failing cases, on both
    s2 = json.loads(p2.stdout)
    assert s2["pool"].startswith(f"Dask scheduler {address}, 2 worker(s); a case whose worker dies is run at most 2")
    c = load_campaign(f)
    cols = deterministic_columns(c) + ["error"]
    ra, rb = read_table(local / "results.csv"), read_table(remote / "results.csv")
    strip = lambda rows: [[repr(r.get(k)) if k != "error" else (r.get(k) or "").split(";")[0] for k in cols] for r in rows]
    assert strip(ra) == strip(rb)
    assert {r["worker"].split(":")[1] for r in rb if r["worker"]} != {r["worker"].split(":")[1] for r in ra if r["worker"]}
    for a, b in zip(ra, rb):
        if a["status"] == "ok":
            assert signals_equal(Path(a["run_dir"]), Path(b["run_dir"])), a["case"]


def _processing(client) -> dict[str, str]:
    """{case key: worker address} for the cases workers are running now."""
    return {k: w for w, keys in client.processing().items() for k in keys if str(k).startswith("rtctl-case-")}


def _kill_worker_running(client, key, timeout=180.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        w = _processing(client).get(key)
        if w is not None:
            pid = client.run(os.getpid, workers=[w])[w]
            os.kill(pid, signal.SIGKILL)
            while _processing(client).get(key) == w and time.monotonic() < deadline:
                time.sleep(0.02)  # until the scheduler has noticed
            return
        time.sleep(0.02)
    raise AssertionError(f"{key} was never running")


def test_killed_worker_loses_only_its_case(cluster, tmp_path):
    address, client = cluster
    f = tmp_path / "c.toml"
    f.write_text(CAMPAIGN.replace("worst_n = 2", "worst_n = 2\nplots = false").replace('[[case]]\n"scenario.duration_s" = 2.4\n', "")
                 .replace('"scenario.duration_s" = 2.5', '"scenario.duration_s" = 14.0')
                 .replace('"scenario.duration_s" = 2.1   #', '"scenario.duration_s" = 15.0   #'))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "campaign", str(f), "--scheduler", address, "--out", str(out), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while len(_processing(client)) < 1:
            assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
            time.sleep(0.02)
        twice = next(iter(_processing(client)))
        _kill_worker_running(client, twice)  # first death: Dask runs it again
        _kill_worker_running(client, twice)  # second death: given up (allowed-failures = 1)
        once, seen = None, set(_processing(client))
        while once is None:  # a case that has just started and that the campaign has not got yet
            now = set(_processing(client))
            fresh = [k for k in now - seen if k != twice and not (out / "cases" / k.removeprefix("rtctl-case-")).exists()]
            once = fresh[0] if fresh else None
            seen |= now
            assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
            time.sleep(0.01)
        _kill_worker_running(client, once)  # one death: the retry succeeds
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 1, stderr
    s = json.loads(stdout)
    rows = {f"rtctl-case-{r['case_id']}": r for r in read_table(out / "results.csv")}
    assert s["cases"] == 8 and s["failed"] == 1 and s["ok"] == 7, (twice, once, {k: (r["status"], r["attempts"], r["error"]) for k, r in rows.items()})
    lost = rows[twice]
    assert lost["status"] == "failed" and lost["attempts"] == 2 and "died 2 time(s)" in lost["error"], lost
    assert rows[once]["status"] == "ok" and rows[once]["attempts"] == 2, rows[once]
    others = {k: (r["status"], r["attempts"]) for k, r in rows.items() if k not in (twice, once)}
    assert all(v == ("ok", 1) for v in others.values()), (twice, once, others)
    p = campaign(f, "--scheduler", address, "--out", out, "--json", "--resume")
    assert p.returncode == 0, p.stderr
    s2 = json.loads(p.stdout)
    assert s2["ran"] == 1 and s2["reused"] == 7 and s2["ok"] == 8
