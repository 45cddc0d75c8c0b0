"""The tracker pipeline: frames of the cameras in, a :class:`~vision.poses.PoseSet` out, every tick.

One tick: for each camera that delivered a fresh frame, detect the colour blobs
(:mod:`vision.detect`), pair them into markers (:mod:`vision.identify`), map the disc centres
onto the marker plane (:mod:`vision.geometry`); then assign the markers to the robots' tracks,
fuse the cameras (:mod:`vision.fusion`) and update the tracks (:mod:`vision.tracks`).

Detection runs on the whole frame (at full resolution, so that a marker's two discs stay apart
down to a 1 px gap) while nothing is tracked. After that a tick examines only patches around the
predicted disc positions of the tracked robots (the disc plus ``window_margin_px`` on each side),
plus a cheap search of one pixel in every ``search_step`` x ``search_step`` block (about a third
of the smallest body disc across; :func:`vision.detect.search_candidates`) for marker-coloured
blobs that nothing explains: not near a blob the windows measured, nor where the camera last
found clutter (blobs in no marker: a cup, a loose disc). Each unexplained blob,
and each robot the camera saw at the previous tick that its windows missed, gets a region of
the frame searched at full resolution as the whole frame would be (the marker around the blob;
the robot's motion gate), so a robot lost or new is found again at the first tick it is
visible, at the cost of its region. The whole frame is searched only when a robot the camera saw
is not found even within its gate (occluded, picked up), or every ``full_frame_every`` ticks
when that is set. Clutter is looked at again ``clutter_every`` ticks after it was found, so a
robot put down on clutter is found within that many ticks.

A camera that delivers no frame, or only a stale one, is reported ``uncovered``: the other goes
on, and the robots only it saw coast and are reported lost after the configured time.

Frames: world (metres, radians), image (pixels, OpenCV's convention); times are seconds on the
run clock, mid-exposure.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from calibration.camera import CameraModel
from calibration.white_balance import frame_gains, neutral_gains
from vision.detect import (
    Blobs,
    ColourTable,
    DetectConfig,
    detect,
    find_candidates,
    refine,
    refine_frames,
    search_candidates,
    search_frames,
)
from vision.errors import VisionError
from vision.frames import Frame
from vision.geometry import PlaneMap, poses_from_plane
from vision.identify import IdentifyConfig, Identifier, Markers
from vision.markers import MarkerConfig
from vision.poses import CameraHealth, PoseSet, TrackerHealth, quality_from_error
from vision.tracks import Measurements, TrackingConfig, TrackTable

if TYPE_CHECKING:
    from vision.sources import FrameSource


#: A camera's predicted pixels (:meth:`Tracker._predicted_pixels`) and the blobs of its windows.
_Windows = tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], Blobs]

#: Directions (degrees from the robot's heading) in which its top is sampled for the white balance.
_TOP_ANGLES_DEG = (90.0, 135.0, 180.0, 225.0, 270.0)


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of the tracker pipeline.

    Attributes
    ----------
    period_s:
        The vision period (s): :meth:`Tracker.track` paces itself to it when asked to.
    max_skew_s:
        A frame older than the newest frame of the tick by more than this (s), or not newer than
        the camera's previous frame, is stale and not used.
    centroid_error_px:
        Expected 1-sigma centroid error of a disc (pixels): sets the fusion weights and the
        reported errors (with each camera's pixel footprint).
    full_frame_every:
        Run the whole-frame detection every this many ticks (1 = at every tick, the reference
        the windowed path is checked against); None (the default) runs it only when needed: while
        nothing is tracked, and on a camera where a robot it saw at the previous tick is found
        neither where it was predicted nor anywhere within its motion gate.
    clutter_every:
        A blob of the coarse search that the camera's last look at full resolution found in no
        marker (a cup, a loose disc: "clutter") is looked at again after this many ticks.
    window_margin_px:
        Extra room (pixels) around a predicted disc in the windowed detection: a disc predicted
        further off than that is found in the robot's motion gate at the same tick (a region),
        at that region's cost.
    search_downscale:
        Sampling step (pixels) of the per-tick search for unexplained blobs (integer >= 1); None
        (the default) takes the step nearest a third of the smallest body disc the cameras see,
        about three samples across it (7 px at 0.78 px/mm, 4 px at 0.45 px/mm).
    white_balance_every:
        Re-estimate each camera's white balance every this many ticks, from the tops of the robots
        it found (neutral by the marker convention; from the frame's most neutral pixels at the
        first frame, or with fewer than four robots in view): the colours are judged after it.
    threads:
        Run each camera after the first in a worker thread of its own: OpenCV releases the GIL,
        but the many small numpy steps of a camera's tick hold it, so the tick is shorter only
        where OpenCV's share dominates (``bench/vision.py --threads`` measures it; off by
        default); the tracker's :meth:`Tracker.close` (or ``with``) ends the threads.
    detect, identify, tracking:
        Settings of the stages.
    """

    period_s: float = 0.1
    max_skew_s: float = 0.05
    centroid_error_px: float = 0.05
    full_frame_every: int | None = None
    clutter_every: int = 10
    window_margin_px: float = 10.0
    search_downscale: int | None = None
    white_balance_every: int = 10
    threads: bool = False
    detect: DetectConfig = field(default_factory=DetectConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def __post_init__(self) -> None:
        for name in ("period_s", "max_skew_s", "centroid_error_px", "window_margin_px"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise VisionError(f"tracker config: {name} must be positive, got {value!r}")
        for name, optional in (("search_downscale", True), ("white_balance_every", False),
                               ("full_frame_every", True), ("clutter_every", False)):
            value = getattr(self, name)
            if optional and value is None:
                continue
            if not isinstance(value, int) or value < 1:
                allowed = "an integer >= 1 or None" if optional else "an integer >= 1"
                raise VisionError(f"tracker config: {name} must be {allowed}, got {value!r}")


@dataclass(frozen=True)
class CameraTick:
    """What one camera contributed to a tick (for viewers and recorders).

    ``blobs`` and ``markers`` are None when the camera delivered no usable frame; ``full_frame``
    says whether the whole frame was searched, ``regions`` how many regions of it were searched at
    full resolution besides the windows around the predicted discs (0 on a plain windowed tick).
    """

    camera: str
    timestamp: float
    blobs: Blobs | None
    markers: Markers | None
    full_frame: bool
    regions: int = 0


def _body_px(cameras: Sequence[CameraModel], markers: MarkerConfig) -> tuple[float, float]:
    """Smallest and largest diameters (pixels) of a body disc anywhere on the cameras' images."""
    finest, coarsest = np.inf, 0.0
    for cam in cameras:
        w, h = cam.image_size
        u, v = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
        plane = cam.image_to_plane(np.column_stack([u.ravel(), v.ravel()]), markers.height_m)
        fp = cam.pixel_footprint(plane)
        fp = fp[np.isfinite(fp)]
        if fp.size:
            finest, coarsest = min(finest, float(fp.min())), max(coarsest, float(fp.max()))
    if not np.isfinite(finest):
        raise VisionError("tracker: the cameras do not see the marker plane")
    return markers.body_diameter_m / coarsest, markers.body_diameter_m / finest


def _far_from(points: np.ndarray, known: np.ndarray, radius: float) -> np.ndarray:
    """``(N,)`` bool: which of ``points`` (pixels) lie farther than ``radius`` from all ``known``."""
    if points.shape[0] == 0 or known.shape[0] == 0:
        return np.ones(points.shape[0], dtype=bool)
    d2 = np.square(points[:, None, :] - known[None, :, :]).sum(axis=2)
    return d2.min(axis=1) > radius * radius


def _all_in(ids: np.ndarray, among: np.ndarray) -> bool:
    """Whether every id of ``ids`` is among ``among``."""
    return bool(_each_in(ids, among).all())


def _each_in(ids: np.ndarray, among: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: which of ``ids`` are among ``among`` (``np.isin`` for a few dozen ids)."""
    return (ids[:, None] == among[None, :]).any(axis=1)


def _patch(disc_px: float, margin_px: float) -> int:
    """Odd patch side (pixels) holding a disc of ``disc_px`` plus ``margin_px`` on each side."""
    return max(int(np.ceil(disc_px + 2 * margin_px)) | 1, 9)


class Tracker:
    """Two-camera (or more) colour-marker tracker with persistent identities.

    Parameters
    ----------
    cameras:
        The calibrated cameras, in the order of the frames given to :meth:`process`.
    markers:
        The marker configuration (robots, colours, disc sizes, height).
    config:
        Pipeline settings; defaults when None. The refine patch sizes are derived from the disc
        size in pixels (the given ``detect.patch_px`` is replaced), and the whole-frame pass runs
        at full resolution (``detect.downscale`` is replaced by 1).

    Attributes
    ----------
    find_config, window_config:
        The detection settings of the whole-frame and of the windowed passes.
    search_step:
        Sampling step (pixels) of the per-tick search (``config.search_downscale`` resolved).
    last:
        What each camera contributed to the last tick (:class:`CameraTick`).
    """

    def __init__(
        self,
        cameras: Sequence[CameraModel],
        markers: MarkerConfig,
        config: TrackerConfig | None = None,
    ) -> None:
        if not cameras:
            raise VisionError("tracker: no cameras given")
        if len(cameras) > 8:
            raise VisionError("tracker: at most 8 cameras (the camera bitmask is a uint8)")
        self.cameras = tuple(cameras)
        self.names = tuple(c.name or f"cam{i}" for i, c in enumerate(self.cameras))
        self.markers = markers
        cfg = config if config is not None else TrackerConfig()
        smallest_px, body_px = _body_px(self.cameras, markers)
        self.search_step = cfg.search_downscale or max(round(smallest_px / 3), 1)
        # One patch size for every disc: a second, smaller mosaic for the heading discs costs
        # more in fixed overhead than its fewer pixels save (measured with bench/vision.py).
        self.find_config = replace(cfg.detect, patch_px=_patch(body_px, 4.0), downscale=1)
        # A search blob within this distance (pixels) of a known disc or clutter is explained: a
        # blob of a marker's two discs merged lies between their centres.
        self._px_per_m = body_px / markers.body_diameter_m  # the finest scale of the cameras
        offset_px = markers.heading_offset_m * self._px_per_m
        self._explained_px = max(0.75 * offset_px, 2.0 * self.search_step)
        # Half-side (pixels) of a region that holds the whole marker of a disc within it, with
        # room for the coarse search's imprecise centres.
        self._marker_half_px = offset_px + body_px / 2 + 2.0 * self.search_step
        self.window_config = replace(cfg.detect, patch_px=_patch(body_px, cfg.window_margin_px))
        # The top is sampled half-way between the body disc's edge and the robot's rim, in units
        # of the distance between the disc centres.
        self._top_ring = (markers.body_diameter_m + markers.robot_diameter_m) / 4 / markers.heading_offset_m
        self.config = cfg
        self.table = ColourTable(markers.colours)
        self.identifier = Identifier(markers, cfg.identify)
        self.planes = tuple(PlaneMap(cam, markers.height_m) for cam in self.cameras)
        self.tracks = TrackTable(markers.ids, cfg.tracking)
        n = len(self.cameras)
        self._ok = [0] * n
        self._missing = [0] * n
        self._stale = [0] * n
        self._last_ts: list[float | None] = [None] * n
        self._clutter: list[np.ndarray] = [np.empty((0, 2))] * n
        self._clutter_tick: list[np.ndarray] = [np.empty(0, np.int64)] * n
        self._gains: list[np.ndarray | None] = [None] * n
        self._tick = 0
        self._pool: ThreadPoolExecutor | None = None
        self._discs: tuple[tuple[int, float] | None, np.ndarray, np.ndarray] = (None, np.empty(0), np.empty(0))
        self.last: tuple[CameraTick, ...] = ()

    # ------------------------------------------------------------------ one tick

    def process(self, frames: Sequence[Frame | None]) -> PoseSet:
        """Run one tick on one frame per camera (None for a camera that delivered nothing).

        Returns
        -------
        The :class:`~vision.poses.PoseSet` of the tick, timestamped with the newest frame (or,
        when no camera delivered, one period after the previous tick).
        """
        if len(frames) != len(self.cameras):
            raise VisionError(f"tracker: {len(frames)} frames for {len(self.cameras)} cameras")
        newer = [
            f is not None and (self._last_ts[c] is None or f.timestamp > self._last_ts[c])
            for c, f in enumerate(frames)
        ]
        stamps = [f.timestamp for f, ok in zip(frames, newer, strict=True) if ok and f is not None]
        if stamps:
            t = max(stamps)
        elif self.tracks.t_last is not None:
            t = self.tracks.t_last + self.config.period_s
        else:
            t = 0.0
        every = self.config.full_frame_every
        use_full = (every is not None and self._tick % every == 0) or self._needs_full()
        per_camera: list[Measurements] = []
        details: list[CameraTick] = []
        healths: list[CameraHealth] = []
        work: list[tuple[int, Frame]] = []  # the cameras with a fresh frame, measured below
        for c, (cam, frame) in enumerate(zip(self.cameras, frames, strict=True)):
            name = self.names[c]
            if frame is None or not newer[c] or t - frame.timestamp > self.config.max_skew_s:
                self._missing[c] += frame is None
                self._stale[c] += frame is not None
                per_camera.append(Measurements.empty(t))
                details.append(CameraTick(name, t, None, None, False))
                healths.append(
                    CameraHealth(name, self._ok[c], self._missing[c], self._stale[c], False)
                )
                continue
            if frame.camera and cam.name and frame.camera != cam.name:
                raise VisionError(
                    f"tracker: frame from camera {frame.camera!r} given in the place of {cam.name!r}"
                )
            if (frame.image.shape[1], frame.image.shape[0]) != tuple(cam.image_size):
                raise VisionError(
                    f"tracker: frame {frame.index} of camera {name!r} is {frame.image.shape[1]}x"
                    f"{frame.image.shape[0]} pixels, but its calibration is for {cam.image_size[0]}x{cam.image_size[1]}"
                )
            self._ok[c] += 1
            self._last_ts[c] = frame.timestamp
            per_camera.append(Measurements.empty(t))
            details.append(CameraTick(name, frame.timestamp, None, None, False))
            healths.append(CameraHealth(name, self._ok[c], self._missing[c], self._stale[c], True))
            work.append((c, frame))
        for (c, frame), (blobs, found, full, regions) in zip(work, self._run_cameras(work, use_full), strict=True):
            name = self.names[c]
            per_camera[c] = self._measure(frame, found)
            details[c] = CameraTick(name, frame.timestamp, blobs, found, full, regions)
            healths[c] = CameraHealth(
                name, self._ok[c], self._missing[c], self._stale[c], True, len(blobs), found.unmatched, len(found)
            )
        update = self.tracks.step(t, per_camera)
        self._tick += 1
        self.last = tuple(details)
        alive = np.flatnonzero(update.alive)
        order = alive[np.argsort(self.tracks.ids[alive], kind="stable")]
        health = TrackerHealth(
            cameras=tuple(healths),
            disagreement_m=update.fused.median_disagreement_m,
            n_both=update.fused.n_both,
            uncovered=tuple(h.name for h in healths if not h.delivering),
        )
        error = update.error_m[order]
        return PoseSet(
            t=t,
            ids=self.tracks.ids[order].copy(),
            xy=update.xy[order],
            theta=update.theta[order],
            age=update.age[order],
            error_m=error,
            quality=quality_from_error(error),
            cameras=update.cameras[order],
            lost=tuple(int(i) for i in np.sort(self.tracks.ids[update.lost])),
            health=health,
        )

    def _run_cameras(self, work: list[tuple[int, Frame]], full: bool) -> list[tuple[Blobs, Markers, bool, int]]:
        """:meth:`_camera_tick` of each ``(camera, frame)``: the first in this thread, the others in
        the worker threads when ``config.threads`` (OpenCV releases the GIL).

        In one thread, every camera's coarse search runs in one pass, and so does the refine pass
        over every camera's windows (their fixed costs paid once a tick, not once a camera; the
        same results as a pass per camera).
        """
        if not self.config.threads or len(work) < 2:
            gains = [self._gains_for(c, f) for c, f in work]
            images = [f.image for _, f in work]
            searches = search_frames(images, self.table, self.find_config, self.search_step, gains)
            if full:
                return [
                    self._camera_tick(c, f, full, g, s)
                    for (c, f), g, s in zip(work, gains, searches, strict=True)
                ]
            plans = [self._predicted_pixels(c, f.timestamp) for c, f in work]
            windows = refine_frames(images, [p[0] for p in plans], self.table, self.window_config, gains)
            return [
                self._camera_tick(c, f, full, g, s, (p, w))
                for (c, f), g, s, p, w in zip(work, gains, searches, plans, windows, strict=True)
            ]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(len(self.cameras) - 1, thread_name_prefix="tracker")
        later = [self._pool.submit(self._camera_tick, c, f, full, self._gains_for(c, f)) for c, f in work[1:]]
        first = self._camera_tick(*work[0], full, self._gains_for(*work[0]))
        return [first] + [f.result() for f in later]

    def close(self) -> None:
        """End the worker threads (with ``config.threads``); the tracker can go on without them."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> Tracker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _needs_full(self) -> bool:
        """Whole-frame detection is needed: nothing is tracked."""
        return not self.tracks.alive.any()

    def _gains_for(self, c: int, frame: Frame) -> np.ndarray:
        """Camera ``c``'s white-balance gains (from ``frame``'s most neutral pixels at its first)."""
        gains = self._gains[c]
        if gains is None:
            gains = self._gains[c] = frame_gains(frame.image)
        return gains

    def _camera_tick(
        self,
        c: int,
        frame: Frame,
        full: bool,
        gains: np.ndarray,
        search: np.ndarray | None = None,
        windows: _Windows | None = None,
    ) -> tuple[Blobs, Markers, bool, int]:
        """Detect, identify and map one camera's frame with the white balance ``gains``.

        Returns the blobs, the markers, whether the whole frame was searched and how many
        regions were (see :meth:`_detect`, and there for ``search`` and ``windows``).
        """
        blobs, found, full, regions = self._detect(c, frame, full, gains, search, windows)
        if self._tick % self.config.white_balance_every == 0:
            self._gains[c] = self._top_gains(frame.image, found)
        return blobs, found, full, regions

    def _top_gains(self, image: np.ndarray, found: Markers) -> np.ndarray:
        """White-balance gains that make the tops of the robots ``found`` grey.

        The top around the body disc is neutral by the marker convention (``docs/tracking.md``):
        it is sampled at five points half-way between the body disc's edge and the robot's rim,
        away from the heading disc. With fewer than 16 usable samples (fewer than four robots
        seen, or the tops clipped white), the gains come from the whole frame's most neutral
        pixels instead.
        """
        if len(found) >= 4:
            d = found.head_uv - found.body_uv
            length = np.hypot(d[:, 0], d[:, 1])[:, None]
            ahead = d / np.maximum(length, 1e-9)
            left = np.column_stack([-ahead[:, 1], ahead[:, 0]])
            radius = self._top_ring * length  # pixels, per robot
            ang = np.deg2rad(_TOP_ANGLES_DEG)
            pts = found.body_uv[:, None, :] + radius[:, :, None] * (
                np.cos(ang)[None, :, None] * ahead[:, None, :] + np.sin(ang)[None, :, None] * left[:, None, :]
            )
            h, w = image.shape[:2]
            u = np.clip(np.rint(pts[..., 0]).astype(np.int64), 0, w - 1).ravel()
            v = np.clip(np.rint(pts[..., 1]).astype(np.int64), 0, h - 1).ravel()
            samples = image[v, u]
            top = samples.max(axis=1)
            if np.count_nonzero((top >= 20) & (top <= 250)) >= 16:
                return neutral_gains(samples.reshape(-1, 1, 3), fraction=0.5)
        return frame_gains(image)

    def _detect(
        self,
        c: int,
        frame: Frame,
        full: bool,
        gains: np.ndarray,
        search: np.ndarray | None = None,
        windows: _Windows | None = None,
    ) -> tuple[Blobs, Markers, bool, int]:
        """:meth:`_camera_tick`'s detection and identification with the white balance ``gains``.

        Unless ``full``: windows around the predicted discs; then, at full resolution, regions
        around the blobs of the coarse search that no measured blob nor clutter explains, and
        around the robots the camera saw at the previous tick that the windows missed (as far as
        their motion gate reaches); the whole frame only when such a robot is still not found.
        ``search`` (the frame's :func:`~vision.detect.search_candidates`) and ``windows`` (the
        predicted pixels of :meth:`_predicted_pixels` and the blobs of their windows): when the
        caller has measured them already.
        """
        plane = self.planes[c]
        image = frame.image
        if search is None:
            search = search_candidates(image, self.table, self.find_config, self.search_step, gains)
        if not full:
            fresh = self._tick - self._clutter_tick[c] < self.config.clutter_every
            self._clutter[c], self._clutter_tick[c] = self._clutter[c][fresh], self._clutter_tick[c][fresh]
            if windows is None:
                plan = self._predicted_pixels(c, frame.timestamp)
                blobs = detect(image, self.table, self.window_config, targets=plan[0], gains=gains)
            else:
                plan, blobs = windows
            _, expected, expected_uv, gate_px = plan
            found = self.identifier.identify(blobs, plane)
            known = np.concatenate([blobs.uv, self._clutter[c]])
            unexplained = search[_far_from(search, known, self._explained_px)]
            missing = ~_each_in(expected, found.ids)
            if unexplained.shape[0] == 0 and not missing.any():
                return blobs, found, False, 0
            centre = np.concatenate([unexplained, expected_uv[missing]])
            half = self._marker_half_px + np.concatenate([np.zeros(unexplained.shape[0]), gate_px[missing]])
            regions = np.column_stack([np.floor(centre - half[:, None]), np.ceil(centre + half[:, None]) + 1])
            regions = regions.astype(np.int64)  # (x0, y0, x1, y1), end exclusive
            cand = find_candidates(image, self.table, self.find_config, gains, regions=regions)
            blobs = blobs.merged(refine(image, cand, self.table, self.window_config, gains))
            found = self.identifier.identify(blobs, plane)
            if _all_in(expected, found.ids):
                self._note_clutter(c, search, found, regions)
                return blobs, found, False, regions.shape[0]
        blobs = detect(image, self.table, self.find_config, gains=gains)
        found = self.identifier.identify(blobs, plane)
        self._clutter[c], self._clutter_tick[c] = np.empty((0, 2)), np.empty(0, np.int64)
        h, w = image.shape[:2]
        self._note_clutter(c, search, found, np.array([[0, 0, w, h]]))
        return blobs, found, True, 0

    def _note_clutter(self, c: int, search: np.ndarray, found: Markers, regions: np.ndarray) -> None:
        """Replace camera ``c``'s clutter within ``regions`` (just searched at full resolution) by
        the blobs of the coarse ``search`` there that are in none of the markers ``found``."""
        def inside(uv: np.ndarray) -> np.ndarray:
            within = (uv[:, None, :] >= regions[None, :, :2]) & (uv[:, None, :] < regions[None, :, 2:])
            return np.all(within, axis=2).any(axis=1)
        discs = np.concatenate([found.body_uv, found.head_uv])
        new = search[inside(search) & _far_from(search, discs, self._explained_px)]
        old = ~inside(self._clutter[c])
        self._clutter[c] = np.concatenate([self._clutter[c][old], new])
        self._clutter_tick[c] = np.concatenate([self._clutter_tick[c][old], np.full(new.shape[0], self._tick)])

    def _measure(self, frame: Frame, found: Markers) -> Measurements:
        xy, theta, err = poses_from_plane(
            found.body_xyz, found.head_xyz, found.footprint_m, self.config.centroid_error_px
        )
        good = np.isfinite(err) & np.all(np.isfinite(xy), axis=1)
        return Measurements(frame.timestamp, found.ids[good], xy[good], theta[good], err[good])

    def _predicted_discs(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Rows of the tracked robots and ``(2M, 3)`` their predicted body then heading disc
        centres at time ``t`` (marker plane, world frame, metres); computed once per tick and
        time, for all the cameras whose frames have that timestamp."""
        key = (self._tick, t)
        discs = self._discs  # (one read: camera threads may replace it meanwhile)
        if discs[0] != key:
            tr = self.tracks
            rows = np.flatnonzero(tr.alive)
            xy, theta = tr.predict(t)
            m = rows.size
            pts = np.empty((2 * m, 3))
            pts[:, 2] = self.markers.height_m
            pts[:m, :2] = xy[rows]
            d = self.markers.heading_offset_m
            th = theta[rows]
            pts[m:, 0] = pts[:m, 0] + d * np.cos(th)
            pts[m:, 1] = pts[:m, 1] + d * np.sin(th)
            discs = self._discs = (key, rows, pts)
        return discs[1], discs[2]

    def _predicted_pixels(self, c: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Predicted disc pixels of the tracked robots in camera ``c`` at time ``t``.

        Returns
        -------
        ``(targets (K, 2), expected ids (E,), their body discs (E, 2), their gates (E,))``: the
        body and heading disc pixels that fall inside the image; the ids of the robots camera
        ``c`` saw at the previous tick whose discs are predicted well inside it, with their
        predicted body disc pixels and their motion-gate radii in pixels (at the cameras' finest
        scale: never too small).
        """
        tr = self.tracks
        rows, pts = self._predicted_discs(t)
        if rows.size == 0:
            return np.empty((0, 2)), np.empty(0, np.int64), np.empty((0, 2)), np.empty(0)
        m = rows.size
        cam = self.cameras[c]
        uv = cam.world_to_image(pts)
        w, hh = cam.image_size
        margin = self.window_config.patch_px / 2
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            near = (u >= 0.0) & (u <= w - 1) & (v >= 0.0) & (v <= hh - 1)
            well = (u >= margin) & (u <= w - 1 - margin) & (v >= margin) & (v <= hh - 1 - margin)
        saw = (tr.cameras_last[rows] >> c) & 1 == 1
        exp = saw & well[:m] & well[m:]
        gate_px = tr.gate_radius(t)[rows[exp]] * self._px_per_m
        return uv[near], tr.ids[rows[exp]], uv[:m][exp], gate_px

    # ------------------------------------------------------------------ streams

    def track(self, sources: Sequence[FrameSource], *, pace: bool = False) -> Iterator[PoseSet]:
        """Pose sets, one per tick, from one frame source per camera.

        Parameters
        ----------
        sources:
            One :class:`~vision.sources.FrameSource` (anything with ``read() -> Frame | None``)
            per camera, in the cameras' order (the caller opens and closes them). A source that returns None delivers nothing this
            tick (its camera is reported uncovered); the stream ends when none delivers.
        pace:
            Sleep so that ticks start one ``period_s`` apart (for live cameras whose drivers do not
            pace themselves); False runs as fast as the frames come.

        Yields
        ------
        One :class:`~vision.poses.PoseSet` per tick.
        """
        if len(sources) != len(self.cameras):
            raise VisionError(f"tracker: {len(sources)} sources for {len(self.cameras)} cameras")
        readers = [s.read for s in sources]
        next_start = time.monotonic()
        while True:
            if pace:
                delay = next_start - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                next_start = max(next_start + self.config.period_s, time.monotonic())
            frames = [read() for read in readers]
            if all(f is None for f in frames):
                return
            yield self.process(frames)
