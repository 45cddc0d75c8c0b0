"""OpenCV's lens distortion model in numpy: ideal normalised coordinates <-> distorted ones.

Coefficients in OpenCV's order ``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]]`` (0, 4, 5,
8, 12 or 14 of them): rational radial, tangential, thin prism and tilted sensor. Normalised
coordinates are ``(X_cam / Z_cam, Y_cam / Z_cam)`` in the camera frame (see
``docs/calibration-files.md``); the camera matrix ``K`` is not part of this module
(:class:`~calibration.camera.CameraModel` applies it).

:meth:`Distortion.distort` is vectorised over any number of points and agrees with
``cv2.projectPoints`` to rounding. Its inverse, :meth:`Distortion.undistort`, is a vectorised
damped Newton iteration run to convergence (machine precision), not the fixed five fixed-point
steps ``cv2.undistortPoints`` does by default, so it is exact even with strong barrel distortion
at the image corners. Where the radial polynomial folds back (or the rational model meets a pole)
a point may have a second, spurious preimage, so the model is not used past the fold radius
:attr:`Distortion.r_fold`: points there give ``NaN``.

>>> import numpy as np
>>> from calibration.distortion import Distortion
>>> d = Distortion([-0.2, 0.05, 0.0, 0.0])
>>> xy = np.array([[0.3, -0.2]])
>>> bool(np.allclose(d.undistort(d.distort(xy)), xy, rtol=0, atol=1e-12))
True
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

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


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Distortion:
    """OpenCV's distortion with the given coefficients (dimensionless; ``tx ty`` in radians).

    Parameters
    ----------
    coefficients:
        ``(n,)`` coefficients in OpenCV's order, ``n`` in :data:`DIST_LENGTHS`; any array-like of
        that size (a ``(1, n)`` row from OpenCV too). Stored as a read-only float64 copy.

    Attributes
    ----------
    k14:
        The coefficients padded with zeros to OpenCV's full 14.
    tilt, tilt_inv:
        The tilted sensor's ``(3, 3)`` projective map and its inverse; ``None`` without tilt.
    r_fold:
        Normalised radius where the radial distortion stops increasing (``inf``: never); the model
        is not used beyond it.

    The terms whose coefficients are all zero (``k3``; the rational denominator ``k4 k5 k6``; the
    thin prism ``s1..s4``) are left out of the evaluation: with finite inputs each adds an exact
    zero (or divides by an exact one), so the results are the same to the last bit, at a fraction
    of the cost for the common five-coefficient lenses.
    """

    coefficients: np.ndarray
    k14: np.ndarray = field(init=False, repr=False)
    tilt: np.ndarray | None = field(init=False, repr=False)
    tilt_inv: np.ndarray | None = field(init=False, repr=False)
    r_fold: float = field(init=False, repr=False)
    _terms: tuple[bool, bool, bool] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        dist = np.array(self.coefficients, dtype=np.float64).ravel() if np.size(self.coefficients) else np.zeros(0)
        if dist.size not in DIST_LENGTHS:
            raise CalibrationError(
                f"dist: OpenCV takes {', '.join(map(str, DIST_LENGTHS))} coefficients, got {dist.size}"
            )
        if not np.all(np.isfinite(dist)):
            raise CalibrationError("dist: coefficients must be finite")
        k14 = np.zeros(14)
        k14[: dist.size] = dist
        tilt = None if k14[12] == 0 and k14[13] == 0 else _tilt_matrix(k14[12], k14[13])
        setattr_ = object.__setattr__
        setattr_(self, "coefficients", _readonly(dist))
        setattr_(self, "k14", _readonly(k14))
        setattr_(self, "tilt", None if tilt is None else _readonly(tilt))
        setattr_(self, "tilt_inv", None if tilt is None else _readonly(np.linalg.inv(tilt)))
        setattr_(self, "r_fold", _radial_fold(tuple(k14.tolist())))
        # Which optional terms are present: k3, the rational denominator, the thin prism.
        setattr_(self, "_terms", (bool(k14[4]), bool(np.any(k14[5:8])), bool(np.any(k14[8:12]))))

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Ideal normalised ``(N, 2)`` -> distorted normalised ``(N, 2)``, tilt included (before ``K``)."""
        k = self.k14
        has_k3, rational, prism = self._terms
        x, y = xy[:, 0], xy[:, 1]
        xx, yy, xy2 = x * x, y * y, 2.0 * x * y
        r2 = xx + yy
        radial = 1 + (k[0] + ((k[1] + k[4] * r2) if has_k3 else k[1]) * r2) * r2
        if rational:
            radial = radial / (1 + (k[5] + (k[6] + k[7] * r2) * r2) * r2)
        out = np.empty_like(xy)
        out[:, 0] = x * radial + k[2] * xy2 + k[3] * (r2 + 2 * xx)
        out[:, 1] = y * radial + k[2] * (r2 + 2 * yy) + k[3] * xy2
        if prism:
            out[:, 0] += (k[8] + k[9] * r2) * r2
            out[:, 1] += (k[10] + k[11] * r2) * r2
        return self.apply_tilt(out)

    def parts(
        self, x: np.ndarray, y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Distorted ``(xd, yd)`` (before tilt) of ideal ``(x, y)`` and the Jacobian entries.

        Returns ``xd, yd, d xd/dx, d xd/dy, d yd/dx, d yd/dy``, each ``(N,)``; the hot loop of
        the inverse works on these flat arrays.
        """
        k = self.k14
        has_k3, rational, prism = self._terms
        p1, p2 = k[2], k[3]
        xx, yy, xy2 = x * x, y * y, 2.0 * x * y
        r2 = xx + yy
        num = 1 + (k[0] + ((k[1] + k[4] * r2) if has_k3 else k[1]) * r2) * r2
        d_num = k[0] + ((2 * k[1] + 3 * k[4] * r2) if has_k3 else 2 * k[1]) * r2
        if rational:
            den = 1 + (k[5] + (k[6] + k[7] * r2) * r2) * r2
            radial = num / den
            d_den = k[5] + (2 * k[6] + 3 * k[7] * r2) * r2
            d_radial = (d_num - radial * d_den) / den  # d radial / d r2
        else:
            radial, d_radial = num, d_num
        xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * xx)
        yd = y * radial + p1 * (r2 + 2 * yy) + p2 * xy2
        cross = xy2 * d_radial + 2 * p1 * x + 2 * p2 * y
        j00 = radial + 2 * xx * d_radial + 2 * p1 * y + 6 * p2 * x
        j01 = cross
        j10 = cross
        j11 = radial + 2 * yy * d_radial + 6 * p1 * y + 2 * p2 * x
        if prism:
            prism_x = k[8] + 2 * k[9] * r2  # d (s1 r2 + s2 r2^2) / d r2
            prism_y = k[10] + 2 * k[11] * r2
            xd = xd + (k[8] + k[9] * r2) * r2
            yd = yd + (k[10] + k[11] * r2) * r2
            j00 = j00 + 2 * x * prism_x
            j01 = cross + 2 * y * prism_x
            j10 = cross + 2 * x * prism_y
            j11 = j11 + 2 * y * prism_y
        return xd, yd, j00, j01, j10, j11

    def jacobian(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distorted points ``(N, 2)`` and the ``(N, 2, 2)`` Jacobian, both before tilt."""
        xd, yd, j00, j01, j10, j11 = self.parts(xy[:, 0], xy[:, 1])
        jac = np.stack([np.stack([j00, j01], axis=-1), np.stack([j10, j11], axis=-1)], axis=-2)
        return np.column_stack([xd, yd]), jac

    def apply_tilt(self, xy: np.ndarray) -> np.ndarray:
        """The tilted sensor's map on ``(N, 2)`` distorted points (the identity without tilt)."""
        return xy if self.tilt is None else _apply_projective(self.tilt, xy)

    def tilt_jacobian(self, xy: np.ndarray) -> np.ndarray | None:
        """``(N, 2, 2)`` Jacobian of :meth:`apply_tilt` at ``(N, 2)`` points; ``None`` without tilt."""
        return None if self.tilt is None else _projective_jacobian(self.tilt, xy)

    def undistort(self, xy: ArrayLike) -> np.ndarray:
        """Distorted normalised ``(N, 2)`` -> ideal normalised ``(N, 2)``: the inverse of :meth:`distort`.

        ``NaN`` rows where there is no preimage inside :attr:`r_fold`.
        """
        target = np.asarray(xy, dtype=np.float64)
        with np.errstate(all="ignore"):
            if self.tilt_inv is not None:
                target = _apply_projective(self.tilt_inv, target)
            return self._newton(target)

    def _newton(self, target: np.ndarray) -> np.ndarray:
        """Solve ``distort(xy) = target`` (before tilt) for ``(N, 2)`` targets; ``NaN`` if no solution.

        Damped Newton: a step is taken when it lowers the residual, otherwise halved (up to
        :data:`_NEWTON_HALVINGS` times). One evaluation of the model and its Jacobian per
        iteration; converged points leave the working set.
        """
        if not np.any(self.k14[:12]):
            return target.copy()
        n = target.shape[0]
        out_x, out_y = target[:, 0].copy(), target[:, 1].copy()
        out_err = np.full(n, np.inf)
        out_det = np.zeros(n)
        scale_ref = np.maximum(1.0, np.hypot(target[:, 0], target[:, 1]))
        # The working set: indices, targets, the current point, its residual and Jacobian.
        idx = np.arange(n)
        tx, ty, ref = target[:, 0], target[:, 1], scale_ref
        # Start from the target itself, pulled inside the fold: a target beyond the fold radius (a
        # barrel lens pushes points outwards) sits where the Jacobian nearly vanishes, and Newton
        # from there jumps into the outer branch of the polynomial and never comes back.
        pull = np.minimum(1.0, 0.95 * self.r_fold / np.maximum(np.hypot(tx, ty), 1e-300))
        x, y = tx * pull, ty * pull
        xd, yd, j00, j01, j10, j11 = self.parts(x, y)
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
            cxd, cyd, c00, c01, c10, c11 = self.parts(cx, cy)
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
        good &= np.hypot(out_x, out_y) < self.r_fold
        xy = np.column_stack([out_x, out_y])
        xy[~good] = np.nan
        return xy

