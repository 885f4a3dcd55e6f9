"""The campaign's results directory: one folder per case, one results table, the summary.

Layout::

    <out>/campaign.json          campaign file, code version, planned cases, session log
    <out>/cases/<case_id>/       case.json (parameters, metrics, status, error, attempts,
                                 worker, wall time), scenario.toml (the resolved scenario:
                                 ``rtctl run`` re-runs the case alone), run/ (its run directory)
    <out>/results.csv|.parquet   one row per case: case, case_id, parameters, metrics,
                                 status ("ok" | "failed" | "not_run"), error, attempts,
                                 wall_s, worker, run_dir
    <out>/failures.txt           every failed case with its error
    <out>/summary.txt, summary.html, plots/*.png

Only the campaign's client writes here. A case folder is written under a temporary name and
renamed into place, and every file is replaced atomically, so an interrupted campaign leaves
complete cases and a table that lists them; ``--resume`` trusts a case folder whose
``case.json`` says ``ok`` for the same ``case_id`` (parameters + code version).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
from pathlib import Path
from typing import Any, Iterable

from rtctl.runtime.recorder import write_json

CASE_FILE = "case.json"
CASE_SCENARIO = "scenario.toml"
CASE_RUN = "run"


class CampaignStore:
    def __init__(self, out_dir: str | Path):
        self.root = Path(out_dir)
        self.cases_dir = self.root / "cases"

    # -- state -------------------------------------------------------------------------
    def holds_results(self) -> bool:
        """True if the directory already holds a campaign (its table or any case)."""
        return (self.root / "campaign.json").exists() or (self.cases_dir.is_dir() and any(self.cases_dir.iterdir()))

    def case_dir(self, case_id: str) -> Path:
        return self.cases_dir / case_id

    def scenario_file(self, case_id: str) -> Path:
        return (self.case_dir(case_id) / CASE_SCENARIO).resolve()

    def run_dir(self, case_id: str) -> Path:
        return self.case_dir(case_id) / CASE_RUN

    def load_case(self, case_id: str) -> dict | None:
        p = self.case_dir(case_id) / CASE_FILE
        if not p.is_file():
            return None
        try:
            rec = json.loads(p.read_text())
        except (OSError, ValueError):
            return None
        if rec.get("case_id") != case_id:
            return None
        rec["metrics"] = decode_numbers(rec.get("metrics", {}))
        return rec

    # -- writing -----------------------------------------------------------------------
    def prepare(self) -> None:
        self.cases_dir.mkdir(parents=True, exist_ok=True)

    def write_case(self, case_id: str, record: dict, scenario_toml: str, files: dict[str, bytes]) -> Path:
        """Write a case folder atomically (temporary folder, then rename over the old one)."""
        final = self.case_dir(case_id)
        tmp = self.cases_dir / f".{case_id}.tmp-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        (tmp / CASE_SCENARIO).write_text(scenario_toml)
        for rel, data in files.items():
            p = tmp / CASE_RUN / rel
            if ".." in Path(rel).parts:
                raise ValueError(f"refusing to write {rel!r} outside the case folder")
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        write_json(tmp / CASE_FILE, {**record, "metrics": encode_numbers(record.get("metrics", {}))})
        if final.exists():
            old = self.cases_dir / f".{case_id}.old-{os.getpid()}"
            final.rename(old)
            tmp.rename(final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(final)
        return final

    def write_campaign_json(self, obj: dict) -> None:
        write_json(self.root / "campaign.json", obj)

    def write_table(self, rows: list[dict], columns: list[str], fmt: str) -> Path:
        """The results table, atomically (``results.csv`` or ``results.parquet``)."""
        path = self.root / f"results.{fmt}"
        tmp = path.with_name(path.name + ".tmp")
        if fmt == "csv":
            with tmp.open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(columns)
                for r in rows:
                    w.writerow([_csv_cell(r.get(c)) for c in columns])
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            cols = {c: [_parquet_cell(r.get(c)) for r in rows] for c in columns}
            pq.write_table(pa.table(cols), tmp)
        tmp.replace(path)
        return path

    def write_text(self, name: str, text: str) -> Path:
        path = self.root / name
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
        return path


def encode_numbers(values: dict[str, float]) -> dict[str, Any]:
    """JSON has no inf/NaN: write them as the strings "inf", "-inf", "nan"."""
    return {k: (v if not isinstance(v, float) or math.isfinite(v) else repr(v)) for k, v in values.items()}


def decode_numbers(values: dict[str, Any]) -> dict[str, Any]:
    return {k: (float(v) if v in ("inf", "-inf", "nan") else v) for k, v in values.items()}


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest round-trip form: the table holds the exact values
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def _parquet_cell(v: Any) -> Any:
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return v


def read_table(path: str | Path) -> list[dict]:
    """Rows of a results table as written by :meth:`CampaignStore.write_table` (numbers as
    float/int, empty cells as None)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return pq.read_table(path).to_pylist()
    with path.open(newline="") as fh:
        return [{k: _parse_cell(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _parse_cell(s: str) -> Any:
    if s == "":
        return None
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    return s


def finite_values(rows: Iterable[dict], column: str) -> list[float]:
    out = []
    for r in rows:
        v = r.get(column)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out.append(float(v))
    return out
