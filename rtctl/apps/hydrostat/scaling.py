"""Per-sample compute of DNMPC and CNMPC on the chain of M subsystems (remark 6.2.1).

For each M both controllers (same tuning as the drivetrain: N1 = 1, N2 = 5, Nu = 1, Λ = 10,
DNMPC one exchange per sample, CNMPC iterated to ``tol_u`` or 10 iterations) run in closed
loop on their own copy of the chain (the plant is the same model with 4× finer RK4 steps),
alternating sample by sample so that both see the same machine load. From sample 3 on, the
odd subsystems' set-points are +10 rpm and the even ones' −10 rpm (the controllers have work
to do at every sample while the chain settles).

Everything is CPU time of the measuring thread (``time.thread_time_ns``: other processes
taking the CPU away do not count), per sample, then mean and max over the samples:

* ``dnmpc_work_ms``: Σ_i t_i, every agent's own update (receive, observe, optimise, commit)
  timed separately — the total work of algorithm 9, what one processor running all agents
  spends (``dnmpc_ms``, kept for continuity, is the same sum);
* ``dnmpc_slowest_agent_ms``: max_i t_i — what the slowest node spends when every agent has
  its own processor (it is *not* the latency: algorithm 9 is sequential);
* ``dnmpc_latency_ms``: the latency of the schedule actually run, sequential: Σ_i t_i
  + (M − 1)·``hop_ms`` message hops. Run in one process the hop is an in-memory hand-over
  (``hop_ms`` = 0, the default); ``dnmpc_latency_can_ms`` charges one 500 kbit/s CAN frame
  (``CAN_HOP_MS`` = 0.25 ms, DESIGN.md) per hop, the agents on separate ECUs;
* ``cnmpc_ms``: the centralised controller's step;
* ``*_traj_states``: simulated trajectory samples × model states per controller sample
  (Σ over every simulation of batch size × horizon samples × n_x, the copies' one-sample
  advances included): the work independent of the hardware.
"""

from __future__ import annotations

import time

import numpy as np

from plants.hydrostat_chain import ChainParams, chain_model
from rtctl.control.distributed.cnmpc import CentralNEPSAC, CNMPCConfig
from rtctl.control.distributed.dnmpc import DNMPCConfig, SequentialDNMPC

DEFAULT_M = (2, 4, 8, 16, 32)
THESIS_CNMPC = CNMPCConfig(variant="thesis")  # tol_u 1e-3 %, safety cap 1000 iterations, DAQP
CAN_HOP_MS = 0.25  # one 8-byte frame at 500 kbit/s on the wire (DESIGN.md)


class SimulationCounter:
    """Counts trajectory samples × states a model simulates (wraps its public methods)."""

    def __init__(self, model):
        self.count = 0
        self.calls = 0
        sim, adv, nx = model.simulate, model.advance, model.n_states

        def simulate(x, U, d=None, theta=None):
            U = np.asarray(U)
            self.count += U.shape[0] * U.shape[1] * nx
            self.calls += 1
            return sim(x, U, d, theta)

        def advance(x, u, d=None, theta=None):
            self.count += nx
            self.calls += 1
            return adv(x, u, d, theta)

        object.__setattr__(model, "simulate", simulate)  # models may be frozen dataclasses
        object.__setattr__(model, "advance", advance)

    def take(self) -> tuple[int, int]:
        c, n = self.count, self.calls
        self.count = self.calls = 0
        return c, n


def _stats(a) -> tuple[float, float]:
    a = np.asarray(a, dtype=float)
    return float(a.mean()), float(a.max())


def measure(M: int, samples: int = 30, hop_ms: float = 0.0) -> dict:
    p = ChainParams(M)
    models = [chain_model(p, n_substeps=4), chain_model(p, n_substeps=4)]
    counters = [SimulationCounter(m) for m in models]
    plants = [chain_model(p, n_substeps=16), chain_model(p, n_substeps=16)]
    x = [plants[0].x0.copy(), plants[1].x0.copy()]
    d = models[0].d0
    dn = SequentialDNMPC(models[0], DNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    cn = CentralNEPSAC(models[1], CNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    y0 = models[0].output(models[0].x0)
    step = np.where(np.arange(M) % 2 == 0, 10.0, -10.0)
    work, slowest, t_cn, it_cn, err = [], [], [], [], [[], []]
    traj, calls = [[], []], [[], []]
    for k in range(samples):
        w = y0 + (step if k >= 3 else 0.0)
        # DNMPC: algorithm 9, every agent timed on its own
        y = plants[0].output(x[0])
        ts = []
        for a in dn.order:
            c0 = time.thread_time_ns()
            dn.run_agent(a, k, float(y[a]), w, d)
            ts.append(time.thread_time_ns() - c0)
        u = np.array([dn.agents[a].u_cur[a] for a in range(M)])
        work.append(sum(ts) / 1e6)
        slowest.append(max(ts) / 1e6)
        x[0] = plants[0].advance(x[0], u, d)
        err[0].append(float(np.max(np.abs(y - w))))
        # CNMPC
        y = plants[1].output(x[1])
        c0 = time.thread_time_ns()
        res = cn.step(k, y, w, d)
        t_cn.append((time.thread_time_ns() - c0) / 1e6)
        it_cn.append(res.iterations)
        x[1] = plants[1].advance(x[1], res.u, d)
        err[1].append(float(np.max(np.abs(y - w))))
        for c in range(2):
            n_ts, n_calls = counters[c].take()
            traj[c].append(n_ts)
            calls[c].append(n_calls)
    wk, wk_max = _stats(work)
    sl, sl_max = _stats(slowest)
    cm, cm_max = _stats(t_cn)
    lat = np.array(work) + (M - 1) * hop_ms
    lat_can = np.array(work) + (M - 1) * CAN_HOP_MS
    return {
        "M": M, "samples": samples, "clock": "thread CPU time",
        "dnmpc_ms": wk, "dnmpc_max_ms": wk_max,
        "dnmpc_work_ms": wk, "dnmpc_work_max_ms": wk_max,
        "dnmpc_slowest_agent_ms": sl, "dnmpc_slowest_agent_max_ms": sl_max,
        "dnmpc_latency_ms": float(lat.mean()), "dnmpc_latency_max_ms": float(lat.max()), "hop_ms": hop_ms,
        "dnmpc_latency_can_ms": float(lat_can.mean()), "dnmpc_latency_can_max_ms": float(lat_can.max()),
        "cnmpc_ms": cm, "cnmpc_max_ms": cm_max,
        "cnmpc_over_dnmpc_work": cm / wk, "cnmpc_over_dnmpc_slowest_agent": cm / sl,
        "cnmpc_over_dnmpc_latency_can": cm / float(lat_can.mean()),
        "dnmpc_traj_states": float(np.mean(traj[0])), "cnmpc_traj_states": float(np.mean(traj[1])),
        "dnmpc_traj_states_max": float(np.max(traj[0])), "cnmpc_traj_states_max": float(np.max(traj[1])),
        "cnmpc_over_dnmpc_traj_states": float(np.mean(traj[1]) / np.mean(traj[0])),
        "dnmpc_simulations": float(np.mean(calls[0])), "cnmpc_simulations": float(np.mean(calls[1])),
        "cnmpc_iterations_mean": float(np.mean(it_cn)),
        "dnmpc_final_max_error_rpm": err[0][-1], "cnmpc_final_max_error_rpm": err[1][-1],
    }


def measure_drivetrain(samples: int = 300, repeats: int = 1, with_thesis: bool = True) -> dict:
    """DNMPC (both agents, one exchange) vs CNMPC on two instances of the drivetrain, alternating
    sample by sample, set-points (105, 105) -> (130, 110) -> (100, 120) rpm every 10 s.

    CPU time of the measuring thread; DNMPC as Σ_i t_i (both agents, each timed on its own)
    and max_i t_i; ``cnmpc_over_dnmpc_mean`` / ``_max``: the ratios of the means and of the
    maxima of the per-sample times (the ``m2_cnmpc_over_dnmpc_*`` keys of the reproduction).
    With ``repeats`` > 1 the same deterministic run is repeated from scratch; the headline
    figures stay those of the first run, and ``min_over_repeats`` adds, per sample, the least
    CPU time any repetition took (what the computation costs without other processes' cache
    and core contention, which a shared machine adds to some samples at random).

    Independent of the hardware: ``*_traj_states``, simulated trajectory samples × states per
    sample. Each DNMPC agent holds the plant-wide model (remark 6.2.1; the cooperative cost
    needs G_ji, the effect of its input on every output, eq. 6.10) and the drivetrain's three
    states are all shared (ω1, ω2 and the one high-pressure line P1 both motors load), so an
    agent has no smaller local model to simulate: per agent, its copy advanced one sample
    (1 × 3), base + its G column (2 × 5 × 3) and the candidate of the freeze check (1 × 5 × 3),
    48, i.e. 96 per sample. CNMPC per LM iterate: its two G columns (2 × 5 × 3), the candidate
    (1 × 5 × 3) and, at the first iterate only, the base (1 × 5 × 3; later bases are the
    accepted candidates, ``cnmpc_bases_reused``); ``cnmpc_traj_states_if_base_resimulated``
    is the count of the implementation before that reuse.

    A third controller alternates with the two, on its own drivetrain, in the same run:
    ``THESIS_CNMPC``, the CNMPC as section 6.2.1 describes it (NEPSAC iterated until the step is
    below ``tol_u``, each step a QP by DAQP; ``thesis_max_iter`` a safety cap, its hits counted).
    Its figures are in ``thesis_cnmpc``: not a like-for-like comparator of algorithm 9's one step
    per agent, but the test of whether the thesis's 10× comes from iterating to convergence with
    a QP solver. The first two controllers' figures are computed exactly as before it was added
    (``with_thesis=False`` leaves it out; the two controllers' counts do not change).
    """
    from plants.hydrostat import BAR_TO_PA, Hydrostat, HydrostatParams
    from rtctl.apps.hydrostat.reduced_model import HydrostatModel

    def once():
        p = HydrostatParams()
        plants = [Hydrostat(p, noise_seed=7) for _ in range(3)]
        models = [HydrostatModel(p) for _ in range(3)]
        counters = [SimulationCounter(m) for m in models]
        dn = SequentialDNMPC(models[0], DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1))
        cn = CentralNEPSAC(models[1], CNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
        th = CentralNEPSAC(models[2], THESIS_CNMPC, u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
        outs = [pl.output() for pl in plants]
        work, slowest, t_cn, it_cn = [], [], [], []
        t_th, it_th, cap_th, guard_th = [], [], [], []
        traj = [[], [], []]
        reused = []  # CNMPC iterates whose base was the accepted candidate (not simulated again)
        profile = ((105.0, 105.0), (130.0, 110.0), (100.0, 120.0))
        per_traj = models[1].n_states * DNMPCConfig().horizons.N2
        n_ctrl = 3 if with_thesis else 2
        for k in range(samples):
            w = profile[(k // 100) % 3]
            us = []
            for c in range(n_ctrl):
                o, pl = outs[c], plants[c]
                y = [o[f"{pl.prefix}.w1[rpm]"], o[f"{pl.prefix}.w2[rpm]"]]
                d = [o[f"{pl.prefix}.load1_meas[Nm]"], o[f"{pl.prefix}.load2_meas[Nm]"], o[f"{pl.prefix}.p_lp[bar]"] * BAR_TO_PA]
                if c == 0:
                    ts = []
                    for a in dn.order:
                        c0 = time.thread_time_ns()
                        dn.run_agent(a, k, float(y[a]), w, d)
                        ts.append(time.thread_time_ns() - c0)
                    work.append(sum(ts) / 1e6)
                    slowest.append(max(ts) / 1e6)
                    u = [dn.agents[0].u_cur[0], dn.agents[1].u_cur[1]]
                elif c == 1:
                    c0 = time.thread_time_ns()
                    res = cn.step(k, y, w, d)
                    t_cn.append((time.thread_time_ns() - c0) / 1e6)
                    it_cn.append(res.iterations)
                    reused.append(min(len(res.cost_trace) - 1, res.iterations - 1))
                    u = res.u
                else:
                    c0 = time.thread_time_ns()
                    res = th.step(k, y, w, d)
                    t_th.append((time.thread_time_ns() - c0) / 1e6)
                    it_th.append(res.iterations)
                    cap_th.append(res.cap_hit)
                    guard_th.append(res.guard_fired)
                    u = res.u
                us.append(u)
                traj[c].append(counters[c].take()[0])
            for c in range(n_ctrl):
                pl = plants[c]
                outs[c] = pl.step(0.1, {pl.in_stroke1: us[c][0], pl.in_stroke2: us[c][1], pl.in_load1: 20.0, pl.in_load2: 20.0})

        return work, slowest, t_cn, it_cn, traj, reused, per_traj, (t_th, it_th, cap_th, guard_th)

    runs = [once() for _ in range(repeats)]
    work, slowest, t_cn, it_cn, traj, reused, per_traj, _ = runs[0]

    def st(v):
        a = np.asarray(v, dtype=float)
        return {"mean_ms": float(a.mean()), "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
                "max_ms": float(a.max())}

    dw, cw = st(work), st(t_cn)
    thesis = _thesis_figures(runs, dw, cw, traj, st) if with_thesis else None
    return {"samples": samples, "clock": "thread CPU time", "dnmpc_work": dw, "dnmpc_slowest_agent": st(slowest),
            "cnmpc": cw, "cnmpc_over_dnmpc_mean": cw["mean_ms"] / dw["mean_ms"],
            "cnmpc_over_dnmpc_max": cw["max_ms"] / dw["max_ms"], "cnmpc_over_dnmpc_median": cw["p50_ms"] / dw["p50_ms"],
            "dnmpc_traj_states": float(np.mean(traj[0])), "cnmpc_traj_states": float(np.mean(traj[1])),
            "dnmpc_traj_states_max": float(np.max(traj[0])), "cnmpc_traj_states_max": float(np.max(traj[1])),
            "cnmpc_over_dnmpc_traj_states": float(np.mean(traj[1]) / np.mean(traj[0])),
            "cnmpc_over_dnmpc_traj_states_max": float(np.max(traj[1]) / np.max(traj[0])),
            "cnmpc_bases_reused": float(np.mean(reused)),
            "cnmpc_traj_states_if_base_resimulated": float(np.mean(np.array(traj[1]) + per_traj * np.array(reused))),
            "cnmpc_iterations": {"mean": float(np.mean(it_cn)), "max": int(np.max(it_cn))},
            **({"thesis_cnmpc": thesis} if with_thesis else {}),
            **({"min_over_repeats": _min_over(runs)} if repeats > 1 else {})}


def _thesis_figures(runs, dw: dict, cw: dict, traj, st) -> dict:
    """The thesis-reading CNMPC's figures of :func:`measure_drivetrain` (first run; per-sample
    minimum over the repeats in ``min_over_repeats``)."""
    t_th, it_th, cap_th, guard_th = runs[0][7]
    tw = st(t_th)
    thesis = {"config": {"variant": THESIS_CNMPC.variant, "tol_u_pct": THESIS_CNMPC.tol_u,
                         "safety_cap_iterations": THESIS_CNMPC.thesis_max_iter, "qp_solver": THESIS_CNMPC.qp_solver},
              "cpu": tw, "over_dnmpc_mean": tw["mean_ms"] / dw["mean_ms"], "over_dnmpc_max": tw["max_ms"] / dw["max_ms"],
              "over_dnmpc_median": tw["p50_ms"] / dw["p50_ms"],
              "over_lm_cnmpc_mean": tw["mean_ms"] / cw["mean_ms"], "over_lm_cnmpc_max": tw["max_ms"] / cw["max_ms"],
              "iterations": {"mean": float(np.mean(it_th)), "p50": float(np.median(it_th)), "max": int(np.max(it_th))},
              "cap_hits": int(np.sum(cap_th)), "guard_fired": int(np.sum(guard_th)),
              "traj_states": float(np.mean(traj[2])), "traj_states_max": float(np.max(traj[2])),
              "over_dnmpc_traj_states": float(np.mean(traj[2]) / np.mean(traj[0])),
              "over_dnmpc_traj_states_max": float(np.max(traj[2]) / np.max(traj[0]))}
    if len(runs) > 1:
        tmin = np.min(np.array([r[7][0] for r in runs]), axis=0)
        dmin = np.min(np.array([r[0] for r in runs]), axis=0)
        thesis["min_over_repeats"] = {"mean_ms": float(tmin.mean()), "max_ms": float(tmin.max()),
                                      "over_dnmpc_mean": float(tmin.mean() / dmin.mean()),
                                      "over_dnmpc_max": float(tmin.max() / dmin.max())}
    return thesis


def _min_over(runs) -> dict:
    """Per-sample minimum CPU time over repeated identical runs, its mean and max, both ratios."""
    dn = np.min(np.array([r[0] for r in runs]), axis=0)
    cn = np.min(np.array([r[2] for r in runs]), axis=0)
    return {"repeats": len(runs), "dnmpc_work_mean_ms": float(dn.mean()), "dnmpc_work_max_ms": float(dn.max()),
            "cnmpc_mean_ms": float(cn.mean()), "cnmpc_max_ms": float(cn.max()),
            "cnmpc_over_dnmpc_mean": float(cn.mean() / dn.mean()), "cnmpc_over_dnmpc_max": float(cn.max() / dn.max())}


def scaling(Ms=DEFAULT_M, samples: int = 30, progress=lambda msg: None) -> list[dict]:
    rows = []
    for M in Ms:
        progress(f"scaling: M = {M}")
        rows.append(measure(int(M), samples))
    return rows


def linear_fit(rows: list[dict], key: str) -> dict:
    """Least-squares t = a + b M and the log-log slope of t(M) (1 = linear growth)."""
    M = np.array([r["M"] for r in rows], dtype=float)
    t = np.array([r[key] for r in rows], dtype=float)
    A = np.vstack([np.ones_like(M), M]).T
    coef, *_ = np.linalg.lstsq(A, t, rcond=None)
    pred = A @ coef
    r2 = 1.0 - float(np.sum((t - pred) ** 2) / np.sum((t - t.mean()) ** 2)) if t.size > 2 else float("nan")
    slope = float(np.polyfit(np.log(M), np.log(t), 1)[0])
    return {"intercept_ms": float(coef[0]), "ms_per_subsystem": float(coef[1]), "r2_linear": r2, "loglog_slope": slope}


# ---------------------------------------------------------------------------------------
# where the time goes (drivetrain, both controllers in one run)
# ---------------------------------------------------------------------------------------

PROFILE_PARTS = ("rk4_kernel", "model_call", "prediction_wrapper", "jacobian_assembly", "cost_eval", "lm_solve",
                 "bookkeeping")


class ExclusiveTimer:
    """Exclusive thread-CPU time per named part: a wrapped call's time minus that of the wrapped
    calls inside it (a stack), so the parts add up to the total. ``parts``: the names reported
    even when never called (a part not named there is added at its first call)."""

    def __init__(self, parts: tuple = PROFILE_PARTS):
        self.parts = tuple(parts)
        self.t = dict.fromkeys(self.parts, 0)
        self.stack: list[list] = []

    def wrap(self, part: str, fn):
        def timed(*a, **kw):
            frame = [0]
            self.stack.append(frame)
            c0 = time.thread_time_ns()
            try:
                return fn(*a, **kw)
            finally:
                dt = time.thread_time_ns() - c0
                self.stack.pop()
                self.t[part] = self.t.get(part, 0) + dt - frame[0]
                if self.stack:
                    self.stack[-1][0] += dt
        return timed

    def take(self) -> dict:
        t, self.t = self.t, dict.fromkeys(self.parts, 0)
        return t


def _instrument(timer: ExclusiveTimer, model, preds) -> None:
    kernel = "_rk4" if hasattr(model, "_rk4") else "_simulate"  # HydrostatModel: the scalar kernel proper
    object.__setattr__(model, kernel, timer.wrap("rk4_kernel", getattr(model, kernel)))
    object.__setattr__(model, "simulate", timer.wrap("model_call", model.simulate))
    object.__setattr__(model, "advance", timer.wrap("model_call", model.advance))
    for p in preds:
        p.predict = timer.wrap("prediction_wrapper", p.predict)
        p.cost = timer.wrap("cost_eval", p.cost)
        p.base_and_jacobian = timer.wrap("jacobian_assembly", p.base_and_jacobian)


def profile_drivetrain(samples: int = 300) -> dict:
    """Where DNMPC's and CNMPC's time goes on the drivetrain (the ``m2_*`` comparison's loop).

    Same scenario as :func:`measure_drivetrain`, both controllers alternating in one run, every
    call of the model, the predictor and the LM step timed on thread CPU time, exclusive:

    * ``rk4_kernel``: the model's RK4 (scalar arithmetic, the simulation proper:
      ``HydrostatModel._rk4`` on Python floats; before branch dnmpcfast21 the timed kernel was
      ``_simulate``, which also converted its arrays to lists and back);
    * ``model_call``: the model's public ``simulate`` / ``advance`` (argument checks, θ rows, the
      array ↔ list conversions around the kernel);
    * ``prediction_wrapper``: input trajectories from moves, disturbance added, window cut;
    * ``jacobian_assembly``: the perturbed batch and G from finite differences (its simulation
      is counted above);
    * ``cost_eval``: (6.11) on predictions;
    * ``lm_solve``: the LM / QP step (scalar division for an agent, 2×2 solve or DAQP for CNMPC,
      a QP at every step for the thesis-reading CNMPC ``THESIS_CNMPC``, the third controller);
    * ``bookkeeping``: everything else — messages, model-copy state, disturbance estimates,
      references, contexts, the freeze / LM acceptance logic.

    The timers themselves cost about 1 µs per wrapped call (counted in the caller's part), so
    absolute figures are a little above the unprofiled ones; the ratios are what to read.
    """
    import rtctl.control.distributed.cnmpc as cnmpc_mod
    import rtctl.control.distributed.dnmpc as dnmpc_mod
    from plants.hydrostat import BAR_TO_PA, Hydrostat, HydrostatParams
    from rtctl.apps.hydrostat.reduced_model import HydrostatModel

    p = HydrostatParams()
    plants = [Hydrostat(p, noise_seed=7) for _ in range(3)]
    models = [HydrostatModel(p) for _ in range(3)]
    dn = SequentialDNMPC(models[0], DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1))
    cn = CentralNEPSAC(models[1], CNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    th = CentralNEPSAC(models[2], THESIS_CNMPC, u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    timers = [ExclusiveTimer(), ExclusiveTimer(), ExclusiveTimer()]
    _instrument(timers[0], models[0], [a.pred for a in dn.agents])
    _instrument(timers[1], models[1], [cn.pred])
    _instrument(timers[2], models[2], [th.pred])
    saved = (dnmpc_mod.lm_step, cnmpc_mod.lm_step, cnmpc_mod.qp_lm_step)
    sums = [dict.fromkeys(PROFILE_PARTS, 0) for _ in range(3)]
    totals = [0, 0, 0]
    outs = [pl.output() for pl in plants]
    profile = ((105.0, 105.0), (130.0, 110.0), (100.0, 120.0))
    try:
        for k in range(samples):
            w = profile[(k // 100) % 3]
            for c in range(3):
                o, pl = outs[c], plants[c]
                y = [o[f"{pl.prefix}.w1[rpm]"], o[f"{pl.prefix}.w2[rpm]"]]
                d = [o[f"{pl.prefix}.load1_meas[Nm]"], o[f"{pl.prefix}.load2_meas[Nm]"], o[f"{pl.prefix}.p_lp[bar]"] * BAR_TO_PA]
                lm = timers[c].wrap("lm_solve", saved[min(c, 1)])
                dnmpc_mod.lm_step, cnmpc_mod.lm_step = lm, lm
                cnmpc_mod.qp_lm_step = timers[c].wrap("lm_solve", saved[2])
                c0 = time.thread_time_ns()
                if c == 0:
                    for a in dn.order:
                        dn.run_agent(a, k, float(y[a]), w, d)
                    u = [dn.agents[0].u_cur[0], dn.agents[1].u_cur[1]]
                elif c == 1:
                    u = cn.step(k, y, w, d).u
                else:
                    u = th.step(k, y, w, d).u
                totals[c] += time.thread_time_ns() - c0
                parts = timers[c].take()
                for key in PROFILE_PARTS:
                    sums[c][key] += parts[key]
                outs[c] = pl.step(0.1, {pl.in_stroke1: u[0], pl.in_stroke2: u[1], pl.in_load1: 20.0, pl.in_load2: 20.0})
    finally:
        dnmpc_mod.lm_step, cnmpc_mod.lm_step, cnmpc_mod.qp_lm_step = saved
    out = {"samples": samples, "clock": "thread CPU time, exclusive per part", "unit": "us per sample"}
    for c, name in enumerate(("dnmpc", "cnmpc", "thesis_cnmpc")):
        parts = {k: sums[c][k] / samples / 1e3 for k in PROFILE_PARTS if k != "bookkeeping"}
        total = totals[c] / samples / 1e3
        parts["bookkeeping"] = total - sum(parts.values())
        out[name] = {"total_us": total, **{f"{k}_us": v for k, v in parts.items()}}
    for name in ("cnmpc", "thesis_cnmpc"):
        out[f"{name}_over_dnmpc"] = {k: out[name][k] / out["dnmpc"][k] if out["dnmpc"][k] > 0 else None
                                     for k in out["dnmpc"]}
    return out
