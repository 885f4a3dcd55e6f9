"""Reproduction ``relay-pid-msd2``: relay-autotuned PID on the 2-mass MSD (section 4.4.2).

* Relay test: u = ±0.5 V (eq. 4.15's r) around the set-point 0 on ``plants.msd.TwoMassMSD``
  (continuous, exact ZOH at 1 ms), output y2 in cm. The relay is updated every 10 ms (the
  sampling time of the chapter; the PID runs at that rate too); a 1 ms relay is reported as
  well. T_c, A_c are measured over the last 4 oscillation periods of a 6 s run.
* Tuning: eq. 4.16, K_c = 4r/(π A_c), K_p = 0.6 K_c, T_d = 0.125 T_c, T_i = 4 T_d.
* Stability, three ways: roots of φ = A(1 - q^-1) + q^-d B R of the discrete PID (backward
  Euler, 10 ms) with the ZOH model (``closed_loop_stable``); the s-plane loop of the ideal
  PID with the continuous plant (fig. 4.4(a)); and a 3 s closed-loop simulation of the
  discrete PID against the continuous plant (set-point 0.3 cm, no actuator limits), judged
  divergent when the error envelope of the last second exceeds that of the first.
  The same analysis is repeated with the thesis's measured values (T_c = 0.25 s,
  A_c = 0.35 cm), and the PID is re-discretised at 5, 2, 1 ms to show the discrete loop
  tending to the s-plane one. Finding: the ideal (s-plane) PID loop is unstable, as the thesis
  says (fig. 4.4(a)); the backward-Euler PID at 10 ms is stable with a pole at |z| = 0.998
  (the discretisation damps the critical 5.9 Hz pair); at 5 ms and below it is unstable.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np

from plants.msd import TwoMassMSD, TwoMassParams
from rtctl.control.models.zoh import zoh_iomodel
from rtctl.control.linear.pid import (
    DiscretePID, PIDConfig, PIDGains, RelayConfig, continuous_pid_closed_loop, gains_from_critical,
    pid_closed_loop, relay_experiment, relay_pid_gains,
)

TS_S = 0.01
RELAY_V = 0.5
THESIS_TC_S, THESIS_AC_CM = 0.25, 0.35
SETPOINT_CM = 0.3


def _plant_stepper(period_s: float) -> Callable[[float], float]:
    plant = TwoMassMSD(TwoMassParams(), dt_s=1e-3)

    def step(u: float) -> float:
        return plant.step(period_s, {"msd2.u[V]": u, "msd2.d[V]": 0.0})["msd2.y2[mm]"] / 10.0

    return step


def _simulate_pid(gains: PIDGains, n: int) -> tuple[np.ndarray, np.ndarray]:
    pid = DiscretePID(PIDConfig(gains, TS_S))
    plant = TwoMassMSD(TwoMassParams(), dt_s=1e-3)
    y = np.zeros(n)
    u = np.zeros(n)
    yk = 0.0
    for k in range(n):
        y[k] = yk
        u[k] = pid.step(yk, SETPOINT_CM)
        yk = plant.step(TS_S, {"msd2.u[V]": u[k], "msd2.d[V]": 0.0})["msd2.y2[mm]"] / 10.0
    return y, u


def _analyse(gains: PIDGains, model, num_c, den_c, n_sim: int) -> dict:
    loop = pid_closed_loop(model, gains)
    roots_c, stable_c = continuous_pid_closed_loop(num_c, den_c, gains)
    y, _ = _simulate_pid(gains, n_sim)
    e = np.abs(y - SETPOINT_CM)
    k1 = int(1.0 / TS_S)
    divergent = bool(np.max(e[-k1:]) > np.max(e[:k1]) or not np.all(np.isfinite(y)))
    return {
        "Kp_V_per_cm": gains.Kp, "Ti_s": gains.Ti_s, "Td_s": gains.Td_s,
        "discrete_stable": loop.stable, "discrete_max_pole_modulus": loop.max_pole_modulus,
        "continuous_stable": stable_c, "continuous_max_real_part": float(np.max(roots_c.real)),
        "continuous_roots": [[float(r.real), float(r.imag)] for r in roots_c],
        "simulation_divergent": divergent,
        "gain_margin": None if loop.margins is None else loop.margins.gain_margin,
        "modulus_margin": None if loop.margins is None else loop.margins.modulus_margin,
        "_y": y, "_roots_c": roots_c,
    }


def run(out_dir: Path, progress: Callable[[str], None]) -> dict:
    out_dir = Path(out_dir)
    p = TwoMassParams()
    Ac, Bc, Cc = p.state_space()
    model = zoh_iomodel(Ac, Bc, Cc[1], TS_S, output_scale=100.0, u_unit="V", y_unit="cm")
    num_c = np.array([100.0 * p.K_N_per_V * p.k2_N_per_m])  # y2[cm]/u[V] = 100 K k2 / CharPoly (eq. 4.13)
    den_c = p.char_poly()
    progress("relay experiments (10 ms and 1 ms relay)")
    relays = {}
    for per in (TS_S, 1e-3):
        relays[per] = relay_experiment(_plant_stepper(per), 0.0,
                                       RelayConfig(amplitude=RELAY_V, period_s=per, duration_s=6.0))
    rel = relays[TS_S]
    # describing-function prediction: phase crossover of the continuous plant
    w = np.linspace(1.0, 100.0, 200000)
    G = np.polyval(num_c, 1j * w) / np.polyval(den_c, 1j * w)
    ph = np.unwrap(np.angle(G))
    i180 = int(np.argmin(np.abs(ph + math.pi)))
    df = {"critical_period_s": 2 * math.pi / w[i180], "critical_amplitude_cm": 4 * RELAY_V / math.pi * abs(G[i180])}

    progress("PID tuning (eq. 4.16) and closed-loop stability")
    gains = relay_pid_gains(rel)
    n_sim = int(3.0 / TS_S)
    ours = _analyse(gains, model, num_c, den_c, n_sim)
    thesis_gains = gains_from_critical(4 * RELAY_V / (math.pi * THESIS_AC_CM), THESIS_TC_S)
    theirs = _analyse(thesis_gains, model, num_c, den_c, n_sim)
    fast = _analyse(relay_pid_gains(relays[1e-3]), model, num_c, den_c, n_sim)

    # the same PID discretised at shorter periods: the discrete loop tends to the s-plane one
    sweep = {}
    for per in (0.01, 0.005, 0.002, 0.001):
        m = zoh_iomodel(Ac, Bc, Cc[1], per, output_scale=100.0)
        lp = pid_closed_loop(m, gains)
        zmax = lp.poles[int(np.argmax(np.abs(lp.poles)))]
        sweep[f"{per * 1e3:g}ms"] = {"stable": lp.stable, "max_pole_modulus": lp.max_pole_modulus,
                                      "dominant_s_equivalent": [float(np.log(zmax).real / per), float(np.log(zmax).imag / per)]}

    result = {
        "closed_loop_stable": bool(ours["discrete_stable"]),
        "relay_amplitude_V": RELAY_V,
        "critical_period_s": rel.critical_period_s,
        "critical_amplitude_cm": rel.critical_amplitude,
        "critical_gain_V_per_cm": rel.critical_gain,
        "Kp_V_per_cm": gains.Kp,
        "Ti_s": gains.Ti_s,
        "Td_s": gains.Td_s,
        "closed_loop_max_pole_modulus": ours["discrete_max_pole_modulus"],
        "continuous_closed_loop_stable": ours["continuous_stable"],
        "simulation_divergent": ours["simulation_divergent"],
        "relay_1ms": {"critical_period_s": relays[1e-3].critical_period_s,
                      "critical_amplitude_cm": relays[1e-3].critical_amplitude,
                      "closed_loop_stable": fast["discrete_stable"],
                      "continuous_closed_loop_stable": fast["continuous_stable"]},
        "describing_function": df,
        "stability_vs_pid_period": sweep,
        "with_thesis_relay_values": {k: v for k, v in theirs.items() if not k.startswith("_") and k != "continuous_roots"},
    }
    progress("plots")
    _plots(out_dir, rel, ours, theirs, gains, num_c, den_c, model)
    return result


def _plots(out_dir, rel, ours, theirs, gains, num_c, den_c, model) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rtctl.control.linear.frequency import frequency_response
    from rtctl.control.linear.pid import pid_polynomials
    from rtctl.control.models.polynomial import mul

    fig, ax = plt.subplots(1, 3, figsize=(16, 4.5))
    # (a) root locus of the ideal PID * plant over a gain factor (fig. 4.4(a))
    for f in np.geomspace(0.01, 10.0, 300):
        g = PIDGains(gains.Kp * f, gains.Ti_s, gains.Td_s)
        r, _ = continuous_pid_closed_loop(num_c, den_c, g)
        ax[0].plot(r.real, r.imag, "k.", ms=1)
    r = ours["_roots_c"]
    ax[0].plot(r.real, r.imag, "rx", ms=9, label="tuned (eq. 4.16)")
    ax[0].plot(np.roots(den_c).real, np.roots(den_c).imag, "bx", label="plant poles")
    z = -1 / (2 * gains.Td_s)
    ax[0].plot([z], [0], "go", mfc="none", label="double PID zero")
    ax[0].axvline(0, color="k", lw=0.5)
    ax[0].set_xlim(-80, 30)
    ax[0].set_ylim(-80, 80)
    ax[0].legend(fontsize=8)
    ax[0].set_title("(a) root locus, PID x plant (s plane)")
    # (b) Nyquist of the discrete loop
    R, S = pid_polynomials(gains, model.Ts_s)
    wgrid = np.linspace(0.5, np.pi / model.Ts_s, 20000)
    L = frequency_response(mul(model.Bd, R), mul(model.A, S), wgrid, model.Ts_s)
    ax[1].plot(L.real, L.imag, label="L(e^jωTs)")
    ax[1].plot([-1], [0], "r+", ms=12)
    ax[1].set_xlim(-4, 2)
    ax[1].set_ylim(-4, 4)
    ax[1].set_aspect("equal")
    ax[1].legend()
    ax[1].set_title("(b) Nyquist of the auto-tuned open loop")
    # (c) relay oscillation and the closed loop
    ax[2].plot(rel.t, rel.y, label="relay test y2 [cm]")
    t = np.arange(ours["_y"].size) * model.Ts_s
    ax[2].plot(t, np.clip(ours["_y"], -5, 5), label="PID closed loop y2 [cm] (clipped for display)")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(fontsize=8)
    ax[2].set_title("(c) relay test and PID closed loop")
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_4_relay_pid.png", dpi=110)
    plt.close(fig)
