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
        "dnmpc_simulations": float(np.mean(calls[0])), "cnmpc_simulations": float(np.mean(calls[1])),
        "cnmpc_iterations_mean": float(np.mean(it_cn)),
        "dnmpc_final_max_error_rpm": err[0][-1], "cnmpc_final_max_error_rpm": err[1][-1],
    }


def measure_drivetrain(samples: int = 300) -> dict:
    """DNMPC (both agents, one exchange) vs CNMPC on two instances of the drivetrain, alternating
    sample by sample, set-points (105, 105) -> (130, 110) -> (100, 120) rpm every 10 s.

    CPU time of the measuring thread; DNMPC as Σ_i t_i (both agents, each timed on its own)
    and max_i t_i; ``cnmpc_over_dnmpc_mean`` / ``_max``: the ratios of the means and of the
    maxima of the per-sample times (the ``m2_cnmpc_over_dnmpc_*`` keys of the reproduction).
    """
    from plants.hydrostat import BAR_TO_PA, Hydrostat, HydrostatParams
    from rtctl.apps.hydrostat.reduced_model import HydrostatModel

    p = HydrostatParams()
    plants = [Hydrostat(p, noise_seed=7), Hydrostat(p, noise_seed=7)]
    models = [HydrostatModel(p), HydrostatModel(p)]
    counters = [SimulationCounter(m) for m in models]
    dn = SequentialDNMPC(models[0], DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1))
    cn = CentralNEPSAC(models[1], CNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])
    outs = [pl.output() for pl in plants]
    work, slowest, t_cn, it_cn = [], [], [], []
    traj = [[], []]
    profile = ((105.0, 105.0), (130.0, 110.0), (100.0, 120.0))
    for k in range(samples):
        w = profile[(k // 100) % 3]
        us = []
        for c in range(2):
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
            else:
                c0 = time.thread_time_ns()
                res = cn.step(k, y, w, d)
                t_cn.append((time.thread_time_ns() - c0) / 1e6)
                it_cn.append(res.iterations)
                u = res.u
            us.append(u)
            traj[c].append(counters[c].take()[0])
        for c in range(2):
            pl = plants[c]
            outs[c] = pl.step(0.1, {pl.in_stroke1: us[c][0], pl.in_stroke2: us[c][1], pl.in_load1: 20.0, pl.in_load2: 20.0})

    def st(v):
        a = np.asarray(v, dtype=float)
        return {"mean_ms": float(a.mean()), "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
                "max_ms": float(a.max())}

    dw, cw = st(work), st(t_cn)
    return {"samples": samples, "clock": "thread CPU time", "dnmpc_work": dw, "dnmpc_slowest_agent": st(slowest),
            "cnmpc": cw, "cnmpc_over_dnmpc_mean": cw["mean_ms"] / dw["mean_ms"],
            "cnmpc_over_dnmpc_max": cw["max_ms"] / dw["max_ms"], "cnmpc_over_dnmpc_median": cw["p50_ms"] / dw["p50_ms"],
            "dnmpc_traj_states": float(np.mean(traj[0])), "cnmpc_traj_states": float(np.mean(traj[1])),
            "cnmpc_over_dnmpc_traj_states": float(np.mean(traj[1]) / np.mean(traj[0])),
            "cnmpc_iterations": {"mean": float(np.mean(it_cn)), "max": int(np.max(it_cn))}}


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
