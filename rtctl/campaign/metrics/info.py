"""What a metric may refer to in a scenario: signals (with their rate group), tasks, drivers,
rate groups; computed once from the campaign's base scenario to validate metric configs."""

from __future__ import annotations

from dataclasses import dataclass

from rtctl.rig.scenario import Scenario


@dataclass(frozen=True)
class ScenarioInfo:
    signals: dict[str, str]  # full signal name -> rate group that produces it
    tasks: dict[str, str]  # task name -> rate group
    drivers: dict[str, str]  # driver (plant) name -> rate group
    groups: tuple[str, ...]
    duration_s: float

    def signal_error(self, signal: str) -> str | None:
        if signal in self.signals:
            return None
        return f"the scenario records no signal '{signal}' (signals: {', '.join(sorted(self.signals))})"


def scenario_info(scen: Scenario) -> ScenarioInfo:
    """Build the scenario's drivers and tasks (cheap declarations) and list what they produce."""
    from rtctl.rig.run import build_groups

    signals: dict[str, str] = {}
    tasks: dict[str, str] = {}
    drivers: dict[str, str] = {}
    groups = build_groups(scen)
    for g in groups:
        for d in g.drivers:
            drivers[d.name] = g.name
            for s in d.sensors:
                signals[s] = g.name
        for t in g.tasks:
            tasks[t.name] = g.name
            for s in t.outputs:
                signals[s] = g.name
    return ScenarioInfo(signals, tasks, drivers, tuple(g.name for g in groups), scen.scenario.duration_s)
