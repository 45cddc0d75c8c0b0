"""The steps of ``flocklab calibrate`` (:mod:`flocklab.commands.calibrate` holds its parser): each
reads its inputs, calls :mod:`calibration`, writes the file the library formats and prints a
summary (text, or one JSON object with ``--json``). Library errors become one-line
:class:`~flocklab.cli.CliError` naming the option, file or field.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from calibration.boards import Board, board_from_options, floor_board_pose
from calibration.camera import CameraModel
from calibration.check import check_board, check_markers, check_overlap_board, check_overlap_markers
from calibration.colour_calibration import calibrate_colours
from calibration.colour_regions import Region, load_regions
from calibration.colours import format_colours, save_colours
from calibration.detect import read_image
from calibration.errors import CalibrationError, CalibrationFileError
from calibration.extrinsics import ExtrinsicsResult, pose_from_board, pose_from_markers
from calibration.fiducials import FloorSurvey, load_survey
from calibration.files import format_camera, load_camera_with_meta, save_camera
from calibration.image_io import read_image_file
from calibration.intrinsics import IntrinsicsOptions, IntrinsicsResult, calibrate_images, calibrate_views
from calibration.meta import CalibrationMeta
from calibration.ros_camera_info import format_camera_info, save_camera_info
from calibration.stereo import relative_pose_from_images
from calibration.views import VIDEO_SUFFIXES, capture_views, detect_all, image_files
from flocklab.cli import CliError
from flocklab.outputs import check_output, write_or_rescue
from flocklab.progress import Progress

CALIBRATION_SUFFIXES = (".yaml", ".yml")


# ------------------------------------------------------------------------------------- helpers
def _board(args: argparse.Namespace) -> Board | None:
    given = [args.pattern is not None, args.size is not None, args.spacing is not None]
    if not any(given):
        return None
    if not all(given):
        missing = [o for o, g in zip(("--pattern", "--size", "--spacing"), given, strict=True) if not g]
        raise CliError(f"{missing[0]}: a board needs --pattern, --size and --spacing")
    try:
        return board_from_options(args.pattern, args.size, args.spacing, marker_mm=args.marker,
                                  dictionary=args.dictionary, legacy=args.legacy)
    except CalibrationError as exc:
        raise CliError(f"board options: {exc}") from None


def _progress(label: str, total: int) -> Progress:
    return Progress(total, label)


def _finite(value: Any, where: str, bad: list[str]) -> Any:
    """``value`` with every non-finite number replaced by ``None`` (JSON has none), noted in ``bad``."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        bad.append(f"{where} = {value}")
        return None
    if isinstance(value, dict):
        return {k: _finite(v, f"{where}.{k}" if where else str(k), bad) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v, f"{where}[{i}]", bad) for i, v in enumerate(value)]
    return value


def _print_json(obj: dict[str, Any]) -> None:
    """Print ``obj`` as one JSON object; a non-finite figure becomes ``null`` and is named on stderr."""
    bad: list[str] = []
    clean = _finite(obj, "", bad)
    if bad:
        print(f"warning: not finite, written as null: {', '.join(bad)}", file=sys.stderr)
    print(json.dumps(clean, allow_nan=False, default=_json_default))


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {value!r}")


def _load(path: str) -> tuple[CameraModel, CalibrationMeta]:
    try:
        return load_camera_with_meta(path)
    except CalibrationFileError as exc:
        raise CliError(str(exc)) from None


def _image(path: str) -> np.ndarray:
    try:
        return read_image(path)
    except CalibrationError as exc:
        raise CliError(str(exc)) from None


def _survey(path: str) -> FloorSurvey:
    try:
        return load_survey(path)
    except CalibrationError as exc:
        raise CliError(str(exc)) from None


def _mm(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x * 1000:.2f} mm"


# ----------------------------------------------------------------------------------- intrinsics
def _options(args: argparse.Namespace) -> IntrinsicsOptions:
    pp = None
    if args.fix_principal_point not in (None, "centre", "center"):
        try:
            cx, cy = (float(v) for v in args.fix_principal_point.split(","))
        except ValueError:
            raise CliError(f"--fix-principal-point {args.fix_principal_point!r}: expected CX,CY in pixels") from None
        pp = (cx, cy)
    try:
        return IntrinsicsOptions(
            fix_aspect_ratio=args.fix_aspect_ratio,
            fix_principal_point=args.fix_principal_point is not None,
            principal_point=pp,
            zero_tangent_dist=args.zero_tangent_dist,
            radial=args.radial,
            outlier_factor=args.outlier_factor,
            point_outlier_factor=args.reject_points,
        )
    except CalibrationError as exc:
        option = {"radial": "--radial", "outlier_factor": "--outlier-factor",
                  "principal_point": "--fix-principal-point",
                  "point_outlier_factor": "--reject-points"}.get(str(exc).split(":")[0], "options")
        raise CliError(f"{option}: {exc}") from None


def _annotate_dir(path: str | None) -> None:
    """Create ``--annotate``'s folder before the work (a folder that cannot be made is an option error)."""
    if path is None:
        return
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"--annotate {path}: cannot create the folder ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise CliError(f"--annotate {path}: cannot write into the folder (permission denied)")


def run_intrinsics(args: argparse.Namespace) -> int:
    """``calibrate intrinsics``: detect, calibrate, write the file, report."""
    board = _board(args)
    if board is None:
        raise CliError("--pattern: required")
    options = _options(args)
    single: str = args.source[0] if len(args.source) == 1 else ""
    live = single.isdigit() and not Path(single).exists()
    video = bool(single) and Path(single).suffix.lower() in VIDEO_SUFFIXES
    if live or video:
        if args.views < options.min_views:
            raise CliError(f"--views {args.views}: need at least {options.min_views}")
        if video and not Path(single).is_file():
            raise CliError(f"{single}: no such video file")
    else:
        for s in args.source:
            if not Path(s).exists():
                raise CliError(f"{s}: no such image file or folder")
    check_output(args.output, option="-o", inputs=[] if live else args.source, force=args.force)
    _annotate_dir(args.annotate)
    try:
        if live or video:
            with _progress("views", args.views) as bar:
                frames, grabbed = capture_views(int(single) if live else single, board, args.views,
                                                interval=args.interval, progress=bar.update_to)
            found, missing = detect_all(frames, board, total=len(frames), annotate_dir=args.annotate)
            result = calibrate_views(found, board, options, views_total=grabbed, not_found=missing)
        else:
            sources: Any = args.source[0] if len(args.source) == 1 else args.source
            files = image_files(sources)
            with _progress("images", len(files)) as bar:
                result = calibrate_images(files, board, options, annotate_dir=args.annotate,
                                          progress=bar.update_to)
    except CalibrationError as exc:
        code = 1 if live else 2
        raise CliError(str(exc), code) from None
    name = args.name or Path(args.output).stem
    _save(args.output, result.camera_model(name), result.meta())
    if args.json:
        _print_json({**result.summary(), "output": args.output})
    else:
        _print_intrinsics(result, args.output)
    return 0


def _save(output: str, camera: CameraModel, meta: CalibrationMeta) -> None:
    """Write a calibration file for ``-o`` (checked before the work); if that fails, rescue the result."""
    write_or_rescue(output, format_camera(camera, meta), lambda: save_camera(output, camera, meta), option="-o")


def _print_intrinsics(r: IntrinsicsResult, output: str) -> None:
    print(f"board        {r.board.describe()}")
    print(f"views        {r.views_used} used of {r.views_total} "
          f"({len(r.rejected)} rejected as outliers, {len(r.not_found)} without the board)")
    if r.points_rejected:
        print(f"points       {r.points_rejected} dropped as outliers")
    print(f"rms          {r.rms_px:.4f} px (mean point error {r.mean_error_px:.4f} px)")
    print(f"fx fy        {r.K[0, 0]:.3f} {r.K[1, 1]:.3f} px")
    print(f"cx cy        {r.K[0, 2]:.3f} {r.K[1, 2]:.3f} px")
    print(f"dist         {' '.join(f'{d:.6g}' for d in r.dist)}")
    print(f"per view     {' '.join(f'{e:.3f}' for e in r.per_view_errors_px)} px")
    for line in r.warnings:
        print(f"warning: {line}", file=sys.stderr)
    print(f"wrote        {output}")


# ----------------------------------------------------------------------------------- extrinsics
def run_extrinsics(args: argparse.Namespace) -> int:
    """``calibrate extrinsics``: the camera's pose from floor fiducials."""
    check_output(args.output, option="-o", inputs=[args.image, *([args.markers] if args.markers else [])],
                 force=args.force, may_replace=[args.calibration])
    model, meta = _load(args.calibration)
    image = _image(args.image)
    if (image.shape[1], image.shape[0]) != model.image_size:
        raise CliError(f"{args.image}: image is {image.shape[1]}x{image.shape[0]}, the calibration "
                       f"{args.calibration} is for {model.image_size[0]}x{model.image_size[1]}")
    if (args.markers is None) == (args.board_pose is None):
        raise CliError("--markers / --board-pose: give exactly one of them")
    hold_out = None
    if args.hold_out is not None:
        try:
            hold_out = tuple(int(v) for v in args.hold_out.split(","))
        except ValueError:
            raise CliError(f"--hold-out {args.hold_out!r}: expected comma-separated marker ids") from None
    try:
        if args.markers is not None:
            survey = _survey(args.markers)
            result = pose_from_markers(model, image, survey, hold_out=hold_out, name=Path(args.image).name)
            target = survey.spec()
        else:
            board = _board(args)
            if board is None:
                raise CliError("--board-pose: give the board with --pattern charuco --size --spacing")
            try:
                x, y, yaw = (float(v) for v in args.board_pose.split(","))
            except ValueError:
                raise CliError(f"--board-pose {args.board_pose!r}: expected X,Y,YAW (mm, mm, degrees)") from None
            pose = floor_board_pose(x / 1000.0, y / 1000.0, math.radians(yaw))
            result = pose_from_board(model, image, board, pose, name=Path(args.image).name)
            target = board.spec()
    except CalibrationError as exc:
        raise CliError(str(exc)) from None
    _save(args.output, result.camera, result.meta(meta, target))
    if args.json:
        _print_json({**result.summary(), "output": args.output})
    else:
        _print_extrinsics(result, args.output)
    return 0


def _print_extrinsics(r: ExtrinsicsResult, output: str) -> None:
    c = r.camera.center
    e = r.held_out_errors_m
    print(f"points       {r.n_points} fitted, reprojection rms {r.rms_px:.4f} px")
    print(f"camera at    x {c[0]:.4f} y {c[1]:.4f} z {c[2]:.4f} m (world frame)")
    if e.size:
        print(f"held out     {e.size} floor points: rms {_mm(float(np.sqrt(np.mean(e**2))))}, max {_mm(float(e.max()))}")
    for line in r.warnings:
        print(f"warning: {line}", file=sys.stderr)
    print(f"wrote        {output}")


# --------------------------------------------------------------------------------------- stereo
def run_stereo(args: argparse.Namespace) -> int:
    """``calibrate stereo``: camera 1's pose relative to camera 0."""
    board = _board(args)
    if board is None:
        raise CliError("--pattern: required")
    if args.output:
        check_output(args.output, option="-o", inputs=[args.calibration0, *args.images0, *args.images1],
                     force=args.force, may_replace=[args.calibration1])
    cam0, _ = _load(args.calibration0)
    cam1, meta1 = _load(args.calibration1)
    try:
        files0 = image_files(args.images0[0] if len(args.images0) == 1 else args.images0)
        files1 = image_files(args.images1[0] if len(args.images1) == 1 else args.images1)
        for f in (*files0, *files1):
            if not f.exists():
                raise CliError(f"{f}: no such image file")
        with _progress("pairs", len(files0)) as bar:
            result, skipped = relative_pose_from_images(files0, files1, board, cam0, cam1, progress=bar.update_to)
    except CalibrationError as exc:
        raise CliError(str(exc)) from None
    if args.output:
        _save(args.output, result.camera1_in_camera0_frame(cam1),
              result.camera1_meta(meta1, cam0.name or args.calibration0))
    summary = result.summary()
    summary["skipped"] = skipped
    if args.json:
        _print_json(summary)
    else:
        print(f"pairs        {len(result.pairs)} used, {len(skipped)} skipped")
        print(f"baseline     {result.baseline_m * 1000:.2f} mm  (T = {' '.join(f'{v * 1000:.2f}' for v in result.T)} mm)")
        print(f"rotation     {result.angle_deg:.3f} deg")
        print(f"rms          {result.rms_px:.4f} px")
        print(f"per pair     baseline spread {summary['baseline_spread_mm']:.2f} mm, "
              f"rotation within {summary['angle_spread_deg']:.3f} deg")
    return 0


# -------------------------------------------------------------------------------------- colours
def _regions(path: str) -> dict[str, list[Region]]:
    try:
        return load_regions(path)
    except CalibrationError as exc:
        raise CliError(f"--regions: {exc}") from None


def run_colours(args: argparse.Namespace) -> int:
    """``calibrate colours``: thresholds per marker colour, with the pair margins."""
    check_output(args.output, option="-o", inputs=[args.image, args.regions], force=args.force)
    image = read_image_file(args.image, cv2.IMREAD_COLOR)
    if image is None:
        raise CliError(f"{args.image}: not a readable image")
    regions = _regions(args.regions)
    try:
        result = calibrate_colours(image, regions, min_margin_deg=args.min_margin, image_name=str(args.image))
    except CalibrationError as exc:
        raise CliError(f"{args.regions}: {exc}") from None
    write_or_rescue(args.output, format_colours(result.classes, result.margins),
                    lambda: save_colours(args.output, result.classes, result.margins), option="-o")
    if args.json:
        _print_json({**result.summary(), "output": args.output})
    else:
        for n, c in result.classes.items():
            print(f"{n:12s} hue {c.hue_deg:6.1f} +- {c.hue_tol_deg:5.1f} deg  sat >= {c.sat_min:.2f}  "
                  f"val >= {c.val_min:.2f}  ({result.pixels[n]} px)")
        for (a, b), m in result.margins.items():
            print(f"margin       {a}/{b}: {m:.1f} deg")
        for line in result.warnings:
            print(f"warning: {line}", file=sys.stderr)
        print(f"wrote        {args.output}")
    return 0


# ---------------------------------------------------------------------------------------- check
def run_check(args: argparse.Namespace) -> int:
    """``calibrate check``: residuals per image, and two cameras' agreement per image pair."""
    calibs = [p for p in args.paths if Path(p).suffix.lower() in CALIBRATION_SUFFIXES]
    images = [p for p in args.paths if Path(p).suffix.lower() not in CALIBRATION_SUFFIXES]
    if args.paths[: len(calibs)] != calibs:
        raise CliError("paths: give the calibration files first, then the images")
    if not 1 <= len(calibs) <= 2:
        raise CliError(f"paths: give one or two calibration files, got {len(calibs)}")
    if not images:
        raise CliError("paths: give at least one image")
    if len(calibs) == 2 and len(images) % 2:
        raise CliError(f"paths: with two calibration files give images in pairs, got {len(images)} images")
    board = _board(args)
    if (args.markers is None) == (board is None):
        raise CliError("--markers / --pattern: give exactly one of them")
    survey = None if args.markers is None else _survey(args.markers)
    cams = [_load(c)[0] for c in calibs]
    per_image: list[dict[str, object]] = []
    agreements: list[dict[str, object]] = []
    with _progress("images", len(images)) as bar:
        for k, path in enumerate(images):
            cam = cams[k % len(cams)]
            img = _image(path)
            if (img.shape[1], img.shape[0]) != cam.image_size:
                raise CliError(f"{path}: image is {img.shape[1]}x{img.shape[0]}, its calibration is for "
                               f"{cam.image_size[0]}x{cam.image_size[1]}")
            name = Path(path).name
            try:
                res = check_markers(cam, img, survey, name=name) if survey is not None else check_board(cam, img, board, name=name)  # type: ignore[arg-type]
            except CalibrationError as exc:
                raise CliError(str(exc)) from None
            entry = res.summary()
            entry["camera"] = cam.name
            per_image.append(entry)
            if len(cams) == 2 and k % 2 == 1:
                names = (Path(images[k - 1]).name, name)
                img0 = _image(images[k - 1])
                try:
                    agree = (check_overlap_markers(cams[0], img0, cams[1], img, survey, names=names)
                             if survey is not None else check_overlap_board(cams[0], img0, cams[1], img, board, names=names))  # type: ignore[arg-type]
                except CalibrationError as exc:
                    raise CliError(str(exc)) from None
                agreements.append(agree.summary())
            bar.update_to(k + 1)
    if args.json:
        _print_json({"images": per_image, "agreement": agreements})
        return 0
    for e in per_image:
        line = f"{e['image']:24s} {e['camera']:8s} {e['points']:4d} points  rms {e['rms']:.4f} px  max {e['max']:.4f} px"
        if "floor_rms_mm" in e:
            line += f"  floor rms {e['floor_rms_mm']:.2f} mm max {e['floor_max_mm']:.2f} mm"
        print(line)
    for a in agreements:
        imgs = a["images"]
        print(f"agreement    {imgs[0]} + {imgs[1]}: {a['points']} points, rms {a['rms_mm']:.2f} mm, max {a['max_mm']:.2f} mm")  # type: ignore[index]
    return 0


# --------------------------------------------------------------------------------------- export
def run_export(args: argparse.Namespace) -> int:
    """``calibrate export --ros``: the intrinsics as ROS camera_info YAML."""
    check_output(args.output, option="-o", inputs=[args.calibration], force=args.force)
    model, meta = _load(args.calibration)
    try:
        text = format_camera_info(model, meta)
    except CalibrationError as exc:
        raise CliError(f"{args.calibration}: {exc}") from None
    write_or_rescue(args.output, text, lambda: save_camera_info(args.output, model, meta), option="-o")
    if args.json:
        _print_json({"input": args.calibration, "output": args.output, "format": "ros camera_info"})
    else:
        print(f"wrote        {args.output} (ROS camera_info)")
    return 0
