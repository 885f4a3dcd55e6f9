"""Where one DNMPC sample's CPU goes at M = 2 (issue 21, hydrostat item 5; branch dnmpcfast21).

The loop of :func:`rtctl.apps.hydrostat.scaling.measure_drivetrain` for DNMPC alone: both agents
(algorithm 9, one sweep) on the drivetrain, set-points (105, 105) -> (130, 110) -> (100, 120) rpm
every 100 samples, 300 samples. Every call of the parts below is timed on thread CPU time,
exclusive (a part's time minus the timed parts inside it), so the parts add up to the
instrumented total. Each timed call costs about 1 us of its own (counted in its caller), so the
small parts read high; ``uninstrumented_us`` is the same loop without the timers (min over 3
runs of the per-sample time, mean over samples).

The machine is shared, so main's code and this branch's are profiled in one process, by turns
(``REPEATS`` rounds, each part's minimum over the rounds): main's as a renamed copy of its package,
made with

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

SAMPLES = 300
REPEATS = 3
PROFILE_RPM = ((105.0, 105.0), (130.0, 110.0), (100.0, 120.0))


class Exclusive:
    def __init__(self):
        self.t: dict[str, int] = {}
        self.stack: list[list[int]] = []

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


def _loop(samples: int, dnmpc_mod, HydrostatModel) -> np.ndarray:
    p = HydrostatParams()
    plant = Hydrostat(p, noise_seed=7)
    dn = dnmpc_mod.SequentialDNMPC(HydrostatModel(p), dnmpc_mod.DNMPCConfig(), u_min=12.0, u_max=100.0,
                                   u0=[40.0, 40.0], param_owner=(0, 1))
    o = plant.output()
    t = []
    for k in range(samples):
        w = PROFILE_RPM[(k // 100) % 3]
        y = [o["hydro.w1[rpm]"], o["hydro.w2[rpm]"]]
        d = [o["hydro.load1_meas[Nm]"], o["hydro.load2_meas[Nm]"], o["hydro.p_lp[bar]"] * BAR_TO_PA]
        c0 = time.thread_time_ns()
        for a in dn.order:
            dn.run_agent(a, k, float(y[a]), w, d)
        t.append(time.thread_time_ns() - c0)
        u = [dn.agents[0].u_cur[0], dn.agents[1].u_cur[1]]
        o = plant.step(0.1, {plant.in_stroke1: u[0], plant.in_stroke2: u[1], plant.in_load1: 20.0, plant.in_load2: 20.0})
    return np.array(t, dtype=float) / 1e3


def profile(pkg: str) -> tuple[np.ndarray, dict]:
    """One uninstrumented and one instrumented run of package ``pkg``'s DNMPC."""
    dnmpc_mod = importlib.import_module(f"{pkg}.control.distributed.dnmpc")
    pw = importlib.import_module(f"{pkg}.control.distributed.plantwide")
    HydrostatModel = importlib.import_module(f"{pkg}.apps.hydrostat.reduced_model").HydrostatModel
    plain = _loop(SAMPLES, dnmpc_mod, HydrostatModel)
    tm = Exclusive()
    kernel = "_rk4" if hasattr(HydrostatModel, "_rk4") else "_simulate"
    parts = [
        (dnmpc_mod.SequentialDNMPC, "run_agent", "run_agent (message hand-over)"),
        (dnmpc_mod.DNMPCAgent, "receive", "receive: messages, inputs of t-1, shifted trajectories"),
        (dnmpc_mod.DNMPCAgent, "observe", "observe: measurement, disturbance estimate, context"),
        (dnmpc_mod.DNMPCAgent, "optimise", "optimise: lost-neighbour logic, AgentStep"),
        (dnmpc_mod.DNMPCAgent, "commit", "commit: the message"),
        (HydrostatModel, kernel, "RK4 kernel (scalar arithmetic, the simulation proper)"),
        (HydrostatModel, "simulate", "model.simulate wrapper (checks, list/array conversion)"),
        (HydrostatModel, "advance", "model.advance wrapper (the copy's one-sample advance)"),
        (HydrostatModel, "output", "model.output"),
        (pw.PlantwidePredictor, "predict", "predict: input trajectories, + n(t), window"),
        (pw.PlantwidePredictor, "cost", "cost (6.11)"),
        (pw.PlantwidePredictor, "base_and_jacobian", "base_and_jacobian: fd steps, batch, G"),
    ]
    for name in ("_base_and_jacobian_held", "_held_steps", "fd_steps"):
        if hasattr(pw.PlantwidePredictor, name):
            parts.append((pw.PlantwidePredictor, name, "base_and_jacobian: fd steps, batch, G"))
    saved = []
    for cls, name, label in parts:
        saved.append((cls, name, getattr(cls, name)))
        setattr(cls, name, tm.wrap(label, getattr(cls, name)))
    mod_saved = (dnmpc_mod.coordinate_step, dnmpc_mod.lm_step, getattr(dnmpc_mod, "_coordinate_step_held", None))
    dnmpc_mod.coordinate_step = tm.wrap("coordinate step: bounds, LM acceptance, freeze", dnmpc_mod.coordinate_step)
    dnmpc_mod.lm_step = tm.wrap("lm_step (scalar division)", dnmpc_mod.lm_step)
    if mod_saved[2] is not None:
        dnmpc_mod._coordinate_step_held = tm.wrap("coordinate step: bounds, LM acceptance, freeze", mod_saved[2])
    try:
        inst = _loop(SAMPLES, dnmpc_mod, HydrostatModel)
    finally:
        for cls, name, fn in saved:
            setattr(cls, name, fn)
        dnmpc_mod.coordinate_step, dnmpc_mod.lm_step = mod_saved[:2]
        if mod_saved[2] is not None:
            dnmpc_mod._coordinate_step_held = mod_saved[2]
    return plain, {k: v / 1e3 / SAMPLES for k, v in tm.t.items()}


def main(main_copy: str | None) -> dict:
    pkgs = {"branch": "rtctl"}
    if main_copy:
        sys.path.insert(0, main_copy)
        pkgs = {"main": "rtctl_main", **pkgs}
    runs = {n: [] for n in pkgs}
    for _ in range(REPEATS):
        for name, pkg in pkgs.items():
            runs[name].append(profile(pkg))
    out = {"samples": SAMPLES, "repeats": REPEATS, "clock": "thread CPU time, min over the rounds"}
    for name, rs in runs.items():
        plain = np.min([r[0] for r in rs], axis=0)
        parts = {k: min(r[1][k] for r in rs) for k in rs[0][1]}
        total = sum(parts.values())
        out[name] = {"uninstrumented_us": float(plain.mean()), "instrumented_parts_sum_us": total,
                     "parts": [{"part": k, "us_per_sample": v, "percent": 100.0 * v / total}
                               for k, v in sorted(parts.items(), key=lambda kv: -kv[1])]}
    if "main" in out:
        out["branch_over_main_uninstrumented"] = out["branch"]["uninstrumented_us"] / out["main"]["uninstrumented_us"]
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1] if len(sys.argv) > 1 else None), indent=1))
