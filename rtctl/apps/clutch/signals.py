"""Signal names and engagement phases shared by the wet-clutch tasks.

Plant signals follow SIGNALS.md ("wet_clutch"). The sequencer (1 ms) owns the phase and the
engagement record; the learning supervisor (100 ms) owns the learned parameters.
"""

from __future__ import annotations

# plant (SIGNALS.md)
I_CMD = "clutch.i_cmd[A]"
RESET = "clutch.bench_reset[1]"
P = "clutch.p[bar]"
W_IN = "clutch.w_in[rpm]"
W_OUT = "clutch.w_out[rpm]"
TORQUE = "clutch.torque[Nm]"
LOAD_SCALE = "clutch.load_scale[1]"  # the bench's load selection: output inertia factor, read at a bench reset
P_LINE_TRUE = "clutch.p_line_true[bar]"  # noise-free line pressure: in-process plants only (stays in a CAN ECU)
# the clutch driver's sensor readings: NaN by definition when stale (the frame older than its DBC
# time-out, or never received; drivers/can_driver.py), each such read counted by the driver
# (``stale_reads``) and handled by the sequencer's stale-input policy (pressure and speeds held and
# counted, the engagement aborted beyond stale_timeout_ms; the torque, illustration only, left out
# of the torque peak). The recording keeps the raw reading, NaN included: it is the evidence.
SENSOR_READINGS = (P, W_IN, W_OUT, TORQUE)

# engagement phase (clutch.phase[1]) — also the mode of the valve-current selection
PH_IDLE = 0  # between engagements: safe current, bench reset, rest, wait for parameters
PH_FILL = 1  # pressure control (fill task)
PH_SLIP = 2  # slip control (slip task), until lock-up + hold
PH_DONE = 3  # engagement finished (one release), record published
PH_ABORT = 4  # fault: safe current until the engagement is closed

# sequencer outputs
PHASE = "clutch.phase[1]"
P_REF = "clutch.p_ref[bar]"
SLIP = "clutch.slip[1]"  # (w_in - w_out) / w_in, measured
P_HELD = "clutch.p_held[bar]"  # the pressure reading the sequencer used (last good one while stale)
SLIP_F = "clutch.slip_f[1]"  # low-pass filtered
SLIP_DOT = "clutch.slip_dot[1/s]"
JERK = "clutch.jerk[1/s2]"  # online estimate of d2 slip / dt2
T_ENG = "clutch.t_eng[s]"  # time since the engagement command (0 outside engagements)
T_SWITCH_ABS = "clutch.t_switch_abs[s]"  # run time of the switch to slip control (-1 before)
I_PLOW = "clutch.i_plow[A]"  # current that held p_low at the end of the fill (slip base input)
ENG_INDEX = "clutch.eng_index[1]"  # index of the current / next engagement (0, 1, ...)
# the parameters the current engagement runs with (latched at its start)
P_WID = "clutch.p_wid[s]"
P_LOW = "clutch.p_low[bar]"
S_INIT = "clutch.s_init[1]"
S_DOT_INIT = "clutch.s_dot_init[1/s]"
ACTIVE_PARAMS = (P_WID, P_LOW, S_INIT, S_DOT_INIT)

# engagement record, published when an engagement ends (values -1: not observed)
REC_PREFIX = "clutch.rec"
REC_FIELDS = (
    ("count", "1"),  # engagements completed so far (the record below is of engagement count-1)
    ("t_start", "s"),  # run time of its command
    ("t_drag", "s"), ("t_contact", "s"), ("t_switch", "s"), ("t_lock", "s"),
    ("s_switch", "1"), ("s_dot_switch", "1/s"),
    ("max_jerk", "1/s2"), ("eng_time", "s"), ("slip_time", "s"), ("torque_peak", "Nm"),
    ("t_observed", "s"), ("faults", "1"),
)


def rec(field: str) -> str:
    unit = dict(REC_FIELDS)[field]
    return f"{REC_PREFIX}.{field}[{unit}]"


REC_SIGNALS = tuple(rec(f) for f, _ in REC_FIELDS)
REC_PARAMS = tuple(f"{REC_PREFIX}.{s.split('.', 1)[1]}" for s in ACTIVE_PARAMS)  # parameters it ran with
NOT_OBSERVED = -1.0


def learned(prefix: str, name: str) -> str:
    """Signal of learned parameter ``name`` ("p_wid[s]") published by supervisor ``prefix``."""
    return f"{prefix}.{name}"

# open-loop current-profile engagements (GA, PGPE in the runtime: rtctl.apps.clutch.profile_task)
PROFILE_PHASE = "clutch.profile_phase[1]"  # 0 idle, 1 pre-roll (bench reset, 0 A), 2 profile playing, 3 done
CONTACT_TRUE = "clutch.contact_true[1]"  # plant ground truth (the trial bench's evaluator uses it too)
LOCKED_TRUE = "clutch.locked_true[1]"


def profile_param(name: str) -> str:
    """The profile parameter ``name`` ("d1[s]") the current profile engagement runs with (latched)."""
    return f"clutch.profile.{name}"


# the profile engagement's record (-1 = not observed), published when it ends, held until the next
PREC_PREFIX = "clutch.prec"
PREC_FIELDS = (
    ("count", "1"),  # engagements completed so far (the record is of engagement count-1)
    ("t_start", "s"),  # run time of the first profile sample's command
    ("max_jerk", "1/s2"), ("eng_time", "s"), ("t_contact", "s"),  # score of the trial bench (bench.score_trial)
    ("diverged", "1"), ("unsafe", "1"),  # divergence (non-finite samples, no lock-up); any violation or divergence
    ("n_i_5_34", "1"), ("n_p_5_34", "1"), ("n_i_5_36", "1"),  # samples violating (5.34) current, pressure, (5.36)
    ("p_above_14", "bar"), ("i_outside_5_36", "A"),  # worst excess
    ("samples", "1"),  # 1 ms samples in the scored engagement
)


def prec(field: str) -> str:
    unit = dict(PREC_FIELDS)[field]
    return f"{PREC_PREFIX}.{field}[{unit}]"


PREC_SIGNALS = tuple(prec(f) for f, _ in PREC_FIELDS)


# the load the profile engagement of the record ran at (clutch.load_scale[1] at its bench reset:
# < 1 a reduced-load safety pre-test); published by the profile task beside clutch.prec.*
PREC_LOAD_SCALE = f"{PREC_PREFIX}.load_scale[1]"
LEARNER_LOAD = "load_scale[1]"  # the profile learner's load selection for the engagement it issues (<learner>.load_scale[1])
