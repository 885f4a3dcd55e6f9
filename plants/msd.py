"""Mass-spring-damper plants of the thesis.

* ``MSDDiscrete``: the identified discrete model (3.25) at Ts = 10 ms,
  y[mm] = 0.0545 q^-2 / (1 - 1.902 q^-1 + 0.9264 q^-2) u[N]  (state form 3.26),
  plus an additive output disturbance input n[mm].
* ``MSDContinuous``: m ÿ + c ẏ + k y = F (3.24), exact ZOH at its internal step.
* ``TwoMassMSD``: the ECP rectilinear 2-mass non-collocated set-up (4.8–4.14), motor gain
  K [N/V], outputs y1 (collocated) and y2 (non-collocated).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from plants.base import LinearPlant, Plant

M_TO_MM = 1e3


class MSDDiscrete(Plant):
    """Discrete MSD (3.25)/(3.26): x = [y(t), y(t-1), u(t-1)], output disturbance n added."""

    inputs = ("msd.u[N]", "msd.n[mm]")
    outputs = ("msd.y[mm]",)
    dt_s = 0.01
    a1, a2, b = 1.902, -0.9264, 0.0545  # y(t+1) = a1 y(t) + a2 y(t-1) + b u(t-1)

    def __init__(self, y0_mm: float = 0.0):
        self._y0 = y0_mm
        self.reset()

    def reset(self) -> None:
        self.x = np.array([self._y0, self._y0, 0.0])
        self._n = 0.0

    def output(self) -> dict[str, float]:
        return {"msd.y[mm]": float(self.x[0] + self._n)}

    def _advance(self, inputs: Mapping[str, float]) -> None:
        u = float(inputs["msd.u[N]"])
        y, y1, u1 = self.x
        self.x = np.array([self.a1 * y + self.a2 * y1 + self.b * u1, y, u])
        self._n = float(inputs["msd.n[mm]"])


@dataclass(frozen=True)
class MSDParams:
    m_kg: float = 1.7
    c_Ns_per_m: float = 9.0
    k_N_per_m: float = 450.0


class MSDContinuous(LinearPlant):
    """m ÿ + c ẏ + k y = F (3.24); state [y m, ẏ m/s]; output y in mm plus disturbance n."""

    inputs = ("msd.u[N]", "msd.n[mm]")
    outputs = ("msd.y[mm]",)

    def __init__(self, params: MSDParams = MSDParams(), dt_s: float = 1e-3):
        p = params
        Ac = [[0.0, 1.0], [-p.k_N_per_m / p.m_kg, -p.c_Ns_per_m / p.m_kg]]
        Bc = [[0.0], [1.0 / p.m_kg]]
        super().__init__(Ac, Bc, [[M_TO_MM, 0.0]], dt_s)
        self.params = p
        self._n = 0.0

    def output(self) -> dict[str, float]:
        return {"msd.y[mm]": float(self.Cc[0] @ self.x + self._n)}

    def _advance(self, inputs: Mapping[str, float]) -> None:
        self._advance_u(np.array([float(inputs["msd.u[N]"])]))
        self._n = float(inputs["msd.n[mm]"])


@dataclass(frozen=True)
class TwoMassParams:
    """Eq. 4.9."""

    m1_kg: float = 1.7
    m2_kg: float = 1.2
    k1_N_per_m: float = 800.0
    k2_N_per_m: float = 800.0
    k3_N_per_m: float = 450.0
    c1_Ns_per_m: float = 9.0
    K_N_per_V: float = 3.35

    def scaled(self, factor: float) -> "TwoMassParams":
        """All physical parameters times ``factor`` except the masses (model-error studies)."""
        return TwoMassParams(
            self.m1_kg, self.m2_kg, self.k1_N_per_m * factor, self.k2_N_per_m * factor,
            self.k3_N_per_m * factor, self.c1_Ns_per_m * factor, self.K_N_per_V * factor,
        )

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Ac, Bc, Cc) of eq. 4.10 with F = K u (4.8); state [y1, ẏ1, y2, ẏ2] in m, m/s."""
        p = self
        Ac = np.array([
            [0.0, 1.0, 0.0, 0.0],
            [-(p.k1_N_per_m + p.k2_N_per_m) / p.m1_kg, 0.0, p.k2_N_per_m / p.m1_kg, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [p.k2_N_per_m / p.m2_kg, 0.0, -(p.k2_N_per_m + p.k3_N_per_m) / p.m2_kg, -p.c1_Ns_per_m / p.m2_kg],
        ])
        Bc = np.array([[0.0], [p.K_N_per_V / p.m1_kg], [0.0], [0.0]])
        Cc = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
        return Ac, Bc, Cc

    def char_poly(self) -> np.ndarray:
        """CharPoly of eq. 4.14, highest power of s first."""
        p = self
        return np.array([
            p.m1_kg * p.m2_kg,
            p.m1_kg * p.c1_Ns_per_m,
            p.m1_kg * (p.k2_N_per_m + p.k3_N_per_m) + p.m2_kg * (p.k1_N_per_m + p.k2_N_per_m),
            p.c1_Ns_per_m * (p.k1_N_per_m + p.k2_N_per_m),
            p.k1_N_per_m * p.k2_N_per_m + p.k2_N_per_m * p.k3_N_per_m + p.k3_N_per_m * p.k1_N_per_m,
        ])


class TwoMassMSD(LinearPlant):
    """2-mass non-collocated MSD (4.10) driven by motor voltage u [V]; outputs in mm.

    An input disturbance d [V] adds to the motor voltage (section 4.4 disturbance tests).
    """

    inputs = ("msd2.u[V]", "msd2.d[V]")
    outputs = ("msd2.y1[mm]", "msd2.y2[mm]")

    def __init__(self, params: TwoMassParams = TwoMassParams(), dt_s: float = 1e-3):
        Ac, Bc, Cc = params.state_space()
        super().__init__(Ac, Bc, Cc * M_TO_MM, dt_s)
        self.params = params

    def output(self) -> dict[str, float]:
        y = self.Cc @ self.x
        return {"msd2.y1[mm]": float(y[0]), "msd2.y2[mm]": float(y[1])}

    def _advance(self, inputs: Mapping[str, float]) -> None:
        self._advance_u(np.array([float(inputs["msd2.u[V]"]) + float(inputs["msd2.d[V]"])]))
