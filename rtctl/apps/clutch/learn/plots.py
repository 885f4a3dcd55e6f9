"""Plots of the comparison (matplotlib, Agg): convergence per method (figs. B.6, B.7, B.11,
B.12), the engagements after convergence (figs. B.9, B.10, B.13: jerk and engagement time of
every trial, nominal / 70 °C / 28.6 kg m²) and the comparison table."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtctl.apps.clutch.learn.compare import KEYS, THESIS
from rtctl.apps.clutch.learn.methods import METHODS


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_convergence(path: Path, results: list[dict]) -> None:
    """Seed 0 of each method: its learned parameters (each scaled to [0, 1] by its own span
    over the run) against the trial/step, and its own learning curve."""
    plt = _plt()
    fig, axs = plt.subplots(len(METHODS), 2, figsize=(11, 2.6 * len(METHODS)))
    for row, m in zip(axs, METHODS):
        r = next((x for x in results if x.get("ok") and x["method"] == m and x["seed"] == 0), None)
        row[0].set_title(f"{m}: learned parameters (nominal)", fontsize=9)
        row[1].set_title({"ga": "fitness min/median/max per generation (fig. B.11)",
                          "pgpe": "ln-return of each run (fig. B.12)", "2l_ilc": "tracking rms: fill [bar], slip",
                          "io": "prediction error (fig. B.8): fill p [bar], slip s",
                          "2l_nmpc": "max |jerk| per engagement [1/s²]"}[m], fontsize=9)
        if r is None:
            continue
        nom = r["record"]["nominal"]
        hist = nom["history"]
        if hist:
            for name in hist[0]:
                v = np.array([h[name] for h in hist], float)
                span = np.ptp(v) or 1.0
                row[0].plot((v - v.min()) / span, label=name, lw=1)
            row[0].legend(fontsize=6)
        k = nom.get("steps_to_converge")
        if k is not None:
            row[0].axvline(k, color="k", ls="--", lw=0.8)
        curve = nom.get("curve") or []
        if m == "ga" and curve:
            c = np.array(curve)
            with np.errstate(divide="ignore"):
                for j, lab in enumerate(("min", "median", "max")):
                    row[1].semilogy(np.maximum(c[:, j], 1e-300), label=lab)
            row[1].legend(fontsize=6)
        elif m == "pgpe" and curve:
            row[1].plot(curve, ".", ms=2)
        elif m in ("2l_ilc", "io") and curve:
            c = np.array(curve, float)
            row[1].plot(c[:, 0], label="fill")
            ax2 = row[1].twinx()
            ax2.plot(c[:, 1], "r", label="slip")
            row[1].legend(fontsize=6, loc="upper left")
        else:
            row[1].semilogy(nom["trial_jerk"], ".-", ms=3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_after_convergence(path: Path, results: list[dict]) -> None:
    plt = _plt()
    fig, axs = plt.subplots(2, 3, figsize=(12, 6), sharey="row")
    for j, cname in enumerate(("nominal", "hot", "heavy")):
        for m in METHODS:
            r = next((x for x in results if x.get("ok") and x["method"] == m and x["seed"] == 0), None)
            if r is None:
                continue
            rec = r["record"][cname]
            jk = np.array([np.nan if v is None else v for v in rec["trial_jerk"]], float)
            tt = np.array([np.nan if v is None else v for v in rec["trial_time"]], float)
            axs[0, j].semilogy(jk, ".", ms=2, label=m)
            axs[1, j].plot(tt, ".", ms=2, label=m)
        axs[0, j].set_title({"nominal": "40 °C, 8.4 kg m²", "hot": "70 °C (hot start)", "heavy": "28.6 kg m² (hot start)"}[cname])
        axs[1, j].set_xlabel("trial")
    axs[0, 0].set_ylabel("max |jerk| [1/s²]")
    axs[1, 0].set_ylabel("engagement time [s]")
    axs[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def table_rows(keys: dict) -> list[list[str]]:
    def f(s):
        if not s or s["median"] is None:
            return "—" if not s else f"— ({s['n']}/{s['seeds']})"
        lo, hi = s["range"]
        extra = "" if s["n"] == s["seeds"] else f" ({s['n']}/{s['seeds']})"
        return f"{s['median']:.4g} [{lo:.4g}, {hi:.4g}]{extra}"

    rows = [["key"] + list(METHODS)]
    for k in KEYS:
        rows.append([k] + [f(keys.get(m, {}).get(k)) for m in METHODS])
    for k, vals in THESIS.items():
        rows.append([f"thesis {k}"] + [str(vals[m]) for m in METHODS])
    return rows


def plot_table(path: Path, keys: dict) -> None:
    plt = _plt()
    rows = table_rows(keys)
    fig, ax = plt.subplots(figsize=(15, 0.45 * len(rows) + 0.6))
    ax.axis("off")
    t = ax.table(cellText=rows[1:], colLabels=rows[0], loc="center", cellLoc="left")
    t.auto_set_font_size(False)
    t.set_fontsize(7)
    t.scale(1, 1.3)
    ax.set_title("Appendix B comparison: median [min, max] over seeds (jerk in 1/s²)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
