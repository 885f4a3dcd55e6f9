"""The driver interface (ros2_control hardware interface: read / write / health).

A driver owns the state and command memory of the hardware it talks to. The scheduler calls
``read(t)`` before the tasks of the driver's rate group run and ``write(t, commands)`` after
them. ``configure()`` does all allocation/bring-up; ``shutdown()`` is safe to call twice.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Mapping


@dataclass
class DriverHealth:
    """Health counters of a driver (stale frames, plant faults, ...).

    ``counters`` are integer fault/traffic counts (the report prints the non-zero ones);
    ``details`` is free-form structured data (e.g. per-frame latency of a CAN driver).
    """

    ok: bool = True
    counters: dict = field(default_factory=dict)
    message: str = ""
    details: dict = field(default_factory=dict)


class Driver(ABC):
    """Moves named signals between the tasks and a plant (in-process or over a bus).

    ``mode_outputs`` (class or instance attribute): sensors that name a state with an integer
    value (e.g. a bus-up flag); the recording has an event whenever one changes.
    """

    mode_outputs: tuple[str, ...] = ()

    def __init__(self, name: str, sensors: tuple[str, ...], actuators: tuple[str, ...]):
        self.name = name
        self.sensors = tuple(sensors)  # signals this driver publishes (read)
        self.actuators = tuple(actuators)  # signals this driver consumes (write)
        self._shut = False

    def configure(self) -> None:
        """Bring the hardware up. Not real-time safe."""

    @abstractmethod
    def read(self, t_s: float) -> dict[str, float]:
        """Return the latest sensor values. Real-time safe."""

    @abstractmethod
    def write(self, t_s: float, commands: Mapping[str, float]) -> None:
        """Apply actuator commands. Real-time safe."""

    def health(self) -> DriverHealth:
        return DriverHealth()

    def shutdown(self) -> None:
        """Release resources; safe to call twice."""
        if self._shut:
            return
        self._shut = True
        self._do_shutdown()

    def _do_shutdown(self) -> None:
        """Backend hook for shutdown."""

    def __enter__(self):
        self.configure()
        return self

    def __exit__(self, *exc):
        self.shutdown()
