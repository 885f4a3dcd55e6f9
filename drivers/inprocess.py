"""In-process driver: steps a plant model in lockstep with its rate group.

``read(t)`` returns the plant outputs at t (with optional injected sensor faults);
``write(t, commands)`` holds the commands and advances the plant by the group period.
Actuator inputs of the plant that no task produces are held at configured constants.

With ``frames`` (the plant ECU's :class:`~drivers.frames.FrameSet`) the driver applies what the
CAN path does to the values, through the same cantools encode/decode: every signal a frame
carries is quantised and saturated by its DBC scaling, and refreshed only at the releases
where its frame is due (every ``cycle / period`` releases, sample-and-hold in between), for
sensors and for commands alike. Outputs no frame carries (ground truth) pass unchanged. This
is the reference a lockstep run over a bus must reproduce exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from rtctl.runtime.driver import Driver, DriverHealth
from drivers.frames import FrameSet
from plants.base import Plant


@dataclass(frozen=True)
class SensorFault:
    """For t in [t_s, t_s + duration_s): ``kind = "value"`` injects ``value`` (e.g. nan) into
    ``signal``; ``kind = "freeze"`` holds the sensor at its last reading before t_s."""

    signal: str
    t_s: float
    duration_s: float
    value: float = math.nan
    kind: str = "value"

    def __post_init__(self):
        if self.kind not in ("value", "freeze"):
            raise ValueError(f"sensor fault kind must be 'value' or 'freeze', got {self.kind!r}")


class InProcessPlantDriver(Driver):
    def __init__(
        self,
        name: str,
        plant: Plant,
        period_s: float,
        *,
        held_inputs: Mapping[str, float] | None = None,
        sensor_faults: list[SensorFault] | None = None,
        frames: FrameSet | None = None,
    ):
        held = dict(held_inputs or {})
        actuators = tuple(s for s in plant.inputs if s not in held)
        super().__init__(name, tuple(plant.outputs), actuators)
        plant.n_substeps(period_s)  # validates that the period is a multiple of the plant step
        self.plant = plant
        self.period_s = period_s
        self._held = held
        self._faults = list(sensor_faults or [])
        self._frozen: dict[int, float] = {}  # fault index -> held reading
        self._last: dict[str, float] = {}
        self._injected = 0
        self._nonfinite_outputs = 0
        self.frames = frames
        if frames is not None:
            self._out_frames = [(f, f.cycle_steps(period_s)) for f in frames.frames_for(plant.outputs)]
            self._in_frames = [(f, f.cycle_steps(period_s)) for f in frames.frames_for(plant.inputs)]

    def configure(self) -> None:
        self.plant.reset()
        self._q_out: dict[str, float] = {}
        self._q_in: dict[str, float] = {}

    def _step_of(self, t_s: float) -> int:
        return int(round(t_s / self.period_s))

    def read(self, t_s: float) -> dict[str, float]:
        out = self.plant.output()
        if self.frames is not None:
            k = self._step_of(t_s)
            for f, m in self._out_frames:
                if k % m == 0:
                    self._q_out.update(self.frames.quantise(f, out))
            out.update(self._q_out)
        for j, f in enumerate(self._faults):
            if f.t_s <= t_s + 1e-12 < f.t_s + f.duration_s:
                if f.kind == "freeze":
                    out[f.signal] = self._frozen.setdefault(j, self._last.get(f.signal, out[f.signal]))
                else:
                    out[f.signal] = f.value
                self._injected += 1
        self._last = out
        for v in out.values():
            if not math.isfinite(v):
                self._nonfinite_outputs += 1
                break
        return out

    def write(self, t_s: float, commands: Mapping[str, float]) -> None:
        inputs = dict(self._held)
        inputs.update(commands)
        if self.frames is not None:
            k = self._step_of(t_s)
            for f, m in self._in_frames:
                if k % m == 0:
                    self._q_in.update(self.frames.quantise(f, inputs))
            inputs.update(self._q_in)
        self.plant.step(self.period_s, inputs)

    def health(self) -> DriverHealth:
        return DriverHealth(
            ok=self._nonfinite_outputs == 0,
            counters={"injected_sensor_faults": self._injected, "nonfinite_sensor_samples": self._nonfinite_outputs},
        )
