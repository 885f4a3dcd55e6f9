"""Plant models: pure physics with a fixed internal step (no I/O, no clock).

``step(dt_s, inputs)`` advances the plant by ``dt_s`` seconds (an integer number of internal
steps) holding the inputs constant, and returns the outputs at the end. Signals are named
with units, e.g. ``"msd.u[N]"`` in, ``"msd.y[mm]"`` out.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Mapping

import numpy as np

from rtctl.errors import ModelError


class Plant(ABC):
    """A plant with named inputs/outputs and a fixed internal step ``dt_s``."""

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    dt_s: float = 1e-3
    # inputs a caller may leave out (the plant uses the value given here): a scenario holds
    # them at it unless a task produces them (rtctl.rig.scenario, ``held_inputs``)
    input_defaults: Mapping[str, float] = {}

    def n_substeps(self, dt_s: float) -> int:
        """Number of internal steps in ``dt_s``; the period must be a multiple of ``dt_s``."""
        k = round(dt_s / self.dt_s)
        if k < 1 or abs(k * self.dt_s - dt_s) > 1e-9 * max(dt_s, 1e-12):
            raise ModelError(
                f"{type(self).__name__}: period {dt_s} s is not an integer multiple of its step {self.dt_s} s"
            )
        return k

    @abstractmethod
    def reset(self) -> None:
        """Return to the initial state."""

    @abstractmethod
    def output(self) -> dict[str, float]:
        """Outputs at the current time."""

    @abstractmethod
    def _advance(self, inputs: Mapping[str, float]) -> None:
        """One internal step of length ``dt_s`` with constant inputs."""

    def step(self, dt_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        missing = [s for s in self.inputs if s not in inputs and s not in self.input_defaults]
        if missing:
            raise ModelError(f"{type(self).__name__}: missing input signal(s) {missing}")
        for _ in range(self.n_substeps(dt_s)):
            self._advance(inputs)
        return self.output()


class LinearPlant(Plant):
    """x' = Ac x + Bc u, y = Cc x, discretised exactly (zero-order hold) at ``dt_s``."""

    def __init__(self, Ac, Bc, Cc, dt_s: float, x0=None):
        Ac, Bc, Cc = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (Ac, Bc, Cc))
        n, m = Bc.shape
        big = np.zeros((n + m, n + m))
        big[:n, :n] = Ac * dt_s
        big[:n, n:] = Bc * dt_s
        import scipy.linalg as sla  # only for continuous-time linear plants

        Phi = sla.expm(big)
        self.Ad, self.Bd = Phi[:n, :n], Phi[:n, n:]
        self.Cc = Cc
        self.dt_s = dt_s
        self._x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
        self.x = self._x0.copy()

    def reset(self) -> None:
        self.x = self._x0.copy()

    def _advance_u(self, u: np.ndarray) -> None:
        self.x = self.Ad @ self.x + self.Bd @ u
