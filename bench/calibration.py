"""Speed of the calibration procedures on rendered 1024x768 views (and on the real dataset).

Run ``.venv/bin/python bench/calibration.py`` (about two minutes). For each board kind it renders
25 views through a known camera with distortion, blur and noise (:mod:`calibration.synthetic`),
then prints the median milliseconds of

* ``detect``: :func:`calibration.detect.detect` on one view (per view, median over all views);
* ``calibrate``: :func:`calibration.intrinsics.calibrate_views` on the 25 detections (with its
  outlier loop and per-view errors);
* ``full``: detection of the 25 views plus the calibration, what ``flocklab calibrate
  intrinsics`` spends on a folder besides reading files;

with the ratio to baselines measured in the same run: for ``detect``, the classic chessboard
detector (``findChessboardCorners`` + ``cornerSubPix``) on the chessboard views; for
``calibrate`` and ``full``, one plain ``cv2.calibrateCamera`` call on the same detections. The
real 640x512 asymmetric-circle dataset (25 views) is timed the same way when ``../shared`` is
there. OpenCV runs on one thread (``cv2.setNumThreads(1)``). Options: ``--views N``,
``--repeat R`` (repeats of the calibration timings).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

# This script is named like the package it measures: keep its own folder off the import path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from calibration import synthetic as syn  # noqa: E402
from calibration.boards import Board  # noqa: E402
from calibration.camera import CameraModel  # noqa: E402
from calibration.detect import Detection, detect, read_image  # noqa: E402
from calibration.intrinsics import calibrate_views  # noqa: E402

SIZE = (1024, 768)
LENS = CameraModel(
    np.array([[820.0, 0.0, 518.0], [0.0, 818.0, 377.0], [0.0, 0.0, 1.0]]),
    np.array([-0.21, 0.08, 0.0006, -0.0004, -0.015]),
    SIZE,
)
BOARDS = {
    "chessboard 9x6": Board("chessboard", 9, 6, 0.03),
    "circles 7x6": Board("circles", 7, 6, 0.03),
    "acircles 4x11": Board("acircles", 4, 11, 0.02),
    "charuco 10x7": Board("charuco", 10, 7, 0.03),
}
DATASET = _HERE.parent.parent / "shared" / "datasets" / "stereo-circles-4x11"


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def median_ms(fn: Callable[[], object], repeat: int) -> float:
    return statistics.median(timed(fn) for _ in range(repeat))


def classic_chessboard(image: np.ndarray, board: Board) -> np.ndarray:
    """The baseline detector: findChessboardCorners then cornerSubPix."""
    found, corners = cv2.findChessboardCorners(image, board.pattern_size)
    if not found:
        raise RuntimeError("classic detector missed a view")
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.001)
    return cv2.cornerSubPix(image, corners, (5, 5), (-1, -1), criteria)


def plain_calibration(dets: list[Detection]) -> None:
    obj = [d.object_points.astype(np.float32) for d in dets]
    img = [d.image_points.astype(np.float32) for d in dets]
    cv2.calibrateCamera(obj, img, dets[0].image_size, None, None)


def row(name: str, ms: float, base: float, note: str = "") -> None:
    print(f"{name:44s} {ms:10.2f} {ms / base:8.2f}  {note}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--views", type=int, default=25, help="views per board (default 25)")
    parser.add_argument("--repeat", type=int, default=3, help="repeats of each calibration timing (default 3)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"rendering {args.views} views of each board at {SIZE[0]}x{SIZE[1]} ...", file=sys.stderr)
    images: dict[str, list[np.ndarray]] = {}
    for name, board in BOARDS.items():
        partial = board.kind == "charuco"
        poses = syn.random_board_poses(board, LENS, args.views, rng=1, partial=partial,
                                       fill=(0.4, 0.8) if partial else (0.25, 0.6))
        images[name] = [syn.render_board(board, LENS, p, blur_sigma=0.7, noise_sigma=2.0, rng=i, supersample=2)
                        for i, p in enumerate(poses)]
    chess = BOARDS["chessboard 9x6"]
    base_detect = statistics.median(timed(lambda im=im: classic_chessboard(im, chess)) for im in images["chessboard 9x6"])
    print(f"{'median ms':>55s} {'ratio':>8s}")
    row("baseline: classic chessboard", base_detect, base_detect, "findChessboardCorners + cornerSubPix, per view")
    detections: dict[str, list[Detection]] = {}
    for name, board in BOARDS.items():
        per_view = []
        detections[name] = []
        for k, im in enumerate(images[name]):
            t0 = time.perf_counter()
            detections[name].append(detect(im, board, name=f"v{k}"))
            per_view.append((time.perf_counter() - t0) * 1e3)
        row(f"detect {name}", statistics.median(per_view), base_detect, "per view")
    print()
    for name, board in BOARDS.items():
        dets = detections[name]
        base = median_ms(lambda dets=dets: plain_calibration(dets), args.repeat)
        cal = median_ms(lambda dets=dets, board=board: calibrate_views(dets, board), args.repeat)
        full = median_ms(lambda name=name, board=board: calibrate_views(
            [detect(im, board) for im in images[name]], board), max(1, args.repeat // 2))
        result = calibrate_views(dets, board)
        row(f"baseline: calibrateCamera {name}", base, base, f"{len(dets)} views")
        row(f"calibrate {name}", cal, base, f"rms {result.rms_px:.3f} px, fx error "
            f"{100 * (result.K[0, 0] / LENS.fx - 1):+.3f} %")
        row(f"full (detect + calibrate) {name}", full, base, f"{len(dets)} views")
    if DATASET.is_dir():
        print()
        board = Board("acircles", 4, 11, 0.02)
        files = sorted(DATASET.glob("left*.jpg"))
        real = [read_image(f) for f in files]
        dets = [detect(im, board, name=f.name) for im, f in zip(real, files, strict=True)]
        base = median_ms(lambda: plain_calibration(dets), args.repeat)
        row("baseline: calibrateCamera real 640x512", base, base, f"{len(dets)} views")
        per_view = statistics.median(timed(lambda im=im: detect(im, board)) for im in real)
        row("detect real acircles 4x11", per_view, base, "per view")
        row("full real (detect + calibrate)", median_ms(lambda: calibrate_views([detect(im, board) for im in real], board),
                                                         args.repeat), base, f"{len(dets)} views")
    return 0


if __name__ == "__main__":
    sys.exit(main())
