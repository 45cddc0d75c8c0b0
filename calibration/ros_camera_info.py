"""A camera's intrinsics as ROS ``camera_info`` YAML, in the layout ``camera_calibration_parsers`` reads.

The keys, in the order ``camera_calibration_parsers`` writes them: ``image_width``,
``image_height``, ``camera_name``, ``camera_matrix``, ``distortion_model``,
``distortion_coefficients``, ``rectification_matrix``, ``projection_matrix``; each matrix a
mapping of ``rows``, ``cols`` and ``data`` (row by row). Plain YAML (no ``%YAML:1.0`` header, no
tags), so ``camera_info_manager_py`` and PyYAML's ``safe_load`` read it.

The distortion model is ``plumb_bob`` (``k1 k2 p1 p2 k3``) for up to five coefficients and
``rational_polynomial`` (``k1 k2 p1 p2 k3 k4 k5 k6``) for eight; OpenCV's thin-prism and tilt
terms (12 or 14 coefficients) have no ROS model and are refused unless they are zero. The
rectification and projection matrices are the ones an imported ROS file carried
(:class:`~calibration.meta.CalibrationMeta`), else those of a monocular camera: ``R = I`` and
``P = [K | 0]``. The camera's pose in the world frame has no place in ``camera_info`` and is left
out. Units: pixels.

>>> import numpy as np
>>> from calibration.camera import CameraModel
>>> from calibration.ros_camera_info import format_camera_info
>>> K = np.array([[800.0, 0.0, 511.5], [0.0, 800.0, 383.5], [0.0, 0.0, 1.0]])
>>> text = format_camera_info(CameraModel(K, np.zeros(5), (1024, 768), name="cam0"))
>>> print(text.splitlines()[6])
  data: [800.0, 0.0, 511.5, 0.0, 800.0, 383.5, 0.0, 0.0, 1.0]
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence

import numpy as np

from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.meta import CalibrationMeta
from calibration.text_files import write_text_atomic


def _num(x: float) -> str:
    value = float(x)
    return repr(0.0 if value == 0 else value)


def _matrix(name: str, rows: int, cols: int, data: Sequence[float]) -> list[str]:
    return [f"{name}:", f"  rows: {rows}", f"  cols: {cols}", f"  data: [{', '.join(_num(v) for v in data)}]"]


def ros_distortion(dist: np.ndarray) -> tuple[str, np.ndarray]:
    """The ROS distortion model and coefficients for OpenCV's distortion vector ``dist``.

    Raises
    ------
    CalibrationError
        Non-zero thin-prism or tilt terms (coefficients 9 to 14), which no ROS model has.
    """
    d = np.asarray(dist, dtype=np.float64).ravel()
    if d.size > 8:
        if np.any(d[8:] != 0):
            raise CalibrationError(
                f"distortion_coefficients: {d.size} coefficients with non-zero thin-prism or tilt terms, "
                "which ROS camera_info cannot hold (plumb_bob: 5, rational_polynomial: 8)"
            )
        d = d[:8]
    if d.size == 8:
        return "rational_polynomial", d
    return "plumb_bob", np.concatenate([d, np.zeros(5 - d.size)])


def format_camera_info(model: CameraModel, meta: CalibrationMeta | None = None) -> str:
    """The ROS ``camera_info`` YAML text of ``model`` (with ``meta``'s rectification and projection)."""
    meta = CalibrationMeta(date=None) if meta is None else meta
    name, dist = ros_distortion(model.dist)
    K = np.asarray(model.K, dtype=np.float64)
    R = meta.rectification or tuple(np.eye(3).ravel())
    P = meta.projection or tuple(np.hstack([K, np.zeros((3, 1))]).ravel())
    width, height = model.image_size
    camera = model.name or "camera"
    lines = [f"image_width: {width}", f"image_height: {height}", f"camera_name: {json.dumps(camera)}"]
    lines += _matrix("camera_matrix", 3, 3, K.ravel())
    lines.append(f"distortion_model: {name}")
    lines += _matrix("distortion_coefficients", 1, dist.size, dist)
    lines += _matrix("rectification_matrix", 3, 3, R)
    lines += _matrix("projection_matrix", 3, 4, P)
    return "\n".join(lines) + "\n"


def save_camera_info(path: str | os.PathLike[str], model: CameraModel, meta: CalibrationMeta | None = None) -> None:
    """Write :func:`format_camera_info`'s text to ``path`` (atomically, as every calibration file)."""
    write_text_atomic(path, format_camera_info(model, meta))
