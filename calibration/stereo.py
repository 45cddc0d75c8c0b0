"""The relative pose of two cameras from pairs of images that see the same board.

``cv2.stereoCalibrate`` with both cameras' intrinsics fixed (``CALIB_FIX_INTRINSIC``) fits one
rigid transform from camera 0 to camera 1 to every pair at once. As a consistency check each pair
also gives its own estimate (the board's pose in each camera by ``solvePnP``, composed); their
spread tells the operator whether the cameras moved between pairs or a detection is off.

The transform maps camera-0 coordinates to camera-1 coordinates: ``X1 = R X0 + T`` (metres).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from calibration.boards import Board
from calibration.camera import CameraModel
from calibration.detect import Detection, detect, read_image
from calibration.errors import CalibrationError, PatternNotFound
from calibration.meta import CalibrationMeta


@dataclass(frozen=True)
class StereoResult:
    """The pose of camera 1 relative to camera 0.

    Attributes
    ----------
    R, T:
        ``X1 = R @ X0 + T``; ``T`` in metres.
    rms_px:
        RMS reprojection error over both cameras' points, pixels.
    pairs:
        Names ``(image0, image1)`` of the pairs used.
    per_pair_baseline_m:
        Baseline ``|T|`` of each pair's own estimate, metres.
    per_pair_angle_deg:
        Angle between each pair's own rotation estimate and ``R``, degrees.
    """

    R: np.ndarray
    T: np.ndarray
    rms_px: float
    pairs: tuple[tuple[str, str], ...]
    per_pair_baseline_m: np.ndarray
    per_pair_angle_deg: np.ndarray

    @property
    def baseline_m(self) -> float:
        """Distance between the two camera centres, metres."""
        return float(np.linalg.norm(self.T))

    @property
    def angle_deg(self) -> float:
        """Rotation angle between the two cameras' orientations, degrees."""
        return float(np.degrees(np.linalg.norm(cv2.Rodrigues(self.R)[0])))

    def camera1_in_camera0_frame(self, camera1: CameraModel) -> CameraModel:
        """``camera1`` with its pose in the world frame of camera 0 (camera 0 at the origin)."""
        return camera1.with_pose(cv2.Rodrigues(self.R)[0].ravel(), self.T)

    def camera1_meta(self, meta1: CalibrationMeta, camera0: str) -> CalibrationMeta:
        """Camera 1's record ``meta1`` with a note that its pose is relative to ``camera0`` (a
        name or file), whose camera frame is then the world frame."""
        return replace(meta1, notes=f"pose relative to camera {camera0} (world frame = its camera frame)")

    def summary(self) -> dict[str, object]:
        """JSON-ready summary."""
        return {
            "baseline_m": self.baseline_m,
            "angle_deg": self.angle_deg,
            "T_m": [float(v) for v in self.T],
            "rvec": [float(v) for v in cv2.Rodrigues(self.R)[0].ravel()],
            "rms": self.rms_px,
            "pairs": len(self.pairs),
            "baseline_spread_mm": float(np.std(self.per_pair_baseline_m) * 1000),
            "angle_spread_deg": float(np.max(self.per_pair_angle_deg)),
        }


def _common(a: Detection, b: Detection) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    _, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    return a.object_points[ia], a.image_points[ia], b.image_points[ib]


def relative_pose(
    pairs: Sequence[tuple[Detection, Detection]], camera0: CameraModel, camera1: CameraModel
) -> StereoResult:
    """Fit camera 1's pose relative to camera 0 from board detections in image pairs.

    Raises
    ------
    CalibrationError
        With no pair sharing at least 6 points, or when OpenCV fails.
    """
    obj, img0, img1, names = [], [], [], []
    baselines, rotations = [], []
    for a, b in pairs:
        o, p0, p1 = _common(a, b)
        if o.shape[0] < 6:
            continue
        obj.append(o.astype(np.float32).reshape(-1, 1, 3))
        img0.append(p0.astype(np.float32).reshape(-1, 1, 2))
        img1.append(p1.astype(np.float32).reshape(-1, 1, 2))
        names.append((a.name, b.name))
        poses = []
        for cam, p in ((camera0, p0), (camera1, p1)):
            ok, rv, tv = cv2.solvePnP(o.reshape(-1, 1, 3), p.reshape(-1, 1, 2), cam.K, cam.dist)
            if not ok:
                raise CalibrationError(f"{a.name if cam is camera0 else b.name}: no board pose")
            poses.append((cv2.Rodrigues(rv)[0], tv.reshape(3)))
        (R0, t0), (R1, t1) = poses
        R = R1 @ R0.T
        rotations.append(R)
        baselines.append(float(np.linalg.norm(t1 - R @ t0)))
    if not obj:
        raise CalibrationError("no image pair shows at least 6 common board points in both cameras")
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    try:
        out = cv2.stereoCalibrate(
            obj, img0, img1, camera0.K.copy(), camera0.dist.copy(), camera1.K.copy(), camera1.dist.copy(),
            camera0.image_size,
            flags=cv2.CALIB_FIX_INTRINSIC, criteria=criteria,
        )
    except cv2.error as exc:
        raise CalibrationError(f"stereo calibration failed: {exc.err}") from None
    rms, R, T = float(out[0]), np.asarray(out[5], dtype=np.float64), np.asarray(out[6], dtype=np.float64).ravel()
    angles = [float(np.degrees(np.linalg.norm(cv2.Rodrigues(Ri @ R.T)[0]))) for Ri in rotations]
    return StereoResult(R, T, rms, tuple(names), np.array(baselines), np.array(angles))


def relative_pose_from_images(
    images0: Sequence[str | PathLike[str]],
    images1: Sequence[str | PathLike[str]],
    board: Board,
    camera0: CameraModel,
    camera1: CameraModel,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[StereoResult, list[str]]:
    """:func:`relative_pose` from image files taken in pairs (``images0[i]`` with ``images1[i]``).

    Returns the result and the names of the pairs skipped because one image lacks the board.
    """
    if len(images0) != len(images1):
        raise CalibrationError(f"stereo: {len(images0)} images of camera 0 but {len(images1)} of camera 1")
    pairs, skipped = [], []
    for k, (f0, f1) in enumerate(zip(images0, images1, strict=True)):
        try:
            pairs.append(
                (detect(read_image(f0), board, name=Path(f0).name), detect(read_image(f1), board, name=Path(f1).name))
            )
        except PatternNotFound:
            skipped.append(f"{Path(f0).name}+{Path(f1).name}")
        if progress is not None:
            progress(k + 1, len(images0))
    return relative_pose(pairs, camera0, camera1), skipped
