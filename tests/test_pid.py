"""Relay auto-tuning and discrete PID (section 4.4.2): relay test vs describing-function
analysis, PID recursion vs its polynomial form, closed-loop roots vs simulated growth, and the
discrete loop tending to the s-plane loop as the period shrinks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal as sps

from plants.base import LinearPlant
from plants.msd import TwoMassParams
from rtctl.control.models.zoh import zoh_iomodel
from rtctl.control.models.iomodel import IOModel
from rtctl.control.linear.pid import (
    DiscretePID, PIDConfig, PIDGains, RelayConfig, continuous_pid_closed_loop, gains_from_critical,
    pid_closed_loop, pid_polynomials, relay_experiment, relay_pid_gains,
)
from rtctl.errors import ModelError


class _Lag3(LinearPlant):
    """1/(s+1)^3 as a continuous plant, exact ZOH at 1 ms."""

    inputs = ("u",)
    outputs = ("y",)

    def __init__(self):
        Ac = [[-1, 1, 0], [0, -1, 1], [0, 0, -1]]
        super().__init__(Ac, [[0], [0], [1]], [[1, 0, 0]], 1e-3)

    def output(self):
        return {"y": float(self.Cc[0] @ self.x)}

    def _advance(self, inputs):
        self._advance_u(np.array([inputs["u"]]))


def test_relay_matches_describing_function_on_a_third_order_lag():
    plant = _Lag3()
    res = relay_experiment(lambda u: plant.step(0.01, {"u": u})["y"], 0.0,
                           RelayConfig(amplitude=1.0, period_s=0.01, duration_s=60.0))
    # describing function: ω180 = √3, |G(jω180)| = 1/8, A_c ≈ 4r/π · 1/8
    assert res.critical_period_s == pytest.approx(2 * math.pi / math.sqrt(3), rel=0.03)
    assert res.critical_amplitude == pytest.approx(4 / math.pi / 8, rel=0.08)
    assert res.critical_gain == pytest.approx(4 * 1.0 / (math.pi * res.critical_amplitude))


def test_tuning_rule_eq_4_16():
    g = gains_from_critical(2.0, 0.25)
    assert (g.Kp, g.Td_s, g.Ti_s) == pytest.approx((1.2, 0.03125, 0.125))
    # T_i = 4 T_d: the two zeros of the ideal PID coincide (fig. 4.4(a))
    z = np.roots([g.Ti_s * g.Td_s, g.Ti_s, 1.0])
    assert abs(z[0] - z[1]) < 1e-6 and z[0].real == pytest.approx(-1 / (2 * g.Td_s))


def test_discrete_pid_equals_its_polynomial_form():
    rng = np.random.default_rng(0)
    g = PIDGains(1.7, 0.3, 0.05)
    Ts = 0.01
    pid = DiscretePID(PIDConfig(g, Ts))
    y = rng.normal(size=200)
    w = np.repeat(rng.normal(size=20), 10)
    u = np.array([pid.step(yk, wk) for yk, wk in zip(y, w)])
    R, S = pid_polynomials(g, Ts)
    assert np.max(np.abs(u - sps.lfilter(R, S, w - y))) < 1e-10


@pytest.mark.parametrize("kp", [0.2, 3.0])
def test_closed_loop_roots_predict_simulated_growth(kp):
    model = IOModel(A=[1.0, -1.6, 0.8], B=[0.0, 0.5, 0.3], Ts_s=0.1)
    g = PIDGains(kp, 0.5, 0.05)
    loop = pid_closed_loop(model, g)
    pid = DiscretePID(PIDConfig(g, 0.1))
    n = 400
    y = np.zeros(n)
    u = np.zeros(n)
    for t in range(n):
        y[t] = (1.6 * y[t - 1] - 0.8 * y[t - 2] + 0.5 * u[t - 1] + 0.3 * u[t - 2]) if t >= 2 else (0.5 * u[0] if t == 1 else 0.0)
        u[t] = pid.step(y[t], 1.0)
    e = np.abs(y - 1.0) + 1e-300
    # growth/decay rate of the error envelope (windowed maxima, samples 60..260) vs the root
    env = np.log([e[k : k + 20].max() for k in range(60, 260, 20)])
    rate = np.polyfit(np.arange(env.size) * 20.0, env, 1)[0]
    if loop.stable:
        assert np.abs(y[-1] - 1.0) < 1e-3
    else:
        assert np.abs(y[-1]) > 1e3
    assert rate == pytest.approx(math.log(loop.max_pole_modulus), abs=0.01)


def test_discrete_loop_tends_to_the_s_plane_loop():
    p = TwoMassParams()
    Ac, Bc, Cc = p.state_space()
    num = [100.0 * p.K_N_per_V * p.k2_N_per_m]
    g = PIDGains(1.3, 0.11, 0.0275)
    roots_c, stable_c = continuous_pid_closed_loop(num, p.char_poly(), g)
    dominant = roots_c[np.argmax(roots_c.real)]
    Ts = 1e-4
    loop = pid_closed_loop(zoh_iomodel(Ac, Bc, Cc[1], Ts, output_scale=100.0), g)
    s = np.log(loop.poles[np.abs(loop.poles) > 0.99]) / Ts
    assert np.min(np.abs(s - dominant)) < 0.05 * abs(dominant)
    assert loop.stable == stable_c


def test_relay_on_msd2_and_bad_input():
    from plants.msd import TwoMassMSD

    plant = TwoMassMSD(TwoMassParams(), dt_s=1e-3)
    res = relay_experiment(lambda u: plant.step(0.001, {"msd2.u[V]": u, "msd2.d[V]": 0.0})["msd2.y2[mm]"] / 10,
                           0.0, RelayConfig(amplitude=0.5, period_s=0.001, duration_s=4.0))
    # describing function on the continuous plant: phase crossover of 100 K k2 / CharPoly
    w = np.linspace(10, 60, 50001)
    G = 100 * 3.35 * 800 / np.polyval(TwoMassParams().char_poly(), 1j * w)
    i = np.argmin(np.abs(np.unwrap(np.angle(G)) + math.pi))
    assert res.critical_period_s == pytest.approx(2 * math.pi / w[i], rel=0.05)
    g = relay_pid_gains(res)
    assert g.Ti_s == pytest.approx(4 * g.Td_s)
    with pytest.raises(ModelError, match="amplitude"):
        RelayConfig(amplitude=0.0, period_s=0.01, duration_s=1.0)
    with pytest.raises(ModelError, match="Ti_s"):
        PIDGains(1.0, 0.0, 0.1)
    with pytest.raises(ModelError, match="oscillation"):
        relay_experiment(lambda u: 0.0, 0.0, RelayConfig(amplitude=1.0, period_s=0.01, duration_s=1.0))
