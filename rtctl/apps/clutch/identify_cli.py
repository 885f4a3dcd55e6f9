"""``rtctl identify ...``: identification of the wet clutch from the simulated plant.

    rtctl identify fill [-o specs/clutch_fill_model.toml]     ARX fill model (1 ms) + calibration
    rtctl identify slip [-o specs/clutch_slip_model.json]     polynomial NARX slip model (10 ms)
    rtctl identify calibration [--json]                        (5.33) vs the simulated ARX fit

Plant parameters are set with ``--param KEY=VALUE`` (the keys of the "wet_clutch" plant).
The files carry their provenance (command, code version, plant parameters, experiment, fit).
"""

from __future__ import annotations

import datetime
import json
import platform
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[3]


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("identify", help="identify the wet clutch's fill and slip models from the simulated plant")
    sub = p.add_subparsers(dest="what", required=True, parser_class=type(p))

    s = sub.add_parser("fill", help="ARX current->pressure model at 1 ms around the filled, open-clutch point")
    s.add_argument("-o", "--output", default="specs/clutch_fill_model.toml")
    s.add_argument("--seed", type=int, default=1, help="multisine phases")
    s.add_argument("--periods", type=int, default=21, help="multisine periods (the first is discarded)")
    s.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="plant parameter (repeatable)")
    s.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    s.set_defaults(fn=_cmd_fill)

    s = sub.add_parser("slip", help="polynomial NARX current->slip model at 10 ms, fitted by Levenberg-Marquardt")
    s.add_argument("-o", "--output", default="specs/clutch_slip_model.json")
    s.add_argument("--seed", type=int, default=7, help="training engagements (held-out: seed + 1000)")
    s.add_argument("--n-train", type=int, default=60)
    s.add_argument("--n-valid", type=int, default=12)
    s.add_argument("--terms", choices=["slip_dependent", "full"], default="slip_dependent")
    s.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="plant parameter (repeatable)")
    s.add_argument("--json", action="store_true")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(fn=_cmd_slip)

    s = sub.add_parser("calibration", help="thesis (5.33) vs the ARX fit of the simulated plant: poles, DC gain")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--param", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=_cmd_calibration)


def _params(items: list[str]):
    from plants.registry import PLANT_TYPES
    from rtctl.errors import ConfigError

    raw = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(f"--param expects KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            val = int(v)
        except ValueError:
            try:
                val = float(v)
            except ValueError:
                raise ConfigError(f"--param {k}: expected a number, got {v!r}") from None
        raw[k.strip()] = val
    plant = PLANT_TYPES["wet_clutch"].build(raw, "wet_clutch")
    return plant.params


def provenance(argv: list[str] | None = None) -> dict:
    """Command, code version (git commit, dirty flag), library versions, time of writing."""
    import numpy
    import scipy

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "HEAD")
    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    return {
        "command": "rtctl " + " ".join(sys.argv[1:] if argv is None else argv),
        "git_commit": commit or "unknown", "git_dirty": dirty,
        "python": platform.python_version(), "numpy": numpy.__version__, "scipy": scipy.__version__,
        "generated_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def _fmt_poles(c) -> list[str]:
    rows = []
    for p, r, e, s, sr, es in zip(c.poles, c.ref_poles, c.pole_rel_err_z, c.s_poles, c.ref_s_poles, c.pole_rel_err_s):
        rows.append(f"  z {r.real:+.5f}{r.imag:+.5f}j (5.33)  {p.real:+.5f}{p.imag:+.5f}j (sim)  err {100 * e:5.2f} %"
                    f"   | s {sr.real:+8.2f}{sr.imag:+8.2f}j  {s.real:+8.2f}{s.imag:+8.2f}j rad/s  err {100 * es:5.2f} %")
    return rows


def _calibration_text(ident) -> str:
    lines = []
    for name, label in (("arx", "ARX least squares (the model)"), ("oe", "output-error FRF fit (cross-check)")):
        c = ident.vs_thesis[name]
        lines.append(f"{label}: A = {[round(float(x), 5) for x in (ident.arx.model if name == 'arx' else ident.oe).A]}, "
                     f"B = {[round(float(x), 5) for x in (ident.arx.model if name == 'arx' else ident.oe).Bd]}")
        lines.extend(_fmt_poles(c))
        lines.append(f"  DC gain {c.ref_dc_gain:.3f} (5.33)  {c.dc_gain:.3f} (sim) bar/A  err {100 * c.dc_gain_rel_err:.2f} %")
    lines.append(f"Levy FRF fit = ARX on this data (Parseval): max coefficient difference {ident.arx_vs_levy_max_coef_diff:.2e}")
    lines.append(f"FRF vs ARX model: rms relative error {100 * ident.frf_rel_err_arx:.2f} % over "
                 f"{ident.experiment.f_min_Hz}..{ident.experiment.f_max_Hz} Hz; sensor noise {ident.noise_std_bar:.4f} bar; "
                 f"chamber {ident.chamber_range_bar[0]:.3f}..{ident.chamber_range_bar[1]:.3f} bar (piston floating, no contact)")
    ok = max(ident.vs_thesis["arx"].max_pole_rel_err_z, ident.vs_thesis["arx"].dc_gain_rel_err) <= 0.10
    lines.append(f"calibration (poles and DC gain within 10 % of (5.33)): {'PASS' if ok else 'FAIL'}")
    return "\n".join(lines)


def _fill(args):
    from rtctl.apps.clutch.identification import FillExperiment, identify_fill

    params = _params(args.param)
    exp = FillExperiment(seed=args.seed, n_periods=args.periods)
    return params, identify_fill(params, exp)


def _cmd_fill(args) -> int:
    from rtctl.apps.clutch.identification import fill_model_document

    params, ident = _fill(args)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(fill_model_document(ident, params, provenance()))
    if args.json:
        print(json.dumps(_fill_json(ident)))
    else:
        print(_calibration_text(ident))
        print(f"fill model written to {out}")
    return 0


def _fill_json(ident) -> dict:
    return {
        "A": [float(x) for x in ident.arx.model.A], "B": [float(x) for x in ident.arx.model.B], "delay": ident.arx.model.delay,
        "vs_thesis": ident.vs_thesis["arx"].as_dict(), "oe_vs_thesis": ident.vs_thesis["oe"].as_dict(),
        "levy_max_coef_diff": ident.arx_vs_levy_max_coef_diff, "frf_rel_err": ident.frf_rel_err_arx,
        "noise_std_bar": ident.noise_std_bar,
    }


def _cmd_calibration(args) -> int:
    args.periods = 21
    _, ident = _fill(args)
    print(json.dumps(_fill_json(ident)) if args.json else _calibration_text(ident))
    return 0


def _cmd_slip(args) -> int:
    from rtctl.apps.clutch.identification import SlipExperiment, identify_slip, slip_model_with_meta

    params = _params(args.param)
    exp = SlipExperiment(n_train=args.n_train, n_valid=args.n_valid, seed=args.seed, terms=args.terms)
    say = (lambda m: None) if (args.quiet or args.json) else (lambda m: print(f"  .. {m}", file=sys.stderr, flush=True))
    ident = identify_slip(params, exp, progress=say)
    model = slip_model_with_meta(ident, params, provenance())
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.to_json(out)
    fit = model.meta["fit"]
    if args.json:
        print(json.dumps({"fit": fit, "bibo": model.meta["bibo"], "n_terms": model.n_terms}))
    else:
        b = model.meta["bibo"]
        print(f"polynomial NARX ({args.terms}, n_y = {exp.n_y}, n_u = {exp.n_u}, degree {exp.degree}, {model.n_terms} terms), "
              f"Ts = {exp.Ts_s * 1e3:.0f} ms, LM: {fit['lm']['message']} ({fit['lm']['nfev']} evaluations)")
        print(f"held-out ({exp.n_valid} engagements, {fit['n_valid_samples']} samples, free-run): "
              f"NRMSE {fit['held_out_nrmse']:.4f}, VAF {fit['held_out_vaf_pct']:.3f} %   "
              f"[linear ARX init: NRMSE {fit['held_out_nrmse_linear_arx']:.4f}, VAF {fit['held_out_vaf_linear_arx_pct']:.3f} %]")
        print(f"held-out 5-step-ahead (NEPSAC's N2 = 5, 50 ms) prediction RMSE: {fit['held_out_5step_rmse']:.4f} slip "
              f"[linear {fit['held_out_5step_rmse_linear_arx']:.4f}]")
        print(f"training ({exp.n_train} engagements, {fit['n_train_samples']} samples): NRMSE {fit['train_nrmse']:.4f} "
              f"[linear {fit['train_nrmse_linear_arx']:.4f}]")
        print(f"boundedness inside (5.36): {b['bounded_while_slip_ge_0']}/{b['cases']} random runs bounded until the slip "
              f"reaches 0; after that {b['bounded_in_minus1_2_after_zero']}/{b['reached_zero']} stay in [-1, 2]")
        bo = model.meta["bibo_outside_5_36"]
        print(f"outside (5.36), currents {bo['u_range_A'][0]}..{bo['u_range_A'][1]} A: {bo['bounded_while_slip_ge_0']}/{bo['cases']} "
              f"bounded until zero slip (the model is valid inside (5.36) only)")
        print(f"slip model written to {out}")
    return 0
