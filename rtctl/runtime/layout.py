"""The validated set-up of a run: groups, data-flow plan, release order, priorities, CPUs, buffer sizes."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping, Sequence

from rtctl.runtime.config import RateGroup, SchedulerConfig
from rtctl.runtime.events import GroupInfo, SignalInfo, build_group_infos
from rtctl.platform.rt_os import available_cpus, default_affinity, rate_monotonic_priorities
from rtctl.runtime.selection import SignalSelect
from rtctl.runtime.signal_plan import SignalPlan, build_signal_plan

__all__ = ["RunLayout"]


@dataclass(frozen=True)
class RunLayout:
    """Everything a run derives from its configuration before anything runs (see :meth:`build`).

    ``order``: group indices in rate-monotonic order (fastest first, stable for equal periods),
    the release order within a tick under the simulated clock. ``priorities`` and ``affinity``:
    SCHED_FIFO priority and CPU set per group (real clock); ``supervisor_cpus``: the supervisor's
    CPU set (None: not pinned). ``group_infos``/``signal_infos``: the recording's view.
    """

    config: SchedulerConfig
    groups: tuple[RateGroup, ...]
    plan: SignalPlan
    periods: dict[str, int]
    order: list[int]
    priorities: dict[str, int | None]
    affinity: dict[str, tuple[int, ...] | None]
    supervisor_cpus: tuple[int, ...] | None
    group_infos: dict[str, GroupInfo]
    signal_infos: dict[str, SignalInfo]

    @classmethod
    def build(cls, config: SchedulerConfig, groups: Sequence[RateGroup], selects: Sequence[SignalSelect] = ()) -> "RunLayout":
        """Validate everything (periods, signal producers, names, priorities, CPU sets); ``ValueError`` if not."""
        if not isinstance(config, SchedulerConfig):
            raise ValueError(f"config must be a SchedulerConfig, got {type(config).__name__}")
        groups = tuple(groups)
        if not groups:
            raise ValueError("a scheduler needs at least one rate group")
        for g in groups:
            if not isinstance(g, RateGroup):
                raise ValueError(f"{g!r} is not a RateGroup")
        plan = build_signal_plan(groups, config.initial_values, selects)
        periods = {g.name: g.period_ticks for g in groups}
        priorities = _priorities(config, periods)
        affinity, supervisor_cpus = _affinity(config, periods)
        # the recording's view of the groups (validates drivers' mode_outputs too)
        group_infos, signal_infos = build_group_infos(
            groups, plan.produced, config.tick_ns, {g.name: _deadline_ns(g, config.tick_ns) for g in groups},
            plan.columns, plan.selects,
        )
        return cls(
            config=config,
            groups=groups,
            plan=plan,
            periods=periods,
            order=sorted(range(len(groups)), key=lambda i: groups[i].period_ticks),
            priorities=priorities,
            affinity=affinity,
            supervisor_cpus=supervisor_cpus,
            group_infos=group_infos,
            signal_infos=signal_infos,
        )

    def deadline_ns(self, g: RateGroup) -> int:
        return _deadline_ns(g, self.config.tick_ns)

    def ring_slots(self, g: RateGroup) -> int:
        """Ring depth of a producer group: deep enough for a consumer release that runs up to two
        of its own periods late (LATE catch-up) to still find its LET value; at least
        ``config.ring_slots``. Reads walk back from the newest slot, so depth costs no time."""
        consumers = {c[2] for s in self.plan.produced[g.name] for c in self.plan.consumers.get(s, ())}
        slowest = max((self.periods[c] for c in consumers if c != g.name), default=g.period_ticks)
        return min(4096, max(self.config.ring_slots, -(-2 * slowest // g.period_ticks) + 3))

    def capacity(self, g: RateGroup) -> int:
        """Log rows of a group: one per release of the run."""
        return -(-self.config.end_tick // g.period_ticks)

    def initial(self, g: RateGroup) -> list[float]:
        """Initial values of the signals a group produces, in its column order."""
        init = self.config.initial_values
        return [init.get(s, 0.0) for s in self.plan.produced[g.name]]

    def meta(self, status: str, t0_ns: int | None, errors: Mapping[str, dict], started: float) -> dict:
        """The run's ``run.json``."""
        cfg = self.config
        return {
            "status": status,
            "clock": cfg.clock,
            "tick_ns": cfg.tick_ns,
            "duration_s": cfg.duration_s,
            "end_tick": cfg.end_tick,
            "t0_monotonic_ns": t0_ns,
            "started_unix_s": started,
            "wall_time_s": time.time() - started,
            "groups": {
                g.name: {
                    "period_ticks": g.period_ticks,
                    "period_ns": g.period_ticks * cfg.tick_ns,
                    "deadline_ns": self.deadline_ns(g),
                    "tasks": [t.name for t in g.tasks],
                    "drivers": [d.name for d in g.drivers],
                    "produced": list(self.plan.produced[g.name]),
                    "priority": self.priorities[g.name] if cfg.clock == "real" else None,
                    "cpus": list(self.affinity[g.name] or []) if cfg.clock == "real" else None,
                    "overrun_policies": {t.name: t.overrun_policy.value for t in g.tasks},
                }
                for g in self.groups
            },
            "signals": self.plan.as_dict(),
            "config": cfg.as_dict(),
            "errors": dict(errors),
        }


def _deadline_ns(g: RateGroup, tick_ns: int) -> int:
    return g.deadline_ns if g.deadline_ns is not None else g.period_ticks * tick_ns


def _priorities(cfg: SchedulerConfig, periods: Mapping[str, int]) -> dict[str, int | None]:
    """Rate-monotonic SCHED_FIFO priorities, overridden by ``cfg.priorities`` (None: no SCHED_FIFO)."""
    for g in cfg.priorities or {}:
        if g not in periods:
            raise ValueError(f"priorities name an unknown rate group '{g}' (groups: {list(periods)})")
    if not cfg.sched_fifo:
        return {g: None for g in periods}
    prios: dict[str, int | None] = dict(rate_monotonic_priorities(periods, cfg.base_priority))
    prios.update(cfg.priorities or {})
    return prios


def _affinity(
    cfg: SchedulerConfig, periods: Mapping[str, int]
) -> tuple[dict[str, tuple[int, ...] | None], tuple[int, ...] | None]:
    """CPU set per group and the supervisor's CPU set, from ``cfg.cpu_affinity``."""
    aff = cfg.cpu_affinity
    if aff is None:
        return {g: None for g in periods}, None
    if aff == "auto":
        per, rest = default_affinity(periods)
        return {g: per.get(g) for g in periods}, rest
    cpus = set(available_cpus())
    out: dict[str, tuple[int, ...] | None] = {g: None for g in periods}
    for g, cs in aff.items():
        if g not in periods:
            raise ValueError(f"cpu_affinity names an unknown rate group '{g}' (groups: {list(periods)})")
        cs = tuple(int(c) for c in cs)
        bad = [c for c in cs if c not in cpus]
        if not cs or bad:
            raise ValueError(f"cpu_affinity of group '{g}': CPUs {list(cs)} not all available (available: {sorted(cpus)})")
        out[g] = cs
    # the supervisor keeps off the fastest group's CPUs when that leaves it any
    fastest = min(periods, key=lambda g: periods[g])
    rest = tuple(c for c in sorted(cpus) if c not in (out[fastest] or ()))
    return out, (rest if out[fastest] and rest else None)
