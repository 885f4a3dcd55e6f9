"""The fill loop under the rig's loop delay (rtctl/apps/clutch/fill.py, ``command_delay_ticks``).

On the simulated clock, the fill task (certified table, online QP outside it) against the
wet-clutch plant through a command delay of ``delay`` releases injected between the task and
the valve, as the free-running rig's ECU adds one (it applies the command 0.7 ms after the
release and is read 0.3 ms after its tick). With the Smith predictor (``command_delay_ticks``
= the delay) the delayed loop behaves like the undelayed loop, delayed; without it the loop
leaves the certified set more often, and for a longer delay (four ticks) it breaks (5.34).
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest

from plants.clutch import ClutchParams, WetClutch
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.fill import ClutchFillConfig, ClutchFillTask, smith_prediction
from rtctl.apps.clutch.metrics import P_NOISE_BAND_BAR
from rtctl.apps.clutch.reference import pressure_reference, t_switch
from rtctl.errors import ModelError

TABLE = Path(__file__).resolve().parent.parent / "tables" / "clutch_fill_runtime.npz"
P_WID_S, P_LOW_BAR = 0.2, 6.0  # the rig's first (overfilling) engagement


def fill_loop(delay: int, compensated: int) -> tuple[np.ndarray, int]:
    """Pressure [bar] at every release of one fill phase, and the releases outside the certified set."""
    plant = WetClutch(ClutchParams(temperature_C=40.0))
    plant.reset()
    task = ClutchFillTask(ClutchFillConfig(name="fill", type="clutch_fill", period_ms=1.0, table=str(TABLE),
                                           command_delay_ticks=compensated))
    task.configure()
    wire = collections.deque([0.0] * delay)  # commands sent, not yet applied
    u_sent, p = 0.0, []
    for k in range(round(t_switch(P_WID_S) * 1e3)):
        t = k * 1e-3
        y = plant.output()[cs.P]
        p.append(y)
        out = task.update(t, {cs.P: y, cs.P_REF: pressure_reference(t, P_WID_S, P_LOW_BAR),
                              cs.PHASE: float(cs.PH_FILL), cs.I_CMD: u_sent})
        u_sent = out[cs.I_CMD]
        wire.append(u_sent)
        plant.step(1e-3, {cs.I_CMD: wire.popleft(), cs.RESET: 0.0})
    return np.array(p), task.counters.uncertified_steps


def outside_5_34(p: np.ndarray) -> int:
    return int(np.sum((p < -P_NOISE_BAND_BAR) | (p > 14.0 + P_NOISE_BAND_BAR)))


@pytest.fixture(scope="module")
def undelayed():
    return fill_loop(0, 0)


def test_one_tick_late_with_the_predictor_is_the_undelayed_loop_one_tick_later(undelayed):
    p0, unc0 = undelayed
    p1c, unc1c = fill_loop(1, 1)
    p1, unc1 = fill_loop(1, 0)
    assert outside_5_34(p0) == 0 and outside_5_34(p1c) == 0
    # compensated: the same pressure as the undelayed loop, one release later (the plant is not the model:
    # close, not equal); uncompensated: further from it, and out of the certified set more often
    err_c = np.max(np.abs(p1c[1:] - p0[:-1]))
    err_u = np.max(np.abs(p1[1:] - p0[:-1]))
    assert err_c < 0.5 * err_u
    assert unc1c < unc1 and unc1c <= unc0 + 0.25 * (unc1 - unc0)
    print(f"\none tick late: max p with / without the predictor {p1c.max():.3f} / {p1.max():.3f} bar (undelayed "
          f"{p0.max():.3f}); |p - p_undelayed(t-1)| max {err_c:.3f} / {err_u:.3f} bar; uncertified releases "
          f"{unc1c} / {unc1} (undelayed {unc0}); outside (5.34) {outside_5_34(p1c)} / {outside_5_34(p1)}")


def test_a_longer_delay_breaks_5_34_without_the_predictor_and_not_with_it():
    # four ticks (the longest the fill model's memory predicts over): a command that keeps missing the ECU's tick
    p4, _ = fill_loop(4, 0)
    p4c, _ = fill_loop(4, 4)
    assert outside_5_34(p4) > 0 and outside_5_34(p4c) == 0 and p4c.max() < p4.max()
    print(f"\nfour ticks late: max p {p4.max():.3f} bar, {outside_5_34(p4)} releases outside (5.34) beyond the noise band "
          f"without the predictor; {p4c.max():.3f} bar, {outside_5_34(p4c)} with it")


def test_the_prediction_and_its_configuration():
    hist = [1.0, 2.0, 3.0]
    assert smith_prediction(5.0, 1.5, hist, 0) == 5.0
    assert smith_prediction(5.0, 1.5, hist, 2) == pytest.approx(5.0 + 1.5 - 2.0)
    for bad in (-1, 1.5, True):
        with pytest.raises(ModelError, match="command_delay_ticks"):
            ClutchFillConfig(name="fill", type="clutch_fill", period_ms=1.0, table=str(TABLE), command_delay_ticks=bad)
    task = ClutchFillTask(ClutchFillConfig(name="fill", type="clutch_fill", period_ms=1.0, table=str(TABLE),
                                           command_delay_ticks=50))
    with pytest.raises(ModelError, match="longer than the fill model's memory"):
        task.configure()
