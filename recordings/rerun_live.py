"""A live rerun viewer sink for a running loop: poses, headings, detections and tracker health.

Error policy (rerun's own): logging to a viewer never stops a live run. A logging error, or a
viewer that goes away, is reported once through ``report`` and the run goes on without the
viewer. In strict mode (``RERUN_STRICT=1``, ``rr.set_strict_mode(True)`` or ``strict=True``) a
logging error is raised instead, so tests and CI see it. A viewer going away is not a logging
error: rerun drops the data silently then, so a small watchdog thread checks that the viewer's
port still accepts connections and reports when it stops doing so.

The layout is :mod:`recordings.rerun_layout`'s, the same as an exported run's.
"""

from __future__ import annotations

import math
import socket
import sys
import threading
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING
from urllib.parse import urlparse

import numpy as np

from recordings import rerun_layout as L
from recordings.rerun_sinks import ViewerTarget, open_stream

if TYPE_CHECKING:
    from vision.poses import PoseSet
    from vision.tracker import CameraTick


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class LiveRerunLog:
    """Log each tick of a running loop to a rerun file, viewer or server.

    Parameters
    ----------
    target:
        Where the data goes (:class:`~recordings.rerun_sinks.ViewerTarget`).
    cameras:
        Camera names (one image view each in the layout).
    robot_ids:
        Ids of the robots (their colours and labels).
    bounds:
        ``[xmin, ymin, xmax, ymax]`` of the arena (m), to open the arena view on.
    heading_m:
        Length of the heading arrows (m).
    robot_radius_m:
        Radius of a robot's dot (m), the robot model's; ``None``: rerun's default dot.
    report:
        Called once with one line when logging fails or the viewer goes away (default: stderr).
    strict:
        Raise logging errors instead of reporting them; default: rerun's strict mode.
    probe_period:
        Seconds between checks that a spawned or connected viewer is still there.
    application_id:
        rerun application id (the viewer keeps one blueprint per application).
    """

    def __init__(
        self,
        target: ViewerTarget,
        *,
        cameras: Sequence[str] = (),
        robot_ids: Sequence[int] = (),
        bounds: Sequence[float] | None = None,
        heading_m: float = L.HEADING_ARROW_M,
        robot_radius_m: float | None = None,
        report: Callable[[str], None] = _stderr,
        strict: bool | None = None,
        probe_period: float = 1.0,
        application_id: str = "flocklab",
    ) -> None:
        import rerun as rr

        self.rr = rr
        self.target = target
        self.heading_m = float(heading_m)
        self.robot_radius_m = robot_radius_m
        self.strict = rr.strict_mode() if strict is None else bool(strict)
        self._report = report
        self._lock = threading.Lock()
        self.failed = False
        #: Set when the watchdog found the viewer gone (tests wait on it).
        self.viewer_gone = threading.Event()
        self._stop = threading.Event()
        self.rec = open_stream(application_id, target, blueprint=L.blueprint(cameras, bounds=bounds))
        L.log_world_frame(self.rec, robot_ids)
        self._watchdog: threading.Thread | None = None
        url = target.url
        if url is not None and not target.serve:
            where = urlparse(url)
            self._watchdog = threading.Thread(
                target=self._watch, args=(where.hostname or "127.0.0.1", where.port or target.port, probe_period),
                name="rerun-viewer-watchdog", daemon=True,
            )
            self._watchdog.start()

    # ------------------------------------------------------------------ error policy

    def _fail(self, message: str) -> None:
        with self._lock:
            if self.failed:
                return
            self.failed = True
        self._report(f"rerun: {message}; the run goes on without the viewer")
        try:
            self.rec.disconnect()
        except Exception:  # noqa: BLE001 - the viewer is already gone; nothing more to report
            pass

    def _guard(self, fn: Callable[[], None]) -> None:
        if self.failed:
            return
        if self.strict:
            fn()
            return
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - a live run must not stop for its viewer
            self._fail(f"logging to {self.target.describe()} failed ({type(exc).__name__}: {exc})")

    def _watch(self, host: str, port: int, period: float) -> None:
        seen = False
        misses = 0
        while not self._stop.wait(period):
            try:
                with socket.create_connection((host, port), timeout=min(period, 1.0)):
                    seen, misses = True, 0
            except OSError:
                misses += 1
                # A spawned viewer takes a moment to listen: wait for it a few periods first.
                if seen or misses >= 5:
                    self.viewer_gone.set()
                    self._fail(f"the viewer at {self.target.url} went away")
                    return

    # ------------------------------------------------------------------ logging

    def _time(self, tick: int, t: float) -> None:
        self.rec.set_time(L.TICK_TIMELINE, sequence=int(tick))
        self.rec.set_time(L.TIME_TIMELINE, duration=float(t))

    def log_poses(self, tick: int, poses: PoseSet) -> None:
        """The tracker's poses of one tick: robots, headings, quality and camera disagreement."""

        def do() -> None:
            rr, rec = self.rr, self.rec
            self._time(tick, poses.t)
            ids = poses.ids.astype(np.uint16)
            rec.log(L.ROBOTS, rr.Points2D(poses.xy, labels=[str(int(i)) for i in poses.ids],
                                          class_ids=ids, radii=self.robot_radius_m))
            vec = self.heading_m * np.column_stack([np.cos(poses.theta), np.sin(poses.theta)])
            rec.log(L.HEADINGS, rr.Arrows2D(vectors=vec, origins=poses.xy, class_ids=ids))
            for i, q in zip(poses.ids, poses.quality, strict=True):
                rec.log(L.robot_path(L.QUALITY, int(i)), rr.Scalars(float(q)))
            dis = poses.health.disagreement_m
            if not math.isnan(dis):
                rec.log(L.DISAGREEMENT, rr.Scalars(dis))
            for lost in poses.lost:
                rec.log(L.EVENTS, rr.TextLog(f"robot {int(lost)} lost", level=rr.TextLogLevel.WARN))

        self._guard(do)

    def log_cameras(self, tick: int, t: float, cameras: Sequence[CameraTick]) -> None:
        """Each camera's detections of one tick (pixels): blobs and markers (body to head arrows)."""

        def do() -> None:
            rr, rec = self.rr, self.rec
            self._time(tick, t)
            for cam in cameras:
                if cam.blobs is None or cam.markers is None:
                    continue
                rec.log(L.camera_path(cam.camera, "blobs"),
                        rr.Points2D(cam.blobs.uv, class_ids=cam.blobs.colour.clip(0), radii=2.0))
                m = cam.markers
                rec.log(L.camera_path(cam.camera, "markers"),
                        rr.Arrows2D(vectors=m.head_uv - m.body_uv, origins=m.body_uv,
                                    labels=[str(int(i)) for i in m.ids], class_ids=m.ids.astype(np.uint16)))

        self._guard(do)

    def log_event(self, tick: int, t: float, text: str, *, level: str = "info") -> None:
        """One line in the events log (``level``: info, warning or error)."""
        levels = {"info": "INFO", "warning": "WARN", "error": "ERROR"}

        def do() -> None:
            self._time(tick, t)
            self.rec.log(L.EVENTS, self.rr.TextLog(text, level=levels.get(level, "INFO")))

        self._guard(do)

    def close(self) -> None:
        """Stop the watchdog, flush and close the sink (a file is complete after this)."""
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join()
        if not self.failed:
            self._guard(lambda: self.rec.flush())
        try:
            self.rec.disconnect()
        except Exception as exc:  # noqa: BLE001
            if self.strict:
                raise
            self._fail(f"closing {self.target.describe()} failed ({exc})")

    def __enter__(self) -> LiveRerunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
