"""The rerun viewer options every command shares: ``--save OUT.rrd | --spawn | --serve``.

They follow rerun's own convention (``rr.script_add_args``); ``--serve`` binds 127.0.0.1 unless
``--serve-host`` says otherwise (rerun's server binds every interface by default).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from flocklab.cli import CliError
from recordings.rerun_sinks import DEFAULT_PORT, ViewerTarget

if TYPE_CHECKING:
    from recordings.rerun_live import LiveRerunLog


def add_viewer_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--save``, ``--spawn``, ``--serve``, ``--serve-host`` and ``--port`` to ``parser``."""
    group = parser.add_argument_group("rerun viewer (at most one of --save, --spawn, --serve)")
    one = group.add_mutually_exclusive_group()
    one.add_argument("--save", type=Path, metavar="OUT.rrd", help="write a rerun recording to this file")
    one.add_argument("--spawn", action="store_true", help="start a rerun viewer on this machine and stream to it")
    one.add_argument("--serve", action="store_true",
                     help="host a rerun gRPC server; connect with 'rerun --connect URL' (the URL is printed)")
    group.add_argument("--serve-host", default="127.0.0.1", metavar="HOST",
                       help="address --serve binds (default 127.0.0.1, this machine only; 0.0.0.0: every interface)")
    group.add_argument("--port", type=int, default=DEFAULT_PORT,
                       help=f"TCP port of --spawn and --serve (default {DEFAULT_PORT})")


def viewer_target(args: argparse.Namespace, *, overwrite: bool = False) -> ViewerTarget | None:
    """The target the options ask for, or None when none was given."""
    if args.save is None and not args.spawn and not args.serve:
        return None
    if not 0 < args.port < 65536:
        raise CliError(f"--port: {args.port} is not a TCP port (1..65535)")
    if args.save is not None:
        if args.save.exists() and not overwrite:
            raise CliError(f"--save: {args.save} exists; refusing to overwrite it (add --force)")
        if not args.save.parent.is_dir():
            raise CliError(f"--save: folder {args.save.parent} does not exist")
    return ViewerTarget(save=args.save, spawn=args.spawn, serve=args.serve, host=args.serve_host,
                        port=args.port, overwrite=overwrite)


def live_view(target: ViewerTarget, *, who: str, cameras: Sequence[str], robot_ids: Sequence[int],
              bounds: Sequence[float] | None, heading_m: float, robot_radius_m: float) -> LiveRerunLog:
    """A live rerun view of a running loop (poses every vision tick); a viewer that goes away is
    reported once and the run goes on. ``who`` names the command in messages."""
    from recordings.errors import RecordingError
    from recordings.rerun_live import LiveRerunLog

    try:
        log = LiveRerunLog(target, cameras=list(cameras), robot_ids=list(robot_ids), bounds=bounds,
                           heading_m=heading_m, robot_radius_m=robot_radius_m)
    except RecordingError as exc:
        raise CliError(f"viewer: {exc}", 1) from None
    if target.url is not None:
        print(f"{who}: streaming to {target.describe()}", file=sys.stderr)
    return log
