"""Where calibration views come from: image files, a folder, a live camera or a video file.

Sources give named 8-bit images; :func:`detect_all` finds the board in each and writes the
annotated images an operator looks at. Library code never prints: long loops take a
``progress(done, total)`` callback.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from calibration.boards import Board
from calibration.detect import Detection, detect, draw_detection
from calibration.errors import CalibrationError, PatternNotFound
from calibration.image_io import opencv_name, write_image_file

ProgressCallback = Callable[[int, int], None]

#: Video file suffixes read frame by frame like a live camera.
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov", ".mjpg", ".mjpeg")

#: Image suffixes read from a folder.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def image_files(folder_or_files: str | PathLike[str] | Iterable[str | PathLike[str]]) -> list[Path]:
    """The image files of a folder (sorted by name), or the given files."""
    if isinstance(folder_or_files, str | PathLike):
        path = Path(folder_or_files)
        if path.is_dir():
            files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise CalibrationError(f"{path}: no image files ({', '.join(IMAGE_SUFFIXES)})")
            return files
        return [path]
    return [Path(p) for p in folder_or_files]


def detect_all(
    images: Iterable[tuple[str, np.ndarray]],
    board: Board,
    *,
    total: int = 0,
    annotate_dir: str | PathLike[str] | None = None,
    progress: ProgressCallback | None = None,
) -> tuple[list[Detection], list[str]]:
    """Detect the board in named images; returns the detections and the names without it.

    With ``annotate_dir``, writes ``<name>.png`` there for every image: the detection drawn, or
    a red cross where the board was not found.
    """
    out_dir = None if annotate_dir is None else Path(annotate_dir)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    found: list[Detection] = []
    missing: list[str] = []
    done = 0
    for name, image in images:
        try:
            det: Detection | None = detect(image, board, name=name)
        except PatternNotFound:
            det = None
            missing.append(name)
        else:
            found.append(det)
        if out_dir is not None:
            stem = Path(name).stem if Path(name).suffix else name.replace(" ", "_")
            write_image_file(out_dir / f"{stem}.png", draw_detection(image, det, board))
        done += 1
        if progress is not None:
            progress(done, max(total, done))
    return found, missing


def capture_views(
    source: int | str | PathLike[str],
    board: Board,
    n_views: int,
    *,
    interval: float = 1.0,
    max_frames: int = 1000,
    progress: ProgressCallback | None = None,
) -> tuple[list[tuple[str, np.ndarray]], int]:
    """Grab frames from a live camera (an index) or a video file until the board was seen in
    ``n_views`` of them.

    Frames are kept at least ``interval`` seconds apart, so the operator can move the board
    between views. A video file ends the capture at its last frame. Returns the frames with the
    board (named ``"camera I frame N"`` or ``"<file> frame N"``) and the number of frames grabbed.

    Raises
    ------
    CalibrationError
        When the camera or file cannot be opened, or a live camera stops giving frames.
    """
    live = isinstance(source, int)
    label = f"camera {source}" if live else Path(source).name
    name = source if live else opencv_name(source)
    if name is None:
        raise CalibrationError(f"{os.fsdecode(os.fspath(source))!r}: the file name is not UTF-8, which OpenCV cannot open: rename the file")
    cap = cv2.VideoCapture(name)
    if not cap.isOpened():
        raise CalibrationError(f"{label}: cannot be opened")
    kept: list[tuple[str, np.ndarray]] = []
    last = -math.inf
    grabbed = 0
    try:
        while len(kept) < n_views and grabbed < max_frames:
            ok, frame = cap.read()
            if not ok or frame is None:
                if not live:
                    break
                raise CalibrationError(f"{label}: no frame after {grabbed} frames")
            grabbed += 1
            now = time.monotonic()
            if now - last < interval:
                continue
            name = f"{label} frame {grabbed}"
            try:
                detect(frame, board, name=name)
            except PatternNotFound:
                continue
            kept.append((name, frame))
            last = now
            if progress is not None:
                progress(len(kept), n_views)
    finally:
        cap.release()
    return kept, grabbed
