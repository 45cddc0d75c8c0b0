"""The camera model: pinhole plus OpenCV's distortion, placed in the lab's world frame.

Everything in flocklab that turns pixels into metres, or metres into pixels, goes through
:class:`CameraModel`.

Conventions (kept everywhere in :mod:`calibration` and :mod:`vision`)
---------------------------------------------------------------------
Pixels
    OpenCV's convention: a pixel position is ``(u, v)``, ``u`` to the right, ``v`` down; the
    centre of the top-left pixel is ``(0, 0)``, so pixel ``(i, j)`` (column ``i``, row ``j``)
    spans ``[i - 0.5, i + 0.5] x [j - 0.5, j + 0.5]`` and the whole image spans
    ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``. An image size is ``(width, height)``.
World frame
    Right-handed, metres. The floor is the plane ``Z = 0`` and ``Z`` points up, towards the
    cameras. A robot's colour markers lie on the plane ``Z = h``, ``h`` being the marker height of
    that robot type.
Camera frame
    OpenCV's: ``x`` to the right of the image, ``y`` down the image, ``z`` along the optical axis
    (forward). The pose ``(rvec, tvec)`` maps world to camera: ``X_cam = R X_world + t``, with
    ``R = Rodrigues(rvec)`` and ``t = tvec`` in metres (what ``cv2.solvePnP`` returns).
Normalised coordinates
    ``(x, y) = (X_cam / Z_cam, Y_cam / Z_cam)`` of the ideal (undistorted) pinhole camera.

The distortion model is OpenCV's (:mod:`calibration.distortion`), inverted exactly, so
:meth:`CameraModel.image_to_plane` is the exact inverse of :meth:`CameraModel.world_to_image`
for points on the plane, even with strong barrel distortion at the image corners. The frames
and the calibration file are described in ``docs/calibration-files.md``.

Points that cannot be mapped give ``NaN`` rows rather than errors, so a batch never fails
because of one bad point: world points at or behind the camera's image plane
(:meth:`~CameraModel.world_to_image`), pixels beyond the fold of a distortion polynomial or whose
ray misses the plane (:meth:`~CameraModel.image_to_plane`). :meth:`~CameraModel.is_visible` says
which world points map cleanly into the image.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from calibration.distortion import Distortion
from calibration.errors import CalibrationError

# Underflow to subnormals or zero is harmless here (a point at 1e-308 m); callers that run with
# np.seterr(all="raise") must not fail on it.
_quiet_underflow = np.errstate(under="ignore")


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _as_points(points: ArrayLike, width: int, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """``points`` as a float64 ``(N, width)`` array, plus the leading shape to restore."""
    a = np.asarray(points, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != width:
        raise CalibrationError(f"{name} must have shape (N, {width}), got {a.shape}")
    return a.reshape(-1, width), a.shape[:-1]


@dataclass(frozen=True, eq=False)
class CameraModel:
    """One calibrated camera: intrinsics, OpenCV distortion, and its pose in the world frame.

    Parameters
    ----------
    K:
        ``(3, 3)`` camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels. OpenCV's
        distortion model has no skew, so ``K[0, 1]`` must be 0.
    dist:
        ``(n,)`` distortion coefficients in OpenCV's order, ``n`` in 0, 4, 5, 8, 12, 14
        (dimensionless; ``tx ty`` in radians).
    image_size:
        ``(width, height)`` in pixels of the images this calibration is for.
    rvec, tvec:
        The pose, world to camera: ``X_cam = R X_world + t``; ``rvec`` a Rodrigues vector
        (radians), ``tvec`` metres. Both zero (the default) means no extrinsics: the world frame
        is the camera frame.
    name:
        A label for messages and files (``"cam0"``).

    Any array-like of the right size is accepted (``(3, 1)`` vectors from OpenCV too); the model
    stores read-only float64 copies. Two models compare equal when every field is equal.
    """

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rvec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tvec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = ""
    _R: np.ndarray = field(init=False, repr=False)
    _distortion: Distortion = field(init=False, repr=False)

    def __post_init__(self) -> None:
        K = self._checked_array("K", self.K, (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(f"K: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        if K[0, 1] != 0 or K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
            raise CalibrationError(
                "K: must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (OpenCV's model has no skew)"
            )
        distortion = Distortion(self.dist)
        try:
            width, height = (int(s) for s in self.image_size)
        except (TypeError, ValueError):
            raise CalibrationError(f"image_size: must be (width, height), got {self.image_size!r}") from None
        if (width, height) != tuple(self.image_size) or width <= 0 or height <= 0:
            raise CalibrationError(f"image_size: must be two positive integers, got {self.image_size!r}")
        rvec = self._checked_array("rvec", self.rvec, (3,))
        tvec = self._checked_array("tvec", self.tvec, (3,))
        if not isinstance(self.name, str):
            raise CalibrationError(f"name: must be a string, got {type(self.name).__name__}")
        setattr_ = object.__setattr__
        setattr_(self, "K", _readonly(K))
        setattr_(self, "dist", distortion.coefficients)
        setattr_(self, "image_size", (width, height))
        setattr_(self, "rvec", _readonly(rvec))
        setattr_(self, "tvec", _readonly(tvec))
        setattr_(self, "_R", _readonly(cv2.Rodrigues(rvec)[0]))
        setattr_(self, "_distortion", distortion)

    @staticmethod
    def _checked_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
        try:
            a = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise CalibrationError(f"{name}: must be numeric, got {value!r}") from None
        if a.size != int(np.prod(shape)):
            raise CalibrationError(f"{name}: must have shape {shape}, got {a.shape}")
        a = a.reshape(shape)
        if not np.all(np.isfinite(a)):
            raise CalibrationError(f"{name}: must be finite")
        return a

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraModel):
            return NotImplemented
        return (
            np.array_equal(self.K, other.K)
            and np.array_equal(self.dist, other.dist)
            and self.image_size == other.image_size
            and np.array_equal(self.rvec, other.rvec)
            and np.array_equal(self.tvec, other.tvec)
            and self.name == other.name
        )

    __hash__ = None  # type: ignore[assignment]

    # ------------------------------------------------------------------ properties

    @property
    def distortion(self) -> Distortion:
        """The lens distortion model (OpenCV's, on normalised coordinates)."""
        return self._distortion

    @property
    def R(self) -> np.ndarray:
        """``(3, 3)`` rotation world -> camera (read-only)."""
        return self._R

    @property
    def center(self) -> np.ndarray:
        """``(3,)`` the camera's optical centre in the world frame, metres."""
        return -self._R.T @ self.tvec

    @property
    def fx(self) -> float:
        """Focal length along ``u``, pixels."""
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        """Focal length along ``v``, pixels."""
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        """Principal point ``u``, pixels."""
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        """Principal point ``v``, pixels."""
        return float(self.K[1, 2])

    @property
    def has_extrinsics(self) -> bool:
        """True unless the pose is the identity (``rvec`` and ``tvec`` both zero)."""
        return bool(np.any(self.rvec != 0) or np.any(self.tvec != 0))

    @property
    def projection_matrix(self) -> np.ndarray:
        """``(3, 4)`` ``P = K [R | t]``: world (metres) to undistorted homogeneous pixels."""
        return self.K @ np.hstack([self._R, self.tvec[:, None]])

    def plane_homography(self, z: float = 0.0) -> np.ndarray:
        """``(3, 3)`` homography from ``(X, Y, 1)`` on the world plane ``Z = z`` to undistorted pixels.

        ``H_z = K [r1 r2 (z r3 + t)]``. Distortion is not part of it: apply it to normalised
        coordinates, or use :meth:`world_to_image`, which does both.
        """
        r = self._R
        return self.K @ np.column_stack([r[:, 0], r[:, 1], z * r[:, 2] + self.tvec])

    def with_pose(self, rvec: ArrayLike, tvec: ArrayLike) -> CameraModel:
        """The same intrinsics at another pose (world -> camera, radians and metres)."""
        return dataclasses.replace(self, rvec=np.asarray(rvec), tvec=np.asarray(tvec))

    # ------------------------------------------------------------------ distortion

    def _pixels_from_distorted(self, xyd: np.ndarray) -> np.ndarray:
        return xyd * (self.K[0, 0], self.K[1, 1]) + (self.K[0, 2], self.K[1, 2])

    @_quiet_underflow
    def distort_normalised(self, xy: ArrayLike) -> np.ndarray:
        """Ideal normalised coordinates to pixels: distortion, then ``K``.

        Parameters
        ----------
        xy:
            ``(N, 2)`` normalised coordinates ``(X_cam / Z_cam, Y_cam / Z_cam)``.

        Returns
        -------
        ``(N, 2)`` pixels ``(u, v)``.
        """
        pts, lead = _as_points(xy, 2, "xy")
        with np.errstate(all="ignore"):
            uv = self._pixels_from_distorted(self._distortion.distort(pts))
        return uv.reshape(*lead, 2)

    @_quiet_underflow
    def undistort_pixels(self, pixels: ArrayLike) -> np.ndarray:
        """Pixels to ideal normalised coordinates: the exact inverse of :meth:`distort_normalised`.

        A vectorised Newton iteration on OpenCV's distortion model, with step halving, run until
        the residual is below 1e-14 normalised units relative to max(1, radius) (far below 1e-9 px). Pixels with no
        preimage inside the radius where the radial polynomial folds back (strong distortion
        extrapolated past the calibrated field) give ``NaN``, never a spurious outer solution.

        Parameters
        ----------
        pixels:
            ``(N, 2)`` pixels ``(u, v)``.

        Returns
        -------
        ``(N, 2)`` normalised coordinates.
        """
        pts, lead = _as_points(pixels, 2, "pixels")
        with np.errstate(all="ignore"):
            target = (pts - (self.K[0, 2], self.K[1, 2])) / (self.K[0, 0], self.K[1, 1])
            xy = self._distortion.undistort(target)
        return xy.reshape(*lead, 2)

    # ------------------------------------------------------------------ mappings

    @_quiet_underflow
    def world_to_camera(self, points: ArrayLike) -> np.ndarray:
        """World points ``(N, 3)`` (metres) to the camera frame ``(N, 3)`` (metres)."""
        pts, lead = _as_points(points, 3, "points")
        return (pts @ self._R.T + self.tvec).reshape(*lead, 3)

    @_quiet_underflow
    def world_to_image(self, points: ArrayLike) -> np.ndarray:
        """Project world points to pixels, with distortion (OpenCV's ``projectPoints``).

        Parameters
        ----------
        points:
            ``(N, 3)`` world points, metres.

        Returns
        -------
        ``(N, 2)`` pixels ``(u, v)``; ``NaN`` rows for points at or behind the camera's image plane
        (``Z_cam <= 0``). Points may project outside the image: see :meth:`is_visible`.
        """
        pts, lead = _as_points(points, 3, "points")
        cam = pts @ self._R.T + self.tvec
        with np.errstate(all="ignore"):
            z = np.where(cam[:, 2] > 0, cam[:, 2], np.nan)
            xy = cam[:, :2] / z[:, None]
            uv = self._pixels_from_distorted(self._distortion.distort(xy))
        return uv.reshape(*lead, 2)

    @_quiet_underflow
    def image_to_plane(self, pixels: ArrayLike, z: ArrayLike = 0.0) -> np.ndarray:
        """Map pixels to world points on the horizontal plane ``Z = z``.

        Undistorts each pixel to normalised coordinates, turns it into a ray from the camera
        centre in the world frame and intersects the ray with the plane. The exact inverse of
        :meth:`world_to_image` for points on the plane.

        Parameters
        ----------
        pixels:
            ``(N, 2)`` pixels ``(u, v)``.
        z:
            Height of the plane in metres (the marker height ``h``; 0 for the floor): a scalar, or
            ``(N,)`` one height per pixel.

        Returns
        -------
        ``(N, 3)`` world points, metres, with ``Z = z``; ``NaN`` rows for pixels that cannot be
        undistorted or whose ray does not meet the plane in front of the camera.
        """
        pts, lead = _as_points(pixels, 2, "pixels")
        heights = np.asarray(z, dtype=np.float64)
        if heights.ndim > 0:
            heights = heights.reshape(-1)
            if heights.size != pts.shape[0]:
                raise CalibrationError(f"z: must be a scalar or have shape ({pts.shape[0]},), got {np.shape(z)}")
        if not np.all(np.isfinite(heights)):
            raise CalibrationError("z: plane heights must be finite")
        xy = self.undistort_pixels(pts)
        rays = np.column_stack([xy, np.ones(xy.shape[0])]) @ self._R  # R^T d for each row d
        c = self.center
        with np.errstate(all="ignore"):
            s = (heights - c[2]) / rays[:, 2]
            s = np.where(s > 0, s, np.nan)
            out = c + s[:, None] * rays
        out[:, 2] = np.where(np.isnan(s), np.nan, heights)
        return out.reshape(*lead, 3)

    @_quiet_underflow
    def pixel_footprint(self, points: ArrayLike) -> np.ndarray:
        """Metres per pixel on the horizontal plane through each world point.

        With ``J`` the 2x2 Jacobian of the plane-to-image mapping (pixels per metre, distortion
        included) at the point, this is the per-axis RMS of ``J^-1``: ``||J||_F / (sqrt(2)
        |det J|)``. For an isotropic centroid error of ``sigma`` pixels per axis, the expected
        per-axis error on the plane is ``footprint * sigma`` metres. For a camera at height ``H``
        looking straight down without distortion it is ``H / f`` at the image centre.

        Parameters
        ----------
        points:
            ``(N, 3)`` world points, metres; the plane is ``Z = points[:, 2]``.

        Returns
        -------
        ``(N,)`` metres per pixel; ``NaN`` for points at or behind the camera's image plane.
        """
        pts, lead = _as_points(points, 3, "points")
        cam = pts @ self._R.T + self.tvec
        r = self._R
        with np.errstate(all="ignore"):
            zc = np.where(cam[:, 2] > 0, cam[:, 2], np.nan)
            xy = cam[:, :2] / zc[:, None]
            # d(x, y) / d(X, Y) on the plane: x = Xc / Zc, dXc/dX = R[0, 0], ...
            j_norm = (r[None, :2, :2] * zc[:, None, None] - cam[:, :2, None] * r[None, 2, :2][:, None, :]) / (
                zc * zc
            )[:, None, None]
            distorted, j_dist = self._distortion.jacobian(xy)
            jac = j_dist @ j_norm
            tilt_jac = self._distortion.tilt_jacobian(distorted)
            if tilt_jac is not None:
                jac = tilt_jac @ jac
            jac = jac * np.array([self.fx, self.fy])[None, :, None]
            det = np.abs(jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0])
            footprint = np.sqrt(np.sum(jac * jac, axis=(1, 2)) / 2.0) / det
        return footprint.reshape(lead)

    @_quiet_underflow
    def is_visible(self, points: ArrayLike, *, margin: float = 0.0) -> np.ndarray:
        """Whether world points are seen by this camera.

        A point is visible when it is in front of the camera, inside the distortion model's
        invertible region (inside the radius where the radial polynomial folds back, with a
        positive Jacobian determinant), and its pixel lies inside the image at least ``margin``
        pixels from the border (the image spans ``[-0.5, width - 0.5]``).

        Parameters
        ----------
        points:
            ``(N, 3)`` world points, metres.
        margin:
            Distance from the image border, pixels (a detector's window half-size, a blob radius).

        Returns
        -------
        ``(N,)`` bool.
        """
        pts, lead = _as_points(points, 3, "points")
        cam = pts @ self._R.T + self.tvec
        front = cam[:, 2] > 0
        with np.errstate(all="ignore"):
            xy = cam[:, :2] / np.where(front, cam[:, 2], np.nan)[:, None]
            distorted, j_dist = self._distortion.jacobian(xy)
            det = j_dist[:, 0, 0] * j_dist[:, 1, 1] - j_dist[:, 0, 1] * j_dist[:, 1, 0]
            distorted = self._distortion.apply_tilt(distorted)
            uv = self._pixels_from_distorted(distorted)
            width, height = self.image_size
            inside = (
                (uv[:, 0] >= -0.5 + margin)
                & (uv[:, 0] <= width - 0.5 - margin)
                & (uv[:, 1] >= -0.5 + margin)
                & (uv[:, 1] <= height - 0.5 - margin)
            )
            inside_fold = np.hypot(xy[:, 0], xy[:, 1]) < self._distortion.r_fold
        return (front & (det > 0) & inside_fold & inside).reshape(lead)


def look_at(
    K: ArrayLike,
    dist: ArrayLike,
    image_size: tuple[int, int],
    eye: ArrayLike,
    target: ArrayLike,
    up: ArrayLike = (0.0, 1.0, 0.0),
    *,
    name: str = "",
) -> CameraModel:
    """A camera at ``eye`` looking at ``target``, with ``up`` towards the top of the image.

    Parameters
    ----------
    K, dist, image_size:
        Intrinsics as for :class:`CameraModel`.
    eye:
        ``(3,)`` optical centre in the world frame, metres.
    target:
        ``(3,)`` world point on the optical axis (it images at the principal point), metres.
    up:
        ``(3,)`` world direction that points up the image (towards smaller ``v``). The default,
        world ``+Y``, makes a camera looking straight down see the floor like a map: ``+X`` to the
        right, ``+Y`` up the image.
    name:
        The model's label.

    Examples
    --------
    A camera 2 m above the table looking down:

    >>> import numpy as np
    >>> from calibration.camera import look_at
    >>> K = np.array([[800.0, 0, 511.5], [0, 800.0, 383.5], [0, 0, 1]])
    >>> cam = look_at(K, np.zeros(5), (1024, 768), eye=(0, 0, 2.0), target=(0, 0, 0))
    >>> cam.world_to_image([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]).round(6).tolist()
    [[511.5, 383.5], [551.5, 383.5]]
    """
    eye_ = np.asarray(eye, dtype=np.float64).reshape(3)
    forward = np.asarray(target, dtype=np.float64).reshape(3) - eye_
    norm = np.linalg.norm(forward)
    if not np.isfinite(norm) or norm == 0:
        raise CalibrationError("look_at: target must differ from eye")
    z_axis = forward / norm
    x_axis = np.cross(z_axis, np.asarray(up, dtype=np.float64).reshape(3))
    x_norm = np.linalg.norm(x_axis)
    if not np.isfinite(x_norm) or x_norm < 1e-9:
        raise CalibrationError("look_at: up must not be parallel to the viewing direction")
    x_axis /= x_norm
    y_axis = np.cross(z_axis, x_axis)
    rot = np.vstack([x_axis, y_axis, z_axis])
    rvec = cv2.Rodrigues(rot)[0].ravel()
    return CameraModel(K=np.asarray(K), dist=np.asarray(dist), image_size=image_size, rvec=rvec, tvec=-rot @ eye_, name=name)

