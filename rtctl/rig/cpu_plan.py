"""The rig's CPU plan: one rate-monotonic SCHED_FIFO order and a CPU placement across every process.

Every process of a real-clock rig run gets its place from :func:`plan_rig`:

- **Priorities, rate-monotonic across processes.** Each distinct period of the rig (rate groups,
  plant ECUs, nodes) is a band, the fastest highest: band ``r`` has its top at
  ``TOP - BAND * r``. Inside a band: the transport process (the websocket hub, band 0 only: it
  carries the 1 ms frames), then the plant ECUs of that period (they stand for hardware, and
  their tick is short), then the rate groups and nodes of that period. For the default rig:
  clutch ECU 90, 1 ms group 89 (with the hub: hub 90, ECU 89, group 88); 10 ms slip group 79;
  hydrostat ECU 70, 100 ms group and the DNMPC agents 69. The supervisor (recording, rerun, CPU accounting) and the nodes' own
  supervisors stay SCHED_OTHER: below every one of them.
- **I/O threads.** Links of the unix bus that a 1 ms consumer drains at its release have no
  thread (:class:`drivers.canlink.CanLink`, ``io="poll"``). A link that keeps an I/O thread
  runs it one priority *above* its owner (a frame is taken in when it arrives, not when the
  owner's computation ends), and the process's GIL switch interval is cut to
  :data:`drivers.canlink.IO_SWITCH_INTERVAL_S` so the owner yields the GIL quickly; the
  receiver's "io" hop (queued -> taken in, :class:`drivers.rxtx.HopStats`) measures it.
- **CPUs, following the measured load.** :data:`MEASURED_LOAD` holds the per-process CPU
  use measured on this project's 2-core machine (unix bus, default rig). With two or more
  CPUs the fastest band (the 1 ms chain: transport, clutch ECU, 1 ms group) gets the last CPU
  to itself when its load fits in :data:`CHAIN_BUDGET` of it, so a slow group's long
  computation never shares a CPU with it and 1 ms frames never cross CPUs; everything else
  shares the other CPUs. If the chain does not fit, its ECUs move to the other CPUs. One CPU:
  no pinning, the priorities alone.

The plan is recorded in ``rt_os.json`` (``cpu_plan``) and as one line of the run summary.
Where SCHED_FIFO or mlockall are refused, each process reports it and the run warns once
per feature and goes on (:func:`rtctl.platform.rt_os.warn_failed_features`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Sequence

TOP = 90
BAND = 10
CHAIN_BUDGET = 0.6  # the fastest band gets a CPU of its own if its load fits in this share of it
# (measured: with the hub, ~70 % of the chain's CPU, the 1 ms group missed 1139 of 10000 releases: the
# hub's threads wake per frame above it; the hub and the ECU then go to the other CPUs)

# CPU use per process [% of one core], measured with `rtctl run` (default rig, unix bus) on the
# 2-core development machine; keys: kind and period [ms]. Used to place processes on CPUs.
MEASURED_LOAD = {
    ("ecu", 1.0): 18.0,
    ("group", 1.0): 20.0,
    ("group", 10.0): 8.0,
    ("group", 100.0): 5.0,
    ("ecu", 100.0): 2.0,
    ("node", 100.0): 3.0,
    ("transport", 1.0): 30.0,  # the websocket hub (the unix bus has no process)
    ("supervisor", None): 6.0,
}


def _load(kind: str, period_ms: float | None) -> float:
    if (kind, period_ms) in MEASURED_LOAD:
        return MEASURED_LOAD[(kind, period_ms)]
    if period_ms is None:
        return 5.0
    return max(1.0, 20.0 / max(period_ms, 1.0))  # a rough cost per release of 0.2 ms


@dataclass(frozen=True)
class Placement:
    name: str  # "hub", "ecu clutch", "g1ms", "node agent1", "supervisor"
    kind: str  # transport | ecu | group | node | supervisor
    period_ms: float | None
    priority: int | None  # SCHED_FIFO priority; None: SCHED_OTHER
    cpus: tuple[int, ...] | None  # None: not pinned
    load_percent: float  # expected, from MEASURED_LOAD


@dataclass
class CpuPlan:
    processes: list[Placement] = field(default_factory=list)
    cpus: tuple[int, ...] = ()
    note: str = ""

    def get(self, name: str) -> Placement | None:
        return next((p for p in self.processes if p.name == name), None)

    def as_dict(self) -> dict:
        return {"cpus": list(self.cpus), "note": self.note, "processes": [asdict(p) for p in self.processes],
                "expected_load_percent_per_cpu": self.load_per_cpu()}

    def load_per_cpu(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for p in self.processes:
            cs = p.cpus or self.cpus
            for c in cs:
                out[str(c)] = round(out.get(str(c), 0.0) + p.load_percent / max(len(cs), 1), 1)
        return out

    def summary_line(self) -> str:
        by_cpu: dict[tuple[int, ...] | None, list[Placement]] = {}
        for p in self.processes:
            by_cpu.setdefault(p.cpus, []).append(p)
        parts = []
        for cpus, procs in sorted(by_cpu.items(), key=lambda kv: (kv[0] is None, kv[0] or ())):
            where = "any CPU" if cpus is None else "CPU " + ",".join(map(str, cpus))
            procs = sorted(procs, key=lambda p: -(p.priority or 0))
            load = sum(p.load_percent for p in procs)
            parts.append(f"{where}: " + ", ".join(f"{p.name} {('FIFO ' + str(p.priority)) if p.priority else 'OTHER'}"
                                                 for p in procs) + f" (~{load:.0f} %)")
        return "CPU plan: " + "; ".join(parts) + (f" [{self.note}]" if self.note else "")


def plan_rig(groups: Sequence[tuple[str, float]], ecus: Sequence[tuple[str, float]], nodes: Sequence[tuple[str, float]],
             *, hub: bool, cpus: Sequence[int]) -> CpuPlan:
    """The plan for a rig with rate groups ``(name, period_ms)``, ECUs ``(plant, period_ms)``,
    nodes ``(name, period_ms)``, a hub process or not, on ``cpus`` (see the module docstring)."""
    periods = sorted({p for _, p in (*groups, *ecus, *nodes)})
    band = {p: TOP - BAND * i for i, p in enumerate(periods)}
    fastest = periods[0] if periods else None
    procs: list[tuple[str, str, float | None, int | None]] = []
    if hub and fastest is not None:
        procs.append(("hub", "transport", fastest, band[fastest]))
    for name, p in ecus:
        procs.append((f"ecu {name}", "ecu", p, band[p] - (1 if hub and p == fastest else 0)))
    off = 1 + (1 if hub else 0)
    for name, p in groups:
        procs.append((name, "group", p, band[p] - off if p == fastest else band[p] - 1))
    for name, p in nodes:
        procs.append((f"node {name}", "node", p, band[p] - off if p == fastest else band[p] - 1))
    procs.append(("supervisor", "supervisor", None, None))
    cpus = tuple(sorted(cpus))
    note = ""
    placed: list[Placement] = []
    if len(cpus) < 2:
        note = "one CPU: priorities only"
        for n, k, p, pr in procs:
            placed.append(Placement(n, k, p, pr, None, _load(k, p)))
        return CpuPlan(placed, cpus, note)
    own, rest = (cpus[-1],), cpus[:-1]
    chain = [(n, k, p, pr) for n, k, p, pr in procs if p == fastest and k != "supervisor"]
    chain_load = sum(_load(k, p) for _, k, p, _ in chain)
    chain_ecus_out = chain_load > 100.0 * CHAIN_BUDGET
    if chain_ecus_out:
        note = f"1 ms chain ~{chain_load:.0f} % > {100 * CHAIN_BUDGET:.0f} % of a CPU: its ECUs share the other CPUs"
    for n, k, p, pr in procs:
        in_chain = p == fastest and k != "supervisor" and not (chain_ecus_out and k in ("ecu", "transport"))
        placed.append(Placement(n, k, p, pr, own if in_chain else rest, _load(k, p)))
    return CpuPlan(placed, cpus, note)
