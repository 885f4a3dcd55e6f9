"""Bode, Nyquist and sensitivity plots of a :class:`ClosedLoop` as PNG files.

Plotting is kept out of ``rtctl.control.linear.frequency`` (numerics only). Uses matplotlib's
object API with the Agg canvas, so it never touches pyplot's global state or a display.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rtctl.control.linear.frequency import LoopAnalysis, analyse, frequency_grid, frequency_response

__all__ = ["plot_bode", "plot_nyquist", "plot_sensitivity", "plot_closed_loop"]


def _save(fig: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=120)
    return path


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(x))


def plot_bode(cl, path, *, analysis: LoopAnalysis | None = None, n: int = 3000, title: str = "") -> Path:
    """Bode diagram of the loop L = C_MPC q^-d B/A with the gain and phase margins marked."""
    a = analysis or analyse(cl)
    Ts = cl.model.Ts_s
    w = frequency_grid(Ts, n)
    L = frequency_response(*cl.loop, w, Ts)
    f = w / (2 * math.pi)
    fig = Figure(figsize=(7.5, 6.0))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.semilogx(f, _db(L), lw=1.2)
    ax1.axhline(0.0, color="0.5", lw=0.8)
    m = a.margins
    if math.isfinite(m.gain_crossover_rad_s):
        ax1.axvline(m.gain_crossover_rad_s / (2 * math.pi), color="C2", ls="--", lw=0.8)
    if math.isfinite(m.phase_crossover_rad_s):
        fpc = m.phase_crossover_rad_s / (2 * math.pi)
        ax1.plot([fpc, fpc], [0.0, -m.gain_margin_db], color="C3", lw=2, label=f"GM = {m.gain_margin_db:.2f} dB")
    ax1.set_ylabel("|L| [dB]")
    ax1.grid(True, which="both", lw=0.3)
    phase = np.degrees(np.unwrap(np.angle(L)))
    ax2.semilogx(f, phase, lw=1.2)
    ax2.axhline(-180.0, color="0.5", lw=0.8)
    ax2.axhline(180.0, color="0.5", lw=0.8)
    if math.isfinite(m.gain_crossover_rad_s):
        fgc = m.gain_crossover_rad_s / (2 * math.pi)
        ph = float(np.interp(fgc, f, phase))
        ref = -180.0 if abs(ph + 180.0) <= abs(ph - 180.0) else 180.0
        ax2.plot([fgc, fgc], [ref, ph], color="C2", lw=2, label=f"PM = {m.phase_margin_deg:.1f}°")
    ax2.set_xlabel("frequency [Hz]")
    ax2.set_ylabel("∠L [deg]")
    ax2.grid(True, which="both", lw=0.3)
    for ax in (ax1, ax2):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    fig.suptitle(title or "Open loop L = C_MPC · q^-d B/A")
    fig.tight_layout()
    return _save(fig, path)


def plot_nyquist(cl, path, *, analysis: LoopAnalysis | None = None, n: int = 4000, title: str = "") -> Path:
    """Nyquist curve of L (ω in [0, π/Ts] and its mirror), the point -1 and the modulus margin."""
    a = analysis or analyse(cl)
    Ts = cl.model.Ts_s
    w = np.concatenate([np.linspace(0.0, 1e-3, 50)[1:], np.linspace(1e-3, math.pi, n)]) / Ts
    L = frequency_response(*cl.loop, w, Ts)
    ok = np.isfinite(L)
    L = L[ok]
    fig = Figure(figsize=(6.5, 6.0))
    ax = fig.subplots()
    ax.plot(L.real, L.imag, lw=1.2, label="L(e^{jωTs})")
    ax.plot(L.real, -L.imag, lw=0.8, ls="--", color="C0")
    th = np.linspace(0, 2 * math.pi, 400)
    ax.plot(np.cos(th), np.sin(th), color="0.6", lw=0.6)
    mm = a.margins.modulus_margin
    ax.plot(-1 + mm * np.cos(th), mm * np.sin(th), color="C3", lw=0.8, label=f"modulus margin {mm:.3f}")
    ax.plot([-1], [0], "r+", ms=12)
    span = max(2.5, min(float(np.percentile(np.abs(L), 90)) * 1.2, 20.0))
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "Nyquist diagram of L")
    fig.tight_layout()
    return _save(fig, path)


def plot_sensitivity(cl, path, *, analysis: LoopAnalysis | None = None, n: int = 3000, title: str = "") -> Path:
    """|T_y/r|, |T_y/w|, |S| = |T_y/n| and |T_u/n| with the -3 dB bandwidth marked."""
    a = analysis or analyse(cl)
    Ts = cl.model.Ts_s
    w = frequency_grid(Ts, n)
    f = w / (2 * math.pi)
    fig = Figure(figsize=(7.5, 5.0))
    ax = fig.subplots()
    for tf, label in ((cl.T_yr, "T_y/r (eq. 2.19)"), (cl.T_yw, "T_y/w (held set-point)"),
                      (cl.T_yn, "S = T_y/n (eq. 2.20)"), (cl.T_un, "T_u/n")):
        ax.semilogx(f, _db(frequency_response(*tf, w, Ts)), lw=1.1, label=label)
    if math.isfinite(a.bandwidth_hz):
        ax.axvline(a.bandwidth_hz, color="C0", ls=":", lw=0.9, label=f"bandwidth {a.bandwidth_hz:.3g} Hz")
    mm = a.margins.modulus_margin
    if mm > 0:
        ax.axhline(-20 * math.log10(mm), color="C2", ls=":", lw=0.9, label=f"max |S| = 1/MM = {1 / mm:.3g}")
    ax.axhline(-3.0, color="0.6", lw=0.6)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("magnitude [dB]")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "Closed-loop transfer functions")
    fig.tight_layout()
    return _save(fig, path)


def plot_closed_loop(cl, out_dir, prefix: str = "loop", *, analysis: LoopAnalysis | None = None) -> list[Path]:
    """Write ``{prefix}_bode.png``, ``{prefix}_nyquist.png``, ``{prefix}_sensitivity.png``."""
    out = Path(out_dir)
    a = analysis or analyse(cl)
    return [
        plot_bode(cl, out / f"{prefix}_bode.png", analysis=a),
        plot_nyquist(cl, out / f"{prefix}_nyquist.png", analysis=a),
        plot_sensitivity(cl, out / f"{prefix}_sensitivity.png", analysis=a),
    ]
