"""Intrinsic calibration from views of a board: images, a folder, a live camera or a video.

The procedure: detect the board in every view (:mod:`calibration.detect`), calibrate with
``cv2.calibrateCameraExtended`` (per-view RMS errors), optionally drop single points far above
the RMS, reject the worst view while its error is far above the median of the others and
recalibrate (one view at a time, so one bad view cannot drag good ones out), check how well the
views cover the image (a grid of cells), and report.

All errors are in pixels, OpenCV's convention (centre of the top-left pixel at ``(0, 0)``). The
RMS is ``sqrt(sum of squared point residuals / number of points)``, what ``calibrateCamera``
returns; :attr:`IntrinsicsResult.mean_error_px` is the mean point residual, which some tools call
the "average reprojection error".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from os import PathLike

import cv2
import numpy as np

from calibration.boards import Board
from calibration.camera import CameraModel
from calibration.detect import Detection, read_image
from calibration.errors import CalibrationError
from calibration.meta import CalibrationMeta
from calibration.views import ProgressCallback, detect_all, image_files

#: Fewest points a view keeps after outlier points are dropped.
MIN_VIEW_POINTS = 6


@dataclass(frozen=True)
class IntrinsicsOptions:
    """Model constraints and the outlier policy.

    Parameters
    ----------
    fix_aspect_ratio:
        Keep ``fx / fy`` at the initial guess's ratio, which is 1 here
        (``CALIB_FIX_ASPECT_RATIO``).
    fix_principal_point:
        Keep the principal point at :attr:`principal_point`, or at the image centre
        ``((w - 1) / 2, (h - 1) / 2)`` in our pixel convention when that is ``None``.
    principal_point:
        ``(cx, cy)`` pixels for ``fix_principal_point`` (e.g. ``(w / 2, h / 2)``, the centre in
        the convention where the image spans ``[0, w]``).
    zero_tangent_dist:
        No tangential distortion (p1 = p2 = 0).
    radial:
        Number of radial terms k1..k6 (0 to 6); 4 or more uses OpenCV's rational model.
    outlier_factor:
        A view is an outlier when its RMS exceeds ``outlier_factor`` times the median of the
        views' RMS (and :attr:`outlier_floor_px`).
    outlier_floor_px:
        Views below this RMS, and points below this residual, are never rejected (a perfect set
        has a tiny median).
    point_outlier_factor:
        When set, points whose residual exceeds this many times the overall RMS (and
        :attr:`outlier_floor_px`) are dropped from their view and the calibration is repeated
        (ChArUco corners next to a marker on a steep view can be off by a pixel). ``None``: keep
        every point of the views kept.
    min_views:
        Least number of views to calibrate on, duplicates counted once.
    duplicate_px:
        Two views are the same view (a static video, one image given twice) when the board points
        they share lie within this RMS distance of each other, pixels.
    coverage_cells:
        ``(columns, rows)`` grid of image cells checked for coverage.
    """

    fix_aspect_ratio: bool = False
    fix_principal_point: bool = False
    principal_point: tuple[float, float] | None = None
    zero_tangent_dist: bool = False
    radial: int = 3
    outlier_factor: float = 3.0
    outlier_floor_px: float = 0.25
    point_outlier_factor: float | None = None
    min_views: int = 4
    coverage_cells: tuple[int, int] = (4, 4)
    duplicate_px: float = 2.0

    def __post_init__(self) -> None:
        if not 0 <= int(self.radial) <= 6 or int(self.radial) != self.radial:
            raise CalibrationError(f"radial: {self.radial} must be a whole number from 0 to 6")
        if self.principal_point is not None and not self.fix_principal_point:
            raise CalibrationError("principal_point: only used with fix_principal_point")
        if not self.outlier_factor > 1:
            raise CalibrationError(f"outlier_factor: {self.outlier_factor} must be above 1")
        if self.point_outlier_factor is not None and not self.point_outlier_factor > 1:
            raise CalibrationError(f"point_outlier_factor: {self.point_outlier_factor} must be above 1")
        if self.min_views < 3:
            raise CalibrationError(f"min_views: {self.min_views} must be at least 3")
        if min(self.coverage_cells) < 1:
            raise CalibrationError(f"coverage_cells: {self.coverage_cells} must be positive")
        if not (math.isfinite(self.duplicate_px) and self.duplicate_px >= 0):
            raise CalibrationError(f"duplicate_px: {self.duplicate_px} must be a finite number of pixels >= 0")
        if self.principal_point is not None and not all(math.isfinite(c) for c in self.principal_point):
            raise CalibrationError(f"principal_point: {self.principal_point} must be finite pixels")

    def cv_flags(self) -> int:
        """The ``cv2.CALIB_*`` flags."""
        flags = 0
        if self.fix_aspect_ratio:
            flags |= cv2.CALIB_FIX_ASPECT_RATIO
        if self.fix_principal_point:
            flags |= cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_USE_INTRINSIC_GUESS
        if self.zero_tangent_dist:
            flags |= cv2.CALIB_ZERO_TANGENT_DIST
        if self.radial >= 4:
            flags |= cv2.CALIB_RATIONAL_MODEL
        fixed = (cv2.CALIB_FIX_K1, cv2.CALIB_FIX_K2, cv2.CALIB_FIX_K3, cv2.CALIB_FIX_K4,
                 cv2.CALIB_FIX_K5, cv2.CALIB_FIX_K6)
        top = 6 if self.radial >= 4 else 3
        for k in range(int(self.radial), top):
            flags |= fixed[k]
        return flags

    def names(self) -> tuple[str, ...]:
        """The constraints as lower-case names, for calibration files."""
        out = []
        if self.fix_aspect_ratio:
            out.append("fix_aspect_ratio")
        if self.fix_principal_point:
            out.append("fix_principal_point")
        if self.zero_tangent_dist:
            out.append("zero_tangent_dist")
        if self.radial >= 4:
            out.append("rational_model")
        out.append(f"radial_{int(self.radial)}")
        return tuple(out)

    def initial_matrix(self, image_size: tuple[int, int], detections: Sequence[Detection]) -> np.ndarray | None:
        """The initial camera matrix, when the constraints need one (else ``None``)."""
        if not self.fix_principal_point:
            return None
        w, h = image_size
        cx, cy = self.principal_point if self.principal_point is not None else ((w - 1) / 2, (h - 1) / 2)
        # a focal-length guess from OpenCV's own initialisation, then the fixed principal point
        K0 = cv2.initCameraMatrix2D(
            [d.object_points.astype(np.float32) for d in detections],
            [d.image_points.astype(np.float32) for d in detections],
            image_size,
            1.0 if self.fix_aspect_ratio else 0.0,
        )
        f = float(np.sqrt(K0[0, 0] * K0[1, 1]))
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class IntrinsicsResult:
    """The outcome of an intrinsic calibration.

    Attributes
    ----------
    K, dist:
        Camera matrix (pixels) and distortion coefficients (OpenCV order).
    image_size:
        ``(width, height)`` pixels.
    rms_px:
        RMS reprojection error over every point of the views used, pixels.
    mean_error_px:
        Mean point reprojection error (same points), pixels.
    per_view_errors_px:
        RMS error of each view used, pixels.
    views:
        Names of the views used.
    rejected:
        ``(name, rms_px)`` of the views rejected as outliers, in order of rejection (their
        error in the calibration they were rejected from).
    not_found:
        Names of the views where the board was not found.
    points_rejected:
        Points dropped as outliers (with :attr:`IntrinsicsOptions.point_outlier_factor`).
    views_total:
        Every view offered (found or not).
    coverage:
        ``(rows, columns)`` bool grid: image cells holding at least one detected point.
    warnings:
        Lines for the operator (uncovered cells, rejected views, few views).
    board, options:
        What the calibration used.
    rvecs, tvecs:
        Board pose of each view used, board to camera (radians, metres), ``(n, 3)``.
    """

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float
    mean_error_px: float
    per_view_errors_px: np.ndarray
    views: tuple[str, ...]
    rejected: tuple[tuple[str, float], ...]
    not_found: tuple[str, ...]
    points_rejected: int
    views_total: int
    coverage: np.ndarray
    warnings: tuple[str, ...]
    board: Board
    options: IntrinsicsOptions
    rvecs: np.ndarray = field(repr=False)
    tvecs: np.ndarray = field(repr=False)

    @property
    def views_used(self) -> int:
        """Number of views the final calibration used."""
        return len(self.views)

    def camera_model(self, name: str = "") -> CameraModel:
        """The calibrated camera, without extrinsics."""
        return CameraModel(self.K, self.dist, self.image_size, name=name)

    def meta(self) -> CalibrationMeta:
        """What a calibration file records about this calibration."""
        return CalibrationMeta(
            board=self.board.spec(),
            flags=self.options.names(),
            rms_px=self.rms_px,
            per_view_errors_px=tuple(float(e) for e in self.per_view_errors_px),
            views=self.views,
            views_rejected=tuple(n for n, _ in self.rejected) + self.not_found,
        )

    def summary(self) -> dict[str, object]:
        """A JSON-ready summary (the CLI's ``--json``)."""
        return {
            "rms": self.rms_px,
            "mean_error": self.mean_error_px,
            "fx": float(self.K[0, 0]),
            "fy": float(self.K[1, 1]),
            "cx": float(self.K[0, 2]),
            "cy": float(self.K[1, 2]),
            "dist": [float(d) for d in self.dist],
            "image_size": list(self.image_size),
            "views_total": self.views_total,
            "views_used": self.views_used,
            "views": list(self.views),
            "per_view_errors": [float(e) for e in self.per_view_errors_px],
            "rejected": [{"view": n, "rms": e} for n, e in self.rejected],
            "not_found": list(self.not_found),
            "points_rejected": self.points_rejected,
            "flags": list(self.options.names()),
            "board": self.board.describe(),
            "warnings": list(self.warnings),
        }


def _residuals(d: Detection, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    proj, _ = cv2.projectPoints(d.object_points, rvec, tvec, K, dist)
    return np.linalg.norm(proj.reshape(-1, 2) - d.image_points, axis=1)


def _dist_length(options: IntrinsicsOptions) -> int:
    return 8 if options.radial >= 4 else 5


def _calibrate_once(
    detections: Sequence[Detection], image_size: tuple[int, int], options: IntrinsicsOptions
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    obj = [d.object_points.astype(np.float32).reshape(-1, 1, 3) for d in detections]
    img = [d.image_points.astype(np.float32).reshape(-1, 1, 2) for d in detections]
    K0 = options.initial_matrix(image_size, detections)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        rms, K, dist, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(
            obj, img, image_size, K0, np.zeros(_dist_length(options)), flags=options.cv_flags(),
            criteria=criteria,
        )
    except cv2.error as exc:
        raise CalibrationError(f"calibration failed on {len(detections)} views: {exc.err}") from None
    return (
        float(rms), K, dist.ravel()[: _dist_length(options)].copy(),
        np.asarray(rvecs, dtype=np.float64).reshape(-1, 3), np.asarray(tvecs, dtype=np.float64).reshape(-1, 3),
        np.asarray(per_view, dtype=np.float64).ravel(),
    )


def coverage_grid(detections: Sequence[Detection], image_size: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """``(rows, columns)`` bool: which cells of the image hold at least one detected point."""
    cols, rows = cells
    w, h = image_size
    grid = np.zeros((rows, cols), dtype=bool)
    if detections:
        pts = np.concatenate([d.image_points for d in detections])
        i = np.clip(((pts[:, 1] + 0.5) / h * rows).astype(int), 0, rows - 1)
        j = np.clip(((pts[:, 0] + 0.5) / w * cols).astype(int), 0, cols - 1)
        grid[i, j] = True
    return grid


def duplicate_views(views: Sequence[Detection], tolerance_px: float) -> dict[str, list[str]]:
    """The views that repeat an earlier one: ``{first view: [names of its repeats]}``.

    A view repeats an earlier one when they share at least four board points and those lie
    within ``tolerance_px`` RMS of each other (pixels).
    """
    kept: list[Detection] = []
    repeats: dict[str, list[str]] = {}
    for view in views:
        for first in kept:
            _, a, b = np.intersect1d(first.ids, view.ids, return_indices=True)
            if a.size >= 4:
                d = first.image_points[a] - view.image_points[b]
                if math.sqrt(float(np.mean(np.sum(d * d, axis=1)))) <= tolerance_px:
                    repeats.setdefault(first.name, []).append(view.name)
                    break
        else:
            kept.append(view)
    return repeats


def calibrate_views(
    detections: Sequence[Detection],
    board: Board,
    options: IntrinsicsOptions | None = None,
    *,
    views_total: int | None = None,
    not_found: Sequence[str] = (),
) -> IntrinsicsResult:
    """Calibrate from detections (all from one camera, one image size).

    Parameters
    ----------
    detections:
        The board found in each view.
    board:
        The board.
    options:
        Model constraints and outlier policy (defaults: the full 5-coefficient model).
    views_total, not_found:
        For the report: views offered in all, and names of views without the board.

    Raises
    ------
    CalibrationError
        Fewer than ``options.min_views`` views, mixed image sizes, or OpenCV failing.
    """
    options = IntrinsicsOptions() if options is None else options
    views = list(detections)
    if len(views) < options.min_views:
        raise CalibrationError(
            f"calibration needs at least {options.min_views} views with the board, got {len(views)}"
            + (f" ({len(not_found)} without it)" if not_found else "")
        )
    sizes = {d.image_size for d in views}
    if len(sizes) != 1:
        raise CalibrationError(f"views of different image sizes: {sorted(sizes)}")
    image_size = sizes.pop()
    same = duplicate_views(views, options.duplicate_px)
    distinct = len(views) - sum(len(d) for d in same.values())
    if distinct < options.min_views:
        listed = "; ".join(f"{', '.join(dups)} = {first}" for first, dups in same.items())
        raise CalibrationError(
            f"calibration needs at least {options.min_views} distinct views of the board, got {distinct} "
            f"of {len(views)}: these show the board where another view does (within "
            f"{options.duplicate_px:g} px): {listed}; move or tilt the board between views"
        )
    rejected: list[tuple[str, float]] = []
    points_rejected = 0
    while True:
        rms, K, dist, rvecs, tvecs, per_view = _calibrate_once(views, image_size, options)
        if options.point_outlier_factor is not None:
            limit = max(options.point_outlier_factor * rms, options.outlier_floor_px)
            trimmed = []
            for d, r, t, e in zip(views, rvecs, tvecs, per_view, strict=True):
                keep = _residuals(d, r, t, K, dist) <= limit
                if keep.all():
                    trimmed.append(d)
                elif keep.sum() < MIN_VIEW_POINTS:
                    rejected.append((d.name, float(e)))
                else:
                    trimmed.append(dataclasses.replace(
                        d, image_points=d.image_points[keep], object_points=d.object_points[keep], ids=d.ids[keep]))
                    points_rejected += int((~keep).sum())
            if len(trimmed) != len(views) or any(t is not d for t, d in zip(trimmed, views, strict=True)):
                views = trimmed
                if len(views) < options.min_views:
                    raise CalibrationError(f"calibration: only {len(views)} views left after dropping outlier points")
                continue
        if len(views) <= options.min_views:
            break
        worst = int(np.argmax(per_view))
        others = np.delete(per_view, worst)
        limit = max(options.outlier_factor * float(np.median(others)), options.outlier_floor_px)
        if per_view[worst] <= limit:
            break
        rejected.append((views[worst].name, float(per_view[worst])))
        del views[worst]
    residuals = [_residuals(d, r, t, K, dist) for d, r, t in zip(views, rvecs, tvecs, strict=True)]
    mean_error = float(np.concatenate(residuals).mean())
    grid = coverage_grid(views, image_size, options.coverage_cells)
    warnings = []
    if not grid.all():
        empty = [f"r{i}c{j}" for i, j in zip(*np.nonzero(~grid), strict=True)]
        warnings.append(
            f"coverage: {len(empty)} of {grid.size} image cells ({options.coverage_cells[0]}x"
            f"{options.coverage_cells[1]} grid) hold no detected point ({', '.join(empty)}); "
            "add views with the board there"
        )
    for name, err in rejected:
        warnings.append(f"rejected {name}: RMS {err:.3f} px, far above the other views")
    if points_rejected:
        warnings.append(f"dropped {points_rejected} point(s) with residuals far above the RMS")
    if not_found:
        warnings.append(f"board not found in {len(not_found)} view(s): {', '.join(not_found)}")
    if len(views) < 10:
        warnings.append(f"only {len(views)} views used; 15 or more give a steadier calibration")
    return IntrinsicsResult(
        K=K, dist=dist, image_size=image_size, rms_px=rms, mean_error_px=mean_error,
        per_view_errors_px=per_view, views=tuple(d.name for d in views), rejected=tuple(rejected),
        not_found=tuple(not_found), points_rejected=points_rejected,
        views_total=len(detections) + len(not_found) if views_total is None else int(views_total),
        coverage=grid, warnings=tuple(warnings), board=board, options=options, rvecs=rvecs, tvecs=tvecs,
    )


def calibrate_images(
    images: str | PathLike[str] | Iterable[str | PathLike[str]],
    board: Board,
    options: IntrinsicsOptions | None = None,
    *,
    annotate_dir: str | PathLike[str] | None = None,
    progress: ProgressCallback | None = None,
) -> IntrinsicsResult:
    """Calibrate from image files, or every image of a folder.

    Raises
    ------
    CalibrationError
        An unreadable image (named), images of different sizes, too few views with the board.
    """
    files = image_files(images)

    def frames() -> Iterable[tuple[str, np.ndarray]]:
        for f in files:
            yield f.name, read_image(f)

    found, missing = detect_all(frames(), board, total=len(files), annotate_dir=annotate_dir, progress=progress)
    sizes = {d.image_size for d in found}
    if len(sizes) > 1:
        first = found[0]
        other = next(d for d in found if d.image_size != first.image_size)
        raise CalibrationError(
            f"{other.name}: image size {other.image_size[0]}x{other.image_size[1]} differs from "
            f"{first.name}'s {first.image_size[0]}x{first.image_size[1]}"
        )
    return calibrate_views(found, board, options, views_total=len(files), not_found=missing)
