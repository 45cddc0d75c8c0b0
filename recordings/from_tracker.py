"""Messages of one tracker tick (:class:`vision.poses.PoseSet` and each camera's
:class:`vision.tracker.CameraTick`) for the run log, and the events the poses imply.

Poses: world frame, metres, radians; detections: image pixels (OpenCV's convention). A camera that
delivered no frame this tick gets a detections message with ``delivering`` false and empty lists.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from recordings import schema
from recordings.images import compressed_image, encode_jpeg
from recordings.writer import Recorder
from vision.frames import Frame
from vision.poses import PoseSet
from vision.tracker import CameraTick
from vision.truth import FrameTruth


def poses_payload(poses: PoseSet) -> dict[str, Any]:
    """The ``/poses`` message of a pose set."""
    dis = poses.health.disagreement_m
    return {
        "t": float(poses.t),
        "ids": poses.ids.astype(int).tolist(),
        "x": poses.xy[:, 0].tolist(), "y": poses.xy[:, 1].tolist(),
        "theta": poses.theta.tolist(), "quality": poses.quality.tolist(), "error": poses.error_m.tolist(),
        "age": poses.age.tolist(), "cameras": poses.cameras.astype(int).tolist(),
        "lost": [int(i) for i in poses.lost],
        "disagreement": None if np.isnan(dis) else float(dis),
        "uncovered": list(poses.health.uncovered),
    }


def detections_payload(cam: CameraTick) -> dict[str, Any]:
    """The ``/cameras/<name>/detections`` message of one camera's tick."""
    blobs, markers = cam.blobs, cam.markers
    delivering = blobs is not None and markers is not None
    out: dict[str, Any] = {
        "t": float(cam.timestamp) if delivering and np.isfinite(cam.timestamp) else None,
        "delivering": delivering, "full_frame": bool(cam.full_frame),
        "blobs": {"u": [], "v": [], "colour": []},
        "markers": {"ids": [], "body_u": [], "body_v": [], "head_u": [], "head_v": []},
    }
    if blobs is not None:
        out["blobs"] = {"u": blobs.uv[:, 0].tolist(), "v": blobs.uv[:, 1].tolist(),
                        "colour": blobs.colour.astype(int).tolist()}
    if markers is not None:
        out["markers"] = {"ids": markers.ids.astype(int).tolist(),
                          "body_u": markers.body_uv[:, 0].tolist(), "body_v": markers.body_uv[:, 1].tolist(),
                          "head_u": markers.head_uv[:, 0].tolist(), "head_v": markers.head_uv[:, 1].tolist()}
    return out


def scene_payload(truth: FrameTruth) -> dict[str, Any]:
    """``/scene`` from a rendered frame's truth: the robots' true state (synthetic and dataset sources)."""
    return {"truth": True, "ids": truth.ids.astype(int).tolist(), "x": truth.xy[:, 0].tolist(),
            "y": truth.xy[:, 1].tolist(), "theta": truth.theta.tolist(), "obstacles": [],
            "rendezvous": None, "bounds": None}


def frame_payload(frame: Frame, quality: int) -> dict[str, Any]:
    """A ``CompressedImage`` message of a camera frame (JPEG at ``quality``)."""
    return compressed_image(encode_jpeg(frame.image, quality), stamp=max(0.0, frame.timestamp), frame_id=frame.camera)


class TrackEvents:
    """Turns successive pose sets into events: a robot lost, a robot found again, a camera that
    stops or resumes delivering."""

    def __init__(self) -> None:
        self._lost: set[int] = set()
        self._uncovered: set[str] = set()

    def events(self, poses: PoseSet) -> list[dict[str, Any]]:
        """The ``/events`` messages of this tick."""
        out = []
        for i in poses.lost:
            if int(i) not in self._lost:
                self._lost.add(int(i))
                out.append({"level": "warning", "kind": "lost", "text": f"robot {int(i)} lost", "robot": int(i)})
        for i in poses.ids.tolist():
            if i in self._lost:
                self._lost.discard(i)
                out.append({"level": "info", "kind": "found", "text": f"robot {i} tracked again", "robot": i})
        now = set(poses.health.uncovered)
        for name in sorted(now - self._uncovered):
            out.append({"level": "warning", "kind": "camera", "text": f"camera {name} delivers no frame", "robot": None})
        for name in sorted(self._uncovered - now):
            out.append({"level": "info", "kind": "camera", "text": f"camera {name} delivers again", "robot": None})
        self._uncovered = now
        return out


def record_track_tick(
    rec: Recorder,
    tick: int,
    poses: PoseSet,
    cameras: Sequence[CameraTick],
    events: TrackEvents,
    *,
    frames: Sequence[Frame | None] = (),
    truth: FrameTruth | None = None,
    jpeg_quality: int = 90,
) -> None:
    """Log a tracker tick (poses, detections, events, ``frames`` and the ``truth`` of rendered frames
    if given) and end it.

    The tick's time is the poses' time (s, run clock; clamped at 0 for MCAP's unsigned times).
    """
    t = max(0.0, float(poses.t))
    rec.log(schema.POSES, poses_payload(poses), tick=tick, t=t)
    if truth is not None:
        rec.log(schema.SCENE, scene_payload(truth), tick=tick, t=t)
    for cam in cameras:
        rec.log(schema.detections_topic(cam.camera), detections_payload(cam), tick=tick, t=t)
    for frame in frames:
        if frame is not None:
            rec.log(schema.image_topic(frame.camera), frame_payload(frame, jpeg_quality), tick=tick, t=t)
    for event in events.events(poses):
        rec.log(schema.EVENTS, event, tick=tick, t=t)
    rec.end_tick(tick, t)
