"""``flocklab track``: live poses from the overhead cameras (or files, or the synthetic rig).

Sources (``--source``):

* ``synthetic``: robots moving on the table rendered through the synthetic two-camera rig
  (:mod:`vision.rig`, or the cameras of ``--calib``), so the tracker can be seen running without
  cameras;
* camera indices or device paths (``0 1``, ``/dev/video2 /dev/video4``): live V4L2 cameras, one per
  calibration file, exposure and white balance locked where the camera allows;
* files, one per calibration file: video files (any container OpenCV reads) or image folders
  (timed by their ``timestamps.csv``, else ``--period``);
* one dataset folder written by ``flocklab render`` (it holds its calibrations and markers).

Output: one block of lines per tick on standard output (robot, x and y in metres, heading in
degrees, age, quality), or one JSON object per tick with ``--json-lines`` (the fields of
:meth:`vision.poses.PoseSet.to_dict`, SI units). ``--save out.rrd``, ``--spawn`` or ``--serve`` also
send the poses, the headings and each camera's detections to rerun
(:class:`recordings.rerun_live.LiveRerunLog`: a viewer that goes away is reported once and the
tracking goes on).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.files import load_camera
from flocklab.cli import CliError, seed
from flocklab.commands import add_command
from flocklab.outputs import check_output
from flocklab.progress import Progress
from flocklab.scenes import random_walk
from flocklab.viewer_options import add_viewer_options, viewer_target
from recordings.errors import RecordingError
from recordings.rerun_live import LiveRerunLog
from robots.model import KheperaModel
from vision.dataset import load_dataset
from vision.degrade import Degradations
from vision.errors import MarkerConfigError, SourceError, VisionError
from vision.marker_files import load_markers
from vision.markers import MarkerConfig, default_markers
from vision.poses import PoseSet
from vision.render import Renderer
from vision.rig import synthetic_rig
from vision.sources import FrameSource, ImageFolderSource, OpenCVDeviceSource, ReplaySource, VideoFileSource
from vision.synthetic_sources import synthetic_sources
from vision.tracker import Tracker
from flocklab.recording import TrackRecording, markers_document, track_manifest
from recordings.errors import RecordingError, RunExistsError

DEGRADATIONS = {"none": Degradations.none, "realistic": Degradations.realistic}


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``track`` sub-command."""
    parser = add_command(
        subparsers, "track",
        description="Detect the robots' colour markers in the cameras' frames, fuse the cameras and "
        "print every robot's pose (world frame, metres and degrees) at each vision tick.",
    )
    parser.add_argument("--calib", type=Path, nargs="+", metavar="CAM.yaml",
                        help="calibration file of each camera, in the order of --source "
                        "(optional with --source synthetic or a dataset folder)")
    parser.add_argument("--markers", type=Path, metavar="MARKERS.toml",
                        help="marker configuration (default: the dataset's, or the built-in set for "
                        "--robots with --source synthetic)")
    parser.add_argument("--source", nargs="+", required=True, metavar="SOURCE",
                        help="'synthetic', camera indices or device paths, one video file or image "
                        "folder per camera, or one dataset folder from 'flocklab render'")
    parser.add_argument("--json-lines", action="store_true",
                        help="print one JSON object per tick (SI units) instead of text")
    parser.add_argument("--ticks", type=int, metavar="N",
                        help="stop after N ticks (default: 100 with --source synthetic, else until "
                        "the sources end)")
    parser.add_argument("--robots", type=int, default=7,
                        help="robots of the synthetic run (default: 7; 1..30 with the built-in markers)")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the synthetic run (default: 0)")
    parser.add_argument("--degrade", choices=sorted(DEGRADATIONS), default="realistic",
                        help="camera degradations of the synthetic run (default: realistic)")
    parser.add_argument("--speed", type=float, default=0.1,
                        help="mean robot speed of the synthetic run, m/s (default: 0.1)")
    parser.add_argument("--period", type=float, default=0.1,
                        help="time between frames of image folders without timestamps.csv, and "
                        "of the synthetic run, seconds (default: 0.1)")
    add_viewer_options(parser)
    parser.add_argument("--record", type=Path, metavar="RUN.mcap",
                        help="record poses, detections and events of every tick to this run log "
                        "(see docs/recordings.md)")
    parser.add_argument("--record-frames-every", type=int, metavar="N",
                        help="with --record: also record every camera's frame (JPEG) every N ticks")
    parser.add_argument("--overwrite", "--force", dest="overwrite", action="store_true",
                        help="replace an existing --record run file or --save recording (never an input)")
    parser.set_defaults(handler=run)


# ---------------------------------------------------------------------- inputs


def _markers(args: argparse.Namespace, fallback: Path | None) -> MarkerConfig:
    path = args.markers if args.markers is not None else fallback
    if path is None:
        if args.source != ["synthetic"]:
            raise CliError("--markers: required for cameras and files (a marker configuration TOML)")
        if not 1 <= args.robots <= 30:
            raise CliError(f"--robots: the built-in markers have 1..30 identities, got {args.robots}")
        return default_markers(args.robots)
    try:
        return load_markers(path)
    except MarkerConfigError as exc:
        raise CliError(f"--markers: {exc}") from None


def _cameras(paths: Sequence[Path]) -> list[CameraModel]:
    cams = []
    for i, path in enumerate(paths):
        try:
            cam = load_camera(path, posed=True)
        except CalibrationError as exc:
            raise CliError(f"--calib: {exc}") from None
        if not cam.name:
            cam = CameraModel(cam.K, cam.dist, cam.image_size, cam.rvec, cam.tvec, name=f"cam{i}")
        cams.append(cam)
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise CliError(f"--calib: camera names repeat ({', '.join(names)}): each file needs its own camera_name")
    return cams


def _open(args: argparse.Namespace) -> tuple[list[CameraModel], MarkerConfig, list[FrameSource], int | None]:
    """Cameras, markers, one frame source per camera and the tick limit for the options."""
    src = args.source
    if src == ["synthetic"]:
        cams = _cameras(args.calib) if args.calib else list(synthetic_rig())
        markers = _markers(args, None)
        if not (math.isfinite(args.speed) and args.speed > 0):
            raise CliError(f"--speed: must be a positive speed in m/s, got {args.speed}")
        renderer = Renderer(markers, rng=args.seed)
        scenes = random_walk(markers.ids, speed=args.speed, period=args.period, rng=args.seed)
        sources = list(synthetic_sources(renderer, cams, scenes, DEGRADATIONS[args.degrade](), rng=args.seed))
        return cams, markers, sources, 100 if args.ticks is None else args.ticks
    if len(src) == 1 and (Path(src[0]) / "rig.yaml").is_file():
        try:
            dataset = load_dataset(src[0])
            sources = [ReplaySource(src[0], name) for name in dataset.cameras]
            cams = _cameras(args.calib) if args.calib else [s.calibration() for s in sources]
        except SourceError as exc:
            raise CliError(f"--source: {exc}") from None
        if len(cams) != len(sources):
            raise CliError(f"--calib: {len(cams)} files for the dataset's {len(sources)} cameras")
        return cams, _markers(args, dataset.markers_path), sources, args.ticks
    if not args.calib:
        for item in src:  # a mistyped source is the fault, not the calibration that would follow it
            if not (item.isdigit() or item.startswith("/dev/") or any(ch in item for ch in "*?[")) and not Path(item).exists():
                raise CliError(f"--source: {item}: no such file, folder or dataset")
        raise CliError("--calib: give one calibration file per camera of --source")
    cams = _cameras(args.calib)
    if len(src) != len(cams):
        raise CliError(f"--source: {len(src)} sources for {len(cams)} calibration files (--calib)")
    markers = _markers(args, None)
    sources: list[FrameSource] = []
    try:
        for cam, item in zip(cams, src, strict=True):
            path = Path(item)
            if item.isdigit():
                sources.append(OpenCVDeviceSource(int(item), width=cam.image_size[0], height=cam.image_size[1], camera=cam.name))
            elif path.is_dir() or any(ch in item for ch in "*?["):
                sources.append(ImageFolderSource(item, camera=cam.name, period=args.period, image_size=cam.image_size))
            elif item.startswith("/dev/"):
                sources.append(OpenCVDeviceSource(item, width=cam.image_size[0], height=cam.image_size[1], camera=cam.name))
            else:
                sources.append(VideoFileSource(path, camera=cam.name, image_size=cam.image_size))
    except SourceError as exc:
        for s in sources:
            s.close()
        device = any(item.isdigit() or item.startswith("/dev/") for item in src)
        raise CliError(f"--source: {exc}", 1 if device else 2) from None
    return cams, markers, sources, args.ticks


# ---------------------------------------------------------------------- outputs


def _text(poses: PoseSet, names: Sequence[str]) -> str:
    h = poses.health
    dis = "-" if math.isnan(h.disagreement_m) else f"{h.disagreement_m * 1e3:.2f} mm"
    head = (
        f"t={poses.t:9.3f} s  robots {len(poses)}  lost {list(poses.lost) or '-'}  "
        f"uncovered {list(h.uncovered) or '-'}  cameras disagree {dis}"
    )
    rows = [
        f"  {int(i):3d}  x={x:+.4f} m  y={y:+.4f} m  theta={math.degrees(th):+7.2f} deg  "
        f"age={a:.2f} s  quality={q:.2f}  seen by {'+'.join(n for b, n in enumerate(names) if c >> b & 1) or '-'}"
        for i, (x, y), th, a, q, c in zip(poses.ids, poses.xy, poses.theta, poses.age, poses.quality, poses.cameras, strict=True)
    ]
    return "\n".join([head, *rows])


def run(args: argparse.Namespace) -> int:
    """Track until the sources end or ``--ticks`` ticks; returns the exit code."""
    if args.ticks is not None and args.ticks < 1:
        raise CliError(f"--ticks: must be at least 1, got {args.ticks}")
    if not (math.isfinite(args.period) and args.period > 0):
        raise CliError(f"--period: must be a positive time in seconds, got {args.period}")
    inputs = [*args.source, *(args.calib or []), *([args.markers] if args.markers else [])]
    for option, out in (("--save", args.save), ("--record", args.record)):
        if out is not None:
            check_output(out, option=option, inputs=inputs, force=True)  # existing files: below
    target = viewer_target(args, overwrite=args.overwrite)
    every = args.record_frames_every
    if every is not None and (args.record is None or every < 1):
        raise CliError(f"--record-frames-every {every}: needs --record and N >= 1")
    cams, markers, sources, limit = _open(args)
    log = None
    recorder = None
    try:
        try:
            tracker = Tracker(cams, markers)
        except VisionError as exc:
            raise CliError(f"--markers/--calib: {exc}") from None
        if target is not None:
            try:
                log = LiveRerunLog(target, cameras=tracker.names, robot_ids=markers.ids,
                                   heading_m=markers.heading_offset_m,
                                   robot_radius_m=KheperaModel().diameter_m / 2)
            except RecordingError as exc:
                raise CliError(f"--save: {exc}") from None
            if target.url is not None:
                print(f"flocklab track: streaming to {target.describe()}", file=sys.stderr)
        # Live cameras deliver at their own rate: take one tick per vision period.
        live = any(isinstance(s, OpenCVDeviceSource) for s in sources)
        if args.record is not None:  # after the test above: the recorder wraps the sources
            recorder, sources = _recorder(args, cams, markers, sources)
        stream = tracker.track(sources, pace=live)
        if limit is not None:
            stream = itertools.islice(stream, limit)
        with Progress(limit or 0, "ticks") as bar:
            for tick, poses in enumerate(stream):
                if args.json_lines:
                    print(json.dumps(poses.to_dict(), allow_nan=False), flush=True)
                else:
                    print(_text(poses, tracker.names), flush=True)
                if log is not None:
                    log.log_poses(tick, poses)
                    log.log_cameras(tick, poses.t, tracker.last)
                if recorder is not None:
                    recorder.record(tick, poses, tracker.last)
                bar.update()
    except SourceError as exc:
        raise CliError(f"--source: {exc}", 1) from None
    except VisionError as exc:
        raise CliError(f"--source/--calib: {exc}", 1) from None
    except BrokenPipeError:
        # The reader went away (``flocklab track ... | head``): stop quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    finally:
        for s in sources:
            s.close()
        if log is not None:
            log.close()
        if recorder is not None:
            recorder.close()
    return 0


def _recorder(args: argparse.Namespace, cams: list[CameraModel], markers: MarkerConfig,
              sources: list[FrameSource]) -> tuple[TrackRecording, list[FrameSource]]:
    """The run recorder of ``--record`` and the sources, tapped when frames are recorded."""
    synthetic = args.source == ["synthetic"]
    config = {"source": list(args.source), "ticks": args.ticks, "period": args.period}
    if synthetic:
        config.update(robots=args.robots, degrade=args.degrade, speed=args.speed)
    try:
        document = markers_document(args.markers, args.robots) if args.markers or synthetic else None
        rec = TrackRecording(
            args.record, track_manifest(config=config, cameras=cams, markers=document,
                                        robots=markers.ids.astype(int).tolist(),
                                        seeds={"synthetic": args.seed} if synthetic else {},
                                        calibration_files=args.calib),
            overwrite=args.overwrite, frames_every=args.record_frames_every)
    except RunExistsError as exc:
        raise CliError(f"--record: {exc} (--overwrite replaces it)") from None
    except RecordingError as exc:
        raise CliError(f"--record: {exc}", 1) from None
    return rec, rec.tap(sources)
