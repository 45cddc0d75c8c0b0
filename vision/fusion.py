"""Merging the cameras' measurements of the same robots into one pose each.

A robot seen by several cameras gets the inverse-variance weighted mean of their positions (each
camera's expected error is its pixel footprint at the robot times the centroid error) and the
weighted circular mean of their headings; a robot seen by one camera is taken from it. The
distance between the two cameras' positions of a robot both saw is the cameras' disagreement: the
calibrations' built-in accuracy check, reported as a health figure.

Frames and units: world frame, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vision.poses import wrap_angle


@dataclass(frozen=True)
class Fused:
    """Fused measurements of R robots (rows follow the input's robot axis).

    Attributes
    ----------
    seen:
        ``(R,) bool``: seen by at least one camera.
    xy:
        ``(R, 2)`` world positions (m); NaN where not seen.
    theta:
        ``(R,)`` headings (rad); NaN where not seen.
    error_m:
        ``(R,)`` expected 1-sigma error of the fused position (m); NaN where not seen.
    cameras:
        ``(R,) uint8`` bitmask of the cameras that saw each robot (bit c = camera c).
    disagreement_m:
        ``(R,)`` largest distance (m) between two cameras' positions of a robot; NaN unless seen by
        at least two cameras.
    """

    seen: np.ndarray
    xy: np.ndarray
    theta: np.ndarray
    error_m: np.ndarray
    cameras: np.ndarray
    disagreement_m: np.ndarray

    @property
    def median_disagreement_m(self) -> float:
        """Median disagreement (m) over the robots seen by two cameras; NaN when there is none."""
        d = np.sort(self.disagreement_m[~np.isnan(self.disagreement_m)])
        if d.size == 0:
            return float("nan")
        half = d.size // 2  # the median of np.median, without its overhead on a few dozen values
        return float(d[half]) if d.size % 2 else float((d[half - 1] + d[half]) / 2)

    @property
    def n_both(self) -> int:
        """Number of robots seen by at least two cameras."""
        return int(np.count_nonzero(~np.isnan(self.disagreement_m)))


def fuse(xy: np.ndarray, theta: np.ndarray, error_m: np.ndarray, seen: np.ndarray) -> Fused:
    """Fuse C cameras' measurements of R robots.

    Parameters
    ----------
    xy:
        ``(C, R, 2)`` world positions (m) per camera and robot (any value where not seen).
    theta:
        ``(C, R)`` headings (rad).
    error_m:
        ``(C, R)`` expected 1-sigma position errors (m), positive where seen.
    seen:
        ``(C, R) bool``: camera c measured robot r.

    Returns
    -------
    The :class:`Fused` measurements, one row per robot.
    """
    xy = np.asarray(xy, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    error_m = np.asarray(error_m, dtype=np.float64)
    seen = np.asarray(seen, dtype=bool)
    n_cam, n_rob = seen.shape
    any_seen = seen.any(axis=0)
    w = np.zeros((n_cam, n_rob))
    np.divide(1.0, np.square(error_m, where=seen, out=np.ones_like(error_m)), out=w, where=seen)
    wsum = w.sum(axis=0)
    safe = np.where(any_seen, wsum, 1.0)
    xy0 = np.where(seen[:, :, None], xy, 0.0)
    fused_xy = (w[:, :, None] * xy0).sum(axis=0) / safe[:, None]
    th0 = np.where(seen, theta, 0.0)
    s = (w * np.sin(th0)).sum(axis=0)
    c = (w * np.cos(th0)).sum(axis=0)
    fused_theta = wrap_angle(np.arctan2(s, c))
    fused_err = np.sqrt(1.0 / safe)
    bits = (seen.astype(np.uint8) << np.arange(n_cam, dtype=np.uint8)[:, None]).sum(
        axis=0, dtype=np.uint8
    )
    disagreement = np.full(n_rob, np.nan)
    if n_cam >= 2:
        d = np.zeros(n_rob)
        for a in range(n_cam):
            for b in range(a + 1, n_cam):
                both = seen[a] & seen[b]
                diff = np.where(both[:, None], xy0[a] - xy0[b], 0.0)
                dab = np.hypot(diff[:, 0], diff[:, 1])
                d = np.maximum(d, dab)
        multi = seen.sum(axis=0) >= 2
        disagreement[multi] = d[multi]
    nan = ~any_seen
    fused_xy[nan] = np.nan
    fused_theta[nan] = np.nan
    fused_err[nan] = np.nan
    return Fused(any_seen, fused_xy, fused_theta, fused_err, bits, disagreement)
