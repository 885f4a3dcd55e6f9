"""One rate group's releases, shared by both clocks.

One release of a group at tick ``tick`` (ideal time ``t = tick * tick_ns / 1e9`` s, the value
handed to tasks and drivers):

1. read the signals it consumes from other groups (LET, see :mod:`rtctl.runtime.signal_plan`),
2. ``driver.read(t)`` for each driver in list order,
3. ``task.update(t, inputs)`` for each task in list order,
4. set the signals the group selects (:mod:`rtctl.runtime.selection`),
5. ``driver.write(t, commands)`` for each driver in list order,
6. publish every signal the group produces, valid from ``tick + period_ticks``, and log the
   release (its timing, each task's status and fault, the produced values).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Callable, Mapping

from rtctl.errors import RuntimeFault
from rtctl.platform.clock import release_time_s
from rtctl.runtime.config import RateGroup
from rtctl.runtime.overrun import LATE, RAN, SAFE, OverrunModes
from rtctl.runtime.recorder import GroupLog
from rtctl.runtime.selection import Selector
from rtctl.runtime.shared_signals import SignalRing
from rtctl.runtime.signal_plan import SignalPlan
from rtctl.tasks import FaultAction, FaultCode, fault_code

__all__ = ["GroupRunner"]

_MISSING_OUTPUT = fault_code(FaultCode.MISSING_OUTPUT, FaultAction.HELD)


class GroupRunner:
    """Executes the releases of one group against its rings and log. Real-time safe after __init__."""

    def __init__(
        self,
        group: RateGroup,
        plan: SignalPlan,
        rings: Mapping[str, SignalRing],
        log: GroupLog,
        tick_ns: int,
        periods: Mapping[str, int],
        initial_values: Mapping[str, float],
    ):
        self.group = group
        self.name = group.name
        self.P = group.period_ticks
        self.tick_ns = tick_ns
        self.log = log
        self.own_ring = rings[group.name]
        produced = plan.produced[group.name]
        self.n_prod = len(produced)
        index: dict[str, int] = {s: i for i, s in enumerate(produced)}
        external: dict[str, list[str]] = {}
        selects = plan.selects.get(group.name, ())
        for s in [
            *(s for t in group.tasks for s in t.inputs),
            *(s for d in group.drivers for s in d.actuators),
            *Selector.inputs(selects),
        ]:
            if s not in index:
                index[s] = len(index)
                external.setdefault(plan.producers[s].group, []).append(s)
        self.cur: list[float] = [float(initial_values.get(s, 0.0)) for s in index]
        self.sources = []
        for src, sigs in external.items():
            src_index = {s: i for i, s in enumerate(plan.produced[src])}
            pairs = tuple((src_index[s], index[s]) for s in sigs)
            self.sources.append((rings[src], periods[src], pairs))
        self.drivers = [
            (d, tuple((s, index[s]) for s in d.sensors), tuple((s, index[s]) for s in d.actuators))
            for d in group.drivers
        ]
        self.tasks = [
            (t, tuple((s, index[s]) for s in t.inputs), tuple((s, index[plan.column(t.name, s)]) for s in t.outputs))
            for t in group.tasks
        ]
        self.selector = Selector(selects, index) if selects else None
        self.overrun = OverrunModes(group.tasks)
        m = len(self.tasks)
        self._ts = [0] * m
        self._te = [0] * m
        self._fault = [0] * m
        self.current_tick = -1

    # lifecycle (not real-time safe)
    def configure(self) -> None:
        for d in self.group.drivers:
            d.configure()
        for t in self.group.tasks:
            t.configure()

    def prestart(self, t0_ns: int | None = None) -> None:
        """Between the start message and ``t0_ns`` (CLOCK_MONOTONIC; not real-time safe): each
        driver that has a ``prestart(t0_ns)`` (the CAN driver: take in what arrives until just
        before t0, start its statistics) does it now, so the first release does only a
        release's work and reads fresh values."""
        for d in self.group.drivers:
            fn = getattr(d, "prestart", None)
            if fn is not None:
                fn(t0_ns)

    def shutdown(self) -> list[str]:
        problems = []
        for d in self.group.drivers:
            try:
                d.shutdown()
            except Exception as exc:  # keep shutting the others down
                problems.append(f"driver '{d.name}' shutdown: {type(exc).__name__}: {exc}")
        return problems

    def final_report(self) -> dict:
        health = {}
        for d in self.group.drivers:
            try:
                health[d.name] = asdict(d.health())
            except Exception as exc:
                health[d.name] = {"ok": False, "counters": {}, "message": f"health() raised {type(exc).__name__}: {exc}"}
        switches = self.selector.switch_records() if self.selector is not None else []
        return {"counters": {t.name: t.counters.as_dict() for t in self.group.tasks}, "driver_health": health,
                "switches": switches}

    # hot path
    def release(self, tick: int, start_ns: int, late: bool, clock: Callable[[], int]) -> None:
        """Run one release at ``tick`` (``late``: the group is behind; apply the overrun policies)."""
        self.current_tick = tick
        t = release_time_s(tick, self.tick_ns)
        cur = self.cur
        log = self.log
        for ring, p, pairs in self.sources:
            r = ring.read(tick)
            if r.underrun:
                log.count("ring_underruns")
            elif r.valid_from_tick < (tick // p) * p:
                log.count("stale_reads")
            if r.retries:
                log.count("torn_retries", r.retries)
            vals = r.values.tolist()
            for si, li in pairs:
                cur[li] = vals[si]
        for drv, sensors, _ in self.drivers:
            out = drv.read(t)
            for s, li in sensors:
                try:
                    cur[li] = float(out[s])
                except KeyError:
                    raise RuntimeFault(f"driver '{drv.name}' read() returned no value for its sensor '{s}'") from None
        modes = self.overrun.late if late else self.overrun.normal
        ts_list = self._ts
        te_list = self._te
        faults = self._fault
        for j, (task, ins, outs) in enumerate(self.tasks):
            ts_list[j] = clock()
            mode = modes[j]
            if mode == RAN or mode == LATE:
                out = task.update(t, {s: cur[li] for s, li in ins})
                faults[j] = task.release_fault
            elif mode == SAFE:
                out = task.safe_outputs()
                faults[j] = 0
            else:
                out = None
                faults[j] = 0
            if out is not None:
                for s, li in outs:
                    v = out.get(s)
                    if v is None:
                        task.counters.exceptions += 1
                        task.counters.last_fault = f"t={t:.6f}s output {s} missing; previous value held"
                        faults[j] = _MISSING_OUTPUT
                    else:
                        cur[li] = float(v)
            te_list[j] = clock()
        if late:
            self.overrun.count_late(log)
        if self.selector is not None:
            self.selector.apply(tick, cur)
        for drv, _, acts in self.drivers:
            drv.write(t, {s: cur[li] for s, li in acts})
        prod = cur[: self.n_prod]
        self.own_ring.publish(tick + self.P, prod)
        log.append(tick, start_ns, clock(), ts_list, te_list, modes, prod, faults)

    def skip(self, n: int) -> None:
        """The whole group skips ``n`` due releases (all tasks SKIP)."""
        self.overrun.count_skipped(self.log, n)
