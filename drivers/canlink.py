"""Bus spec strings and one node's link to a python-can bus.

A bus is chosen by one spec string (python-can's interface registry style: the backend is
named, imported only when chosen):

    socketcan:vcan0            SocketCAN (Linux, kernel CAN: vcan or a real can0)
    unix:NAME                  the hub-less local bus (:mod:`drivers.unixcan`, python-can
                               interface ``rtctl_unix``; ``rtctl bus up`` creates it)
    remote:ws://127.0.0.1:PORT/ a python-can-remote hub (``rtctl bus up --transport hub``)
    virtual:NAME               python-can's in-process virtual bus (tests)

:class:`CanLink` owns one bus object: an I/O thread receives frames as they arrive and stamps
them on arrival, detects errors and disconnects (any exception from the backend, an error
frame) and reconnects; ``send`` is called from the owner's real-time thread and never raises.
The I/O thread follows its owner's real-time scheduling: when the thread that opened the link
runs SCHED_FIFO/RR at priority p (set after ``open``, as a rate-group process does), the I/O
thread takes the same policy at p + 1, so a frame is taken in when it arrives, not when the
owner's computation ends (the rig's CPU plan leaves a gap between the bands of different
periods, so p + 1 is still below the next faster process). To keep the I/O thread from
waiting for its own process's GIL, ``open`` lowers the interpreter's switch interval to
:data:`IO_SWITCH_INTERVAL_S`. The receiver's "io" hop measures what is left of that wait.
:class:`SimLink` is the same interface over a simulated-time node (no thread, no clock).

I/O: ``io="poll"`` (the default for the ``unix`` bus, whose kernel queue is the receive FIFO
and which stamps each frame on queueing) has no thread: ``poll()`` takes the frames in from
the socket in the owner's thread, at its release, so no I/O thread wakes per frame and none
waits for the owner's GIL. ``io="thread"`` (every other backend) keeps the I/O thread.

Sender stamps: unix, remote and virtual buses carry the sender's ``Message.timestamp`` (rtctl nodes
set it to ``time.monotonic()`` when sending; the hub preserves it), so ``arrival - timestamp``
is the one-way transport latency. SocketCAN replaces it by the kernel's receive stamp
(CLOCK_REALTIME): there the latency is kernel-to-application only (``LinkInfo.latency_kind``).
"""

from __future__ import annotations

import ipaddress
import os
import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable, Literal
from urllib.parse import urlparse

import can

from rtctl.errors import ConfigError, RtctlError


IO_SWITCH_INTERVAL_S = 2e-4  # a thread-mode link's process hands the GIL over at least this often
POLL_MAX_FRAMES_PER_PERIOD = 4.0  # poll mode only where a release takes in at most this many frames


def unix_dgram_queue_len() -> int:
    """The kernel's datagram queue limit of a unix socket (``net.unix.max_dgram_qlen``; +1 in practice)."""
    try:
        with open("/proc/sys/net/unix/max_dgram_qlen") as f:
            return int(f.read().strip()) + 1
    except (OSError, ValueError):
        return 11


def link_io_for(spec: "BusSpec | str", frames_per_period: float) -> str:
    """I/O mode for a consumer that takes in ``frames_per_period`` frames per release: "poll" on
    the unix bus when they fit in the socket's queue with margin, else "thread"."""
    spec = parse_bus_spec(spec) if isinstance(spec, str) else spec
    if spec.kind != "unix":
        return "thread"
    limit = min(POLL_MAX_FRAMES_PER_PERIOD, unix_dgram_queue_len() / 2.0)
    return "poll" if frames_per_period <= limit else "thread"


class BusOpenError(RtctlError):
    """The bus named by a spec could not be opened."""


@dataclass(frozen=True)
class BusSpec:
    kind: Literal["socketcan", "remote", "virtual", "unix"]
    channel: str
    text: str

    @property
    def stamp_clock(self) -> Literal["monotonic", "realtime"]:
        return "realtime" if self.kind == "socketcan" else "monotonic"

    @property
    def latency_kind(self) -> str:
        return "kernel receive stamp -> application" if self.kind == "socketcan" else "sender -> receiver (one way)"


def parse_bus_spec(text: str) -> BusSpec:
    """Parse ``socketcan:IFACE`` | ``remote:ws://HOST:PORT/`` | ``virtual:NAME`` (ValueError naming the text)."""
    if not isinstance(text, str) or ":" not in text:
        raise ConfigError(f"bus spec {text!r} must be socketcan:IFACE, unix:NAME, remote:ws://HOST:PORT/ or virtual:NAME")
    kind, _, rest = text.partition(":")
    if kind == "socketcan":
        if not rest or "/" in rest or len(rest) > 15:
            raise ConfigError(f"bus spec {text!r}: socketcan needs an interface name such as vcan0 or can0")
        return BusSpec("socketcan", rest, text)
    if kind == "remote":
        u = urlparse(rest)
        if u.scheme not in ("ws", "wss") or not u.hostname or not u.port:
            raise ConfigError(f"bus spec {text!r}: remote needs a hub address ws://HOST:PORT/")
        return BusSpec("remote", rest, text)
    if kind == "virtual":
        if not rest:
            raise ConfigError(f"bus spec {text!r}: virtual needs a channel name")
        return BusSpec("virtual", rest, text)
    if kind == "unix":
        from drivers.unixcan import bus_dir

        try:
            bus_dir(rest)
        except ValueError as exc:
            raise ConfigError(f"bus spec {text!r}: {exc}") from None
        return BusSpec("unix", rest, text)
    raise ConfigError(f"bus spec {text!r}: unknown bus kind '{kind}' (known: socketcan, unix, remote, virtual)")


def is_loopback_host(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# Identifier ranges no rtctl DBC uses: every node accepts them, so a frame there is seen and
# counted as an unknown id (0x600-0x6FF, 0x7F0-0x7FF; generated plant frames use 0x500-0x5FF).
UNASSIGNED_FILTERS = ({"can_id": 0x600, "can_mask": 0x700, "extended": False},
                      {"can_id": 0x7F0, "can_mask": 0x7F0, "extended": False})


def acceptance_filters(rx_ids) -> list[dict] | None:
    """python-can filters accepting ``rx_ids`` and the unassigned ranges (None: accept everything)."""
    if rx_ids is None:
        return None
    return [*({"can_id": int(i), "can_mask": 0x7FF, "extended": False} for i in sorted(set(rx_ids))), *UNASSIGNED_FILTERS]


def open_bus(spec: BusSpec | str, can_filters: list[dict] | None = None) -> can.BusABC:
    """Open the python-can bus of ``spec`` (BusOpenError on failure).

    ``can_filters`` (python-can's acceptance filters) are applied where the backend does it
    best: in the kernel for SocketCAN, in the hub's per-client bus for a remote hub (a client
    is then sent only the frames it accepts), in python-can for the virtual bus.
    """
    spec = parse_bus_spec(spec) if isinstance(spec, str) else spec
    try:
        if spec.kind == "socketcan":
            return can.Bus(interface="socketcan", channel=spec.channel, receive_own_messages=False, can_filters=can_filters)
        if spec.kind == "virtual":
            return can.Bus(interface="virtual", channel=spec.channel, preserve_timestamps=True, can_filters=can_filters)
        if spec.kind == "unix":
            from drivers.unixcan import UnixDgramBus

            return UnixDgramBus(channel=spec.channel, can_filters=can_filters)
        return _remote_bus(spec.channel, can_filters)
    except Exception as exc:  # each backend raises its own types (OSError, CanError, RemoteError, ...)
        raise BusOpenError(f"cannot open bus {spec.text}: {type(exc).__name__}: {exc}") from exc


def _remote_bus_class():
    from can_remote import RemoteBus
    from can_remote.websocket import WebsocketClosed

    class RemoteBusBounded(RemoteBus):
        """python-can-remote's client with a shutdown that cannot hang on a dead hub."""

        def __init__(self, channel: str, can_filters: list[dict] | None = None):
            config = {"receive_own_messages": False, "preserve_timestamps": True}
            if can_filters is not None:
                config["can_filters"] = can_filters  # applied by the hub's bus for this client
            super().__init__(channel, **config)

        def shutdown(self) -> None:
            if self._is_shutdown:
                return
            try:
                self.remote_protocol.close()
                deadline = time.monotonic() + 0.5
                while time.monotonic() < deadline:
                    self.remote_protocol.recv(0.05)
            except (WebsocketClosed, OSError, ValueError, can.CanError):
                pass
            finally:
                try:
                    self.socket.close()
                except OSError:
                    pass
                can.BusABC.shutdown(self)

    return RemoteBusBounded


def _remote_bus(channel: str, can_filters: list[dict] | None = None) -> can.BusABC:
    return _remote_bus_class()(channel, can_filters)


@dataclass
class LinkCounters:
    rx_frames: int = 0
    tx_frames: int = 0
    tx_errors: int = 0
    rx_errors: int = 0
    error_frames: int = 0
    disconnects: int = 0
    reconnects: int = 0
    open_failures: int = 0
    last_error: str = ""


class CanLink:
    """A node's connection to a real bus (see the module docstring). Not picklable once open."""

    def __init__(self, spec: BusSpec | str, *, reconnect_interval_s: float = 0.1, rx_ids=None,
                 opener: Callable[..., can.BusABC] = open_bus, io: str = "auto", send_timeout_s: float = 0.0):
        """``rx_ids``: the identifiers this node receives (acceptance filtering, see
        :func:`acceptance_filters`); None receives everything. ``io``: "thread", "poll" or
        "auto" (poll on the unix bus, a thread otherwise; see the module docstring)."""
        self.spec = parse_bus_spec(spec) if isinstance(spec, str) else spec
        if io not in ("auto", "thread", "poll"):
            raise ValueError(f"io must be 'auto', 'thread' or 'poll', got {io!r}")
        self.io = ("poll" if self.spec.kind == "unix" else "thread") if io == "auto" else io
        self.send_timeout_s = float(send_timeout_s)  # unix bus: > 0 waits for a full receiver (lockstep)
        self._next_reopen = 0.0
        self._filters = acceptance_filters(rx_ids)
        self._opener = opener
        self.reconnect_interval_s = reconnect_interval_s
        self.clock = time.time if self.spec.stamp_clock == "realtime" else time.monotonic
        self.counters = LinkCounters()
        self._bus: can.BusABC | None = None
        self._rx: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._up = threading.Event()
        self._thread: threading.Thread | None = None
        self._owner_tid: int | None = None
        self.io_policy = "SCHED_OTHER"

    @property
    def up(self) -> bool:
        return self._up.is_set()

    def open(self, timeout_s: float = 5.0) -> None:
        """Connect (retrying until ``timeout_s``) and start the I/O thread. Not real-time safe."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._bus = self._opener(self.spec, self._filters)
                break
            except BusOpenError as exc:
                self.counters.open_failures += 1
                if time.monotonic() >= deadline:
                    raise
                self.counters.last_error = str(exc)
                time.sleep(self.reconnect_interval_s)
        self._up.set()
        self._owner_tid = threading.get_native_id()
        if self.io == "poll":
            return
        import sys

        if sys.getswitchinterval() > IO_SWITCH_INTERVAL_S:
            sys.setswitchinterval(IO_SWITCH_INTERVAL_S)
        self._thread = threading.Thread(target=self._io_loop, name=f"can-io-{self.spec.text}", daemon=True)
        self._thread.start()

    def prepare_send(self, ids) -> None:
        """Let the backend look up the receivers of ``ids`` before the run (the unix bus); not real-time safe."""
        fn = getattr(self._bus, "prepare_targets", None)
        if fn is not None:
            fn(ids)

    def transport_stats(self) -> dict:
        """The backend's own counters (the unix bus: drops at full queues, refused senders, ...)."""
        bus = self._bus
        st = getattr(bus, "stats", None)
        return dict(st) if isinstance(st, dict) else {}

    # -- owner thread ----------------------------------------------------------------------
    def now(self) -> float:
        return self.clock()

    def send(self, msg: can.Message) -> bool:
        """Send; False if it failed. Never raises.

        ``msg.timestamp`` is set to the link clock unless the caller set it (a frame whose data
        is older than its sending, e.g. a delayed frame, keeps its creation time).
        """
        bus = self._bus
        if bus is None or not self._up.is_set():
            self.counters.tx_errors += 1
            return False
        if not msg.timestamp:
            msg.timestamp = self.clock()
        try:
            if self.spec.kind == "unix":
                bus.send(msg, self.send_timeout_s)
            else:
                bus.send(msg)
        except Exception as exc:  # backend-specific: CanOperationError, OSError, RemoteError ...
            self.counters.tx_errors += 1
            self.counters.last_error = f"send: {type(exc).__name__}: {exc}"
            if isinstance(exc, ConnectionError) or type(exc).__name__ == "WebsocketClosed":
                self.counters.disconnects += 1
                self._up.clear()  # the connection is gone: the I/O thread reconnects
            return False
        self.counters.tx_frames += 1
        return True

    def poll(self) -> tuple[float, can.Message] | None:
        """Next received ``(arrival, message)`` or None. Real-time safe."""
        if self.io == "poll":
            return self._take(0.0)
        try:
            return self._rx.get_nowait()
        except queue.Empty:
            return None

    def wait(self, timeout_s: float) -> tuple[float, can.Message] | None:
        if self.io == "poll":
            return self._take(max(timeout_s, 0.0))
        try:
            return self._rx.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return None

    def _take(self, timeout_s: float) -> tuple[float, can.Message] | None:
        """Poll mode: one frame straight from the bus in the owner's thread (reopens a lost bus)."""
        c = self.counters
        bus = self._bus
        if bus is None or not self._up.is_set():
            now = time.monotonic()
            if self._stop.is_set() or now < self._next_reopen:
                return None
            self._next_reopen = now + self.reconnect_interval_s
            self._close_bus()
            try:
                self._bus = self._opener(self.spec, self._filters)
                self._up.set()
                c.reconnects += 1
            except BusOpenError as exc:
                c.last_error = str(exc)
            return None
        while True:
            try:
                msg = bus.recv(timeout_s)
            except Exception as exc:
                c.rx_errors += 1
                c.disconnects += 1
                c.last_error = f"receive: {type(exc).__name__}: {exc}"
                self._up.clear()
                return None
            if msg is None:
                return None
            if msg.is_error_frame:
                c.error_frames += 1
                continue
            c.rx_frames += 1
            return self.clock(), msg

    def close(self) -> None:
        """Stop the I/O thread and shut the bus down; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_bus()

    # -- I/O thread --------------------------------------------------------------------------
    def _close_bus(self) -> None:
        bus, self._bus = self._bus, None
        self._up.clear()
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:
                pass

    def _follow_owner_priority(self) -> None:
        """Take the owner thread's real-time policy at one priority below (see the module docstring)."""
        if not hasattr(os, "sched_getscheduler") or self._owner_tid is None:
            return
        try:
            policy = os.sched_getscheduler(self._owner_tid)
            if policy not in (os.SCHED_FIFO, os.SCHED_RR):
                return
            prio = min(99, os.sched_getparam(self._owner_tid).sched_priority + 1)
            if os.sched_getscheduler(0) != policy or os.sched_getparam(0).sched_priority != prio:
                os.sched_setscheduler(0, policy, os.sched_param(prio))
                self.io_policy = f"{'SCHED_FIFO' if policy == os.SCHED_FIFO else 'SCHED_RR'} {prio}"
        except OSError:
            pass

    def _io_loop(self) -> None:
        c = self.counters
        next_check = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_check:
                self._follow_owner_priority()
                next_check = now + 0.25
            bus = self._bus
            if bus is None or not self._up.is_set():
                if bus is not None:
                    self._close_bus()
                try:
                    self._bus = self._opener(self.spec, self._filters)
                    self._up.set()
                    c.reconnects += 1
                except BusOpenError as exc:
                    c.last_error = str(exc)
                    self._stop.wait(self.reconnect_interval_s)
                continue
            try:
                msg = bus.recv(0.05)
            except Exception as exc:  # WebsocketClosed, RemoteError, CanOperationError, OSError ...
                if self._stop.is_set():
                    break
                c.rx_errors += 1
                c.disconnects += 1
                c.last_error = f"receive: {type(exc).__name__}: {exc}"
                self._up.clear()
                continue
            if msg is None:
                continue
            t = self.clock()
            if msg.is_error_frame:
                c.error_frames += 1
                continue
            c.rx_frames += 1
            self._rx.put((t, msg))


class SimLink:
    """:class:`CanLink`'s interface over a simulated-time node; ``now`` is the network's time."""

    def __init__(self, network, name: str):
        self.network = network
        self.node = network.node(name)
        self.counters = LinkCounters()
        self.spec = None

    up = True
    latency_kind = "queued -> received (simulated wire time)"

    def open(self, timeout_s: float = 0.0) -> None:
        pass

    def now(self) -> float:
        return self.network.now_s

    def send(self, msg: can.Message) -> bool:
        if not msg.timestamp:
            msg.timestamp = self.network.now_s
        self.node.send(msg)
        self.counters.tx_frames += 1
        return True

    def poll(self) -> tuple[float, can.Message] | None:
        item = self.node.recv_stamped()
        if item is not None:
            self.counters.rx_frames += 1
        return item

    def wait(self, timeout_s: float) -> tuple[float, can.Message] | None:
        return self.poll()

    def close(self) -> None:
        self.node.shutdown()
