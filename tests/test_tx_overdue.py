"""A sender that skips releases after an overrun sends the cyclic frames whose due step it skipped.

The 1-hour rig soak (docs/issue17/soak.md) recorded 62 NaN samples, all of them
``clutch.torque[Nm]``: the clutch ECU (free-running, :func:`plants.ecu.run_free`) skips the
releases it missed after a host stall, and its 10 ms CLUTCH_TORQUE frame was only sent at the
next multiple of 10 steps, so its gap was the stall plus up to 9 ms and exceeded the 25 ms
time-out while the 1 ms CLUTCH_SENSORS frame was fresh again. These tests replay such a stall
step by step (the ECU's publish calls and the controller's receiver on one clock).
"""

from __future__ import annotations

import math

from drivers.rxtx import Receiver, Transmitter
from rtctl.rig.bus_cli import build_ecu

PERIOD_S = 1e-3


def _clutch_ecu():
    return build_ecu("wet_clutch", name="clutch", params={}, period_ms=1.0, ecu_index=0, faults=(), late_check=False)


def _torque_tf(tx: Transmitter):
    return next(tf for tf in tx.all if tf.spec.name == "CLUTCH_TORQUE")


def test_transmitter_sends_a_skipped_due_frame_at_the_first_step_after_the_skip():
    ecu = _clutch_ecu()
    tx = ecu.transmitter
    tq = _torque_tf(tx)
    assert tq.cycle_steps == 10
    sent = [k for k in range(0, 21) if tq in tx.due(k)]
    assert sent == [0, 10, 20]
    # the sender overran at step 20 and resumes at 38 (21..37 skipped, 30 among them)
    assert tq in tx.due(38)
    assert tq.overdue_sent == 1
    assert tq not in tx.due(39)
    assert tq in tx.due(40)  # back on the 10-step grid
    # a skip that jumps over no multiple of 10 sends nothing extra
    assert tq not in tx.due(43)
    assert tq.overdue_sent == 1
    # the 1 ms frame is due at every step, never counted overdue
    fast = next(tf for tf in tx.all if tf.spec.name == "CLUTCH_SENSORS")
    assert fast in tx.due(47) and fast.overdue_sent == 0
    # after a reset (a lockstep re-configure) the schedule starts again at step 0 without an overdue send
    tx.reset()
    assert tq in tx.due(0) and tq not in tx.due(5) and tq.overdue_sent == 1


def test_ecu_stall_does_not_leave_the_torque_stale_at_the_controller():
    """The soak's event: the ECU and the 1 ms group are stalled together for 27 ms. The ECU resumes
    at step 48 (21..47 skipped), the controller reads at 49 ms: CLUTCH_SENSORS (2.5 ms time-out) is
    fresh; CLUTCH_TORQUE (25 ms) was last due at step 20 and, without the overdue send, next at 50:
    29 ms old, NaN. With it the frame went out at 48 and the torque reads finite."""
    ecu = _clutch_ecu()
    ecu.reset()
    frames = ecu.frames
    rx_specs = frames.frames_for(ecu.plant.outputs)
    rx = Receiver(frames, rx_specs, PERIOD_S, [f.frame_id for f in rx_specs], late_check=False)
    outbox: list = []

    def send(msg):
        outbox.append(msg)
        return True

    def ecu_tick(k: int) -> None:
        now = k * PERIOD_S
        ecu.publish(k, now, send, now)
        ecu.step(ecu.sample_commands(now))
        for msg in outbox:
            msg.timestamp = now
            rx.process(now, msg, now)
        outbox.clear()

    for k in range(0, 21):
        ecu_tick(k)
    for k in (48, 49):  # the stall: steps 21..47 skipped, as run_free does after an overrun
        ecu_tick(k)
    t_read = 49 * PERIOD_S
    assert math.isfinite(rx.value("clutch.p[bar]", t_read))
    torque = rx.value("clutch.torque[Nm]", t_read)
    assert math.isfinite(torque), "the torque frame due during the stall was not sent after it"
    assert rx.stale["clutch.torque[Nm]"] == 0
    # its age at the read is one step, not the stall
    assert t_read - rx.by_id[_torque_tf(ecu.transmitter).spec.frame_id].last_rx <= PERIOD_S + 1e-12
