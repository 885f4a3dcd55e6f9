"""Figures 6.4–6.7 of the hydrostat reproductions (matplotlib, Agg; data in, PNG out)."""

from __future__ import annotations

import pathlib

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_openloop(path: pathlib.Path, a: dict, b: dict) -> None:
    """Fig. 6.4: (a) coupling under a stroke-1 step, (b) joint stroke steps at four operating points."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    t, w = a["t"], a["w"]
    ax[0].plot(t, w[:, 0], label="ω1 (stroke 1: 40 → 50 % at 5 s)")
    ax[0].plot(t, w[:, 1], label="ω2 (stroke 2 fixed at 40 %)")
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("motor speed [rpm]")
    ax[0].set_title(f"(a) coupling: Δω2/Δω1 = {a['coupling_ratio']:.2f}")
    ax[0].legend()
    ax[0].grid(True, alpha=0.3)
    for (t, w, lo, hi), row in zip(b["traces"], b["steps"]):
        ax[1].plot(t, w[:, 0] - w[0, 0], label=f"{lo:.0f} → {hi:.0f} %: {row['gain_rpm_per_pct']:.2f} rpm/%, "
                                                 f"t63 {row['t63_s']:.1f} s")
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("Δω1 = Δω2 [rpm]")
    ax[1].set_title(f"(b) both strokes +10 %: gain ratio {b['gain_ratio_across_operating_points']:.1f}")
    ax[1].legend(fontsize=8)
    ax[1].grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _speeds_and_strokes(ax_w, ax_s, t, w, s, r=None, label="", style="-"):
    for i in range(2):
        ax_w.plot(t, w[:, i], style, label=f"ω{i + 1} {label}".strip())
        ax_s.plot(t, s[:, i], style, label=f"stroke {i + 1} {label}".strip())
    if r is not None:
        for i in range(2):
            ax_w.plot(t, r[:, i], "k:", lw=0.8)


def plot_tracking(path: pathlib.Path, title: str, loops: list[tuple[str, dict, str]]) -> None:
    """Speeds (with set-points) and strokes of one or more closed loops on a common time axis."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    for label, d, style in loops:
        _speeds_and_strokes(ax[0], ax[1], d["t"], d["w"], d["s"], d.get("r"), label, style)
    ax[0].set_ylabel("motor speed [rpm]")
    ax[1].set_ylabel("stroke [%]")
    ax[1].set_xlabel("t [s]")
    ax[0].set_title(title)
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pair(path: pathlib.Path, titles: tuple[str, str], loops: tuple[dict, dict]) -> None:
    """Fig. 6.6: (a) DNMPC and (b) PID, speeds and strokes side by side."""
    plt = _plt()
    fig, ax = plt.subplots(2, 2, figsize=(14, 7), sharex=True)
    for col, (title, d) in enumerate(zip(titles, loops)):
        _speeds_and_strokes(ax[0, col], ax[1, col], d["t"], d["w"], d["s"], d.get("r"))
        ax[0, col].set_title(title)
        ax[0, col].set_ylabel("motor speed [rpm]")
        ax[1, col].set_ylabel("stroke [%]")
        ax[1, col].set_xlabel("t [s]")
        for a in ax[:, col]:
            a.grid(True, alpha=0.3)
            a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_drls(path: pathlib.Path, t, theta: np.ndarray, true_value: float, band: float, loop: dict) -> None:
    """Fig. 6.7: (a) learned damping of both motors, (b) the DNMPC with the learning on."""
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    for i in range(theta.shape[1]):
        ax[0].plot(t, theta[:, i], label=f"B_m{i + 1} learned (RLS-{i + 1})")
    ax[0].axhline(true_value, color="k", ls="--", lw=0.8, label=f"true {true_value:.2f}")
    ax[0].axhspan(true_value * (1 - band), true_value * (1 + band), color="k", alpha=0.08, label=f"±{band:.0%}")
    ax[0].set_ylabel("damping [N·m·s/rad]")
    ax[0].set_title("(a) distributed RLS, initialised at 1.9 N·m·s/rad")
    ax[0].legend(fontsize=8)
    _speeds_and_strokes(ax[1], ax[2], loop["t"], loop["w"], loop["s"], loop.get("r"))
    ax[1].set_title("(b) DNMPC with the learned damping")
    ax[1].set_ylabel("motor speed [rpm]")
    ax[2].set_ylabel("stroke [%]")
    ax[2].set_xlabel("t [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    ax[1].legend(fontsize=8)
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_scaling(path: pathlib.Path, rows: list[dict]) -> None:
    plt = _plt()
    M = [r["M"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.loglog(M, [r["dnmpc_work_ms"] for r in rows], "o-", label="DNMPC total work Σ t_i")
    ax.loglog(M, [r["dnmpc_latency_can_ms"] for r in rows], "v:", label="DNMPC sequential latency (Σ t_i + (M−1) CAN hops)")
    ax.loglog(M, [r["dnmpc_slowest_agent_ms"] for r in rows], "s--", label="DNMPC slowest agent max_i t_i (not a latency)")
    ax.loglog(M, [r["cnmpc_ms"] for r in rows], "^-", label="CNMPC")
    ax.set_xlabel("subsystems M")
    ax.set_ylabel("CPU time per sample [ms] (mean)")
    ax.set_xticks(M, [str(m) for m in M])
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
