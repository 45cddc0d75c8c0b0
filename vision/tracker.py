"""The tracker pipeline: frames of the cameras in, a :class:`~vision.poses.PoseSet` out, every tick.

One tick: for each camera that delivered a fresh frame, detect the colour blobs
(:mod:`vision.detect`), pair them into markers (:mod:`vision.identify`), map the disc centres
onto the marker plane (:mod:`vision.geometry`); then assign the markers to the robots' tracks,
fuse the cameras (:mod:`vision.fusion`) and update the tracks (:mod:`vision.tracks`).

Detection runs on the whole frame (at full resolution, so that a marker's two discs stay apart
down to a 1 px gap) every ``full_frame_every`` ticks, whenever nothing is tracked yet or a track
has no velocity estimate yet (just born); in between only patches around the predicted disc
positions of the tracked robots are examined. A camera falls back to its whole frame at once when
a robot it saw at the previous tick is not found where it was predicted, or when a cheap search
of one pixel in every ``search_downscale`` x ``search_downscale`` block
(:func:`vision.detect.search_candidates`) finds a marker-coloured blob that nothing explains: not
near a tracked robot's predicted discs, nor where the camera's last whole-frame pass found
clutter (blobs in no marker: a cup, a loose disc). A robot lost or new is therefore found again
at the first tick it is visible. A camera that delivers no frame, or only a stale one, is
reported ``uncovered``: the other goes on, and the robots only it saw coast and are reported
lost after the configured time.

Frames: world (metres, radians), image (pixels, OpenCV's convention); times are seconds on the
run clock, mid-exposure.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from calibration.camera import CameraModel
from calibration.white_balance import frame_gains, neutral_gains
from vision.detect import Blobs, ColourTable, DetectConfig, detect, search_candidates
from vision.errors import VisionError
from vision.frames import Frame
from vision.geometry import PlaneMap, poses_from_plane
from vision.identify import IdentifyConfig, Identifier, Markers
from vision.markers import MarkerConfig
from vision.poses import CameraHealth, PoseSet, TrackerHealth, quality_from_error
from vision.tracks import Measurements, TrackingConfig, TrackTable

if TYPE_CHECKING:
    from vision.sources import FrameSource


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
        Run the whole-frame detection at least every this many ticks (1 = always).
    window_margin_px:
        Extra room (pixels) around a predicted disc in the windowed detection.
    search_downscale:
        Sampling step (pixels) of the per-tick search for unexplained blobs (integer >= 1).
    white_balance_every:
        Re-estimate each camera's white balance every this many ticks, from the tops of the robots
        it found (neutral by the marker convention; from the frame's most neutral pixels at the
        first frame, or with fewer than four robots in view): the colours are judged after it.
    detect, identify, tracking:
        Settings of the stages.
    """

    period_s: float = 0.1
    max_skew_s: float = 0.05
    centroid_error_px: float = 0.05
    full_frame_every: int = 10
    window_margin_px: float = 12.0
    search_downscale: int = 4
    white_balance_every: int = 10
    detect: DetectConfig = field(default_factory=DetectConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def __post_init__(self) -> None:
        for name in ("period_s", "max_skew_s", "centroid_error_px", "window_margin_px"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise VisionError(f"tracker config: {name} must be positive, got {value!r}")
        if not isinstance(self.search_downscale, int) or self.search_downscale < 1:
            raise VisionError(
                f"tracker config: search_downscale must be an integer >= 1, got {self.search_downscale!r}"
            )
        if not isinstance(self.white_balance_every, int) or self.white_balance_every < 1:
            raise VisionError(
                f"tracker config: white_balance_every must be an integer >= 1, got {self.white_balance_every!r}"
            )
        if not isinstance(self.full_frame_every, int) or self.full_frame_every < 1:
            raise VisionError(
                f"tracker config: full_frame_every must be an integer >= 1, got {self.full_frame_every!r}"
            )


@dataclass(frozen=True)
class CameraTick:
    """What one camera contributed to a tick (for viewers and recorders).

    ``blobs`` and ``markers`` are None when the camera delivered no usable frame.
    """

    camera: str
    timestamp: float
    blobs: Blobs | None
    markers: Markers | None
    full_frame: bool


def _body_px(cameras: Sequence[CameraModel], markers: MarkerConfig) -> float:
    """Largest diameter (pixels) of a body disc anywhere on the cameras' images."""
    finest = np.inf
    for cam in cameras:
        w, h = cam.image_size
        u, v = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
        plane = cam.image_to_plane(np.column_stack([u.ravel(), v.ravel()]), markers.height_m)
        fp = cam.pixel_footprint(plane)
        fp = fp[np.isfinite(fp)]
        if fp.size:
            finest = min(finest, float(fp.min()))
    if not np.isfinite(finest):
        raise VisionError("tracker: the cameras do not see the marker plane")
    return markers.body_diameter_m / finest


def _far_from(points: np.ndarray, known: np.ndarray, radius: float) -> np.ndarray:
    """``(N,)`` bool: which of ``points`` (pixels) lie farther than ``radius`` from all ``known``."""
    if points.shape[0] == 0 or known.shape[0] == 0:
        return np.ones(points.shape[0], dtype=bool)
    d2 = np.square(points[:, None, :] - known[None, :, :]).sum(axis=2)
    return d2.min(axis=1) > radius * radius


def _all_in(ids: np.ndarray, among: np.ndarray) -> bool:
    """Whether every id of ``ids`` is among ``among`` (``np.isin(...).all()`` for a few dozen ids)."""
    return bool((ids[:, None] == among[None, :]).any(axis=1).all()) if ids.size else True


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
        body_px = _body_px(self.cameras, markers)
        # One patch size for every disc: a second, smaller mosaic for the heading discs costs
        # more in fixed overhead than its fewer pixels save (measured with bench/vision.py).
        self.find_config = replace(cfg.detect, patch_px=_patch(body_px, 4.0), downscale=1)
        # A search blob within this distance (pixels) of a known disc or clutter is explained: a
        # blob of a marker's two discs merged lies between their centres.
        self._explained_px = max(
            0.75 * markers.heading_offset_m / markers.body_diameter_m * body_px, 2.0 * cfg.search_downscale
        )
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
        self._gains: list[np.ndarray | None] = [None] * n
        self._tick = 0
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
        use_full = self._tick % self.config.full_frame_every == 0 or self._needs_full()
        per_camera: list[Measurements] = []
        details: list[CameraTick] = []
        healths: list[CameraHealth] = []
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
            blobs, found, full = self._camera_tick(c, frame, use_full)
            per_camera.append(self._measure(frame, found))
            details.append(CameraTick(name, frame.timestamp, blobs, found, full))
            healths.append(
                CameraHealth(
                    name,
                    self._ok[c],
                    self._missing[c],
                    self._stale[c],
                    True,
                    len(blobs),
                    found.unmatched,
                    len(found),
                )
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

    def _needs_full(self) -> bool:
        """Whole-frame detection is needed: nothing tracked, or a track without a velocity yet."""
        tr = self.tracks
        return not tr.alive.any() or bool(np.any(tr.alive & ~tr.v_known))

    def _camera_tick(self, c: int, frame: Frame, full: bool) -> tuple[Blobs, Markers, bool]:
        """Detect, identify and map one camera's frame.

        Windowed detection (patches around the predicted discs) falls back to the whole frame
        when a robot this camera saw at the previous tick is not found where it was predicted.
        Returns the blobs, the markers and whether the whole frame was searched.
        """
        gains = self._gains[c]
        if gains is None:
            gains = self._gains[c] = frame_gains(frame.image)
        blobs, found, full = self._detect(c, frame, full, gains)
        if self._tick % self.config.white_balance_every == 0:
            self._gains[c] = self._top_gains(frame.image, found)
        return blobs, found, full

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

    def _detect(self, c: int, frame: Frame, full: bool, gains: np.ndarray) -> tuple[Blobs, Markers, bool]:
        """:meth:`_camera_tick`'s detection and identification with the white balance ``gains``."""
        plane = self.planes[c]
        search = search_candidates(frame.image, self.table, self.find_config, self.config.search_downscale, gains)
        if not full:
            targets, expected = self._predicted_pixels(c, frame.timestamp)
            blobs = detect(frame.image, self.table, self.window_config, targets=targets, gains=gains)
            found = self.identifier.identify(blobs, plane)
            known = np.concatenate([targets, blobs.uv, self._clutter[c]])
            if _all_in(expected, found.ids) and not _far_from(search, known, self._explained_px).any():
                return blobs, found, False
        blobs = detect(frame.image, self.table, self.find_config, gains=gains)
        found = self.identifier.identify(blobs, plane)
        self._clutter[c] = search[_far_from(search, np.concatenate([found.body_uv, found.head_uv]), self._explained_px)]
        return blobs, found, True

    def _measure(self, frame: Frame, found: Markers) -> Measurements:
        xy, theta, err = poses_from_plane(
            found.body_xyz, found.head_xyz, found.footprint_m, self.config.centroid_error_px
        )
        good = np.isfinite(err) & np.all(np.isfinite(xy), axis=1)
        return Measurements(frame.timestamp, found.ids[good], xy[good], theta[good], err[good])

    def _predicted_pixels(self, c: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted disc pixels of the tracked robots in camera ``c`` at time ``t``.

        Returns
        -------
        ``(targets (K, 2), expected ids)``: the body and heading disc pixels that fall inside the
        image, and the ids of the robots camera ``c`` saw at the previous tick whose discs are
        predicted well inside it.
        """
        tr = self.tracks
        rows = np.flatnonzero(tr.alive)
        if rows.size == 0:
            return np.empty((0, 2)), np.empty(0, np.int64)
        xy, theta = tr.predict(t)
        m = rows.size
        # Body and heading disc centres on the marker plane, world frame (metres).
        pts = np.empty((2 * m, 3))
        pts[:, 2] = self.markers.height_m
        pts[:m, :2] = xy[rows]
        d = self.markers.heading_offset_m
        th = theta[rows]
        pts[m:, 0] = pts[:m, 0] + d * np.cos(th)
        pts[m:, 1] = pts[:m, 1] + d * np.sin(th)
        cam = self.cameras[c]
        uv = cam.world_to_image(pts)
        w, hh = cam.image_size
        margin = self.window_config.patch_px / 2
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            near = (u >= 0.0) & (u <= w - 1) & (v >= 0.0) & (v <= hh - 1)
            well = (u >= margin) & (u <= w - 1 - margin) & (v >= margin) & (v <= hh - 1 - margin)
        saw = (tr.cameras_last[rows] >> c) & 1 == 1
        expected = tr.ids[rows][saw & well[:m] & well[m:]]
        return uv[near], expected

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
