"""``rtctl reproduce hydrostat-openloop``: the open-loop tests of fig. 6.4 (section 6.3.2).

The plant is :class:`plants.hydrostat.Hydrostat` at its nominal settings (50 °C, loads 20 N·m,
pump 40 % at 1200 rpm), sensor noise off, sampled every 100 ms ((b): every 10 ms, to resolve its 63 % times).

(a) Coupling: stroke 2 fixed at 40 %, stroke 1 stepped 40 → 50 % at t = 5 s and held for 80 s
    (the slow differential mode has τ = J/B ≈ 12 s). ``coupling_ratio`` = Δω2/Δω1 between
    the steady states before and after the step (signed: −1 is "equal but opposite"). Second
    computation: the same ratio from the equilibria of the controllers' reduced model
    (:meth:`rtctl.apps.hydrostat.reduced_model.HydrostatModel.equilibrium`, root finding) and the linearised
    symmetric-point formula −(1 + 2 B ω / T_l) (leakage and friction neglected).
(b) Nonlinearity: both strokes stepped together by +10 % at four operating points (20 → 30,
    40 → 50, 60 → 70, 80 → 90 %), 20 s each from the equilibrium of the lower stroke. Per step:
    static gain Δω/Δs [rpm/%], 63 % time, peak overshoot. ``gain_ratio_across_operating_points``
    = largest |gain| / smallest |gain|.

Plots: ``fig6_4_openloop.png`` (a and b); the per-step figures and the second computations are
in ``details.json``.
"""

from __future__ import annotations

import pathlib
from dataclasses import replace
from typing import Callable

import numpy as np
from plants.hydrostat import RAD_S_TO_RPM, Hydrostat, HydrostatParams, steady_state
from rtctl.apps.hydrostat.reduced_model import HydrostatModel

TS_S = 0.1
STAIR_TS_S = 0.01  # finer sampling for the 63 % times of (b)
LOADS_NM = (20.0, 20.0)
SMALL_STEP_PCT = 0.2  # stroke step of the small-signal check of the linearised coupling formula


def _run(plant: Hydrostat, strokes: Callable[[float], tuple[float, float]], t_end_s: float,
         ts_s: float = TS_S) -> tuple[np.ndarray, np.ndarray]:
    n = int(round(t_end_s / ts_s))
    t = np.arange(n + 1) * ts_s
    w = np.empty((n + 1, 2))
    o = plant.output()
    p = plant.prefix
    w[0] = (o[f"{p}.w1_true[rpm]"], o[f"{p}.w2_true[rpm]"])
    for k in range(n):
        s1, s2 = strokes(t[k])
        o = plant.step(ts_s, {plant.in_stroke1: s1, plant.in_stroke2: s2, plant.in_load1: LOADS_NM[0],
                              plant.in_load2: LOADS_NM[1]})
        w[k + 1] = (o[f"{p}.w1_true[rpm]"], o[f"{p}.w2_true[rpm]"])
    return t, w


def coupling_test(params: HydrostatParams) -> dict:
    plant = Hydrostat(params, stroke1_init_pct=40.0, stroke2_init_pct=40.0, load1_init_Nm=LOADS_NM[0],
                      load2_init_Nm=LOADS_NM[1])
    t, w = _run(plant, lambda t: (50.0 if t >= 5.0 else 40.0, 40.0), 85.0)
    dw = w[-1] - w[0]
    # second computation: equilibria of the controllers' reduced model (root finding, no time
    # integration, P2 held at the plant's equilibrium value)
    x0 = steady_state(params, 40.0, 40.0, *LOADS_NM)
    B = params.damping_Nms_per_rad
    model = HydrostatModel(params)
    d = np.array([LOADS_NM[0], LOADS_NM[1], x0[3]])
    wa = model.output(model.equilibrium((40.0, 40.0), d, np.array([B, B])))
    wb = model.output(model.equilibrium((50.0, 40.0), d, np.array([B, B])))
    omega = wa[0] / RAD_S_TO_RPM
    return {
        "cause": coupling_cause(params, x0[3]),
        "t": t, "w": w, "delta_w_rpm": dw.tolist(), "coupling_ratio": float(dw[1] / dw[0]),
        "coupling_ratio_model_steady_state": float((wb[1] - wa[1]) / (wb[0] - wa[0])),
        "coupling_ratio_linearised_formula": float(-(1.0 + 2.0 * B * omega / LOADS_NM[0])),
        "speed_rpm_before": w[0].tolist(),
    }


def _model_ratio(params: HydrostatParams, P2_Pa: float, step_pct: float = 10.0) -> tuple[float, float]:
    """(Δω2/Δω1, ω1 before [rad/s]) of the reduced model's equilibria, stroke 1 40 → 40 + step %."""
    model = HydrostatModel(params)
    B = params.damping_Nms_per_rad
    d = np.array([LOADS_NM[0], LOADS_NM[1], P2_Pa])
    wa = model.output(model.equilibrium((40.0, 40.0), d, np.array([B, B])))
    wb = model.output(model.equilibrium((40.0 + step_pct, 40.0), d, np.array([B, B])))
    return float((wb[1] - wa[1]) / (wb[0] - wa[0])), float(wa[0] / RAD_S_TO_RPM)


def coupling_cause(params: HydrostatParams, P2_Pa: float) -> dict:
    """Why Δω2/Δω1 is what it is: the ratio with the plant's losses taken out one at a time.

    At a symmetric point with no leakage and no friction the linearised steady state of
    (6.24)/(6.26) gives Δω2/Δω1 = −(1 + 2 B ω / T_l): the two speeds move equally and
    oppositely only when the damping torque B ω is small against the load T_l. The thesis's
    B = 0.55 N·m·s/rad and T_l = 20 N·m give −1 at standstill and −2 at ω = T_l/(2B) = 18 rad/s
    (174 rpm). The rows isolate the pressure-dependent friction (6.21) and the leakage (6.19,
    6.20), and the step size (10 % against a small ``SMALL_STEP_PCT`` step: the formula is a
    linearisation, the 10 % step reaches further), and ``speed_for_ratio_minus_1p1_rpm`` is the speed at which the formula gives −1.1.
    """
    B = params.damping_Nms_per_rad
    no_fric = replace(params, friction_coeff=0.0)
    no_leak = replace(params, C_ip_m3_per_s_Pa=0.0, C_ep_m3_per_s_Pa=0.0, C_im_m3_per_s_Pa=0.0, C_em_m3_per_s_Pa=0.0)
    neither = replace(no_leak, friction_coeff=0.0)
    rows = {}
    for name, p in (("plant_model", params), ("no_friction", no_fric), ("no_leakage", no_leak),
                    ("no_friction_no_leakage", neither)):
        ratio, w = _model_ratio(p, P2_Pa)
        small, _ = _model_ratio(p, P2_Pa, SMALL_STEP_PCT)
        rows[name] = {"ratio": ratio, f"ratio_{SMALL_STEP_PCT:g}pct_step": small, "speed_rpm": w * RAD_S_TO_RPM,
                      "formula": float(-(1.0 + 2.0 * B * w / LOADS_NM[0]))}
    thesis = {"damping_Nms_per_rad": (B, 0.55), "J_motor_kgm2": (params.J_motor_kgm2, 6.5),
              "J_pump_kgm2": (params.J_pump_kgm2, 0.7), "beta_over_V0": (params.beta_over_V0_Pa_per_m3, 1.2e11),
              "load_Nm": (LOADS_NM[0], 20.0), "pump_stroke_pct": (params.pump_stroke_pct, 40.0),
              "engine_rpm": (params.engine_rpm, 1200.0)}
    return {"rows": rows, "damping_torque_over_load": float(B * rows["plant_model"]["speed_rpm"] / RAD_S_TO_RPM / LOADS_NM[0]),
            "speed_for_ratio_minus_1p1_rpm": float(0.1 * LOADS_NM[0] / (2.0 * B) * RAD_S_TO_RPM),
            "parameters_vs_thesis": {k: {"plant": v[0], "thesis": v[1], "equal": v[0] == v[1]} for k, v in thesis.items()},
            "not_given_by_the_thesis": ["pump/motor displacements (set the operating speed)", "leakage coefficients",
                                        "friction coefficient", "charge circuit"]}


def staircase_test(params: HydrostatParams) -> dict:
    steps = ((20.0, 30.0), (40.0, 50.0), (60.0, 70.0), (80.0, 90.0))
    rows = []
    traces = []
    for lo, hi in steps:
        plant = Hydrostat(params, stroke1_init_pct=lo, stroke2_init_pct=lo, load1_init_Nm=LOADS_NM[0],
                          load2_init_Nm=LOADS_NM[1])
        t, w = _run(plant, lambda t, lo=lo, hi=hi: ((hi, hi) if t >= 1.0 - 1e-9 else (lo, lo)), 21.0, STAIR_TS_S)
        y = w[:, 0]
        y0, y1 = y[0], y[-1]
        gain = (y1 - y0) / (hi - lo)
        k0 = int(round(1.0 / STAIR_TS_S))
        frac = (y[k0:] - y0) / (y1 - y0)
        k63 = int(np.argmax(frac >= 0.632))
        t63 = float(k63 * STAIR_TS_S)
        overshoot = float(max(0.0, np.max(frac) - 1.0))
        rows.append({"from_pct": lo, "to_pct": hi, "speed_from_rpm": float(y0), "speed_to_rpm": float(y1),
                     "gain_rpm_per_pct": float(gain), "t63_s": t63, "overshoot": overshoot})
        traces.append((t, w, lo, hi))
    gains = [abs(r["gain_rpm_per_pct"]) for r in rows]
    return {"steps": rows, "traces": traces, "gain_ratio_across_operating_points": float(max(gains) / min(gains))}


def run(out_dir: pathlib.Path, progress: Callable[[str], None]) -> dict:
    params = replace(HydrostatParams(), speed_noise_rpm=0.0, pressure_noise_bar=0.0, torque_noise_Nm=0.0)
    progress("fig. 6.4(a): stroke 1 step 40 -> 50 % with stroke 2 at 40 %")
    a = coupling_test(params)
    progress("fig. 6.4(b): both strokes +10 % at four operating points")
    b = staircase_test(params)
    from rtctl.apps.hydrostat.plots import plot_openloop

    plot_openloop(out_dir / "fig6_4_openloop.png", a, b)
    details = {
        "coupling": {k: a[k] for k in ("coupling_ratio", "delta_w_rpm", "speed_rpm_before",
                                       "coupling_ratio_model_steady_state", "coupling_ratio_linearised_formula",
                                       "cause")},
        "operating_points": b["steps"],
    }
    write_details(out_dir, details)
    return {
        "coupling_ratio": a["coupling_ratio"],
        "gain_ratio_across_operating_points": b["gain_ratio_across_operating_points"],
    }


def write_details(out_dir: pathlib.Path, details: dict) -> None:
    """Everything the reproduction measured beyond the result keys, as ``details.json``."""
    from rtctl.runtime.recorder import write_json

    write_json(out_dir / "details.json", details)
