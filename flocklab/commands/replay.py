"""``flocklab replay``: a recorded run into the rerun viewer, re-tracked or re-controlled.

* ``--save out.rrd | --spawn | --serve``: send the run with the default layout
  (:func:`recordings.rerun_export.log_run`);
* ``--retrack``: the recorded camera frames through the current tracker (with ``--calib`` and
  ``--markers`` to try a new calibration or marker set), compared with the recorded poses;
* ``--recontrol``: the recorded poses through the controllers the manifest describes (simulated
  runs), reporting whether every command equals the recorded one bit for bit.

Exit codes: 0 done (and, with ``--recontrol``, every command matched), 1 a run-time failure or a
mismatch, 2 bad options or a file that is not a run.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from flocklab.cli import CliError
from flocklab.commands import add_command
from flocklab.run_files import open_run, run_cameras, send_to_viewer
from flocklab.viewer_options import add_viewer_options, viewer_target
from recordings import schema
from recordings.errors import RecordingError, ReplayError
from recordings.reader import RunLog
from recordings.replay import recorded_sources


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``replay`` sub-command."""
    parser = add_command(
        subparsers, "replay",
        description="Send a recorded run (.mcap) to rerun with the default layout (the arena from above, "
        "the cameras, the time series, the events), re-track its frames with the current tracker, or "
        "replay its poses through the controllers and compare the commands.",
    )
    parser.add_argument("run", type=Path, metavar="RUN.mcap", help="the recorded run")
    add_viewer_options(parser)
    parser.add_argument("--force", action="store_true", help="replace an existing --save file")
    parser.add_argument("--no-frames", action="store_true", help="leave the camera frames out of the viewer")
    parser.add_argument("--retrack", action="store_true",
                        help="re-track the recorded frames and compare with the recorded poses")
    parser.add_argument("--calib", type=Path, nargs="+", metavar="CAM.yaml",
                        help="with --retrack: calibration files to use instead of the run's (one per camera)")
    parser.add_argument("--markers", type=Path, metavar="MARKERS.toml",
                        help="with --retrack: marker configuration to use instead of the run's")
    parser.add_argument("--recontrol", action="store_true",
                        help="replay the recorded poses through the controllers and compare the commands")
    parser.set_defaults(handler=run)


def _view(args: argparse.Namespace, log: RunLog) -> None:
    target = viewer_target(args, overwrite=args.force)
    if target is not None:
        send_to_viewer(log, target, frames=not args.no_frames, who="flocklab replay")


def _retrack(args: argparse.Namespace, log: RunLog) -> None:
    from calibration.files import load_camera
    from vision.marker_files import load_markers, markers_from_dict
    from vision.tracker import Tracker

    if args.calib:
        try:
            cams = [load_camera(p) for p in args.calib]
        except Exception as exc:  # noqa: BLE001 - calibration errors name the file
            raise CliError(f"--calib: {exc}") from None
    else:
        by_name, _ = run_cameras(log)
        cams = [by_name[c] for c in log.manifest.get("cameras", []) if c in by_name]
    if not cams:
        raise CliError(f"--retrack: {log.path} carries no calibration with a pose; give --calib")
    try:
        markers = load_markers(args.markers) if args.markers else markers_from_dict(log.manifest.get("markers") or {})
    except Exception as exc:  # noqa: BLE001 - marker errors name the file or field
        raise CliError(f"--markers: {exc}") from None
    try:
        sources = recorded_sources(log)
    except ReplayError as exc:
        raise CliError(f"--retrack: {exc}") from None
    # Frames may be recorded every few ticks: a re-tracked tick is matched to the recorded poses by time.
    recorded = {round(t, 6): p[0] for _, t, m in log.ticks([schema.POSES]) for p in [m.get(schema.POSES)] if p}
    errors: list[float] = []
    ticks = 0
    try:
        tracker = Tracker(cams, markers)
        for poses in tracker.track(sources):
            ticks += 1
            rec = recorded.get(round(poses.t, 6))
            if rec is None:
                continue
            where = {int(i): (x, y) for i, x, y in zip(rec["ids"], rec["x"], rec["y"], strict=True)}
            for i, (x, y) in zip(poses.ids, poses.xy, strict=True):
                if int(i) in where:
                    errors.append(math.hypot(x - where[int(i)][0], y - where[int(i)][1]))
    finally:
        for s in sources:
            s.close()
    if not errors:
        print(f"retrack: {ticks} ticks, no robot matched the recorded poses")
        return
    e = np.asarray(errors)
    print(f"retrack: {ticks} ticks; distance to the recorded poses: median {np.median(e) * 1e3:.3f} mm, "
          f"max {e.max() * 1e3:.3f} mm over {e.size} poses")


def _recontrol(log: RunLog) -> bool:
    from flocklab.recording import recontrol_simulation, scenario_from_config

    config = (log.manifest.get("config") or {}).get("scenario")
    if not isinstance(config, dict):
        raise CliError(f"--recontrol: {log.path} is not a simulated run (its manifest has no config.scenario)")
    try:
        sc = scenario_from_config(config)
    except (KeyError, TypeError, ValueError) as exc:
        raise CliError(f"--recontrol: {log.path}: manifest config.scenario does not load ({exc})") from None
    try:
        report = recontrol_simulation(log, sc)
    except ReplayError as exc:
        raise CliError(f"--recontrol: {exc}", 1) from None
    if report.identical:
        print(f"recontrol: {report.ticks} ticks, every command equals the recorded one bit for bit")
    else:
        print(f"recontrol: {report.ticks} ticks, {len(report.mismatched)} differ (first at tick "
              f"{report.mismatched[0]}, largest difference {report.max_abs_difference:.3g})")
    return report.identical


def run(args: argparse.Namespace) -> int:
    """Replay the run; returns the exit code."""
    log = open_run(args.run)
    if not (args.retrack or args.recontrol) and viewer_target(args, overwrite=args.force) is None:
        raise CliError("give a viewer (--save OUT.rrd, --spawn or --serve), --retrack or --recontrol")
    try:
        ok = True
        if args.recontrol:
            ok = _recontrol(log)
        if args.retrack:
            _retrack(args, log)
        _view(args, log)
    except RecordingError as exc:
        raise CliError(str(exc), 1) from None
    if log.torn is not None:
        print(f"flocklab replay: warning: {log.torn}", file=sys.stderr)
    return 0 if ok else 1
