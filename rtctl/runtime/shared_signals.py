"""Signals shared between rate groups: a seqlock ring per producer group.

Each producer group publishes, at the end of every release, the vector of all signals it
produces into a ring of ``n_slots`` (>= 3) slots. A slot is::

    [ seq (int64) | valid_from_tick (int64) | value_0 (float64) | ... | value_{n-1} (float64) ]

Single writer (the producer group). ``publish``: ``seq`` odd -> write values and
``valid_from_tick`` -> ``seq`` even (+2 per write). Writes go round robin, so the writer
always overwrites the *oldest* slot and never the newest ``n_slots - 1`` publications.

After each write the writer stores the slot index in a ``head`` word (a hint for readers).

Readers (any number, any process) call ``read(tick)``: walking back from ``head``, take the
newest slot whose ``valid_from_tick <= tick`` (logical-execution-time semantics: release k of
a producer with period P publishes with ``valid_from_tick = (k+1)*P``, its deadline), copy its
values and re-check its ``seq``; if the slot changed meanwhile (a torn read) the read is
retried. If no slot is old enough (a reader that is late by more than ``n_slots - 1``
producer periods) the oldest slot is returned and flagged ``underrun``.

The same class runs on an in-process buffer (``SignalRing.local``, simulated clock) or on
``multiprocessing.shared_memory`` (``SignalRing.create_shared`` / ``SignalRing.attach``,
real clock). Values are plain numpy views either way.

Memory ordering: the protocol relies on stores becoming visible in program order and loads
not being reordered with each other, which x86-64 (TSO) guarantees. On weakly ordered CPUs
(ARM) a fence would be needed between the steps; CPython offers none, so treat the shared
variant as x86-64 only until that is measured there.

``SharedArrays`` is the generic helper underneath: named numpy arrays laid out in one
shared-memory block (or one local buffer), used for the ring and for the release logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from rtctl.errors import RuntimeFault

__all__ = ["ArraySpec", "SharedArrays", "SignalRing", "RingRead", "TornReadError"]

_ALIGN = 64  # cache-line alignment of every array in a block


@dataclass(frozen=True)
class ArraySpec:
    """Shape and dtype of one named array of a :class:`SharedArrays` block."""

    shape: tuple[int, ...]
    dtype: str

    @property
    def nbytes(self) -> int:
        return int(np.dtype(self.dtype).itemsize * math.prod(self.shape))


def _layout(specs: Mapping[str, ArraySpec]) -> tuple[dict[str, int], int]:
    offsets: dict[str, int] = {}
    off = 0
    for name, spec in specs.items():
        offsets[name] = off
        off += -(-max(spec.nbytes, 1) // _ALIGN) * _ALIGN
    return offsets, max(off, _ALIGN)


class SharedArrays:
    """Named numpy arrays in one memory block, either process-local or in shared memory.

    ``SharedArrays.local(specs)`` allocates a zeroed in-process buffer;
    ``SharedArrays.create(specs)`` a zeroed ``SharedMemory`` block (the creator owns it and
    must ``unlink()`` it); ``SharedArrays.attach(name, specs)`` maps an existing block in
    another process; pickling a shared block (``spawn``) re-attaches it by name. With the
    ``fork`` start method a child simply keeps using the parent's object (the mapping is
    inherited).
    """

    def __init__(self, specs: Mapping[str, ArraySpec], buf, shm: shared_memory.SharedMemory | None, owner: bool):
        self.specs = dict(specs)
        self._shm = shm
        self._owner = owner
        offsets, self.nbytes = _layout(self.specs)
        self.arrays: dict[str, np.ndarray] = {}
        for name, spec in self.specs.items():
            self.arrays[name] = np.ndarray(spec.shape, dtype=spec.dtype, buffer=buf, offset=offsets[name])

    @classmethod
    def local(cls, specs: Mapping[str, ArraySpec]) -> "SharedArrays":
        _, size = _layout(specs)
        raw = np.zeros(size + _ALIGN, dtype=np.uint8)
        skip = -raw.ctypes.data % _ALIGN
        return cls(specs, raw[skip : skip + size], None, owner=True)

    @classmethod
    def create(cls, specs: Mapping[str, ArraySpec], name: str | None = None) -> "SharedArrays":
        _, size = _layout(specs)
        shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        shm.buf[:size] = bytes(size)
        return cls(specs, shm.buf, shm, owner=True)

    @classmethod
    def attach(cls, name: str, specs: Mapping[str, ArraySpec], *, untrack: bool = False) -> "SharedArrays":
        """Map an existing block.

        A child of the creating process shares its resource tracker: attaching registers the
        name again (a no-op) and the creator's ``unlink()`` unregisters it once, so leave
        ``untrack`` False. An *unrelated* process (a monitor attaching to a running run) must
        pass ``untrack=True``, or its tracker would unlink the block when it exits (Python < 3.13).
        """
        shm = shared_memory.SharedMemory(name=name, create=False)
        if untrack:
            try:
                resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
            except Exception:  # pragma: no cover - tracker details differ between versions
                pass
        return cls(specs, shm.buf, shm, owner=False)

    def __reduce__(self):
        """Pickle a shared block by name (``spawn`` children re-attach); local blocks refuse."""
        if self._shm is None:
            raise TypeError("a process-local SharedArrays block cannot be sent to another process")
        return (SharedArrays.attach, (self._shm.name, self.specs))

    @property
    def name(self) -> str | None:
        """Shared-memory name (``None`` for a local block)."""
        return self._shm.name if self._shm is not None else None

    @property
    def shared(self) -> bool:
        return self._shm is not None

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def close(self) -> None:
        """Drop the numpy views and unmap the block (views must not be used afterwards)."""
        self.arrays = {}
        if self._shm is not None:
            try:
                self._shm.close()
            except BufferError:  # someone still holds a view; the mapping goes with the process
                pass

    def unlink(self) -> None:
        """Remove a shared block (creator only); safe to call twice."""
        if self._shm is not None and self._owner:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass
            self._owner = False


class TornReadError(RuntimeFault):
    """A ring read kept seeing a slot being rewritten (should never happen with >= 3 slots)."""


class RingRead(NamedTuple):
    """Result of :meth:`SignalRing.read`."""

    valid_from_tick: int
    values: np.ndarray
    retries: int = 0  # torn reads detected and retried
    underrun: bool = False  # no slot was old enough; the oldest slot was returned


class SignalRing:
    """Seqlock ring of published signal vectors (one writer, many readers). See module doc."""

    HEADER_WORDS = 2  # seq, valid_from_tick

    def __init__(self, signals: Sequence[str], n_slots: int, block: SharedArrays, *, max_retries: int = 10_000):
        self.signals = tuple(signals)
        self.n_slots = n_slots
        self.block = block
        self.max_retries = max_retries
        words = block["slots"]
        self._ints = words  # int64 view: [:, 0] seq, [:, 1] valid_from_tick
        self._floats = words.view(np.float64)[:, self.HEADER_WORDS :]  # float64 view of the values
        self._hdr = words[:, : self.HEADER_WORDS]
        self._head = block["head"]
        self._next = 1  # slot the next publish goes to (slot 0 holds the initial values)

    # -- construction --------------------------------------------------------------------
    @staticmethod
    def specs(n_signals: int, n_slots: int) -> dict[str, ArraySpec]:
        """Memory layout of a ring (for callers that allocate the block themselves)."""
        return {
            "head": ArraySpec((2,), "int64"),  # [index of the newest slot, number of publications]
            "slots": ArraySpec((n_slots, SignalRing.HEADER_WORDS + n_signals), "int64"),
        }

    @classmethod
    def _check(cls, signals: Sequence[str], n_slots: int) -> None:
        if isinstance(n_slots, bool) or not isinstance(n_slots, int) or n_slots < 3:
            raise ValueError(f"a signal ring needs at least 3 slots, got n_slots={n_slots!r}")
        if len(set(signals)) != len(signals):
            raise ValueError(f"duplicate signal names in ring: {list(signals)}")

    @classmethod
    def local(
        cls, signals: Sequence[str], n_slots: int = 3, initial: Sequence[float] | None = None, *, initial_tick: int = 0
    ) -> "SignalRing":
        """A ring on a plain in-process buffer (simulated clock)."""
        cls._check(signals, n_slots)
        ring = cls(signals, n_slots, SharedArrays.local(cls.specs(len(signals), n_slots)))
        ring._init(initial, initial_tick)
        return ring

    @classmethod
    def create_shared(
        cls,
        signals: Sequence[str],
        n_slots: int = 8,
        initial: Sequence[float] | None = None,
        *,
        initial_tick: int = 0,
        name: str | None = None,
    ) -> "SignalRing":
        """A ring in a new shared-memory block (the creator must ``unlink()`` it)."""
        cls._check(signals, n_slots)
        ring = cls(signals, n_slots, SharedArrays.create(cls.specs(len(signals), n_slots), name=name))
        ring._init(initial, initial_tick)
        return ring

    @classmethod
    def attach(cls, name: str, signals: Sequence[str], n_slots: int, *, untrack: bool = False) -> "SignalRing":
        """Map a ring created by another process (see :meth:`SharedArrays.attach` for ``untrack``)."""
        cls._check(signals, n_slots)
        ring = cls(signals, n_slots, SharedArrays.attach(name, cls.specs(len(signals), n_slots), untrack=untrack))
        ring._next = (int(ring._head[0]) + 1) % n_slots  # a writer that attaches continues after the newest
        return ring

    def __reduce__(self):
        return (SignalRing._rebuild, (self.signals, self.n_slots, self.block, self._next, self.max_retries))

    @classmethod
    def _rebuild(cls, signals, n_slots, block, nxt, max_retries) -> "SignalRing":
        ring = cls(signals, n_slots, block, max_retries=max_retries)
        ring._next = nxt
        return ring

    def _init(self, initial: Sequence[float] | None, initial_tick: int) -> None:
        init = np.zeros(len(self.signals)) if initial is None else np.asarray(initial, dtype=np.float64)
        if init.shape != (len(self.signals),):
            raise ValueError(f"initial values have shape {init.shape}, ring has {len(self.signals)} signals")
        self._ints[:] = 0
        self._floats[0, :] = init
        self._ints[0, 1] = initial_tick
        self._ints[0, 0] = 2
        self._head[0] = 0
        self._head[1] = 0
        self._next = 1

    @property
    def name(self) -> str | None:
        return self.block.name

    # -- writer --------------------------------------------------------------------------
    def publish(self, valid_from_tick: int, values) -> None:
        """Publish a value vector valid from ``valid_from_tick`` on. Single writer; real-time safe."""
        i = self._next
        ints = self._ints
        seq = int(ints[i, 0])
        ints[i, 0] = seq + 1  # odd: slot being written
        self._floats[i, :] = values
        ints[i, 1] = valid_from_tick
        ints[i, 0] = seq + 2  # even: slot consistent
        head = self._head
        head[0] = i  # readers start looking here
        head[1] += 1
        self._next = (i + 1) % self.n_slots

    # -- reader --------------------------------------------------------------------------
    def read(self, tick: int) -> RingRead:
        """Newest consistent publication with ``valid_from_tick <= tick``. Real-time safe.

        Walks back from the newest slot (the writer's ``head`` hint), so the usual case looks
        at one or two slots.
        """
        ints = self._ints
        floats = self._floats
        n = self.n_slots
        for attempt in range(self.max_retries):
            h = int(self._head[0])
            torn = False
            for back in range(n):
                i = (h - back) % n
                seq = int(ints[i, 0])
                if seq == 0 or seq & 1:  # never written / being rewritten (it is the oldest)
                    continue
                vf = int(ints[i, 1])
                if vf <= tick:
                    values = floats[i].copy()
                    if int(ints[i, 0]) == seq:
                        return RingRead(vf, values, attempt, False)
                    torn = True
                    break
            if torn:
                continue
            # no slot old enough: the reader is late by more than n_slots-1 publications
            for fwd in range(1, n + 1):
                i = (h + fwd) % n
                seq = int(ints[i, 0])
                if seq == 0 or seq & 1:
                    continue
                vf = int(ints[i, 1])
                values = floats[i].copy()
                if int(ints[i, 0]) == seq:
                    return RingRead(vf, values, attempt, True)
                break
            else:
                raise TornReadError("signal ring has no published slot (not initialised?)")
        raise TornReadError(f"signal ring read torn {self.max_retries} times in a row")

    def latest(self) -> RingRead:
        """Newest consistent publication regardless of its valid_from_tick (for monitoring)."""
        return self.read(2**62)

    # -- lifecycle -----------------------------------------------------------------------
    def close(self) -> None:
        self.block.close()

    def unlink(self) -> None:
        self.block.unlink()
