"""One-off: which part of the thesis CNMPC's cost is the iteration to convergence and which the QP solver.
Drivetrain of measure_drivetrain, 300 samples, 5 controllers alternating sample by sample, thread CPU.
Run: cd <repo> && PYTHONPATH=. python docs/issue21/cnmpc_thesis_decomposition.py"""
import json
import time

import numpy as np

from plants.hydrostat import BAR_TO_PA, Hydrostat, HydrostatParams
from rtctl.apps.hydrostat.reduced_model import HydrostatModel
from rtctl.control.distributed.cnmpc import CentralNEPSAC, CNMPCConfig
from rtctl.control.distributed.dnmpc import DNMPCConfig, SequentialDNMPC

p = HydrostatParams()
names = ["dnmpc", "lm_cap10_cramer", "lm_uncapped_cramer", "thesis_daqp", "thesis_osqp"]
cfgs = [None, CNMPCConfig(), CNMPCConfig(max_iter=1000), CNMPCConfig(variant="thesis"), CNMPCConfig(variant="thesis", qp_solver="osqp")]
plants = [Hydrostat(p, noise_seed=7) for _ in names]
ctrls = [SequentialDNMPC(HydrostatModel(p), DNMPCConfig(), u_min=12.0, u_max=100.0, u0=[40.0, 40.0], param_owner=(0, 1))]
ctrls += [CentralNEPSAC(HydrostatModel(p), c, u_min=12.0, u_max=100.0, u0=[40.0, 40.0]) for c in cfgs[1:]]
outs = [pl.output() for pl in plants]
T = {n: [] for n in names}; IT = {n: [] for n in names}; U = {n: [] for n in names}
prof = ((105.0, 105.0), (130.0, 110.0), (100.0, 120.0))
for k in range(300):
    w = prof[(k // 100) % 3]
    for c, n in enumerate(names):
        o, pl = outs[c], plants[c]
        y = [o[f"{pl.prefix}.w1[rpm]"], o[f"{pl.prefix}.w2[rpm]"]]
        d = [o[f"{pl.prefix}.load1_meas[Nm]"], o[f"{pl.prefix}.load2_meas[Nm]"], o[f"{pl.prefix}.p_lp[bar]"] * BAR_TO_PA]
        c0 = time.thread_time_ns()
        if c == 0:
            for a in ctrls[0].order:
                ctrls[0].run_agent(a, k, float(y[a]), w, d)
            u = [ctrls[0].agents[0].u_cur[0], ctrls[0].agents[1].u_cur[1]]
        else:
            r = ctrls[c].step(k, y, w, d); u = r.u; IT[n].append(r.iterations)
        T[n].append((time.thread_time_ns() - c0) / 1e6); U[n].append(list(u))
        outs[c] = pl.step(0.1, {pl.in_stroke1: u[0], pl.in_stroke2: u[1], pl.in_load1: 20.0, pl.in_load2: 20.0})
dn = np.array(T["dnmpc"])
res = {}
for n in names:
    t = np.array(T[n])
    res[n] = {"mean_ms": t.mean(), "max_ms": t.max(), "over_dnmpc_mean": t.mean() / dn.mean(), "over_dnmpc_max": t.max() / dn.max(),
              "iterations_mean": float(np.mean(IT[n])) if IT[n] else None, "iterations_max": int(np.max(IT[n])) if IT[n] else None,
              "max_abs_stroke_diff_vs_thesis_daqp_pct": float(np.max(np.abs(np.array(U[n]) - np.array(U["thesis_daqp"]))))}
print(json.dumps(res, indent=1))
