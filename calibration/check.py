"""Check calibrations on new images: residuals of one camera, agreement of two.

- :func:`check_board`: a board anywhere in view; its pose is fitted with the intrinsics held
  fixed and the residual (pixels) says how well the lens model fits this image.
- :func:`check_markers`: surveyed floor markers seen by a camera with a pose; residuals of the
  surveyed corners (pixels) and their error on the floor (metres, via ``image_to_plane``).
- :func:`check_overlap_markers`: markers on the floor seen by both cameras; how far apart the
  two calibrations put each corner on the floor (metres).
- :func:`check_overlap_board`: a board (anywhere, e.g. held up) seen by both cameras; each
  camera locates the board, and the distance between the two world positions of each point is
  the disagreement (metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.boards import Board
from calibration.camera import CameraModel
from calibration.detect import detect
from calibration.errors import PatternNotFound
from calibration.extrinsics import detect_markers, fit_pose, floor_errors, overlap_agreement, refine_marker_corners
from calibration.fiducials import FloorSurvey


@dataclass(frozen=True)
class Residuals:
    """Per-image residuals: ``errors_px`` ``(N,)`` pixels; ``floor_errors_m`` ``(N,)`` metres
    (empty when not measured)."""

    name: str
    errors_px: np.ndarray
    floor_errors_m: np.ndarray

    @property
    def rms_px(self) -> float:
        """RMS of the pixel residuals."""
        return float(np.sqrt(np.mean(self.errors_px**2))) if self.errors_px.size else float("nan")

    def summary(self) -> dict[str, object]:
        """JSON-ready summary."""
        out: dict[str, object] = {
            "image": self.name,
            "points": int(self.errors_px.size),
            "rms": self.rms_px,
            "max": float(self.errors_px.max()) if self.errors_px.size else None,
        }
        if self.floor_errors_m.size:
            out["floor_rms_mm"] = float(np.sqrt(np.mean(self.floor_errors_m**2)) * 1000)
            out["floor_max_mm"] = float(self.floor_errors_m.max() * 1000)
        return out


@dataclass(frozen=True)
class Agreement:
    """Distances ``(N,)`` in metres between two cameras' positions of the same points."""

    names: tuple[str, str]
    distances_m: np.ndarray

    def summary(self) -> dict[str, object]:
        """JSON-ready summary."""
        d = self.distances_m
        return {
            "images": list(self.names),
            "points": int(d.size),
            "rms_mm": float(np.sqrt(np.mean(d**2)) * 1000) if d.size else None,
            "max_mm": float(d.max() * 1000) if d.size else None,
        }


def check_board(camera: CameraModel, image: np.ndarray, board: Board, *, name: str = "image") -> Residuals:
    """Residuals of the board's points with the board's pose fitted, intrinsics held fixed."""
    det = detect(image, board, name=name)
    rvec, tvec, _ = fit_pose(camera, det.object_points, det.image_points, np.zeros(det.n_points, dtype=np.int64))
    proj, _ = cv2.projectPoints(det.object_points.reshape(-1, 1, 3), rvec, tvec, camera.K, camera.dist)
    err = np.linalg.norm(proj.reshape(-1, 2) - det.image_points, axis=1)
    return Residuals(name, err, np.empty(0))


def check_markers(camera: CameraModel, image: np.ndarray, survey: FloorSurvey, *, name: str = "image") -> Residuals:
    """Residuals of the surveyed marker corners under ``camera``'s pose, and their floor errors."""
    found = detect_markers(image, survey, name=name)
    if found.ids.size == 0:
        raise PatternNotFound(name, "no surveyed ArUco marker seen")
    corners = refine_marker_corners(image, camera, found.corners).reshape(-1, 2)
    by_id = survey.by_id()
    world = np.concatenate([by_id[int(i)].corners() for i in found.ids])
    err = np.linalg.norm(camera.world_to_image(world) - corners, axis=1)
    return Residuals(name, err, floor_errors(camera, corners, world))


def check_overlap_markers(
    camera0: CameraModel,
    image0: np.ndarray,
    camera1: CameraModel,
    image1: np.ndarray,
    survey: FloorSurvey,
    *,
    names: tuple[str, str] = ("image0", "image1"),
) -> Agreement:
    """Floor distance between the two cameras' mappings of every marker corner both see."""
    found = []
    for cam, img, name in ((camera0, image0, names[0]), (camera1, image1, names[1])):
        det = detect_markers(img, survey, name=name)
        found.append((det.ids, refine_marker_corners(img, cam, det.corners)))
    common, i0, i1 = np.intersect1d(found[0][0], found[1][0], return_indices=True)
    if common.size == 0:
        raise PatternNotFound(f"{names[0]}+{names[1]}", "no marker seen by both cameras")
    p0 = found[0][1][i0].reshape(-1, 2)
    p1 = found[1][1][i1].reshape(-1, 2)
    return Agreement(names, overlap_agreement(camera0, p0, camera1, p1, z=0.0))


def _board_in_world(camera: CameraModel, image: np.ndarray, board: Board, name: str) -> tuple[np.ndarray, np.ndarray]:
    det = detect(image, board, name=name)
    rvec, tvec, _ = fit_pose(camera, det.object_points, det.image_points, np.zeros(det.n_points, dtype=np.int64))
    cam_pts = det.object_points @ cv2.Rodrigues(rvec)[0].T + tvec
    world = (cam_pts - camera.tvec) @ camera.R  # R^T (X_cam - t)
    return det.ids, world


def check_overlap_board(
    camera0: CameraModel,
    image0: np.ndarray,
    camera1: CameraModel,
    image1: np.ndarray,
    board: Board,
    *,
    names: tuple[str, str] = ("image0", "image1"),
) -> Agreement:
    """3-D distance between the world positions two cameras give the same board points."""
    ids0, w0 = _board_in_world(camera0, image0, board, names[0])
    ids1, w1 = _board_in_world(camera1, image1, board, names[1])
    _, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
    return Agreement(names, np.linalg.norm(w0[i0] - w1[i1], axis=1))
