"""Calibration files: one human-readable, diff-able YAML file per camera.

The format, field by field with units and frames, is in ``docs/calibration-files.md``. In short:
OpenCV's ``cv2.FileStorage`` YAML (``%YAML:1.0``, matrices as ``!!opencv-matrix``) with the key
names of OpenCV's own calibration sample, so any OpenCV program reads it; it holds OpenCV's full
distortion vector (up to 14 coefficients, where ROS ``camera_info`` knows only ``plumb_bob`` and
``rational_polynomial``) and has room for what ``camera_info`` has none for: the camera's pose in
the lab's world frame, residuals, the board and the model flags. ROS ``camera_info`` files are
loaded too (their rectification and projection matrices are kept in the
:class:`~calibration.meta.CalibrationMeta`; they carry no pose).

Numbers are written in Python's shortest exact form (``repr``), so a file reloads bit for bit and
a re-calibration shows up in ``git diff`` as the lines that changed. Files are written whole to a
temporary file and renamed (:func:`calibration.text_files.write_text_atomic`).

Reading does not use ``cv2.FileStorage`` (it can abort the process on malformed text, see
:mod:`calibration.yaml_subset`): every problem (empty, not YAML, truncated, a missing or
non-numeric field, a wrong shape, a file for another image size) is a
:class:`~calibration.errors.CalibrationFileError` naming the file and the field.

An example file::

    %YAML:1.0
    ---
    # flocklab camera calibration
    camera_name: "cam0"
    calibration_date: "2026-12-14T22:45:00+00:00"
    image_width: 1024
    image_height: 768
    camera_matrix: !!opencv-matrix
       rows: 3
       cols: 3
       dt: d
       data: [ 801.2, 0.0, 511.9,
               0.0, 801.2, 383.1,
               0.0, 0.0, 1.0 ]
    distortion_coefficients: !!opencv-matrix
       rows: 1
       cols: 5
       dt: d
       data: [ -0.21, 0.07, 0.0, 0.0, -0.01 ]
    model_flags: [ "fix_aspect_ratio", "zero_tangent_dist" ]
    board:
       pattern: "chessboard"
       ...
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from calibration.camera import CameraModel
from calibration.errors import CalibrationError, CalibrationFileError
from calibration.meta import FLAG_NAME, BoardSpec, CalibrationMeta
from calibration.text_files import read_text, write_text_atomic
from calibration.yaml_subset import Mapping, YamlSubsetError, parse

_ROS_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,)}


# ---------------------------------------------------------------------------------------- writing


def _num(x: float) -> str:
    value = float(x)
    if not math.isfinite(value):
        raise CalibrationError(f"cannot write the non-finite number {value}")
    return repr(value + 0.0)  # + 0.0 turns -0.0 into 0.0


def _str(s: str) -> str:
    if any(ord(ch) < 32 for ch in s):
        raise CalibrationError(f"cannot write control characters in {s!r}")
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _matrix(name: str, a: np.ndarray, indent: str = "") -> list[str]:
    rows, cols = a.shape
    lead = f"{indent}   data: [ "
    pad = " " * len(lead)
    if rows > 1 and cols > 1:
        body = [", ".join(_num(v) for v in row) for row in a]
    else:  # a vector: six numbers a line
        flat = [_num(v) for v in a.ravel()]
        body = [", ".join(flat[i : i + 6]) for i in range(0, len(flat), 6)]
    data = lead + (",\n" + pad).join(body) + " ]"
    return [
        f"{indent}{name}: !!opencv-matrix",
        f"{indent}   rows: {rows}",
        f"{indent}   cols: {cols}",
        f"{indent}   dt: d",
        data,
    ]


def _seq(name: str, items: Sequence[str]) -> str:
    return f"{name}: [ " + ", ".join(items) + " ]"


def _board(name: str, board: BoardSpec) -> list[str]:
    lines = [f"{name}:", f"   pattern: {_str(board.pattern)}"]
    if board.size is not None:
        lines += [f"   width: {board.size[0]}", f"   height: {board.size[1]}"]
    lines.append(f"   spacing_m: {_num(board.spacing_m)}")
    if board.marker_m is not None:
        lines.append(f"   marker_m: {_num(board.marker_m)}")
    if board.dictionary:
        lines.append(f"   dictionary: {_str(board.dictionary)}")
    return lines


HEADER = "# flocklab camera calibration (OpenCV FileStorage YAML; complete when its last line is the end line)"
"""The comment that opens a file :func:`format_camera` writes: such a file must end with :data:`END_LINE`."""
END_LINE = "# end of calibration file"
"""The last line of a file :func:`format_camera` writes: without it the file was cut short."""


def _check_complete(path: Path, text: str) -> None:
    """Refuse a file that was cut short (``head -c 700``, a full disk, a copy interrupted).

    Every file OpenCV's FileStorage or :func:`format_camera` writes ends with a line end, and ours
    with :data:`END_LINE` too; a cut inside a number would otherwise read as another number, and
    a cut between fields as a file without them.
    """
    if not text.strip():
        return  # empty: the parser's message
    cut = "the file was cut short (truncated): write or copy it again"
    if text.lstrip().startswith("%YAML") and not text.endswith("\n"):
        raise CalibrationFileError(path, "", f"ends in the middle of a line; {cut}")
    if HEADER in text.split("\n", 3)[:3] and text.rstrip("\n").rsplit("\n", 1)[-1] != END_LINE:
        raise CalibrationFileError(path, "", f"does not end with {END_LINE!r}; {cut}")


def format_camera(model: CameraModel, meta: CalibrationMeta | None = None) -> str:
    """The text of the calibration file for ``model`` (what :func:`save_camera` writes)."""
    meta = CalibrationMeta() if meta is None else meta
    width, height = model.image_size
    lines = ["%YAML:1.0", "---", HEADER]
    lines.append(f"camera_name: {_str(model.name)}")
    if meta.date is not None:
        lines.append(f"calibration_date: {_str(meta.date)}")
    lines += [f"image_width: {width}", f"image_height: {height}"]
    lines += _matrix("camera_matrix", model.K)
    if model.dist.size:
        lines += _matrix("distortion_coefficients", model.dist[None, :])
    else:
        lines.append("distortion_coefficients: [ ]")
    if meta.flags:
        lines.append(_seq("model_flags", [_str(f) for f in meta.flags]))
    if meta.board is not None:
        lines += _board("board", meta.board)
    if meta.rms_px is not None:
        lines.append(f"avg_reprojection_error: {_num(meta.rms_px)}")
    if meta.per_view_errors_px:
        lines += _matrix("per_view_reprojection_errors", np.array(meta.per_view_errors_px)[:, None])
    if meta.views:
        lines.append(_seq("views", [_str(v) for v in meta.views]))
    if meta.views_rejected:
        lines.append(_seq("views_rejected", [_str(v) for v in meta.views_rejected]))
    if model.has_extrinsics:
        lines.append("# pose, world -> camera: X_cam = Rodrigues(rvec) X_world + tvec (radians, metres)")
        lines += _matrix("rvec", model.rvec[:, None])
        lines += _matrix("tvec", model.tvec[:, None])
    if meta.extrinsics_board is not None:
        lines += _board("extrinsics_board", meta.extrinsics_board)
    if meta.extrinsics_rms_px is not None:
        lines.append(f"extrinsics_reprojection_error: {_num(meta.extrinsics_rms_px)}")
    if meta.floor_errors_m:
        lines += _matrix("floor_errors_m", np.array(meta.floor_errors_m)[:, None])
    if meta.notes:
        lines.append(f"notes: {_str(meta.notes)}")
    if meta.rectification:
        lines += _matrix("rectification_matrix", np.array(meta.rectification).reshape(3, 3))
    if meta.projection:
        lines += _matrix("projection_matrix", np.array(meta.projection).reshape(3, 4))
    lines.append(END_LINE)
    return "\n".join(lines) + "\n"


def save_camera(path: str | os.PathLike[str], model: CameraModel, meta: CalibrationMeta | None = None) -> None:
    """Write ``model`` (and ``meta``; default: dated now) to the calibration file ``path``.

    The pose is written only when the model has one (:attr:`CameraModel.has_extrinsics`). The file
    is written to a temporary file beside ``path`` and renamed over it.
    """
    write_text_atomic(path, format_camera(model, meta))

# ---------------------------------------------------------------------------------------- reading


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


class _Reader:
    """Typed access to a parsed file, every error naming the file and field."""

    def __init__(self, path: Path, root: Mapping) -> None:
        self.path = path
        self.root = root

    def fail(self, name: str, detail: str) -> CalibrationFileError:
        return CalibrationFileError(self.path, name, detail)

    def get(self, node: Mapping, name: str, prefix: str = "", *, required: bool = True) -> Any:
        if name not in node or node[name] is None:
            if required:
                raise self.fail(prefix + name, "missing")
            return None
        return node[name]

    def checked(self, node: Mapping, name: str, prefix: str, required: bool, ok: Callable[[Any], bool], what: str) -> Any:
        """The field ``prefix + name`` (``None`` when absent and not required), if ``ok`` accepts it."""
        value = self.get(node, name, prefix, required=required)
        if value is not None and not ok(value):
            raise self.fail(prefix + name, f"must be {what}, got {value!r}")
        return value

    def integer(self, node: Mapping, name: str, prefix: str = "") -> int:
        return self.checked(node, name, prefix, True, _is_int, "an integer")

    def number(self, node: Mapping, name: str, prefix: str = "", *, required: bool = True) -> float | None:
        value = self.checked(node, name, prefix, required, _is_finite_number, "a finite number")
        return None if value is None else float(value)

    def string(self, node: Mapping, name: str, prefix: str = "", *, required: bool = True) -> str | None:
        return self.checked(node, name, prefix, required, lambda v: isinstance(v, str), "a string")

    def strings(self, name: str) -> tuple[str, ...]:
        value = self.get(self.root, name, required=False)
        if value is None:
            return ()
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(name, f"must be a sequence of strings, got {value!r}")
        return tuple(value)

    def matrix(self, name: str, shapes: Sequence[tuple[int, int]] | None = None, *, required: bool = True) -> np.ndarray | None:
        """An ``opencv-matrix`` (or ROS ``rows/cols/data``) field; an empty sequence gives ``(0, 0)``."""
        node = self.get(self.root, name, required=required)
        if node is None:
            return None
        if isinstance(node, list) and not node:
            return np.zeros((0, 0))
        if not isinstance(node, Mapping):
            raise self.fail(name, "must be a matrix with rows, cols and data")
        rows = self.integer(node, "rows", name + ".")
        cols = self.integer(node, "cols", name + ".")
        if rows < 0 or cols < 0:
            raise self.fail(name, f"rows and cols must not be negative, got {rows}x{cols}")
        dt = node.get("dt", "d")
        if dt not in ("d", "f", "i", "u", "s", "w", "c"):
            raise self.fail(name + ".dt", f"unsupported element type {dt!r}")
        data = self.get(node, "data", name + ".")
        if not isinstance(data, list):
            raise self.fail(name + ".data", "must be a sequence of numbers")
        for i, v in enumerate(data):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.fail(f"{name}.data", f"item {i} is not a number: {v!r}")
        if len(data) != rows * cols:
            raise self.fail(f"{name}.data", f"has {len(data)} numbers for a {rows}x{cols} matrix")
        a = np.array(data, dtype=np.float64).reshape(rows, cols)
        if not np.all(np.isfinite(a)):
            raise self.fail(name, "must be finite")
        if shapes is not None and (rows, cols) not in shapes:
            raise self.fail(name, f"must be {' or '.join(f'{r}x{c}' for r, c in shapes)}, got {rows}x{cols}")
        return a

    def errors(self, name: str) -> tuple[float, ...]:
        a = self.matrix(name, required=False)
        if a is None or a.size == 0:
            return ()
        if a.ndim != 2 or min(a.shape) != 1 or np.any(a < 0):
            raise self.fail(name, "must be a column of non-negative numbers")
        return tuple(float(v) for v in a.ravel())

    def board(self, name: str) -> BoardSpec | None:
        node = self.get(self.root, name, required=False)
        if node is None:
            return None
        if not isinstance(node, Mapping):
            raise self.fail(name, "must be a mapping")
        prefix = name + "."
        pattern = self.string(node, "pattern", prefix)
        size = None
        if "width" in node or "height" in node:
            size = (self.integer(node, "width", prefix), self.integer(node, "height", prefix))
        try:
            return BoardSpec(
                pattern=pattern,
                size=size,
                spacing_m=self.number(node, "spacing_m", prefix),
                marker_m=self.number(node, "marker_m", prefix, required=False),
                dictionary=self.string(node, "dictionary", prefix, required=False) or "",
            )
        except CalibrationError as exc:
            field_name, _, detail = str(exc).partition(": ")
            raise self.fail(name + field_name.removeprefix("board"), detail) from None


def _dist_from(reader: _Reader) -> np.ndarray:
    a = reader.matrix("distortion_coefficients")
    if a is None:
        raise reader.fail("distortion_coefficients", "missing")
    if a.size and min(a.shape) != 1:
        raise reader.fail("distortion_coefficients", f"must be a row or column, got {a.shape[0]}x{a.shape[1]}")
    dist = a.ravel()
    if dist.size not in (0, 4, 5, 8, 12, 14):
        raise reader.fail("distortion_coefficients", f"OpenCV takes 0, 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
    if "distortion_model" in reader.root:
        model = reader.string(reader.root, "distortion_model")
        if model not in _ROS_MODELS:
            raise reader.fail(
                "distortion_model", f"unsupported {model!r} (supported: {', '.join(_ROS_MODELS)})"
            )
        if dist.size not in _ROS_MODELS[model]:
            raise reader.fail("distortion_coefficients", f"{dist.size} coefficients for the {model} model")
    return dist


def load_camera_with_meta(
    path: str | os.PathLike[str], *, image_size: tuple[int, int] | None = None
) -> tuple[CameraModel, CalibrationMeta]:
    """Load a calibration file (ours, any OpenCV FileStorage YAML, or ROS ``camera_info``).

    Parameters
    ----------
    path:
        The file.
    image_size:
        ``(width, height)`` of the images the model will be used on; a file for another size is
        an error (a calibration does not carry over to another resolution or crop).

    Returns
    -------
    The model (named after ``camera_name``, else the file's stem) and what the file says about
    the calibration.

    Raises
    ------
    CalibrationFileError
        Naming the file and the field: empty, not YAML, missing or malformed fields, wrong
        shapes, non-numeric values, an inconsistent model, or another image size.
    """
    path = Path(path)
    text = read_text(path)
    _check_complete(path, text)
    try:
        root = parse(text)
    except YamlSubsetError as exc:
        raise CalibrationFileError(path, "", f"not a calibration file ({exc})") from None
    reader = _Reader(path, root)
    width = reader.integer(root, "image_width")
    height = reader.integer(root, "image_height")
    if width <= 0 or height <= 0:
        raise reader.fail("image_width" if width <= 0 else "image_height", "must be positive")
    if image_size is not None and (width, height) != tuple(image_size):
        raise reader.fail(
            "image_width" if width != image_size[0] else "image_height",
            f"the file is for {width}x{height} images, the camera gives {image_size[0]}x{image_size[1]}",
        )
    K = reader.matrix("camera_matrix", [(3, 3)])
    dist = _dist_from(reader)
    rvec = reader.matrix("rvec", [(3, 1), (1, 3)], required=False)
    tvec = reader.matrix("tvec", [(3, 1), (1, 3)], required=False)
    if (rvec is None) != (tvec is None):
        raise reader.fail("tvec" if tvec is None else "rvec", "rvec and tvec must be given together")
    name = reader.string(root, "camera_name", required=False)
    try:
        model = CameraModel(
            K=K,
            dist=dist,
            image_size=(width, height),
            rvec=np.zeros(3) if rvec is None else rvec,
            tvec=np.zeros(3) if tvec is None else tvec,
            name=path.stem if name is None else name,
        )
    except CalibrationError as exc:
        field_name, _, detail = str(exc).partition(": ")
        fields = {"K": "camera_matrix", "dist": "distortion_coefficients"}
        raise reader.fail(fields.get(field_name, field_name), detail) from None
    date = reader.string(root, "calibration_date", required=False)
    if date is not None:
        try:
            datetime.fromisoformat(date)
        except ValueError:
            raise reader.fail("calibration_date", f"not ISO 8601: {date!r}") from None
    flags = reader.strings("model_flags")
    for flag in flags:
        if not FLAG_NAME.match(flag):
            raise reader.fail("model_flags", f"{flag!r} is not a lower-case name")
    views = reader.strings("views")
    per_view = reader.errors("per_view_reprojection_errors")
    if views and per_view and len(views) != len(per_view):
        raise reader.fail("per_view_reprojection_errors", f"{len(per_view)} errors for {len(views)} views")
    rms = reader.number(root, "avg_reprojection_error", required=False)
    ext_rms = reader.number(root, "extrinsics_reprojection_error", required=False)
    for field_name, value in (("avg_reprojection_error", rms), ("extrinsics_reprojection_error", ext_rms)):
        if value is not None and value < 0:
            raise reader.fail(field_name, "must not be negative")
    meta = CalibrationMeta(
        date=date,
        board=reader.board("board"),
        flags=flags,
        rms_px=rms,
        per_view_errors_px=per_view,
        views=views,
        views_rejected=reader.strings("views_rejected"),
        extrinsics_board=reader.board("extrinsics_board"),
        extrinsics_rms_px=ext_rms,
        floor_errors_m=reader.errors("floor_errors_m"),
        notes=reader.string(root, "notes", required=False) or "",
        rectification=_flat(reader.matrix("rectification_matrix", [(3, 3)], required=False)),
        projection=_flat(reader.matrix("projection_matrix", [(3, 4)], required=False)),
    )
    return model, meta


def _flat(matrix: np.ndarray | None) -> tuple[float, ...]:
    return () if matrix is None else tuple(float(v) for v in matrix.ravel())


def load_camera(path: str | os.PathLike[str], *, image_size: tuple[int, int] | None = None,
                posed: bool = False) -> CameraModel:
    """Load the camera model of a calibration file; see :func:`load_camera_with_meta`.

    With ``posed``, a file without the camera's pose in the world frame (extrinsics) is refused
    with :class:`CalibrationError`: what a tracker or a renderer needs.
    """
    camera = load_camera_with_meta(path, image_size=image_size)[0]
    if posed and not camera.has_extrinsics:
        raise CalibrationError(f"{path} has no pose in the world frame (calibrate its extrinsics first)")
    return camera
