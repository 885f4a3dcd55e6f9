"""CAN frame encode + decode per frame: cantools (the reference) vs the precomputed codec.

Every frame of every DBC file in ``drivers/dbc/`` and the generated frames of every registered
plant without one. Per frame, values in the middle of each signal's range (what the rig sends),
and per round ``--n`` encode+decode pairs through cantools (``FrameSet.encode_reference`` /
``decode_reference``) and then through the codec (``FrameSet.encode`` / ``decode``), back to back
in this one process, so that machine load hits both alike. Printed: per frame the median over
``--rounds`` rounds of µs per encode+decode pair, both ways, and the ratio; then the median over
frames. Every pair's payload and values are also checked equal (a mismatch exits 1).

    rtctl bench codec [--rounds 15] [--n 300] [--json]
    rtctl bench codec --rig-ref CHECKOUT [--rig-rounds 3] [--rig-duration 3]

``--rig-ref CHECKOUT`` (e.g. a checkout of the branch before the codec): the default rig on the
simulated clock (``rtctl run --clock sim``, lockstep ECU and node processes), alternately from
this checkout and from CHECKOUT (``PYTHONPATH=CHECKOUT``, the same interpreter and packages),
``--rig-rounds`` times; printed per round the 1 ms group's exec p50 both ways and whether
every recorded signal (latency stamps aside) is equal, then the medians. The exec time of a
lockstep release includes the wait for the ECU's step (its decode and encode too).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path


def _frames():
    from drivers.frames import DBC_DIR, load_dbc
    from plants.registry import PLANT_TYPES, plant_dbc, plant_frames
    from rtctl.rig.scenario import PlantSection, build_plant

    out = []
    for p in sorted(DBC_DIR.glob("*.dbc")):
        out += [(p.stem, f) for f in load_dbc(p).frames]
    for model in sorted(PLANT_TYPES):
        if plant_dbc(model):
            continue
        plant = build_plant(PlantSection(name="p", model=model, period_ms=10.0))
        out += [(f"gen:{model}", f) for f in plant_frames(model, plant.inputs, plant.outputs, 0.01).frames]
    return out


def _values(frame) -> dict[str, float]:
    out = {}
    for s in frame.signals:
        lo, hi = max(s.minimum, -1e6), min(s.maximum, 1e6)
        out[s.name] = lo + 0.37 * (hi - lo)
    return out


def _pair_us(enc, dec, frame, values, n: int) -> float:
    t0 = time.perf_counter_ns()
    for i in range(n):
        p, _ = enc(frame, values, i)
        dec(frame, p)
    return (time.perf_counter_ns() - t0) / n / 1e3


def _rig_run(out: str, ref: str | None, duration: float) -> dict:
    import os
    import subprocess

    env = dict(os.environ)
    if ref:
        env["PYTHONPATH"] = ref + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    p = subprocess.run([sys.executable, "-m", "rtctl", "run", "--clock", "sim", "--duration", str(duration), "--out", out],
                       env=env, capture_output=True, text=True, timeout=600)
    if not (Path(out) / "timing.json").is_file():
        raise SystemExit(f"rig run {'of ' + ref if ref else ''} failed (exit {p.returncode}): {p.stderr[-400:]}")
    return json.loads((Path(out) / "timing.json").read_text())


def _rig(ref: str, rounds: int, duration: float) -> dict:
    import tempfile

    import numpy as np

    rows = []
    with tempfile.TemporaryDirectory(prefix="rtctl-bench-codec-") as tmp:
        for r in range(rounds):
            new = _rig_run(f"{tmp}/new{r}", None, duration)
            old = _rig_run(f"{tmp}/ref{r}", ref, duration)
            differ = []
            for g in ("g1ms", "g10ms", "g100ms"):
                fa, fb = Path(f"{tmp}/ref{r}/signals_{g}.npz"), Path(f"{tmp}/new{r}/signals_{g}.npz")
                if not (fa.is_file() and fb.is_file()):
                    continue
                a, b = np.load(fa), np.load(fb)
                keys = sorted((set(a.keys()) | set(b.keys())) - {k for k in a.keys() if "latency" in k})
                differ += [k for k in keys if k not in a or k not in b or not np.array_equal(a[k], b[k], equal_nan=True)]
            row = {"round": r, "ref_g1ms_exec_p50_us": old["groups"]["g1ms"]["exec"]["p50"] / 1e3,
                   "new_g1ms_exec_p50_us": new["groups"]["g1ms"]["exec"]["p50"] / 1e3, "signals_differing": differ}
            rows.append(row)
            print(f"rig round {r}: g1ms exec p50 ref {row['ref_g1ms_exec_p50_us']:.1f} µs, this checkout "
                  f"{row['new_g1ms_exec_p50_us']:.1f} µs; signals differing: {differ or 'none'}", file=sys.stderr)
    return {"rounds": rows, "ref": ref, "duration_s": duration,
            "ref_g1ms_exec_p50_us_median": statistics.median(x["ref_g1ms_exec_p50_us"] for x in rows),
            "new_g1ms_exec_p50_us_median": statistics.median(x["new_g1ms_exec_p50_us"] for x in rows),
            "signals_equal": not any(x["signals_differing"] for x in rows)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rtctl bench codec", description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--n", type=int, default=300, help="encode+decode pairs per frame and round")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--rig-ref", metavar="CHECKOUT", help="also run the sim-clock rig against this checkout (module doc)")
    ap.add_argument("--rig-rounds", type=int, default=3)
    ap.add_argument("--rig-duration", type=float, default=3.0)
    args = ap.parse_args(argv)
    if args.rig_ref and not (Path(args.rig_ref) / "rtctl").is_dir():
        ap.error(f"--rig-ref {args.rig_ref}: not a checkout of rtctl")
    from drivers.frames import FrameSet

    import gc

    frames = _frames()
    gc.collect()
    gc.freeze()  # as a rate-group process does after its set-up: the heap loaded so far is never scanned again
    rows = []
    mismatch = []
    for src, f in frames:
        v = _values(f)
        a, b = FrameSet.encode_reference(f, v, 5), FrameSet.encode(f, v, 5)
        if a != b or FrameSet.decode_reference(f, a[0]) != FrameSet.decode(f, b[0]):
            mismatch.append(f.name)
        ref, new = [], []
        for _ in range(args.rounds):
            ref.append(_pair_us(FrameSet.encode_reference, FrameSet.decode_reference, f, v, args.n))
            new.append(_pair_us(FrameSet.encode, FrameSet.decode, f, v, args.n))
        r, c = statistics.median(ref), statistics.median(new)
        rows.append({"source": src, "frame": f.name, "signals": len(f.signals), "cantools_us": r, "codec_us": c, "speedup": r / c})
    summary = {
        "frames": len(rows),
        "cantools_us_median": statistics.median(x["cantools_us"] for x in rows),
        "codec_us_median": statistics.median(x["codec_us"] for x in rows),
        "speedup_median": statistics.median(x["speedup"] for x in rows),
        "rounds": args.rounds, "n": args.n, "mismatches": mismatch,
    }
    rig = _rig(args.rig_ref, args.rig_rounds, args.rig_duration) if args.rig_ref else None
    if args.json:
        print(json.dumps({"frames": rows, "summary": summary, "rig": rig}, indent=1))
    else:
        print(f"{'frame':<28}{'source':<16}{'sig':>4}{'cantools µs':>13}{'codec µs':>10}{'x':>7}")
        for x in rows:
            print(f"{x['frame']:<28}{x['source']:<16}{x['signals']:>4}{x['cantools_us']:>13.2f}{x['codec_us']:>10.2f}{x['speedup']:>7.1f}")
        print(f"median over {summary['frames']} frames (encode+decode pair, median of {args.rounds} rounds x {args.n}): "
              f"cantools {summary['cantools_us_median']:.2f} µs, codec {summary['codec_us_median']:.2f} µs, "
              f"{summary['speedup_median']:.1f}x")
        if mismatch:
            print(f"MISMATCH against cantools: {mismatch}")
        if rig:
            print(f"rig (sim clock, {args.rig_rounds} x {args.rig_duration:g} s, alternating): 1 ms group exec p50 "
                  f"{rig['ref_g1ms_exec_p50_us_median']:.1f} µs ({args.rig_ref}) vs {rig['new_g1ms_exec_p50_us_median']:.1f} µs "
                  f"(this checkout); recorded signals {'equal' if rig['signals_equal'] else 'DIFFER'}")
    return 1 if mismatch or (rig and not rig["signals_equal"]) else 0


if __name__ == "__main__":
    sys.exit(main())
