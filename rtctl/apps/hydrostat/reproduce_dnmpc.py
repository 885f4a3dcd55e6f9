"""``rtctl reproduce hydrostat-dnmpc``: closed-loop tests of section 6.3.3–6.3.4 (figs. 6.5–6.7).

One scenario on the simulated clock, 120 s, every controller a task of the same 100 ms rate
group and every loop with its own instance of :class:`plants.hydrostat.Hydrostat` (same
settings, same noise seed), so all controllers see the same set-points, loads and machine:

* ``hydro``  — DNMPC: two ``hydro_dnmpc_agent`` tasks, algorithm 9 over named signals;
* ``hydroc`` — CNMPC: ``hydro_cnmpc`` (multivariable NEPSAC, joint QP, iterated);
* ``hydrop`` — PID: ``hydro_pid`` (sum/ratio pair, eq. 6.28–6.31), gains from relay tests
  (eq. 4.15–4.16: K_p = 0.6 K_c, T_d = 0.125 T_c, T_i = 4 T_d) run on the plant beforehand, the
  sum loop first (ratio held), then the ratio loop with the sum loop closed;
* ``hydrol`` — DNMPC with the distributed RLS, both models started at B_m = 1.9 N·m·s/rad;
* ``hydrox`` — DNMPC whose messages travel through two ``link`` tasks that drop everything
  for 2 s (``COMM_LOSS_S``), across the set-point change at 50 s;
* ``hydros`` — DNMPC with ``SWEEPS`` = 3 exchanges per sample (``hydro_dnmpc``, lemma 6.2.1);
* ``hydroc1`` / ``hydroc3`` — CNMPC with 1 / 3 Levenberg–Marquardt iterations per sample: the
  like-for-like comparators of one sweep (algorithm 9 takes one NEPSAC step per agent,
  section 6.3.4) and of ``SWEEPS`` sweeps;
* ``hydrom`` — DNMPC with the distributed RLS in its coupled form (``rls_regressor =
  "model"``: the plant-wide model's one-sample prediction, the neighbour's damping inside,
  φ_{i−} ≠ 0), beside ``hydrol``'s decoupled torque regression (φ_{i−} = 0);
* ``hydroq`` — the thesis-reading CNMPC (``cnmpc_variant = "thesis"``: NEPSAC iterated until
  the step is below ``tol_u`` = 1e-3 %, every step a QP by DAQP, a safety cap of 1000
  iterations; section 6.2.1's "until δu converges to 0" and "can only be solved by quadratic
  programming"), reported beside the headline CNMPC, not instead of it;
* ``hydrot`` / ``hydroct`` — one sweep and CNMPC with one iteration, both with Λ = ``TUNED_LAM``
  (a tuning inside algorithm 9, details only; ``one_sweep_analysis`` in details says why the
  thesis's Λ = 10 settles slowly in a 2 % band).

Beside the two agents of ``hydro`` runs ``dnmpc_check`` (``hydro_dnmpc_monitor``): theorem
6.2.1 checked in one context shared by both agents, on an independent integrator
(:class:`rtctl.control.distributed.dnmpc.SharedCostMonitor`).

Profile (section 6.3.4: set-point changes, then load steps within ±10 N·m "after 50 s"):
set-points (ω1, ω2) = (105, 105) → (130, 130) at 10 s → (130, 110) at 30 s → (100, 120) at
50 s → (110, 110) at 100 s [rpm]; load 1: 20 → 30 N·m at 70 s; load 2: 20 → 10 N·m at 85 s.

Result keys (the issue's names) and how they are measured (true speeds ``w*_true``; the
sensors add 0.1 rpm noise). Settling and rise are :mod:`rtctl.apps.hydrostat.metrics`,
the code the campaign kind ``hydrostat_events`` uses:

* ``dnmpc_settling_s`` / ``pid_settling_s``: per event (set-point change or load step), the time
  after which both speeds stay within ±2 % of their set-points until the next event — held
  for at least ``HOLD_S`` before it, else the event counts as not settled; the worst event.
  ``null`` if some event never settles (the PID's "settling → ∞").
* ``dnmpc_settling_s_5pct``: the same in a ±5 % band (one sweep, the thesis's tuning);
  ``dnmpc_sweeps3_settling_s``: ±2 %, ``SWEEPS`` = 3; ``cnmpc_one_iteration_settling_s``: ±2 %,
  CNMPC with one LM iteration (its 5 % figure and every event are in details).
* ``dnmpc_rise_s``: 10–90 % rise time of every speed whose set-point changed; the worst.
* ``pid_steady_state_error``: |mean(ω − r)| over the last 5 s before each event after the first
  load step, largest over both motors and events [rpm].
* ``dnmpc_vs_cnmpc_rms_speed_diff``: RMS over time and both motors of ω_DNMPC − ω_CNMPC,
  divided by the set-point range (max − min of all set-points, 30 rpm); the like-for-like
  pairs (1 sweep vs 1 iteration, 3 sweeps vs 3 iterations) are in details ``rms_speed_diff``.
* ``dnmpc_step_ms_mean/max``: per release, the execution times of the two agent tasks summed
  (they run one after the other); ``cnmpc_step_ms_*``: the CNMPC task's. Same run, the runtime's
  own per-release records (wall clock). The machine is shared and noisy: maxima carry its hiccups.
* ``m2_cnmpc_over_dnmpc_mean`` / ``_max``: CNMPC over DNMPC per-sample CPU time (thread CPU,
  :func:`rtctl.apps.hydrostat.scaling.measure_drivetrain`: both controllers on their own
  drivetrain, alternating sample by sample in one run), ratio of the means / of the maxima;
  ``m2_cnmpc_over_dnmpc_traj_states``: the same run's ratio of simulated trajectory samples ×
  states, independent of the hardware (its derivation is in ``measure_drivetrain``'s docstring).
  ``m2_thesis_cnmpc_over_dnmpc_mean`` / ``_max``: the same ratios, same run, for the
  thesis-reading CNMPC (``hydroq``'s controller, a third drivetrain alternating with the two);
  ``m2_thesis_cnmpc_iterations_mean`` / ``_max``, ``m2_thesis_cnmpc_cap_hits`` (samples the
  safety cap stopped) and ``m2_thesis_cnmpc_traj_states`` / ``_max`` (trajectory samples ×
  states per sample) of that run. Not like for like (algorithm 9 takes one step per agent): the
  test of the hypothesis that the thesis's 10× comes from iterating to convergence with a QP.
  ``thesis_cnmpc_settling_s``: ±2 % worst settling of ``hydroq``;
  ``thesis_cnmpc_vs_cnmpc_rms_speed_diff``: RMS speed difference of ``hydroq`` to ``hydroc``
  (the headline CNMPC), divided by the set-point range.
  Where each controller's time goes (RK4, model calls, prediction, Jacobian assembly, cost,
  LM/QP solve, bookkeeping): details ``timing_profile_m2_us``
  (:func:`rtctl.apps.hydrostat.scaling.profile_drivetrain`).
* ``freeze_count``: agent updates of the ``hydro`` loop that the freeze refused (the penalty
  made infinite because the agent's own evaluation of the global cost would rise).
* ``shared_cost_increases``: samples of the ``hydro`` loop at which the shared-context global
  cost (6.8) — tracking (6.11) plus the penalty of the sample's increments — was higher after
  both agents' updates than before them, beyond the resolution of the independent evaluation.
  ``global_cost_increases`` counts the same for the tracking part (6.11) alone, the cost the
  freeze guards (before this issue it compared each agent's V_after with its own V_before,
  which the freeze makes true by construction).
* ``drls_damping_final``: the two learned dampings at the end; ``drls_seconds_to_5pct``: the
  time after which both stay within 5 % of the plant's true damping.
* ``scaling``: :mod:`rtctl.apps.hydrostat.scaling` for M = 2, 4, 8, 16, 32, CPU time:
  ``dnmpc_ms`` = ``dnmpc_work_ms`` (Σ_i t_i), ``dnmpc_slowest_agent_ms`` (max_i t_i),
  ``dnmpc_latency_ms`` (sequential schedule as run, in one process), ``dnmpc_latency_can_ms``
  (with a CAN frame per hop), ``cnmpc_ms``, simulated trajectory samples × states.

Everything else (per-event tables, oscillation amplitudes, the communication-loss figures, the
PID gains, timing percentiles, linear fits of the scaling) is in ``details.json``. Plots:
``fig6_5_dnmpc_vs_cnmpc.png``, ``fig6_6_dnmpc_pid.png``, ``fig6_7_drls.png``,
``comm_loss.png``, ``scaling.png``; the run directory of the scenario is ``run/``.
"""

from __future__ import annotations

import math
import pathlib
from typing import Callable

import numpy as np

from plants.hydrostat import Hydrostat, HydrostatParams
from rtctl.control.linear.pid import PIDGains, RelayConfig, relay_experiment, relay_pid_gains
from rtctl.control.linear.pid import DiscretePID, PIDConfig
from rtctl.apps.hydrostat.sum_ratio_pid import SumRatioPID, SumRatioPIDConfig
from rtctl.apps.hydrostat.metrics import event_metrics, shared_cost_increases, time_to_band
from rtctl.apps.hydrostat.reproduce_openloop import write_details

T_END_S = 120.0
SP_TIMES = (0.0, 10.0, 30.0, 50.0, 100.0)
SP1 = (105.0, 130.0, 130.0, 100.0, 110.0)
SP2 = (105.0, 130.0, 110.0, 120.0, 110.0)
LOAD1 = ((0.0, 70.0), (20.0, 30.0))
LOAD2 = ((0.0, 85.0), (20.0, 10.0))
EVENTS_S = (10.0, 30.0, 50.0, 70.0, 85.0, 100.0)
BAND = 0.02
HOLD_S = 2.0
COMM_LOSS_S = (50.0, 52.0)
DRLS_INIT = 1.9
NOISE_SEED = 1
SWEEPS = 3
BANDS = (0.02, 0.05)
SCALING_KEYS = ("M", "dnmpc_ms", "cnmpc_ms", "dnmpc_work_ms", "dnmpc_slowest_agent_ms", "dnmpc_latency_ms",
                "dnmpc_latency_can_ms", "dnmpc_traj_states", "cnmpc_traj_states", "dnmpc_work_max_ms",
                "dnmpc_slowest_agent_max_ms", "dnmpc_latency_max_ms", "dnmpc_latency_can_max_ms", "cnmpc_max_ms",
                "dnmpc_traj_states_max", "cnmpc_traj_states_max")
TUNED_LAM = 1.0  # Λ of the tuned one-sweep loop (details only; the headline keeps the thesis's Λ = 10)
LOOPS = ("hydro", "hydroc", "hydroc1", "hydroc3", "hydrop", "hydrol", "hydrom", "hydrox", "hydros", "hydrot",
         "hydroct", "hydroq")


# ---------------------------------------------------------------------------------------
# PID commissioning: relay tests on the plant (eq. 4.15-4.16)
# ---------------------------------------------------------------------------------------


def tune_pid(params: HydrostatParams) -> dict:
    """Relay test of the sum loop (ratio output held at 0), then of the ratio loop with the
    tuned sum loop closed; gains by eq. 4.16."""
    plant = Hydrostat(params, noise_seed=NOISE_SEED + 100)
    mapper = SumRatioPID(SumRatioPIDConfig(PIDGains(1.0, 1.0, 0.0), PIDGains(1.0, 1.0, 0.0), 0.1))
    st = {"o": plant.output()}
    p = plant.prefix

    def apply(v_sum: float, v_ratio: float) -> dict:
        (s1, s2), _ = mapper.strokes(v_sum, v_ratio)
        st["o"] = plant.step(0.1, {plant.in_stroke1: s1, plant.in_stroke2: s2, plant.in_load1: 20.0,
                                   plant.in_load2: 20.0})
        return st["o"]

    y_sum0 = st["o"][f"{p}.w1[rpm]"] + st["o"][f"{p}.w2[rpm]"]
    r_sum = relay_experiment(lambda v: (lambda o: o[f"{p}.w1[rpm]"] + o[f"{p}.w2[rpm]"])(apply(v, 0.0)), y_sum0,
                             RelayConfig(amplitude=0.1, period_s=0.1, duration_s=40.0, setpoint=y_sum0, hysteresis=0.5))
    g_sum = relay_pid_gains(r_sum)
    plant.reset()
    st["o"] = plant.output()
    pid_sum = DiscretePID(PIDConfig(g_sum, 0.1))

    def ratio_step(v: float) -> float:
        o = st["o"]
        v_sum = pid_sum.step(o[f"{p}.w1[rpm]"] + o[f"{p}.w2[rpm]"], y_sum0)
        o = apply(v_sum, v)
        return o[f"{p}.w1[rpm]"] / o[f"{p}.w2[rpm]"]

    r_ratio = relay_experiment(ratio_step, 1.0, RelayConfig(amplitude=0.1, period_s=0.1, duration_s=120.0,
                                                            setpoint=1.0, hysteresis=0.005))
    g_ratio = relay_pid_gains(r_ratio)
    return {"sum": g_sum, "ratio": g_ratio,
            "relay": {"sum": {"Tc_s": r_sum.critical_period_s, "Ac_rpm": r_sum.critical_amplitude, "Kc": r_sum.critical_gain},
                      "ratio": {"Tc_s": r_ratio.critical_period_s, "Ac": r_ratio.critical_amplitude,
                                "Kc": r_ratio.critical_gain}}}


# ---------------------------------------------------------------------------------------
# the scenario
# ---------------------------------------------------------------------------------------


def _profile(name: str, output: str, times, values) -> dict:
    return {"name": name, "type": "profile", "period_ms": 100.0, "output": output, "times_s": list(times),
            "values": list(values)}


def _agent(name: str, plant: str, agent: int, neighbour: str, **extra) -> dict:
    return {"name": name, "type": "hydro_dnmpc_agent", "period_ms": 100.0, "plant": plant, "agent": agent,
            "neighbour": neighbour, "setpoints": ["sp.w1_ref[rpm]", "sp.w2_ref[rpm]"], **extra}


def scenario_dict(gains: dict) -> dict:
    plants, tasks = [], [_profile("sp1", "sp.w1_ref[rpm]", SP_TIMES, SP1), _profile("sp2", "sp.w2_ref[rpm]", SP_TIMES, SP2)]
    for loop in LOOPS:
        plants.append({"name": loop, "model": "hydrostat", "period_ms": 100.0,
                       "params": {"signal_prefix": loop, "noise_seed": NOISE_SEED}})
        tasks.append(_profile(f"{loop}_load1", f"{loop}.load1[Nm]", *LOAD1))
        tasks.append(_profile(f"{loop}_load2", f"{loop}.load2[Nm]", *LOAD2))
    sp = ["sp.w1_ref[rpm]", "sp.w2_ref[rpm]"]
    tasks += [
        _agent("dnmpc1", "hydro", 1, "dnmpc2"),
        _agent("dnmpc2", "hydro", 2, "dnmpc1"),
        {"name": "dnmpc_check", "type": "hydro_dnmpc_monitor", "period_ms": 100.0, "plant": "hydro",
         "agents": ["dnmpc1", "dnmpc2"]},
        {"name": "cnmpc", "type": "hydro_cnmpc", "period_ms": 100.0, "plant": "hydroc", "setpoints": sp},
        {"name": "cnmpc1", "type": "hydro_cnmpc", "period_ms": 100.0, "plant": "hydroc1", "setpoints": sp, "max_iter": 1},
        {"name": "cnmpc3", "type": "hydro_cnmpc", "period_ms": 100.0, "plant": "hydroc3", "setpoints": sp,
         "max_iter": SWEEPS},
        {"name": "cnmpcq", "type": "hydro_cnmpc", "period_ms": 100.0, "plant": "hydroq", "setpoints": sp,
         "cnmpc_variant": "thesis"},
        {"name": "pid", "type": "hydro_pid", "period_ms": 100.0, "plant": "hydrop", "setpoints": sp,
         "sum_gains": {"Kp": gains["sum"].Kp, "Ti_s": gains["sum"].Ti_s, "Td_s": gains["sum"].Td_s},
         "ratio_gains": {"Kp": gains["ratio"].Kp, "Ti_s": gains["ratio"].Ti_s, "Td_s": gains["ratio"].Td_s}},
        {"name": "dnmpc_it", "type": "hydro_dnmpc", "period_ms": 100.0, "plant": "hydros", "setpoints": sp,
         "sweeps": SWEEPS},
        _agent("learn1", "hydrol", 1, "learn2", learn_damping=True, damping_init=DRLS_INIT),
        _agent("learn2", "hydrol", 2, "learn1", learn_damping=True, damping_init=DRLS_INIT),
        _agent("tuned1", "hydrot", 1, "tuned2", lam=TUNED_LAM),
        _agent("tuned2", "hydrot", 2, "tuned1", lam=TUNED_LAM),
        {"name": "cnmpct", "type": "hydro_cnmpc", "period_ms": 100.0, "plant": "hydroct", "setpoints": sp, "max_iter": 1,
         "lam": TUNED_LAM},
        _agent("learnm1", "hydrom", 1, "learnm2", learn_damping=True, damping_init=DRLS_INIT, rls_regressor="model"),
        _agent("learnm2", "hydrom", 2, "learnm1", learn_damping=True, damping_init=DRLS_INIT, rls_regressor="model"),
    ]
    msg = lambda a: [f"{a}.U0[%]", f"{a}.n[rpm]", f"{a}.yhat[rpm]", f"{a}.theta[Nm*s/rad]", f"{a}.seq[1]"]  # noqa: E731
    ren = lambda link, a: [s.replace(f"{a}.", f"{link}.", 1) for s in msg(a)]  # noqa: E731
    tasks += [
        _agent("lossy1", "hydrox", 1, "link21"),
        {"name": "link12", "type": "link", "period_ms": 100.0, "inputs": msg("lossy1"), "outputs": ren("link12", "lossy1"),
         "drop_windows_s": [list(COMM_LOSS_S)]},
        _agent("lossy2", "hydrox", 2, "link12"),
        {"name": "link21", "type": "link", "period_ms": 100.0, "inputs": msg("lossy2"), "outputs": ren("link21", "lossy2"),
         "drop_windows_s": [list(COMM_LOSS_S)]},
    ]
    return {"scenario": {"name": "hydrostat-dnmpc-reproduction", "duration_s": T_END_S, "clock": "sim", "tick_ms": 100.0},
            "plant": plants, "task": tasks}


# ---------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------


def loop_metrics(t, y, r) -> dict:
    """Per-event settling (both bands), rise and error figures of one loop, and the worst."""
    m = event_metrics(t, y, r, EVENTS_S, T_END_S, BANDS, HOLD_S)
    after_load = [e for e in m["events"] if e["t_s"] >= EVENTS_S[3]]
    m["steady_state_error_rpm"] = max(abs(v) for e in after_load for v in e["mean_error_rpm"])
    m["oscillation_peak_to_peak_worst_rpm"] = max(v for e in m["events"] for v in e["peak_to_peak_error_rpm"])
    return m


def neighbour_regressor_share(params: HydrostatParams) -> dict:
    """|φ_{i−}| / |φ_i| of the coupled (model) regression at the profile's set-points.

    φ = ∂ŷ_i(t+1)/∂(B_1, B_2), the one-sample prediction of the controllers' model from its
    equilibrium at each set-point pair (loads 20 N·m, charge pressure). The torque regression
    (the default) has φ_{i−} = 0 exactly: with the line pressures measured, motor i's torque
    balance (6.26) contains no parameter of motor j.
    """
    from plants.hydrostat import BAR_TO_PA
    from rtctl.apps.hydrostat.reduced_model import HydrostatModel, setpoint_strokes
    from rtctl.control.distributed.drls import one_step_regressor

    model = HydrostatModel(params)
    th = model.theta0
    d = np.array([20.0, 20.0, params.charge_pressure_bar * BAR_TO_PA])
    rows = []
    for w1, w2 in sorted(set(zip(SP1, SP2))):
        chk = setpoint_strokes(params, w1, w2, 20.0, 20.0, d[2], (float(th[0]), float(th[1])))
        if not chk.feasible:
            continue
        u = np.array([chk.stroke1_pct, chk.stroke2_pct])
        x = model.equilibrium(u, d, th)
        share = []
        for i in range(2):
            _, phi = one_step_regressor(model, x, u, d, th, i, [0, 1])
            share.append(float(abs(phi[1 - i]) / abs(phi[i])))
        rows.append({"setpoints_rpm": [w1, w2], "phi_neighbour_over_own": share})
    return {"rows": rows, "max": max(v for r_ in rows for v in r_["phi_neighbour_over_own"])}


def one_sweep_analysis(params: HydrostatParams, lams=(10.0, TUNED_LAM)) -> dict:
    """Why one Gauss–Seidel sweep settles slowly: the step it takes on the two modes of GᵀG.

    At each set-point change of the profile, from the equilibrium of the previous pair: the
    plant-wide Jacobian G (both outputs over N1..N2, both inputs, Nu = 1) of the controllers'
    model, the eigen-decomposition of GᵀG (a large common mode — both strokes together change
    the total flow demand — and a small differential mode, the nearly collinear columns), and
    the share of the Newton step (GᵀG)⁻¹Gᵀe each scheme applies along each mode in one sample:
    one sweep of the two coordinate LM steps (algorithm 9), ``SWEEPS`` sweeps, and the joint
    LM step (CNMPC with one iteration), for each Λ = λ I in ``lams``. The quadratic model only:
    what the linearisation predicts, not the nonlinear closed loop.
    """
    from plants.hydrostat import BAR_TO_PA
    from rtctl.apps.hydrostat.reduced_model import HydrostatModel, setpoint_strokes
    from rtctl.control.linear.epsac import Horizons
    from rtctl.control.distributed.plantwide import PlantwidePredictor, SampleContext, references

    model = HydrostatModel(params)
    hz = Horizons(1, 5, 1)
    pred = PlantwidePredictor(model, hz, u_min=12.0, u_max=100.0)
    d = np.array([20.0, 20.0, params.charge_pressure_bar * BAR_TO_PA])
    th = model.theta0
    rows = []
    for k in range(1, len(SP_TIMES)):
        chk = setpoint_strokes(params, SP1[k - 1], SP2[k - 1], 20.0, 20.0, d[2], (float(th[0]), float(th[1])))
        u = np.array([chk.stroke1_pct, chk.stroke2_pct])
        x = model.equilibrium(u, d, th)
        ctx = SampleContext(x, d, th, np.zeros((2, hz.N2)), references(model.output(x), np.array([SP1[k], SP2[k]]), hz, 0.0))
        base, _, G = pred.base_and_jacobian(ctx, u[:, None].copy(), [0, 1])
        e = (ctx.R - base).ravel()
        H = G.T @ G
        ev, vec = np.linalg.eigh(H)  # ascending: [differential, common]
        newton = vec.T @ np.linalg.solve(H, G.T @ e)

        big = np.abs(newton) >= 0.05 * float(np.linalg.norm(newton))  # a mode the set-point change asks for

        def share(step):
            comp = vec.T @ step
            return {"components_pct": [float(v) for v in comp],
                    "share_of_newton": [float(c / n) if b else None for c, n, b in zip(comp, newton, big)]}

        def sweeps(n, lam):
            dl, r_ = np.zeros(2), e.copy()
            for _ in range(n):
                for j in range(2):
                    g = G[:, j]
                    a = float(g @ r_) / (float(g @ g) + lam)
                    dl[j] += a
                    r_ -= g * a
            return dl

        row = {"t_s": SP_TIMES[k], "from_rpm": [SP1[k - 1], SP2[k - 1]], "to_rpm": [SP1[k], SP2[k]],
               "eig_GtG": [float(v) for v in ev], "eigvec_differential": [float(v) for v in vec[:, 0]],
               "newton_components_pct": [float(v) for v in newton]}
        for lam in lams:
            row[f"lam_{lam:g}"] = {"one_sweep": share(sweeps(1, lam)), f"{SWEEPS}_sweeps": share(sweeps(SWEEPS, lam)),
                                   "joint_lm": share(np.linalg.solve(H + lam * np.eye(2), G.T @ e)),
                                   "modes": ["differential", "common"]}
        rows.append(row)
    return {"rows": rows, "note": ("stroke steps [%] along the eigenvectors of GtG and their share of the Newton "
                                   "step (None: the change does not ask for that mode), one sample, quadratic model")}


def _signals(run, loop: str, names=("w1_true[rpm]", "w2_true[rpm]")) -> np.ndarray:
    return np.column_stack([run.signal(f"{loop}.{n}")[1] for n in names])


def _finite_or_none(x):
    return None if x is None or not math.isfinite(x) else float(x)


def _task_exec_ms(run, group: str, names: list[str]) -> np.ndarray:
    raw = run.raw[group]
    idx = [raw.tasks.index(n) for n in names]
    ex = (raw.task_end_ns - raw.task_start_ns)[:, idx].astype(float) / 1e6
    return ex.sum(axis=1)


# ---------------------------------------------------------------------------------------


def run(out_dir: pathlib.Path, progress: Callable[[str], None]) -> dict:
    from rtctl.apps.hydrostat.plots import plot_drls, plot_pair, plot_scaling, plot_tracking
    from rtctl.apps.hydrostat.scaling import DEFAULT_M, linear_fit, measure_drivetrain, profile_drivetrain, scaling
    from rtctl.rig.run import run_scenario
    from rtctl.runtime.recorder import load_run
    from rtctl.rig.scenario import parse_scenario

    params = HydrostatParams()
    progress("PID commissioning: relay tests of the sum and the ratio loop (eq. 4.15-4.16)")
    gains = tune_pid(params)
    scen = parse_scenario(scenario_dict(gains), "<hydrostat-dnmpc reproduction>")
    progress(f"closed loops {', '.join(LOOPS)}: {T_END_S:g} s, 100 ms rate group, simulated clock")
    res = run_scenario(scen, run_dir=out_dir / "run")
    data = load_run(res.result.run_dir)
    t, r1 = data.signal("sp.w1_ref[rpm]")
    r = np.column_stack([r1, data.signal("sp.w2_ref[rpm]")[1]])
    w = {loop: _signals(data, loop) for loop in LOOPS}
    s = {loop: _signals(data, loop, ("stroke1[%]", "stroke2[%]")) for loop in LOOPS}
    m = {loop: loop_metrics(t, w[loop], r) for loop in LOOPS if loop != "hydrox"}

    sp_range = float(r.max() - r.min())

    def rms_of(a_: str, b_: str) -> float:
        return float(np.sqrt(np.mean((w[a_] - w[b_]) ** 2)) / sp_range)

    rms = rms_of("hydro", "hydroc")
    rms_sweeps = rms_of("hydros", "hydroc")
    rms_pairs = {"dnmpc_1sweep_vs_cnmpc_1iter": rms_of("hydro", "hydroc1"),
                 f"dnmpc_{SWEEPS}sweeps_vs_cnmpc_{SWEEPS}iter": rms_of("hydros", "hydroc3"),
                 "dnmpc_1sweep_vs_cnmpc_10iter": rms, f"dnmpc_{SWEEPS}sweeps_vs_cnmpc_10iter": rms_sweeps,
                 "cnmpc_1iter_vs_cnmpc_10iter": rms_of("hydroc1", "hydroc"),
                 "note": "RMS over time and both motors of the speed difference / set-point range"}
    its_q = data.signal("cnmpcq.iterations[1]")[1]
    thesis_loop = {"settling_worst_s": m["hydroq"]["settling_worst_s"],
                   "rms_speed_diff_vs_cnmpc": rms_of("hydroq", "hydroc"),
                   "rms_speed_diff_vs_dnmpc": rms_of("hydroq", "hydro"),
                   "iterations": {"mean": float(np.mean(its_q)), "max": float(np.max(its_q))},
                   "cap_hits": int(np.sum(data.signal("cnmpcq.cap_hit[1]")[1])),
                   "converged_samples": int(np.sum(data.signal("cnmpcq.converged[1]")[1])), "samples": int(its_q.size)}
    group = next(iter(data.raw))
    t_dn = _task_exec_ms(data, group, ["dnmpc1", "dnmpc2"])
    t_cn = _task_exec_ms(data, group, ["cnmpc"])
    t_q = _task_exec_ms(data, group, ["cnmpcq"])
    t_pid = _task_exec_ms(data, group, ["pid"])
    t_lrn = _task_exec_ms(data, group, ["learn1", "learn2"])
    t_sw = _task_exec_ms(data, group, ["dnmpc_it"])

    # theorem 6.2.1 in the shared context (dnmpc_check) and the freeze
    chk = {k_: data.signal(f"dnmpc_check.{k_}")[1] for k_ in ("V_before[rpm^2]", "V_after[rpm^2]",
                                                              "tracking_after[rpm^2]", "penalty[rpm^2]", "tol[rpm^2]",
                                                              "fresh[1]")}
    shared_inc = shared_cost_increases(chk["V_before[rpm^2]"], chk["V_after[rpm^2]"], chk["tol[rpm^2]"])
    tracking_inc = shared_cost_increases(chk["V_before[rpm^2]"], chk["tracking_after[rpm^2]"], chk["tol[rpm^2]"])
    rise = chk["V_after[rpm^2]"] - chk["V_before[rpm^2]"]
    inc_at = t[~(chk["V_after[rpm^2]"] <= chk["V_before[rpm^2]"] + chk["tol[rpm^2]"])]
    freezes = {a_: int(np.sum(data.signal(f"{a_}.frozen[1]")[1]))
               for a_ in ("dnmpc1", "dnmpc2", "learn1", "learn2", "learnm1", "learnm2", "lossy1", "lossy2")}
    freeze_count = freezes["dnmpc1"] + freezes["dnmpc2"]
    shared = {"increases_6_8": shared_inc, "increases_6_11_tracking": tracking_inc, "samples": int(rise.size),
              "samples_with_fresh_messages": int(np.sum(chk["fresh[1]"])),
              "increase_times_s": [float(v) for v in inc_at], "largest_rise_rpm2": float(np.max(rise)),
              "largest_relative_rise": float(np.max(rise / np.maximum(chk["V_before[rpm^2]"], 1e-12))),
              "median_tol_rpm2": float(np.median(chk["tol[rpm^2]"])),
              "median_V_before_rpm2": float(np.median(chk["V_before[rpm^2]"])),
              "freezes": freezes,
              "note": ("dnmpc_check evaluates (6.8) with both agents' n(t) and an independent integrator; agent 1 "
                       "optimised with n2(t-1) (algorithm 9), so its update can raise the shared cost although "
                       "its own check (the freeze) passed")}

    true_B = data.signal("hydrol.damping_true[Nm*s/rad]")[1]
    theta = np.column_stack([data.signal("learn1.theta[Nm*s/rad]")[1], data.signal("learn2.theta[Nm*s/rad]")[1]])
    t_5 = time_to_band(t, theta, true_B)
    inside = np.all(np.abs(theta - true_B[:, None]) <= 0.05 * true_B[:, None], axis=1)
    t_5_first = float(t[np.argmax(inside)]) if inside.any() else None
    theta_m = np.column_stack([data.signal("learnm1.theta[Nm*s/rad]")[1], data.signal("learnm2.theta[Nm*s/rad]")[1]])
    drls_coupled = {"final": theta_m[-1].tolist(), "seconds_to_5pct": time_to_band(t, theta_m, true_B),
                    "max_abs_error_last_20s": float(np.max(np.abs(theta_m[t >= T_END_S - 20] - true_B[-1]))),
                    "settling_worst_s": m["hydrom"]["settling_worst_s"]}

    # communication loss: lossy loop against the loss-free DNMPC loop
    lost = data.signal("lossy1.comm_lost[1]")[1] + data.signal("lossy2.comm_lost[1]")[1]
    dev = np.max(np.abs(w["hydrox"] - w["hydro"]), axis=1)
    after = t >= COMM_LOSS_S[1]
    rec = np.flatnonzero(after & (dev > 1.0))
    comm = {
        "window_s": list(COMM_LOSS_S), "samples_flagged_lost": int(np.sum(lost > 0)),
        "max_deviation_from_lossless_rpm": float(dev.max()),
        "max_deviation_during_loss_rpm": float(dev[(t >= COMM_LOSS_S[0]) & (t < COMM_LOSS_S[1])].max()),
        "recovered_within_1rpm_at_s": float(t[rec[-1] + 1]) if rec.size and rec[-1] + 1 < t.size else float(COMM_LOSS_S[1]),
        "speed_range_rpm": [float(w["hydrox"].min()), float(w["hydrox"].max())],
        "max_tracking_error_rpm": float(np.max(np.abs(w["hydrox"] - r))),
        "max_tracking_error_lossless_rpm": float(np.max(np.abs(w["hydro"] - r))),
        "settling_after_loss": loop_metrics(t, w["hydrox"], r)["events"][2],
    }
    strokes = {loop: [float(s[loop].min()), float(s[loop].max())] for loop in LOOPS}
    cmds = {loop: np.column_stack([data.signal(f"{loop}.stroke1[%]")[1], data.signal(f"{loop}.stroke2[%]")[1]])
            for loop in LOOPS}
    violations = {loop: int(np.sum((cmds[loop] < 12.0 - 1e-9) | (cmds[loop] > 100.0 + 1e-9))) for loop in LOOPS}
    drls_neighbour = neighbour_regressor_share(params)
    sweep_analysis = one_sweep_analysis(params)
    progress(f"scaling: chains of M = {', '.join(map(str, DEFAULT_M))} subsystems")
    rows = scaling(DEFAULT_M, 20, progress)
    progress("drivetrain: DNMPC vs CNMPC per-sample compute, wall and CPU time, side by side")
    side = measure_drivetrain(300, repeats=3)  # headline keys: the first run; min_over_repeats in details
    progress("drivetrain: where each controller's time goes (exclusive CPU per part)")
    where = profile_drivetrain(300)
    fit_dn = linear_fit(rows, "dnmpc_ms")
    fit_cn = linear_fit(rows, "cnmpc_ms")

    def _pc(x):
        return {"mean_ms": float(np.mean(x)), "p50_ms": float(np.percentile(x, 50)), "p99_ms": float(np.percentile(x, 99)),
                "max_ms": float(np.max(x))}

    details = {
        "metrics": m, "pid_gains": {k: vars(v) for k, v in gains.items() if k in ("sum", "ratio")},
        "pid_relay": gains["relay"], "setpoint_range_rpm": sp_range,
        "timing_ms": {"dnmpc_two_agents": _pc(t_dn), "dnmpc_agent1": _pc(_task_exec_ms(data, group, ["dnmpc1"])),
                      "dnmpc_agent2": _pc(_task_exec_ms(data, group, ["dnmpc2"])), "cnmpc": _pc(t_cn), "thesis_cnmpc": _pc(t_q), "pid": _pc(t_pid),
                      "dnmpc_with_drls": _pc(t_lrn), f"dnmpc_{SWEEPS}_sweeps": _pc(t_sw),
                      "note": "simulated clock, perf_counter_ns per task release, on a shared machine (noisy)"},
        "cnmpc_iterations": {"mean": float(np.mean(data.signal("cnmpc.iterations[1]")[1])),
                             "max": float(np.max(data.signal("cnmpc.iterations[1]")[1]))},
        "shared_cost": shared, "rms_speed_diff": rms_pairs, "one_sweep_analysis": sweep_analysis,
        "tuned_one_sweep": {"lam": TUNED_LAM, "dnmpc": {b: m["hydrot"]["settling_worst_s"][b] for b in ("0.02", "0.05")},
                            "cnmpc_one_iteration": {b: m["hydroct"]["settling_worst_s"][b] for b in ("0.02", "0.05")},
                            "rms_vs_cnmpc_one_iteration": rms_of("hydrot", "hydroct"),
                            "freezes": int(np.sum(data.signal("tuned1.frozen[1]")[1])
                                           + np.sum(data.signal("tuned2.frozen[1]")[1])),
                            "note": ("Lambda = lam I in rpm^2 per %^2: the thesis's Lambda = 10 does not say in which "
                                     "units; one sweep per sample as algorithm 9, only the penalty changed")},
        "cnmpc_iterations_by_loop": {lp: {"mean": float(np.mean(data.signal(f"{n}.iterations[1]")[1])),
                                          "max": float(np.max(data.signal(f"{n}.iterations[1]")[1]))}
                                     for lp, n in (("hydroc", "cnmpc"), ("hydroc1", "cnmpc1"), ("hydroc3", "cnmpc3"),
                                                   ("hydroq", "cnmpcq"))},
        "thesis_cnmpc": thesis_loop,
        "dnmpc_sweeps": {"sweeps": SWEEPS, "rms_speed_diff_vs_cnmpc": rms_sweeps,
                         "sweeps_used_mean": float(np.mean(data.signal("dnmpc_it.sweeps[1]")[1]))},
        "drls": {"true_damping": float(true_B[-1]), "final": theta[-1].tolist(), "seconds_to_5pct": t_5,
                 "seconds_to_first_enter_5pct": t_5_first,
                 "max_abs_error_last_20s": float(np.max(np.abs(theta[t >= T_END_S - 20] - true_B[-1]))),
                 "regressor": "torque (eq. 6.26 with the measured pressures): phi_i- = 0", "coupled_model_regressor": drls_coupled,
                 "neighbour_regressor": drls_neighbour},
        "comm_loss": comm, "stroke_range_pct": strokes, "stroke_command_violations": violations,
        "timing_side_by_side_ms": side,
        "timing_profile_m2_us": where,
        "scaling": rows, "scaling_fit": {"dnmpc": fit_dn, "cnmpc": fit_cn,
                                         "dnmpc_slowest_agent": linear_fit(rows, "dnmpc_slowest_agent_ms")},
        "timing_note": ("scaling and timing_side_by_side_ms are thread CPU time; timing_ms is the runtime's wall-clock "
                        "record per release"),
    }
    write_details(out_dir, details)

    loop = lambda name: {"t": t, "w": w[name], "s": s[name], "r": r}  # noqa: E731
    plot_tracking(out_dir / "fig6_5_dnmpc_vs_cnmpc.png",
                  f"Fig. 6.5: DNMPC (solid) vs CNMPC (dashed), relative RMS speed difference {rms:.3f}",
                  [("DNMPC", loop("hydro"), "-"), ("CNMPC", loop("hydroc"), "--")])
    plot_tracking(out_dir / "fig6_5_like_for_like.png",
                  f"DNMPC one sweep (solid) vs CNMPC one LM iteration (dashed): RMS "
                  f"{rms_pairs['dnmpc_1sweep_vs_cnmpc_1iter']:.3f}",
                  [("DNMPC 1 sweep", loop("hydro"), "-"), ("CNMPC 1 iteration", loop("hydroc1"), "--")])
    plot_pair(out_dir / "fig6_6_dnmpc_pid.png", ("Fig. 6.6(a): DNMPC", "Fig. 6.6(b): PID (sum/ratio, relay-tuned)"),
              (loop("hydro"), loop("hydrop")))
    plot_drls(out_dir / "fig6_7_drls.png", t, theta, float(true_B[-1]), 0.05, loop("hydrol"))
    plot_tracking(out_dir / "comm_loss.png",
                  f"DNMPC with all messages lost for {COMM_LOSS_S[1] - COMM_LOSS_S[0]:g} s from {COMM_LOSS_S[0]:g} s "
                  "(solid) vs no loss (dashed)", [("loss", loop("hydrox"), "-"), ("no loss", loop("hydro"), "--")])
    plot_scaling(out_dir / "scaling.png", rows)

    return {
        "dnmpc_settling_s": _finite_or_none(m["hydro"]["settling_worst_s"]["0.02"]),
        "dnmpc_settling_s_5pct": _finite_or_none(m["hydro"]["settling_worst_s"]["0.05"]),
        "dnmpc_sweeps3_settling_s": _finite_or_none(m["hydros"]["settling_worst_s"]["0.02"]),
        "cnmpc_one_iteration_settling_s": _finite_or_none(m["hydroc1"]["settling_worst_s"]["0.02"]),
        "dnmpc_rise_s": _finite_or_none(m["hydro"]["rise_worst_s"]),
        "pid_settling_s": _finite_or_none(m["hydrop"]["settling_worst_s"]["0.02"]),
        "pid_steady_state_error": float(m["hydrop"]["steady_state_error_rpm"]),
        "dnmpc_vs_cnmpc_rms_speed_diff": rms,
        "dnmpc_step_ms_mean": float(np.mean(t_dn)),
        "dnmpc_step_ms_max": float(np.max(t_dn)),
        "cnmpc_step_ms_mean": float(np.mean(t_cn)),
        "cnmpc_step_ms_max": float(np.max(t_cn)),
        "m2_cnmpc_over_dnmpc_mean": float(side["cnmpc_over_dnmpc_mean"]),
        "m2_cnmpc_over_dnmpc_max": float(side["cnmpc_over_dnmpc_max"]),
        "m2_cnmpc_over_dnmpc_traj_states": float(side["cnmpc_over_dnmpc_traj_states"]),
        "m2_thesis_cnmpc_over_dnmpc_mean": float(side["thesis_cnmpc"]["over_dnmpc_mean"]),
        "m2_thesis_cnmpc_over_dnmpc_max": float(side["thesis_cnmpc"]["over_dnmpc_max"]),
        "m2_thesis_cnmpc_iterations_mean": float(side["thesis_cnmpc"]["iterations"]["mean"]),
        "m2_thesis_cnmpc_iterations_max": int(side["thesis_cnmpc"]["iterations"]["max"]),
        "m2_thesis_cnmpc_cap_hits": int(side["thesis_cnmpc"]["cap_hits"]),
        "m2_thesis_cnmpc_traj_states": float(side["thesis_cnmpc"]["traj_states"]),
        "m2_thesis_cnmpc_traj_states_max": float(side["thesis_cnmpc"]["traj_states_max"]),
        "thesis_cnmpc_settling_s": _finite_or_none(m["hydroq"]["settling_worst_s"]["0.02"]),
        "thesis_cnmpc_vs_cnmpc_rms_speed_diff": float(thesis_loop["rms_speed_diff_vs_cnmpc"]),
        "freeze_count": int(freeze_count),
        "shared_cost_increases": int(shared_inc),
        "global_cost_increases": int(tracking_inc),
        "drls_damping_final": [float(v) for v in theta[-1]],
        "drls_seconds_to_5pct": t_5,
        "scaling": [{k_: r_[k_] for k_ in SCALING_KEYS} for r_ in rows],
    }
