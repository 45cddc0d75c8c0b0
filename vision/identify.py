"""Pairing colour blobs into markers: which body disc goes with which heading disc.

A marker is a body disc and a smaller heading disc whose ordered colour pair is a configured
robot (see :mod:`vision.markers`). Blobs are first gated by shape and size: round (``roundness``),
filled (``fill``: a cup's rim seen from above is a ring), and of the area a body or a heading disc
has at that place of the image (the disc's diameter over the camera's pixel footprint on the
marker plane). The body and heading candidates are then paired one-to-one by an assignment
(:func:`scipy.optimize.linear_sum_assignment`): the cost of a pair is the squared relative
deviation of its centre distance from the expected one (the heading offset over the pixel
footprint), pairs whose colours are no configured robot or whose distance is outside the gate are
not allowed. An assignment, not a nearest-neighbour search per blob: two robots can never share a
blob. Blobs left without a partner (a red cup on the table, a fragment, a robot cut by the image
border) are counted as unmatched and ignored.

Pixel convention: OpenCV's ``(u, v)``, centre of the top-left pixel at (0, 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from vision.detect import Blobs
from vision.errors import VisionError
from vision.geometry import PlaneCamera, PlaneMap
from vision.markers import MarkerConfig

_BIG = 1e9


@dataclass(frozen=True)
class IdentifyConfig:
    """Gates of the pairing (dimensionless ratios).

    Attributes
    ----------
    min_roundness:
        Smallest ratio of a blob's second-moment axes (1 for a disc seen head-on).
    fill_range:
        Range of a blob's area over that of the ellipse with its second moments (1 for a disc).
    area_range:
        Range of a blob's area over the expected area of the disc it would be (the upper bound
        for body discs: a heading disc's area is bounded by its being nearer the heading disc's
        than the body disc's, since a small disc blurred into its top measures larger).
    distance_tolerance:
        Largest relative deviation of a pair's centre distance from the expected distance.
    """

    min_roundness: float = 0.6
    fill_range: tuple[float, float] = (0.6, 1.3)
    area_range: tuple[float, float] = (0.45, 1.8)
    distance_tolerance: float = 0.25

    def __post_init__(self) -> None:
        if not 0 <= self.min_roundness <= 1:
            raise VisionError(f"identify config: min_roundness must lie in [0, 1], got {self.min_roundness!r}")
        for name in ("fill_range", "area_range"):
            lo, hi = getattr(self, name)
            if not 0 < lo < hi:
                raise VisionError(f"identify config: {name} must be (low, high) with 0 < low < high")
        if not 0 < self.distance_tolerance < 1:
            raise VisionError("identify config: distance_tolerance must lie in (0, 1)")


@dataclass(frozen=True)
class Markers:
    """Markers identified in one frame (one row per marker).

    Attributes
    ----------
    ids:
        ``(M,) int64`` robot ids of the colour pairs.
    body_uv, head_uv:
        ``(M, 2)`` image positions (pixels) of the body and heading disc centres.
    body_blob, head_blob:
        ``(M,) int64`` rows of the two blobs in the frame's :class:`~vision.detect.Blobs`.
    unmatched:
        Number of blobs of the frame that are in no marker.
    body_xyz, head_xyz:
        ``(M, 3)`` the disc centres mapped onto the marker plane (world frame, metres).
    footprint_m:
        ``(M,)`` the camera's pixel footprint (metres per pixel) at the body discs.
    """

    ids: np.ndarray
    body_uv: np.ndarray
    head_uv: np.ndarray
    body_blob: np.ndarray
    head_blob: np.ndarray
    unmatched: int
    body_xyz: np.ndarray
    head_xyz: np.ndarray
    footprint_m: np.ndarray

    def __len__(self) -> int:
        return int(self.ids.shape[0])


def _no_markers(unmatched: int) -> Markers:
    """No marker among a frame's ``unmatched`` blobs (empty arrays of the right shapes)."""
    return Markers(
        np.empty(0, np.int64), np.empty((0, 2)), np.empty((0, 2)),
        np.empty(0, np.int64), np.empty(0, np.int64), unmatched,
        np.empty((0, 3)), np.empty((0, 3)), np.empty(0),
    )


class Identifier:
    """Pairs blobs into the markers of a marker configuration.

    Parameters
    ----------
    markers:
        The marker configuration (colour pairs, disc sizes, height).
    config:
        Gates of the pairing.
    """

    def __init__(self, markers: MarkerConfig, config: IdentifyConfig | None = None) -> None:
        self.markers = markers
        self.config = config if config is not None else IdentifyConfig()
        names = markers.colour_names
        index = {n: i for i, n in enumerate(names)}
        k = len(names)
        self.pair_id = np.full((k, k), -1, dtype=np.int64)
        for spec in markers.robots:
            self.pair_id[index[spec.body], index[spec.heading]] = spec.robot_id
        self.colour_names = names

    def identify(self, blobs: Blobs, camera: PlaneCamera) -> Markers:
        """The markers among one frame's blobs.

        Parameters
        ----------
        blobs:
            The frame's blobs (colour indices must follow the marker configuration's colour
            order).
        camera:
            The camera of the frame: gives the expected disc sizes and distances in pixels (a
            :class:`~vision.geometry.PlaneMap` of the marker plane maps and measures in one step).

        Returns
        -------
        The :class:`Markers` found (empty arrays when there are none).
        """
        cfg = self.config
        n = len(blobs)
        if n and blobs.colour_names != self.colour_names:
            raise VisionError(
                "identify: blob colour classes "
                f"{blobs.colour_names} differ from the marker configuration's {self.colour_names}"
            )
        if n < 2:
            return _no_markers(n)
        m = self.markers
        if isinstance(camera, PlaneMap) and camera.z == m.height_m:
            plane, footprint = camera.plane_and_footprint(blobs.uv)
        else:
            plane = camera.image_to_plane(blobs.uv, m.height_m)
            footprint = camera.pixel_footprint(plane)
        ok = (
            (blobs.colour >= 0)
            & np.isfinite(footprint)
            & (blobs.roundness >= cfg.min_roundness)
            & (blobs.fill >= cfg.fill_range[0])
            & (blobs.fill <= cfg.fill_range[1])
        )
        fp = np.where(np.isfinite(footprint), footprint, 1.0)
        body_area = np.pi * np.square(m.body_diameter_m / 2 / fp)
        head_area = np.pi * np.square(m.heading_diameter_m / 2 / fp)
        lo, hi = cfg.area_range
        # A blob is a body or a heading candidate, whichever disc its area is nearer (log ratio),
        # so no blob can be both halves of one marker; that also bounds a heading disc's area
        # from above (a small disc blurred into its top measures larger than it is) and a body
        # disc's from below.
        area = np.maximum(blobs.area, 1e-9)
        nearer_body = np.abs(np.log(area / body_area)) <= np.abs(np.log(area / head_area))
        is_body = ok & nearer_body & (area >= lo * body_area) & (area <= hi * body_area)
        is_head = ok & ~nearer_body & (area >= lo * head_area)
        b = np.flatnonzero(is_body)
        h = np.flatnonzero(is_head)
        if b.size == 0 or h.size == 0:
            return _no_markers(n)
        ids = self.pair_id[blobs.colour[b][:, None], blobs.colour[h][None, :]]
        expected = (m.heading_offset_m / fp[b])[:, None]
        d = np.hypot(
            blobs.uv[h][None, :, 0] - blobs.uv[b][:, None, 0],
            blobs.uv[h][None, :, 1] - blobs.uv[b][:, None, 1],
        )
        rel = (d - expected) / expected
        allowed = (ids >= 0) & (np.abs(rel) <= cfg.distance_tolerance)
        if not allowed.any():
            return _no_markers(n)
        cost = np.where(allowed, np.square(rel), _BIG)
        rows, cols = linear_sum_assignment(cost)
        keep = cost[rows, cols] < _BIG
        rows, cols = rows[keep], cols[keep]
        bi, hi_ = b[rows], h[cols]
        return Markers(
            ids=ids[rows, cols],
            body_uv=blobs.uv[bi],
            head_uv=blobs.uv[hi_],
            body_blob=bi,
            head_blob=hi_,
            unmatched=n - 2 * bi.size,  # a blob is a body or a heading candidate, never both
            body_xyz=plane[bi],
            head_xyz=plane[hi_],
            footprint_m=footprint[bi],
        )
