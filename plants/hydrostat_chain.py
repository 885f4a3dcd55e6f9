"""A synthetic chain of M coupled hydrostatic subsystems (the scalability study of remark 6.2.1).

Subsystem k = 1..M has the structure of one motor of the drivetrain (eq. 6.22–6.23): a pressure
node fed by its share q_p of pump flow, leaking through C_t, driving a variable motor S_k(s_k)
with inertia J, damping B_k and load torque T_k. Neighbouring nodes are joined by lines of
laminar conductance G_l, which couples every subsystem to its neighbours:

    V0/β Ṗ_k = q_p − C_t P_k − S_k ω_k + G_l (P_{k−1} − P_k) + G_l (P_{k+1} − P_k)
    J ω̇_k   = S_k P_k − B_k ω_k − T_k

(P_k is the pressure above the charge pressure; there are no neighbours beyond the ends). The
constants are those of :class:`plants.hydrostat.HydrostatParams` (per motor: half the pump
flow and half the leakage of the two-motor circuit), so at 40 % stroke every motor turns at
≈ 105 rpm; G_l = 1e-10 m³/(s·Pa) makes the coupling rate β/V0·G_l = 12 s⁻¹, as strong as the
hydraulic mode itself. The model is vectorised numpy (:class:`ContinuousMIMOModel`): state
(P_1..P_M, ω_1..ω_M), inputs the M strokes [%], outputs the M speeds [rpm], disturbances the
M load torques, parameters the M dampings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from plants.hydrostat import RAD_S_TO_RPM, HydrostatParams
from rtctl.control.models.mimo_model import ContinuousMIMOModel
from rtctl.errors import ModelError


@dataclass(frozen=True)
class ChainParams:
    M: int
    line_conductance_m3_per_s_Pa: float = 1e-10
    machine: HydrostatParams = field(default_factory=HydrostatParams)

    def __post_init__(self):
        if isinstance(self.M, bool) or int(self.M) != self.M or self.M < 2:
            raise ModelError(f"chain needs M >= 2 subsystems, got {self.M!r}")
        if not self.line_conductance_m3_per_s_Pa > 0:
            raise ModelError(f"line conductance must be > 0, got {self.line_conductance_m3_per_s_Pa}")


def _rhs(p: ChainParams):
    m = p.machine
    bV = m.beta_over_V0_Pa_per_m3
    qp = 0.5 * m.S_p_m3_per_rad * m.w_engine_rad_s
    Ct = 0.5 * (m.C_internal + 2.0 * m.C_external)
    ks = m.S_m_max_m3_per_rad / 100.0
    J = m.J_motor_kgm2
    G = p.line_conductance_m3_per_s_Pa
    M = p.M

    def rhs(X, U, D, TH):
        P = X[:M]
        w = X[M:]
        S = ks * U
        out = np.empty_like(X)
        dP = qp - Ct * P - S * w
        flow = G * (P[:-1] - P[1:])
        dP[1:] += flow
        dP[:-1] -= flow
        out[:M] = bV * dP
        out[M:] = (S * P - TH * w - D) / J
        return out

    return rhs


def chain_equilibrium(p: ChainParams, stroke_pct: float = 40.0, load_Nm: float = 20.0) -> np.ndarray:
    """Symmetric equilibrium (all strokes equal: no line flow), closed form of a quadratic."""
    m = p.machine
    qp = 0.5 * m.S_p_m3_per_rad * m.w_engine_rad_s
    Ct = 0.5 * (m.C_internal + 2.0 * m.C_external)
    S = m.S_m_max_m3_per_rad * stroke_pct / 100.0
    B = m.damping_Nms_per_rad
    # S P = B w + T and qp = Ct P + S w  ->  (Ct S + B S... ) solve for w
    w = (qp - Ct * load_Nm / S) / (S + Ct * B / S)
    P = (B * w + load_Nm) / S
    return np.concatenate([np.full(p.M, P), np.full(p.M, w)])


def chain_model(p: ChainParams, Ts_s: float = 0.1, n_substeps: int = 4, stroke_pct: float = 40.0,
                load_Nm: float = 20.0) -> ContinuousMIMOModel:
    B = p.machine.damping_Nms_per_rad
    M = p.M
    return ContinuousMIMOModel(
        _rhs(p), lambda X: X[M:] * RAD_S_TO_RPM, chain_equilibrium(p, stroke_pct, load_Nm), Ts_s, M, M,
        theta0=np.full(M, B), d0=np.full(M, load_Nm), n_substeps=n_substeps,
        input_units=("%",) * M, output_units=("rpm",) * M,
    )
