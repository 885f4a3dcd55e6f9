"""A signal link: forwards signals under new names, optionally dropping them in time windows.

It stands for the transport between two nodes (in-process today, CAN frames later): what a
receiver sees when frames stop arriving is the last value received, so during a drop window
the outputs hold their last forwarded values (a rolling counter among them stops counting,
which is how the receiver detects the loss). Listed between a sender and a receiver of the
same rate group, it forwards within the release (no added delay).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from rtctl.errors import ModelError
from rtctl.signals import parse_signal
from rtctl.tasklib.common import TaskCommon, TaskType
from rtctl.tasks import Task


@dataclass(frozen=True, kw_only=True)
class LinkConfig(TaskCommon):
    inputs: list[str]  # signals to forward
    outputs: list[str]  # their names on the receiving side (same order, same units)
    drop_windows_s: list[list[float]] = field(default_factory=list)  # [[t_start, t_end], ...): held

    def __post_init__(self):
        if len(self.inputs) != len(self.outputs) or not self.inputs:
            raise ModelError(f"link '{self.name}': inputs ({len(self.inputs)}) and outputs ({len(self.outputs)}) "
                             "must be non-empty lists of the same length")
        for a, b in zip(self.inputs, self.outputs):
            if parse_signal(a).unit != parse_signal(b).unit:
                raise ModelError(f"link '{self.name}': {a} and {b} have different units")
        for w in self.drop_windows_s:
            if len(w) != 2 or not w[0] < w[1]:
                raise ModelError(f"link '{self.name}': drop window {w} must be [t_start, t_end] with t_start < t_end")


class LinkTask(Task):
    def __init__(self, cfg: LinkConfig):
        self.dropped_signal = f"{cfg.name}.dropped[1]"  # 1 while the link drops (a mode output)
        super().__init__(cfg.name, tuple(cfg.inputs), (*cfg.outputs, self.dropped_signal), fault_policy=cfg.fault_policy,
                         overrun_policy=cfg.overrun_policy)
        self.mode_outputs = (self.dropped_signal,)
        self._pairs = tuple(zip(cfg.inputs, cfg.outputs))
        self._windows = tuple((float(a), float(b)) for a, b in cfg.drop_windows_s)
        self._held = {o: 0.0 for o in cfg.outputs}
        self.dropped_releases = 0

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        if any(a <= t_s + 1e-9 < b for a, b in self._windows):
            self.dropped_releases += 1
            return {**self._held, self.dropped_signal: 1.0}
        out = {o: inputs[i] for i, o in self._pairs}
        self._held = out
        return {**out, self.dropped_signal: 0.0}


def build_link(cfg: LinkConfig) -> LinkTask:
    return LinkTask(cfg)


TASK_TYPE = TaskType(LinkConfig, build_link, "signal link (transport stand-in) with optional drop windows")
