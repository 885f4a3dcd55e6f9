"""Bring a CAN bus up (and down): SocketCAN ``vcan0`` when the kernel has it, else the local unix bus.

:func:`bus_up` picks, in order (``transport="auto"``):
1. ``vcan0`` if it exists and is up (python-can's ``find_available_interfaces``);
2. ``vcan0`` created with ``ip link add dev vcan0 type vcan`` where the kernel and the user
   allow it (``create_vcan``), remembered so that :func:`bus_down` deletes it again;
3. the hub-less unix-datagram bus (:mod:`drivers.unixcan`): a private directory, no process.
``transport="hub"`` starts a python-can-remote hub (:mod:`drivers.hub`) on 127.0.0.1 and a
free port instead (a bus that spans hosts); ``"unix"`` skips vcan.

:func:`require_bus_up` checks that the transport a spec names is up (one-line
:class:`BusNotUpError` otherwise): a node must not wait for a bus that nobody brought up.

:class:`BusHandle` is what was brought up (its ``spec`` is the bus spec to use) and knows how
to stop it. ``rtctl bus up`` keeps the handle in a state file so that ``rtctl bus down`` (a
later command) can stop it; ``rtctl run`` keeps it in memory and stops it at the end.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from drivers.canlink import is_loopback_host
from rtctl.errors import RtctlError

VCAN = "vcan0"
REPO_ROOT = Path(__file__).resolve().parent.parent


class BusUpError(RtctlError):
    pass


class BusNotUpError(BusUpError):
    """The bus a spec names is not up (no vcan interface, no unix bus directory, no hub)."""


TRANSPORTS = ("auto", "unix", "hub")


def require_bus_up(spec_text: str) -> None:
    """Raise :class:`BusNotUpError` (one line naming the spec) unless the transport of ``spec_text`` is up."""
    from drivers.canlink import parse_bus_spec

    spec = parse_bus_spec(spec_text)
    if spec.kind == "socketcan":
        if sys.platform == "linux" and not Path(f"/sys/class/net/{spec.channel}").exists():
            raise BusNotUpError(f"bus {spec.text} is not up: no network interface {spec.channel} "
                                f"(`rtctl bus up` uses vcan0 where the kernel has CAN, else the unix bus)")
        return
    if spec.kind == "unix":
        from drivers.unixcan import bus_is_up

        ok, why = bus_is_up(spec.channel)
        if not ok:
            raise BusNotUpError(f"bus {spec.text} is not up: {why} (bring it up with `rtctl bus up --name {spec.channel}`)")
        return
    if spec.kind == "remote":
        import socket
        from urllib.parse import urlparse

        u = urlparse(spec.channel)
        try:
            socket.create_connection((u.hostname, u.port), timeout=1.0).close()
        except OSError as exc:
            raise BusNotUpError(f"bus {spec.text} is not up: no hub at {u.hostname}:{u.port} ({exc.strerror or exc})") from None


def socketcan_interfaces() -> list[str]:
    """CAN interfaces that are up (python-can's own detection, ``ip -json link``)."""
    if sys.platform != "linux":
        return []
    from can.interfaces.socketcan.utils import find_available_interfaces

    return list(find_available_interfaces())


def try_create_vcan(name: str = VCAN) -> tuple[bool, str]:
    """``ip link add dev NAME type vcan`` + ``ip link set up NAME``; (ok, message)."""
    for cmd in (["ip", "link", "add", "dev", name, "type", "vcan"], ["ip", "link", "set", "up", name]):
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=5)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return False, f"{' '.join(cmd)}: {exc}"
        if r.returncode != 0:
            if cmd[2] == "add":
                return False, f"{' '.join(cmd)}: {r.stderr.strip() or r.returncode}"
            subprocess.run(["ip", "link", "delete", name], capture_output=True, timeout=5)
            return False, f"{' '.join(cmd)}: {r.stderr.strip() or r.returncode}"
    return True, f"created {name}"


def child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _pdeathsig():
    """preexec_fn: the child gets SIGTERM when the process that started it dies (Linux)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except Exception:
        pass


@dataclass
class BusHandle:
    """A bus that was brought up: ``spec`` to connect to; ``kind`` hub | socketcan."""

    spec: str
    kind: str  # hub | socketcan | unix
    pid: int | None = None  # hub process
    channel: str | None = None  # unix bus name
    created_vcan: str | None = None
    note: str = ""

    def alive(self) -> bool:
        if self.kind == "unix":
            from drivers.unixcan import bus_is_up

            return bool(self.channel) and bus_is_up(self.channel)[0]
        if self.kind != "hub" or self.pid is None:
            return self.kind == "socketcan" and VCAN in socketcan_interfaces()
        return _is_our_hub(self.pid)

    def stop(self, timeout_s: float = 3.0) -> str:
        """Stop what was started (hub process, created vcan, unix bus directory); safe to call twice."""
        if self.kind == "unix" and self.channel:
            from drivers.unixcan import bus_dir, remove_bus_dir

            ch, self.channel = self.channel, None
            remove_bus_dir(ch)
            return f"unix bus {bus_dir(ch)} removed"
        if self.kind == "hub" and self.pid is not None:
            pid, self.pid = self.pid, None
            if not _is_our_hub(pid):
                return f"hub pid {pid} was not running"
            os.kill(pid, signal.SIGTERM)
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and _is_our_hub(pid):
                _reap(pid)
                time.sleep(0.02)
            if _is_our_hub(pid):
                os.kill(pid, signal.SIGKILL)
                _reap(pid, block=True)
                return f"hub pid {pid} killed (did not stop on SIGTERM)"
            _reap(pid)
            return f"hub pid {pid} stopped"
        if self.created_vcan:
            name, self.created_vcan = self.created_vcan, None
            subprocess.run(["ip", "link", "delete", name], capture_output=True, timeout=5)
            return f"{name} deleted"
        return "nothing to stop"


def _reap(pid: int, block: bool = False) -> None:
    try:
        os.waitpid(pid, 0 if block else os.WNOHANG)
    except ChildProcessError:
        pass


def _is_our_hub(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read().split(b"\0")
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z" and b"drivers.hub" in cmd


def start_hub(*, host: str = "127.0.0.1", port: int = 0, allow_non_loopback: bool = False,
              detached: bool = False, timeout_s: float = 15.0, log_path: str | Path | None = None,
              rt_priority: int = 0, cpus: list[int] | None = None) -> BusHandle:
    """Start a hub process; ``detached`` keeps it running after this process exits (otherwise it
    gets SIGTERM when the *thread* that started it ends: Linux's parent-death signal).

    Its stderr goes to ``log_path`` (default: ``hub-<pid>.log`` in the state directory).
    """
    if not is_loopback_host(host) and not allow_non_loopback:
        raise BusUpError(f"refusing to bind the CAN hub to non-loopback address {host}; "
                         f"pass --allow-non-loopback if you really mean it")
    fd, port_file = tempfile.mkstemp(prefix="rtctl-hub-", suffix=".port")
    os.close(fd)
    os.unlink(port_file)
    cmd = [sys.executable, "-m", "drivers.hub", "--host", host, "--port", str(port), "--port-file", port_file]
    if allow_non_loopback:
        cmd.append("--allow-non-loopback")
    if rt_priority:
        cmd += ["--rt-priority", str(rt_priority)]
    if cpus:
        cmd += ["--cpus", ",".join(map(str, cpus))]
    log_path = Path(log_path) if log_path else state_dir() / f"hub-{os.getpid()}-{time.time_ns()}.log"
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(
            cmd, env=child_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log,
            start_new_session=True, preexec_fn=None if detached else _pdeathsig,
        )
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if os.path.exists(port_file):
                spec = Path(port_file).read_text().strip()
                return BusHandle(spec=spec, kind="hub", pid=proc.pid,
                                 note=f"python-can-remote hub (virtual backend) pid {proc.pid}, log {log_path}")
            if proc.poll() is not None:
                err = log_path.read_text(errors="replace").strip()
                raise BusUpError(f"the CAN hub exited with status {proc.returncode}: {err.splitlines()[-1] if err else ''}")
            time.sleep(0.02)
        proc.kill()
        proc.wait()
        raise BusUpError(f"the CAN hub did not report its port within {timeout_s:g} s (log {log_path})")
    finally:
        if os.path.exists(port_file):
            os.unlink(port_file)


def start_unix_bus(name: str) -> BusHandle:
    from drivers.unixcan import create_bus_dir

    d = create_bus_dir(name, owner=f"rtctl pid {os.getpid()}")
    return BusHandle(spec=f"unix:{name}", kind="unix", channel=name,
                     note=f"hub-less unix-datagram bus in {d} (python-can interface rtctl_unix, channel {name})")


def bus_up(*, prefer_vcan: bool = True, create_vcan: bool = True, host: str = "127.0.0.1", port: int = 0,
           allow_non_loopback: bool = False, detached: bool = False, rt_priority: int = 0,
           cpus: list[int] | None = None, log_path: str | Path | None = None, transport: str = "auto",
           name: str | None = None) -> BusHandle:
    """Bring a bus up (see the module docstring). ``name``: the unix bus's name (default: one per process)."""
    if transport not in TRANSPORTS:
        raise BusUpError(f"transport must be one of {', '.join(TRANSPORTS)}, got {transport!r}")
    notes = []
    if prefer_vcan and transport == "auto":
        if VCAN in socketcan_interfaces():
            return BusHandle(spec=f"socketcan:{VCAN}", kind="socketcan", note=f"existing {VCAN}")
        if create_vcan:
            ok, msg = try_create_vcan(VCAN)
            if ok:
                return BusHandle(spec=f"socketcan:{VCAN}", kind="socketcan", created_vcan=VCAN, note=msg)
            notes.append(f"no {VCAN} ({msg})")
    if transport in ("auto", "unix"):
        h = start_unix_bus(name or f"run-{os.getpid()}-{time.time_ns() % 10**9}")
        if notes:
            h.note = "; ".join([*notes, h.note])
        return h
    h = start_hub(host=host, port=port, allow_non_loopback=allow_non_loopback, detached=detached,
                  rt_priority=rt_priority, cpus=cpus, log_path=log_path)
    if notes:
        h.note = "; ".join([*notes, h.note])
    return h


# -- state file for `rtctl bus up` / `rtctl bus down` --------------------------------------------


def state_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    d = Path(base) / f"rtctl-{os.getuid()}"
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    return d


def state_file(name: str) -> Path:
    if not name.replace("-", "").replace("_", "").isalnum():
        raise BusUpError(f"bus name {name!r} must be letters, digits, '-' or '_'")
    return state_dir() / f"bus-{name}.json"


def save_handle(name: str, h: BusHandle) -> Path:
    f = state_file(name)
    tmp = f.with_name(f.name + ".tmp")
    tmp.write_text(json.dumps(asdict(h)))
    tmp.replace(f)
    return f


def load_handle(name: str) -> BusHandle | None:
    f = state_file(name)
    if not f.is_file():
        return None
    try:
        return BusHandle(**json.loads(f.read_text()))
    except (ValueError, TypeError):
        return None


def forget_handle(name: str) -> None:
    state_file(name).unlink(missing_ok=True)
