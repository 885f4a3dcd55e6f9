"""First-principles wet clutch on a speed-controlled drivetrain (thesis section 5.7, fig. 5.7).

Signal contract: /work/shared SIGNALS.md ("wet_clutch"). One internal step is 1 ms (the plant
period of the clutch scenarios), integrated with ``n_substeps`` sub-steps.

Physics, from the valve to the load
-----------------------------------
1. **Servo valve, pilot stage** (current-driven proportional pressure-reducing valve). The
   solenoid force, expressed as the pressure it commands, lags the current through the
   magnetic circuit (eddy currents, time constant ``solenoid_tau_s``) and moves the armature
   and pilot poppet, a damped mass-spring (``armature_f_n_Hz``, ``armature_zeta``)::

       tau ṗ_F = G (i − i_0) − p_F,     p̈_cmd + 2ζω ṗ_cmd + ω² p_cmd = ω² p_F

   G = ``valve_gain_bar_per_A`` × ``valve_gain_scale``; i_0 is the current that overcomes the
   pilot spring. This stage is linear (exact ZOH per sub-step).
2. **Main stage**: a spool opened in proportion to the error between the commanded and the
   line pressure (``main_band_bar`` opens it fully), with a small underlap. Orifice flows
   from the supply (``supply_pressure_bar``, the saturation: the line can never exceed it) and
   to the tank; the line node (where the pressure sensor sits) is algebraic: valve flow = feed
   flow.
3. **Feed to the clutch** (drilled passages, rotary union): a laminar resistance ∝ oil
   viscosity in series with a turbulent (viscosity-free) one, Δp = R_lam(μ) Q + K_t Q|Q|.
   Lower viscosity (hot oil) → more flow at the same line pressure → **a hot clutch fills
   sooner**.
4. **Chamber and piston**: stored volume W(p_c) = C_oil p_c + A x(p_c), the piston in
   quasi-static balance with the return spring (preload ``spring_preload_N``, rate
   ``spring_rate_N_per_m``) over its travel ``stroke_m``, then with the plate pack
   (``pack_stiffness_N_per_m``). Integrated linearly implicitly (L-stable: the chamber is
   stiff when the piston rests on a stop). No torque before contact apart from drag.
5. **Drag**: viscous shear in the open plate gaps, T_d = k μ(T) Δω / (h + h_min) with the
   per-surface clearance h = (stroke − x)/n_surfaces: it rises monotonically as the piston
   nears the plates — the cue of learning law (5.23).
6. **Friction**: after contact, F_n = k_pack (x − stroke), T_f = n r μ_f(|Δω|) F_n sign(Δω),
   μ_f rising with slip speed (paper-based lining).
7. **Drivetrain**: input shaft held at ``w_in_ref_rpm`` by a PI speed loop (electromotor,
   torque-limited), output inertia ``J_out_kgm2`` (8.4 nominal, 28.6 heavy) with bearing/
   churning load (Coulomb + viscous, sticks at rest). **Lock-up** is a switched mode: when the
   slip speed crosses zero the shafts merge (momentum conserved) and stay locked while the
   torque needed to keep them together is below the static capacity n r μ_s F_n — no
   chattering by construction.
8. **Oil temperature** acts through viscosity (ASTM D341 Walther line through the ISO VG 46
   points 46 cSt at 40 °C and 6.8 cSt at 100 °C: ~15 cSt at 70 °C) on the feed's laminar part,
   the leakage and the drag.

Sensors (seeded ``random.Random``: repeatable): line pressure with Gaussian noise and ADC
resolution; shaft speeds from quadrature encoders (counts differenced over
``speed_window_s``, edge jitter in counts); transferred torque with noise. Noise is drawn once
per internal step (so :meth:`output` is pure: reading twice gives the same values).

``clutch.bench_reset[1]`` > 0.5 at a step restores the initial engagement state (valve at rest
at 0 A, chamber drained, piston retracted, output shaft braked to ``w_out0_rpm``, unlocked)
before the step is integrated with that step's current; the input shaft, its speed loop and
the noise stream carry on.

``clutch.load_scale[1]`` is the bench's load selection (a reduced-load safety pre-test, thesis
B.4.2: "each set of control signal parameters were first tested under conditions with a reduced
load"): at a bench reset the output inertia of the coming engagement becomes
J_out = ``J_out_kgm2`` × load_scale, 0 < load_scale <= 1 (1: the full load). It is read at a
reset only, never mid-engagement: the flywheel is selected while the output shaft is braked at
rest. An invalid value (non-finite, <= 0 or > 1) at a reset keeps the full load and is counted
(``invalid_load_commands``). A caller that does not give the input (the trial bench's
:func:`~rtctl.apps.clutch.learn.bench.run_trial` of old, identification scripts) gets the full
load (:attr:`WetClutch.input_defaults`); a scenario holds it at 1 unless a task produces it.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, fields
from typing import Mapping

import numpy as np
import scipy.linalg as sla

from plants.base import Plant
from rtctl.errors import ModelError

BAR = 1e5  # Pa
RPM = 2.0 * math.pi / 60.0  # rad/s per rpm
_SQRT_PA_FLOOR = 30.0  # numerical: floor of sqrt(Δp / Pa) in the orifice derivative (Newton step only)

I_CMD = "clutch.i_cmd[A]"
RESET = "clutch.bench_reset[1]"
P = "clutch.p[bar]"
W_IN = "clutch.w_in[rpm]"
W_OUT = "clutch.w_out[rpm]"
TORQUE = "clutch.torque[Nm]"
X_TRUE = "clutch.x_piston_true[mm]"
CONTACT_TRUE = "clutch.contact_true[1]"
LOCKED_TRUE = "clutch.locked_true[1]"
PC_TRUE = "clutch.p_chamber_true[bar]"
P_LINE_TRUE = "clutch.p_line_true[bar]"  # noise-free line pressure: what (5.34) bounds
LOAD_SCALE = "clutch.load_scale[1]"  # output-inertia factor of the next engagement, read at a bench reset


@dataclass(frozen=True)
class ClutchParams:
    """Every parameter of the wet clutch, with its unit and why it has this value.

    Scenario-level ones (SIGNALS.md): ``temperature_C``, ``J_out_kgm2``, ``valve_gain_scale``,
    ``noise_seed``. The calibration of the valve against (5.33) is checked by
    ``rtctl identify calibration`` and tests/test_clutch_identify.py.
    """

    # -- operating conditions ----------------------------------------------------------------
    temperature_C: float = 40.0  # oil temperature; 40 nominal, 70 hot (thesis 5.7.4 cooling system)
    J_out_kgm2: float = 8.4  # inertia observed at the clutch output; 8.4 nominal, 28.6 heavy (5.7.4)
    valve_gain_scale: float = 1.0  # multiplies the valve gain (valve-to-valve spread studies)
    noise_seed: int = 0  # seed of the sensor noise stream (repeatable runs)

    # -- servo valve: pilot stage (calibrated on (5.33), see module doc) -------------------------
    valve_gain_bar_per_A: float = 90.0  # static current->pressure gain = DC gain of (5.33): 0.234/(1-2.736+2.515-0.7764)
    valve_threshold_A: float = 0.11  # current that overcomes the pilot spring: puts 3.6..12.6 bar in (5.36)'s 0.15..0.25 A
    solenoid_tau_s: float = 0.0098  # magnetic (eddy-current) force lag; the real pole 0.903 of (5.33) at 1 ms
    armature_f_n_Hz: float = 27.08  # armature + pilot poppet natural frequency; complex poles of (5.33)
    armature_zeta: float = 0.444  # their damping (damping orifice, turbulent: viscosity-independent)

    # -- servo valve: main stage -----------------------------------------------------------------
    supply_pressure_bar: float = 18.0  # pump/relief pressure: above (5.34)'s 14 bar, the saturation limit
    main_band_bar: float = 0.5  # pressure error that opens the main spool fully (proportional band)
    main_underlap: float = 0.02  # underlap, fraction of full opening: smooth flow through centre
    valve_rated_flow_Lpm: float = 40.0  # flow at full opening and the rated drop (clutch-valve size)
    valve_rated_dp_bar: float = 10.0  # pressure drop of the rated flow
    current_max_A: float = 0.8  # current amplifier range 0..0.8 A (5.34); commands are clipped to it

    # -- feed line valve -> chamber ------------------------------------------------------------
    feed_laminar_Pa_s_per_m3_40C: float = 1.33e9  # drilled passages + rotary union: 5 bar at 22.5 L/min, 40 C
    feed_turbulent_Pa_s2_per_m6: float = 3.56e12  # orifices/bends: another 5 bar at 22.5 L/min, any T
    leak_m3_per_s_Pa_40C: float = 2e-12  # rotary-seal leakage, laminar: 0.12 L/min at 10 bar, 40 C

    # -- chamber, piston, springs, plates ------------------------------------------------------
    piston_area_m2: float = 0.025  # annular piston, ~ OD 220 / ID 130 mm
    chamber_volume_m3: float = 5e-5  # oil in chamber and passages with the piston retracted
    bulk_modulus_Pa: float = 1.2e9  # effective oil bulk modulus (a little entrained air)
    spring_preload_N: float = 3750.0  # return-spring preload: piston starts moving at 1.5 bar
    spring_rate_N_per_m: float = 2.5e6  # return-spring (Belleville) rate: 3.0 bar at the plates
    stroke_m: float = 1.5e-3  # piston travel to the plates (total pack clearance)
    pack_stiffness_N_per_m: float = 2e8  # axial stiffness of the plate pack once touched

    # -- oil (viscosity: ASTM D341 Walther line through the two grade points) --------------------
    oil_nu40_cSt: float = 46.0  # ISO VG 46 transmission/hydraulic oil at 40 C
    oil_nu100_cSt: float = 6.8  # same oil at 100 C (viscosity index ~100)
    oil_rho15_kg_m3: float = 870.0  # density at 15 C
    oil_expansion_per_K: float = 6.5e-4  # volumetric thermal expansion of mineral oil

    # -- friction and drag ---------------------------------------------------------------------
    n_surfaces: int = 20  # friction interfaces (10 lined discs, both faces)
    r_eff_m: float = 0.12  # effective friction radius
    mu_low: float = 0.10  # lining friction coefficient at zero slip speed
    mu_high: float = 0.13  # at high slip speed (paper lining: dμ/dΔω > 0)
    mu_dw_rad_s: float = 20.0  # slip speed over which μ rises (~190 rpm)
    mu_static: float = 0.11  # static coefficient holding lock-up
    drag_open_Nm: float = 3.0  # drag with the piston retracted, 40 C, at drag_ref_slip_rpm (below the 5 Nm breakaway)
    drag_ref_slip_rpm: float = 800.0  # slip speed at which drag_open_Nm is given (the input speed)
    drag_film_min_m: float = 1.5e-6  # smallest film per surface (grooves, roughness): drag ~150 Nm at contact

    # -- drivetrain ------------------------------------------------------------------------------
    w_in_ref_rpm: float = 800.0  # input (engine-side) speed set-point of the bench motor
    J_in_kgm2: float = 3.0  # motor, torque converter and gears reflected to the clutch drum
    speed_kp_Nm_s_per_rad: float = 600.0  # bench speed loop proportional gain (~1.6 damping, 10 Hz)
    speed_ti_s: float = 0.05  # its integral time
    motor_torque_max_Nm: float = 8000.0  # motor torque limit reflected to the clutch
    w_out0_rpm: float = 0.0  # output speed after bench_reset (vehicle at rest: slip 1)
    load_coulomb_Nm: float = 5.0  # output bearing/churning breakaway and Coulomb load
    load_viscous_Nm_s_per_rad: float = 0.5  # output viscous losses

    # -- sensors ---------------------------------------------------------------------------------
    p_noise_bar: float = 0.02  # pressure transducer noise (1 sigma)
    p_resolution_bar: float = 0.01  # ADC step (12 bit over 0..40 bar)
    encoder_counts_per_rev: int = 20000  # 5000-line encoders, quadrature
    encoder_jitter_counts: float = 0.3  # edge-timing jitter (1 sigma, counts)
    speed_window_s: float = 0.004  # speeds from counts differenced over this window (0.75 rpm steps)
    torque_noise_Nm: float = 3.0  # torque transducer noise (1 sigma)

    # -- integration -----------------------------------------------------------------------------
    n_substeps: int = 4  # sub-steps per 1 ms internal step

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("int", int):
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                    raise ModelError(f"wet_clutch parameter {f.name} must be an integer, got {v!r}")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ModelError(f"wet_clutch parameter {f.name} must be a finite number, got {v!r}")
        nonneg = ("w_out0_rpm", "load_coulomb_Nm", "load_viscous_Nm_s_per_rad", "p_noise_bar", "p_resolution_bar",
                  "encoder_jitter_counts", "torque_noise_Nm", "drag_open_Nm", "leak_m3_per_s_Pa_40C",
                  "feed_turbulent_Pa_s2_per_m6", "main_underlap", "noise_seed", "valve_threshold_A")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "temperature_C":
                if not -20.0 <= v <= 150.0:
                    raise ModelError(f"wet_clutch parameter temperature_C must be in [-20, 150] C, got {v}")
            elif f.name in nonneg:
                if v < 0:
                    raise ModelError(f"wet_clutch parameter {f.name} must be >= 0, got {v}")
            elif not v > 0:
                raise ModelError(f"wet_clutch parameter {f.name} must be > 0, got {v}")
        if not self.armature_zeta < 5:
            raise ModelError(f"wet_clutch parameter armature_zeta must be < 5, got {self.armature_zeta}")
        if not self.mu_static >= self.mu_low:
            raise ModelError(f"wet_clutch: mu_static ({self.mu_static}) must be >= mu_low ({self.mu_low})")
        if not self.oil_nu100_cSt < self.oil_nu40_cSt:
            raise ModelError("wet_clutch: oil_nu100_cSt must be below oil_nu40_cSt (viscosity falls with temperature)")
        if self.main_underlap >= 1.0:
            raise ModelError(f"wet_clutch parameter main_underlap must be < 1, got {self.main_underlap}")

    # -- derived quantities (documented, used by tests and the identification) -----------------
    @property
    def preload_pressure_bar(self) -> float:
        """Line pressure at which the piston leaves its stop."""
        return self.spring_preload_N / self.piston_area_m2 / BAR

    @property
    def contact_pressure_bar(self) -> float:
        """Chamber pressure at which the piston reaches the plates."""
        return (self.spring_preload_N + self.spring_rate_N_per_m * self.stroke_m) / self.piston_area_m2 / BAR

    @property
    def torque_per_bar_Nm(self) -> float:
        """Friction torque per bar above the contact pressure at μ = mu_high."""
        return self.n_surfaces * self.r_eff_m * self.mu_high * self.piston_area_m2 * BAR * (
            self.pack_stiffness_N_per_m / (self.pack_stiffness_N_per_m + self.spring_rate_N_per_m))


def oil_viscosity_Pa_s(temperature_C: float, p: ClutchParams = ClutchParams()) -> float:
    """Dynamic viscosity of the oil: ASTM D341 (Walther) log log(ν + 0.7) = a − b log T through
    ν40 and ν100 of ``p``, times the density ρ15 (1 − α (T − 15))."""
    t1, t2 = 313.15, 373.15
    w1, w2 = math.log10(math.log10(p.oil_nu40_cSt + 0.7)), math.log10(math.log10(p.oil_nu100_cSt + 0.7))
    b = (w1 - w2) / (math.log10(t2) - math.log10(t1))
    a = w1 + b * math.log10(t1)
    T = temperature_C + 273.15
    nu_cSt = 10.0 ** (10.0 ** (a - b * math.log10(T))) - 0.7
    rho = p.oil_rho15_kg_m3 * (1.0 - p.oil_expansion_per_K * (temperature_C - 15.0))
    return nu_cSt * 1e-6 * rho


def friction_coefficient(dw_rad_s: float, p: ClutchParams) -> float:
    """μ_f(|Δω|) = μ_low + (μ_high − μ_low)(1 − exp(−|Δω|/Δω_μ))."""
    return p.mu_low + (p.mu_high - p.mu_low) * (1.0 - math.exp(-abs(dw_rad_s) / p.mu_dw_rad_s))


def _feed_flow(dp: float, r_lam: float, k_t: float) -> tuple[float, float]:
    """Flow through Δp = R Q + K Q|Q| and its conductance dQ/dΔp."""
    a = abs(dp)
    root = math.sqrt(r_lam * r_lam + 4.0 * k_t * a)
    q = 2.0 * a / (r_lam + root)
    g = 1.0 / root  # d/da of the positive branch
    return (q if dp >= 0 else -q), g


class WetClutch(Plant):
    """The wet clutch of section 5.7 (see module docstring); internal step 1 ms."""

    inputs = (I_CMD, RESET, LOAD_SCALE)
    input_defaults = {LOAD_SCALE: 1.0}  # the full load when no one selects another
    outputs = (P, W_IN, W_OUT, TORQUE, X_TRUE, CONTACT_TRUE, LOCKED_TRUE, PC_TRUE, P_LINE_TRUE)
    dt_s = 1e-3

    def __init__(self, params: ClutchParams = ClutchParams()):
        if not isinstance(params, ClutchParams):
            raise ModelError(f"WetClutch needs ClutchParams, got {type(params).__name__}")
        self.params = p = params
        self.h = self.dt_s / p.n_substeps
        mu = oil_viscosity_Pa_s(p.temperature_C, p)
        mu40 = oil_viscosity_Pa_s(40.0, p)
        self.visc_ratio = mu / mu40
        # valve
        self.G_Pa_per_A = p.valve_gain_bar_per_A * p.valve_gain_scale * BAR
        self.Kv = p.valve_rated_flow_Lpm / 60e3 / math.sqrt(p.valve_rated_dp_bar * BAR)
        self.ps = p.supply_pressure_bar * BAR
        self.band = p.main_band_bar * BAR
        # pilot: exact ZOH of the 3rd-order linear stage over one sub-step
        w = 2.0 * math.pi * p.armature_f_n_Hz
        Ac = np.array([[-1.0 / p.solenoid_tau_s, 0.0, 0.0], [0.0, 0.0, 1.0], [w * w, -w * w, -2.0 * p.armature_zeta * w]])
        Bc = np.array([[self.G_Pa_per_A / p.solenoid_tau_s], [0.0], [0.0]])
        M = np.zeros((4, 4))
        M[:3, :3] = Ac * self.h
        M[:3, 3:] = Bc * self.h
        E = sla.expm(M)
        self._Phi = [[float(E[r, c]) for c in range(3)] for r in range(3)]
        self._Gam = [float(E[r, 3]) for r in range(3)]
        # feed, leakage
        self.r_lam = p.feed_laminar_Pa_s_per_m3_40C * self.visc_ratio
        self.k_t = p.feed_turbulent_Pa_s2_per_m6
        self.g_leak = p.leak_m3_per_s_Pa_40C / self.visc_ratio
        # chamber / piston
        self.A = p.piston_area_m2
        self.c_oil = p.chamber_volume_m3 / p.bulk_modulus_Pa
        self.p_pre = p.spring_preload_N / self.A
        self.p_con = (p.spring_preload_N + p.spring_rate_N_per_m * p.stroke_m) / self.A
        self.c_free = self.c_oil + self.A * self.A / p.spring_rate_N_per_m
        self.c_pack = self.c_oil + self.A * self.A / (p.spring_rate_N_per_m + p.pack_stiffness_N_per_m)
        self.w_pre = self.c_oil * self.p_pre
        self.w_con = self.w_pre + self.c_free * (self.p_con - self.p_pre)
        # friction / drag
        self.h_max = p.stroke_m / p.n_surfaces
        self.k_drag = p.drag_open_Nm * (self.h_max + p.drag_film_min_m) / (p.drag_ref_slip_rpm * RPM)  # N m s/rad * m, 40 C
        self.k_drag *= self.visc_ratio
        self.fric_gain = p.n_surfaces * p.r_eff_m  # T = gain * mu * F_n
        # drivetrain
        self.w_ref = p.w_in_ref_rpm * RPM
        self.ki = p.speed_kp_Nm_s_per_rad / p.speed_ti_s
        # sensors
        self.dtheta = 2.0 * math.pi / p.encoder_counts_per_rev
        self.n_win = max(1, round(p.speed_window_s / self.dt_s))
        self.nonfinite_inputs = 0
        self.invalid_load_commands = 0
        self.reset()

    # -- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        p = self.params
        self.rng = random.Random(p.noise_seed)
        self.w_in = self.w_ref
        self.integ = 0.0
        self.theta_in = 0.0
        self.theta_out = 0.0
        self._reset_engagement()
        self.pv = self._line_pressure(self.z[1], self.pc)[0]
        self._cnt_in = self._count_history(self.theta_in, self.w_in)
        self._cnt_out = self._count_history(self.theta_out, self.w_out)
        self._k = 0
        self._sample(0.0)

    def _reset_engagement(self, load_scale: float = 1.0) -> None:
        """The initial engagement state; the coming engagement's output inertia is
        ``J_out_kgm2`` × ``load_scale`` (the bench's load selection)."""
        self.J_out = self.params.J_out_kgm2 * load_scale  # kg m^2, until the next reset
        z_F = self.G_Pa_per_A * (0.0 - self.params.valve_threshold_A)
        self.z = [z_F, z_F, 0.0]  # valve at rest at 0 A
        self.pv = 0.0
        self.pc = 0.0  # chamber drained
        self.wc = 0.0  # stored volume above the drained state
        self.w_out = self.params.w_out0_rpm * RPM
        self.locked = False
        self.t_clutch = 0.0
        self.t_drag = 0.0

    def _count_history(self, theta: float, w: float) -> list[int]:
        """Encoder counts of the last n_win steps for a shaft turning at w (no jitter)."""
        return [math.floor((theta - w * self.dt_s * (self.n_win - j)) / self.dtheta) for j in range(self.n_win)]

    # -- hydraulics -------------------------------------------------------------------------
    def _valve_flow(self, p_cmd: float, pv: float) -> tuple[float, float]:
        """Net flow valve -> line at line pressure pv and the valve's conductance -dQ/dpv."""
        u0 = self.params.main_underlap
        xs = (p_cmd - pv) / self.band
        dxs = -1.0 / self.band
        if xs > 1.0:
            xs, dxs = 1.0, 0.0
        elif xs < -1.0:
            xs, dxs = -1.0, 0.0
        a_in, da_in = xs + u0, dxs
        if a_in <= 0.0:
            a_in, da_in = 0.0, 0.0
        elif a_in > 1.0:
            a_in, da_in = 1.0, 0.0
        a_out, da_out = u0 - xs, -dxs
        if a_out <= 0.0:
            a_out, da_out = 0.0, 0.0
        elif a_out > 1.0:
            a_out, da_out = 1.0, 0.0
        d_in = max(self.ps - pv, 0.0)
        d_out = max(pv, 0.0)
        s_in, s_out = math.sqrt(d_in), math.sqrt(d_out)
        q = self.Kv * (a_in * s_in - a_out * s_out)
        dq = self.Kv * (da_in * s_in - da_out * s_out)
        if a_in > 0.0 and s_in > 0.0:
            dq -= self.Kv * a_in * 0.5 / max(s_in, _SQRT_PA_FLOOR)
        if a_out > 0.0 and s_out > 0.0:
            dq -= self.Kv * a_out * 0.5 / max(s_out, _SQRT_PA_FLOOR)
        return q, -dq

    def _line_pressure(self, p_cmd: float, pc: float) -> tuple[float, float, float]:
        """Solve valve flow = feed flow for the line pressure (monotone, safeguarded Newton).

        Returns (pv, feed flow into the chamber, series conductance valve+feed seen by pc).
        """
        lo, hi = 0.0, self.ps
        x = min(max(self.pv, lo), hi)
        for _ in range(40):
            qv, gv = self._valve_flow(p_cmd, x)
            qf, gf = _feed_flow(x - pc, self.r_lam, self.k_t)
            f = qv - qf  # decreasing in x
            if f > 0.0:
                lo = x
            else:
                hi = x
            if abs(f) < 1e-11 or hi - lo < 1e-3:
                break
            xn = x + f / (gv + gf)
            x = xn if lo < xn < hi else 0.5 * (lo + hi)
        qf, gf = _feed_flow(x - pc, self.r_lam, self.k_t)
        gv = self._valve_flow(p_cmd, x)[1]
        g_series = gv * gf / (gv + gf) if gv + gf > 0.0 else 0.0
        return x, qf, g_series

    def _pressure_of_volume(self, w: float) -> float:
        if w <= self.w_pre:
            return w / self.c_oil
        if w <= self.w_con:
            return self.p_pre + (w - self.w_pre) / self.c_free
        return self.p_con + (w - self.w_con) / self.c_pack

    def _compliance(self, pc: float) -> float:
        if pc < self.p_pre:
            return self.c_oil
        if pc < self.p_con:
            return self.c_free
        return self.c_pack

    def piston_position_m(self, pc: float | None = None) -> float:
        """Quasi-static piston position for chamber pressure pc (default: the current one)."""
        pc = self.pc if pc is None else pc
        p = self.params
        if pc <= self.p_pre:
            return 0.0
        if pc <= self.p_con:
            return (pc * self.A - p.spring_preload_N) / p.spring_rate_N_per_m
        return p.stroke_m + (pc - self.p_con) * self.A / (p.spring_rate_N_per_m + p.pack_stiffness_N_per_m)

    def normal_force_N(self, pc: float | None = None) -> float:
        x = self.piston_position_m(pc)
        return max(0.0, self.params.pack_stiffness_N_per_m * (x - self.params.stroke_m))

    def drag_torque_Nm(self, dw: float, pc: float | None = None) -> float:
        """Viscous drag in the open gaps at slip speed dw [rad/s]; rises as the gap closes."""
        gap = max(self.params.stroke_m - self.piston_position_m(pc), 0.0) / self.params.n_surfaces
        return self.k_drag * dw / (gap + self.params.drag_film_min_m)

    # -- one internal step ------------------------------------------------------------------
    def _advance(self, inputs: Mapping[str, float]) -> None:
        p = self.params
        i_cmd = float(inputs[I_CMD])
        if not math.isfinite(i_cmd):
            self.nonfinite_inputs += 1
            i_cmd = 0.0  # the amplifier's safe state
        i_cmd = min(max(i_cmd, 0.0), p.current_max_A)
        rst = float(inputs[RESET])
        if math.isfinite(rst) and rst > 0.5:
            scale = float(inputs.get(LOAD_SCALE, 1.0))
            if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
                self.invalid_load_commands += 1
                scale = 1.0  # an invalid selection keeps the full load
            self._reset_engagement(scale)
        u = i_cmd - p.valve_threshold_A
        h = self.h
        Phi, Gam = self._Phi, self._Gam
        for _ in range(p.n_substeps):
            # pilot stage (exact ZOH)
            z0, z1, z2 = self.z
            self.z = [Phi[0][0] * z0 + Gam[0] * u,
                      Phi[1][0] * z0 + Phi[1][1] * z1 + Phi[1][2] * z2 + Gam[1] * u,
                      Phi[2][0] * z0 + Phi[2][1] * z1 + Phi[2][2] * z2 + Gam[2] * u]
            p_cmd = self.z[1]
            # line node + chamber (linearly implicit Euler on the stored volume)
            pv, q_feed, g_ser = self._line_pressure(p_cmd, self.pc)
            q_net = q_feed - self.g_leak * self.pc
            c = self._compliance(self.pc)
            dw = h * q_net / (1.0 + h * (g_ser + self.g_leak) / c)
            self.wc = max(self.wc + dw, 0.0)
            self.pc = self._pressure_of_volume(self.wc)
            self.pv = pv
            # torques
            dw_slip = self.w_in - self.w_out
            f_n = self.normal_force_N(self.pc)
            t_motor_raw = p.speed_kp_Nm_s_per_rad * (self.w_ref - self.w_in) + self.integ
            t_motor = min(max(t_motor_raw, -p.motor_torque_max_Nm), p.motor_torque_max_Nm)
            if t_motor == t_motor_raw:
                self.integ += h * self.ki * (self.w_ref - self.w_in)
            if self.locked:
                self._step_locked(t_motor, f_n, h)
            else:
                self._step_slipping(t_motor, f_n, dw_slip, h)
            self.theta_in += h * self.w_in
            self.theta_out += h * self.w_out
        self._k += 1
        self._sample(i_cmd)

    def _load_torque(self, w: float) -> float:
        p = self.params
        return math.copysign(p.load_coulomb_Nm, w) + p.load_viscous_Nm_s_per_rad * w

    def _step_slipping(self, t_motor: float, f_n: float, dw: float, h: float) -> None:
        p = self.params
        J_in, J_out = p.J_in_kgm2, self.J_out
        t_drag = self.drag_torque_Nm(dw, self.pc)
        t_fric = math.copysign(self.fric_gain * friction_coefficient(dw, p) * f_n, dw) if dw != 0.0 else 0.0
        t_c = t_fric + t_drag
        w_in_new = self.w_in + h * (t_motor - t_c) / J_in
        if self.w_out == 0.0 and abs(t_c) <= p.load_coulomb_Nm:
            w_out_new = 0.0  # output sticks (breakaway not reached)
        else:
            w_out_new = self.w_out + h * (t_c - self._load_torque(self.w_out)) / J_out
            if self.w_out != 0.0 and (w_out_new > 0.0) != (self.w_out > 0.0) and abs(t_c) <= p.load_coulomb_Nm:
                w_out_new = 0.0  # coasted to rest
        self.t_clutch, self.t_drag = t_c, t_drag
        dw_new = w_in_new - w_out_new
        if f_n > 0.0 and dw != 0.0 and (dw_new == 0.0 or (dw_new > 0.0) != (dw > 0.0)):
            # slip speed crossed zero: merge the shafts (momentum conserved), lock if it holds
            w = (J_in * w_in_new + J_out * w_out_new) / (J_in + J_out)
            t_req = self._locked_torque(t_motor, w)
            if abs(t_req) <= self.fric_gain * p.mu_static * f_n:
                self.w_in = self.w_out = w
                self.locked = True
                self.t_clutch, self.t_drag = t_req, 0.0
                return
        self.w_in, self.w_out = w_in_new, w_out_new

    def _locked_torque(self, t_motor: float, w: float) -> float:
        """Torque the clutch must carry to keep both shafts at one speed."""
        p = self.params
        acc = (t_motor - self._load_torque(w)) / (p.J_in_kgm2 + self.J_out)
        return self.J_out * acc + self._load_torque(w)

    def _step_locked(self, t_motor: float, f_n: float, h: float) -> None:
        p = self.params
        w = self.w_in
        t_req = self._locked_torque(t_motor, w)
        if abs(t_req) > self.fric_gain * p.mu_static * f_n:
            self.locked = False  # breaks away: slips with the sign of the needed torque
            t_c = math.copysign(self.fric_gain * p.mu_static * f_n, t_req)
            self.w_in = w + h * (t_motor - t_c) / p.J_in_kgm2
            self.w_out = w + h * (t_c - self._load_torque(w)) / self.J_out
            self.t_clutch, self.t_drag = t_c, 0.0
            return
        acc = (t_motor - self._load_torque(w)) / (p.J_in_kgm2 + self.J_out)
        self.w_in = self.w_out = w + h * acc
        self.t_clutch, self.t_drag = t_req, 0.0

    # -- sensors ----------------------------------------------------------------------------
    def _sample(self, i_cmd: float) -> None:
        p = self.params
        rng = self.rng
        p_meas = self.pv / BAR + rng.gauss(0.0, p.p_noise_bar) if p.p_noise_bar > 0 else self.pv / BAR
        if p.p_resolution_bar > 0:
            p_meas = round(p_meas / p.p_resolution_bar) * p.p_resolution_bar
        j_in = rng.gauss(0.0, p.encoder_jitter_counts) if p.encoder_jitter_counts > 0 else 0.0
        j_out = rng.gauss(0.0, p.encoder_jitter_counts) if p.encoder_jitter_counts > 0 else 0.0
        c_in = math.floor(self.theta_in / self.dtheta + j_in)
        c_out = math.floor(self.theta_out / self.dtheta + j_out)
        win = self.n_win * self.dt_s
        w_in_meas = (c_in - self._cnt_in[0]) * self.dtheta / win / RPM
        w_out_meas = (c_out - self._cnt_out[0]) * self.dtheta / win / RPM
        self._cnt_in = self._cnt_in[1:] + [c_in]
        self._cnt_out = self._cnt_out[1:] + [c_out]
        t_meas = self.t_clutch + (rng.gauss(0.0, p.torque_noise_Nm) if p.torque_noise_Nm > 0 else 0.0)
        x = self.piston_position_m(self.pc)
        self._out = {
            P: p_meas,
            W_IN: w_in_meas,
            W_OUT: w_out_meas,
            TORQUE: t_meas,
            X_TRUE: x * 1e3,
            CONTACT_TRUE: 1.0 if x > p.stroke_m else 0.0,
            LOCKED_TRUE: 1.0 if self.locked else 0.0,
            PC_TRUE: self.pc / BAR,
            P_LINE_TRUE: self.pv / BAR,
        }

    def output(self) -> dict[str, float]:
        return dict(self._out)

    # -- ground truth for tests/plots -------------------------------------------------------
    def truth(self) -> dict[str, float]:
        """Noise-free internal quantities (SI units unless named)."""
        return {
            "p_line_bar": self.pv / BAR, "p_chamber_bar": self.pc / BAR, "p_cmd_bar": self.z[1] / BAR,
            "x_piston_m": self.piston_position_m(), "w_in_rad_s": self.w_in, "w_out_rad_s": self.w_out,
            "t_clutch_Nm": self.t_clutch, "t_drag_Nm": self.t_drag, "normal_force_N": self.normal_force_N(),
            "locked": float(self.locked), "J_out_kgm2": self.J_out,
        }
