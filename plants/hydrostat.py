"""Pump-controlled hydrostatic drivetrain with two variable motors (thesis section 6.3, eq. 6.15–6.27).

One variable pump, driven by a speed-controlled electric motor (the "engine", 1200 rpm), feeds
two variable hydromotors in parallel through a closed circuit (fig. 6.3(b)). Each hydromotor
drives a flywheel and a torque-controlled load motor. The controllers set the two motor
strokes (12–100 % of the maximum displacement); the load motors apply load torques.

State (SI units inside): ω1, ω2 [rad/s] motor speeds, P1, P2 [Pa gauge] high/low line
pressures, ω_p [rad/s] pump speed, ξ [rad] integral of the drive's speed error, T_l1, T_l2
[N·m] load-motor torques, s1, s2 [%] actual motor strokes.

    V0/β Ṗ1 = Q_p − Q_m − Q_int − C_e P1 − Q_rv                        (6.24)
    V0/β Ṗ2 = Q_m − Q_p + Q_int − C_e P2 + Q_ch + Q_rv                  (6.25, see below)
    J_t ω̇_i = S_mi (P1 − P2) − B_m ω_i − T_fi − T_li,   i = 1, 2        (6.26, 6.21)
    (J_Dr + J_p) ω̇_p = T_DrEM − S_p (P1 − P2)                           (6.27)

with the pump flow Q_p = S_p ω_p (6.18), motor flows Q_m = S_m1 ω1 + S_m2 ω2, internal
leakage Q_int = (C_ip + 2 C_im)(P1 − P2) (6.19), external leakage C_e P_i with
C_e = C_ep + 2 C_em (6.20), pressure-dependent friction
T_fi = c_f S_m,max (P1 + P2) tanh(ω_i/ω_f) (the Sgn(ω)·(P1 + P2) of 6.21, smoothed over
ω_f = 1 rad/s so the integrator sees a Lipschitz right-hand side), a charge circuit
Q_ch = K_ch (p_ch − P2) that keeps the low-pressure line at the charge pressure and
replenishes the external leakage (every closed hydrostatic circuit has one; without it P2
drains to zero), and a cross-port relief valve Q_rv = K_rv max(P1 − p_rv, 0).

Eq. 6.25 as printed gives internal leakage and the external leakage of P1 with a minus sign
in the low-pressure line too, so that leakage would leave both lines and oil volume would not
be conserved; here internal leakage flows from the high to the low line and each line leaks
externally at its own pressure (eq. 6.20 with i = 1, 2). The energy and volume balance tests
(tests/test_hydrostat_plant.py) check that choice: every watt and every m³/s is accounted for.

The electric drive is speed-controlled by a PI controller (bandwidth ``drive_bandwidth_rad_s``,
torque limited to ``drive_torque_max_Nm``, integrator clamped while saturated); the load motors
follow their torque command with a first-order lag; the motor strokes follow their command with
a first-order lag (the displacement servo) after being clipped to the mechanical stops 12–100 %
(a clipped command sets ``<prefix>.stroke_clipped[1]`` for that period).

Damping and leakage vary with the oil temperature through the viscosity: viscous damping is
proportional to the viscosity, laminar leakage to its inverse, and ln(viscosity) falls
linearly with temperature (coefficient ``visc_temp_coeff_per_K``), so
B_m(T) = B_m(50 °C)·e^{−k (T − 50)} and C(T) = C(50 °C)·e^{k (T − 50)}.

Integration: fixed-step classical RK4 at ``dt_s`` (default 2 ms), in scalar ``math`` (faster
than numpy for ten states). The fastest modes are the charge circuit and the relief valve
(|λ| ≈ β/V0·K = 120 s⁻¹) and the drive speed loop (20 s⁻¹): |λ|·dt ≈ 0.24, well inside RK4's
stability region (|z| < 2.78 on the real axis); the test checks the Jacobian's eigenvalues
at several operating points and the energy balance against an independent stiff solver.

All parameters, with unit and justification, are in :class:`HydrostatParams`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Mapping

import numpy as np

from plants.base import Plant
from rtctl.errors import ModelError

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
CC_PER_REV_TO_M3_PER_RAD = 1e-6 / (2.0 * math.pi)
BAR_TO_PA = 1e5

STATE_NAMES = ("w1", "w2", "P1", "P2", "wp", "xi", "Tl1", "Tl2", "s1", "s2")
N_STATES = len(STATE_NAMES)
IW1, IW2, IP1, IP2, IWP, IXI, IT1, IT2, IS1, IS2 = range(N_STATES)


@dataclass(frozen=True)
class HydrostatParams:
    """Every parameter of the drivetrain, in one place (unit in the name, why in the comment).

    Thesis values (section 6.3.4 and 6.3.2):
    """

    temperature_C: float = 50.0  # oil temperature; 50 °C is the thesis's nominal setting
    J_motor_kgm2: float = 6.5  # J_t1 = J_t2: hydromotor + flywheel + load motor (thesis)
    J_pump_kgm2: float = 0.7  # J_p + J_Dr: pump + driving electric motor (thesis)
    damping_50C_Nms_per_rad: float = 0.55  # B_m1 = B_m2 at 50 °C (thesis)
    damping_scale: float = 1.0  # multiplies B_m (model-error and learning studies)
    beta_over_V0_Pa_per_m3: float = 1.2e11  # β/V0 of each line (thesis); β = 1.2 GPa, V0 = 10 l
    pump_stroke_pct: float = 40.0  # fixed pump stroke (thesis)
    engine_rpm: float = 1200.0  # speed set-point of the driving motor (thesis)
    stroke_min_pct: float = 12.0  # motor stroke range (thesis: 12 % to 100 %)
    stroke_max_pct: float = 100.0
    # Chosen for a realistic machine (the thesis does not give them):
    pump_disp_cc_per_rev: float = 180.0  # 180 cm³/rev axial-piston pump: 216 l/min and 144 kW at
    #   1200 rpm and 400 bar, the class of the bench's 150 kW units
    motor_disp_cc_per_rev: float = 1000.0  # 1000 cm³/rev low-speed variable motors (wheel-drive
    #   class): at 40 % pump and 40/40 % motor stroke both turn at ≈ 105 rpm (12 % ↔ ≈ 340 rpm,
    #   100 % ↔ ≈ 42 rpm). The ratio D_m/D_p is what sets the regime of fig. 6.4(a): at a symmetric
    #   point the steady-state coupling is dω2/dω1 = −(1 + 2 B_m ω/T_l) (linearised 6.24/6.26), so
    #   "almost equal but opposite" speed changes need T_l ≳ 2 B_m ω, i.e. ω ≲ 170 rpm with the
    #   thesis's B_m = 0.55 N·m·s/rad and T_l = 20 N·m; a 250 cm³ motor would run at ≈ 590 rpm,
    #   where the ratio is ≈ −5
    C_ip_m3_per_s_Pa: float = 3.0e-12  # pump internal leakage: 2 % of its rated flow (360 l/min at
    #   2000 rpm) at 400 bar — 98 % volumetric efficiency, typical of a new axial-piston unit
    C_ep_m3_per_s_Pa: float = 1.5e-12  # pump external (case drain) leakage: 1 % at the rated point
    C_im_m3_per_s_Pa: float = 1.0e-11  # motor internal leakage, per motor: 1.5 % of the 1000 cm³
    #   motor's rated 1600 l/min at 400 bar
    C_em_m3_per_s_Pa: float = 5.0e-12  # motor external leakage, per motor (0.75 % at rated point)
    visc_temp_coeff_per_K: float = 0.032  # d ln(ν)/dT of ISO VG 46 oil: 46 cSt at 40 °C and
    #   6.8 cSt at 100 °C give ln(46/6.8)/60 K = 0.032 /K; B ∝ ν, laminar leakage ∝ 1/ν
    friction_coeff: float = 0.003  # T_f = c_f S_m,max (P1 + P2): at 200 bar working and 20 bar
    #   charge pressure a 3.3 % torque loss (≈ 97 % hydro-mechanical efficiency); at the light
    #   nominal load (≈ 5 bar working pressure) the constant share makes it ≈ 10 %
    friction_speed_rad_s: float = 1.0  # tanh smoothing of Sgn(ω) in T_f (< 10 rpm)
    charge_pressure_bar: float = 20.0  # charge (boost) pressure of the low line: 20–25 bar is usual
    charge_conductance_m3_per_s_Pa: float = 1e-9  # charge pump + check/flushing valve gain:
    #   6 l/min per bar of pressure deficit; keeps P2 within ≈ 1 bar of p_ch, τ = V0/(β K) = 8 ms
    relief_pressure_bar: float = 420.0  # cross-port relief setting (units rated 400–450 bar)
    relief_conductance_m3_per_s_Pa: float = 1e-9  # relief valve pressure gain above its setting
    stroke_time_constant_s: float = 0.05  # displacement servo of the motors (first order)
    load_time_constant_s: float = 0.02  # torque loop of the load motors (first order)
    drive_bandwidth_rad_s: float = 20.0  # speed loop of the driving motor (PI, critically damped)
    drive_torque_max_Nm: float = 1200.0  # 150 kW at 1200 rpm
    speed_noise_rpm: float = 0.1  # speed measurement noise (standard deviation); a 5000-line
    #   encoder counted over a 100 ms gate resolves 0.03 rpm
    pressure_noise_bar: float = 0.2  # pressure transducer noise (standard deviation)
    torque_noise_Nm: float = 0.1  # load torque measurement noise (standard deviation)

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ModelError(f"hydrostat parameter {f.name} must be a finite number, got {v!r}")
        nonneg = ("speed_noise_rpm", "pressure_noise_bar", "torque_noise_Nm", "friction_coeff",
                  "C_ip_m3_per_s_Pa", "C_ep_m3_per_s_Pa", "C_im_m3_per_s_Pa", "C_em_m3_per_s_Pa",
                  "visc_temp_coeff_per_K")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "temperature_C":
                if not -40.0 <= v <= 150.0:
                    raise ModelError(f"hydrostat parameter temperature_C must be in [-40, 150] °C, got {v}")
            elif f.name in nonneg:
                if v < 0:
                    raise ModelError(f"hydrostat parameter {f.name} must be >= 0, got {v}")
            elif not v > 0:
                raise ModelError(f"hydrostat parameter {f.name} must be > 0, got {v}")
        if not self.stroke_min_pct < self.stroke_max_pct <= 100.0:
            raise ModelError(
                f"hydrostat stroke range must satisfy 0 < stroke_min_pct < stroke_max_pct <= 100, "
                f"got {self.stroke_min_pct}..{self.stroke_max_pct}"
            )
        if self.pump_stroke_pct > 100.0:
            raise ModelError(f"hydrostat parameter pump_stroke_pct must be in (0, 100], got {self.pump_stroke_pct}")

    # -- derived quantities -----------------------------------------------------------------
    @property
    def visc_factor(self) -> float:
        """ν(T)/ν(50 °C)."""
        return math.exp(-self.visc_temp_coeff_per_K * (self.temperature_C - 50.0))

    @property
    def damping_Nms_per_rad(self) -> float:
        """B_m at the oil temperature (both motors)."""
        return self.damping_50C_Nms_per_rad * self.damping_scale * self.visc_factor

    @property
    def S_p_m3_per_rad(self) -> float:
        return self.pump_stroke_pct / 100.0 * self.pump_disp_cc_per_rev * CC_PER_REV_TO_M3_PER_RAD

    @property
    def S_m_max_m3_per_rad(self) -> float:
        return self.motor_disp_cc_per_rev * CC_PER_REV_TO_M3_PER_RAD

    @property
    def C_internal(self) -> float:
        """C_ip + 2 C_im at the oil temperature [m³/(s·Pa)]."""
        return (self.C_ip_m3_per_s_Pa + 2.0 * self.C_im_m3_per_s_Pa) / self.visc_factor

    @property
    def C_external(self) -> float:
        """C_ep + 2 C_em at the oil temperature [m³/(s·Pa)] (per line)."""
        return (self.C_ep_m3_per_s_Pa + 2.0 * self.C_em_m3_per_s_Pa) / self.visc_factor

    @property
    def w_engine_rad_s(self) -> float:
        return self.engine_rpm * RPM_TO_RAD_S

    @property
    def drive_gains(self) -> tuple[float, float]:
        """(K_p [N·m·s/rad], K_i [N·m/rad]) of the drive's PI: J s² + K_p s + K_i with ζ = 1."""
        wn = self.drive_bandwidth_rad_s
        return 2.0 * wn * self.J_pump_kgm2, wn * wn * self.J_pump_kgm2


@dataclass(frozen=True)
class _Coeffs:
    """Constants of the right-hand side at one temperature (precomputed for speed)."""

    bV: float
    J: float
    Jp: float
    B: float
    Sp: float
    k_s: float  # S_m per % stroke
    Ci: float
    Ce: float
    cfS: float
    wf: float
    pch: float
    Kch: float
    prv: float
    Krv: float
    tau_s: float
    tau_l: float
    w_ref: float
    Kp: float
    Ki: float
    Tmax: float
    s_lo: float
    s_hi: float

    @classmethod
    def of(cls, p: HydrostatParams) -> "_Coeffs":
        Kp, Ki = p.drive_gains
        return cls(
            bV=p.beta_over_V0_Pa_per_m3, J=p.J_motor_kgm2, Jp=p.J_pump_kgm2, B=p.damping_Nms_per_rad,
            Sp=p.S_p_m3_per_rad, k_s=p.S_m_max_m3_per_rad / 100.0, Ci=p.C_internal, Ce=p.C_external,
            cfS=p.friction_coeff * p.S_m_max_m3_per_rad, wf=p.friction_speed_rad_s,
            pch=p.charge_pressure_bar * BAR_TO_PA, Kch=p.charge_conductance_m3_per_s_Pa,
            prv=p.relief_pressure_bar * BAR_TO_PA, Krv=p.relief_conductance_m3_per_s_Pa,
            tau_s=p.stroke_time_constant_s, tau_l=p.load_time_constant_s, w_ref=p.w_engine_rad_s,
            Kp=Kp, Ki=Ki, Tmax=p.drive_torque_max_Nm, s_lo=p.stroke_min_pct, s_hi=p.stroke_max_pct,
        )


@dataclass(frozen=True)
class Flows:
    """Instantaneous flows [m³/s] and powers [W] of one state (for the balance checks)."""

    Q_pump: float
    Q_motors: float
    Q_internal: float
    Q_ext_hp: float
    Q_ext_lp: float
    Q_charge: float
    Q_relief: float
    P_drive: float  # T_DrEM ω_p, into the pump shaft
    P_charge: float  # P2 Q_ch, delivered by the charge circuit
    P_load: float  # T_l1 ω1 + T_l2 ω2, absorbed by the load motors
    P_loss: float  # damping + friction + leakage + relief


def _drive_torque(x, c: _Coeffs) -> tuple[float, bool]:
    """PI torque of the speed-controlled drive, clipped to ±T_max; (torque, saturated)."""
    T = c.Kp * (c.w_ref - x[IWP]) + c.Ki * x[IXI]
    if T > c.Tmax:
        return c.Tmax, True
    if T < -c.Tmax:
        return -c.Tmax, True
    return T, False


def hydrostat_rhs(x, s1_cmd: float, s2_cmd: float, T1_cmd: float, T2_cmd: float, c: _Coeffs) -> tuple:
    """dx/dt of the drivetrain (module docstring); ``x`` a sequence of the 10 states."""
    w1, w2, P1, P2, wp, xi, Tl1, Tl2, s1, s2 = x
    S1 = c.k_s * s1
    S2 = c.k_s * s2
    dP = P1 - P2
    Qp = c.Sp * wp
    Qm = S1 * w1 + S2 * w2
    Qi = c.Ci * dP
    Qch = c.Kch * (c.pch - P2)
    Qrv = c.Krv * (P1 - c.prv) if P1 > c.prv else 0.0
    fr = c.cfS * (P1 + P2)
    Tdr, sat = _drive_torque(x, c)
    err = c.w_ref - wp
    dxi = 0.0 if sat and (err > 0) == (Tdr > 0) else err
    s1c = min(max(s1_cmd, c.s_lo), c.s_hi)
    s2c = min(max(s2_cmd, c.s_lo), c.s_hi)
    return (
        (S1 * dP - c.B * w1 - fr * math.tanh(w1 / c.wf) - Tl1) / c.J,
        (S2 * dP - c.B * w2 - fr * math.tanh(w2 / c.wf) - Tl2) / c.J,
        c.bV * (Qp - Qm - Qi - c.Ce * P1 - Qrv),
        c.bV * (Qm - Qp + Qi - c.Ce * P2 + Qch + Qrv),
        (Tdr - c.Sp * dP) / c.Jp,
        dxi,
        (T1_cmd - Tl1) / c.tau_l,
        (T2_cmd - Tl2) / c.tau_l,
        (s1c - s1) / c.tau_s,
        (s2c - s2) / c.tau_s,
    )


def flows(x, c: _Coeffs) -> Flows:
    """Flows and powers of state ``x`` (same expressions as :func:`hydrostat_rhs`)."""
    w1, w2, P1, P2, wp, xi, Tl1, Tl2, s1, s2 = x
    S1, S2 = c.k_s * s1, c.k_s * s2
    dP = P1 - P2
    Qp = c.Sp * wp
    Qm = S1 * w1 + S2 * w2
    Qi = c.Ci * dP
    Qch = c.Kch * (c.pch - P2)
    Qrv = c.Krv * (P1 - c.prv) if P1 > c.prv else 0.0
    fr = c.cfS * (P1 + P2)
    Tdr, _ = _drive_torque(x, c)
    loss = (c.B * (w1 * w1 + w2 * w2) + fr * (math.tanh(w1 / c.wf) * w1 + math.tanh(w2 / c.wf) * w2)
            + Qi * dP + c.Ce * (P1 * P1 + P2 * P2) + Qrv * dP)
    return Flows(Qp, Qm, Qi, c.Ce * P1, c.Ce * P2, Qch, Qrv, Tdr * wp, P2 * Qch, Tl1 * w1 + Tl2 * w2, loss)


def stored_energy_J(x, c: _Coeffs) -> float:
    """½ J_p ω_p² + ½ J (ω1² + ω2²) + ½ (V0/β)(P1² + P2²)."""
    return (0.5 * c.Jp * x[IWP] ** 2 + 0.5 * c.J * (x[IW1] ** 2 + x[IW2] ** 2)
            + 0.5 / c.bV * (x[IP1] ** 2 + x[IP2] ** 2))


def rk4_step(x, u: tuple[float, float, float, float], h: float, c: _Coeffs) -> list:
    s1, s2, T1, T2 = u
    k1 = hydrostat_rhs(x, s1, s2, T1, T2, c)
    x2 = [a + 0.5 * h * b for a, b in zip(x, k1)]
    k2 = hydrostat_rhs(x2, s1, s2, T1, T2, c)
    x3 = [a + 0.5 * h * b for a, b in zip(x, k2)]
    k3 = hydrostat_rhs(x3, s1, s2, T1, T2, c)
    x4 = [a + h * b for a, b in zip(x, k3)]
    k4 = hydrostat_rhs(x4, s1, s2, T1, T2, c)
    h6 = h / 6.0
    return [a + h6 * (b + 2.0 * d + 2.0 * e + f) for a, b, d, e, f in zip(x, k1, k2, k3, k4)]


def steady_state(p: HydrostatParams, stroke1_pct: float, stroke2_pct: float, load1_Nm: float, load2_Nm: float) -> list:
    """The equilibrium state for constant strokes and loads.

    At equilibrium the drive runs at its set-point (its PI integrator holds the pump torque
    S_p ΔP), the strokes and load torques equal their commands, and the four balances — two
    torques (6.26), two line flows (6.24, 6.25) — are solved for (ω1, ω2, ΔP, P2) by scipy's
    root finder, in scaled units.
    """
    from scipy.optimize import root

    c = _Coeffs.of(p)
    s1 = min(max(stroke1_pct, c.s_lo), c.s_hi)
    s2 = min(max(stroke2_pct, c.s_lo), c.s_hi)
    Qp = c.Sp * c.w_ref
    w_g = Qp / (c.k_s * (s1 + s2))
    dP_g = max((c.B * w_g + max(load1_Nm, load2_Nm, 1.0)) / (c.k_s * min(s1, s2)), 1e4)
    T_sc = max(abs(load1_Nm), abs(load2_Nm), c.B * w_g, 1.0)

    def full(z):
        w1, w2, dP, P2 = z[0] * w_g, z[1] * w_g, z[2] * dP_g, z[3] * c.pch
        return [w1, w2, P2 + dP, P2, c.w_ref, c.Sp * dP / c.Ki, load1_Nm, load2_Nm, s1, s2]

    def resid(z):
        x = full(z)
        d = hydrostat_rhs(x, s1, s2, load1_Nm, load2_Nm, c)
        return np.array([d[0] * c.J / T_sc, d[1] * c.J / T_sc, d[2] / (c.bV * Qp), d[3] / (c.bV * Qp)])

    sol = root(resid, np.array([1.0, 1.0, 1.0, 1.0]), method="hybr", options={"xtol": 1e-14})
    if not sol.success and np.max(np.abs(resid(sol.x))) > 1e-9:
        sol = root(resid, sol.x, method="lm", options={"xtol": 1e-14, "ftol": 1e-14})
    x = full(sol.x)
    if np.max(np.abs(resid(sol.x))) > 1e-9 or not all(math.isfinite(v) for v in x):
        raise ModelError(
            f"hydrostat: no steady state for strokes {s1}/{s2} % and loads {load1_Nm}/{load2_Nm} N·m "
            f"({sol.message})"
        )
    return [float(v) for v in x]


class Hydrostat(Plant):
    """The drivetrain as a plant. Inputs/outputs are ``<prefix>.*`` (prefix "hydro" by default).

    Inputs: strokes ``stroke1[%]``, ``stroke2[%]`` (clipped to the stops), load torque commands
    ``load1[Nm]``, ``load2[Nm]``. Outputs: ``w1[rpm]``, ``w2[rpm]``, ``p_hp[bar]``,
    ``p_lp[bar]``, ``load1_meas[Nm]``, ``load2_meas[Nm]`` (with seeded Gaussian sensor noise,
    drawn once per ``step`` so repeated reads agree), ``stroke_clipped[1]``, and ground truth
    for plots/tests: ``w1_true[rpm]``, ``w2_true[rpm]``, ``pump_true[rpm]``,
    ``stroke1_true[%]``, ``stroke2_true[%]``, ``damping_true[Nm*s/rad]``.

    The initial state is the equilibrium at the initial strokes and loads.
    """

    def __init__(
        self,
        params: HydrostatParams = HydrostatParams(),
        *,
        prefix: str = "hydro",
        dt_s: float = 0.002,
        stroke1_init_pct: float = 40.0,
        stroke2_init_pct: float = 40.0,
        load1_init_Nm: float = 20.0,
        load2_init_Nm: float = 20.0,
        noise_seed: int = 0,
        track_balance: bool = False,
    ):
        if not (math.isfinite(dt_s) and 0 < dt_s <= 0.01):
            raise ModelError(f"hydrostat dt_s must be in (0, 0.01] s (RK4 stability, see module docstring), got {dt_s}")
        for k, v in (("stroke1_init_pct", stroke1_init_pct), ("stroke2_init_pct", stroke2_init_pct)):
            if not (math.isfinite(v) and params.stroke_min_pct <= v <= params.stroke_max_pct):
                raise ModelError(
                    f"hydrostat parameter {k} = {v} % is outside the motor stroke range "
                    f"{params.stroke_min_pct:g}..{params.stroke_max_pct:g} %"
                )
        for k, v in (("load1_init_Nm", load1_init_Nm), ("load2_init_Nm", load2_init_Nm)):
            if not math.isfinite(v):
                raise ModelError(f"hydrostat parameter {k} must be finite, got {v}")
        if int(noise_seed) != noise_seed:
            raise ModelError(f"hydrostat noise_seed must be an integer, got {noise_seed}")
        self.params = params
        self.prefix = prefix
        self.dt_s = float(dt_s)
        self.track_balance = bool(track_balance)
        self._c = _Coeffs.of(params)
        self._init = (float(stroke1_init_pct), float(stroke2_init_pct), float(load1_init_Nm), float(load2_init_Nm))
        self._x0 = steady_state(params, *self._init)
        self._seed = int(noise_seed)
        n = prefix
        self.in_stroke1, self.in_stroke2 = f"{n}.stroke1[%]", f"{n}.stroke2[%]"
        self.in_load1, self.in_load2 = f"{n}.load1[Nm]", f"{n}.load2[Nm]"
        self.inputs = (self.in_stroke1, self.in_stroke2, self.in_load1, self.in_load2)
        self._noisy = (f"{n}.w1[rpm]", f"{n}.w2[rpm]", f"{n}.p_hp[bar]", f"{n}.p_lp[bar]",
                       f"{n}.load1_meas[Nm]", f"{n}.load2_meas[Nm]")
        self._truth = (f"{n}.stroke_clipped[1]", f"{n}.w1_true[rpm]", f"{n}.w2_true[rpm]", f"{n}.pump_true[rpm]",
                       f"{n}.stroke1_true[%]", f"{n}.stroke2_true[%]", f"{n}.damping_true[Nm*s/rad]")
        self.outputs = self._noisy + self._truth
        self.input_ranges = {self.in_stroke1: (params.stroke_min_pct, params.stroke_max_pct),
                             self.in_stroke2: (params.stroke_min_pct, params.stroke_max_pct)}
        p = params
        self._sigma = (p.speed_noise_rpm, p.speed_noise_rpm, p.pressure_noise_bar, p.pressure_noise_bar,
                       p.torque_noise_Nm, p.torque_noise_Nm)
        self.reset()

    def reset(self) -> None:
        self.x = list(self._x0)
        self._rng = np.random.default_rng(self._seed)
        self._noise = [0.0] * 6
        self._clipped = 0.0
        self.energy = {"drive": 0.0, "charge": 0.0, "load": 0.0, "loss": 0.0}
        self.volume = {"pump": 0.0, "motors": 0.0, "internal": 0.0, "ext_hp": 0.0, "ext_lp": 0.0,
                       "charge": 0.0, "relief": 0.0}
        self.E0_J = stored_energy_J(self.x, self._c)

    @property
    def state(self) -> np.ndarray:
        return np.array(self.x)

    def set_state(self, x) -> None:
        x = [float(v) for v in np.asarray(x, dtype=float).reshape(N_STATES)]
        if not all(math.isfinite(v) for v in x):
            raise ModelError(f"hydrostat state must be finite, got {x}")
        self.x = x

    def output(self) -> dict[str, float]:
        x = self.x
        nz = self._noise
        return {
            self._noisy[0]: x[IW1] * RAD_S_TO_RPM + nz[0],
            self._noisy[1]: x[IW2] * RAD_S_TO_RPM + nz[1],
            self._noisy[2]: x[IP1] / BAR_TO_PA + nz[2],
            self._noisy[3]: x[IP2] / BAR_TO_PA + nz[3],
            self._noisy[4]: x[IT1] + nz[4],
            self._noisy[5]: x[IT2] + nz[5],
            self._truth[0]: self._clipped,
            self._truth[1]: x[IW1] * RAD_S_TO_RPM,
            self._truth[2]: x[IW2] * RAD_S_TO_RPM,
            self._truth[3]: x[IWP] * RAD_S_TO_RPM,
            self._truth[4]: x[IS1],
            self._truth[5]: x[IS2],
            self._truth[6]: self._c.B,
        }

    def step(self, dt_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        missing = [s for s in self.inputs if s not in inputs]
        if missing:
            raise ModelError(f"Hydrostat: missing input signal(s) {missing}")
        u = tuple(float(inputs[s]) for s in self.inputs)
        bad = [s for s, v in zip(self.inputs, u) if not math.isfinite(v)]
        if bad:
            raise ModelError(f"Hydrostat: input {bad[0]} is not finite ({inputs[bad[0]]})")
        lo, hi = self._c.s_lo, self._c.s_hi
        self._clipped = 1.0 if not (lo <= u[0] <= hi and lo <= u[1] <= hi) else 0.0
        h = self.dt_s
        c = self._c
        for _ in range(self.n_substeps(dt_s)):
            if self.track_balance:
                self._accumulate(u, h)
            else:
                self.x = rk4_step(self.x, u, h, c)
        self._noise = [float(v) for v in self._rng.standard_normal(6) * self._sigma]
        return self.output()

    def _advance(self, inputs: Mapping[str, float]) -> None:  # step() is overridden
        self.x = rk4_step(self.x, tuple(float(inputs[s]) for s in self.inputs), self.dt_s, self._c)

    def _accumulate(self, u, h: float) -> None:
        """One RK4 step with the energy and volume flows integrated by the same RK4 stages."""
        c = self._c
        x = self.x
        stages = []
        k_prev = None
        for a in (0.0, 0.5, 0.5, 1.0):
            xs = x if k_prev is None else [v + a * h * k for v, k in zip(x, k_prev)]
            k_prev = hydrostat_rhs(xs, *u, c)
            stages.append(flows(xs, c))
        self.x = rk4_step(x, u, h, c)
        w = (1.0, 2.0, 2.0, 1.0)

        def integ(attr):
            return h / 6.0 * sum(wi * getattr(f, attr) for wi, f in zip(w, stages))

        for k, attr in (("drive", "P_drive"), ("charge", "P_charge"), ("load", "P_load"), ("loss", "P_loss")):
            self.energy[k] += integ(attr)
        for k, attr in (("pump", "Q_pump"), ("motors", "Q_motors"), ("internal", "Q_internal"),
                        ("ext_hp", "Q_ext_hp"), ("ext_lp", "Q_ext_lp"), ("charge", "Q_charge"), ("relief", "Q_relief")):
            self.volume[k] += integ(attr)

    def energy_residual_J(self) -> float:
        """(stored energy now − at reset) − (drive + charge − load − loss) integrated."""
        e = self.energy
        return stored_energy_J(self.x, self._c) - self.E0_J - (e["drive"] + e["charge"] - e["load"] - e["loss"])
