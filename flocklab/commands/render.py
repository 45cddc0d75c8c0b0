"""``flocklab render``: write a synthetic frame dataset (frames + truth) to test settings on.

The dataset (layout in ``docs/datasets.md`` and :mod:`vision.dataset`) holds what two (or more)
calibrated cameras see of robots moving on the table, rendered with the marker configuration, with
realistic camera degradations, plus the truth of every frame and the calibration files. The robots
start where :mod:`control.placement` puts them (through :mod:`flocklab.scenes`). ``flocklab track`` and any
other tool can read it back (:class:`vision.sources.ReplaySource`).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.files import load_camera
from calibration.image_io import write_image_file
from control.errors import ConfigError
from flocklab.cli import CliError, seed
from flocklab.commands import add_command
from flocklab.progress import Progress
from flocklab.scenes import random_scene, table_bounds
from vision.dataset import IMAGE_FORMATS, format_rig, frame_name, save_cameras, truth_line
from vision.degrade import Degradations
from vision.errors import MarkerConfigError, VisionError
from vision.marker_files import load_markers, markers_to_toml
from vision.markers import MarkerConfig, default_markers
from vision.motion import circle_motion, random_motion
from vision.render import Renderer
from vision.rig import synthetic_rig
from vision.scene import Distractor, Scene

DEGRADATIONS = {"none": Degradations.none, "realistic": Degradations.realistic, "harsh": Degradations.harsh}
MOTIONS = ("random", "circle", "static")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``render`` sub-command."""
    parser = add_command(
        subparsers, "render",
        description="Render what the calibrated overhead cameras see of robots wearing their markers, "
        "and write the frames, the truth of every frame and the calibration files to a folder.",
    )
    parser.add_argument("-o", "--output", required=True, type=Path,
                        help="dataset folder to create (must be empty or new)")
    parser.add_argument("--robots", type=int, default=None,
                        help="number of robots (default: 7, or every robot of --markers)")
    parser.add_argument("--frames", type=int, default=100, help="frames per camera (default: 100)")
    parser.add_argument("--seed", type=seed, default=0, help="seed of motion, floor texture and noise (default: 0)")
    parser.add_argument("--markers", type=Path, default=None,
                        help="marker configuration TOML (default: the built-in set for --robots robots)")
    parser.add_argument("--calib", type=Path, nargs="+", default=None, metavar="CAM.yaml",
                        help="calibration files of the cameras (default: the synthetic two-camera rig)")
    parser.add_argument("--degrade", choices=sorted(DEGRADATIONS), default="realistic",
                        help="camera degradations: none (exact render), realistic (noise, blur, gradient, "
                        "vignetting, white-balance drift, JPEG q90) or harsh (more of each, motion blur, a Bayer "
                        "sensor, JPEG q75); default: realistic")
    parser.add_argument("--motion", choices=MOTIONS, default="random",
                        help="how the robots move: random (smooth random paths), circle, static (default: random)")
    parser.add_argument("--period", type=float, default=0.1, help="time between frames, seconds (default: 0.1)")
    parser.add_argument("--speed", type=float, default=0.08, help="robot speed, m/s (default: 0.08)")
    parser.add_argument("--table", type=float, nargs=2, default=(1.6, 1.0), metavar=("LENGTH", "WIDTH"),
                        help="table size, metres, centred on the world origin (default: 1.6 1.0)")
    parser.add_argument("--cups", type=int, default=0,
                        help="number of distractor cups (red, a marker colour) standing on the table (default: 0)")
    parser.add_argument("--format", choices=IMAGE_FORMATS, default="png", dest="image_format",
                        help="image file format (default: png, lossless)")
    parser.set_defaults(handler=run)


def _markers(args: argparse.Namespace) -> MarkerConfig:
    if args.markers is None:
        n = 7 if args.robots is None else args.robots
        if not 1 <= n <= 30:
            raise CliError(f"--robots: the built-in markers have 1..30 identities, got {n}")
        return default_markers(n)
    try:
        config = load_markers(args.markers)
    except MarkerConfigError as exc:
        raise CliError(f"--markers: {exc}") from None
    if args.robots is not None:
        if not 1 <= args.robots <= len(config.robots):
            raise CliError(f"--robots: {args.markers} defines {len(config.robots)} robots, got {args.robots}")
        config = dataclasses.replace(config, robots=config.robots[: args.robots])
    return config


def _cameras(args: argparse.Namespace) -> tuple[CameraModel, ...]:
    if args.calib is None:
        return synthetic_rig(table=tuple(args.table))
    cams = []
    for i, path in enumerate(args.calib):
        try:
            cam = load_camera(path, posed=True)
        except CalibrationError as exc:
            raise CliError(f"--calib: {exc}") from None
        if not cam.name:
            cam = dataclasses.replace(cam, name=f"cam{i}")
        cams.append(cam)
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise CliError(f"--calib: camera names repeat ({', '.join(names)}): each file needs its own camera_name")
    return tuple(cams)


def _cups(
    n: int, args: argparse.Namespace, scenes: list[Scene], rng: np.random.Generator
) -> tuple[Distractor, ...]:
    """``n`` red cups placed where no robot ever comes closer than 0.1 m."""
    if n <= 0:
        return ()
    all_xy = np.concatenate([w.xy for w in scenes]) if scenes else np.empty((0, 2))
    half = np.array(args.table) / 2 - 0.06
    cups: list[Distractor] = []
    for _ in range(2000):
        if len(cups) == n:
            break
        p = rng.uniform(-half, half)
        far_from_robots = all_xy.shape[0] == 0 or np.min(np.hypot(*(all_xy - p).T)) > 0.1
        far_from_cups = all(math.hypot(p[0] - c.xy[0], p[1] - c.xy[1]) > 0.12 for c in cups)
        if far_from_robots and far_from_cups:
            cups.append(Distractor("cup", (float(p[0]), float(p[1])), 0.04, 0.10, (40, 40, 200)))
    if len(cups) < n:
        raise CliError(f"--cups: found room for only {len(cups)} cups away from the robots' paths")
    return tuple(cups)


def _scenes(args: argparse.Namespace, markers: MarkerConfig, rng: np.random.Generator) -> list[Scene]:
    ids = markers.ids
    n = ids.shape[0]
    try:
        if args.motion == "random":
            start = random_scene(ids, table=args.table, rng=rng)
            stream = random_motion(start, period=args.period, speed=args.speed, rng=rng)
        elif args.motion == "circle":
            radius = max(0.25, 0.12 * n / math.pi)
            if radius > min(args.table) / 2 - 0.06:
                raise CliError(
                    f"--motion circle: {n} robots need a circle of {radius:.2f} m, more than the table holds"
                )
            stream = circle_motion(n, ids=ids, radius=radius, period=args.period, speed=args.speed,
                                   bounds=table_bounds(args.table))
        else:
            still = random_scene(ids, table=args.table, rng=rng)
            stream = (dataclasses.replace(still, t=k * args.period) for k in itertools.count())
        return list(itertools.islice(stream, args.frames))
    except (ConfigError, VisionError) as exc:
        raise CliError(f"--robots: {exc}") from None


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_dataset(out: Path, args: argparse.Namespace, markers: MarkerConfig, cameras: tuple[CameraModel, ...],
                   scenes: list[Scene], renderer: Renderer, degradations: Degradations,
                   noise: list[np.random.Generator]) -> None:
    """Write the whole dataset into the (new, empty) folder ``out``."""
    for cam in cameras:
        (out / "frames" / cam.name).mkdir(parents=True)
    save_cameras(out, cameras)
    (out / "markers.toml").write_text(markers_to_toml(markers), encoding="utf-8")
    info = {"seed": args.seed, "robots": len(markers.robots), "motion": args.motion, "degrade": args.degrade,
            "speed_m_s": args.speed, "table_m": list(args.table), "cups": args.cups}
    (out / "rig.yaml").write_text(
        format_rig([c.name for c in cameras], args.frames, args.period, args.image_format, info), encoding="utf-8"
    )
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if args.image_format == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    try:
        with (out / "truth.jsonl").open("w", encoding="utf-8") as truth_file, Progress(args.frames, "frames") as bar:
            for k, scene in enumerate(scenes):
                truths = []
                for cam, gen in zip(cameras, noise, strict=True):
                    frame = renderer.render(cam, scene, degradations, gen)
                    path = out / "frames" / cam.name / frame_name(k, args.image_format)
                    write_image_file(path, frame.image, params)
                    truths.append(frame.truth)
                truth_file.write(truth_line(k, truths) + "\n")
                bar.update_to(k + 1, args.frames)
    except VisionError as exc:
        raise CliError(str(exc), 2) from None


def run(args: argparse.Namespace) -> int:
    """Render the dataset; returns the exit code."""
    if args.frames < 1:
        raise CliError(f"--frames: must be at least 1, got {args.frames}")
    if not (args.period > 0 and math.isfinite(args.period)):
        raise CliError(f"--period: must be a positive number of seconds, got {args.period}")
    if not args.speed >= 0:
        raise CliError(f"--speed: must be >= 0 m/s, got {args.speed}")
    if not all(math.isfinite(v) for v in args.table) or min(args.table) <= 0.2:
        raise CliError(f"--table: both sides must exceed 0.2 m, got {args.table[0]} x {args.table[1]}")
    if args.cups < 0:
        raise CliError(f"--cups: must be >= 0, got {args.cups}")
    out: Path = args.output
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise CliError(f"--output: {out} exists and is not an empty folder")
    markers = _markers(args)
    cameras = _cameras(args)
    seeds = np.random.default_rng(args.seed).spawn(3)
    scenes = _scenes(args, markers, seeds[0])
    cups = _cups(args.cups, args, scenes, seeds[0])
    if cups:
        scenes = [dataclasses.replace(w, distractors=cups) for w in scenes]
    degradations = DEGRADATIONS[args.degrade]()
    try:
        renderer = Renderer(markers, table=tuple(args.table), rng=seeds[1])
    except VisionError as exc:
        raise CliError(f"--table: {exc}") from None
    noise = seeds[2].spawn(len(cameras))
    # Everything goes to a hidden folder beside the output, renamed into place when complete: an
    # interrupted or failed render leaves no half dataset behind.
    if not out.parent.is_dir():
        raise CliError(f"--output: {out}: folder {out.parent} does not exist")
    try:
        work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    except OSError as exc:
        raise CliError(f"--output: cannot write to {out.parent}: {exc.strerror or exc}", 1) from None
    try:
        _write_dataset(work, args, markers, cameras, scenes, renderer, degradations, noise)
        work.chmod(0o777 & ~_umask())  # mkdtemp's 0700 would hide the dataset from the lab's other accounts
        if out.exists():
            out.rmdir()  # empty: checked above
        work.rename(out)
    except OSError as exc:
        shutil.rmtree(work, ignore_errors=True)
        raise CliError(f"--output: cannot write to {out}: {exc.strerror or exc}", 1) from None
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    print(f"wrote {args.frames} frames x {len(cameras)} cameras ({', '.join(c.name for c in cameras)}) to {out}")
    return 0
