"""``rtctl campaign FILE [--workers N] [--scheduler ADDRESS] [--out DIR] [--resume] [--limit N] [--json]``.

FILE is a campaign file or the name of a shipped campaign (``rtctl campaign --list``).
Exit status: 0 every case ok, 1 some case failed or was not run (stop rule), 2 bad input
(nothing written), 130 Ctrl-C (finished cases kept; ``--resume`` continues).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _cmd_campaign(args) -> int:
    from rtctl.campaign.runner import RunOptions, run_campaign
    from rtctl.campaign.spec import embedded_campaigns, load_campaign
    from rtctl.errors import ConfigError

    if args.list:
        for name, path in sorted(embedded_campaigns().items()):
            print(f"{name:28s} {path}")
        return 0
    if args.file is None:
        raise ConfigError("name a campaign file or a shipped campaign (rtctl campaign --list)")
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"--limit must be >= 1, got {args.limit}")
    if args.connect_timeout <= 0:
        raise ConfigError(f"--connect-timeout must be > 0, got {args.connect_timeout}")
    campaign = load_campaign(args.file, limit=args.limit)
    opts = RunOptions(
        workers=args.workers, scheduler=args.scheduler, out=Path(args.out) if args.out else None,
        resume=args.resume, connect_timeout_s=args.connect_timeout, progress=not args.quiet,
    )
    outcome = run_campaign(campaign, opts)
    if args.json:
        print(json.dumps(outcome.as_json()))
    else:
        print(outcome.summary_text, end="")
    if outcome.interrupted:
        print("rtctl: interrupted; finished cases are kept (--resume continues)", file=sys.stderr)
        return 130
    return 0 if outcome.ok == outcome.cases else 1


def add_commands(sub) -> None:
    s = sub.add_parser("campaign", help="run many simulated-clock cases of a scenario on Dask (sweeps, Monte Carlo)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("file", nargs="?", help="campaign file or shipped campaign name")
    s.add_argument("--workers", type=int, help="local cluster size (default: one worker process per CPU)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    s.add_argument("--out", metavar="DIR", help="results directory (default: <output_dir>/<campaign name>)")
    s.add_argument("--resume", action="store_true", help="continue a campaign: skip cases already finished ok")
    s.add_argument("--limit", type=int, metavar="N", help="run only the first N cases")
    s.add_argument("--json", action="store_true", help="print one JSON object (cases, failed, wall_s, results)")
    s.add_argument("--connect-timeout", type=float, default=10.0, metavar="S", help="seconds to wait for a scheduler (10)")
    s.add_argument("--list", action="store_true", help="list the shipped campaigns")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    s.set_defaults(fn=_cmd_campaign)
