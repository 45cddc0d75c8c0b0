"""A camera's pose in the lab's world frame, from fiducials on the floor at surveyed positions.

Two kinds of fiducials lie on the floor (Z = 0):

- ArUco markers at surveyed centres (:mod:`calibration.fiducials`): every detected corner whose
  marker is in the survey is a world point;
- a ChArUco board at a surveyed pose (:func:`calibration.boards.floor_board_pose`): its corners
  are identified by id, so its orientation is never ambiguous.

The pose is fitted jointly on all corners: candidate poses from planar IPPE over all points and
from ``SOLVEPNP_IPPE_SQUARE`` on each marker, the one that reprojects all points best refined by
Levenberg-Marquardt. Accuracy is reported where it matters, in metres on the floor: points held out
of the fit (leave one marker out at a time, or leave one fifth of the board's corners out) are
mapped back to the floor with :meth:`CameraModel.image_to_plane` and compared with their surveyed
position.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from calibration.boards import Board
from calibration.camera import CameraModel
from calibration.detect import detect, to_grey
from calibration.errors import CalibrationError, PatternNotFound
from calibration.fiducials import FloorSurvey
from calibration.meta import BoardSpec, CalibrationMeta

#: Folds of the board's corners for held-out errors.
BOARD_FOLDS = 5


@dataclass(frozen=True)
class MarkerDetections:
    """ArUco markers found in an image: ``ids`` ``(M,)`` and ``corners`` ``(M, 4, 2)`` pixels in
    ArUco order (top-left, top-right, bottom-right, bottom-left as printed)."""

    ids: np.ndarray
    corners: np.ndarray


def detect_markers(image: np.ndarray, survey: FloorSurvey, *, name: str = "image") -> MarkerDetections:
    """Find the survey's markers in ``image`` (sub-pixel corners); markers not in the survey are
    dropped. Empty arrays, shaped ``(0,)`` and ``(0, 4, 2)``, when none is found."""
    grey = to_grey(image, name)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 5
    params.cornerRefinementMaxIterations = 100
    params.cornerRefinementMinAccuracy = 0.001
    detector = cv2.aruco.ArucoDetector(survey.cv_dictionary(), params)
    corners, ids, _ = detector.detectMarkers(grey)
    if ids is None or len(ids) == 0:
        return MarkerDetections(np.empty(0, dtype=np.int64), np.empty((0, 4, 2)))
    ids = np.asarray(ids, dtype=np.int64).ravel()
    pts = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    keep = np.isin(ids, survey.ids)
    order = np.argsort(ids[keep], kind="stable")
    return MarkerDetections(ids[keep][order], pts[keep][order])


def refine_marker_corners(image: np.ndarray, camera: CameraModel, corners: np.ndarray) -> np.ndarray:
    """Corners of square markers from their straight edges: ``(M, 4, 2)`` -> ``(M, 4, 2)`` pixels.

    ``cornerSubPix`` on a marker's outer (L-shaped) corner is pulled inside the marker by a
    few tenths of a pixel once the image is blurred. Instead, each side's edge is located at
    the grey level half-way between the black border and the white quiet zone on profiles
    across it, the edge points are undistorted with ``camera``'s lens model (a straight edge on
    the floor is straight in normalised coordinates), a line is fitted to each side, and the
    corners are the intersections of neighbouring lines, distorted back to pixels.
    """
    grey = to_grey(image).astype(np.float32)
    pts = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    if pts.shape[0] == 0:
        return pts.copy()
    m = pts.shape[0]
    p0 = pts
    p1 = np.roll(pts, -1, axis=1)
    length = np.linalg.norm(p1 - p0, axis=2, keepdims=True)
    d = (p1 - p0) / length
    normal = np.stack([d[..., 1], -d[..., 0]], axis=-1)
    centre = pts.mean(axis=1, keepdims=True)
    outward = np.sign(np.sum(normal * (0.5 * (p0 + p1) - centre), axis=2, keepdims=True))
    normal = normal * outward
    # profile half-length: inside the black border (1/6 of a 4x4 marker's side), at least 1.5 px
    half = np.clip(length / 14.0, 1.5, 6.0)
    n_along, n_across = 24, 33
    t = np.linspace(0.15, 0.85, n_along)
    s = np.linspace(-1.0, 1.0, n_across)
    base = p0[:, :, None, None, :] + (p1 - p0)[:, :, None, None, :] * t[None, None, :, None, None]
    offs = normal[:, :, None, None, :] * (half[:, :, :, None, None] * s[None, None, None, :, None])
    samples = (base + offs).astype(np.float32)  # (m, 4, n_along, n_across, 2)
    flat = samples.reshape(-1, n_across, 2)
    values = cv2.remap(grey, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    values = values.reshape(m, 4, n_along, n_across).astype(np.float64)
    dark = np.median(values[..., : n_across // 4], axis=(2, 3), keepdims=True)
    light = np.median(values[..., -n_across // 4 :], axis=(2, 3), keepdims=True)
    level = 0.5 * (dark + light)
    above = values >= level
    # first crossing from dark (inside) to light (outside) along each profile
    first = np.argmax(above, axis=3)
    k = np.clip(first, 1, n_across - 1)
    v0 = np.take_along_axis(values, (k - 1)[..., None], axis=3)[..., 0]
    v1 = np.take_along_axis(values, k[..., None], axis=3)[..., 0]
    lev = np.broadcast_to(level[..., 0], v0.shape)
    frac = np.where(np.abs(v1 - v0) > 1e-6, (lev - v0) / np.where(np.abs(v1 - v0) > 1e-6, v1 - v0, 1.0), 0.5)
    s_edge = s[k - 1] + np.clip(frac, 0.0, 1.0) * (s[1] - s[0])
    edge_px = base[..., 0, :] + normal[:, :, None, :] * (half[:, :, :, None] * s_edge[..., None])
    contrast_ok = (light - dark)[..., 0, 0] > 10.0  # (m, 4)
    xy = camera.undistort_pixels(edge_px.reshape(-1, 2)).reshape(m, 4, n_along, 2)
    # total-least-squares line per side: point c, direction u
    c = xy.mean(axis=2)
    centred = xy - c[:, :, None, :]
    cov = np.einsum("msni,msnj->msij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    u = vecs[..., :, 1]  # largest eigenvalue's eigenvector
    # corner i lies between side i-1 (ending at it) and side i (starting at it)
    c_prev, u_prev = np.roll(c, 1, axis=1), np.roll(u, 1, axis=1)
    a = np.stack([u, -u_prev], axis=-1)  # solve c + a u = c_prev + b u_prev
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    rhs = c_prev - c
    alpha = (rhs[..., 0] * a[..., 1, 1] - rhs[..., 1] * a[..., 0, 1]) / np.where(np.abs(det) > 1e-12, det, 1.0)
    corner_xy = c + alpha[..., None] * u
    refined = camera.distort_normalised(corner_xy.reshape(-1, 2)).reshape(m, 4, 2)
    good = (
        contrast_ok & np.roll(contrast_ok, 1, axis=1) & (np.abs(det) > 1e-6)
        & np.all(np.isfinite(refined), axis=2)
        & (np.linalg.norm(refined - pts, axis=2) < 2.0)
    )
    return np.where(good[..., None], refined, pts)


@dataclass(frozen=True)
class ExtrinsicsResult:
    """A fitted camera pose and how good it is.

    Attributes
    ----------
    camera:
        The camera with its pose (world to camera).
    rms_px:
        RMS reprojection error of the points the pose was fitted on, pixels.
    n_points:
        Number of points fitted.
    fit_groups:
        Markers (ids) or board folds the final pose used.
    held_out_errors_m:
        Distance on the floor between each held-out point mapped with ``image_to_plane`` and its
        surveyed position, metres (``(K,)``).
    held_out_groups:
        Group (marker id, or board fold) of each held-out error.
    warnings:
        Lines for the operator.
    """

    camera: CameraModel
    rms_px: float
    n_points: int
    fit_groups: tuple[int, ...]
    held_out_errors_m: np.ndarray
    held_out_groups: np.ndarray
    warnings: tuple[str, ...]

    def meta(self, previous: CalibrationMeta, target: BoardSpec) -> CalibrationMeta:
        """``previous`` (the intrinsic calibration's record) with this pose fit's record added:
        the ``target`` the pose was fitted on (:meth:`FloorSurvey.spec`, :meth:`Board.spec`),
        its reprojection RMS and the held-out floor errors."""
        return replace(previous, extrinsics_board=target, extrinsics_rms_px=self.rms_px,
                       floor_errors_m=tuple(float(e) for e in self.held_out_errors_m))

    def summary(self) -> dict[str, object]:
        """JSON-ready summary (the CLI's ``--json``)."""
        e = self.held_out_errors_m
        cam = self.camera
        return {
            "rms": self.rms_px,
            "points": self.n_points,
            "rvec": [float(v) for v in cam.rvec],
            "tvec": [float(v) for v in cam.tvec],
            "camera_position_m": [float(v) for v in cam.center],
            "held_out_points": int(e.size),
            "held_out_rms_mm": float(np.sqrt(np.mean(e**2)) * 1000) if e.size else None,
            "held_out_max_mm": float(e.max() * 1000) if e.size else None,
            "warnings": list(self.warnings),
        }


def _reprojection(K: np.ndarray, dist: np.ndarray, world: np.ndarray, pixels: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    proj, _ = cv2.projectPoints(world.reshape(-1, 1, 3), rvec, tvec, K, dist)
    return np.linalg.norm(proj.reshape(-1, 2) - pixels, axis=1)


def fit_pose(
    camera: CameraModel, world: np.ndarray, pixels: np.ndarray, groups: np.ndarray, *, squares: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    """Fit a world-to-camera pose to world points on the floor and their pixels.

    Parameters
    ----------
    camera:
        Intrinsics (its pose is ignored).
    world:
        ``(N, 3)`` world points, metres, all on one plane.
    pixels:
        ``(N, 2)`` their image, pixels.
    groups:
        ``(N,)`` group of each point (a marker's id, a fold of a board's corners).
    squares:
        Each group of 4 points is a square marker's corners in ArUco order: each offers an
        ``IPPE_SQUARE`` starting pose besides the planar IPPE one over all points.

    Returns
    -------
    rvec, tvec, rms_px
    """
    if world.shape[0] < 4:
        raise CalibrationError(f"a camera pose needs at least 4 points, got {world.shape[0]}")
    K, dist = camera.K, camera.dist
    obj = np.ascontiguousarray(world, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    candidates = []
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if ok:
        candidates.append((rvec, tvec))
    for g in np.unique(groups) if squares else ():
        idx = np.flatnonzero(groups == g)
        if idx.size != 4:
            continue
        corners = world[idx]
        centre = corners.mean(axis=0)
        side = float(np.linalg.norm(corners[1] - corners[0]))
        x_axis = (corners[1] - corners[0]) / side
        y_axis = (corners[0] - corners[3]) / side
        z_axis = np.cross(x_axis, y_axis)
        R_wm = np.column_stack([x_axis, y_axis, z_axis])  # marker to world
        h = side / 2
        local = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
        ok, rv, tv = cv2.solvePnP(local.reshape(-1, 1, 3), img[idx], K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            continue
        R_cm, _ = cv2.Rodrigues(rv)
        R_cw = R_cm @ R_wm.T
        t_cw = tv.reshape(3) - R_cw @ centre
        candidates.append((cv2.Rodrigues(R_cw)[0], t_cw.reshape(3, 1)))
    if not candidates:
        raise CalibrationError("no camera pose fits the points")
    best = min(candidates, key=lambda c: float(np.sum(_reprojection(K, dist, world, pixels, c[0], c[1]) ** 2)))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, best[0].copy(), best[1].copy(), criteria=criteria)
    err = _reprojection(K, dist, world, pixels, rvec, tvec)
    return rvec.reshape(3), tvec.reshape(3), float(np.sqrt(np.mean(err**2)))


def floor_errors(camera: CameraModel, pixels: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Distance ``(N,)`` metres between pixels mapped onto the plane of each world point
    (``image_to_plane`` at ``Z = world[:, 2]``) and the world points."""
    mapped = camera.image_to_plane(pixels, z=world[:, 2])
    return np.linalg.norm(mapped[:, :2] - world[:, :2], axis=1)


def _pose_with_hold_out(
    camera: CameraModel,
    world: np.ndarray,
    pixels: np.ndarray,
    groups: np.ndarray,
    hold_out: tuple[int, ...] | None,
    kind: str,
    squares: bool,
) -> ExtrinsicsResult:
    all_groups = tuple(int(g) for g in np.unique(groups))
    warnings: list[str] = []
    held_err: list[np.ndarray] = []
    held_grp: list[np.ndarray] = []
    if hold_out is None:
        # cross-validation: the final pose uses everything, each group is judged by a pose
        # fitted without it
        fit = all_groups
        if len(all_groups) >= 3:
            for g in all_groups:
                out = groups == g
                rv, tv, _ = fit_pose(camera, world[~out], pixels[~out], groups[~out], squares=squares)
                held_err.append(floor_errors(camera.with_pose(rv, tv), pixels[out], world[out]))
                held_grp.append(np.full(int(out.sum()), g))
        else:
            warnings.append(f"only {len(all_groups)} {kind}: no held-out floor error")
    else:
        unknown = set(hold_out) - set(all_groups)
        if unknown:
            warnings.append(f"held-out {kind} not seen: {sorted(unknown)}")
        fit = tuple(g for g in all_groups if g not in hold_out)
    use = np.isin(groups, fit)
    rvec, tvec, rms = fit_pose(camera, world[use], pixels[use], groups[use], squares=squares)
    posed = camera.with_pose(rvec, tvec)
    if hold_out is not None and (~use).any():
        held_err.append(floor_errors(posed, pixels[~use], world[~use]))
        held_grp.append(groups[~use])
    return ExtrinsicsResult(
        camera=posed,
        rms_px=rms,
        n_points=int(use.sum()),
        fit_groups=fit,
        held_out_errors_m=np.concatenate(held_err) if held_err else np.empty(0),
        held_out_groups=np.concatenate(held_grp) if held_grp else np.empty(0, dtype=np.int64),
        warnings=tuple(warnings),
    )


def pose_from_markers(
    camera: CameraModel,
    image: np.ndarray,
    survey: FloorSurvey,
    *,
    hold_out: tuple[int, ...] | None = None,
    name: str = "image",
) -> ExtrinsicsResult:
    """The camera's pose from surveyed ArUco markers on the floor seen in ``image``.

    Parameters
    ----------
    camera:
        Intrinsics (any pose is replaced).
    image:
        8-bit grey or BGR image from this camera.
    survey:
        The markers' world positions.
    hold_out:
        Marker ids left out of the fit and used to measure the floor error. ``None`` (default):
        fit on every marker and measure each one by a fit without it (leave-one-out).
    name:
        The image's name, for errors.

    Raises
    ------
    PatternNotFound
        When fewer than two surveyed markers are seen.
    """
    found = detect_markers(image, survey, name=name)
    found = MarkerDetections(found.ids, refine_marker_corners(image, camera, found.corners))
    if found.ids.size < 2:
        raise PatternNotFound(name, f"{found.ids.size} surveyed ArUco markers seen, need at least 2")
    by_id = survey.by_id()
    world = np.concatenate([by_id[int(i)].corners() for i in found.ids])
    pixels = found.corners.reshape(-1, 2)
    groups = np.repeat(found.ids, 4)
    result = _pose_with_hold_out(camera, world, pixels, groups, hold_out, "markers", squares=True)
    missing = sorted(set(int(i) for i in survey.ids) - set(int(i) for i in found.ids))
    if missing:
        result = _with_warning(result, f"surveyed markers not seen: {missing}")
    return result


def pose_from_board(
    camera: CameraModel,
    image: np.ndarray,
    board: Board,
    board_to_world: tuple[np.ndarray, np.ndarray],
    *,
    name: str = "image",
) -> ExtrinsicsResult:
    """The camera's pose from a ChArUco board lying on the floor at a surveyed pose.

    The held-out error is a 5-fold cross-validation over the board's corners.
    """
    if board.kind != "charuco":
        raise CalibrationError(
            f"a floor board must be a ChArUco board (its corners have ids), not a {board.kind}"
        )
    det = detect(image, board, name=name)
    R, t = (np.asarray(a, dtype=np.float64) for a in board_to_world)
    world = det.object_points @ R.T + t.reshape(3)
    groups = det.ids % BOARD_FOLDS
    return _pose_with_hold_out(camera, world, det.image_points, groups, None, "board folds", squares=False)


def _with_warning(result: ExtrinsicsResult, line: str) -> ExtrinsicsResult:
    return replace(result, warnings=result.warnings + (line,))


def overlap_agreement(
    camera_a: CameraModel,
    pixels_a: np.ndarray,
    camera_b: CameraModel,
    pixels_b: np.ndarray,
    z: float | np.ndarray = 0.0,
) -> np.ndarray:
    """How far apart two cameras put the same points on the plane ``Z = z``.

    Parameters
    ----------
    camera_a, camera_b:
        Cameras with their poses in the common world frame.
    pixels_a, pixels_b:
        ``(N, 2)`` the same N physical points as each camera sees them, pixels.
    z:
        Height of the points' plane, metres (scalar or ``(N,)``).

    Returns
    -------
    ``(N,)`` distance between the two mapped points, metres (``NaN`` where one cannot map).
    """
    pa = camera_a.image_to_plane(pixels_a, z=z)
    pb = camera_b.image_to_plane(pixels_b, z=z)
    return np.linalg.norm(pa[:, :2] - pb[:, :2], axis=1)
