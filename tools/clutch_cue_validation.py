"""Validate the wet clutch's contact and drag cues against the plant's ground truth (issue 21 item 1).

For every oil temperature (40, 70 C), output inertia (8.4, 28.6 kg m^2), pulse length p_wid and
end pressure p_low of the grid, runs ``--n`` engagements with the learner holding the
parameters, once with the sequencer's ``cues = "torque"`` (rtctl.apps.clutch.cues) and once
with ``cues = "legacy"`` (filtered-slip drag threshold, 4 rpm input-speed dip), and compares the
recorded t_contact with the first sample of ``clutch.contact_true[1]``. Prints the bias (mean),
spread (standard deviation) and max |error| per condition and cue, writes them as JSON and a
figure (error against p_low, one panel per temperature, markers by inertia).

    python tools/clutch_cue_validation.py --out runs/cue_validation
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from pathlib import Path

import numpy as np

from rtctl.apps.clutch.metrics import engagements
from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run

HOLD = {"eta1": -1e-9, "eta2": -1e-9, "eta_slip": 1e-9}


def measure(out: Path, cue: str, temp: float, J: float, p_wid: float, p_low: float, n: int) -> list[dict]:
    init = {"p_wid[s]": p_wid, "p_low[bar]": p_low, "s_init[1]": 0.99, "s_dot_init[1/s]": -0.3}
    scen = clutch_scenario(clock="sim", n_engagements=n, plant={"temperature_C": temp, "J_out_kgm2": J}, initial=init,
                           learner=HOLD, sequencer={"cues": cue}, output_dir=str(out / "runs"))
    r = run_scenario(scen, run_dir=out / "runs" / f"{cue}_T{temp:g}_J{J:g}_pw{p_wid:g}_pl{p_low:g}")
    d = load_run(r.result.run_dir)
    g = d.signals["g1ms"]
    t, contact = g.t_s, g["clutch.contact_true[1]"] > 0.5
    rows = []
    for e in engagements(d):
        k = np.flatnonzero(contact & (t >= e.t_start_s))
        t_true = float(t[k[0]] - e.t_start_s) if k.size else math.nan
        rows.append({"cue": cue, "T_C": temp, "J_kgm2": J, "p_wid_s": p_wid, "p_low_bar": p_low, "t_true_s": t_true,
                     "t_contact_s": e.t_contact_s, "t_drag_s": e.t_drag_s, "error_ms": (e.t_contact_s - t_true) * 1e3,
                     "drag_before_contact_ms": (t_true - e.t_drag_s) * 1e3})
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    out = []
    keys = sorted({(r["cue"], r["T_C"], r["J_kgm2"]) for r in rows})
    for cue, T, J in keys:
        e = np.array([r["error_ms"] for r in rows if (r["cue"], r["T_C"], r["J_kgm2"]) == (cue, T, J)])
        d = np.array([r["drag_before_contact_ms"] for r in rows if (r["cue"], r["T_C"], r["J_kgm2"]) == (cue, T, J)])
        ok = np.isfinite(e)
        out.append({"cue": cue, "T_C": T, "J_kgm2": J, "n": int(e.size), "missed": int((~ok).sum()),
                    "bias_ms": float(e[ok].mean()), "spread_ms": float(e[ok].std()), "max_abs_ms": float(np.abs(e[ok]).max()),
                    "drag_lead_ms_mean": float(np.nanmean(d)), "drag_lead_ms_sd": float(np.nanstd(d))})
    return out


def plot(path: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, T in zip(axs, (40.0, 70.0)):
        for cue, col in (("torque", "C0"), ("legacy", "C3")):
            for J, mk in ((8.4, "o"), (28.6, "s")):
                sel = [r for r in rows if r["cue"] == cue and r["T_C"] == T and r["J_kgm2"] == J]
                ax.plot([r["p_low_bar"] + (0.03 if J > 10 else 0) for r in sel], [r["error_ms"] for r in sel], mk,
                        color=col, mfc="none" if J > 10 else col, label=f"{cue}, {J:g} kg m²")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_title(f"{T:g} °C")
        ax.set_xlabel("p_low [bar]")
    axs[0].set_ylabel("detected − true contact [ms]")
    axs[0].legend(fontsize=7)
    fig.suptitle("Contact cue against the plant's true contact (all p_wid of the grid)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/cue_validation")
    ap.add_argument("--n", type=int, default=2, help="engagements per setting")
    ap.add_argument("--p-wid", default="0.045,0.075,0.12")
    ap.add_argument("--p-low", default="3.05,4.5,6.0")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    grid = itertools.product(("torque", "legacy"), (40.0, 70.0), (8.4, 28.6),
                             [float(x) for x in a.p_wid.split(",")], [float(x) for x in a.p_low.split(",")])
    for cue, T, J, pw, pl in grid:
        rows += measure(out, cue, T, J, pw, pl, a.n)
    summ = summarise(rows)
    (out / "cue_validation.json").write_text(json.dumps({"summary": summ, "engagements": rows}, indent=1))
    plot(out / "cue_validation.png", rows)
    print(f"{'cue':7s} {'T[C]':>5s} {'J[kgm2]':>7s} {'n':>3s} {'bias[ms]':>8s} {'spread[ms]':>10s} {'max|e|[ms]':>10s} "
          f"{'drag lead[ms]':>14s}")
    for s in summ:
        print(f"{s['cue']:7s} {s['T_C']:5.0f} {s['J_kgm2']:7.1f} {s['n']:3d} {s['bias_ms']:+8.2f} {s['spread_ms']:10.2f} "
              f"{s['max_abs_ms']:10.1f} {s['drag_lead_ms_mean']:8.1f} ± {s['drag_lead_ms_sd']:.1f}")


if __name__ == "__main__":
    main()
