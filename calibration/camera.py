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

The distortion model is OpenCV's, coefficients in OpenCV's order ``k1 k2 p1 p2 [k3 [k4 k5 k6
[s1 s2 s3 s4 [tx ty]]]]`` (0, 4, 5, 8, 12 or 14 of them): rational radial, tangential, thin
prism and tilted sensor. It is implemented here in numpy, vectorised over any number of points,
and agrees with ``cv2.projectPoints`` to rounding. Its inverse (pixels to normalised
coordinates) is a vectorised Newton iteration run to convergence (machine precision), not the
fixed five fixed-point steps ``cv2.undistortPoints`` does by default, so
:meth:`CameraModel.image_to_plane` is the exact inverse of :meth:`CameraModel.world_to_image`
for points on the plane, even with strong barrel distortion at the image corners.

Points that cannot be mapped give ``NaN`` rows rather than errors, so a batch never fails
because of one bad point: world points at or behind the camera's image plane
(:meth:`~CameraModel.world_to_image`), pixels beyond the fold of a distortion polynomial or whose
ray misses the plane (:meth:`~CameraModel.image_to_plane`). :meth:`~CameraModel.is_visible` says
which world points map cleanly into the image.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from calibration.errors import CalibrationError

#: Numbers of distortion coefficients OpenCV's model accepts.
DIST_LENGTHS = (0, 4, 5, 8, 12, 14)

_NEWTON_ITERATIONS = 50
_NEWTON_HALVINGS = 10
# Convergence threshold on the residual, relative to max(1, radius) in normalised units: 1e-14 is
# about 1e-11 px, and a few times the rounding of the model's own evaluation.
_NEWTON_TOL = 1e-14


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


def _tilt_matrix(tau_x: float, tau_y: float) -> np.ndarray:
    """OpenCV's tilted-sensor projection matrix (``computeTiltProjectionMatrix``)."""
    cx, sx = np.cos(tau_x), np.sin(tau_x)
    cy, sy = np.cos(tau_y), np.sin(tau_y)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
    rot_y = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    rot_xy = rot_y @ rot_x
    proj_z = np.array(
        [
            [rot_xy[2, 2], 0.0, -rot_xy[0, 2]],
            [0.0, rot_xy[2, 2], -rot_xy[1, 2]],
            [0.0, 0.0, 1.0],
        ]
    )
    return proj_z @ rot_xy


def _apply_projective(m: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Apply the 3x3 projective map ``m`` to ``(N, 2)`` points."""
    h = xy @ m[:, :2].T + m[:, 2]
    return h[:, :2] / h[:, 2:3]


def _projective_jacobian(m: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``(N, 2, 2)`` Jacobian of the projective map ``m`` at ``(N, 2)`` points."""
    h = xy @ m[:, :2].T + m[:, 2]
    w = h[:, 2]
    jac = m[None, :2, :2] / w[:, None, None]
    jac -= h[:, :2, None] * m[None, 2, :2][:, None, :] / (w * w)[:, None, None]
    return jac


@functools.lru_cache(maxsize=64)
def _radial_fold(coefficients: tuple[float, ...], r_max: float = 10.0, step: float = 1e-3) -> float:
    """Normalised radius where the radial distortion ``r f(r^2)`` stops increasing (``inf``: never).

    Beyond it the polynomial folds back (or the rational model meets a pole): a pixel there may
    have a second, spurious preimage, so the model is not used past it. ``r_max = 10`` is a
    half-angle of 84 degrees, beyond any lens this model describes. Cached by coefficients: a
    model at a new pose (:meth:`CameraModel.with_pose`) does not scan again.
    """
    k = np.array(coefficients)
    if not np.any(k[[0, 1, 4, 5, 6, 7]]):
        return math.inf
    r2 = np.arange(step, r_max + step, step) ** 2
    with np.errstate(all="ignore"):
        num = 1 + (k[0] + (k[1] + k[4] * r2) * r2) * r2
        den = 1 + (k[5] + (k[6] + k[7] * r2) * r2) * r2
        d_num = k[0] + (2 * k[1] + 3 * k[4] * r2) * r2
        d_den = k[5] + (2 * k[6] + 3 * k[7] * r2) * r2
        f = num / den
        slope = f + 2 * r2 * (d_num * den - num * d_den) / (den * den)  # d (r f) / d r
        bad = ~(np.isfinite(slope) & (slope > 0) & (den > 0))
    if not np.any(bad):
        return math.inf
    return float(np.sqrt(r2[np.argmax(bad)])) - step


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
    _k14: np.ndarray = field(init=False, repr=False)
    _tilt: np.ndarray | None = field(init=False, repr=False)
    _tilt_inv: np.ndarray | None = field(init=False, repr=False)
    _r_fold: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        K = self._checked_array("K", self.K, (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(f"K: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        if K[0, 1] != 0 or K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
            raise CalibrationError(
                "K: must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (OpenCV's model has no skew)"
            )
        dist = np.array(self.dist, dtype=np.float64).ravel() if np.size(self.dist) else np.zeros(0)
        if dist.size not in DIST_LENGTHS:
            raise CalibrationError(
                f"dist: OpenCV takes {', '.join(map(str, DIST_LENGTHS))} coefficients, got {dist.size}"
            )
        if not np.all(np.isfinite(dist)):
            raise CalibrationError("dist: coefficients must be finite")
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
        k14 = np.zeros(14)
        k14[: dist.size] = dist
        tilt = None if k14[12] == 0 and k14[13] == 0 else _tilt_matrix(k14[12], k14[13])
        setattr_ = object.__setattr__
        setattr_(self, "K", _readonly(K))
        setattr_(self, "dist", _readonly(dist))
        setattr_(self, "image_size", (width, height))
        setattr_(self, "rvec", _readonly(rvec))
        setattr_(self, "tvec", _readonly(tvec))
        setattr_(self, "_R", _readonly(cv2.Rodrigues(rvec)[0]))
        setattr_(self, "_k14", _readonly(k14))
        setattr_(self, "_tilt", None if tilt is None else _readonly(tilt))
        setattr_(self, "_tilt_inv", None if tilt is None else _readonly(np.linalg.inv(tilt)))
        setattr_(self, "_r_fold", _radial_fold(tuple(k14.tolist())))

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

    def _distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalised ideal ``(N, 2)`` -> normalised distorted ``(N, 2)`` (before ``K``)."""
        k = self._k14
        x, y = xy[:, 0], xy[:, 1]
        xx, yy, xy2 = x * x, y * y, 2.0 * x * y
        r2 = xx + yy
        radial = (1 + (k[0] + (k[1] + k[4] * r2) * r2) * r2) / (1 + (k[5] + (k[6] + k[7] * r2) * r2) * r2)
        out = np.empty_like(xy)
        out[:, 0] = x * radial + k[2] * xy2 + k[3] * (r2 + 2 * xx) + (k[8] + k[9] * r2) * r2
        out[:, 1] = y * radial + k[2] * (r2 + 2 * yy) + k[3] * xy2 + (k[10] + k[11] * r2) * r2
        if self._tilt is not None:
            out = _apply_projective(self._tilt, out)
        return out

    def _distort_parts(
        self, x: np.ndarray, y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Distorted ``(xd, yd)`` (before tilt) of ideal ``(x, y)`` and the Jacobian entries.

        Returns ``xd, yd, d xd/dx, d xd/dy, d yd/dx, d yd/dy``, each ``(N,)``; the hot loop of
        the inverse works on these flat arrays.
        """
        k = self._k14
        p1, p2 = k[2], k[3]
        xx, yy, xy2 = x * x, y * y, 2.0 * x * y
        r2 = xx + yy
        num = 1 + (k[0] + (k[1] + k[4] * r2) * r2) * r2
        den = 1 + (k[5] + (k[6] + k[7] * r2) * r2) * r2
        radial = num / den
        d_num = k[0] + (2 * k[1] + 3 * k[4] * r2) * r2
        d_den = k[5] + (2 * k[6] + 3 * k[7] * r2) * r2
        d_radial = (d_num - radial * d_den) / den  # d radial / d r2
        prism_x = k[8] + 2 * k[9] * r2  # d (s1 r2 + s2 r2^2) / d r2
        prism_y = k[10] + 2 * k[11] * r2
        xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * xx) + (k[8] + k[9] * r2) * r2
        yd = y * radial + p1 * (r2 + 2 * yy) + p2 * xy2 + (k[10] + k[11] * r2) * r2
        cross = xy2 * d_radial + 2 * p1 * x + 2 * p2 * y
        j00 = radial + 2 * xx * d_radial + 2 * p1 * y + 6 * p2 * x + 2 * x * prism_x
        j01 = cross + 2 * y * prism_x
        j10 = cross + 2 * x * prism_y
        j11 = radial + 2 * yy * d_radial + 6 * p1 * y + 2 * p2 * x + 2 * y * prism_y
        return xd, yd, j00, j01, j10, j11

    def _distort_jacobian(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distorted points ``(N, 2)`` and the ``(N, 2, 2)`` Jacobian, both before tilt."""
        xd, yd, j00, j01, j10, j11 = self._distort_parts(xy[:, 0], xy[:, 1])
        jac = np.stack([np.stack([j00, j01], axis=-1), np.stack([j10, j11], axis=-1)], axis=-2)
        return np.column_stack([xd, yd]), jac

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
            uv = self._pixels_from_distorted(self._distort(pts))
        return uv.reshape(*lead, 2)

    @_quiet_underflow
    def undistort_pixels(self, pixels: ArrayLike) -> np.ndarray:
        """Pixels to ideal normalised coordinates: the exact inverse of :meth:`distort_normalised`.

        A vectorised Newton iteration on OpenCV's distortion model, with step halving, run until
        the residual is below 1e-15 normalised units (far below 1e-9 px). Pixels with no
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
            if self._tilt_inv is not None:
                target = _apply_projective(self._tilt_inv, target)
            xy = self._newton(target)
        return xy.reshape(*lead, 2)

    def _newton(self, target: np.ndarray) -> np.ndarray:
        """Solve ``distort(xy) = target`` (before tilt) for ``(N, 2)`` targets; ``NaN`` if no solution.

        Damped Newton: a step is taken when it lowers the residual, otherwise halved (up to
        :data:`_NEWTON_HALVINGS` times). One evaluation of the model and its Jacobian per
        iteration; converged points leave the working set.
        """
        if not np.any(self._k14[:12]):
            return target.copy()
        n = target.shape[0]
        out_x, out_y = target[:, 0].copy(), target[:, 1].copy()
        out_err = np.full(n, np.inf)
        out_det = np.zeros(n)
        scale_ref = np.maximum(1.0, np.hypot(target[:, 0], target[:, 1]))
        # The working set: indices, targets, the current point, its residual and Jacobian.
        idx = np.arange(n)
        tx, ty, ref = target[:, 0], target[:, 1], scale_ref
        x, y = tx.copy(), ty.copy()
        xd, yd, j00, j01, j10, j11 = self._distort_parts(x, y)
        rx, ry = xd - tx, yd - ty
        err = np.hypot(rx, ry)
        scale = np.ones(n)
        for _ in range(_NEWTON_ITERATIONS):
            det = j00 * j11 - j01 * j10
            out_x[idx], out_y[idx], out_err[idx], out_det[idx] = x, y, err, det
            going = np.isfinite(err) & (err > _NEWTON_TOL * ref) & (scale > 0.5**_NEWTON_HALVINGS)
            if not going.all():
                if not going.any():
                    break
                idx, tx, ty, ref, x, y, rx, ry, err, scale, det, j00, j01, j10, j11 = (
                    a[going] for a in (idx, tx, ty, ref, x, y, rx, ry, err, scale, det, j00, j01, j10, j11)
                )
            factor = scale / det
            cx = x - factor * (j11 * rx - j01 * ry)
            cy = y - factor * (j00 * ry - j10 * rx)
            cxd, cyd, c00, c01, c10, c11 = self._distort_parts(cx, cy)
            crx, cry = cxd - tx, cyd - ty
            cerr = np.hypot(crx, cry)
            better = cerr < err  # False for NaN
            if better.all():
                x, y, rx, ry, err, j00, j01, j10, j11 = cx, cy, crx, cry, cerr, c00, c01, c10, c11
                scale = np.ones_like(scale)
            else:
                # After a rejected step, retry a half step from the same point.
                x, y = np.where(better, cx, x), np.where(better, cy, y)
                rx, ry = np.where(better, crx, rx), np.where(better, cry, ry)
                err = np.where(better, cerr, err)
                j00, j01 = np.where(better, c00, j00), np.where(better, c01, j01)
                j10, j11 = np.where(better, c10, j10), np.where(better, c11, j11)
                scale = np.where(better, 1.0, scale * 0.5)
        else:  # out of iterations: record where the last points stand
            out_x[idx], out_y[idx], out_err[idx], out_det[idx] = x, y, err, j00 * j11 - j01 * j10
        # Converged means the residual is at rounding level, the map is locally invertible there
        # (positive Jacobian determinant) and the point lies inside the radial fold.
        good = np.isfinite(out_err) & (out_err <= 1e-12 * scale_ref) & (out_det > 0)
        good &= np.hypot(out_x, out_y) < self._r_fold
        xy = np.column_stack([out_x, out_y])
        xy[~good] = np.nan
        return xy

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
            uv = self._pixels_from_distorted(self._distort(xy))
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
            distorted, j_dist = self._distort_jacobian(xy)
            jac = j_dist @ j_norm
            if self._tilt is not None:
                jac = _projective_jacobian(self._tilt, distorted) @ jac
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
            distorted, j_dist = self._distort_jacobian(xy)
            det = j_dist[:, 0, 0] * j_dist[:, 1, 1] - j_dist[:, 0, 1] * j_dist[:, 1, 0]
            if self._tilt is not None:
                distorted = _apply_projective(self._tilt, distorted)
            uv = self._pixels_from_distorted(distorted)
            width, height = self.image_size
            inside = (
                (uv[:, 0] >= -0.5 + margin)
                & (uv[:, 0] <= width - 0.5 - margin)
                & (uv[:, 1] >= -0.5 + margin)
                & (uv[:, 1] <= height - 0.5 - margin)
            )
            inside_fold = np.hypot(xy[:, 0], xy[:, 1]) < self._r_fold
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

