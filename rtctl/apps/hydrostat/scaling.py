"""Per-sample compute of DNMPC and CNMPC on the chain of M subsystems (remark 6.2.1).

For each M both controllers (same tuning as the drivetrain: N1 = 1, N2 = 5, Nu = 1, Λ = 10,
DNMPC one exchange per sample, CNMPC iterated to ``tol_u`` or 10 iterations) run in closed
loop on their own copy of the chain (the plant is the same model with 4× finer RK4 steps),
alternating sample by sample so that both see the same machine load. From sample 3 on, the
odd subsystems' set-points are +10 rpm and the even ones' −10 rpm (the controllers have work
to do at every sample while the chain settles). Each controller step is timed with
``time.perf_counter_ns``.

``dnmpc_ms``: all M agents of algorithm 9 one after the other (how they run in one rate group
of this runtime); ``dnmpc_agent_ms`` = ``dnmpc_ms`` / M: what one agent costs its node when the
agents run on separate nodes. Means over the samples; maxima in ``*_max_ms``. The same
figures in CPU time of the measuring thread (``time.thread_time_ns``, insensitive to other
processes taking the CPU away) are in ``*_cpu_ms``.

:func:`measure_drivetrain` does the same side-by-side measurement for the two-motor
drivetrain itself (its own plant and the controllers' scalar model).
"""

from __future__ import annotations

import time

import numpy as np

from plants.hydrostat_chain import ChainParams, chain_model
from rtctl.control.distributed.cnmpc import CentralNEPSAC, CNMPCConfig
from rtctl.control.distributed.dnmpc import DNMPCConfig, SequentialDNMPC

DEFAULT_M = (2, 4, 8, 16, 32)


def measure(M: int, samples: int = 30) -> dict:
    p = ChainParams(M)
    ctrl_model = chain_model(p, n_substeps=4)
    plants = [chain_model(p, n_substeps=16), chain_model(p, n_substeps=16)]
    x = [plants[0].x0.copy(), plants[1].x0.copy()]
    d = ctrl_model.d0
    dn = SequentialDNMPC(ctrl_model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    cn = CentralNEPSAC(ctrl_model, CNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    y0 = ctrl_model.output(ctrl_model.x0)
    step = np.where(np.arange(M) % 2 == 0, 10.0, -10.0)
    wall, cpu, it_cn, err = [[], []], [[], []], [], [[], []]
    for k in range(samples):
        w = y0 + (step if k >= 3 else 0.0)
        for c, ctrl in enumerate((dn, cn)):
            y = plants[c].output(x[c])
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            res = ctrl.step(k, y, w, d)
            cpu[c].append(time.thread_time_ns() - c0)
            wall[c].append(time.perf_counter_ns() - t0)
            if c == 1:
                it_cn.append(res.iterations)
            x[c] = plants[c].advance(x[c], res.u, d)
            err[c].append(float(np.max(np.abs(y - w))))
    a, b = (np.array(v) / 1e6 for v in wall)
    ac, bc = (np.array(v) / 1e6 for v in cpu)
    return {
        "M": M, "dnmpc_ms": float(a.mean()), "dnmpc_max_ms": float(a.max()), "dnmpc_agent_ms": float(a.mean() / M),
        "cnmpc_ms": float(b.mean()), "cnmpc_max_ms": float(b.max()),
        "dnmpc_cpu_ms": float(ac.mean()), "dnmpc_cpu_max_ms": float(ac.max()), "cnmpc_cpu_ms": float(bc.mean()),
        "cnmpc_cpu_max_ms": float(bc.max()), "cnmpc_iterations_mean": float(np.mean(it_cn)),
        "dnmpc_final_max_error_rpm": err[0][-1], "cnmpc_final_max_error_rpm": err[1][-1], "samples": samples,
    }


def measure_drivetrain(samples: int = 300) -> dict:
    """DNMPC (both agents, one exchange) vs CNMPC on two instances of the drivetrain, alternating
    sample by sample, set-points (105, 105) -> (130, 110) -> (100, 120) rpm every 10 s."""
    from plants.hydrostat import BAR_TO_PA, Hydrostat, HydrostatModel, HydrostatParams

    p = HydrostatParams()
    plants = [Hydrostat(p, noise_seed=7), Hydrostat(p, noise_seed=7)]
    ctrls = [SequentialDNMPC(HydrostatModel(p), DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1)),
             CentralNEPSAC(HydrostatModel(p), CNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0])]
    outs = [pl.output() for pl in plants]
    wall, cpu = [[], []], [[], []]
    profile = ((105.0, 105.0), (130.0, 110.0), (100.0, 120.0))
    for k in range(samples):
        w = profile[(k // 100) % 3]
        for c in range(2):
            o, pl = outs[c], plants[c]
            y = [o[f"{pl.prefix}.w1[rpm]"], o[f"{pl.prefix}.w2[rpm]"]]
            d = [o[f"{pl.prefix}.load1_meas[Nm]"], o[f"{pl.prefix}.load2_meas[Nm]"], o[f"{pl.prefix}.p_lp[bar]"] * BAR_TO_PA]
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            res = ctrls[c].step(k, y, w, d)
            cpu[c].append(time.thread_time_ns() - c0)
            wall[c].append(time.perf_counter_ns() - t0)
            outs[c] = pl.step(0.1, {pl.in_stroke1: res.u[0], pl.in_stroke2: res.u[1], pl.in_load1: 20.0, pl.in_load2: 20.0})

    def st(v):
        a = np.array(v) / 1e6
        return {"mean_ms": float(a.mean()), "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
                "max_ms": float(a.max())}

    return {"samples": samples, "dnmpc_wall": st(wall[0]), "dnmpc_cpu": st(cpu[0]), "cnmpc_wall": st(wall[1]),
            "cnmpc_cpu": st(cpu[1])}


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
