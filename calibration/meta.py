"""What a calibration file records besides the model: the target, the flags, the residuals.

:class:`CalibrationMeta` says how a :class:`~calibration.camera.CameraModel` was obtained (when,
on which board, with which model constraints, with which residuals, and how its pose was checked
on the floor); :class:`BoardSpec` names a calibration target. Both are validated when built, with
errors that name the field; :mod:`calibration.files` reads and writes them (see
``docs/calibration-files.md``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from calibration.errors import CalibrationError

#: Board and marker kinds a calibration can have used.
PATTERNS = ("chessboard", "circles", "acircles", "charuco", "aruco")

#: A model flag's name: lower case, digits and ``_`` (``"fix_aspect_ratio"``).
FLAG_NAME = re.compile(r"[a-z][a-z0-9_]*\Z")


def _utc_now() -> str:
    return datetime.now(UTC).replace(microsecond=0).isoformat()


@dataclass(frozen=True)
class BoardSpec:
    """The calibration target a file's residuals belong to.

    Parameters
    ----------
    pattern:
        One of :data:`PATTERNS`: ``chessboard``, ``circles`` (symmetric grid), ``acircles``
        (asymmetric grid), ``charuco``, ``aruco`` (loose markers, e.g. on the floor).
    size:
        OpenCV's pattern size ``(columns, rows)``: inner corners of a chessboard, circles of a
        grid, squares of a ChArUco board; ``None`` for loose ArUco markers.
    spacing_m:
        Square side, or circle spacing, or (``aruco``) marker side, metres.
    marker_m:
        ChArUco marker side, metres (``None`` otherwise).
    dictionary:
        ArUco dictionary name (``"DICT_4X4_50"``), ``""`` when no markers.
    """

    pattern: str
    size: tuple[int, int] | None
    spacing_m: float
    marker_m: float | None = None
    dictionary: str = ""

    def __post_init__(self) -> None:
        if self.pattern not in PATTERNS:
            raise CalibrationError(f"board.pattern: must be one of {', '.join(PATTERNS)}, got {self.pattern!r}")
        if self.size is not None:
            size = tuple(self.size)
            if len(size) != 2 or not all(isinstance(s, (int, np.integer)) and s > 0 for s in size):
                raise CalibrationError(f"board.size: must be two positive integers, got {self.size!r}")
            object.__setattr__(self, "size", (int(size[0]), int(size[1])))
        elif self.pattern != "aruco":
            raise CalibrationError(f"board.size: required for a {self.pattern} board")
        if not (isinstance(self.spacing_m, (int, float)) and math.isfinite(self.spacing_m) and self.spacing_m > 0):
            raise CalibrationError(f"board.spacing_m: must be a positive number of metres, got {self.spacing_m!r}")
        if self.marker_m is not None and not (
            isinstance(self.marker_m, (int, float)) and math.isfinite(self.marker_m) and self.marker_m > 0
        ):
            raise CalibrationError(f"board.marker_m: must be a positive number of metres, got {self.marker_m!r}")
        if not isinstance(self.dictionary, str):
            raise CalibrationError("board.dictionary: must be a string")


def _check_errors(name: str, values: Sequence[float]) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if not all(math.isfinite(v) and v >= 0 for v in out):
        raise CalibrationError(f"{name}: must be finite and non-negative")
    return out


def _check_names(name: str, values: Sequence[str]) -> tuple[str, ...]:
    out = tuple(values)
    if not all(isinstance(v, str) for v in out):
        raise CalibrationError(f"{name}: must be strings")
    return out


@dataclass(frozen=True)
class CalibrationMeta:
    """What a calibration file says about how the model was obtained.

    Parameters
    ----------
    date:
        When the calibration was made, ISO 8601 (default: now, UTC); ``None`` when unknown
        (a ROS file).
    board:
        The target of the intrinsic calibration, if any.
    flags:
        Model constraints used, as lower-case names (``"fix_aspect_ratio"``,
        ``"fix_principal_point"``, ``"zero_tangent_dist"``, ``"rational_model"``, ...).
    rms_px:
        RMS reprojection error of the intrinsic calibration, pixels.
    per_view_errors_px:
        RMS reprojection error of each view used, pixels (same order as ``views``).
    views:
        Names of the views used (image files or frame labels).
    views_rejected:
        Names of views rejected (pattern not found, or outliers).
    extrinsics_board:
        The target the pose was measured on (a floor board or ``aruco`` markers), if any.
    extrinsics_rms_px:
        RMS reprojection error of the pose fit, pixels.
    floor_errors_m:
        Metric errors on held-out surveyed floor points, metres.
    notes:
        Free text for the operator.
    rectification, projection:
        A ROS ``camera_info``'s rectification matrix (3x3, 9 numbers row by row) and projection
        matrix (3x4, 12 numbers, pixels), kept from an imported file and written back on export;
        ``()`` when the file had none.
    """

    date: str | None = field(default_factory=_utc_now)
    board: BoardSpec | None = None
    flags: tuple[str, ...] = ()
    rms_px: float | None = None
    per_view_errors_px: tuple[float, ...] = ()
    views: tuple[str, ...] = ()
    views_rejected: tuple[str, ...] = ()
    extrinsics_board: BoardSpec | None = None
    extrinsics_rms_px: float | None = None
    floor_errors_m: tuple[float, ...] = ()
    notes: str = ""
    rectification: tuple[float, ...] = ()
    projection: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for name, count in (("rectification", 9), ("projection", 12)):
            values = tuple(float(v) for v in getattr(self, name))
            if values and (len(values) != count or not all(math.isfinite(v) for v in values)):
                raise CalibrationError(f"{name}: must be {count} finite numbers, got {len(values)}")
            object.__setattr__(self, name, values)
        if self.date is not None:
            if not isinstance(self.date, str):
                raise CalibrationError("date: must be an ISO 8601 string")
            try:
                datetime.fromisoformat(self.date)
            except ValueError:
                raise CalibrationError(f"date: not ISO 8601: {self.date!r}") from None
        flags = _check_names("flags", self.flags)
        for flag in flags:
            if not FLAG_NAME.match(flag):
                raise CalibrationError(f"flags: {flag!r} is not a lower-case name")
        object.__setattr__(self, "flags", flags)
        for name in ("rms_px", "extrinsics_rms_px"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _check_errors(name, [value])[0])
        object.__setattr__(self, "per_view_errors_px", _check_errors("per_view_errors_px", self.per_view_errors_px))
        object.__setattr__(self, "floor_errors_m", _check_errors("floor_errors_m", self.floor_errors_m))
        object.__setattr__(self, "views", _check_names("views", self.views))
        object.__setattr__(self, "views_rejected", _check_names("views_rejected", self.views_rejected))
        if self.views and self.per_view_errors_px and len(self.views) != len(self.per_view_errors_px):
            raise CalibrationError(
                f"per_view_errors_px: {len(self.per_view_errors_px)} errors for {len(self.views)} views"
            )
        for name in ("board", "extrinsics_board"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, BoardSpec):
                raise CalibrationError(f"{name}: must be a BoardSpec")
        if not isinstance(self.notes, str):
            raise CalibrationError("notes: must be a string")
