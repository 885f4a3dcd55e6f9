"""Two-level ILC on the wet clutch (thesis B.2.1): fig. 5.8 with ILC instead of (N)MPC.

Low level, one ILC per phase (B.1), updated after every trial on that trial's error:

* fill: the valve current that makes the line pressure track p_ref (5.22) over the dip and the
  rise, p_wid .. t_switch (the part of (5.22) that places the contact); linearised model (5.33)
  P̂ = 0.234 q⁻²/A(q⁻¹), L = α_fill P̂⁻¹, Q zero-phase low-pass. The 12 bar pulse before p_wid
  is the static inverse, not learned: there the valve starts from rest and the chamber fills,
  a plant (5.33), identified on the filled chamber, does not describe — learning on it was
  measured to diverge (pulse error 4.9 → 6.2 bar rms in 8 trials, the current swinging 0 ↔
  0.8 A and the line pressure 14.07 bar, a (5.34) violation, while the dip and rise converged
  2.7 → 0.12 and 0.89 → 0.05 bar). The learned correction is aligned at p_wid, so it keeps
  its meaning when the high level moves p_wid;
* slip (t_switch .. t_switch + ΔT + 0.2 s): the current that makes the slip track the
  bang-bang reference (5.25)-(5.32); one linearised model for all conditions,
  s(k+1) − s(k) = −κ T_s u(k − d + 1) with κ = (torque per bar) · (valve gain) / (J ω_in) at
  the nominal 8.4 kg m², 40 °C (the friction torque's sensitivity to the current), d = 10 ms
  (valve lag), L = α_slip P̂⁻¹, Q a lower low-pass (the slip loop is detuned on purpose:
  jerk, not tracking, is the goal). The slip current is clipped to (5.36), the fill's to (5.34).

Initial feedforward: the static inverse of the linearised valve (i = 0.11 A + p/90 bar/A).

High level, every ``high_level_every`` (5) trials, the learning laws of the 2L-NMPC
(:class:`TwoLevelLearner`: (5.23), (5.24), the slip initial conditions) with the clutch-2l
scenario's gains (:func:`scenario_two_level`) on the cues of the last trial, computed as the
sequencer computes them (:mod:`.cues`: torque cues, ṡ after the measured contact); the
low-level corrections (u − the static inverse) are kept, aligned at the start of their window
(p_wid for the fill, t_switch for the slip), when the references change. Three departures from
the 2L-NMPC's settings, all measured on the simulated clutch:

* (5.23) with ``drag_bracket`` (:class:`TwoLevelConfig`): the drag cue jumps across
  t_drag,ideal — a pulse that brings the piston to the drag threshold in the dip gives an early
  drag (~18 ms), one 0.07 ms shorter a drag ~40 ms late, in the rise, and the contact (5 ms)
  and ṡ at t_switch (1.5 1/s) jump with it. The law has no fixed point there; with the one-sided
  late-drag limit it limit-cycled (p_wid 0.088-0.094 s: up η1·2 ms per update, down η1·18 ms
  when the drag came in the dip; each drop moved the contact ~13 ms, and ṡ_init stepped up to
  5× the criterion's 2 % of its range). The bracket bisects between the longest pulse with a
  late drag and the shortest with an early one and holds the late side (measured: nominal
  converges on seeds 0-5 in 60-90 trials, against 2 of 5 seeds, 140 trials, before);

* ṡ_init is read at t_switch (``slope_anchor = "switch"``), not 20 ms after the measured contact
  as the clutch-2l scenario does: there the slip ILC's own feedforward (which acts from
  t_switch + 10 ms) already tracks the reference, so the measured slope follows ṡ_init itself
  and the law random-walks (measured: ṡ_init −2.4 → −4.6 1/s between trials 100 and 115);
* the high level takes the median of each cue over the block's last ``block_cues`` (5) trials
  (the thesis waits 5 trials "before we calculate the performance indices"): within a block the
  fill ILC still moves the contact by a few ms, and the slope read at the contact kink jumps
  with it (−0.1 to −2.9 1/s in one block).

Before learning starts, :meth:`ILCDesign.check` tests (B.2) for both designs — the fill
against (5.33) and the identified ARX of ``specs/clutch_fill_model.toml``, the slip against
its model at 8.4, 28.6 kg m² and 70 °C — and refuses a failing L; the gains and the (B.3)
remaining-error prediction (rms over the reference spectrum) are reported.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plants.clutch import RPM, ClutchParams
from rtctl.apps.clutch.learn.bench import TS_S, Conditions, run_trial
from rtctl.apps.clutch.learn.cues import trial_record
from rtctl.apps.clutch.learn.ilc import ILCDesign, default_grid, plant_frf, remaining_error
from rtctl.apps.clutch.learning import TwoLevelConfig, TwoLevelLearner
from rtctl.apps.clutch.reference import BangBangSlip, pressure_reference, t_switch
from rtctl.errors import ConfigError

A533 = (1.0, -2.736, 2.515, -0.7764)
B533 = 0.234
VALVE_BAR_PER_A = 90.0
VALVE_THRESHOLD_A = 0.11
P_MAX_BAR = 14.0  # (5.34)
# the fill current's upper clip: the static inverse of (5.34)'s 14 bar (0.266 A), inside the 0.8 A of
# (5.34): the valve reduces to 90 bar/A above its threshold, so no learned correction can command more
FILL_I_MAX_A = VALVE_THRESHOLD_A + P_MAX_BAR / VALVE_BAR_PER_A
SLIP_DT_S = 1.0
SLIP_TAIL_S = 0.2
SLIP_DELAY = 10
FILL_MODEL = Path(__file__).resolve().parents[4] / "specs" / "clutch_fill_model.toml"


def scenario_two_level() -> TwoLevelConfig:
    """The 2L-NMPC's high-level laws as the clutch-2l scenario sets them ([task.two_level] of
    rtctl/scenarios/clutch_2l.toml: gains, (5.24) gate, late-drag limit, ranges), so that the
    2L-ILC's high level is the 2L-NMPC's, not the learner's bare defaults."""
    from rtctl.apps.clutch.scenarios import CLUTCH_SCENARIO

    data = tomllib.loads(Path(CLUTCH_SCENARIO).read_text())
    task = next(t for t in data["task"] if t.get("type") == "learning_supervisor")
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in task.get("two_level", {}).items()}
    return TwoLevelConfig(**kw)


def slip_gain_per_A_s(params: ClutchParams = ClutchParams()) -> float:
    """κ: d(ṡ)/di of the linearised slip dynamics [1/(s·A)]."""
    return params.torque_per_bar_Nm * VALVE_BAR_PER_A / (params.J_out_kgm2 * params.w_in_ref_rpm * RPM)


@dataclass(frozen=True)
class ILC2LConfig:
    alpha_fill: float = 0.5
    q_fill_Hz: float = 30.0
    alpha_slip: float = 0.3
    q_slip_Hz: float = 3.0
    high_level_every: int = 5
    slope_anchor: str = "switch"  # where ṡ_init is measured (see the module docstring)
    block_cues: int = 5  # the high level takes the median cue of the block's last this many trials
    # (5.23) bisects the bracket of the drag cue's jump and holds its late side (TwoLevelConfig.drag_bracket)
    drag_bracket: bool = True
    two_level: TwoLevelConfig = field(default_factory=scenario_two_level)

    def __post_init__(self):
        if int(self.high_level_every) != self.high_level_every or self.high_level_every < 1:
            raise ConfigError(f"2L-ILC high_level_every must be an integer >= 1, got {self.high_level_every}",
                              key="ilc.high_level_every")
        if int(self.block_cues) != self.block_cues or self.block_cues < 1:
            raise ConfigError(f"2L-ILC block_cues must be an integer >= 1 (at most the block is used), got {self.block_cues}",
                              key="ilc.block_cues")
        if not isinstance(self.drag_bracket, bool):
            raise ConfigError(f"2L-ILC drag_bracket must be true or false, got {self.drag_bracket!r}",
                              key="ilc.drag_bracket")
        if self.slope_anchor not in ("switch", "contact"):
            raise ConfigError(f"2L-ILC slope_anchor must be 'switch' or 'contact', got {self.slope_anchor!r}",
                              key="ilc.slope_anchor")

    def designs(self) -> tuple[ILCDesign, ILCDesign]:
        fill = ILCDesign(b=B533, a=A533, delay=2, alpha=self.alpha_fill, q_cutoff_Hz=self.q_fill_Hz, Ts_s=TS_S,
                         name="ilc_fill")
        k = slip_gain_per_A_s()
        slip = ILCDesign(b=-k * TS_S, a=(1.0, -1.0), delay=SLIP_DELAY, alpha=self.alpha_slip,
                         q_cutoff_Hz=self.q_slip_Hz, Ts_s=TS_S, name="ilc_slip")
        return fill, slip


def check_designs(cfg: ILC2LConfig) -> dict:
    """(B.2) for both phases against their plant estimates (ConfigError when it fails) and the
    (B.3) remaining-error prediction for the initial references."""
    fill, slip = cfg.designs()
    w = default_grid()
    plants_fill = {}
    if FILL_MODEL.exists():
        m = tomllib.loads(FILL_MODEL.read_text())["model"]
        b = [c for c in m["B"] if c != 0.0]
        plants_fill["identified_arx"] = plant_frf(b[0], tuple(m["A"]), int(m["delay"]) + m["B"].index(b[0]), w)
    g_fill = fill.check(plants_fill, w)
    plants_slip = {}
    for name, pp in (("heavy_28.6", ClutchParams(J_out_kgm2=28.6)), ("hot_70C", ClutchParams(temperature_C=70.0))):
        plants_slip[name] = plant_frf(-slip_gain_per_A_s(pp) * TS_S, (1.0, -1.0), SLIP_DELAY, w)
    g_slip = slip.check(plants_slip, w)
    # (B.3) for the initial references, on the DFT grid of the trial
    tl = cfg.two_level
    pw, pl = tl.p_wid_s[2], tl.p_low_bar[2]
    r_f = _fill_ref(pw, pl)[_k_pwid(pw):]  # the learned window p_wid .. t_switch
    n_f = r_f.size
    wf = 2 * np.pi * np.arange(1, n_f // 2) / n_f
    Ef = remaining_error(fill, fill.model_frf(wf), np.fft.fft(r_f)[1:n_f // 2], wf)
    ref = BangBangSlip(tl.s_init[2], tl.s_dot_init_per_s[2], SLIP_DT_S)
    n_s = int(round((SLIP_DT_S + SLIP_TAIL_S) / TS_S))
    r_s = ref.slip(np.arange(n_s) * TS_S)
    ws = 2 * np.pi * np.arange(1, n_s // 2) / n_s
    Es = remaining_error(slip, slip.model_frf(ws), np.fft.fft(r_s)[1:n_s // 2], ws)
    rms = lambda E, n: float(np.sqrt(2 * np.sum(np.abs(E) ** 2)) / n)  # noqa: E731 (Parseval, one-sided)
    return {"b2_gain_fill": g_fill, "b2_gain_slip": g_slip,
            "b3_remaining_error_rms_fill_bar": rms(Ef, n_f), "b3_remaining_error_rms_slip": rms(Es, n_s)}


@dataclass
class ILC2LRun:
    params: list = field(default_factory=list)  # per trial: the high-level parameters it ran with
    trials: list = field(default_factory=list)  # TrialResult.summary() per trial
    tracking_rms: list = field(default_factory=list)  # (fill p_wid..t_switch [bar], slip [-]) per trial
    tracking_rms_fill_all: list = field(default_factory=list)  # fill 0..t_switch, pulse included [bar]
    last_trial: object = None
    final_state: dict = field(default_factory=dict)
    design_check: dict = field(default_factory=dict)


def _k_pwid(pw: float) -> int:
    """First sample of the fill's learned window (the end of the pulse, p_wid)."""
    return int(round(pw / TS_S))


def _fill_ref(pw: float, pl: float) -> np.ndarray:
    n = int(round(t_switch(pw) / TS_S))
    return np.array([pressure_reference(k * TS_S, pw, pl) for k in range(n)])


def _inverse(p_bar: np.ndarray) -> np.ndarray:
    return VALVE_THRESHOLD_A + np.asarray(p_bar) / VALVE_BAR_PER_A


def _block_record(recs: list):
    """One record for the high level from the last trials of a block (same parameters): each
    cue the median over the trials that observed it (NaN if none did)."""
    import dataclasses

    def med(name):
        v = [getattr(r, name) for r in recs if math.isfinite(getattr(r, name))]
        return float(np.median(v)) if v else math.nan

    names = ("t_drag_s", "t_contact_s", "s_switch", "s_dot_switch")
    return dataclasses.replace(recs[-1], **{n: med(n) for n in names})


def _fit(x: np.ndarray, n: int) -> np.ndarray:
    return x[:n] if x.size >= n else np.concatenate([x, np.zeros(n - x.size)])


@dataclass
class ILCCurrent:
    """One trial's feedforward from :class:`ILCLowLevel` (the references it was built for)."""

    params: dict
    r_f: np.ndarray  # fill pressure reference 0 .. t_switch [bar]
    r_s: np.ndarray  # slip reference t_switch .. t_switch + ΔT + 0.2 s [-]
    u_f: np.ndarray  # fill current as applied (clipped to FILL_I_MAX_A) [A]
    u_s: np.ndarray  # slip current as applied (clipped to (5.36)) [A]
    k_w: int  # first sample of the fill's learned window (p_wid)

    @property
    def n_f(self) -> int:
        return self.r_f.size

    @property
    def current_A(self) -> np.ndarray:
        return np.concatenate([self.u_f, self.u_s])

    @property
    def slip_phase_start_s(self) -> float:
        return self.n_f * TS_S


class ILCLowLevel:
    """The 2L-ILC's low level: (B.1) per phase, the learned corrections (u − the static inverse)
    kept between trials, aligned at p_wid (fill) and t_switch (slip). :meth:`current` gives a
    trial's feedforward for the high-level parameters, :meth:`learn` updates the corrections
    from that trial (the 1 ms task of the runtime, :mod:`rtctl.apps.clutch.ilc_runtime`, holds
    one; :func:`run_2l_ilc` another)."""

    def __init__(self, cfg: ILC2LConfig, start: dict | None = None):
        self.fill, self.slip = cfg.designs()
        self.du_fill = np.array(start["du_fill"]) if start else np.zeros(0)
        self.du_slip = np.array(start["du_slip"]) if start else np.zeros(0)
        self.n_s = int(round((SLIP_DT_S + SLIP_TAIL_S) / TS_S))

    def current(self, params: dict) -> ILCCurrent:
        pw, pl = params["p_wid[s]"], params["p_low[bar]"]
        r_f = _fill_ref(pw, pl)
        n_f, k_w = r_f.size, _k_pwid(pw)
        ref = BangBangSlip(params["s_init[1]"], params["s_dot_init[1/s]"], SLIP_DT_S)
        r_s = ref.slip(np.arange(self.n_s) * TS_S)
        self.du_fill, self.du_slip = _fit(self.du_fill, n_f - k_w), _fit(self.du_slip, self.n_s)
        u_f = _inverse(r_f)
        u_f[k_w:] += self.du_fill
        u_f = np.clip(u_f, 0.0, FILL_I_MAX_A)
        u_s = np.clip(_inverse(pl) + self.du_slip, 0.15, 0.25)
        return ILCCurrent(dict(params), r_f, r_s, u_f, u_s, k_w)

    def learn(self, cur: ILCCurrent, tr) -> tuple[float, float, float]:
        """(B.1) on trial ``tr`` (run with ``cur``); returns its tracking rms (fill p_wid..t_switch
        [bar], slip [-], fill 0..t_switch [bar])."""
        n_f, n_s, k_w = cur.n_f, self.n_s, cur.k_w
        p_meas = _fit(np.where(np.isfinite(tr.p_bar), tr.p_bar, 0.0), n_f)
        s_meas = tr.slip[n_f:n_f + n_s]
        s_meas = np.concatenate([s_meas, np.zeros(n_s - s_meas.size)])  # locked: slip 0 (measured ±1 count)
        s_meas = np.where(np.isfinite(s_meas), s_meas, 0.0)
        e_f, e_s = cur.r_f - p_meas, cur.r_s - s_meas
        rms = (float(np.sqrt(np.mean(e_f[k_w:] ** 2))), float(np.sqrt(np.mean(e_s ** 2))),
               float(np.sqrt(np.mean(e_f ** 2))))
        # (B.1) per phase, on the applied (clipped) inputs; the fill on its window p_wid .. t_switch
        self.du_fill = self.fill.update(cur.u_f[k_w:], e_f[k_w:]) - _inverse(cur.r_f[k_w:])
        self.du_slip = self.slip.update(cur.u_s, e_s) - _inverse(cur.params["p_low[bar]"])
        return rms

    def state(self) -> dict:
        return {"du_fill": self.du_fill.tolist(), "du_slip": self.du_slip.tolist()}


class ILCHighLevel:
    """The 2L-ILC's high level: the :class:`TwoLevelLearner` laws (with ``drag_bracket``) on the
    block record (:func:`_block_record`) every ``high_level_every`` trials. :meth:`observe`
    takes one trial's record (:func:`~rtctl.apps.clutch.learn.cues.trial_record`) and returns
    True when the parameters changed (the runtime's ``2l_ilc`` learner holds one)."""

    def __init__(self, cfg: ILC2LConfig, params: dict | None = None):
        self.cfg = cfg
        self.learner = TwoLevelLearner(dataclasses.replace(cfg.two_level, drag_bracket=cfg.drag_bracket))
        self.params = dict(params) if params else self.learner.initial()
        self.block: list = []
        self.trials = 0
        self.updates = 0

    def observe(self, rec) -> bool:
        self.block.append(rec)
        self.trials += 1
        if self.trials % int(self.cfg.high_level_every) == 0:
            self.params = self.learner.update(_block_record(self.block[-int(self.cfg.block_cues):])).params
            self.block = []
            self.updates += 1
            return True
        return False


def run_2l_ilc(cfg: ILC2LConfig, cond: Conditions, n_trials: int, *, start: dict | None = None) -> ILC2LRun:
    """``n_trials`` engagements of the 2L-ILC at ``cond``; ``start``: a previous run's
    ``final_state`` (hot start: high-level parameters and the learned low-level corrections)."""
    out = ILC2LRun(design_check=check_designs(cfg))
    low = ILCLowLevel(cfg, start)
    high = ILCHighLevel(cfg, start["params"] if start else None)
    for i in range(int(n_trials)):
        params = high.params
        cur = low.current(params)
        tr = run_trial(cur.current_A, cond, slip_phase_start_s=cur.slip_phase_start_s)
        out.params.append(dict(params))
        out.trials.append(tr.summary())
        out.last_trial = tr
        rf, rs, rf_all = low.learn(cur, tr)
        out.tracking_rms.append((rf, rs))
        out.tracking_rms_fill_all.append(rf_all)
        high.observe(trial_record(i, params, tr, t_switch(params["p_wid[s]"]), slope_anchor=cfg.slope_anchor))
    out.final_state = {"params": dict(high.params), **low.state()}
    return out
