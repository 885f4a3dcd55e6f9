"""Identification of the wet clutch (thesis section 5.7.3): experiments on the simulated plant,
the fill model (current → line pressure, 1 ms) and the slip model (current → normalised slip,
10 ms), and the files the controllers load.

Fill model. Around the filled, open-clutch operating point (chamber filled, piston floating on
its return spring short of the plates, no torque) a random-phase multisine in the current is
applied for several periods. The steady-state periods are averaged and the lines the
multisine does not excite are removed (the noise there is all that is on them). Then:

* **ARX least squares** (time domain, ``numpy.linalg.lstsq``) with the structure of (5.33):
  na = 3, nb = 1, nk = 2 — the model the controllers use;
* Levy's frequency-domain least squares on the FRF: by Parseval the same criterion on this
  data, so it must agree to rounding (a check of the two implementations);
* an **output-error** FRF fit (Levenberg–Marquardt), a different criterion: the cross-check of
  the estimate (equation error weights the fit by |A|²).

Each is compared with the thesis's (5.33) — poles and DC gain, relative errors — which is the
calibration check of the plant.

Slip model. Engagements with an open-loop fill (the pressure reference (5.22) turned into a
current through the valve's static gain) and, once the slip has started to fall, a multisine
current around a random level inside (5.36)'s 0.15–0.25 A, sampled at 10 ms until lock-up.
A polynomial NARX (:mod:`rtctl.control.ident.poly_narx`) is initialised by a linear ARX fit and
fitted by Levenberg–Marquardt on the simulation error of the training engagements; its fit is
reported on **held-out** engagements (different seeds) as NRMSE and VAF of the free-run
simulation.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plants.clutch import I_CMD, P, RESET, W_IN, W_OUT, ClutchParams, WetClutch
from rtctl.config import parse_section, read_toml
from rtctl.control.ident import sysid
from rtctl.control.models.iomodel import IOModel
from rtctl.control.ident.poly_narx import PolyNARX, Record, fit_poly_narx, simulate_record
from rtctl.errors import ConfigError, ModelError

#: The thesis's identified fill model (5.33), bar per A at 1 ms.
THESIS_FILL_MODEL = IOModel(A=[1.0, -2.736, 2.515, -0.7764], B=[0.0, 0.234], delay=1, Ts_s=1e-3, u_unit="A", y_unit="bar")

#: (5.36): the slip model's current range.
SLIP_U_MIN_A, SLIP_U_MAX_A = 0.15, 0.25


# ================================================================================ fill ======
@dataclass(frozen=True)
class FillExperiment:
    """Multisine around the filled, open-clutch operating point."""

    p_op_bar: float = 2.25  # line pressure of the operating point: piston floating (1.5..3.0 bar)
    rms_A: float = 0.005  # multisine rms (line pressure ±~1.3 bar peaks, chamber stays 2.1..2.4 bar)
    period_samples: int = 2048  # 2.048 s at 1 ms
    n_periods: int = 21  # the first is discarded (transient)
    f_min_Hz: float = 0.5
    f_max_Hz: float = 100.0  # well past the 16 and 27 Hz poles of (5.33)
    settle_s: float = 3.0  # hold the operating point first (chamber time constant ~0.3 s)
    seed: int = 1
    Ts_s: float = 1e-3

    def __post_init__(self):
        if not (0 < self.rms_A < 0.05 and self.period_samples >= 64 and self.n_periods >= 2 and self.settle_s >= 0):
            raise ModelError("FillExperiment: need 0 < rms_A < 0.05, period_samples >= 64, n_periods >= 2, settle_s >= 0")


@dataclass(frozen=True)
class FillIdentification:
    experiment: FillExperiment
    i_op_A: float
    arx: sysid.ARXFit
    levy: IOModel
    oe: IOModel
    bins: np.ndarray
    frf: np.ndarray
    noise_std_bar: float
    chamber_range_bar: tuple[float, float]
    vs_thesis: dict  # estimator -> ModelComparison against (5.33)
    arx_vs_levy_max_coef_diff: float
    arx_vs_oe: sysid.ModelComparison
    frf_rel_err_arx: float  # rms |G − G_arx| / rms |G| over the excited band

    @property
    def model(self) -> IOModel:
        return self.arx.model


def fill_operating_current(params: ClutchParams, p_op_bar: float) -> float:
    """Current whose static valve pressure is p_op_bar: i_0 + p/(G·scale)."""
    return params.valve_threshold_A + p_op_bar / (params.valve_gain_bar_per_A * params.valve_gain_scale)


def run_fill_experiment(params: ClutchParams, exp: FillExperiment = FillExperiment()):
    """Simulate the fill experiment: returns (i_op, u, y, p_chamber) with y[k] measured at sample k."""
    plant = WetClutch(params)
    i_op = fill_operating_current(params, exp.p_op_bar)
    hold = {I_CMD: i_op, RESET: 0.0}
    for _ in range(int(round(exp.settle_s / exp.Ts_s))):
        plant.step(exp.Ts_s, hold)
    bins = sysid.excited_bins(exp.period_samples, exp.Ts_s, exp.f_min_Hz, exp.f_max_Hz)
    u = i_op + sysid.multisine(exp.period_samples, bins, exp.rms_A, n_periods=exp.n_periods, seed=exp.seed)
    y = np.empty_like(u)
    pc = np.empty_like(u)
    y_now = plant.output()[P]
    for k in range(u.size):
        y[k] = y_now  # measured at t_k, before u[k] acts
        out = plant.step(exp.Ts_s, {I_CMD: float(u[k]), RESET: 0.0})
        y_now = out[P]
        pc[k] = plant.truth()["p_chamber_bar"]
    return i_op, u, y, pc, bins


def identify_fill(params: ClutchParams = ClutchParams(), exp: FillExperiment = FillExperiment()) -> FillIdentification:
    """Run the fill experiment and fit ARX / Levy / output-error models (module docstring)."""
    i_op, u, y, pc, bins = run_fill_experiment(params, exp)
    N = exp.period_samples
    ua, _ = sysid.period_average(u, N, 1)
    ya, noise = sysid.period_average(y, N, 1)
    yc = sysid.clean_periodic(ya, bins)
    arx = sysid.arx_fit(ua - ua.mean(), yc - yc.mean(), 3, 1, 2, Ts_s=exp.Ts_s, periodic=True, u_unit="A", y_unit="bar")
    G = sysid.frf_periodic(ua, ya, bins)
    w = 2.0 * np.pi * bins / N
    levy = sysid.levy_fit(G, w, 3, 1, 2, Ts_s=exp.Ts_s, u_unit="A", y_unit="bar")
    oe = sysid.oe_frf_fit(G, w, 3, 1, 2, Ts_s=exp.Ts_s, init=levy, u_unit="A", y_unit="bar")
    coef = lambda m: np.r_[m.A, m.Bd[2:3]]  # noqa: E731
    G_arx = sysid.model_frf(arx.model, w)
    return FillIdentification(
        experiment=exp, i_op_A=i_op, arx=arx, levy=levy, oe=oe, bins=bins, frf=G, noise_std_bar=noise,
        chamber_range_bar=(float(pc[N:].min()), float(pc[N:].max())),
        vs_thesis={name: sysid.compare_models(m, THESIS_FILL_MODEL) for name, m in (("arx", arx.model), ("levy", levy), ("oe", oe))},
        arx_vs_levy_max_coef_diff=float(np.max(np.abs(coef(arx.model) - coef(levy)))),
        arx_vs_oe=sysid.compare_models(arx.model, oe),
        frf_rel_err_arx=float(np.sqrt(np.mean(np.abs(G - G_arx) ** 2)) / np.sqrt(np.mean(np.abs(G) ** 2))),
    )


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_tables(tables: dict[str, dict]) -> str:
    out = []
    for name, table in tables.items():
        out.append(f"[{name}]")
        out.extend(f"{k} = {_toml_value(v)}" for k, v in table.items())
        out.append("")
    return "\n".join(out)


def fill_model_document(ident: FillIdentification, params: ClutchParams, provenance: dict) -> str:
    """The TOML text of specs/clutch_fill_model.toml: [model] is an IOModelConfig table."""
    m = ident.model
    cmp = ident.vs_thesis
    flat = lambda z: [float(x) for c in z for x in (np.real(c), np.imag(c))]  # noqa: E731
    tables = {
        "model": {"A": [float(x) for x in m.A], "B": [float(x) for x in m.B], "delay": int(m.delay), "Ts_s": float(m.Ts_s)},
        "units": {"u": "A", "y": "bar", "operating_point_current_A": ident.i_op_A,
                  "operating_point_pressure_bar": ident.experiment.p_op_bar,
                  "note": "incremental model around the operating point; y - y_op = B/A (u - u_op)"},
        "identification": {
            "method": "ARX least squares (numpy.linalg.lstsq) na=3 nb=1 nk=2 on the averaged steady-state periods "
                      "of a random-phase multisine, non-excited DFT lines removed",
            "excitation_rms_A": ident.experiment.rms_A, "period_samples": ident.experiment.period_samples,
            "n_periods": ident.experiment.n_periods, "band_Hz": [ident.experiment.f_min_Hz, ident.experiment.f_max_Hz],
            "seed": ident.experiment.seed, "sensor_noise_std_bar": ident.noise_std_bar,
            "chamber_pressure_range_bar": list(ident.chamber_range_bar),
            "frf_rel_err": ident.frf_rel_err_arx,
            "levy_max_coef_diff": ident.arx_vs_levy_max_coef_diff,
            "oe_A": [float(x) for x in ident.oe.A], "oe_B": [float(x) for x in ident.oe.B],
            "arx_vs_oe_pole_rel_err_z": [float(x) for x in ident.arx_vs_oe.pole_rel_err_z],
            "arx_vs_oe_dc_gain_rel_err": ident.arx_vs_oe.dc_gain_rel_err,
        },
        "calibration": {
            "thesis_model": "(5.33) 0.234 q^-2 / (1 - 2.736 q^-1 + 2.515 q^-2 - 0.7764 q^-3)",
            "thesis_poles_z_re_im": flat(cmp["arx"].ref_poles), "poles_z_re_im": flat(cmp["arx"].poles),
            "pole_rel_err_z": [float(x) for x in cmp["arx"].pole_rel_err_z],
            "thesis_poles_s_re_im": flat(cmp["arx"].ref_s_poles), "poles_s_re_im": flat(cmp["arx"].s_poles),
            "pole_rel_err_s": [float(x) for x in cmp["arx"].pole_rel_err_s],
            "thesis_dc_gain_bar_per_A": cmp["arx"].ref_dc_gain, "dc_gain_bar_per_A": cmp["arx"].dc_gain,
            "dc_gain_rel_err": cmp["arx"].dc_gain_rel_err,
            "oe_pole_rel_err_z": [float(x) for x in cmp["oe"].pole_rel_err_z],
            "oe_dc_gain_rel_err": cmp["oe"].dc_gain_rel_err,
        },
        "plant": {k: v for k, v in dataclasses.asdict(params).items()},
        "provenance": provenance,
    }
    head = ("# Wet-clutch fill model identified from the simulated plant (rtctl identify fill).\n"
            "# [model] is an input-output model table (A, B, delay, Ts_s) as in the controller specs.\n")
    return head + _toml_tables(tables)


def load_fill_model(path: str | Path) -> IOModel:
    """The identified fill model from a file written by :func:`fill_model_document`."""
    from rtctl.control.models.iomodel import IOModelConfig

    data, file = read_toml(path, "fill model")
    if "model" not in data:
        raise ConfigError("missing [model] table", file=file, key="model")
    units = data.get("units", {})
    cfg = parse_section(IOModelConfig, data["model"], file=file, key="model")
    return cfg.build(str(units.get("u", "A")), str(units.get("y", "bar")))


# ================================================================================ slip ======
@dataclass(frozen=True)
class SlipExperiment:
    """Engagements with an open-loop fill and a multisine current in the slip phase."""

    n_train: int = 60
    n_valid: int = 12
    seed: int = 7
    Ts_s: float = 0.01  # slip model sampling time (thesis: 10 ms)
    p_wid_s: tuple[float, float] = (0.06, 0.10)  # fill: 12 bar duration, drawn per engagement
    p_low_bar: tuple[float, float] = (3.5, 8.0)  # fill: end pressure, drawn per engagement
    base_A: tuple[float, float] = (0.15, 0.23)  # slip phase: random levels of the current ..
    base_hold_samples: tuple[int, int] = (5, 30)  # .. each held 50..300 ms (abrupt moves, as NEPSAC tries)
    rms_A: float = 0.012  # slip phase: multisine rms on top, clipped to (5.36)
    period_samples: int = 256  # multisine period at 10 ms (2.56 s)
    f_min_Hz: float = 0.4
    f_max_Hz: float = 15.0
    slip_start: float = 0.995  # excitation starts once the measured slip falls below this (contact)
    slip_end: float = 0.02  # record ends below this (lock-up follows)
    max_slip_s: float = 3.0
    n_y: int = 2
    n_u: int = 3
    degree: int = 3
    terms: str = "slip_dependent"  # or "full" (rtctl.control.ident.poly_narx)

    def __post_init__(self):
        if self.n_train < 1 or self.n_valid < 1:
            raise ModelError("SlipExperiment: need at least one training and one validation engagement")
        if not (SLIP_U_MIN_A <= self.base_A[0] <= self.base_A[1] <= SLIP_U_MAX_A):
            raise ModelError(f"SlipExperiment: base_A must lie in [{SLIP_U_MIN_A}, {SLIP_U_MAX_A}]")
        if not 1 <= self.base_hold_samples[0] <= self.base_hold_samples[1]:
            raise ModelError("SlipExperiment: base_hold_samples must be 1 <= min <= max")


def fill_reference_bar(t: float, p_wid: float, p_low: float) -> float:
    """The pressure reference (5.22): 12 bar, cosine dip to 2.5 bar, cosine rise to p_low."""
    if t <= p_wid:
        return 12.0
    if t <= p_wid + 0.05:
        return 12.0 - 9.5 * (0.5 - 0.5 * math.cos((t - p_wid) / 0.05 * math.pi))
    if t <= p_wid + 0.1:
        return 2.5 + (p_low - 2.5) * (0.5 - 0.5 * math.cos((t - 0.05 - p_wid) / 0.05 * math.pi))
    return p_low


def run_slip_engagement(plant: WetClutch, *, p_wid: float, p_low: float, u_slip: np.ndarray, exp: SlipExperiment,
                        name: str = "") -> Record:
    """One engagement from the reset state: open-loop fill, then ``u_slip`` at 10 ms.

    Returns the slip-phase record: y[k] = (w_in − w_out)/w_in measured at t_k, u[k] held over
    [t_k, t_k + Ts). Lock-up ends it (slip below ``slip_end``).
    """
    p = plant.params
    dt = plant.dt_s
    plant.step(dt, {I_CMD: 0.0, RESET: 1.0})
    t = dt
    i_of = lambda pb: fill_operating_current(p, pb)  # noqa: E731
    out = plant.output()
    # fill up to t_switch = p_wid + 0.1 s, then hold p_low until the slip has started to fall
    while True:
        s = _slip(out)
        if t >= p_wid + 0.1 and s < exp.slip_start:
            break
        if t > p_wid + 1.0:
            raise ModelError(f"engagement {name}: no contact within 1 s after the pressure dip (p_low = {p_low} bar)")
        out = plant.step(dt, {I_CMD: i_of(fill_reference_bar(t, p_wid, p_low)), RESET: 0.0})
        t += dt
    n_sub = int(round(exp.Ts_s / dt))
    us, ys = [], []
    for k in range(int(exp.max_slip_s / exp.Ts_s)):
        s = _slip(out)
        ys.append(s)
        if s < exp.slip_end or k >= u_slip.size:
            us.append(us[-1] if us else float(u_slip[0]))
            break
        us.append(float(u_slip[k]))
        for _ in range(n_sub):
            out = plant.step(dt, {I_CMD: float(u_slip[k]), RESET: 0.0})
    return Record(u=np.array(us), y=np.array(ys), name=name)


def _slip(out: dict) -> float:
    w_in = out[W_IN]
    return (w_in - out[W_OUT]) / w_in if w_in > 1.0 else 1.0


def slip_records(params: ClutchParams, exp: SlipExperiment, n: int, seed: int, prefix: str) -> list[Record]:
    """``n`` engagements with inputs drawn from ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    plant = WetClutch(params)
    bins = sysid.excited_bins(exp.period_samples, exp.Ts_s, exp.f_min_Hz, exp.f_max_Hz)
    n_max = int(exp.max_slip_s / exp.Ts_s) + 1
    recs = []
    for e in range(n):
        p_wid = float(rng.uniform(*exp.p_wid_s))
        p_low = float(rng.uniform(*exp.p_low_bar))
        base = np.empty(n_max)
        k = 0
        while k < n_max:
            L = int(rng.integers(exp.base_hold_samples[0], exp.base_hold_samples[1] + 1))
            base[k : k + L] = rng.uniform(*exp.base_A)
            k += L
        ms = sysid.multisine(exp.period_samples, bins, exp.rms_A, n_periods=n_max // exp.period_samples + 1,
                             seed=int(rng.integers(2**31)))[:n_max]
        u = np.clip(base + ms, SLIP_U_MIN_A, SLIP_U_MAX_A)
        recs.append(run_slip_engagement(plant, p_wid=p_wid, p_low=p_low, u_slip=u, exp=exp, name=f"{prefix}{e}"))
    return recs


@dataclass(frozen=True)
class SlipIdentification:
    experiment: SlipExperiment
    model: PolyNARX
    linear: PolyNARX
    train_nrmse_linear: float
    train_nrmse: float
    valid_nrmse: float
    valid_vaf_pct: float
    valid_nrmse_linear: float
    valid_vaf_linear_pct: float
    valid_per_record_nrmse: list
    valid_5step_rmse: float
    valid_5step_rmse_linear: float
    n_train_samples: int
    n_valid_samples: int
    lm_status: int
    lm_message: str
    lm_nfev: int
    bibo: dict = field(default_factory=dict)
    bibo_outside: dict = field(default_factory=dict)  # the same check with currents 0.10..0.30 A


def _held_out(model: PolyNARX, recs: list[Record]) -> tuple[float, float, list]:
    ys, yh, per = [], [], []
    k0 = max(model.n_y, model.n_u) - 1
    for r in recs:
        y = r.y[k0 + 1 :]
        p = simulate_record(model, r)
        ys.append(y)
        yh.append(p)
        per.append(sysid.nrmse(y, p) if y.size > 2 else math.nan)
    y, p = np.concatenate(ys), np.concatenate(yh)
    return sysid.nrmse(y, p), sysid.vaf(y, p), per


def k_step_rmse(model: PolyNARX, recs: list[Record], k: int = 5) -> float:
    """RMS error of k-step-ahead predictions (from every measured state of every record)."""
    k0 = max(model.n_y, model.n_u) - 1
    errs = []
    for r in recs:
        for s in range(k0, r.y.size - k):
            y_init = r.y[s - np.arange(model.n_y)]
            up = r.u[s - 1 - np.arange(model.n_u - 1)]
            errs.append(model.simulate(y_init, up, r.u[s : s + k])[-1] - r.y[s + k])
    return float(np.sqrt(np.mean(np.square(errs)))) if errs else math.nan


def bibo_check(model: PolyNARX, starts: list[Record], *, n_cases: int = 200, n_steps: int = 300, seed: int = 0,
               y_tol: float = 0.05, u_range_A: tuple[float, float] = (SLIP_U_MIN_A, SLIP_U_MAX_A)) -> dict:
    """Free runs with random piecewise-constant currents inside (5.36) (levels held 10..150 ms,
    jumps across the whole range ``u_range_A``) from slip-phase start states measured on the plant
    (the first lags of the ``starts`` records).

    The physical slip phase ends when the slip reaches 0 (lock-up), so a run is judged on the
    part where the model's slip is still >= 0: it is *bounded* there if it stays finite and
    <= 1 + y_tol. What the model does after its slip passes zero (outside the data: the plant
    is locked there) is reported separately — the runs that stay finite and inside [−1, 2] for
    the rest of the ``n_steps``.
    """
    rng = np.random.default_rng(seed)
    k0 = max(model.n_y, model.n_u) - 1
    bounded_phys, bounded_after, crossed, max_phys = 0, 0, 0, 0.0
    steps_to_zero = []
    with np.errstate(all="ignore"):
        for c in range(n_cases):
            r = starts[c % len(starts)]
            y_init = r.y[k0 - np.arange(model.n_y)]
            up = r.u[k0 - 1 - np.arange(model.n_u - 1)]
            U = np.empty(n_steps)
            k = 0
            while k < n_steps:
                L = int(rng.integers(1, 16))
                U[k : k + L] = rng.uniform(*u_range_A)
                k += L
            y = model.simulate(y_init, up, U)
            neg = np.flatnonzero(~(y >= 0))  # first negative (or non-finite) value
            end = int(neg[0]) if neg.size else y.size
            phys = y[:end]
            if np.all(np.isfinite(phys)) and np.all(phys <= 1 + y_tol) and (end == y.size or np.isfinite(y[end])):
                bounded_phys += 1
            if phys.size:
                max_phys = max(max_phys, float(np.max(np.abs(phys))))
            if neg.size:
                crossed += 1
                steps_to_zero.append(end)
                rest = y[end:]
                if np.all(np.isfinite(rest)) and np.all((rest >= -1) & (rest <= 2)):
                    bounded_after += 1
    return {
        "cases": n_cases, "steps": n_steps, "u_range_A": list(u_range_A), "y_tol": y_tol,
        "start_states": "measured slip-phase starts of the held-out engagements",
        "bounded_while_slip_ge_0": bounded_phys, "max_abs_y_while_slip_ge_0": max_phys,
        "reached_zero": crossed, "median_steps_to_zero": float(np.median(steps_to_zero)) if steps_to_zero else None,
        "bounded_in_minus1_2_after_zero": bounded_after,
    }


def identify_slip(params: ClutchParams = ClutchParams(), exp: SlipExperiment = SlipExperiment(), progress=None) -> SlipIdentification:
    """Training/held-out engagements, linear ARX init, LM polynomial NARX, held-out fit."""
    say = progress or (lambda msg: None)
    say(f"simulating {exp.n_train} training engagements")
    train = slip_records(params, exp, exp.n_train, exp.seed, "train")
    say(f"simulating {exp.n_valid} held-out engagements")
    valid = slip_records(params, exp, exp.n_valid, exp.seed + 1000, "valid")
    uc = 0.5 * (SLIP_U_MIN_A + SLIP_U_MAX_A)
    us = 0.5 * (SLIP_U_MAX_A - SLIP_U_MIN_A)
    say("fitting: linear ARX, then polynomial NARX by Levenberg-Marquardt")
    model, rep = fit_poly_narx(train, n_y=exp.n_y, n_u=exp.n_u, degree=exp.degree, Ts_s=exp.Ts_s, u_center=uc, u_scale=us,
                               u_unit="A", y_unit="1", terms=exp.terms)
    E_lin = model.exponents[: 1 + exp.n_y + exp.n_u]
    linear = PolyNARX(n_y=exp.n_y, n_u=exp.n_u, Ts_s=exp.Ts_s, u_center=uc, u_scale=us, exponents=E_lin,
                      theta=rep.theta_linear, u_unit="A", y_unit="1")
    v_nrmse, v_vaf, per = _held_out(model, valid)
    l_nrmse, l_vaf, _ = _held_out(linear, valid)
    k0 = max(exp.n_y, exp.n_u) - 1
    say("BIBO check inside (5.36)")
    return SlipIdentification(
        experiment=exp, model=model, linear=linear, train_nrmse_linear=rep.train_nrmse_linear, train_nrmse=rep.train_nrmse,
        valid_nrmse=v_nrmse, valid_vaf_pct=v_vaf, valid_nrmse_linear=l_nrmse, valid_vaf_linear_pct=l_vaf,
        valid_per_record_nrmse=per, valid_5step_rmse=k_step_rmse(model, valid), valid_5step_rmse_linear=k_step_rmse(linear, valid),
        n_train_samples=int(sum(r.y.size - k0 - 1 for r in train)),
        n_valid_samples=int(sum(r.y.size - k0 - 1 for r in valid)), lm_status=rep.lm_status, lm_message=rep.lm_message,
        lm_nfev=rep.lm_nfev, bibo=bibo_check(model, valid),
        bibo_outside=bibo_check(model, valid, u_range_A=(0.10, 0.30)),
    )


def slip_model_with_meta(ident: SlipIdentification, params: ClutchParams, provenance: dict) -> PolyNARX:
    """The identified model with validity range, fit figures and provenance in ``meta``."""
    exp = ident.experiment
    meta = {
        "description": "normalised slip s = (w_in - w_out)/w_in from valve current, wet clutch slip phase (rtctl identify slip)",
        "valid": {"u_min_A": SLIP_U_MIN_A, "u_max_A": SLIP_U_MAX_A, "y_min": 0.0, "y_max": 1.0,
                  "note": "fitted on slip-phase data with the current inside (5.36) and slip in (0.02, 1); "
                          "outside that range the polynomial is not trusted: bounded inside (5.36) (bibo), "
                          "not outside it (bibo_outside_5_36); below ~0.14 A (no contact force) it extrapolates "
                          "linearly and predicts a rising slip"},
        "fit": {"held_out_nrmse": ident.valid_nrmse, "held_out_vaf_pct": ident.valid_vaf_pct,
                "held_out_nrmse_linear_arx": ident.valid_nrmse_linear, "held_out_vaf_linear_arx_pct": ident.valid_vaf_linear_pct,
                "held_out_5step_rmse": ident.valid_5step_rmse, "held_out_5step_rmse_linear_arx": ident.valid_5step_rmse_linear,
                "train_nrmse": ident.train_nrmse, "train_nrmse_linear_arx": ident.train_nrmse_linear,
                "held_out_per_engagement_nrmse": [float(x) for x in ident.valid_per_record_nrmse],
                "n_train_samples": ident.n_train_samples, "n_valid_samples": ident.n_valid_samples,
                "lm": {"status": ident.lm_status, "message": ident.lm_message, "nfev": ident.lm_nfev},
                "metric": "free-run simulation from the measured initial lags of each held-out engagement"},
        "bibo": ident.bibo,
        "bibo_outside_5_36": ident.bibo_outside,
        "linear_arx_theta": [float(x) for x in ident.linear.theta],
        "experiment": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(exp).items()},
        "plant": dataclasses.asdict(params),
        "provenance": provenance,
    }
    return dataclasses.replace(ident.model, meta=meta)


def load_slip_model(path: str | Path) -> PolyNARX:
    """The identified slip model (:meth:`PolyNARX.nepsac_model` gives the NEPSAC model)."""
    return PolyNARX.from_json(path)
