"""Run a campaign: plan, check, submit to the Dask pool, store each case, write the table.

Order of events (so that bad input never costs a result): the campaign file and every case
are validated (``load_campaign``); the output directory is checked (a directory that already
holds a campaign is only continued with ``resume``); the pool is started or the scheduler
contacted and every worker's code version compared with ours; only then is anything written.
Each finished case is written at once (atomically) and the results table is rewritten every
``table_every_s`` seconds and at the end, also after Ctrl-C or a stop rule, so what finished
is always on disk.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from rtctl.campaign.case import CaseRequest, CaseResult, run_case
from rtctl.campaign.executor import DaskPool, Outcome, PoolInfo
from rtctl.campaign.progress import Progress, format_duration
from rtctl.campaign.spec import Campaign, Case
from rtctl.campaign.store import CampaignStore
from rtctl.campaign.version import code_version
from rtctl.errors import ConfigError
from rtctl.tomlwrite import dumps as toml_dumps

FIXED_COLUMNS_HEAD = ("case", "case_id")
FIXED_COLUMNS_TAIL = ("status", "error", "attempts", "wall_s", "worker", "run_dir")


@dataclass
class RunOptions:
    workers: int | None = None
    scheduler: str | None = None
    out: Path | None = None
    resume: bool = False
    connect_timeout_s: float = 10.0
    progress: bool = True
    progress_stream: TextIO | None = None
    table_every_s: float = 2.0


@dataclass
class CampaignOutcome:
    out_dir: Path
    table: Path
    cases: int  # rows of the table
    ok: int
    failed: int
    not_run: int
    ran: int  # cases run in this session
    reused: int  # ok cases kept from an earlier session (--resume)
    wall_s: float
    stopped: str  # "" when every case was tried, else why not
    pool: PoolInfo | None
    summary_text: str = ""
    rows: list[dict] = field(default_factory=list)

    @property
    def interrupted(self) -> bool:
        return self.stopped.startswith("interrupted")

    def as_json(self) -> dict:
        return {
            "campaign_dir": str(self.out_dir), "cases": self.cases, "ok": self.ok, "failed": self.failed,
            "not_run": self.not_run, "ran": self.ran, "reused": self.reused, "wall_s": round(self.wall_s, 3),
            "stopped": self.stopped, "results": str(self.table),
            "summary": str(self.out_dir / "summary.txt"),
            "pool": self.pool.describe() if self.pool else None,
        }


def default_out_dir(c: Campaign) -> Path:
    return Path(c.section.output_dir) / c.name


def case_scenario_text(c: Campaign, case: Case) -> str:
    header = (f"Case {case.index} of campaign '{c.name}' ({c.file}), case_id {case.case_id}, {c.code_version}.\n"
              f"Base scenario {c.scenario_file}; varied: "
              + (", ".join(f"{k} = {v!r}" for k, v in case.values.items() if v is not None) or "nothing")
              + "\nRe-run this case alone: rtctl run <this file>")
    return toml_dumps(case.scenario, header=header)


def _record(c: Campaign, case: Case, store: CampaignStore, out: Outcome) -> tuple[dict, dict[str, bytes]]:
    res: CaseResult | None = out.result  # type: ignore[assignment]
    rec = {
        "case_id": case.case_id, "case": case.index, "campaign": c.name, "params": case.values,
        "status": "failed", "error": out.error, "attempts": out.attempts, "metrics": {},
        "wall_s": None, "worker": "", "run_status": "", "code_version": c.code_version,
        "scenario_file": str(store.scenario_file(case.case_id)), "finished_unix_s": time.time(),
    }
    files: dict[str, bytes] = {}
    if res is not None:
        rec.update(status=res.status, error=res.error, metrics=res.metrics, wall_s=res.wall_s,
                   worker=res.worker, run_status=res.run_status)
        files = res.files
    return rec, files


def table_columns(c: Campaign) -> list[str]:
    return [*FIXED_COLUMNS_HEAD, *c.param_columns, *c.metric_columns, *FIXED_COLUMNS_TAIL]


def table_rows(c: Campaign, records: dict[str, dict], store: CampaignStore) -> list[dict]:
    rows = []
    for case in c.cases:
        rec = records.get(case.case_id)
        row = {"case": case.index, "case_id": case.case_id, **case.values}
        if rec is None:
            row.update(status="not_run", error="", attempts=0)
        else:
            row.update(rec.get("metrics", {}))
            row.update(status=rec["status"], error=rec.get("error", ""), attempts=rec.get("attempts"),
                       wall_s=rec.get("wall_s"), worker=rec.get("worker", ""),
                       run_dir=str(store.run_dir(case.case_id)) if (store.run_dir(case.case_id) / "run.json").is_file() else "")
        rows.append(row)
    return rows


def run_campaign(c: Campaign, opts: RunOptions) -> CampaignOutcome:
    t0 = time.monotonic()
    out_dir = Path(opts.out) if opts.out is not None else default_out_dir(c)
    store = CampaignStore(out_dir)
    if store.holds_results() and not opts.resume:
        raise ConfigError(f"{out_dir} already holds campaign results: pass --resume to continue that campaign, "
                          "or --out DIR for a new one (nothing was changed)")
    unique: dict[str, Case] = {}
    for case in c.cases:
        unique.setdefault(case.case_id, case)
    records: dict[str, dict] = {}
    if opts.resume:
        for cid in unique:
            rec = store.load_case(cid)
            if rec is not None and rec.get("status") == "ok":
                records[cid] = rec
    reused = len(records)
    todo = [case for cid, case in unique.items() if cid not in records]
    stopped = ""
    if c.stop.max_cases is not None and len(todo) > c.stop.max_cases:
        todo = todo[: c.stop.max_cases]
        stopped = f"budget: max_cases = {c.stop.max_cases}"

    pool_info = None
    ran = 0
    stream = opts.progress_stream if opts.progress_stream is not None else sys.stderr
    with DaskPool(workers=opts.workers, scheduler=opts.scheduler, connect_timeout_s=opts.connect_timeout_s) as pool:
        pool_info = pool.info()
        mine = code_version()
        other = {w: v for w, v in pool.worker_versions(code_version).items() if v != mine}
        if other:
            w, v = next(iter(other.items()))
            raise ConfigError(f"worker {w} runs {v}, this campaign {mine}: install the same rtctl code on every worker")
        store.prepare()
        session = {"started_unix_s": time.time(), "pool": pool_info.describe(), "to_run": len(todo), "reused": reused}
        _write_campaign_json(c, store, session, "running")
        if opts.progress:
            stream.write(f"campaign '{c.name}': {len(c.cases)} case(s), {len(todo)} to run"
                         + (f", {reused} finished earlier" if reused else "") + f" on {pool_info.describe()}\n")
            stream.flush()
        progress = Progress(len(todo), skipped=reused, stream=stream, enabled=opts.progress)
        requests = [CaseRequest(case.case_id, case.scenario, str(store.scenario_file(case.case_id)),
                                tuple(c.metrics), c.code_version) for case in todo]
        by_key = {f"rtctl-case-{case.case_id}": case for case in todo}
        failed = 0
        last_table = time.monotonic()

        def stop_reason() -> str | None:
            if c.stop.max_wall_s is not None and time.monotonic() - t0 > c.stop.max_wall_s:
                return f"budget: max_wall_s = {c.stop.max_wall_s:g} s"
            if c.stop.max_failed is not None and failed >= c.stop.max_failed:
                return f"max_failed = {c.stop.max_failed} cases failed"
            return None

        gen = pool.run(run_case, requests, key=lambda r: f"rtctl-case-{r.case_id}", stop=stop_reason, tick=progress.render)
        try:
            for outcome in gen:
                case = by_key[outcome.case_id]
                if outcome.error == "cancelled":
                    continue
                rec, files = _record(c, case, store, outcome)
                store.write_case(case.case_id, rec, case_scenario_text(c, case), files)
                records[case.case_id] = rec
                ran += 1
                failed += rec["status"] != "ok"
                progress.update(ok=rec["status"] == "ok")
                if time.monotonic() - last_table > opts.table_every_s:
                    store.write_table(table_rows(c, records, store), table_columns(c), c.section.table_format)
                    last_table = time.monotonic()
            if ran < len(todo):
                stopped = stop_reason() or stopped or "stopped before every case ran"
        except KeyboardInterrupt:
            stopped = "interrupted (Ctrl-C): finished cases are kept; --resume runs the rest"
        finally:
            gen.close()
            progress.close()
    rows = table_rows(c, records, store)
    table = store.write_table(rows, table_columns(c), c.section.table_format)
    n_ok = sum(r["status"] == "ok" for r in rows)
    n_failed = sum(r["status"] == "failed" for r in rows)
    n_not_run = sum(r["status"] == "not_run" for r in rows)
    wall = time.monotonic() - t0
    outcome = CampaignOutcome(out_dir, table, len(rows), n_ok, n_failed, n_not_run, ran, reused, wall, stopped, pool_info, rows=rows)
    _write_failures(store, rows)
    from rtctl.campaign.summary import write_summary

    outcome.summary_text = write_summary(c, store, outcome)
    session.update(finished_unix_s=time.time(), wall_s=wall, ran=ran, stopped=stopped)
    _write_campaign_json(c, store, session, "complete" if n_ok == len(rows) else ("stopped" if stopped else "finished with failures"))
    return outcome


def _write_failures(store: CampaignStore, rows: list[dict]) -> None:
    lines = []
    for r in rows:
        if r["status"] == "failed":
            lines.append(f"case {r['case']} ({r['case_id']}), attempts {r.get('attempts')}:\n  {r.get('error') or '(no error text)'}")
    store.write_text("failures.txt", ("\n".join(lines) + "\n") if lines else "no failed cases\n")


def _write_campaign_json(c: Campaign, store: CampaignStore, session: dict, status: str) -> None:
    prev = {}
    p = store.root / "campaign.json"
    if p.is_file():
        import json

        try:
            prev = json.loads(p.read_text())
        except ValueError:
            prev = {}
    sessions = [s for s in prev.get("sessions", []) if s.get("started_unix_s") != session.get("started_unix_s")]
    sessions.append(dict(session))
    store.write_campaign_json({
        "name": c.name, "file": str(Path(c.file).resolve()), "campaign_toml": Path(c.file).read_text(),
        "scenario_file": c.scenario_file, "code_version": c.code_version, "status": status,
        "params": [{"path": p.path.text, "how": p.how, "key": p.key} for p in c.params],
        "metrics": [{"name": m.name, "kind": m.kind, "worst": m.worst, "columns": list(m.columns),
                     "deterministic": m.deterministic} for m in c.metrics],
        "cases": [{"case": k.index, "case_id": k.case_id, "params": k.values} for k in c.cases],
        "sessions": sessions,
    })


__all__ = ["RunOptions", "CampaignOutcome", "run_campaign", "format_duration", "default_out_dir"]
