"""Where one DNMPC sample's CPU goes at M = 2 (issue 21, hydrostat item 5; branch dnmpcfast21).

The loop of :func:`rtctl.apps.hydrostat.scaling.measure_drivetrain` for DNMPC alone: both agents
(algorithm 9, one sweep) on the drivetrain, set-points (105, 105) -> (130, 110) -> (100, 120) rpm
every 100 samples, 300 samples. Every call of the parts below is timed on thread CPU time,
exclusive (a part's time minus the timed parts inside it), so the parts add up to the
instrumented total. Each timed call costs about 1 us of its own (counted in its caller), so the
small parts read high; ``uninstrumented_us`` is the same loop without the timers (min over 3
runs of the per-sample time, mean over samples).

The machine is shared, so main's code and this branch's are profiled in one process, by turns
sample by sample (each on its own drivetrain; the uninstrumented figure is the per-sample minimum
over ``REPEATS`` such runs, the parts are one instrumented run): main's as a renamed copy of its
package, made with

    cp -r /work/main/rtctl /tmp/mainpkg/rtctl_main
    grep -rl rtctl /tmp/mainpkg/rtctl_main --include=*.py | xargs sed -i -E \
        's/\bfrom rtctl([ .])/from rtctl_main\1/g; s/\bimport rtctl\b/import rtctl_main/g; s/"rtctl\./"rtctl_main./g'
    PYTHONPATH=$PWD python docs/issue21/dnmpc_sample_profile.py /tmp/mainpkg > docs/issue21/dnmpc_sample_profile.json
"""

from __future__ import annotations

import importlib
import json
import sys
import time

import numpy as np

from plants.hydrostat import BAR_TO_PA, Hydrostat, HydrostatParams
from rtctl.apps.hydrostat.scaling import ExclusiveTimer

SAMPLES = 300
REPEATS = 3
PROFILE_RPM = ((105.0, 105.0), (130.0, 110.0), (100.0, 120.0))


class _Version:
    """One package's DNMPC on its own drivetrain, stepped one sample at a time."""

    def __init__(self, pkg: str):
        self.dnmpc = importlib.import_module(f"{pkg}.control.distributed.dnmpc")
        self.pw = importlib.import_module(f"{pkg}.control.distributed.plantwide")
        self.Model = importlib.import_module(f"{pkg}.apps.hydrostat.reduced_model").HydrostatModel
        self.timer = ExclusiveTimer(parts=())
        self.saved: list = []

    def start(self) -> None:
        p = HydrostatParams()
        self.plant = Hydrostat(p, noise_seed=7)
        self.dn = self.dnmpc.SequentialDNMPC(self.Model(p), self.dnmpc.DNMPCConfig(), u_min=12.0, u_max=100.0,
                                             u0=[40.0, 40.0], param_owner=(0, 1))
        self.o = self.plant.output()
        self.t: list[int] = []

    def sample(self, k: int) -> None:
        o, pl, dn = self.o, self.plant, self.dn
        w = PROFILE_RPM[(k // 100) % 3]
        y = [o["hydro.w1[rpm]"], o["hydro.w2[rpm]"]]
        d = [o["hydro.load1_meas[Nm]"], o["hydro.load2_meas[Nm]"], o["hydro.p_lp[bar]"] * BAR_TO_PA]
        c0 = time.thread_time_ns()
        for a in dn.order:
            dn.run_agent(a, k, float(y[a]), w, d)
        self.t.append(time.thread_time_ns() - c0)
        u = [dn.agents[0].u_cur[0], dn.agents[1].u_cur[1]]
        self.o = pl.step(0.1, {pl.in_stroke1: u[0], pl.in_stroke2: u[1], pl.in_load1: 20.0, pl.in_load2: 20.0})

    def instrument(self) -> None:
        D, pw, M, tm = self.dnmpc, self.pw, self.Model, self.timer
        kernel = "_rk4" if hasattr(M, "_rk4") else "_simulate"
        parts = [
            (D.SequentialDNMPC, "run_agent", "run_agent (message hand-over)"),
            (D.DNMPCAgent, "receive", "receive: messages, inputs of t-1, shifted trajectories"),
            (D.DNMPCAgent, "observe", "observe: measurement, disturbance estimate, context"),
            (D.DNMPCAgent, "optimise", "optimise: lost-neighbour logic, AgentStep"),
            (D.DNMPCAgent, "commit", "commit: the message"),
            (M, kernel, "RK4 kernel (scalar arithmetic, the simulation proper)"),
            (M, "simulate", "model.simulate wrapper (checks, list/array conversion)"),
            (M, "advance", "model.advance wrapper (the copy's one-sample advance)"),
            (M, "output", "model.output"),
            (pw.PlantwidePredictor, "predict", "predict: input trajectories, + n(t), window"),
            (pw.PlantwidePredictor, "cost", "cost (6.11)"),
            (pw.PlantwidePredictor, "base_and_jacobian", "base_and_jacobian: fd steps, batch, G"),
        ]
        for name in ("_base_and_jacobian_held", "_held_steps", "fd_steps"):
            if hasattr(pw.PlantwidePredictor, name):
                parts.append((pw.PlantwidePredictor, name, "base_and_jacobian: fd steps, batch, G"))
        for cls, name, label in parts:
            self.saved.append((cls, name, getattr(cls, name)))
            setattr(cls, name, tm.wrap(label, getattr(cls, name)))
        step = "coordinate step: bounds, LM acceptance, freeze"
        for name, label in (("coordinate_step", step), ("_coordinate_step_held", step), ("lm_step", "lm_step (scalar division)")):
            if hasattr(D, name):
                self.saved.append((D, name, getattr(D, name)))
                setattr(D, name, tm.wrap(label, getattr(D, name)))

    def restore(self) -> None:
        for obj, name, fn in reversed(self.saved):
            setattr(obj, name, fn)
        self.saved = []


def _interleaved(versions: dict, samples: int) -> None:
    for v in versions.values():
        v.start()
    names = list(versions)
    for k in range(samples):  # by turns, the order alternating, so that both see the same machine load
        for n in (names if k % 2 == 0 else names[::-1]):
            versions[n].sample(k)


def main(main_copy: str | None) -> dict:
    pkgs = {"branch": "rtctl"}
    if main_copy:
        sys.path.insert(0, main_copy)
        pkgs = {"main": "rtctl_main", **pkgs}
    versions = {n: _Version(p) for n, p in pkgs.items()}
    plain = {n: [] for n in pkgs}
    for _ in range(REPEATS):
        _interleaved(versions, SAMPLES)
        for n, v in versions.items():
            plain[n].append(np.array(v.t, dtype=float) / 1e3)
    for v in versions.values():
        v.instrument()
    try:
        _interleaved(versions, SAMPLES)
    finally:
        for v in versions.values():
            v.restore()
    out = {"samples": SAMPLES, "repeats": REPEATS,
           "clock": "thread CPU time; versions by turns sample by sample; uninstrumented: per-sample min over repeats"}
    for n, v in versions.items():
        parts = {k: t / 1e3 / SAMPLES for k, t in v.timer.t.items()}
        total = sum(parts.values())
        out[n] = {"uninstrumented_us": float(np.min(plain[n], axis=0).mean()), "instrumented_parts_sum_us": total,
                  "instrumented_total_us": float(np.mean(v.t)) / 1e3,
                  "parts": [{"part": k, "us_per_sample": t, "percent": 100.0 * t / total}
                            for k, t in sorted(parts.items(), key=lambda kv: -kv[1])]}
    if "main" in out:
        out["branch_over_main_uninstrumented"] = out["branch"]["uninstrumented_us"] / out["main"]["uninstrumented_us"]
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1] if len(sys.argv) > 1 else None), indent=1))
