"""Two-camera colour-blob tracking: frame sources, detection, markers, fusion, tracking, renderer.

May import :mod:`calibration`, nothing else of the project. The names below are the package's
face; each is loaded from its module on first use, so ``import vision`` stays cheap (OpenCV and
SciPy load with the first detector, renderer or tracker). The marker convention and its file are
described in ``docs/markers.md``, the frame datasets in ``docs/datasets.md``.

>>> from vision import Frame, Renderer, Scene, Tracker, default_markers, synthetic_rig
>>> cameras, markers = synthetic_rig(), default_markers(7)
>>> scene = Scene(t=0.0, ids=markers.ids[:2], xy=[[-0.3, 0.1], [0.25, -0.2]], theta=[0.0, 1.5])
>>> renderer = Renderer(markers, floor_texture="plain")
>>> frames = [Frame(renderer.render(c, scene).image, scene.t, c.name, 0) for c in cameras]
>>> poses = Tracker(cameras, markers).process(frames)
>>> poses.ids.tolist(), np.round(poses.xy, 3).tolist(), (np.round(poses.theta, 2) + 0.0).tolist()
([1, 2], [[-0.3, 0.1], [0.25, -0.2]], [0.0, 1.5])
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES: dict[str, str] = {
    "VisionError": "vision.errors",
    "MarkerConfigError": "vision.errors",
    "SourceError": "vision.errors",
    "DatasetError": "vision.errors",
    "Scene": "vision.scene",
    "Distractor": "vision.scene",
    "Occluder": "vision.scene",
    "FrameTruth": "vision.truth",
    "MarkerConfig": "vision.markers",
    "MarkerSpec": "vision.markers",
    "default_markers": "vision.markers",
    "load_markers": "vision.marker_files",
    "markers_from_dict": "vision.marker_files",
    "markers_to_toml": "vision.marker_files",
    "Frame": "vision.frames",
    "FrameSource": "vision.sources",
    "OpenCVDeviceSource": "vision.sources",
    "VideoFileSource": "vision.sources",
    "ImageFolderSource": "vision.sources",
    "ReplaySource": "vision.sources",
    "SyntheticSource": "vision.synthetic_sources",
    "synthetic_sources": "vision.synthetic_sources",
    "Renderer": "vision.render",
    "RenderedFrame": "vision.render",
    "Degradations": "vision.degrade",
    "synthetic_rig": "vision.rig",
    "random_motion": "vision.motion",
    "circle_motion": "vision.motion",
    "Dataset": "vision.dataset",
    "load_dataset": "vision.dataset",
    "Tracker": "vision.tracker",
    "TrackerConfig": "vision.tracker",
    "PoseSet": "vision.poses",
    "TrackerHealth": "vision.poses",
    "CameraHealth": "vision.poses",
    "wrap_angle": "vision.poses",
}

__all__ = list(_HOMES)


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'vision' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
