"""Small nonlinear test plants with known behaviour (for NEPSAC and the runtime's tests).

:class:`Tank` — a single tank filled by a pump and drained through a bottom orifice
(Torricelli)::

    A ḣ = k_p u − a √(2 g h),   h ≥ 0

with level h [m] (reported in cm) and pump voltage u [V]. Its behaviour is known in closed
form, which is what the tests check against:

* steady state: h_ss = (k_p u / (a √(2g)))², u_ss = a √(2 g h) / k_p;
* linearised at h₀: a first-order lag with time constant τ = 2 A √h₀ / (a √(2g)) and gain
  2 k_p √h₀ / (a √(2g)) m/V — the nonlinearity makes the plant slower and more sensitive at
  high levels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from plants.base import Plant
from rtctl.control.models.nonlinear_model import ContinuousModel
from rtctl.errors import ModelError

M_TO_CM = 100.0


@dataclass(frozen=True)
class TankParams:
    area_m2: float = 0.01  # A, tank cross-section
    orifice_m2: float = 2e-5  # a, outlet
    pump_m3_per_sV: float = 1e-5  # k_p
    g_m_s2: float = 9.81

    def __post_init__(self):
        for k in ("area_m2", "orifice_m2", "pump_m3_per_sV", "g_m_s2"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ModelError(f"tank parameter {k} must be finite and > 0, got {v}")

    def steady_state_level_m(self, u_V: float) -> float:
        return (self.pump_m3_per_sV * max(u_V, 0.0) / (self.orifice_m2 * math.sqrt(2 * self.g_m_s2))) ** 2

    def steady_state_input_V(self, h_m: float) -> float:
        return self.orifice_m2 * math.sqrt(2 * self.g_m_s2 * max(h_m, 0.0)) / self.pump_m3_per_sV

    def time_constant_s(self, h_m: float) -> float:
        return 2 * self.area_m2 * math.sqrt(h_m) / (self.orifice_m2 * math.sqrt(2 * self.g_m_s2))

    def linear_gain_m_per_V(self, h_m: float) -> float:
        return 2 * self.pump_m3_per_sV * math.sqrt(h_m) / (self.orifice_m2 * math.sqrt(2 * self.g_m_s2))


def tank_rhs(h, u, p: TankParams):
    """ḣ [m/s]; works on scalars and arrays. The pump cannot suck (u < 0 gives no inflow)."""
    return (p.pump_m3_per_sV * np.maximum(u, 0.0) - p.orifice_m2 * np.sqrt(2 * p.g_m_s2 * np.maximum(h, 0.0))) / p.area_m2


class Tank(Plant):
    """The tank as a plant, RK4 at ``dt_s`` (default 50 ms); level clipped at 0."""

    inputs = ("tank.u[V]",)
    outputs = ("tank.h[cm]",)

    def __init__(self, params: TankParams = TankParams(), dt_s: float = 0.05, h0_m: float = 0.0):
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ModelError(f"dt_s must be > 0, got {dt_s}")
        if not (math.isfinite(h0_m) and h0_m >= 0):
            raise ModelError(f"h0_m must be >= 0, got {h0_m}")
        self.params = params
        self.dt_s = float(dt_s)
        self._h0 = float(h0_m)
        self.reset()

    def reset(self) -> None:
        self.h = self._h0

    def output(self) -> dict[str, float]:
        return {"tank.h[cm]": self.h * M_TO_CM}

    def _advance(self, inputs: Mapping[str, float]) -> None:
        u = float(inputs["tank.u[V]"])
        p, h, dt = self.params, self.h, self.dt_s
        k1 = float(tank_rhs(h, u, p))
        k2 = float(tank_rhs(h + 0.5 * dt * k1, u, p))
        k3 = float(tank_rhs(h + 0.5 * dt * k2, u, p))
        k4 = float(tank_rhs(h + dt * k3, u, p))
        self.h = max(h + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), 0.0)


def _tank_update(t, x, u, p: TankParams):
    return np.asarray(tank_rhs(x[0], u[0], p)).reshape(1)


def _tank_output(t, x, u, p: TankParams):
    return x[0] * M_TO_CM


def tank_prediction_model(
    params: TankParams = TankParams(), Ts_s: float = 2.0, n_substeps: int = 4, h0_m: float = 0.0
) -> ContinuousModel:
    """NEPSAC prediction model: input u [V], output h [cm] (generic, non-vectorised path)."""
    return ContinuousModel(
        _tank_update, _tank_output, np.array([h0_m]), Ts_s, params=params, n_substeps=n_substeps,
        vectorized=False, u_unit="V", y_unit="cm", name="tank",
    )
