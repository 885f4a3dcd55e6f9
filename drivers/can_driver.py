"""The CAN driver: a plant ECU (or another node) reached over a python-can bus.

``read(t)`` returns the newest accepted value of every sensor signal, or NaN when the signal
is stale (older than its DBC time-out, or never received), so the consuming task's fault
policy takes over (``fault_policy = "safe"`` gives the task's safe output). ``write(t, cmds)``
encodes the actuator frames that are due at this release (one frame every
``cycle / period`` releases) with a fresh rolling counter and CRC.

Receive checks, each counted in ``health()``: CRC, frame length, counter (repeated, wrong
sequence, jumps with the frames lost), frames older than their time-out on arrival (late;
only on buses that carry the sender's stamp), ids that no rtctl DBC defines (unknown), error
frames, send failures, disconnects and reconnections (:class:`~drivers.canlink.CanLink`).
Known ids meant for other nodes are ignored. Per rx frame id the driver keeps a latency
histogram (arrival - sender stamp, see :mod:`drivers.canlink`).

Modes:
- ``free``: free-running ECU on the real clock; ages are measured on the link's clock.
- ``lockstep``: the ECU advances one step per ``RTCTL_LOCKSTEP`` frame. ``configure()``
  resets it (step 0 outputs published), ``write`` at step k sends the commands then STEP(k),
  ``read`` at step k waits until every sensor frame due at k has arrived (or
  ``lockstep_timeout_s``). Ages are measured in step time, so runs are deterministic. After
  3 consecutive step time-outs the driver stops waiting (the ECU is taken as lost) and reads
  what arrives.
- a :class:`~drivers.simbus.SimCanNetwork` as ``bus``: simulated time; the driver advances the
  network to each release time and ages are measured in simulated time.

With tasks in several processes (:mod:`rtctl.rig.nodes`) a driver may also carry frames that
other processes send (``ecu_owner=False`` for a node's drivers: they neither reset nor step the
ECU) and, in lockstep, waits for each frame's transmission of step k - ``rx_lag[id]``: frames of
a process that runs later in the step arrive one step later; received transmissions are
queued so that one arriving early is applied at its own step.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Literal, Mapping, Sequence

import can

from rtctl.runtime.driver import Driver, DriverHealth
from drivers.canlink import CanLink, SimLink, parse_bus_spec
from drivers.e2e import COUNTER_MODULO
from drivers.frames import LOCKSTEP_DBC, FrameSet, load_dbc
from drivers.rxtx import Receiver, Transmitter
from rtctl.errors import ConfigError, RuntimeFault

LOCKSTEP_RESET = 1
LOCKSTEP_STEP = 2
LOST_AFTER_TIMEOUTS = 3
PRESTART_MARGIN_NS = 1_000_000  # free-running: frames are taken in until 1 ms before t0


def lockstep_frame():
    return load_dbc(LOCKSTEP_DBC).by_name["RTCTL_LOCKSTEP"]


def lockstep_message(spec, command: int, step: int, ecu: int, counter: int) -> can.Message:
    """A ``RTCTL_LOCKSTEP`` frame (``command`` LOCKSTEP_RESET or LOCKSTEP_STEP) for ECU ``ecu``."""
    payload, _ = FrameSet.encode(
        spec, {"lockstep.step[1]": float(step), "lockstep.command[1]": float(command), "lockstep.ecu[1]": float(ecu)}, counter
    )
    return can.Message(arbitration_id=spec.frame_id, data=payload, is_extended_id=False)


class CanDriver(Driver):
    """See the module docstring. Construction is cheap (no bus); ``configure()`` connects."""

    def __init__(
        self,
        name: str,
        frames: FrameSet,
        *,
        sensors: Sequence[str],
        actuators: Sequence[str],
        period_s: float,
        bus,
        held_inputs: Mapping[str, float] | None = None,
        mode: Literal["free", "lockstep"] = "free",
        ecu_index: int = 0,
        known_ids: frozenset[int] | None = None,
        startup_timeout_s: float = 10.0,
        lockstep_timeout_s: float = 2.0,
        latency_signals: bool = True,
        ecu_owner: bool = True,
        rx_lag: Mapping[int, int] | None = None,
    ):
        self.plant_sensors = tuple(sensors)
        rx_frames = frames.frames_for(self.plant_sensors)
        # one diagnostic sensor per received frame: transport latency of the newest frame
        # accepted since the previous read (NaN if none), so it is recorded with the run
        self.latency_names = {f.frame_id: f"{name}.latency_0x{f.frame_id:03X}[us]" for f in rx_frames} if latency_signals else {}
        super().__init__(name, (*self.plant_sensors, *self.latency_names.values()), tuple(actuators))
        if mode not in ("free", "lockstep"):
            raise ConfigError(f"CAN driver '{name}': mode must be 'free' or 'lockstep', got {mode!r}")
        if not 0 <= ecu_index <= 255:
            raise ConfigError(f"CAN driver '{name}': ecu_index must be 0..255, got {ecu_index}")
        self.frames = frames
        self.period_s = float(period_s)
        self.mode = mode
        self.ecu_index = ecu_index
        self.held = {k: float(v) for k, v in (held_inputs or {}).items()}
        self.bus = bus
        if isinstance(bus, str):
            parse_bus_spec(bus)  # validate early
        self.known_ids = known_ids
        self.ecu_owner = ecu_owner  # lockstep: this driver resets and steps the ECU
        self.rx_lag = dict(rx_lag or {})  # lockstep: frame id -> 1 when its sender runs after us in a step
        self.startup_timeout_s = startup_timeout_s
        self.lockstep_timeout_s = lockstep_timeout_s
        for s in self.plant_sensors:
            if s not in frames.by_signal:
                raise ConfigError(f"CAN driver '{name}': no frame carries sensor {s}", file=frames.source)
        for s in (*self.actuators, *self.held):
            if s not in frames.by_signal:
                raise ConfigError(f"CAN driver '{name}': no frame carries actuator {s}", file=frames.source)
        rx = rx_frames
        tx = frames.frames_for((*self.actuators, *self.held))
        both = {f.name for f in rx} & {f.name for f in tx}
        if both:
            raise ConfigError(f"CAN driver '{name}': frame(s) {sorted(both)} would be both sent and received")
        self._rx_specs = rx
        self._tx_specs = tx
        for f in (*rx, *tx):
            f.cycle_steps(self.period_s)  # validates cycle vs period
        self._link = None
        self._network = None

    # -- lifecycle --------------------------------------------------------------------------
    def configure(self) -> None:
        """Connect, then wait for the ECU (free: every sensor frame seen once; lockstep: reset).

        Calling it again on a configured driver does nothing (a node process connects before
        its simulated-clock scheduler starts, so that no lockstep frame is missed)."""
        if self._link is not None:
            return
        if self.known_ids is None:
            from drivers.frames import network_frame_ids

            self.known_ids = network_frame_ids([self.frames])
        if isinstance(self.bus, str):
            from drivers.canlink import link_io_for

            per_release = sum(1.0 / max(f.cycle_steps(self.period_s), 1) for f in self._rx_specs)
            io = "thread" if self.mode == "lockstep" else link_io_for(self.bus, per_release)
            self._link = CanLink(self.bus, rx_ids=[f.frame_id for f in self._rx_specs], io=io,
                                 send_timeout_s=self.lockstep_timeout_s if self.mode == "lockstep" else 0.0)
            late_check = self.mode == "free" and self._link.spec.stamp_clock == "monotonic"
            self._latency_kind = self._link.spec.latency_kind
        else:
            self._network = self.bus
            self._link = SimLink(self.bus, f"rtctl:{self.name}")
            late_check = True  # simulated time is the one clock of every node
            self._latency_kind = SimLink.latency_kind
        self.rx = Receiver(self.frames, self._rx_specs, self.period_s, self.known_ids, late_check=late_check)
        self.tx = Transmitter(self.frames, self._tx_specs, self.period_s)
        self._lockstep_timeouts = 0
        self._consecutive_timeouts = 0
        self._ecu_lost = False
        self._got_step = {fid: -1 for fid in self.rx.by_id}
        self._lock_q = {fid: deque() for fid in self.rx.by_id}
        self._lock_n = {fid: 0 for fid in self.rx.by_id}
        self._seen = {fid: 0 for fid in self.rx.by_id}
        self._started = False
        self._k = 0
        if self.mode == "lockstep":
            self._lock = lockstep_frame()
            self._lock_counter = 0
        self.rx.prepare_fresh_statistics()  # the first release swaps them in (no allocation there)
        for tf in self.tx.all:  # warm the encode path (first calls are slow); counters start again at 0
            self.tx.message(tf, {**{s.name: s.start_value for s in tf.spec.signals}, **self.held})
        self.tx.reset()
        for tf in self.tx.all:
            tf.saturated = 0
        self._link.open(timeout_s=self.startup_timeout_s)
        if self.mode == "lockstep":
            if self.ecu_owner:
                self._lockstep_reset()
        elif self._network is None and self.ecu_owner:
            self._wait_first_frames()

    def _do_shutdown(self) -> None:
        if self._link is not None:
            self._link.close()

    # -- hot path ------------------------------------------------------------------------------
    def _step_of(self, t_s: float) -> int:
        return int(round(t_s / self.period_s))

    def read(self, t_s: float) -> dict[str, float]:
        if not self._started:
            self._start_run()
        if self._network is not None:
            self._network.advance_to(t_s)
            now = self._network.now_s
        elif self.mode == "lockstep":
            now = t_s
        else:
            now = self._link.now()
        if self.mode == "lockstep":
            self._k = self._step_of(t_s)
            self._lockstep_wait(self._k, t_s)
        else:
            self._drain(now)
        rx = self.rx
        out = {s: rx.value(s, now) for s in self.plant_sensors}
        for fid, sig in self.latency_names.items():
            rf = rx.by_id[fid]
            n = rf.n["accepted"]
            out[sig] = rf.last_latency_s * 1e6 if n != self._seen[fid] else math.nan
            self._seen[fid] = n
        return out

    def write(self, t_s: float, commands: Mapping[str, float]) -> None:
        k = self._step_of(t_s)
        if self._network is not None:
            self._network.advance_to(t_s)
        values = self.held if not commands else {**self.held, **commands}
        for tf in self.tx.due(k):
            if self._link.send(self.tx.message(tf, values)):
                tf.sent += 1
            else:
                tf.failed += 1
        if self.mode == "lockstep":
            self._send_lockstep(LOCKSTEP_STEP, k)

    def prestart(self, t0_ns: int | None = None) -> None:
        """Called by the runtime between the start message and t0 (CLOCK_MONOTONIC ns): the
        receivers of this driver's frames looked up (every node has joined by now); free-running,
        the frames that arrive are taken in until just before t0 (a socket queue left alone
        until then would hold only the oldest frames: stale at t0), then :meth:`_start_run`."""
        if self._network is None and hasattr(self._link, "prepare_send"):
            self._link.prepare_send([tf.spec.frame_id for tf in self.tx.all])
        if self.mode != "lockstep" and self._network is None and t0_ns is not None:
            until = t0_ns - PRESTART_MARGIN_NS
            while time.monotonic_ns() < until:
                item = self._link.wait(min(0.005, max(0.0, (until - time.monotonic_ns()) / 1e9)))
                if item is not None:
                    self._process(item[0], item[1], item[0])
        if not self._started:
            self._start_run()

    def _start_run(self) -> None:
        """First release (free-running): what was received while the run was being set up (process
        start, mlockall, other groups' configure) is taken in, then the statistics start from zero."""
        self._started = True
        if self.mode != "lockstep" and self._network is None:  # lockstep and simulated time start with the run
            now = self._link.now()
            self._drain(now)
            self.rx.clear_statistics()
            self._seen = {fid: 0 for fid in self.rx.by_id}
            # a frame whose sender runs later in the period (a node after us) has not been sent
            # at the first release: its signals read 0.0, the scheduler's initial value, as in
            # lockstep and in-process (not NaN) until its first frame comes
            for fid, lag in self.rx_lag.items():
                rf = self.rx.by_id.get(fid)
                if lag and rf is not None and not rf.n["accepted"] and rf.last_rx == -math.inf:
                    rf.values = {sg.name: 0.0 for sg in rf.spec.signals}
                    rf.last_rx = now

    # -- receive -------------------------------------------------------------------------------
    def _drain(self, now: float) -> None:
        link = self._link
        while True:
            item = link.poll()
            if item is None:
                return
            self._process(item[0], item[1], now)

    def _process(self, t_rx: float, msg: can.Message, now: float) -> None:
        if self.mode != "lockstep":
            self.rx.process(t_rx, msg, t_rx, t_read=max(now, t_rx))
            return
        # lockstep: queue each accepted transmission; a read applies the one of its step
        rf = self.rx.process(t_rx, msg, now, apply=False)
        if rf is not None:
            fid = rf.spec.frame_id
            self._lock_q[fid].append((self._lock_n[fid], rf.last_values))
            self._lock_n[fid] += 1

    def _apply_lockstep(self, k: int, now: float) -> None:
        """Make the transmission each due frame has for step k the current value (if it came).

        A frame from a process that runs later in the step (rx_lag 1) has not been sent at
        step 0: its signals read 0.0, the scheduler's initial value, as they do in-process."""
        if k == 0:
            for fid, lag in self.rx_lag.items():
                if lag and fid in self.rx.by_id:
                    rf = self.rx.by_id[fid]
                    rf.values = {sg.name: 0.0 for sg in rf.spec.signals}
                    rf.last_rx = now
        for fid in self._due(k):
            rf = self.rx.by_id[fid]
            want = (k - self.rx_lag.get(fid, 0)) // rf.cycle_steps  # transmission index
            q = self._lock_q[fid]
            while q and q[0][0] < want:
                q.popleft()  # older than wanted: superseded
            if q and q[0][0] == want:
                rf.values = q.popleft()[1]
                rf.last_rx = now
                self._got_step[fid] = k

    # -- lockstep ------------------------------------------------------------------------------
    def _send_lockstep(self, command: int, step: int) -> None:
        self._link.send(lockstep_message(self._lock, command, step, self.ecu_index, self._lock_counter))
        self._lock_counter = (self._lock_counter + 1) % COUNTER_MODULO

    def _due(self, k: int) -> list[int]:
        out = []
        for fid, rf in self.rx.by_id.items():
            j = k - self.rx_lag.get(fid, 0)
            if j >= 0 and j % rf.cycle_steps == 0:
                out.append(fid)
        return out

    def _lockstep_wait(self, k: int, t_s: float) -> None:
        due = self._due(k)
        wait = self.lockstep_timeout_s if k or self.ecu_owner else self.startup_timeout_s  # a node's first step waits for the rig
        deadline = time.monotonic() + (wait if not self._ecu_lost else 0.0)
        while True:
            self._apply_lockstep(k, t_s)
            if all(self._got_step[fid] == k for fid in due):
                self._consecutive_timeouts = 0
                self._ecu_lost = False
                return
            item = self._link.wait(max(0.0, deadline - time.monotonic()))
            if item is not None:
                self._process(item[0], item[1], t_s)
                continue
            if time.monotonic() >= deadline:
                if not self._ecu_lost:
                    self._lockstep_timeouts += 1
                    self._consecutive_timeouts += 1
                    if self._consecutive_timeouts >= LOST_AFTER_TIMEOUTS:
                        self._ecu_lost = True
                return

    def _lockstep_reset(self) -> None:
        self.rx.reset()
        self._got_step = {fid: -1 for fid in self.rx.by_id}
        self._lock_q = {fid: deque() for fid in self.rx.by_id}
        self._lock_n = {fid: 0 for fid in self.rx.by_id}
        self._k = 0
        deadline = time.monotonic() + self.startup_timeout_s
        due = self._due(0)
        while time.monotonic() < deadline:
            self._send_lockstep(LOCKSTEP_RESET, 0)
            retry = time.monotonic() + 0.5
            while time.monotonic() < retry:
                item = self._link.wait(max(0.0, retry - time.monotonic()))
                if item is not None:
                    self._process(item[0], item[1], 0.0)
                self._apply_lockstep(0, 0.0)
                if all(self._got_step[fid] == 0 for fid in due):
                    return
        missing = [self.rx.by_id[fid].spec.name for fid in due if self._got_step[fid] != 0]
        raise RuntimeFault(
            f"CAN driver '{self.name}': no lockstep answer from ECU {self.ecu_index} on {self._bus_text()} "
            f"within {self.startup_timeout_s:g} s (missing frames {missing}); is `rtctl plant ... --mode lockstep` running?"
        )

    def _wait_first_frames(self) -> None:
        """Free-running: wait until the ECU's frames flow (those of later processes, rx_lag 1,
        start with the run)."""
        first = [rf for fid, rf in self.rx.by_id.items() if not self.rx_lag.get(fid, 0)]
        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            if all(rf.n["accepted"] for rf in first):
                return
            item = self._link.wait(0.05)
            if item is not None:
                self._process(item[0], item[1], self._link.now())
        missing = [rf.spec.name for rf in first if not rf.n["accepted"]]
        raise RuntimeFault(
            f"CAN driver '{self.name}': no frames {missing} on {self._bus_text()} within {self.startup_timeout_s:g} s; "
            f"is the plant ECU (`rtctl plant ...`) running on that bus?"
        )

    def _bus_text(self) -> str:
        return self.bus if isinstance(self.bus, str) else "the simulated-time bus"

    # -- reporting -----------------------------------------------------------------------------
    def health(self) -> DriverHealth:
        if not hasattr(self, "rx"):
            return DriverHealth(ok=True, counters={}, message="not configured")
        tot = self.rx.totals()
        lc = self._link.counters
        counters = {
            "frames_rx": tot["rx"],
            "frames_accepted": tot["accepted"],
            "crc_errors": tot["crc_errors"],
            "bad_length_frames": tot["bad_length"],
            "repeated_frames": tot["repeated"],
            "wrong_sequence_frames": tot["wrong_sequence"],
            "counter_jumps": tot["counter_jumps"],
            "frames_lost": tot["frames_lost"],
            "late_frames": tot["late"],
            "resyncs": tot["resyncs"],
            "unknown_id_frames": sum(self.rx.unknown.values()),
            "stale_reads": sum(self.rx.stale.values()),
            "frames_tx": sum(tf.sent for tf in self.tx.all),
            "tx_failures": sum(tf.failed for tf in self.tx.all),
            "saturated_values": sum(tf.saturated for tf in self.tx.all),
            "lockstep_timeouts": self._lockstep_timeouts,
            "error_frames": lc.error_frames,
            "rx_errors": lc.rx_errors,
            "disconnects": lc.disconnects,
            "reconnects": lc.reconnects,
        }
        ts = self._link.transport_stats() if hasattr(self._link, "transport_stats") else {}
        if ts:
            counters["tx_dropped_at_peers"] = ts.get("tx_dropped_full", 0)  # a receiver's queue was full
            counters["rx_refused"] = ts.get("rx_refused", 0)  # a sender outside the bus
        traffic = ("frames_rx", "frames_accepted", "frames_tx", "resyncs")
        faults = {k: v for k, v in counters.items() if k not in traffic and v}
        details = {
            "bus": self._bus_text(),
            "mode": self.mode if self._network is None else "simulated time",
            "latency_kind": self._latency_kind,
            **self.rx.details(),
            "tx_frames": self.tx.details(),
            "link_last_error": lc.last_error,
            "link_io": getattr(self._link, "io", "sim"),
            "io_policy": getattr(self._link, "io_policy", ""),
            "transport": ts,
        }
        return DriverHealth(ok=not faults, counters=counters, message=", ".join(f"{k}={v}" for k, v in faults.items()), details=details)
