"""A hub-less CAN bus between the processes of one host: Unix datagram sockets in a private directory.

python-can interface ``rtctl_unix`` (entry point ``can.interface``), so python-can's and
cantools' tools work on the rig's bus unchanged::

    python -m can.logger -i rtctl_unix -c rig        # channel: a bus name or the bus directory
    python -m can.viewer -i rtctl_unix -c rig

How it works (vcan's broadcast, without a kernel CAN module or a relay process):

- A bus is a directory (``bus_dir(name)``: ``$XDG_RUNTIME_DIR/rtctl-<uid>/can-<name>``, or
  ``/tmp/rtctl-<uid>/...``), mode 0700 and owned by the user, with a ``bus.json`` marker
  written by whoever brought it up (:func:`create_bus_dir`, ``rtctl bus up``). A bus whose
  directory or marker is missing, or whose directory is not private, is not up: opening it
  raises :class:`can.CanInitializationError` naming the directory.
- Each bus object (a node) binds its own ``AF_UNIX``/``SOCK_DGRAM`` socket ``n-<pid>-<rand>.sock``
  there. ``send`` writes one datagram to every other node's socket, non-blocking: a node
  whose queue is full (dead, stopped or slow) loses that frame and the drop is counted
  (``stats["tx_dropped_full"]``); a socket nobody holds any more is forgotten and removed
  (``stats["peers_lost"]``). A sender never waits for a receiver.
- Filters are the receiver's (python-can's ``can_filters``, applied on receive). Like the
  acceptance filter of a CAN controller or SocketCAN's in-kernel filter, a node also publishes
  them next to its socket (``.flt``) so that senders skip frames it would discard: it is not
  woken for them, and the kernel's short datagram queue (``net.unix.max_dgram_qlen``, often
  10) holds only frames the node wants.
- Who may send: only sockets bound in the bus directory (0700: this user only), checked per
  datagram with the sender's address and its kernel credentials (``SO_PASSCRED``: the uid must
  be ours). Anything else (an unbound socket, another uid) is refused and counted
  (``stats["rx_refused"]``). Nothing here is reachable from another machine.
- Stamps: the datagram carries the sender's ``time.monotonic()`` at the send call
  (``Message.timestamp``, as the rig's hub preserves it); the kernel stamps the datagram when
  it is queued at the receiver (``SO_TIMESTAMPNS``, converted to ``time.monotonic()``), which
  the receiver gets as ``msg.t_transport`` on :class:`StampedMessage`: the hop "sender call ->
  in the receiver's queue" and the hop "queue -> read" are measured apart.

``recv(0)`` never blocks, so a periodic consumer can drain the socket at its own release
without an I/O thread (:class:`drivers.canlink.CanLink` does that for this backend).
"""

from __future__ import annotations

import errno
import json
import os
import secrets
import select
import socket
import stat
import struct
import tempfile
import time
from pathlib import Path
from typing import Any

import can

__all__ = ["UnixDgramBus", "StampedMessage", "bus_dir", "create_bus_dir", "remove_bus_dir", "bus_is_up", "MARKER"]

MARKER = "bus.json"
_MAGIC = 0xC7
_HDR = struct.Struct("<BBBBId")  # magic, flags, dlc, len(data), arbitration id, sender stamp (monotonic s)
_F_EXT, _F_RTR, _F_ERR, _F_FD, _F_BRS, _F_ESI = 1, 2, 4, 8, 16, 32
_MAX_DGRAM = _HDR.size + 64
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_SCM_TIMESTAMPNS = _SO_TIMESTAMPNS
_ANC = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(12)
_TS = struct.Struct("qq")
_CRED = struct.Struct("iII")
RESCAN_S = 0.02  # a sender looks for joined/left nodes (directory mtime) at most this often (joins also say hello)
FULL_RESCAN_S = 1.0  # ... and lists the directory at least this often (belt and braces, see _scan)
RECENT_MTIME_S = 0.05  # an mtime this recent may hide a change in the same clock tick: list again
_MAGIC_HELLO = 0xC8  # "a node joined": receivers look for peers again before their next send


class StampedMessage(can.Message):
    """A received frame with the kernel's queueing stamp (``t_transport``, monotonic s; None if absent)."""

    __slots__ = ("t_transport",)

    def __init__(self, *args, t_transport: float | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.t_transport = t_transport


def runtime_base() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    d = Path(base) / f"rtctl-{os.getuid()}"
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    return d


def bus_dir(channel: str) -> Path:
    """The directory of bus ``channel``: an absolute path as given, else ``<runtime base>/can-<name>``."""
    if not channel:
        raise ValueError("the rtctl_unix interface needs a channel (a bus name or its directory)")
    if os.path.isabs(channel):
        return Path(channel)
    if not channel.replace("-", "").replace("_", "").replace(".", "").isalnum():
        raise ValueError(f"bus name {channel!r} must be letters, digits, '-', '_' or '.'")
    return runtime_base() / f"can-{channel}"


def _private_problem(d: Path) -> str | None:
    try:
        st = os.stat(d)
    except FileNotFoundError:
        return f"no bus directory {d}"
    except OSError as exc:
        return f"bus directory {d}: {exc.strerror}"
    if not stat.S_ISDIR(st.st_mode):
        return f"{d} is not a directory"
    if st.st_uid != os.getuid():
        return f"bus directory {d} belongs to uid {st.st_uid}, not to this user ({os.getuid()})"
    if st.st_mode & 0o077:
        return f"bus directory {d} is not private (mode {stat.S_IMODE(st.st_mode):o}, needs 700)"
    if not (d / MARKER).is_file():
        return f"bus directory {d} has no {MARKER} (not brought up)"
    return None


def bus_is_up(channel: str) -> tuple[bool, str]:
    d = bus_dir(channel)
    p = _private_problem(d)
    return (p is None, p or f"bus directory {d}")


def create_bus_dir(channel: str, owner: str = "") -> Path:
    """Create (or take over) bus ``channel``'s directory, mode 0700, with its marker."""
    d = bus_dir(channel)
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    st = os.stat(d)
    if st.st_uid != os.getuid():
        raise PermissionError(f"bus directory {d} belongs to uid {st.st_uid}")
    tmp = d / (MARKER + ".tmp")
    tmp.write_text(json.dumps({"pid": os.getpid(), "created_unix": time.time(), "owner": owner}))
    tmp.replace(d / MARKER)
    return d


def remove_bus_dir(channel: str) -> None:
    """Remove bus ``channel``'s directory (its sockets and marker); nodes still open see it as down."""
    d = bus_dir(channel)
    if not d.is_dir():
        return
    for p in d.iterdir():
        try:
            p.unlink()
        except OSError:
            pass
    try:
        d.rmdir()
    except OSError:
        pass


_busy_ns = time.perf_counter_ns
_new = object.__new__


def _mono_minus_real() -> float:
    return time.monotonic() - time.time()


class UnixDgramBus(can.BusABC):
    """See the module docstring. ``channel``: bus name or directory."""

    def __init__(self, channel: Any = None, can_filters=None, receive_own_messages: bool = False,
                 fd: bool = True, **kwargs):
        channel = str(channel or kwargs.pop("name", "") or "")
        self._dir = bus_dir(channel)
        problem = _private_problem(self._dir)
        if problem is not None:
            raise can.CanInitializationError(f"bus rtctl_unix:{channel} is not up: {problem}")
        self.channel_info = f"rtctl_unix {self._dir}"
        self._channel = channel
        self._receive_own = bool(receive_own_messages)
        self._name = f"n-{os.getpid()}-{secrets.token_hex(4)}"
        self._path = str(self._dir / f"{self._name}.sock")
        self._flt_path = self._dir / f"{self._name}.flt"
        self._prefix = str(self._dir) + os.sep
        self._uid = os.getuid()
        self.stats = dict.fromkeys(("tx_frames", "tx_datagrams", "tx_dropped_full", "peers_lost", "rx_frames",
                                    "rx_refused", "rx_malformed", "tx_waited", "cpu_ns"), 0)
        # cpu_ns: time spent in send and receive, waits excluded (perf_counter: a thread CPU clock
        # costs a system call, ~1.3 us, per reading: more than a send)
        self._peers: list[tuple[str, list | None]] = []  # (path, filter hint or None = all)
        self._targets: dict[tuple[int, bool], list[str]] = {}  # (id, extended) -> peer paths
        self._dir_mtime = -1
        self._next_scan = 0.0
        self._next_full_scan = 0.0
        self._hints: dict[str, list | None] = {}
        self._offset = _mono_minus_real()
        self._next_offset = time.monotonic() + 0.5
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._is_shutdown_local = False
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            self._sock.setblocking(False)
            self._filter_hint = None
            super().__init__(channel=channel, can_filters=can_filters, **kwargs)  # calls _apply_filters
            self._write_filter_hint()  # before binding: a sender that sees the socket sees its filters
            self._sock.bind(self._path)
        except OSError as exc:
            self._sock.close()
            self._flt_path.unlink(missing_ok=True)
            raise can.CanInitializationError(f"bus rtctl_unix:{channel}: cannot bind {self._path}: {exc}") from exc
        self._poller = select.poll()
        self._poller.register(self._sock.fileno(), select.POLLIN)
        self._scan(force=True)
        hello = _HDR.pack(_MAGIC_HELLO, 0, 0, 0, 0, time.monotonic())
        for path, _ in self._peers:  # the directory's mtime clock is coarse: tell the others we are here
            try:
                self._sock.sendto(hello, path)
            except OSError:
                pass

    # -- filters -------------------------------------------------------------------------------
    def _apply_filters(self, filters) -> None:
        if filters:
            hint = []
            for f in filters:
                ext = f.get("extended")
                hint.append([int(f["can_id"]), int(f["can_mask"]), None if ext is None else bool(ext)])
            self._filter_hint = hint
        else:
            self._filter_hint = None
        if getattr(self, "_sock", None) is not None and os.path.exists(getattr(self, "_path", "")):
            self._write_filter_hint()

    def _write_filter_hint(self) -> None:
        if self._filter_hint is None:
            self._flt_path.unlink(missing_ok=True)
            return
        tmp = self._flt_path.with_suffix(".flt.tmp")
        tmp.write_text(json.dumps(self._filter_hint))
        tmp.replace(self._flt_path)

    @staticmethod
    def _hint_accepts(hint, arb_id: int, ext: bool) -> bool:
        for can_id, mask, fext in hint:
            if fext is not None and fext != ext:
                continue
            if (arb_id ^ can_id) & mask == 0:
                return True
        return False

    # -- peers -----------------------------------------------------------------------------------
    def _scan(self, force: bool = False) -> None:
        try:
            m = os.stat(self._dir).st_mtime_ns
        except OSError:
            self._peers = []
            self._targets = {}
            return
        now = time.monotonic()
        if m == self._dir_mtime and not force and now < self._next_full_scan \
                and time.time_ns() - m > RECENT_MTIME_S * 1e9:
            return
        reuse = m == self._dir_mtime and not force  # same directory state: filter hints unchanged
        self._dir_mtime = m
        self._next_full_scan = now + FULL_RESCAN_S
        peers = []
        try:
            names = os.listdir(self._dir)
        except OSError:
            names = []
        for n in sorted(names):
            if not n.endswith(".sock"):
                continue
            p = self._prefix + n
            if p == self._path and not self._receive_own:
                continue
            if reuse and p in self._hints:
                hint = self._hints[p]
            else:
                try:
                    hint = json.loads((self._dir / (n[:-5] + ".flt")).read_text())
                except (OSError, ValueError):
                    hint = None  # none or unreadable: send everything, the receiver filters
            peers.append((p, hint))
        self._peers = peers
        self._hints = dict(peers)
        self._targets = {}

    def prepare_targets(self, ids, extended: bool = False) -> None:
        """Look the receivers of ``ids`` up now (not real-time safe), so the first sends do not."""
        self._scan(force=True)
        for i in ids:
            key = (int(i), bool(extended))
            self._targets[key] = [path for path, hint in self._peers
                                  if hint is None or self._hint_accepts(hint, key[0], key[1])]

    @property
    def peers(self) -> list[str]:
        self._scan()
        return [p for p, _ in self._peers]

    # -- send ------------------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """One datagram to every other node.

        ``timeout`` None or 0 (the rig's free-running nodes): never waits; a node whose queue is
        full loses the frame, counted. ``timeout`` > 0 (lockstep, where every frame matters):
        waits up to that long for each full queue to make room (backpressure, as a CAN node
        waits for the bus), then drops and counts."""
        c0 = _busy_ns()
        now = time.monotonic()
        if now >= self._next_scan:
            self._next_scan = now + RESCAN_S
            self._scan()
        data = bytes(msg.data)
        flags = ((_F_EXT if msg.is_extended_id else 0) | (_F_RTR if msg.is_remote_frame else 0)
                 | (_F_ERR if msg.is_error_frame else 0) | (_F_FD if msg.is_fd else 0)
                 | (_F_BRS if msg.bitrate_switch else 0) | (_F_ESI if msg.error_state_indicator else 0))
        ts = msg.timestamp or now
        dgram = _HDR.pack(_MAGIC, flags, msg.dlc, len(data), msg.arbitration_id, ts) + data
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        targets = self._targets.get(key)
        if targets is None:  # the peers whose filter hint accepts this id (cached until the peers change)
            targets = self._targets[key] = [path for path, hint in self._peers
                                            if hint is None or self._hint_accepts(hint, key[0], key[1])]
        sendto = self._sock.sendto
        st = self.stats
        lost = None
        for path in targets:
            try:
                sendto(dgram, path)
                st["tx_datagrams"] += 1
            except BlockingIOError:
                if timeout and self._send_waiting(dgram, path, timeout):
                    st["tx_datagrams"] += 1
                    st["tx_waited"] += 1
                else:
                    st["tx_dropped_full"] += 1
            except (ConnectionRefusedError, FileNotFoundError):
                (lost := lost or []).append(path)
            except OSError as exc:
                if exc.errno in (errno.ENOBUFS, errno.EAGAIN):
                    st["tx_dropped_full"] += 1
                else:
                    raise can.CanOperationError(f"rtctl_unix send to {path}: {exc}") from exc
        st["tx_frames"] += 1
        if lost:
            self._forget(lost)
        st["cpu_ns"] += _busy_ns() - c0

    def _send_waiting(self, dgram: bytes, path: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            time.sleep(50e-6)
            try:
                self._sock.sendto(dgram, path)
                return True
            except BlockingIOError:
                continue
            except OSError:
                return False
        return False

    def _forget(self, paths: list[str]) -> None:
        self.stats["peers_lost"] += len(paths)
        self._peers = [(p, h) for p, h in self._peers if p not in paths]
        self._targets = {}
        for p in paths:  # nobody is bound there (the node died): remove it for everyone
            for q in (p, p[:-5] + ".flt"):
                try:
                    os.unlink(q)
                except OSError:
                    pass

    # -- receive ---------------------------------------------------------------------------------
    def _recv_internal(self, timeout: float | None):
        st = self.stats
        c0 = _busy_ns()
        deadline = None if timeout is None else time.monotonic() + timeout
        recvmsg = self._sock.recvmsg
        while True:
            try:
                data, anc, _flags, addr = recvmsg(_MAX_DGRAM, _ANC)
            except BlockingIOError:
                if timeout == 0:
                    st["cpu_ns"] += _busy_ns() - c0
                    return None, True
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    st["cpu_ns"] += _busy_ns() - c0
                    return None, True
                st["cpu_ns"] += _busy_ns() - c0  # the wait is not transport work
                self._poller.poll(None if left is None else max(1, int(left * 1000 + 0.999)))
                c0 = _busy_ns()
                continue
            except OSError as exc:
                raise can.CanOperationError(f"rtctl_unix receive: {exc}") from exc
            t_k = None
            uid = -1
            for level, typ, val in anc:
                if level == socket.SOL_SOCKET:
                    if typ == _SCM_TIMESTAMPNS and len(val) >= 16:
                        s, ns = _TS.unpack_from(val)
                        t_k = s + ns * 1e-9
                    elif typ == socket.SCM_CREDENTIALS and len(val) >= 12:
                        uid = _CRED.unpack_from(val)[1]
            if not addr or not addr.startswith(self._prefix) or uid != self._uid:
                self.stats["rx_refused"] += 1  # not a node of this bus (unbound socket, other user)
                continue
            if len(data) < _HDR.size:
                self.stats["rx_malformed"] += 1
                continue
            magic, flags, dlc, n, arb, ts = _HDR.unpack_from(data)
            if magic == _MAGIC_HELLO:
                self._next_scan = 0.0
                self._dir_mtime = -1  # list the directory before the next send
                continue
            if magic != _MAGIC or len(data) != _HDR.size + n:
                self.stats["rx_malformed"] += 1
                continue
            if t_k is not None:
                now = time.monotonic()
                if now >= self._next_offset:
                    self._offset = _mono_minus_real()
                    self._next_offset = now + 0.5
                t_k += self._offset
            st["rx_frames"] += 1
            # the fields python-can's constructor would set (check=False), without its argument handling
            msg = _new(StampedMessage)
            msg.timestamp = ts
            msg.arbitration_id = arb
            msg.is_extended_id = bool(flags & _F_EXT)
            msg.is_remote_frame = bool(flags & _F_RTR)
            msg.is_error_frame = bool(flags & _F_ERR)
            msg.channel = self._channel
            msg.dlc = dlc
            msg.data = bytearray(data[_HDR.size:])
            msg.is_fd = bool(flags & _F_FD)
            msg.is_rx = True
            msg.bitrate_switch = bool(flags & _F_BRS)
            msg.error_state_indicator = bool(flags & _F_ESI)
            msg.t_transport = t_k
            st["cpu_ns"] += _busy_ns() - c0
            return msg, False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown_local:
            return
        self._is_shutdown_local = True
        try:
            self._sock.close()
        finally:
            for p in (self._path, str(self._flt_path)):
                try:
                    os.unlink(p)
                except OSError:
                    pass
            super().shutdown()

    @staticmethod
    def _detect_available_configs():
        try:
            base = runtime_base()
        except OSError:
            return []
        return [{"interface": "rtctl_unix", "channel": p.name[4:]} for p in sorted(base.glob("can-*"))
                if _private_problem(p) is None]
