"""One campaign case: a resolved scenario run on the simulated clock, its metrics, its files.

:func:`run_case` is what a Dask worker executes. It is a plain function of a
:class:`CaseRequest` (picklable data: the resolved scenario as TOML data, the metric
configs, the code version the campaign expects) and returns a :class:`CaseResult` holding
the metrics and the whole run directory as bytes, so the campaign's client is the only
writer of the results directory and a worker needs no shared file system. A run that fails
(a rate group raising, a metric that cannot be computed) is a result with status
``"failed"`` and its error, never an exception: only a dying worker process makes Dask
report the case lost (``KilledWorker``), which the campaign retries once.

The case runs exactly as ``rtctl run <case scenario.toml>`` does (same parser, same
:func:`rtctl.rig.run.run_scenario`, simulated clock), so a case re-run alone gives the same
signals bit for bit.
"""

from __future__ import annotations

import os
import socket
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from rtctl.campaign.metrics import MetricSpec, evaluate_metrics
from rtctl.campaign.version import code_version

__all__ = ["CaseRequest", "CaseResult", "run_case", "pack_dir"]


@dataclass(frozen=True)
class CaseRequest:
    case_id: str
    scenario: dict  # resolved scenario data (clock = "sim")
    scenario_file: str  # where the campaign stores this case's scenario.toml (names errors)
    metrics: tuple[MetricSpec, ...]
    code_version: str


@dataclass
class CaseResult:
    case_id: str
    status: str  # "ok" | "failed"
    error: str = ""
    run_status: str = ""  # run.json status: completed | failed | interrupted | "" (no run)
    metrics: dict[str, float] = field(default_factory=dict)
    files: dict[str, bytes] = field(default_factory=dict)  # run directory, relative paths
    wall_s: float = 0.0
    worker: str = ""  # host:pid that ran the case
    code_version: str = ""


def pack_dir(d: Path) -> dict[str, bytes]:
    """Every file under ``d`` as ``{relative path: bytes}`` (sorted)."""
    if not d.is_dir():
        return {}
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def run_case(req: CaseRequest) -> CaseResult:
    """Run one case in a temporary directory and return everything it produced."""
    from rtctl.runtime.recorder import load_run
    from rtctl.runtime.scheduler import GroupError
    from rtctl.rig.run import run_scenario
    from rtctl.rig.scenario import parse_scenario

    t0 = time.perf_counter()
    res = CaseResult(req.case_id, "failed", worker=f"{socket.gethostname()}:{os.getpid()}", code_version=code_version())
    if res.code_version != req.code_version:
        res.error = (f"the worker runs {res.code_version}, the campaign was planned with {req.code_version}: "
                     "install the same rtctl code on every worker")
        res.wall_s = time.perf_counter() - t0
        return res
    errors: list[str] = []
    with tempfile.TemporaryDirectory(prefix="rtctl-case-") as tmp:
        run_dir = Path(tmp) / "run"
        try:
            scen = parse_scenario(req.scenario, req.scenario_file)
            try:
                res.run_status = run_scenario(scen, clock="sim", run_dir=run_dir).result.status
            except GroupError as exc:
                res.run_status = "failed"
                errors.append(str(exc))
            if (run_dir / "run.json").is_file():
                run = load_run(run_dir)
                res.run_status = run.status
                res.metrics, metric_errors = evaluate_metrics(run, req.metrics)
                errors.extend(metric_errors)
        except Exception as exc:  # a case's failure is a result, the worker goes on
            errors.append(f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=8)}")
        if res.run_status != "completed" and not errors:
            errors.append(f"run ended with status '{res.run_status or 'none'}'")
        res.files = pack_dir(run_dir)
    res.status = "failed" if errors else "ok"
    res.error = "; ".join(errors)
    res.wall_s = time.perf_counter() - t0
    return res
