"""Camera calibration: camera model, image <-> world mappings, calibration files and procedures.

Imports nothing else of the project. Pixels ``(u, v)`` have the centre of the top-left pixel at
``(0, 0)``, ``u`` right, ``v`` down; the world frame is in metres with the floor at ``Z = 0`` and
``Z`` up (see ``docs/calibration-files.md``).

A camera 2 m above the floor looking straight down; a marker 30 mm above the floor, 0.1 m along
world ``+X``, and back from its pixel onto the marker plane:

>>> import numpy as np
>>> from calibration import CameraModel, look_at
>>> K = np.array([[800.0, 0.0, 511.5], [0.0, 800.0, 383.5], [0.0, 0.0, 1.0]])
>>> cam = look_at(K, [-0.1, 0.02, 0.0, 0.0], (1024, 768), eye=(0.0, 0.0, 2.0), target=(0.0, 0.0, 0.0))
>>> isinstance(cam, CameraModel)
True
>>> pixel = cam.world_to_image([[0.1, 0.0, 0.03]])
>>> pixel.round(3).tolist()
[[552.099, 383.5]]
>>> back = cam.image_to_plane(pixel, z=0.03)
>>> bool(np.allclose(back, [[0.1, 0.0, 0.03]], rtol=0, atol=1e-12))
True

The names below are loaded on first use, so ``import calibration`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "calibration.errors": ("CalibrationError", "CalibrationFileError", "PatternNotFound"),
    "calibration.camera": ("CameraModel", "look_at"),
    "calibration.distortion": ("Distortion",),
    "calibration.files": ("load_camera", "load_camera_with_meta", "save_camera"),
    "calibration.meta": ("BoardSpec", "CalibrationMeta"),
    "calibration.ros_camera_info": ("format_camera_info", "save_camera_info"),
    "calibration.image_io": ("read_image_file", "write_image_file"),
    "calibration.boards": ("Board", "board_from_options", "floor_board_pose"),
    "calibration.fiducials": ("FloorMarker", "FloorSurvey", "load_survey", "save_survey"),
    "calibration.colours": ("ColourClass", "load_colours", "save_colours"),
    "calibration.colour_regions": ("BoxRegion", "CircleRegion", "load_regions", "parse_region", "save_regions"),
    "calibration.colour_calibration": ("ColourCalibration", "calibrate_colours"),
    "calibration.white_balance": ("apply_gains", "frame_gains", "neutral_gains"),
    "calibration.detect": ("detect", "read_image"),
    "calibration.intrinsics": ("IntrinsicsOptions", "calibrate_images", "calibrate_views"),
    "calibration.extrinsics": ("pose_from_board", "pose_from_markers"),
    "calibration.stereo": ("relative_pose", "relative_pose_from_images"),
    "calibration.check": ("check_board", "check_markers", "check_overlap_board", "check_overlap_markers"),
}
_HOME_OF = {name: module for module, names in _HOMES.items() for name in names}

__all__ = sorted(_HOME_OF)


def __getattr__(name: str) -> Any:
    module = _HOME_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'calibration' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
