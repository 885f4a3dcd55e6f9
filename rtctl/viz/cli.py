"""``rtctl replay RUN.mcap [--rerun | --rerun-connect URL | --rerun-save FILE.rrd]`` and the
live-view options of ``rtctl run`` (the same three)."""

from __future__ import annotations

import sys
from pathlib import Path

from rtctl.errors import ConfigError

__all__ = ["add_commands", "add_live_arguments", "live_sinks", "check_new_file"]


def check_new_file(path: str | Path, option: str) -> Path:
    """An output file that must not exist yet (a recording is never overwritten)."""
    p = Path(path)
    if p.exists():
        raise ConfigError(f"{option} {p}: the file exists; remove it or choose another name (recordings are never overwritten)")
    if not p.parent.is_dir():
        raise ConfigError(f"{option} {p}: directory {p.parent} does not exist")
    return p


def add_live_arguments(parser) -> None:
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--rerun", action="store_true", help="spawn the rerun viewer and stream the signals live")
    g.add_argument("--rerun-save", metavar="FILE.rrd", help="save the live rerun stream to FILE.rrd (headless machines)")
    g.add_argument("--rerun-connect", metavar="URL", help="stream to a rerun viewer already running: the URL it prints (rerun+http://127.0.0.1:9876/relay; /proxy before rerun 0.47)")


def live_sinks(args, recording_name: str) -> list:
    """Sinks for ``--rerun`` / ``--rerun-save``; every check happens before the run starts."""
    if not (getattr(args, "rerun", False) or getattr(args, "rerun_save", None) or getattr(args, "rerun_connect", None)):
        return []
    from rtctl.viz.rerun_view import RerunSink, check_display, require_rerun

    if args.rerun_connect:
        require_rerun("--rerun-connect")
        return [RerunSink(connect=check_url(args.rerun_connect), recording_name=recording_name)]
    if args.rerun:
        require_rerun("--rerun")
        check_display("--rerun")
        return [RerunSink(spawn=True, recording_name=recording_name)]
    require_rerun("--rerun-save")
    return [RerunSink(save=check_new_file(args.rerun_save, "--rerun-save"), recording_name=recording_name)]


_URL_FORMS = ("rerun+http://127.0.0.1:9876/relay", "rerun+http://127.0.0.1:9876/proxy")  # 0.47+, 0.46


def _rerun_refuses(url: str) -> str | None:
    """Why the installed rerun would not connect to ``url`` (None: it would).

    Asked of rerun itself: ``rerun.GrpcSink(url)`` parses the URL as ``connect_grpc`` does,
    without connecting (rerun 0.46 takes ``/proxy`` only, 0.47 ``/relay`` and ``/proxy``)."""
    import rerun as rr

    try:
        rr.GrpcSink(url)
    except (RuntimeError, ValueError, TypeError) as exc:
        return str(exc) or type(exc).__name__
    return None


def check_url(url: str, option: str = "--rerun-connect") -> str:
    """``url`` if the installed rerun accepts it for ``connect_grpc``, else a ConfigError that
    says rerun's reason and gives a form this version accepts."""
    reason = _rerun_refuses(url)
    if reason is None:
        return url
    import rerun as rr

    example = next((u for u in _URL_FORMS if _rerun_refuses(u) is None), _URL_FORMS[0])
    raise ConfigError(f"{option} {url!r}: rerun {rr.__version__} does not accept this URL ({reason}); "
                      f"give the URL the viewer prints, such as {example}")


def _cmd_replay(args) -> int:
    if not (args.rerun or args.rerun_save or args.rerun_connect):
        raise ConfigError("rtctl replay needs --rerun (spawn the viewer), --rerun-connect URL or --rerun-save FILE.rrd")
    from rtctl.viz.rerun_view import check_display, require_rerun

    option = "--rerun" if args.rerun else "--rerun-save" if args.rerun_save else "--rerun-connect"
    require_rerun(option)
    out = None
    if args.rerun:
        check_display("--rerun")
    elif args.rerun_save:
        out = check_new_file(args.rerun_save, "--rerun-save")
    else:
        check_url(args.rerun_connect)
    from rtctl.runtime.mcap_reader import load_recording
    from rtctl.viz.rerun_view import replay

    rec = load_recording(args.recording)  # ValueError: not MCAP / nothing readable -> exit 2
    if not rec.complete:
        print(f"rtctl: warning: {rec.describe()}; replaying the completed chunks", file=sys.stderr)
    tmp = None
    if out is not None:
        tmp = out.with_name(f".{out.name}.partial")
        tmp.unlink(missing_ok=True)
    try:
        replay(rec, save=tmp, spawn=args.rerun, connect=args.rerun_connect,
               recording_name=Path(args.recording).parent.name or "replay")
        if tmp is not None:
            tmp.replace(out)
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
    if not args.quiet:
        print(rec.describe())
        if out is not None:
            print(f"rerun recording: {out}  (open with: rerun {out})")
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("replay", help="show a run's MCAP recording in rerun (viewer or .rrd file)")
    s.add_argument("recording", metavar="RUN.mcap")
    add_live_arguments(s)
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(fn=_cmd_replay)
