"""CAN frame encode + decode per frame: cantools (the reference) vs the precomputed codec.

Every frame of every DBC file in ``drivers/dbc/`` and the generated frames of every registered
plant without one. Per frame, values in the middle of each signal's range (what the rig sends),
and per round ``--n`` encode+decode pairs through cantools (``FrameSet.encode_reference`` /
``decode_reference``) and then through the codec (``FrameSet.encode`` / ``decode``), back to back
in this one process, so that machine load hits both alike. Printed: per frame the median over
``--rounds`` rounds of µs per encode+decode pair, both ways, and the ratio; then the median over
frames. Every pair's payload and values are also checked equal (a mismatch exits 1).

    rtctl bench codec [--rounds 15] [--n 300] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rtctl bench codec", description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--n", type=int, default=300, help="encode+decode pairs per frame and round")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from drivers.frames import FrameSet

    rows = []
    mismatch = []
    for src, f in _frames():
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
    if args.json:
        print(json.dumps({"frames": rows, "summary": summary}, indent=1))
    else:
        print(f"{'frame':<28}{'source':<16}{'sig':>4}{'cantools µs':>13}{'codec µs':>10}{'x':>7}")
        for x in rows:
            print(f"{x['frame']:<28}{x['source']:<16}{x['signals']:>4}{x['cantools_us']:>13.2f}{x['codec_us']:>10.2f}{x['speedup']:>7.1f}")
        print(f"median over {summary['frames']} frames (encode+decode pair, median of {args.rounds} rounds x {args.n}): "
              f"cantools {summary['cantools_us_median']:.2f} µs, codec {summary['codec_us_median']:.2f} µs, "
              f"{summary['speedup_median']:.1f}x")
        if mismatch:
            print(f"MISMATCH against cantools: {mismatch}")
    return 1 if mismatch else 0


if __name__ == "__main__":
    sys.exit(main())
