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
* ``hydros`` — DNMPC with ``SWEEPS`` = 3 exchanges per sample (``hydro_dnmpc``, lemma 6.2.1),
  in details only.

Profile (section 6.3.4: set-point changes, then load steps within ±10 N·m "after 50 s"):
set-points (ω1, ω2) = (105, 105) → (130, 130) at 10 s → (130, 110) at 30 s → (100, 120) at
50 s → (110, 110) at 100 s [rpm]; load 1: 20 → 30 N·m at 70 s; load 2: 20 → 10 N·m at 85 s.

Result keys (the issue's names) and how they are measured (true speeds ``w*_true``; the
sensors add 0.1 rpm noise):

* ``dnmpc_settling_s`` / ``pid_settling_s``: per event (set-point change or load step), the time
  after which both speeds stay within ±2 % of their set-points until the next event — held
  for at least ``HOLD_S`` before it, else the event counts as not settled; the worst event.
  ``null`` if some event never settles (the PID's "settling → ∞").
* ``dnmpc_rise_s``: 10–90 % rise time of every speed whose set-point changed; the worst.
* ``pid_steady_state_error``: |mean(ω − r)| over the last 5 s before each event after the first
  load step, largest over both motors and events [rpm].
* ``dnmpc_vs_cnmpc_rms_speed_diff``: RMS over time and both motors of ω_DNMPC − ω_CNMPC,
  divided by the set-point range (max − min of all set-points, 30 rpm).
* ``dnmpc_step_ms_mean/max``: per release, the execution times of the two agent tasks summed
  (they run one after the other); ``cnmpc_step_ms_*``: the CNMPC task's. Same run, the runtime's
  own per-release records. The machine is shared and noisy: maxima carry its hiccups.
* ``global_cost_increases``: samples at which an agent's update raised the global cost
  (V_after > V_before (1 + 1e-9)), in the DNMPC loop (the other DNMPC loops in details).
* ``drls_damping_final``: the two learned dampings at the end; ``drls_seconds_to_5pct``: the
  time after which both stay within 5 % of the plant's true damping.
* ``scaling``: :mod:`rtctl.apps.hydrostat.scaling` for M = 2, 4, 8, 16, 32.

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
LOOPS = ("hydro", "hydroc", "hydrop", "hydrol", "hydrox", "hydros")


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
        {"name": "cnmpc", "type": "hydro_cnmpc", "period_ms": 100.0, "plant": "hydroc", "setpoints": sp},
        {"name": "pid", "type": "hydro_pid", "period_ms": 100.0, "plant": "hydrop", "setpoints": sp,
         "sum_gains": {"Kp": gains["sum"].Kp, "Ti_s": gains["sum"].Ti_s, "Td_s": gains["sum"].Td_s},
         "ratio_gains": {"Kp": gains["ratio"].Kp, "Ti_s": gains["ratio"].Ti_s, "Td_s": gains["ratio"].Td_s}},
        {"name": "dnmpc_it", "type": "hydro_dnmpc", "period_ms": 100.0, "plant": "hydros", "setpoints": sp,
         "sweeps": SWEEPS},
        _agent("learn1", "hydrol", 1, "learn2", learn_damping=True, damping_init=DRLS_INIT),
        _agent("learn2", "hydrol", 2, "learn1", learn_damping=True, damping_init=DRLS_INIT),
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


def settling_time(t, y, r, t0: float, t1: float, band: float = BAND, hold_s: float = HOLD_S) -> float:
    """Seconds after t0 from which |y_i − r_i| ≤ band·|r_i| for all i until t1 (inf if not
    settled at least ``hold_s`` before t1)."""
    sel = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
    ts, out = t[sel], np.any(np.abs(y[sel] - r[sel]) > band * np.abs(r[sel]), axis=1)
    if not out.any():
        return 0.0
    last = int(np.flatnonzero(out)[-1])
    if last + 1 >= ts.size or ts[last + 1] > t1 - hold_s:
        return math.inf
    return float(ts[last + 1] - t0)


def rise_time(t, y, r, t0: float, t1: float, i: int) -> float | None:
    """10–90 % rise time of output i after a set-point change at t0 (None if it did not change)."""
    k0 = int(np.searchsorted(t, t0 - 1e-9))
    r0, r1 = r[k0 - 1, i], r[k0, i]
    if abs(r1 - r0) < 1.0:
        return None
    sel = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
    f = (y[sel, i] - r0) / (r1 - r0)
    ts = t[sel]
    a = np.flatnonzero(f >= 0.1)
    b = np.flatnonzero(f >= 0.9)
    if a.size == 0 or b.size == 0:
        return math.inf
    return float(ts[b[0]] - ts[a[0]])


def window_stats(t, y, r, t0: float, t1: float, last_s: float = 5.0) -> dict:
    sel = (t >= t1 - last_s - 1e-9) & (t < t1 - 1e-9)
    e = y[sel] - r[sel]
    return {"mean_error_rpm": np.mean(e, axis=0).tolist(), "peak_to_peak_error_rpm": np.ptp(e, axis=0).tolist()}


def loop_metrics(t, y, r) -> dict:
    ends = (*EVENTS_S[1:], T_END_S)
    events = []
    for t0, t1 in zip(EVENTS_S, ends):
        ev = {"t_s": t0, "settling_s": settling_time(t, y, r, t0, t1),
              "rise_s": [rise_time(t, y, r, t0, t1, i) for i in range(2)], **window_stats(t, y, r, t0, t1)}
        events.append(ev)
    settle = [e["settling_s"] for e in events]
    rises = [x for e in events for x in e["rise_s"] if x is not None]
    after_load = [e for e in events if e["t_s"] >= EVENTS_S[3]]
    sse = max(abs(v) for e in after_load for v in e["mean_error_rpm"])
    osc = max(v for e in events for v in e["peak_to_peak_error_rpm"])
    return {"events": events, "settling_worst_s": max(settle), "rise_worst_s": max(rises) if rises else None,
            "steady_state_error_rpm": sse, "oscillation_peak_to_peak_worst_rpm": osc,
            "events_not_settled": [e["t_s"] for e in events if math.isinf(e["settling_s"])]}


def _signals(run, loop: str, names=("w1_true[rpm]", "w2_true[rpm]")) -> np.ndarray:
    return np.column_stack([run.signal(f"{loop}.{n}")[1] for n in names])


def _finite_or_none(x):
    return None if x is None or not math.isfinite(x) else float(x)


def _task_exec_ms(run, group: str, names: list[str]) -> np.ndarray:
    raw = run.raw[group]
    idx = [raw.tasks.index(n) for n in names]
    ex = (raw.task_end_ns - raw.task_start_ns)[:, idx].astype(float) / 1e6
    return ex.sum(axis=1)


def cost_increases(run, agents: list[str], rtol: float = 1e-9) -> int:
    inc = np.zeros(len(run.signal(f"{agents[0]}.V_before[rpm^2]")[1]), dtype=bool)
    for a in agents:
        vb = run.signal(f"{a}.V_before[rpm^2]")[1]
        va = run.signal(f"{a}.V_after[rpm^2]")[1]
        inc |= va > vb + rtol * np.abs(vb)
    return int(inc.sum())


def time_to_band(t, est: np.ndarray, true: np.ndarray, band: float = 0.05) -> float | None:
    """First time after which every estimate stays within ±band of the true value."""
    out = np.any(np.abs(est - true[:, None]) > band * np.abs(true[:, None]), axis=1)
    if not out.any():
        return 0.0
    last = int(np.flatnonzero(out)[-1])
    return None if last + 1 >= t.size else float(t[last + 1])


# ---------------------------------------------------------------------------------------


def run(out_dir: pathlib.Path, progress: Callable[[str], None]) -> dict:
    from rtctl.apps.hydrostat.plots import plot_drls, plot_pair, plot_scaling, plot_tracking
    from rtctl.apps.hydrostat.scaling import DEFAULT_M, linear_fit, measure_drivetrain, scaling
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
    m = {loop: loop_metrics(t, w[loop], r) for loop in ("hydro", "hydroc", "hydrop", "hydrol", "hydros")}

    sp_range = float(r.max() - r.min())
    rms = float(np.sqrt(np.mean((w["hydro"] - w["hydroc"]) ** 2)) / sp_range)
    rms_sweeps = float(np.sqrt(np.mean((w["hydros"] - w["hydroc"]) ** 2)) / sp_range)
    group = next(iter(data.raw))
    t_dn = _task_exec_ms(data, group, ["dnmpc1", "dnmpc2"])
    t_cn = _task_exec_ms(data, group, ["cnmpc"])
    t_pid = _task_exec_ms(data, group, ["pid"])
    t_lrn = _task_exec_ms(data, group, ["learn1", "learn2"])
    t_sw = _task_exec_ms(data, group, ["dnmpc_it"])

    true_B = data.signal("hydrol.damping_true[Nm*s/rad]")[1]
    theta = np.column_stack([data.signal("learn1.theta[Nm*s/rad]")[1], data.signal("learn2.theta[Nm*s/rad]")[1]])
    t_5 = time_to_band(t, theta, true_B)
    inside = np.all(np.abs(theta - true_B[:, None]) <= 0.05 * true_B[:, None], axis=1)
    t_5_first = float(t[np.argmax(inside)]) if inside.any() else None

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
    # agent 2's V before its update vs agent 1's V after: equal up to the newer n2(t) agent 2
    # has (agent 1 predicts with n2(t−1), algorithm 9), and the copies' drift after a loss
    cons = {}
    for a in ("dnmpc", "learn", "lossy"):
        diff = np.abs(data.signal(f"{a}2.V_before[rpm^2]")[1] - data.signal(f"{a}1.V_after[rpm^2]")[1])
        cons[a] = {"max_rpm2": float(diff.max()), "median_rpm2": float(np.median(diff)),
                   "median_V_rpm2": float(np.median(data.signal(f"{a}1.V_after[rpm^2]")[1]))}

    progress(f"scaling: chains of M = {', '.join(map(str, DEFAULT_M))} subsystems")
    rows = scaling(DEFAULT_M, 20, progress)
    progress("drivetrain: DNMPC vs CNMPC per-sample compute, wall and CPU time, side by side")
    side = measure_drivetrain(300)
    fit_dn = linear_fit(rows, "dnmpc_ms")
    fit_cn = linear_fit(rows, "cnmpc_ms")

    def _pc(x):
        return {"mean_ms": float(np.mean(x)), "p50_ms": float(np.percentile(x, 50)), "p99_ms": float(np.percentile(x, 99)),
                "max_ms": float(np.max(x))}

    details = {
        "metrics": m, "pid_gains": {k: vars(v) for k, v in gains.items() if k in ("sum", "ratio")},
        "pid_relay": gains["relay"], "setpoint_range_rpm": sp_range,
        "timing_ms": {"dnmpc_two_agents": _pc(t_dn), "dnmpc_agent1": _pc(_task_exec_ms(data, group, ["dnmpc1"])),
                      "dnmpc_agent2": _pc(_task_exec_ms(data, group, ["dnmpc2"])), "cnmpc": _pc(t_cn), "pid": _pc(t_pid),
                      "dnmpc_with_drls": _pc(t_lrn), f"dnmpc_{SWEEPS}_sweeps": _pc(t_sw),
                      "note": "simulated clock, perf_counter_ns per task release, on a shared machine (noisy)"},
        "cnmpc_iterations": {"mean": float(np.mean(data.signal("cnmpc.iterations[1]")[1])),
                             "max": float(np.max(data.signal("cnmpc.iterations[1]")[1]))},
        "global_cost_increases": {"dnmpc": cost_increases(data, ["dnmpc1", "dnmpc2"]),
                                  "dnmpc_drls": cost_increases(data, ["learn1", "learn2"]),
                                  "dnmpc_comm_loss": cost_increases(data, ["lossy1", "lossy2"]),
                                  "freezes": {a: float(np.sum(data.signal(f"{a}.frozen[1]")[1]))
                                              for a in ("dnmpc1", "dnmpc2", "learn1", "learn2", "lossy1", "lossy2")},
                                  "agent2_before_vs_agent1_after": cons},
        "dnmpc_sweeps": {"sweeps": SWEEPS, "rms_speed_diff_vs_cnmpc": rms_sweeps,
                         "sweeps_used_mean": float(np.mean(data.signal("dnmpc_it.sweeps[1]")[1]))},
        "drls": {"true_damping": float(true_B[-1]), "final": theta[-1].tolist(), "seconds_to_5pct": t_5,
                 "seconds_to_first_enter_5pct": t_5_first,
                 "max_abs_error_last_20s": float(np.max(np.abs(theta[t >= T_END_S - 20] - true_B[-1])))},
        "comm_loss": comm, "stroke_range_pct": strokes, "stroke_command_violations": violations,
        "timing_side_by_side_ms": side,
        "scaling": rows, "scaling_fit": {"dnmpc": fit_dn, "cnmpc": fit_cn,
                                         "dnmpc_cpu": linear_fit(rows, "dnmpc_cpu_ms"), "cnmpc_cpu": linear_fit(rows, "cnmpc_cpu_ms")},
    }
    write_details(out_dir, details)

    loop = lambda name: {"t": t, "w": w[name], "s": s[name], "r": r}  # noqa: E731
    plot_tracking(out_dir / "fig6_5_dnmpc_vs_cnmpc.png",
                  f"Fig. 6.5: DNMPC (solid) vs CNMPC (dashed), relative RMS speed difference {rms:.3f}",
                  [("DNMPC", loop("hydro"), "-"), ("CNMPC", loop("hydroc"), "--")])
    plot_pair(out_dir / "fig6_6_dnmpc_pid.png", ("Fig. 6.6(a): DNMPC", "Fig. 6.6(b): PID (sum/ratio, relay-tuned)"),
              (loop("hydro"), loop("hydrop")))
    plot_drls(out_dir / "fig6_7_drls.png", t, theta, float(true_B[-1]), 0.05, loop("hydrol"))
    plot_tracking(out_dir / "comm_loss.png",
                  f"DNMPC with all messages lost for {COMM_LOSS_S[1] - COMM_LOSS_S[0]:g} s from {COMM_LOSS_S[0]:g} s "
                  "(solid) vs no loss (dashed)", [("loss", loop("hydrox"), "-"), ("no loss", loop("hydro"), "--")])
    plot_scaling(out_dir / "scaling.png", rows)

    return {
        "dnmpc_settling_s": _finite_or_none(m["hydro"]["settling_worst_s"]),
        "dnmpc_rise_s": _finite_or_none(m["hydro"]["rise_worst_s"]),
        "pid_settling_s": _finite_or_none(m["hydrop"]["settling_worst_s"]),
        "pid_steady_state_error": float(m["hydrop"]["steady_state_error_rpm"]),
        "dnmpc_vs_cnmpc_rms_speed_diff": rms,
        "dnmpc_step_ms_mean": float(np.mean(t_dn)),
        "dnmpc_step_ms_max": float(np.max(t_dn)),
        "cnmpc_step_ms_mean": float(np.mean(t_cn)),
        "cnmpc_step_ms_max": float(np.max(t_cn)),
        "global_cost_increases": details["global_cost_increases"]["dnmpc"],
        "drls_damping_final": [float(v) for v in theta[-1]],
        "drls_seconds_to_5pct": t_5,
        "scaling": [{"M": r_["M"], "dnmpc_ms": r_["dnmpc_ms"], "cnmpc_ms": r_["cnmpc_ms"]} for r_ in rows],
    }
