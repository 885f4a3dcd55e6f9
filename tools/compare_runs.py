"""Are two run directories bit-for-bit the same run? (refactoring check for the runtime)

    python tools/compare_runs.py RUN_A RUN_B [--json]

Compared exactly (same names, dtypes, shapes and bytes; NaN payloads included): every column of
every ``signals_<group>.npz``; every signal of ``run.mcap`` (both or neither must have one);
the timing records that do not measure time (``tick``, ``task_status``, ``task_fault`` and the
skip/late/safe counts of ``timing_raw.npz``); the selected signals' switches in ``run.json``;
``task_counters.json``. Not compared: measured times (start/end/execution ns, wall time), which
differ between any two runs, and the signals that carry a measured wall-clock time (names matching
``MEASURED_SIGNAL``: a CAN frame's one-way latency ``<prefix>.latency_0x101[us]``, measured by the
receiver even in a lockstep run). Two simulated-clock runs of one scenario agree on everything
compared, so a change that keeps behaviour keeps them identical.

Exit status 0: identical; 1: differences (one line each); 2: not a run directory.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Mapping

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rtctl.runtime.mcap_reader import load_recording  # noqa: E402
from rtctl.runtime.mcap_writer import MCAP_FILE  # noqa: E402

TIMING_KEYS = ("tick", "task_status", "task_fault", "skipped", "late", "safe")
MEASURED_SIGNAL = re.compile(r"(^|[./])latency_0x[0-9a-fA-F]+\[us\]$")  # wall-clock measurements, not compared


def _arrays_differ(a: np.ndarray, b: np.ndarray) -> str | None:
    """Why two arrays are not bit-for-bit equal, or None."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return f"{a.dtype}{list(a.shape)} vs {b.dtype}{list(b.shape)}"
    if a.tobytes() == b.tobytes():
        return None
    if a.dtype.kind in "fc":
        diff = np.flatnonzero(~((a == b) | (np.isnan(a) & np.isnan(b))).ravel())
        if diff.size == 0:
            return "NaN payloads differ"
        return f"{diff.size} element(s) differ, first at index {int(diff[0])}: {a.ravel()[diff[0]]!r} vs {b.ravel()[diff[0]]!r}"
    diff = np.flatnonzero((a != b).ravel())
    return f"{diff.size} element(s) differ, first at index {int(diff[0])}: {a.ravel()[diff[0]]!r} vs {b.ravel()[diff[0]]!r}"


def _compare_maps(where: str, a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> list[str]:
    a = {k: v for k, v in a.items() if not MEASURED_SIGNAL.search(k)}
    b = {k: v for k, v in b.items() if not MEASURED_SIGNAL.search(k)}
    out = [f"{where}: {k} only in A" for k in sorted(set(a) - set(b))]
    out += [f"{where}: {k} only in B" for k in sorted(set(b) - set(a))]
    for k in sorted(set(a) & set(b)):
        why = _arrays_differ(np.asarray(a[k]), np.asarray(b[k]))
        if why:
            out.append(f"{where}: {k}: {why}")
    return out


def _npz(path: Path, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files if keys is None or k.rsplit("/", 1)[-1] in keys}


def _mcap_signals(run: Path) -> dict[str, np.ndarray] | None:
    path = run / MCAP_FILE
    if not path.is_file():
        return None
    out: dict[str, np.ndarray] = {}
    for g, sig in load_recording(path).signals.items():
        out[f"{g}/tick"] = sig.tick
        out[f"{g}/time[s]"] = sig.t_s
        out.update({f"{g}/{k}": v for k, v in sig.values.items()})
    return out


def _json(path: Path) -> object:
    return json.loads(path.read_text()) if path.is_file() else None


def compare(a: Path, b: Path) -> list[str]:
    """Every difference between run directories ``a`` and ``b`` (empty: identical)."""
    for d in (a, b):
        if not (d / "run.json").is_file():
            raise ValueError(f"{d} is not a run directory (no run.json)")
    diffs: list[str] = []
    files_a = {p.name for p in a.glob("signals_*.npz")}
    files_b = {p.name for p in b.glob("signals_*.npz")}
    diffs += [f"{f} only in A" for f in sorted(files_a - files_b)]
    diffs += [f"{f} only in B" for f in sorted(files_b - files_a)]
    for f in sorted(files_a & files_b):
        diffs += _compare_maps(f, _npz(a / f), _npz(b / f))
    diffs += _compare_maps("timing_raw.npz", _npz(a / "timing_raw.npz", TIMING_KEYS), _npz(b / "timing_raw.npz", TIMING_KEYS))
    ma, mb = _mcap_signals(a), _mcap_signals(b)
    if (ma is None) != (mb is None):
        diffs.append(f"{MCAP_FILE} only in {'A' if mb is None else 'B'}")
    elif ma is not None:
        diffs += _compare_maps(MCAP_FILE, ma, mb)
    sw_a = (_json(a / "run.json") or {}).get("signal_switches")
    sw_b = (_json(b / "run.json") or {}).get("signal_switches")
    if sw_a != sw_b:
        diffs.append(f"run.json: signal_switches differ ({len(sw_a or [])} vs {len(sw_b or [])} switches)")
    ca, cb = _json(a / "task_counters.json"), _json(b / "task_counters.json")
    if ca != cb:
        tasks = sorted(t for t in set(ca or {}) | set(cb or {}) if (ca or {}).get(t) != (cb or {}).get(t))
        diffs.append(f"task_counters.json: counters of {', '.join(tasks)} differ")
    return diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_a", type=Path)
    ap.add_argument("run_b", type=Path)
    ap.add_argument("--json", action="store_true", help="print the differences as a JSON list")
    args = ap.parse_args(argv)
    try:
        diffs = compare(args.run_a, args.run_b)
    except ValueError as exc:
        print(f"compare_runs: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(diffs, indent=1))
    else:
        print("\n".join(diffs) if diffs else f"identical: {args.run_a} and {args.run_b}")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
