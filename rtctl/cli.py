"""The ``rtctl`` command line.

    rtctl validate FILE                 check a scenario (exit 2 with the culprit named)
    rtctl run [FILE]                    run a scenario (default: the CAN rig, rtctl/scenarios/rig.toml)
    rtctl replay RUN.mcap               show a recording in rerun (--rerun | --rerun-save FILE)
    rtctl report RUN_DIR                timing/jitter table + plots (--html, --json, --baseline cyclictest)
    rtctl reproduce CASE [--json]       reproduce a thesis result
    rtctl compile SPEC -o TABLE [--emit python|c]   explicit PWA table + certificate (+ generated code)
    rtctl emit TABLE --emit python|c    generated code for a table; --check FILE verifies one
    rtctl certify SPEC                  print a certificate and write its plots
    rtctl bench NAME                    run a benchmark tool (wakeup, preemption, ...)

Errors in the user's input print one line ``rtctl: error: ...`` and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from rtctl.errors import ConfigError, RtctlError

EXIT_USAGE = 2

# Modules that add subcommands: each has ``add_commands(subparsers)``, which registers its
# parsers with ``set_defaults(fn=...)``; ``fn(args) -> int`` is called like the ones below.
# Keep the imports inside those modules' command functions light (``rtctl --help`` loads them).
# Applications add theirs through their registry (rtctl/registry.py).
COMMAND_MODULES: tuple[str, ...] = (
    "rtctl.rig.bus_cli",
    "rtctl.certify.emit_cli",
    "rtctl.campaign.cli",
    "rtctl.viz.cli",
)


def _cmd_validate(args) -> int:
    from rtctl.rig.scenario import load_scenario

    scen = load_scenario(args.file)
    n_groups = len({scen.period_ticks(t.period_ms) for t in scen.tasks} | {scen.period_ticks(p.period_ms) for p in scen.plants})
    print(f"{args.file}: ok — scenario '{scen.scenario.name}', {len(scen.plants)} plant(s), "
          f"{len(scen.tasks)} task(s) in {n_groups} rate group(s), {scen.scenario.duration_s} s on the {scen.scenario.clock} clock")
    return 0


def _cmd_run(args) -> int:
    from rtctl.rig.run import run_scenario
    from rtctl.rig.scenario import default_run_path, load_scenario

    from rtctl.viz.cli import live_sinks

    path = Path(args.file) if args.file else default_run_path()
    scen = load_scenario(path)
    run_dir = _new_run_dir(args.out) if args.out else None
    sinks = live_sinks(args, recording_name=run_dir.name if run_dir else scen.scenario.name)
    result = run_scenario(
        scen, clock=args.clock, duration_s=args.duration, output_dir=args.output_dir, run_dir=run_dir,
        progress=_progress(args.quiet), sinks=sinks,
    )
    print(result.summary_text())
    return 0 if result.ok else 1


def _new_run_dir(path: str) -> Path:
    """``--out DIR``: a new or empty directory (an existing run is never overwritten)."""
    d = Path(path)
    if d.exists() and (not d.is_dir() or any(d.iterdir())):
        raise ConfigError(f"--out {d}: {'not a directory' if not d.is_dir() else 'the directory is not empty'}; "
                          "choose a new run directory (runs are never overwritten)")
    return d


def _cmd_report(args) -> int:
    from rtctl.report.report import make_report

    rep = make_report(Path(args.run_dir), html_out=args.html, baseline=args.baseline, baseline_duration_s=args.baseline_duration)
    print(json.dumps(rep.summary, default=_json_default) if args.json else rep.text)
    return 0


def _cmd_reproduce(args) -> int:
    import time

    from rtctl.reproduce import load_case

    mod = load_case(args.case)
    out_dir = Path(args.output_dir) / args.case
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    import inspect

    params = inspect.signature(mod.run).parameters
    extra = {k: getattr(args, k) for k in ("seeds", "workers", "config", "methods") if getattr(args, k) is not None}
    unsupported = [k for k in extra if k not in params]
    if unsupported:
        raise ConfigError(f"reproduction case '{args.case}' takes no --{', --'.join(unsupported)}")
    result = mod.run(out_dir, _progress(args.json or args.quiet), **extra)
    elapsed = time.perf_counter() - t0
    (out_dir / "result.json").write_text(json.dumps(result, indent=2, default=_json_default))
    if args.json:
        print(json.dumps(result, default=_json_default))
    else:
        for k, v in result.items():
            print(f"{k:32s} {json.dumps(v, default=_json_default)}")
        print(f"(plots and result.json in {out_dir}; {elapsed:.1f} s)")
    return 0


def _cmd_compile(args) -> int:
    from rtctl.certify.cli import compile_spec

    from rtctl.certify.emit_cli import emit_options

    return compile_spec(Path(args.spec), Path(args.output), progress=_progress(args.quiet), emit=emit_options(args))


def _cmd_certify(args) -> int:
    from rtctl.certify.cli import certify_spec

    return certify_spec(Path(args.spec), Path(args.output_dir), progress=_progress(args.quiet))


def _cmd_bench(args) -> int:
    from rtctl.bench import BENCHES

    if args.name not in BENCHES:
        raise ConfigError(BENCHES.unknown(args.name))
    module = BENCHES[args.name]
    sys.argv = [f"rtctl bench {args.name}", *args.bench_args]  # a bench's own --help names it
    return int(module.main(list(args.bench_args)) or 0)


def _progress(quiet: bool):
    def emit(msg: str) -> None:
        if not quiet:
            print(f"  .. {msg}", file=sys.stderr, flush=True)

    return emit


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's own convention too)
        self.exit(EXIT_USAGE, f"rtctl: error: {message}\n")


def _add_live_arguments(parser) -> None:
    from rtctl.viz.cli import add_live_arguments

    add_live_arguments(parser)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="rtctl", description="Real-time predictive control runtime (see README.md).")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    s = sub.add_parser("validate", help="check a scenario file")
    s.add_argument("file")
    s.set_defaults(fn=_cmd_validate)

    s = sub.add_parser("run", help="run a scenario (default: the CAN rig: plant ECU processes on a local bus)")
    s.add_argument("file", nargs="?")
    s.add_argument("--clock", choices=["real", "sim"], help="override the scenario's clock")
    s.add_argument("--duration", type=float, help="override duration [s]")
    s.add_argument("--output-dir", help="override the output directory (the run goes to a timestamped folder in it)")
    s.add_argument("--out", metavar="DIR", help="the run directory itself (new or empty); default: <output-dir>/<name>-<time>")
    _add_live_arguments(s)
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(fn=_cmd_run)

    s = sub.add_parser("report", help="timing/jitter table, plots (RUN_DIR/report/) and HTML of a run directory")
    s.add_argument("run_dir")
    s.add_argument("--html", action="store_true", help="also write RUN_DIR/report/report.html (self-contained)")
    s.add_argument("--json", action="store_true", help="print the report as one JSON object")
    s.add_argument("--baseline", choices=["cyclictest"], help="measure cyclictest at the run's period and priority")
    s.add_argument("--baseline-duration", type=float, metavar="S", help="seconds of cyclictest (default: the run's, at most 60)")
    s.set_defaults(fn=_cmd_report)

    s = sub.add_parser("reproduce", help="reproduce a thesis result")
    s.add_argument("case")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--output-dir", default="runs/reproduce")
    s.add_argument("-q", "--quiet", action="store_true")
    s.add_argument("--seeds", type=int, help="number of seeds (cases that run over seeds)")
    s.add_argument("--workers", type=int, help="Dask workers of the local cluster (cases that run a campaign)")
    s.add_argument("--config", help="settings file of the case (TOML)")
    s.add_argument("--methods", help="comma-separated subset of the case's methods")
    s.set_defaults(fn=_cmd_reproduce)

    s = sub.add_parser("compile", help="compile an explicit PWA table + certificate from a spec")
    s.add_argument("spec")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("-q", "--quiet", action="store_true")
    from rtctl.certify.emit_cli import add_emit_arguments

    add_emit_arguments(s, required=False)
    s.set_defaults(fn=_cmd_compile)

    s = sub.add_parser("certify", help="print the certificate of a spec and write its plots")
    s.add_argument("spec")
    s.add_argument("--output-dir", default="runs/certify")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(fn=_cmd_certify)

    from rtctl.bench import BENCHES

    s = sub.add_parser("bench", help="run a benchmark (" + ", ".join(sorted(BENCHES)) + ")")
    s.add_argument("name")
    s.add_argument("bench_args", nargs=argparse.REMAINDER)
    s.set_defaults(fn=_cmd_bench)

    from rtctl.registry import app_entries

    for module in (*COMMAND_MODULES, *app_entries("COMMAND_MODULES")):
        importlib.import_module(module).add_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (RtctlError, ValueError, FileNotFoundError) as exc:
        print(f"rtctl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("rtctl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
