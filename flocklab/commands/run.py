"""``flocklab run FILE``: run an experiment file (``docs/experiments.md``) through the lab loop.

The file (a path, or a built-in name such as ``demo-7`` or ``lab-7``) is loaded and validated
before anything opens. ``--check`` stops there and prints what would run, and which camera devices
and robot ports are missing (exit 1 if any). Otherwise the parts are built (cameras on devices or
files, :class:`robots.Fleet` on the ports; emulated or simulated robots and synthetic cameras
through the demo rig, with the file's cameras, table, markers and link settings),
:func:`flocklab.loop.run_loop` runs until the duration or Ctrl-C, every robot is stopped and
the recording closed; a summary (``--json``: one JSON object) ends the output.

Exit codes: 0 done, 2 a bad file or option (the message names the file and the field, or the
option), 1 a device, port or run-time fault (naming the device or port).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from calibration.files import format_camera
from control.errors import ConfigError
from flocklab.cli import CliError
from flocklab.commands import add_command
from flocklab.clock import MonotonicClock, SimulatedClock
from flocklab.experiment import Experiment, plain_data
from flocklab.experiment_file import builtin_experiments, load_experiment
from flocklab.experiment_parts import demo_scenario_of, loop_settings, open_camera, probe, rig_options
from flocklab.loop import DryLink, LabParts, LoopSettings, LoopSummary, run_loop
from flocklab.loop_record import LoopRecording, loop_manifest
from flocklab.viewer_options import add_viewer_options, live_view, viewer_target
from recordings.errors import RecordingError, RunExistsError
from robots.errors import RobotError
from vision.errors import SourceError, VisionError
from vision.marker_files import markers_to_dict


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``run`` sub-command."""
    parser = add_command(
        subparsers, "run",
        description="Load and validate an experiment file, then run it through the lab loop: cameras -> "
        "tracker -> one NSB controller per robot -> driver, recorded. Built-in files: "
        f"{', '.join(builtin_experiments())} (docs/experiments.md).")
    parser.add_argument("file", metavar="FILE", help="experiment file (TOML) or built-in name")
    parser.add_argument("--check", action="store_true",
                        help="validate only: print what would run and which devices and ports are missing")
    parser.add_argument("--dry-run", action="store_true",
                        help="compute and record the commands, send nothing to the robots")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="run this many seconds (default: the file's experiment.duration)")
    parser.add_argument("--fast", action="store_true",
                        help="emulated robots only: a simulated clock, as fast as the machine allows")
    parser.add_argument("--record", type=Path, metavar="RUN.mcap", help="record here (default: the file's [recording])")
    parser.add_argument("--no-record", action="store_true", help="do not record, whatever the file says")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing recording (and --save file)")
    parser.add_argument("--json", action="store_true", help="end with one JSON object (the summary, SI units)")
    add_viewer_options(parser)
    parser.set_defaults(handler=run)


def _load(args: argparse.Namespace) -> Experiment:
    try:
        exp = load_experiment(args.file)
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise CliError(f"--duration: must be a positive number of seconds, got {args.duration}")
    if args.record is not None and args.no_record:
        raise CliError("--record and --no-record: give one of them")
    if exp.controller.kind != "nsb":
        raise CliError(f"{exp.path}: field 'controller.kind' = {exp.controller.kind!r}: the lab loop runs "
                       "'nsb' only ('olfati' runs in flocklab sim)")
    if args.fast and exp.robot_kind == "port":
        raise CliError(f"--fast: only emulated or simulated robots can run on a simulated clock "
                       f"({exp.path} drives robots on ports)")
    return exp


def _recording_path(args: argparse.Namespace, exp: Experiment) -> Path | None:
    if args.no_record:
        return None
    path = args.record if args.record is not None else exp.recording.resolved(exp.name)
    if path is None:
        return None
    where = "--record" if args.record is not None else f"{exp.path}: field 'recording.path'"
    if not path.parent.is_dir():
        raise CliError(f"{where}: folder {path.parent} does not exist")
    if path.exists() and not (args.overwrite or exp.recording.overwrite):
        raise CliError(f"{where}: {path} exists; refusing to overwrite it (--overwrite replaces it)")
    return path


def _viewer(args: argparse.Namespace, exp: Experiment) -> Any:
    given = viewer_target(args, overwrite=args.overwrite)
    return given if given is not None else exp.viewer.target(overwrite=args.overwrite)


def check(args: argparse.Namespace, exp: Experiment) -> int:
    """Print what would run and what is missing; 1 if a device, port or output folder is missing."""
    problems = [str(m) for m in probe(exp)]
    try:
        record = _recording_path(args, exp)
    except CliError as exc:
        record = None
        problems.append(str(exc))
    try:
        _viewer(args, exp)
    except CliError as exc:
        problems.append(str(exc))
    print(exp.describe(record=record) if record is not None or args.no_record else exp.describe())
    for problem in problems:
        print(f"  MISSING {problem}")
    if problems:
        raise CliError(f"{exp.path}: {len(problems)} problem(s) before it can run (listed above as MISSING)", 1)
    print("ok: the file is valid and every device, port and output folder is present")
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the experiment; returns the exit code."""
    exp = _load(args)
    if args.check:
        return check(args, exp)
    record = _recording_path(args, exp)
    target = _viewer(args, exp)
    with ExitStack() as stack:
        parts, settings, clock, bounds = _build(stack, args, exp)
        settings = dataclasses.replace(settings, dry_run=args.dry_run)
        if record is not None:
            parts.recording = _recorder(args, exp, record, settings, parts, bounds)
        if target is not None:
            parts.live = live_view(target, who="flocklab run", cameras=parts.tracker.names,
                                   robot_ids=exp.robot_ids.tolist(), bounds=bounds,
                                   heading_m=exp.markers.heading_offset_m, robot_radius_m=exp.model.diameter_m / 2)
            stack.callback(parts.live.close)
        try:
            summary = run_loop(parts, settings, clock, status=None if args.json else _status)
        except (RobotError, SourceError) as exc:
            raise CliError(f"{exc}", 1) from None
    _report(args, summary)
    return 0 if summary.stop_confirmed else 1


def _build(stack: ExitStack, args: argparse.Namespace, exp: Experiment) -> tuple[LabParts, LoopSettings, Any, Any]:
    """Parts, settings, clock and arena bounds (or None) of the experiment."""
    if exp.robot_kind != "port":
        from flocklab.demo_rig import build_demo_rig
        from flocklab.scenes import table_bounds

        clock = SimulatedClock() if args.fast else MonotonicClock()
        duration = args.duration if args.duration is not None else exp.duration
        try:
            rig = build_demo_rig(clock, scenario=demo_scenario_of(exp), seconds=duration, dry_run=args.dry_run,
                                 frames_every=exp.recording.frames_every or None, **rig_options(exp))
        except RobotError as exc:
            raise CliError(f"{exp.robot_kind} robots: {exc}", 1) from None
        except VisionError as exc:
            raise CliError(f"{exp.path}: cameras/table: {exc}") from None
        stack.callback(rig.close)
        # The experiment's own settings (per-obstacle margins, name) over the rig's defaults.
        settings = loop_settings(exp, dry_run=args.dry_run, duration=duration)
        return rig.parts, settings, clock, table_bounds(rig.table)
    from robots.fleet import Fleet
    from vision.tracker import Tracker, TrackerConfig

    settings = loop_settings(exp, dry_run=args.dry_run, duration=args.duration)
    # Nothing opens, nothing moves while a camera device or a robot port is missing.
    missing = [m for m in probe(exp) if m.what == "camera" or not args.dry_run]
    if missing:
        raise CliError(f"{exp.path}: " + "; ".join(f"field '{m.field}': {m}" for m in missing), 1)
    clock = MonotonicClock()
    sources = []
    for k, cam in enumerate(exp.cameras):
        try:
            source = open_camera(cam, period=exp.rates.vision, clock=clock.now)
        except SourceError as exc:
            where = f"cameras[{k}].{'device' if cam.source == 'device' else 'file'}"
            raise CliError(f"{exp.path}: field '{where}': camera {cam.name}: {exc}", 1) from None
        stack.callback(source.close)
        sources.append(source)
    try:
        tracker = Tracker([c.model for c in exp.cameras], exp.markers, TrackerConfig(period_s=exp.rates.vision))
    except VisionError as exc:
        raise CliError(f"{exp.path}: cameras/markers: {exc}") from None
    if args.dry_run:
        link: Any = DryLink(len(exp.robots))
    else:
        try:
            link = Fleet(exp.ports, exp.fleet)
        except RobotError as exc:
            raise CliError(f"robots: {exc}", 1) from None
        stack.callback(link.close)
    return LabParts(sources=sources, tracker=tracker, vehicle=exp.vehicle(), link=link), settings, clock, None


def _recorder(args: argparse.Namespace, exp: Experiment, path: Path, settings: LoopSettings, parts: LabParts,
              bounds: Any) -> LoopRecording:
    cameras = list(parts.tracker.names)
    manifest = loop_manifest(
        "run", settings, parts.vehicle, cameras=cameras,
        calibration={cam.name: format_camera(cam) for cam in parts.tracker.cameras},
        markers=markers_to_dict(parts.tracker.markers),
        extra={"experiment": exp.to_dict(), "dry_run": args.dry_run, "fast": args.fast,
               "link": {"kind": type(parts.link).__name__, "config": plain_data(getattr(parts.link, "config", None))},
               "table": None if bounds is None else list(bounds)},
        seeds={"start": exp.seed}, argv=sys.argv)
    try:
        return LoopRecording(path, manifest, settings, overwrite=args.overwrite or exp.recording.overwrite, bounds=bounds)
    except RunExistsError as exc:
        raise CliError(f"--record: {exc} (--overwrite replaces it)") from None
    except RecordingError as exc:
        raise CliError(f"--record: {exc}", 1) from None


def _status(s: dict[str, Any]) -> None:
    if not sys.stderr.isatty():
        return
    e = s.get("energy_normalized")
    lat = s.get("latency")
    print(f"\rt={s['t']:7.1f} s  {s.get('tick_rate', 0):5.1f} Hz  ok {s.get('ok')}  stale {s.get('stale')}  "
          f"lost links {s.get('lost_links')}  E/d^2 {'-' if e is None else f'{e:.4f}'}  "
          f"latency {'-' if lat is None else f'{lat * 1e3:.1f} ms'}   ", end="", file=sys.stderr, flush=True)


def _report(args: argparse.Namespace, summary: LoopSummary) -> None:
    data = summary.to_json()
    if args.json:
        print(json.dumps(data, allow_nan=False))
        return
    if sys.stderr.isatty():
        print(file=sys.stderr)
    def fmt(x: Any, unit: str = "", scale: float = 1.0) -> str:
        return "-" if x is None else f"{x * scale:.4g}{unit}"
    print(f"{summary.name}: {summary.agents} robots, {summary.ticks} vision ticks in {summary.sim_time:.1f} s "
          f"(wall {summary.wall_time:.1f} s, {summary.clock} clock{', dry run' if summary.dry_run else ''})")
    print(f"  E/d^2 {fmt(data['deviation_energy_normalized'])}, components {fmt(data['components'])}, "
          f"min distance {fmt(data['min_distance'], ' m')}, collisions {summary.collisions}")
    print(f"  latency median {fmt(summary.latency_median, ' ms', 1e3)}, p99 {fmt(summary.latency_p99, ' ms', 1e3)}; "
          f"deadline misses {summary.deadline_misses}, skipped ticks {summary.skipped_ticks}")
    print(f"  stopped by {summary.stopped_by}; robots stopped {summary.robots_stopped} "
          f"({'confirmed' if summary.stop_confirmed else 'NOT confirmed: ' + '; '.join(summary.stop_errors)})")
    print(f"  recording: {summary.recording or 'none'}")
