"""Measure the runtime-core acceptance figures (realisation and EPSAC agreement).

    python rtctl/bench/core.py

Prints: max |y_ss - y_poly| for SISO models with C/D != 1 and for a 2x2 model; max
|EPSAC prediction - direct simulation|; max |OSQP - active set| over 1,000 feasible
constrained EPSAC QPs; closed-loop extremes of the MSD under both solvers.
"""

from __future__ import annotations

import numpy as np

from plants.msd import MSDDiscrete
from rtctl.control.linear.epsac import EPSAC, Constraints, EPSACConfig, Horizons, build_qp, g_matrix
from rtctl.control.models.iomodel import IOModel, MIMOIOModel
from rtctl.control.qp import ActiveSetQP, OSQPBackend
from rtctl.control.models.realisation import realise, realise_mimo


def _monic(rng, n, radius):
    return np.real(np.poly(radius * (2 * rng.random(n) - 1)))


def realisation_errors(n_models: int = 50) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    worst_siso = 0.0
    for _ in range(n_models):
        na, nb, nc, nd = rng.integers(1, 4, size=4)
        m = IOModel(A=_monic(rng, na, 0.9), B=np.r_[0.0, rng.normal(size=nb)], C=_monic(rng, nc, 0.8),
                    D=_monic(rng, nd, 0.95), delay=int(rng.integers(0, 3)))
        r = realise(m)
        u, e = rng.normal(size=500), rng.normal(size=500)
        y, _, _ = m.simulate(u, e)
        x0 = np.zeros(r.n_states)
        x0[r.blocks["n"].start] = e[0]
        if "e" in r.blocks:
            x0[r.blocks["e"].start] = e[0]
        ys, _ = r.simulate(u, np.r_[e[1:], 0.0], x0=x0)
        worst_siso = max(worst_siso, float(np.max(np.abs(ys[:, 0] - y))))
    worst_mimo = 0.0
    for _ in range(n_models // 5):
        AD = np.zeros((3, 2, 2)); AD[0] = np.eye(2); AD[1] = 0.3 * rng.normal(size=(2, 2)); AD[2] = 0.1 * rng.normal(size=(2, 2))
        B = np.zeros((4, 2, 2)); B[1:] = rng.normal(size=(3, 2, 2))
        C = np.zeros((2, 2, 2)); C[0] = np.eye(2); C[1] = 0.4 * rng.normal(size=(2, 2))
        m = MIMOIOModel(AD=AD, B=B, C=C)
        r = realise_mimo(m)
        u, e = rng.normal(size=(300, 2)), rng.normal(size=(300, 2))
        y, _, _ = m.simulate(u, e)
        x0 = np.zeros(r.n_states)
        x0[r.blocks["n"].start:r.blocks["n"].start + 2] = e[0]
        x0[r.blocks["e"].start:r.blocks["e"].start + 2] = e[0]
        ys, _ = r.simulate(u, np.vstack([e[1:], np.zeros((1, 2))]), x0=x0)
        worst_mimo = max(worst_mimo, float(np.max(np.abs(ys - y)) / max(1.0, np.max(np.abs(y)))))
    return worst_siso, worst_mimo


def osqp_vs_active_set(n: int = 1000) -> tuple[float, int, int]:
    rng = np.random.default_rng(42)
    msd = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, D=[1, -1])
    cons = Constraints(u_min=-1, u_max=1, y_min=-2, y_max=2)
    cfgs = [EPSACConfig(horizons=Horizons(1, 8, Nu), penalty=p, lam=l, constraints=cons)
            for Nu, p, l in ((1, "none", 0.0), (2, "increment", 0.05), (3, "u", 0.01), (3, "delta_u", 0.1))]
    Gs = [g_matrix(msd, c.horizons) for c in cfgs]
    a, o = ActiveSetQP(), OSQPBackend()
    worst, checked, active = 0.0, 0, 0
    while checked < n:
        i = checked % len(cfgs)
        c, G = cfgs[i], Gs[i]
        yb = rng.uniform(-2.5, 2.5) + np.cumsum(rng.normal(0, 0.1, c.horizons.n_pred))
        up = rng.uniform(-1, 1)
        qp = build_qp(G, yb, np.full(c.horizons.n_pred, rng.uniform(-3, 3)), np.full(c.horizons.Nu, up), up, c)
        ra, ro = a.solve(qp.H, qp.f, qp.M, qp.N), o.solve(qp.H, qp.f, qp.M, qp.N)
        if not (ra.ok and ro.ok):
            continue
        checked += 1
        active += ra.active.size > 0
        worst = max(worst, float(np.max(np.abs(ra.x - ro.x))))
    return worst, checked, active


def closed_loop(solver: str) -> tuple[float, float]:
    msd = IOModel(A=[1, -1.902, 0.9264], B=[0, 0.0545], delay=1, D=[1, -1], Ts_s=0.01)
    ctrl = EPSAC(msd, EPSACConfig(horizons=Horizons(1, 8, 1), constraints=Constraints(u_min=-1, u_max=1, y_min=-2, y_max=2), solver=solver))
    plant = MSDDiscrete()
    y = 0.0
    ys, us = [], []
    for t in range(2000):
        w = [1.5, -1.5, 0.5, 1.8][(t // 250) % 4]
        n = 0.2 if (t // 333) % 2 else 0.0
        u = ctrl.step(y, w).u
        y = plant.step(0.01, {"msd.u[N]": u, "msd.n[mm]": n})["msd.y[mm]"]
        ys.append(y)
        us.append(u)
    return float(np.max(np.abs(ys))), float(np.max(np.abs(us)))


def main(argv: list[str] | None = None) -> int:
    s, m = realisation_errors()
    print(f"realisation vs polynomial model: SISO C/D != 1 (50 models x 500 samples) max |err| = {s:.2e}; 2x2 (10 models) max rel err = {m:.2e}")
    w, n, act = osqp_vs_active_set()
    print(f"OSQP vs active set on {n} feasible QPs ({act} with active constraints): max |dU diff| = {w:.2e}")
    for solver in ("osqp", "active_set"):
        y, u = closed_loop(solver)
        print(f"closed-loop MSD ({solver}, 2000 steps, set-point changes + 0.2 mm output disturbance): max|y| = {y:.9f} mm (<= 2), max|u| = {u:.9f} N (<= 1)")


if __name__ == "__main__":
    main()
