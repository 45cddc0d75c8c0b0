"""``flocklab export``: a recorded run to Parquet tables (and to a rerun ``.rrd`` file).

``--parquet DIR`` writes one table per stream in long format (:mod:`recordings.parquet_export`);
``--rrd OUT.rrd`` writes the run with the default rerun layout (:mod:`recordings.rerun_export`);
``--plot DIR`` draws the run's figures from its log (:mod:`flocklab.figures_run`).
Existing files are never replaced without ``--force``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flocklab.cli import CliError
from flocklab.commands import add_command
from flocklab.progress import Progress
from flocklab.run_files import open_run, run_cameras
from recordings.errors import RecordingError, RunExistsError
from recordings.parquet_export import export_parquet
from recordings.reader import RunLog
from recordings.rerun_export import export_rrd, expected_ticks


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``export`` sub-command."""
    parser = add_command(
        subparsers, "export",
        description="Write a recorded run (.mcap) as Parquet tables, one per stream, one row per tick "
        "and robot (pandas, polars and DuckDB read them directly), and/or as a rerun recording with "
        "the default layout, and/or as figures (PNG and SVG).",
    )
    parser.add_argument("run", type=Path, metavar="RUN.mcap", help="the recorded run")
    parser.add_argument("--parquet", type=Path, metavar="DIR", help="write the Parquet tables into this folder")
    parser.add_argument("--rrd", type=Path, metavar="OUT.rrd", help="write a rerun recording to this file")
    parser.add_argument("--plot", type=Path, metavar="DIR",
                        help="write the run's figures into this folder as PNG and SVG, drawn from the log: the "
                        "paths with the final lattice edges, and E/d^2, delta and components over time")
    parser.add_argument("--no-frames", action="store_true", help="leave the camera frames out of the .rrd")
    parser.add_argument("--force", action="store_true", help="replace existing output files")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Export the run; returns the exit code."""
    if args.parquet is None and args.rrd is None and args.plot is None:
        raise CliError("give --parquet DIR, --rrd OUT.rrd and/or --plot DIR")
    if args.plot is not None:
        from flocklab.figure_files import check_plot_dir
        from flocklab.figures_run import RUN_FIGURES

        check_plot_dir(args.plot, RUN_FIGURES, option="--plot", force=args.force, force_flag="--force")
    if args.rrd is not None and args.rrd.exists() and not args.force:
        raise CliError(f"--rrd: {args.rrd} exists; refusing to overwrite it (add --force)")
    if args.rrd is not None and not args.rrd.parent.is_dir():
        raise CliError(f"--rrd: folder {args.rrd.parent} does not exist")
    log = open_run(args.run)
    total = expected_ticks(log.manifest)
    try:
        if args.parquet is not None:
            with Progress(total, "parquet ticks") as bar:
                written = export_parquet(log, args.parquet, overwrite=args.force, progress=bar.update_to)
            print(f"{args.parquet}: {len(written)} tables ({', '.join(written)})")
        if args.rrd is not None:
            cameras, height = run_cameras(log)
            with Progress(total, "rrd ticks") as bar:
                summary = export_rrd(log, args.rrd, cameras=cameras, marker_height_m=height,
                                     frames=not args.no_frames, progress=bar.update_to, overwrite=args.force)
            print(f"{args.rrd}: {summary.ticks} ticks, {len(summary.entities)} entities, {summary.frames} frames")
        if args.plot is not None:
            _plot(log, args.plot, force=args.force)
    except RunExistsError as exc:
        raise CliError(str(exc)) from None
    except RecordingError as exc:
        raise CliError(str(exc), 1) from None
    if log.torn is not None:
        print(f"flocklab export: warning: {log.torn}", file=sys.stderr)
    return 0


def _plot(log: RunLog, out_dir: Path, *, force: bool) -> None:
    from flocklab.figures_run import plot_run
    from flocklab.run_trace import trace_from_run

    try:
        trace = trace_from_run(log)
    except (KeyError, TypeError, ValueError) as exc:
        raise CliError(f"--plot: {log.path}: cannot draw this run ({exc})", 1) from None
    try:
        written = plot_run(trace, out_dir, force=force)
    except OSError as exc:
        raise CliError(f"--plot {out_dir}: cannot write the figures ({exc})", 1) from None
    print(f"{out_dir}: {len(written)} figure files ({', '.join(p.name for p in written)})")
