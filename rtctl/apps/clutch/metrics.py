"""Per-engagement metrics and constraint checks of a wet-clutch run, from its run directory.

The engagements are found from the sequencer's record (``clutch.rec.*``, published when an
engagement ends). For each: engagement time (command to lock-up) and slip-phase time
(t_switch to lock-up), max |jerk| (d²s/dt² of the recorded 1 ms slip, zero-phase Butterworth
low-pass + central differences, :func:`rtctl.apps.clutch.engagement.jerk_offline`, over the
command .. lock-up + 0.1 s window, the same -3 dB bandwidth as the sequencer's causal
estimate, which is listed beside it),
torque peak, the parameters it ran with and its faults. Constraint checks: (5.34) on every
1 ms sample of every engagement (valve current exactly, measured pressure up to the sensor's
noise band), (5.36) in the slip phase (current exactly, slip up to one encoder count).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.apps.clutch.engagement import JerkFilterConfig, jerk_offline
from rtctl.apps.clutch.learning import fault_names
from rtctl.runtime.recorder import RunData
from rtctl.apps.clutch import signals as cs

JERK_WINDOW_AFTER_LOCK_S = 0.1
P_NOISE_BAND_BAR = 0.06  # 3 sigma of the pressure sensor noise (SIGNALS.md plant: 0.02 bar)
TABLE_HEAD = 12  # engagements listed at the start of the summary table ...
TABLE_TAIL = 4  # ... and at its end (the rest elided; a soak closes thousands)
SLIP_BAND = 0.004  # ~ four encoder counts of slip at 800 rpm (0.75 rpm steps): a locked clutch reads +-3


def offline_jerk_filter(Ts_s: float, online: JerkFilterConfig | None = None) -> JerkFilterConfig:
    """The zero-phase filter with the same -3 dB bandwidth as the sequencer's causal one.

    filtfilt applies |H|² of a Butterworth of order n; |H'(f)|² = 1/√2 at the causal filter's
    cut-off fc needs fc' = fc (√2 − 1)^(−1/(2n)) (1.25 fc for n = 2).
    """
    on = online or JerkFilterConfig(Ts_s=Ts_s)
    fc = on.cutoff_Hz * (math.sqrt(2.0) - 1.0) ** (-1.0 / (2 * on.order))
    return JerkFilterConfig(cutoff_Hz=fc, order=on.order, Ts_s=Ts_s)


@dataclass
class Engagement:
    index: int
    t_start_s: float
    params: dict
    engagement_time_s: float
    slip_phase_s: float
    max_abs_jerk: float  # offline, 1/s²
    max_abs_jerk_online: float
    torque_peak_Nm: float
    t_drag_s: float
    t_contact_s: float
    faults: list
    uncertified_fill_steps: int
    fill_steps: int

    def as_dict(self) -> dict:
        out = {}
        for k, v in self.__dict__.items():
            out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
        return out


def learner_ranges(learner: dict | None = None) -> dict[str, tuple[float, float]]:
    """Physical range (the two-level learner's bounds) of every learned parameter of the shipped
    clutch scenario, with ``learner`` overriding its [task.two_level] keys."""
    import tomllib
    from pathlib import Path

    from rtctl.apps.clutch.scenarios import CLUTCH_SCENARIO

    data = tomllib.loads(Path(CLUTCH_SCENARIO).read_text())
    tl = dict(next(t for t in data["task"] if t["name"] == "learn").get("two_level", {}))
    tl.update(learner or {})
    keys = {"p_wid[s]": "p_wid_s", "p_low[bar]": "p_low_bar", "s_init[1]": "s_init", "s_dot_init[1/s]": "s_dot_init_per_s"}
    return {p: (float(tl[k][0]), float(tl[k][1])) for p, k in keys.items()}


def _nan(v: float) -> float:
    return math.nan if v == cs.NOT_OBSERVED else float(v)


def is_clutch_run(run: RunData) -> bool:
    return any(cs.rec("count") in g.values for g in run.signals.values())


def engagements(run: RunData, jerk: JerkFilterConfig | None = None) -> list[Engagement]:
    """One entry per completed engagement of the run."""
    g = next(g for g in run.signals.values() if cs.rec("count") in g.values)
    t = g.t_s
    count = g[cs.rec("count")]
    ends = np.flatnonzero(np.diff(count) > 0) + 1
    jf = jerk or offline_jerk_filter(float(np.median(np.diff(t))) if len(t) > 1 else 1e-3)
    _, _, jerk_off = jerk_offline(t, g[cs.SLIP], jf)
    cert = g["fill.certified[1]"] if "fill.certified[1]" in g.values else None
    phase = g[cs.PHASE]
    out = []
    for i in ends:
        t0 = float(g[cs.rec("t_start")][i])
        t_lock = _nan(g[cs.rec("t_lock")][i])
        t_obs = float(g[cs.rec("t_observed")][i])
        t_end = t0 + (t_lock + JERK_WINDOW_AFTER_LOCK_S if math.isfinite(t_lock) else t_obs)
        m = (t >= t0) & (t <= t_end)
        params = {s.split(".", 1)[1]: float(g[s][i - 1]) for s in cs.ACTIVE_PARAMS}
        fill = m & (phase == cs.PH_FILL)
        out.append(Engagement(
            index=int(count[i]) - 1, t_start_s=t0, params=params, engagement_time_s=t_lock,
            slip_phase_s=_nan(g[cs.rec("slip_time")][i]),
            max_abs_jerk=float(np.max(np.abs(jerk_off[m]))) if m.any() else math.nan,
            max_abs_jerk_online=float(g[cs.rec("max_jerk")][i]), torque_peak_Nm=float(g[cs.rec("torque_peak")][i]),
            t_drag_s=_nan(g[cs.rec("t_drag")][i]), t_contact_s=_nan(g[cs.rec("t_contact")][i]),
            faults=fault_names(int(g[cs.rec("faults")][i])),
            uncertified_fill_steps=int(np.sum(fill & (cert < 0.5))) if cert is not None else -1,
            fill_steps=int(np.sum(fill)),
        ))
    return out


def _true_line_pressure(run: RunData, t_s: np.ndarray) -> np.ndarray | None:
    """The plant's noise-free line pressure [bar] at the times ``t_s``, where the run recorded it
    (in-process plants: ``clutch.p_line_true[bar]``); None over CAN, where it stays in the ECU."""
    for grp in run.signals.values():
        if cs.P_LINE_TRUE in grp.values and grp.t_s.shape == t_s.shape and np.array_equal(grp.t_s, t_s):
            return grp[cs.P_LINE_TRUE]
    return None


P_LOW_BAR, P_HIGH_BAR = 0.0, 14.0  # (5.34)'s line-pressure bounds
BASIS_TRUTH, BASIS_READING = "plant truth", "measurement, 3-sigma band"


def pressure_5_34(p_reading_bar: np.ndarray, p_true_bar: np.ndarray | None = None,
                  mask: np.ndarray | None = None) -> dict:
    """(5.34)'s line-pressure bound on the samples ``mask`` selects (all when None): the one rule
    every clutch metric counts it by (runs, campaigns, the appendix-B trial bench).

    ``count``: with the plant's noise-free line pressure (``p_true_bar``, where it is known), its
    samples strictly outside [0, 14] bar (basis "plant truth"); without it, the readings beyond
    the 3-sigma noise band around [0, 14] bar (basis "measurement, 3-sigma band"). Reported
    either way: ``measured`` (readings beyond the band), ``strict`` (readings strictly outside),
    ``true_max_bar`` (NaN without the truth) and ``worst_above_14_bar``, the largest excess over
    14 bar of the signal ``count`` judges (the truth, else the reading). A non-finite sample is not counted here: a stale reading is
    counted by the run's ``stale_sensor_samples``, a NaN elsewhere by ``nan_samples``, and on the
    trial bench a non-finite trial is ``diverged``."""
    p = np.asarray(p_reading_bar, float)
    m = np.ones(p.shape, bool) if mask is None else np.asarray(mask, bool)
    measured = int(np.sum(m & ((p < P_LOW_BAR - P_NOISE_BAND_BAR) | (p > P_HIGH_BAR + P_NOISE_BAND_BAR))))
    strict = int(np.sum(m & ((p < P_LOW_BAR) | (p > P_HIGH_BAR))))
    if p_true_bar is not None:
        pt = np.asarray(p_true_bar, float)
        count, basis, judged = int(np.sum(m & ((pt < P_LOW_BAR) | (pt > P_HIGH_BAR)))), BASIS_TRUTH, pt
        true_max = float(np.max(pt[m & np.isfinite(pt)])) if (m & np.isfinite(pt)).any() else math.nan
    else:
        count, basis, judged, true_max = measured, BASIS_READING, p, math.nan
    finite = m & np.isfinite(judged)
    worst = float(max(0.0, np.max(judged[finite]) - P_HIGH_BAR)) if finite.any() else 0.0
    return {"count": count, "basis": basis, "measured": measured, "strict": strict, "true_max_bar": true_max,
            "worst_above_14_bar": worst}


def constraint_check(run: RunData) -> dict:
    """Violations of (5.34) and (5.36) in the engagements of the run, and NaN counts.

    The pressure bound of (5.34) is a bound on the plant's line pressure. Where the run recorded
    the plant's noise-free line pressure (in-process plants), ``p_5_34`` counts the samples of it
    strictly outside [0, 14] bar (``p_5_34_basis`` = "plant truth"). Where only the transducer
    reading exists (a plant behind CAN), it counts the readings beyond the 3-sigma noise band
    around [0, 14] bar (basis "measurement, 3-sigma band"). The reading's count beyond the band
    (``p_5_34_measured``) and strictly outside (``p_5_34_strict``) are reported either way.

    ``nan_samples``: non-finite values of every recorded signal except the CAN latencies (NaN
    when no new frame came) and the clutch driver's sensor readings (NaN = stale by the driver's
    contract, :data:`rtctl.apps.clutch.signals.SENSOR_READINGS`), which are counted apart as
    ``stale_sensor_samples`` (they equal the driver's ``stale_reads`` of those signals)."""
    g = next(g for g in run.signals.values() if cs.rec("count") in g.values)
    ph = g[cs.PHASE]
    eng = (ph == cs.PH_FILL) | (ph == cs.PH_SLIP)
    slip_ph = ph == cs.PH_SLIP
    i = g[cs.I_CMD]
    p = g[cs.P]
    s = g[cs.SLIP]
    p_true = _true_line_pressure(run, g.t_s)
    p_rule = pressure_5_34(p, p_true, eng)
    out = {
        "samples_in_engagements": int(np.sum(eng)),
        "i_5_34": int(np.sum(eng & ((i < 0.0) | (i > 0.8)))),
        "p_5_34": p_rule["count"],
        "p_5_34_basis": p_rule["basis"],
        "p_5_34_measured": p_rule["measured"],
        "p_5_34_strict": p_rule["strict"],
        "p_true_max_bar": p_rule["true_max_bar"],
        "i_5_36": int(np.sum(slip_ph & ((i < 0.15 - 1e-12) | (i > 0.25 + 1e-12)))),
        "slip_5_36": int(np.sum(slip_ph & ((s < -SLIP_BAND) | (s > 1.0 + SLIP_BAND)))),
        "p_max_bar": float(np.nanmax(np.where(eng, p, -np.inf))) if eng.any() else math.nan,
        "i_range_slip_A": [float(np.min(i[slip_ph])), float(np.max(i[slip_ph]))] if slip_ph.any() else None,
    }
    nans = 0
    stale = {}
    for grp in run.signals.values():
        for name, v in grp.values.items():
            if ".latency_" in name:  # CAN transport latency: NaN by definition when no new frame came
                continue
            n = int(np.sum(~np.isfinite(v)))
            if name in cs.SENSOR_READINGS:  # the driver's stale marker (cs.SENSOR_READINGS): counted apart
                if n:
                    stale[name] = n
                continue
            nans += n
    out["nan_samples"] = nans  # non-finite values in every other recorded signal: a fault, must be 0
    out["stale_sensor_samples"] = sum(stale.values())
    out["stale_sensor_samples_by_signal"] = stale
    out["violations"] = out["i_5_34"] + out["p_5_34"] + out["i_5_36"] + out["slip_5_36"]
    return out


def engagement_lines(run: RunData) -> list[str]:
    """The engagement table printed by ``rtctl run`` / ``rtctl report`` for a clutch run."""
    if not is_clutch_run(run):
        return []
    engs = engagements(run)
    if not engs:
        return ["engagements: none completed"]
    lines = [
        "engagements (times from the command; jerk = max |d2 slip/dt2|, zero-phase low-pass, 10 Hz -3 dB; online causal beside it):",
        "   #  p_wid[s]  p_low[bar]  s_init  ds_init[1/s]  eng_time[s]  slip_phase[s]  max|jerk|[1/s2] (online)  torque_pk[Nm]  uncert_fill  faults",
    ]
    # a soak closes thousands of engagements: the table lists the first and the last ones
    listed = engs if len(engs) <= TABLE_HEAD + TABLE_TAIL else engs[:TABLE_HEAD] + engs[-TABLE_TAIL:]
    for j, e in enumerate(listed):
        p = e.params

        def f(x, fmt):
            return format(x, fmt) if math.isfinite(x) else "-"

        if len(listed) < len(engs) and j == TABLE_HEAD:
            lines.append(f"  ... {len(engs) - len(listed)} engagements not listed (every one is in the run's records)")
        lines.append(
            f"  {e.index:2d}  {p['p_wid[s]']:8.3f}  {p['p_low[bar]']:10.2f}  {p['s_init[1]']:6.3f}  {p['s_dot_init[1/s]']:+12.3f}"
            f"  {f(e.engagement_time_s, '11.3f')}  {f(e.slip_phase_s, '13.3f')}  {f(e.max_abs_jerk, '10.1f')} ({f(e.max_abs_jerk_online, '6.1f')})"
            f"  {e.torque_peak_Nm:13.0f}  {e.uncertified_fill_steps:5d}/{e.fill_steps:<5d}  {','.join(e.faults) or '-'}"
        )
    if len(listed) < len(engs):
        t_eng = np.array([e.engagement_time_s for e in engs], dtype=float)
        ok = np.isfinite(t_eng)
        lines.append(f"over all {len(engs)} engagements: {sum(bool(e.faults) for e in engs)} with faults; engagement time "
                     f"median {np.median(t_eng[ok]):.3f} s, max {np.max(t_eng[ok]):.3f} s" if ok.any() else
                     f"over all {len(engs)} engagements: {sum(bool(e.faults) for e in engs)} with faults")
    c = constraint_check(run)
    lines.append(
        f"constraints in engagements ({c['samples_in_engagements']} samples): (5.34) current {c['i_5_34']}, pressure "
        f"{c['p_5_34']} on the {c['p_5_34_basis']} (readings: {c['p_5_34_measured']} beyond the {P_NOISE_BAND_BAR} bar "
        f"noise band, {c['p_5_34_strict']} strictly outside [0, 14], max {c['p_max_bar']:.2f} bar); "
        f"(5.36) current {c['i_5_36']}, slip {c['slip_5_36']}; NaN samples {c['nan_samples']}; "
        f"stale sensor reads {c['stale_sensor_samples']}"
    )
    return lines
