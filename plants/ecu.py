"""A plant as a CAN ECU ("simulated ECU"): actuator frames in, sensor frames out.

:class:`PlantEcu` is the ECU's logic, independent of time source and transport: it checks
received command frames like any rtctl node (:class:`drivers.rxtx.Receiver`), publishes the
sensor frames that are due at a step, and steps the plant. Three ways to run it:

- :func:`run_free`: free-running on the real clock (true HIL timing) at its own period with
  absolute deadlines: at each tick it applies the newest commands (a command older than its
  DBC time-out falls back to the signal's start value, the ECU's safe value, counted), publishes
  the outputs (sampled before the step), then steps the plant.
- :func:`run_lockstep`: deterministic; waits for ``RTCTL_LOCKSTEP`` frames addressed to it:
  RESET restarts the plant and publishes the step-0 outputs; STEP(k) steps the plant with the
  commands received so far and publishes the outputs of step k+1 (what an in-process driver's
  ``write``/``read`` pair does).
- :func:`attach_sim`: free-running on a :class:`~drivers.simbus.SimCanNetwork`'s simulated clock.

Fault injection (:class:`EcuFault`) acts on the ECU's transmissions, so the faults travel the
real bus: drop, delay, duplicate, bad_crc, counter_jump, unknown_id. Fault times are run time:
the step time in lockstep and simulated time, the time since the first command frame when
free-running (the controller's start).
"""

from __future__ import annotations

import resource
import signal as _signal
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Literal, Mapping, Sequence

import can
import numpy as np

from drivers.can_driver import LOCKSTEP_RESET, LOCKSTEP_STEP, lockstep_frame
from drivers.frames import FrameSet
from drivers.rxtx import Receiver, Transmitter
from plants.base import Plant
from rtctl.errors import ConfigError

FAULT_KINDS = ("drop", "delay", "duplicate", "bad_crc", "counter_jump", "unknown_id")


@dataclass(frozen=True)
class EcuFault:
    """A transmit fault: from run time ``t_s`` on, the next ``count`` transmissions of ``frame``."""

    kind: Literal["drop", "delay", "duplicate", "bad_crc", "counter_jump", "unknown_id"]
    t_s: float
    frame: str = ""
    count: int = 1
    delay_ms: float = 0.0  # delay
    jump: int = 4  # counter_jump: the counter advances by this instead of 1
    frame_id: int = 0x6FF  # unknown_id: identifier no rtctl DBC uses

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"fault kind must be one of {', '.join(FAULT_KINDS)}, got {self.kind!r}")
        if self.kind != "unknown_id" and not self.frame:
            raise ValueError(f"fault '{self.kind}' needs frame = <frame name>")
        if self.count < 1:
            raise ValueError(f"fault count must be >= 1, got {self.count}")
        if self.kind == "delay" and not self.delay_ms > 0:
            raise ValueError("fault 'delay' needs delay_ms > 0")
        if self.kind == "counter_jump" and not 2 <= self.jump <= 15:
            raise ValueError(f"counter_jump needs 2 <= jump <= 15, got {self.jump}")


def parse_fault(text: str) -> EcuFault:
    """``kind=drop,frame=CLUTCH_SENSORS,t=2.0,count=3`` (keys: kind, frame, t, count, delay_ms, jump, id)."""
    kv = {}
    for part in text.split(","):
        k, sep, v = part.partition("=")
        if not sep:
            raise ValueError(f"fault {text!r}: expected key=value pairs, got {part!r}")
        kv[k.strip()] = v.strip()
    known = {"kind", "frame", "t", "count", "delay_ms", "jump", "id"}
    bad = set(kv) - known
    if bad:
        raise ValueError(f"fault {text!r}: unknown key(s) {sorted(bad)} (known: {', '.join(sorted(known))})")
    try:
        return EcuFault(
            kind=kv.get("kind", ""), t_s=float(kv.get("t", 0.0)), frame=kv.get("frame", ""),
            count=int(kv.get("count", 1)), delay_ms=float(kv.get("delay_ms", 0.0)), jump=int(kv.get("jump", 4)),
            frame_id=int(kv.get("id", "0x6FF"), 0),
        )
    except ValueError as exc:
        raise ValueError(f"fault {text!r}: {exc}") from None


@dataclass
class _FaultState:
    fault: EcuFault
    remaining: int


@dataclass
class EcuStats:
    ticks: int = 0
    steps: int = 0
    overruns: int = 0
    command_timeouts: int = 0  # a command went stale (events: fresh -> stale)
    safe_command_ticks: int = 0  # ticks run on a command's safe start value after it went stale
    lockstep_resets: int = 0
    lockstep_out_of_step: int = 0
    lockstep_missing_commands: int = 0  # stepped without every command frame due (time-out)
    faults_injected: dict = field(default_factory=lambda: dict.fromkeys(FAULT_KINDS, 0))
    tx_failures: int = 0


class PlantEcu:
    """The logic of a plant ECU (see the module docstring)."""

    def __init__(self, name: str, plant: Plant, frames: FrameSet, period_s: float, *, ecu_index: int = 0,
                 faults: Sequence[EcuFault] = (), known_ids=None, late_check: bool = False):
        plant.n_substeps(period_s)
        self.name = name
        self.plant = plant
        self.frames = frames
        self.period_s = float(period_s)
        self.ecu_index = ecu_index
        rx = frames.frames_for(plant.inputs)
        tx = frames.frames_for(plant.outputs)
        if known_ids is None:
            from drivers.frames import network_frame_ids

            known_ids = network_frame_ids([frames])
        self.receiver = Receiver(frames, rx, period_s, known_ids, late_check=late_check)
        self.transmitter = Transmitter(frames, tx, period_s)
        for f in faults:
            if f.kind != "unknown_id" and f.frame not in {t.spec.name for t in self.transmitter.all}:
                raise ConfigError(f"ECU '{name}': fault on frame '{f.frame}', which this ECU does not send "
                                  f"(it sends: {', '.join(t.spec.name for t in self.transmitter.all)})")
            if f.kind == "unknown_id" and f.frame_id in known_ids:
                raise ConfigError(f"ECU '{name}': fault unknown_id uses id 0x{f.frame_id:03X}, which an rtctl DBC defines")
        self.faults = [_FaultState(f, f.count) for f in faults]
        self.start_values = {s: frames.signal(s).start_value for s in plant.inputs}
        self.lock = lockstep_frame()
        self.stats = EcuStats()
        self._delayed: list[tuple[float, can.Message]] = []
        self._stale_cmd: set[str] = set()
        self.k = 0
        self.commands = dict(self.start_values)

    def reset(self) -> None:
        self.plant.reset()
        self.receiver.reset()
        self.transmitter.reset()
        self.commands = dict(self.start_values)
        self._delayed.clear()
        self._stale_cmd.clear()
        self.k = 0

    # -- receive -------------------------------------------------------------------------------
    def lockstep_command(self, msg: can.Message) -> tuple[int, int] | None:
        """``(command, step)`` if ``msg`` is a valid lockstep frame for this ECU."""
        if msg.arbitration_id != self.lock.frame_id:
            return None
        values, _, crc_ok = FrameSet.decode(self.lock, msg.data)
        if not crc_ok or int(values["lockstep.ecu[1]"]) != self.ecu_index:
            return None
        return int(values["lockstep.command[1]"]), int(values["lockstep.step[1]"])

    def commands_complete(self, step: int) -> bool:
        """Lockstep: has every command frame due at ``step`` (its transmission of that step) arrived?"""
        for rf in self.receiver.all:
            m = rf.cycle_steps
            if step % m == 0 and (not rf.n["accepted"] or rf.counter != (step // m) % 16):
                return False
        return True

    def receive(self, t_rx: float, msg: can.Message, stale_clock: float, t_read: float | None = None) -> None:
        if msg.arbitration_id == self.lock.frame_id:
            return
        self.receiver.process(t_rx, msg, stale_clock, t_read=t_read)

    def sample_commands(self, now: float, hold: bool = False) -> dict[str, float]:
        """Newest command values; stale ones fall back to their start value (or, ``hold``, the last)."""
        rx = self.receiver
        timed_out = False
        for s in self.plant.inputs:
            if rx.fresh(s, now):
                self.commands[s] = rx.by_id[self.frames.by_signal[s].frame_id].values[s]
                self._stale_cmd.discard(s)
            elif not hold:
                if rx.by_id[self.frames.by_signal[s].frame_id].n["accepted"]:
                    timed_out = True
                    if s not in self._stale_cmd:
                        self._stale_cmd.add(s)
                        self.stats.command_timeouts += 1
                self.commands[s] = self.start_values[s]
        if timed_out:
            self.stats.safe_command_ticks += 1
        return self.commands

    # -- transmit ------------------------------------------------------------------------------
    def publish(self, step: int, t_run: float | None, send: Callable[[can.Message], bool], now: float) -> None:
        """Send the sensor frames due at ``step`` with the current outputs (faults applied)."""
        out = self.plant.output()
        for when, msg in list(self._delayed):
            if when <= now:
                self._delayed.remove((when, msg))
                self._send(send, msg)
        for tf in self.transmitter.due(step):
            faults = self._active(tf.spec.name, t_run)
            for fs in faults:
                if fs.fault.kind == "counter_jump":
                    tf.counter = (tf.counter + fs.fault.jump - 1) % 16
                    self._used(fs)
            msg = self.transmitter.message(tf, out)
            copies = 1
            for fs in faults:
                k = fs.fault.kind
                if k == "drop":
                    copies = 0
                elif k == "duplicate":
                    copies = 2
                elif k == "bad_crc":
                    msg.data[tf.spec.crc_byte] ^= 0xFF
                elif k == "delay":
                    msg.timestamp = now  # the data's time: the receiver sees the delay as latency
                    self._delayed.append((now + fs.fault.delay_ms * 1e-3, msg))
                    copies = 0
                if k != "counter_jump":
                    self._used(fs)
            for _ in range(copies):
                if self._send(send, msg):
                    tf.sent += 1
                else:
                    tf.failed += 1
        for fs in self._active("", t_run):
            self._send(send, can.Message(arbitration_id=fs.fault.frame_id, data=bytes(8), is_extended_id=False))
            self._used(fs)

    def _send(self, send, msg: can.Message) -> bool:
        ok = send(msg)
        if not ok:
            self.stats.tx_failures += 1
        return ok

    def _active(self, frame: str, t_run: float | None) -> list[_FaultState]:
        if t_run is None or not self.faults:
            return []
        return [fs for fs in self.faults if fs.remaining > 0 and t_run >= fs.fault.t_s - 1e-9
                and (fs.fault.frame == frame if fs.fault.kind != "unknown_id" else frame == "")]

    def _used(self, fs: _FaultState) -> None:
        fs.remaining -= 1
        self.stats.faults_injected[fs.fault.kind] += 1

    def step(self, commands: Mapping[str, float]) -> None:
        self.plant.step(self.period_s, commands)
        self.stats.steps += 1

    def report(self) -> dict:
        tot = self.receiver.totals()
        return {
            "ecu": self.name,
            "ecu_index": self.ecu_index,
            "plant": type(self.plant).__name__,
            "period_s": self.period_s,
            "stats": asdict(self.stats),
            "rx_totals": tot,
            **self.receiver.details(),
            "tx_frames": self.transmitter.details(),
        }


# ---------------------------------------------------------------------------------------------
# ways to run an ECU
# ---------------------------------------------------------------------------------------------


class Epoch:
    """A new tick grid for a running ECU: ``set(t_ns)`` makes its ticks fall on ``t_ns + k * period``
    from the next tick on (the rig's common start time plus the ECU's phase)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._t_ns: int | None = None

    def set(self, t_ns: int) -> None:
        with self._lock:
            self._t_ns = int(t_ns)

    def take(self) -> int | None:
        with self._lock:
            t, self._t_ns = self._t_ns, None
            return t


def run_free(ecu: PlantEcu, link, stop: threading.Event, *, duration_s: float | None = None,
             spin_ns: int = 0, epoch: Epoch | None = None) -> dict:
    """Free-running on the real clock until ``stop`` (or ``duration_s``). Returns timing data.

    ``epoch``: the ECU runs on its own grid from its start (so the controller's drivers see its
    frames while they configure) and moves to the grid ``epoch`` is set to when it is (the
    rig's t0 + phase: the ECU's tick then falls where the 1 ms group is idle)."""
    from rtctl.platform.clock import AbsoluteSleeper

    sleeper = AbsoluteSleeper(spin_ns)
    period_ns = round(ecu.period_s * 1e9)
    ecu.reset()
    t0 = time.monotonic_ns()
    rephased = 0
    lateness = np.zeros(1 << 16)
    n_late = 0
    t_first_cmd: float | None = None
    k = 0
    end = None if duration_s is None else t0 + round(duration_s * 1e9)
    while not stop.is_set():
        if epoch is not None:
            t_new = epoch.take()
            if t_new is not None:  # the same tick count, on the new grid from the next grid point on
                now_ns = time.monotonic_ns()
                j = -(-(now_ns - t_new) // period_ns)  # next grid point at or after now (before t_new too: keep ticking)
                t0 = t_new + (j - k) * period_ns
                rephased += 1
        target = t0 + k * period_ns
        if end is not None and target >= end:
            break
        woke = sleeper.wait_until(target)
        lateness[n_late % lateness.size] = (woke - target) / 1e3
        n_late += 1
        now = link.now()
        while True:
            item = link.poll()
            if item is None:
                break
            ecu.receive(item[0], item[1], item[0], t_read=max(now, item[0]))
            if t_first_cmd is None and ecu.receiver.totals()["accepted"]:
                t_first_cmd = item[0]
        cmds = ecu.sample_commands(now)
        ecu.publish(k, None if t_first_cmd is None else now - t_first_cmd, link.send, now)
        ecu.step(cmds)
        ecu.stats.ticks += 1
        k += 1
        behind = (time.monotonic_ns() - t0) // period_ns - k
        if behind > 0:  # the tick overran: skip the releases already missed
            ecu.stats.overruns += 1
            k += int(behind)
    lat = lateness[: min(n_late, lateness.size)]
    return {
        "rephased": rephased,
        "wakeup_lateness_us": {
            "p50": float(np.percentile(lat, 50)) if lat.size else None,
            "p99": float(np.percentile(lat, 99)) if lat.size else None,
            "max": float(lat.max()) if lat.size else None,
        }
    }


def run_lockstep(ecu: PlantEcu, link, stop: threading.Event, *, command_timeout_s: float = 5.0) -> dict:
    """Deterministic lockstep (see the module docstring) until ``stop``.

    STEP(k) is carried out once every command frame due at step k has arrived (they may come
    from several processes, before or after the STEP frame), or after ``command_timeout_s``
    (counted as ``lockstep_missing_commands``; the commands are then held).
    """
    ecu.reset()
    started = False
    pending: int | None = None
    pending_deadline = 0.0
    while not stop.is_set():
        item = link.wait(0.05)
        if item is not None:
            t_rx, msg = item
            cmd = ecu.lockstep_command(msg)
            if cmd is None:
                ecu.receive(t_rx, msg, ecu.k * ecu.period_s)
            else:
                command, step = cmd
                if command == LOCKSTEP_RESET:
                    ecu.reset()
                    ecu.stats.lockstep_resets += 1
                    started, pending = True, None
                    ecu.publish(0, 0.0, link.send, 0.0)
                elif command == LOCKSTEP_STEP and started:
                    if step != ecu.k or pending is not None:
                        ecu.stats.lockstep_out_of_step += 1
                    else:
                        pending = step
                        pending_deadline = time.monotonic() + command_timeout_s
        if pending is not None:
            complete = ecu.commands_complete(pending)
            if complete or time.monotonic() > pending_deadline:
                if not complete:
                    ecu.stats.lockstep_missing_commands += 1
                t = ecu.k * ecu.period_s
                ecu.step(ecu.sample_commands(t, hold=True))
                ecu.k += 1
                pending = None
                t = ecu.k * ecu.period_s
                ecu.publish(ecu.k, t, link.send, t)
    return {}


def attach_sim(ecu: PlantEcu, network, *, phase_s: float = 0.0):
    """Run ``ecu`` free on ``network``'s simulated clock; returns its :class:`SimLink`."""
    from drivers.canlink import SimLink

    link = SimLink(network, f"ecu:{ecu.name}")
    ecu.reset()
    state = {"k": 0}

    def tick(t: float) -> None:
        while True:
            item = link.poll()
            if item is None:
                break
            ecu.receive(item[0], item[1], item[0])
        cmds = ecu.sample_commands(t)
        ecu.publish(state["k"], t, link.send, t)
        ecu.step(cmds)
        ecu.stats.ticks += 1
        state["k"] += 1

    network.add_periodic(ecu.period_s, tick, phase_s=phase_s)
    return link


def process_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def install_stop_signals(stop: threading.Event) -> None:
    """SIGTERM / SIGINT set ``stop`` (the loops end and the ECU reports)."""
    for sig in (_signal.SIGTERM, _signal.SIGINT):
        _signal.signal(sig, lambda *_: stop.set())
