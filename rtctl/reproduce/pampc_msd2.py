"""Reproduction ``pampc-msd2``: PAMPC on the 2-mass non-collocated MSD (thesis section 4.4).

Plant and model
    The plant is ``plants.msd.TwoMassMSD`` (eq. 4.8–4.14, parameters eq. 4.9), continuous and
    stepped with its exact ZOH at 1 ms, 10 internal steps per control period Ts = 10 ms
    ("the sampling time is same as before i.e. 10 ms"); output y2 (non-collocated). The
    controller model is the exact ZOH of the same state space at 10 ms
    (``rtctl.control.models.zoh.zoh_iomodel``): n_A = 4, B = b1 q^-1 + .. + b4 q^-4 (3 zeros,
    d = 0), as in the thesis. Two of its zeros are sampling zeros: -9.64 (outside the unit
    circle) and -0.985. All closed loops below run against the continuous plant.

Units and interpretations (the thesis does not state them for this figure)
    * y in cm (the relay experiment of section 4.4.2 is reported in cm). Λ is therefore in
      cm² per V²; in mm it would be 100x larger. The set-point is 0.3 cm (u_ss = 1.52 V, in
      the middle of -1.82 V..2.86 V; the thesis gives no value). A set-point sweep is in
      ``details.json``.
    * τ = 6 is a time constant in samples: α = exp(-1/τ); the reference trajectory is EPSAC's,
      r(t|t) = y(t), r(t+k) = α r(t+k-1) + (1-α) w. The QP-MPC's τ = 1 gives α = exp(-1).
    * Λ ≈ 0·I is lam_init = 1e-6. Nominal run = remark 4.2.1's first variant: Λ is adapted on
      the nominal model with carry-over until a repetition of the step needs no adaptation
      (``offline_penalty``); that Λ (``lambda_adapted``) is then used on the plant (adaptation
      left on, with carry-over; it does not adapt further in the nominal case). A Λ that
      freezes the controller (λ_1 at the cap, the input never moves) is refused, never
      reported as a result (``offline_penalty`` returns it as not converged, the capped
      entries named); the sweeps report such settings as ``refused``.
    * The penalty-limit rule is the thesis's, read literally (eq. 4.5–4.6: the violated move
      is fixed to its limit at the current iterate, ``LimitRule.LITERAL``); the
      consistent-limit variant is reported beside it under ``consistent_rule``.
    * Λ depends on the initial penalty (the thesis's "Λ ≈ 0·I") and on the output unit (not
      stated): ``lambda_adapted_by_initial_penalty`` gives Λ for lam_init = 1e-6 .. 1 (log
      grid, output in cm, so Λ in cm²/V², ``lambda_unit``); in mm it would be 100x larger.
    * Settling time: last instant outside the ±2 % band around the set-point (+1 sample);
      overshoot in % of the set-point. ``constraint_violations``: samples whose applied plant
      input (controller output + disturbance) is outside [-1.82, 2.86] V by more than 1e-9 V.
    * QP-MPC (Nu = 14, N1 = 1, N2 = 15, Λ = 0, τ = 1): EPSAC with the active-set QP (eq. 2.7–2.8)
      for the reported trajectory; OSQP is timed as well. ``pampc_vs_qp_time_ratio`` is the
      median compute time per step of the nominal PAMPC divided by that of the active-set
      QP-MPC, both controllers stepped in the same loop iteration of one run on their own
      plant copy (other ratios in ``details.json``).
    * Robustness: the plant's two natural frequencies, damping ratios and static gain are all
      scaled by 1.05 and by 0.95 (springs and damper x f², motor gain x f³, masses kept); the
      controller keeps the nominal model with C/D = 1/(A(1 - q^-1)) and the offline Λ (carried
      over, adaptation on). ``robust_settling_time_s`` is the worse of the two.
    * Disturbance: +1.56 V (one third of the 4.68 V range) added to the motor voltage from
      0.15 s, nominal plant, improved filter. Tunnelling inverts the stable part of B: the
      sampling zero at -9.64 makes A/B unstable (the thesis requires an inverse-stable plant),
      so it is replaced by its static gain (``UnstableZeros.DC_GAIN``); the learning kernel
      is the constant one. Without tunnelling the controller output respects the bounds but
      the plant input u + d does not. ``tunnelling_by_setting`` gives the violations with
      and without tunnelling, for d = ±1.56 V, at the specified set-point (0.3 cm) and at
      the smallest set-point (0.01 cm grid from 0.3 cm) at which the plant input u + d
      reaches a bound without tunnelling (at 0.3 cm it does not: the controller output
      saturates at u_max for d < 0, the plant input stays inside).
    * Not reproduced, reported as found: the PAMPC response at τ = 6 overshoots
      (``overshoot_pct``; the thesis reports none), and the QP-MPC settles faster than PAMPC
      (``qp_settling_time_s``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from plants.msd import TwoMassMSD, TwoMassParams
from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Horizons, Solver
from rtctl.control.models.zoh import zoh_iomodel
from rtctl.control.models.iomodel import IOModel
from rtctl.control.linear.pampc import (
    PAMPC, DisturbanceFilter, LimitRule, PAMPCConfig, PenaltyVariant, TunnelConfig, UnstableZeros,
    analyse_closed_loop, offline_penalty, simulate_nominal, with_disturbance_filter,
)

TS_S = 0.01
T_END_S = 1.0
SETPOINT_CM = 0.3
U_MIN_V, U_MAX_V = -1.82, 2.86
HORIZONS = Horizons(N1=4, N2=28, Nu=5)
TAU = 6
QP_HORIZONS = Horizons(N1=1, N2=15, Nu=14)
QP_TAU = 1
DIST_V = (U_MAX_V - U_MIN_V) / 3.0
DIST_T_S = 0.15
VIOL_TOL = 1e-9
CM_PER_MM = 0.1
RULE = LimitRule.LITERAL  # the thesis's penalty-limit rule (eq. 4.5-4.6 as printed)
LAM_INIT_GRID = tuple(10.0 ** k for k in range(-6, 1))  # "Λ ≈ 0·I": 1e-6 .. 1
BOUND_SEARCH_CM = tuple(round(0.30 + 0.01 * k, 2) for k in range(31))  # 0.30 .. 0.60 cm


def model_for(params: TwoMassParams = TwoMassParams()) -> IOModel:
    Ac, Bc, Cc = params.state_space()
    return zoh_iomodel(Ac, Bc, Cc[1], TS_S, output_scale=100.0, u_unit="V", y_unit="cm")


def perturbed(params: TwoMassParams, f: float) -> TwoMassParams:
    """Natural frequencies, damping ratios and static gain of y2/u all times f."""
    p = params
    return TwoMassParams(p.m1_kg, p.m2_kg, p.k1_N_per_m * f**2, p.k2_N_per_m * f**2, p.k3_N_per_m * f**2,
                         p.c1_Ns_per_m * f**2, p.K_N_per_V * f**3)


def settling_time(y: np.ndarray, w: float, band: float = 0.02) -> float | None:
    out = np.flatnonzero(np.abs(y - w) > band * abs(w))
    if out.size and out[-1] == len(y) - 1:
        return None  # not settled within the run
    return float((out[-1] + 1) * TS_S) if out.size else 0.0


def overshoot_pct(y: np.ndarray, w: float) -> float:
    return float(max(0.0, (np.max(y) - w) / w * 100.0))


def _excess(u_plant: np.ndarray) -> float:
    """Largest excursion of the plant input beyond its bounds (negative: margin left)."""
    return float(np.max(np.maximum(u_plant - U_MAX_V, U_MIN_V - u_plant)))


def violations(u_plant: np.ndarray) -> int:
    return int(np.sum((u_plant > U_MAX_V + VIOL_TOL) | (u_plant < U_MIN_V - VIOL_TOL)))


class Loop:
    """One controller in closed loop with its own continuous plant copy."""

    def __init__(self, controller, params: TwoMassParams, n: int, dist: np.ndarray | None = None):
        self.ctl = controller
        self.plant = TwoMassMSD(params, dt_s=1e-3)
        self.d = np.zeros(n) if dist is None else dist
        self.y = np.zeros(n)
        self.u = np.zeros(n)
        self.t_ns = np.zeros(n)
        self.steps: list = []
        self._y = self.plant.output()["msd2.y2[mm]"] * CM_PER_MM

    def tick(self, k: int, w: float) -> None:
        self.y[k] = self._y
        t0 = time.perf_counter_ns()
        st = self.ctl.step(self._y, w)
        self.t_ns[k] = time.perf_counter_ns() - t0
        self.u[k] = st.u
        self.steps.append(st)
        out = self.plant.step(TS_S, {"msd2.u[V]": st.u, "msd2.d[V]": float(self.d[k])})
        self._y = out["msd2.y2[mm]"] * CM_PER_MM

    @property
    def u_plant(self) -> np.ndarray:
        return self.u + self.d


def run_loops(loops: list[Loop], w: float, n: int) -> None:
    for k in range(n):
        for lp in loops:
            lp.tick(k, w)


def pampc_config(**kw) -> PAMPCConfig:
    return PAMPCConfig(horizons=kw.pop("horizons", HORIZONS), u_min=U_MIN_V, u_max=U_MAX_V,
                       tau=kw.pop("tau", TAU), rule=kw.pop("rule", RULE), **kw)


def _offline_summary(o) -> dict:
    return {"converged": o.converged, "frozen": o.frozen, "capped_entries": list(o.capped_entries),
            "repetitions": o.repetitions, "reason": o.reason}


def lambda_by_initial_penalty(model: IOModel, w: float, n: int, rule: LimitRule) -> tuple[dict, dict]:
    """Offline Λ for each initial penalty of LAM_INIT_GRID (None when refused), and details."""
    lams, info = {}, {}
    for li in LAM_INIT_GRID:
        cfg = pampc_config(variant=PenaltyVariant.OFFLINE, lam_init=li, rule=rule)
        o = offline_penalty(model, cfg, np.full(n, w))
        key = f"{li:g}"
        lams[key] = [float(v) for v in o.lam] if o.converged else None
        info[key] = _offline_summary(o)
        if o.converged:
            y, _, _ = simulate_nominal(model, PAMPC(model, replace(cfg, lam_fixed=tuple(o.lam))), np.full(n, w))
            info[key].update(settling_time_s=settling_time(y, w), overshoot_pct=overshoot_pct(y, w))
    return lams, info


def input_bound_setpoint(m_int: IOModel, m_imp: IOModel, params: TwoMassParams, dist: np.ndarray,
                         n: int) -> tuple[float | None, dict]:
    """The smallest set-point of BOUND_SEARCH_CM at which, without tunnelling, the plant input
    u + d reaches a bound (within 1e-9 V) under the input step d = ±DIST_V; the largest
    plant-input excursion beyond the bounds per set-point (negative: margin left)."""
    seen = {}
    for ws in BOUND_SEARCH_CM:
        cfg = pampc_config(variant=PenaltyVariant.OFFLINE)
        o = offline_penalty(m_int, cfg, np.full(n, ws))
        if not o.converged:
            seen[f"{ws:g}"] = {"refused": o.reason}
            continue
        loops = [Loop(PAMPC(m_imp, replace(cfg, lam_fixed=tuple(o.lam))), params, n, sign * dist) for sign in (1.0, -1.0)]
        run_loops(loops, ws, n)
        excess = max(_excess(lp.u_plant) for lp in loops)
        seen[f"{ws:g}"] = {"max_excess_V": excess}
        if excess >= -VIOL_TOL:
            return ws, seen
    return None, seen


def qp_controller(model: IOModel, solver: Solver) -> EPSAC:
    cfg = EPSACConfig(horizons=QP_HORIZONS, ref_alpha=math.exp(-1.0 / QP_TAU), solver=solver,
                      constraints=Constraints(u_min=U_MIN_V, u_max=U_MAX_V))
    return EPSAC(model, cfg)


def _stats_us(t_ns: np.ndarray) -> dict:
    return {"median_us": float(np.median(t_ns) / 1e3), "p99_us": float(np.percentile(t_ns, 99) / 1e3)}


def run(out_dir: Path, progress: Callable[[str], None]) -> dict:
    out_dir = Path(out_dir)
    n = int(round(T_END_S / TS_S))
    t = np.arange(n) * TS_S
    w = SETPOINT_CM
    params = TwoMassParams()
    m0 = model_for(params)
    m_int = with_disturbance_filter(m0, DisturbanceFilter.INTEGRATOR)
    m_imp = with_disturbance_filter(m0, DisturbanceFilter.PLANT_INTEGRATOR, 0.0)
    details: dict = {"setpoint_cm": w, "Ts_s": TS_S, "model_A": m0.A.tolist(), "model_B": m0.B.tolist(),
                     "model_B_zeros": [[z.real, z.imag] for z in np.roots(m0.B[1:])]}

    # -- open loop reference (fig. 4.3(a)) ---------------------------------------------------
    s = m0.step_response(int(6.0 / TS_S))
    details["open_loop_settling_time_s"] = settling_time(s * (w / m0.dc_gain()), w)

    # -- nominal PAMPC, first variant: offline Λ on the model ---------------------------------
    progress("offline penalty adaptation on the nominal model")
    cfg = pampc_config(variant=PenaltyVariant.OFFLINE)
    off = offline_penalty(m_int, cfg, np.full(n, w))
    if not off.converged:
        raise RuntimeError(f"offline penalty at the nominal setting did not converge: {off.reason}")
    lam = off.lam
    details["offline_repetitions"] = off.repetitions
    details["offline_converged"] = off.converged
    details["offline"] = _offline_summary(off)
    details["lambda_first_sample_trace"] = off.first_sample_trace.tolist()

    progress("closed loops on the continuous plant: PAMPC, online PAMPC, QP-MPC (active set, OSQP)")
    nominal = Loop(PAMPC(m_int, replace(cfg, lam_fixed=tuple(lam))), params, n)
    online = Loop(PAMPC(m_int, pampc_config(variant=PenaltyVariant.ONLINE)), params, n)
    qp_as = Loop(qp_controller(m_int, Solver.ACTIVE_SET), params, n)
    qp_osqp = Loop(qp_controller(m_int, Solver.OSQP), params, n)
    run_loops([nominal, online, qp_as, qp_osqp], w, n)
    timing = {"pampc_nominal": _stats_us(nominal.t_ns), "pampc_online": _stats_us(online.t_ns),
              "qp_active_set": _stats_us(qp_as.t_ns), "qp_osqp": _stats_us(qp_osqp.t_ns)}
    details["timing"] = timing
    details["nominal_adaptations_on_plant"] = int(sum(st.iterations for st in nominal.steps))
    details["online_pampc"] = {"settling_time_s": settling_time(online.y, w), "overshoot_pct": overshoot_pct(online.y, w),
                               "constraint_violations": violations(online.u_plant)}
    details["qp_osqp"] = {"settling_time_s": settling_time(qp_osqp.y, w), "overshoot_pct": overshoot_pct(qp_osqp.y, w)}
    details["qp_overshoot_pct"] = overshoot_pct(qp_as.y, w)
    ratio = timing["pampc_nominal"]["median_us"] / timing["qp_active_set"]["median_us"]
    act = np.array([st.status.value == "optimal" and st.qp_iterations > 0 for st in qp_as.steps])
    details["qp_steps_with_active_constraints"] = int(act.sum())
    if act.any():
        details["time_ratio_on_active_steps"] = float(np.median(nominal.t_ns[act]) / np.median(qp_as.t_ns[act]))
        details["time_ratio_online_on_active_steps"] = float(np.median(online.t_ns[act]) / np.median(qp_as.t_ns[act]))
    details["time_ratios"] = {
        "pampc_nominal/qp_active_set": ratio,
        "pampc_nominal/qp_osqp": timing["pampc_nominal"]["median_us"] / timing["qp_osqp"]["median_us"],
        "pampc_online/qp_active_set": timing["pampc_online"]["median_us"] / timing["qp_active_set"]["median_us"],
        "pampc_online/qp_osqp": timing["pampc_online"]["median_us"] / timing["qp_osqp"]["median_us"],
    }

    # -- linear analysis of the adapted controller (eq. 4.7) ----------------------------------
    progress("closed-loop polynomial, margins, bandwidth")
    an = analyse_closed_loop(m_int, HORIZONS, lam, cfg.alpha)
    details["margins"] = an.margins.as_dict()
    details["phi_c_max_root_modulus"] = float(np.max(np.abs(an.poles)))
    try:  # second computation of φ_c: the Diophantine module with the same Λ
        from rtctl.control.linear.diophantine import closed_loop as dio_closed_loop

        cl = dio_closed_loop(m_int, EPSACConfig(horizons=HORIZONS, ref_alpha=cfg.alpha), Lambda=np.diag(lam))
        details["diophantine_phi_c_max_root_modulus"] = float(np.max(np.abs(cl.poles)))
    except ValueError as exc:
        details["diophantine_check"] = f"not available for this Λ: {exc}"

    # -- detuned (fig. 4.7(a)) -----------------------------------------------------------------
    progress("detuned horizons")
    detuned = {}
    for name, hz in (("Nu=1", Horizons(N1=4, N2=28, Nu=1)), ("N2=14", Horizons(N1=4, N2=14, Nu=5))):
        c = pampc_config(horizons=hz, variant=PenaltyVariant.OFFLINE)
        o = offline_penalty(m_int, c, np.full(n, w))
        if not o.converged:
            details[f"detuned_{name}"] = {"refused": o.reason, **_offline_summary(o)}
            continue
        lp = Loop(PAMPC(m_int, replace(c, lam_fixed=tuple(o.lam))), params, n)
        run_loops([lp], w, n)
        detuned[name] = lp
        details[f"detuned_{name}"] = {"settling_time_s": settling_time(lp.y, w), "overshoot_pct": overshoot_pct(lp.y, w),
                                      "lambda": o.lam.tolist()}

    # -- robustness: ±5 % model error, improved vs integrator filter (fig. 4.7(b)) -------------
    progress("robustness to ±5 % model error")
    rob = {}
    for f in (1.05, 0.95):
        for fname, mdl in (("improved", m_imp), ("integrator", m_int)):
            lp = Loop(PAMPC(mdl, replace(cfg, lam_fixed=tuple(lam))), perturbed(params, f), n)
            run_loops([lp], w, n)
            rob[(f, fname)] = lp
            details[f"robust_{fname}_{f:.2f}"] = {
                "settling_time_s": settling_time(lp.y, w), "overshoot_pct": overshoot_pct(lp.y, w),
                "constraint_violations": violations(lp.u_plant), "lambda_end": lp.steps[-1].lam.tolist(),
            }
    ts_imp = [settling_time(rob[(f, "improved")].y, w) for f in (1.05, 0.95)]
    robust_ts = None if any(v is None for v in ts_imp) else max(ts_imp)

    # -- input disturbance with and without tunnelling (fig. 4.8) -------------------------------
    progress("input step disturbance with / without tunnelling")
    dist = np.where(t >= DIST_T_S - 1e-12, DIST_V, 0.0)
    tun_cfg = replace(cfg, lam_fixed=tuple(lam), tunnel=TunnelConfig(True, UnstableZeros.DC_GAIN))
    with_t = Loop(PAMPC(m_imp, tun_cfg), params, n, dist)
    without_t = Loop(PAMPC(m_imp, replace(cfg, lam_fixed=tuple(lam))), params, n, dist)
    run_loops([with_t, without_t], w, n)
    k0 = int(round(DIST_T_S / TS_S))
    details["disturbance"] = {
        "amplitude_V": DIST_V, "time_s": DIST_T_S,
        "with_tunnel": {"violations": violations(with_t.u_plant), "max_excess_V": float(np.max(np.maximum(with_t.u_plant - U_MAX_V, U_MIN_V - with_t.u_plant))),
                        "violation_samples_s": (t[(with_t.u_plant > U_MAX_V + VIOL_TOL) | (with_t.u_plant < U_MIN_V - VIOL_TOL)]).tolist(),
                        "settling_after_s": settling_time(with_t.y[k0:], w), "u_d_estimate_end": with_t.steps[-1].u_d},
        "without_tunnel": {"violations": violations(without_t.u_plant), "max_excess_V": float(np.max(np.maximum(without_t.u_plant - U_MAX_V, U_MIN_V - without_t.u_plant))),
                           "settling_after_s": settling_time(without_t.y[k0:], w)},
        "dropped_zeros": [[z.real, z.imag] for z in with_t.ctl.tunnel_filter.dropped_zeros],
    }

    # tunnelling at the specified set-point and where the nominal input reaches a bound
    progress("tunnelling by setting: specified set-point and the input-bound set-point")
    w_bound, searched = input_bound_setpoint(m_int, m_imp, params, dist, n)
    details["input_bound_search"] = {"by_setpoint_cm": searched, "setpoint_cm": w_bound}
    tunnelling = {}
    for label, ws in (("specified", w), ("plant_input_reaches_bound", w_bound)):
        if ws is None:
            tunnelling[label] = {"setpoint_cm": None, "note": "no set-point of the search grid drives u to a bound"}
            continue
        o = off if ws == w else offline_penalty(m_int, cfg, np.full(n, ws))
        if not o.converged:
            tunnelling[label] = {"setpoint_cm": ws, "refused": o.reason}
            continue
        c = replace(cfg, lam_fixed=tuple(o.lam))
        entry = {"setpoint_cm": ws, "u_ss_V": ws / m0.dc_gain()}
        for sign in (1.0, -1.0):
            dv = sign * dist
            a_ = Loop(PAMPC(m_imp, replace(c, tunnel=TunnelConfig(True, UnstableZeros.DC_GAIN))), params, n, dv)
            b_ = Loop(PAMPC(m_imp, c), params, n, dv)
            run_loops([a_, b_], ws, n)
            entry[f"d={sign * DIST_V:+.2f}V"] = {
                "violations_with_tunnel": violations(a_.u_plant), "violations_without_tunnel": violations(b_.u_plant),
                "max_excess_with_V": _excess(a_.u_plant), "max_excess_without_V": _excess(b_.u_plant),
                "final_error_with_cm": float(a_.y[-1] - ws), "final_error_without_cm": float(b_.y[-1] - ws),
                # the sample of the step itself cannot be helped: d is not yet measured
                "violations_after_step_sample_with": violations(a_.u_plant[k0 + 1:]),
                "violations_after_step_sample_without": violations(b_.u_plant[k0 + 1:]),
            }
        tunnelling[label] = entry

    # -- τ and set-point sweeps on the nominal model (the thesis's "minimum τ without overshoot")
    progress("τ and set-point sweeps")
    sweep = {}
    for tau in range(1, 21):
        c = pampc_config(tau=tau, variant=PenaltyVariant.OFFLINE)
        o = offline_penalty(m_int, c, np.full(n, w))
        if not o.converged:
            sweep[tau] = {"refused": o.reason}
            continue
        y, _, _ = simulate_nominal(m_int, PAMPC(m_int, replace(c, lam_fixed=tuple(o.lam))), np.full(n, w))
        sweep[tau] = {"overshoot_pct": overshoot_pct(y, w), "settling_time_s": settling_time(y, w)}
    details["tau_sweep"] = sweep
    details["min_tau_without_overshoot"] = next(
        (k for k, v in sweep.items() if "refused" not in v and v["overshoot_pct"] < 0.5), None)
    sp = {}
    for ws in (0.1, 0.2, 0.3, 0.4, 0.5):
        o = offline_penalty(m_int, cfg, np.full(n, ws))
        if not o.converged:
            sp[ws] = {"refused": o.reason}
            continue
        y, _, _ = simulate_nominal(m_int, PAMPC(m_int, replace(cfg, lam_fixed=tuple(o.lam))), np.full(n, ws))
        sp[ws] = {"overshoot_pct": overshoot_pct(y, ws), "settling_time_s": settling_time(y, ws), "lambda": o.lam.tolist()}
    details["setpoint_sweep"] = sp

    # -- Λ by initial penalty, and the consistent-limit variant beside the literal rule --------
    progress("Λ by initial penalty (1e-6 .. 1) and the consistent-limit rule")
    lam_by_init, lam_by_init_info = lambda_by_initial_penalty(m_int, w, n, RULE)
    details["lambda_adapted_by_initial_penalty"] = lam_by_init_info
    ccfg = pampc_config(variant=PenaltyVariant.OFFLINE, rule=LimitRule.CONSISTENT)
    coff = offline_penalty(m_int, ccfg, np.full(n, w))
    consistent = {"rule": LimitRule.CONSISTENT.value, "offline": _offline_summary(coff)}
    if coff.converged:
        cl = Loop(PAMPC(m_int, replace(ccfg, lam_fixed=tuple(coff.lam))), params, n)
        run_loops([cl], w, n)
        can = analyse_closed_loop(m_int, HORIZONS, coff.lam, ccfg.alpha)
        consistent.update({
            "lambda_adapted": [float(v) for v in coff.lam], "settling_time_s": settling_time(cl.y, w),
            "overshoot_pct": overshoot_pct(cl.y, w), "constraint_violations": violations(cl.u_plant),
            "modulus_margin": float(can.modulus_margin), "bandwidth_hz": float(can.bandwidth_hz),
            "phi_c_stable": bool(can.stable),
        })
    consistent["lambda_adapted_by_initial_penalty"] = lambda_by_initial_penalty(m_int, w, n, LimitRule.CONSISTENT)[0]

    result = {
        "lambda_adapted": [float(v) for v in lam],
        "settling_time_s": settling_time(nominal.y, w),
        "overshoot_pct": overshoot_pct(nominal.y, w),
        "constraint_violations": violations(nominal.u_plant),
        "modulus_margin": float(an.modulus_margin),
        "bandwidth_hz": float(an.bandwidth_hz),
        "phi_c_stable": bool(an.stable),
        "qp_settling_time_s": settling_time(qp_as.y, w),
        "robust_settling_time_s": robust_ts,
        "violations_with_tunnel": violations(with_t.u_plant),
        "violations_without_tunnel": violations(without_t.u_plant),
        "pampc_vs_qp_time_ratio": float(ratio),
        "rule": RULE.value,
        "lambda_adapted_by_initial_penalty": lam_by_init,
        "output_unit": "cm",
        "lambda_unit": "cm^2/V^2 (y2 in cm, u in V)",
        "tunnelling_by_setting": tunnelling,
        "consistent_rule": consistent,
    }
    (out_dir / "details.json").write_text(json.dumps(details, indent=2, default=_default))
    progress("plots")
    _plots(out_dir, t, w, nominal, qp_as, off, timing, [nominal, online, qp_as, qp_osqp], an, detuned, rob,
           with_t, without_t, dist)
    return result


def _default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _plots(out_dir, t, w, nominal, qp, off, timing, timed, an, detuned, rob, with_t, without_t, dist) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # fig. 4.5
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    a = ax[0]
    a.plot(t, nominal.y, label="PAMPC y2")
    a.plot(t, qp.y, "--", label="QP-MPC y2 (Nu=14, N2=15)")
    a.axhline(w, color="k", lw=0.5)
    a.set_xlabel("t [s]")
    a.set_ylabel("y2 [cm]")
    a2 = a.twinx()
    a2.step(t, nominal.u, where="post", color="C0", alpha=0.4, label="PAMPC u")
    a2.step(t, qp.u, where="post", color="C1", alpha=0.4, label="QP u")
    for b in (U_MIN_V, U_MAX_V):
        a2.axhline(b, color="r", lw=0.5, ls=":")
    a2.set_ylabel("u [V]")
    a.legend(loc="lower right")
    a.set_title("(a) MSD control with PAMPC and QP")
    tr = np.asarray(off.first_sample_trace)
    for j in range(tr.shape[1]):
        ax[1].semilogy(np.arange(tr.shape[0]), tr[:, j], marker="o", label=f"λ{j + 1}")
    ax[1].set_xlabel("adaptation iteration (first sample)")
    ax[1].set_ylabel("λ")
    ax[1].legend()
    ax[1].set_title("(b) penalty adaptation within the first sampling interval")
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_5_pampc_vs_qp.png", dpi=110)
    plt.close(fig)

    # fig. 4.6
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for lp, name in zip(timed, ("PAMPC (offline Λ)", "PAMPC (online Λ)", "QP active set", "QP OSQP")):
        ax[0].semilogy(t, lp.t_ns / 1e3, label=name)
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("compute time per step [µs]")
    ax[0].legend()
    ax[0].set_title("(a) computational cost")
    from rtctl.control.linear.frequency import frequency_response
    from rtctl.control.models.polynomial import mul

    wgrid = np.linspace(0.5, np.pi / TS_S, 4000)
    m = nominal.ctl.model
    L = frequency_response(mul(m.Bd, an.polys.J_over_A), an.polys.I, wgrid, TS_S)
    ax[1].plot(L.real, L.imag, label="L = C·P")
    ax[1].plot(L.real, -L.imag, color="C0", alpha=0.3)
    ax[1].plot([-1], [0], "r+", ms=12)
    th = np.linspace(0, 2 * np.pi, 200)
    mm = an.modulus_margin
    ax[1].plot(-1 + mm * np.cos(th), mm * np.sin(th), "r:", label=f"modulus margin {mm:.3f}")
    ax[1].set_xlim(-3, 2)
    ax[1].set_ylim(-3, 3)
    ax[1].set_aspect("equal")
    ax[1].legend()
    ax[1].set_title(f"(b) PAMPC·plant: GM {an.margins.gain_margin:.2f}, PM {an.margins.phase_margin_deg:.1f}°")
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_6_cost_and_loop.png", dpi=110)
    plt.close(fig)

    # fig. 4.7
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    ax[0].plot(t, nominal.y, label="nominal (Nu=5, N2=28)")
    for name, lp in detuned.items():
        ax[0].plot(t, lp.y, label=name)
    ax[0].axhline(w, color="k", lw=0.5)
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("y2 [cm]")
    ax[0].legend()
    ax[0].set_title("(a) suboptimal tuning")
    for (f, fname), lp in rob.items():
        ax[1].plot(t, lp.y, ls="-" if fname == "improved" else "--", label=f"{fname} filter, model x{f:.2f}")
    ax[1].axhline(w, color="k", lw=0.5)
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("y2 [cm]")
    ax[1].legend()
    ax[1].set_title("(b) ±5 % model error")
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_7_detuned_and_robust.png", dpi=110)
    plt.close(fig)

    # fig. 4.8
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    a = ax[0]
    a.step(t, with_t.u_plant, where="post", label="u + d, with tunnelling")
    a.step(t, without_t.u_plant, where="post", label="u + d, without tunnelling")
    for b in (U_MIN_V, U_MAX_V):
        a.axhline(b, color="r", lw=0.5, ls=":")
    a.set_xlabel("t [s]")
    a.set_ylabel("plant input [V]")
    a3 = a.twinx()
    a3.plot(t, with_t.y, "k-", lw=0.8, label="y2 with")
    a3.plot(t, without_t.y, "k--", lw=0.8, label="y2 without")
    a3.set_ylabel("y2 [cm]")
    a.legend(loc="lower right")
    a.set_title("(a) robust feasibility under an input step disturbance")
    lam_t = np.array([st.lam for st in with_t.steps])
    for j in range(lam_t.shape[1]):
        ax[1].semilogy(t, lam_t[:, j], label=f"λ{j + 1}")
    ax[1].axvline(DIST_T_S, color="k", lw=0.5)
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("λ (with tunnelling)")
    ax[1].legend()
    ax[1].set_title("(b) penalty adaptations")
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_8_tunnelling.png", dpi=110)
    plt.close(fig)
