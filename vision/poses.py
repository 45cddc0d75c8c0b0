"""What the tracker publishes every vision period: poses with quality, and the tracker's health.

Everything here is plain data (numpy arrays and small frozen dataclasses) so a recorder can log it
and a replay can feed it back unchanged.

Frames and units: positions are in the world frame (metres, right-handed, floor Z = 0, Z up), the
pose of a robot is the point of its axis on the floor plane; headings are radians counter-clockwise
from world +X, wrapped to [-pi, pi) by :func:`wrap_angle` (the project's convention, as in
:mod:`control` and :mod:`robots`); times are seconds on the run clock (mid-exposure of the frames
the poses come from).

Quality. Every pose carries ``error_m``, the expected 1-sigma position error in metres (the
centroid error of its discs in pixels times each camera's pixel footprint, fused over the cameras
that saw it, plus the distance a robot may have moved since it was last seen), and ``quality``,
a number in 0..1 that is a fixed monotone function of that error:
``quality = exp(-error_m / QUALITY_SCALE_M)`` with ``QUALITY_SCALE_M = 5 mm`` (the accuracy the
paper's lab reports). A fresh fix of a few tenths of a millimetre has quality ~0.95; a robot that
has not been seen for a while falls towards 0 before it is reported lost.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Error scale of :attr:`PoseSet.quality` (m): quality = exp(-error_m / QUALITY_SCALE_M).
QUALITY_SCALE_M = 0.005


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles (radians) wrapped to ``[-pi, pi)``; NaN stays NaN.

    >>> from vision.poses import wrap_angle
    >>> wrap_angle(np.array([np.pi, -np.pi, 3.5 * np.pi])) / np.pi
    array([-1. , -1. , -0.5])
    """
    w = np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi
    # An angle just below -pi lands on +pi after rounding: fold it back to -pi.
    return np.where(w >= np.pi, w - 2 * np.pi, w)


def quality_from_error(error_m: np.ndarray) -> np.ndarray:
    """Map expected position errors (m) to qualities in 0..1 (see the module docstring)."""
    return np.exp(-np.asarray(error_m, dtype=np.float64) / QUALITY_SCALE_M)


@dataclass(frozen=True)
class CameraHealth:
    """How one camera did this tick.

    Attributes
    ----------
    name:
        The camera's name (its calibration's ``name``, or ``cam<i>``).
    frames_ok, frames_missing, frames_stale:
        Counts since the tracker started: frames used; ticks without a frame from this camera;
        frames dropped because their timestamp was older than the tick allows.
    delivering:
        Whether this camera delivered a usable frame this tick. When it did not, the robots in the
        part of the table only it covers are not seen: the tracker reports it ``uncovered``.
    blobs:
        Colour blobs detected this tick.
    unmatched_blobs:
        Blobs that fitted no marker this tick (distractors, fragments, robots at the image edge).
    markers:
        Markers (body + heading pairs) identified this tick.
    """

    name: str
    frames_ok: int = 0
    frames_missing: int = 0
    frames_stale: int = 0
    delivering: bool = False
    blobs: int = 0
    unmatched_blobs: int = 0
    markers: int = 0


@dataclass(frozen=True)
class TrackerHealth:
    """The tracker's health for one tick.

    Attributes
    ----------
    cameras:
        One :class:`CameraHealth` per camera, in the tracker's camera order.
    disagreement_m:
        Median distance (m) between the two cameras' positions of the robots both saw this tick,
        NaN when no robot was seen by both. The cameras' built-in accuracy check: it grows when a
        calibration drifts.
    n_both:
        Number of robots seen by both cameras this tick.
    uncovered:
        Names of the cameras that delivered no usable frame this tick: the area only they see is
        not covered, robots there coast and are reported lost after the configured time.
    """

    cameras: tuple[CameraHealth, ...] = ()
    disagreement_m: float = float("nan")
    n_both: int = 0
    uncovered: tuple[str, ...] = ()


def _empty_f(*shape: int) -> np.ndarray:
    return np.empty((0, *shape), dtype=np.float64)


@dataclass(frozen=True)
class PoseSet:
    """The poses of every tracked robot at one vision tick (plain data; see the module docstring).

    Attributes
    ----------
    t:
        Time of the poses (s, run clock, mid-exposure).
    ids:
        ``(N,) int64`` robot ids (from the marker configuration), sorted ascending.
    xy:
        ``(N, 2)`` world positions (m) of the robots' axes.
    theta:
        ``(N,)`` headings (rad, world frame, counter-clockwise from +X, in [-pi, pi)).
    age:
        ``(N,)`` seconds since each robot was last seen; 0 for a robot seen this tick. A robot not
        seen this tick is predicted at constant velocity (never frozen) until it is lost.
    error_m:
        ``(N,)`` expected 1-sigma position error (m).
    quality:
        ``(N,)`` in 0..1, ``exp(-error_m / QUALITY_SCALE_M)``.
    cameras:
        ``(N,) uint8`` bitmask of the cameras that saw each robot this tick (bit i = camera i).
    lost:
        Ids reported lost at this tick (not seen for longer than the configured time). They are
        not among ``ids`` any more; a lost robot that reappears is tracked again.
    health:
        The tracker's :class:`TrackerHealth` for this tick.
    """

    t: float
    ids: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    xy: np.ndarray = field(default_factory=lambda: _empty_f(2))
    theta: np.ndarray = field(default_factory=lambda: _empty_f())
    age: np.ndarray = field(default_factory=lambda: _empty_f())
    error_m: np.ndarray = field(default_factory=lambda: _empty_f())
    quality: np.ndarray = field(default_factory=lambda: _empty_f())
    cameras: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.uint8))
    lost: tuple[int, ...] = ()
    health: TrackerHealth = field(default_factory=TrackerHealth)

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def index_of(self, robot_id: int) -> int | None:
        """Row of ``robot_id`` in the arrays, or None when it is not tracked at this tick."""
        rows = np.flatnonzero(self.ids == robot_id)
        return int(rows[0]) if rows.size else None

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary (lists and numbers; NaN disagreement becomes None)."""
        dis = self.health.disagreement_m
        return {
            "t": float(self.t),
            "robots": [
                {
                    "id": int(self.ids[i]),
                    "x": float(self.xy[i, 0]),
                    "y": float(self.xy[i, 1]),
                    "theta": float(self.theta[i]),
                    "age": float(self.age[i]),
                    "error_m": float(self.error_m[i]),
                    "quality": float(self.quality[i]),
                    "cameras": int(self.cameras[i]),
                }
                for i in range(len(self))
            ],
            "lost": [int(i) for i in self.lost],
            "health": {
                "disagreement_m": None if np.isnan(dis) else float(dis),
                "n_both": int(self.health.n_both),
                "uncovered": list(self.health.uncovered),
                "cameras": [
                    {
                        "name": c.name,
                        "delivering": c.delivering,
                        "frames_ok": c.frames_ok,
                        "frames_missing": c.frames_missing,
                        "frames_stale": c.frames_stale,
                        "blobs": c.blobs,
                        "unmatched_blobs": c.unmatched_blobs,
                        "markers": c.markers,
                    }
                    for c in self.health.cameras
                ],
            },
        }
