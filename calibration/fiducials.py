"""Floor fiducials: ArUco markers lying on the floor at surveyed positions, which set the world frame.

They are not the robots' colour markers (those are :mod:`vision`'s). A survey file (TOML, see
``docs/calibration-files.md``) lists the markers, their centres in the world frame and their size::

    dictionary = "DICT_4X4_50"   # predefined ArUco dictionary
    size_mm = 100                # default printed side (black border included), millimetres

    [[marker]]
    id = 3
    x_mm = 250.0                 # centre, world frame, millimetres
    y_mm = 400.0
    # size_mm = 80               # optional, per marker
    # yaw_deg = 0                # optional: rotation about world Z of the marker's "up" edge

A marker lies face up on the floor (Z = 0). With ``yaw_deg = 0`` its printed top edge faces
world +Y and its printed right edge faces +X, so seen from above with +Y up on the page it
looks as printed. Its four corners are in ArUco's order: top-left, top-right, bottom-right,
bottom-left as printed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from calibration.errors import CalibrationError, CalibrationFileError
from calibration.meta import BoardSpec
from calibration.text_files import read_toml, write_text_atomic


@dataclass(frozen=True)
class FloorMarker:
    """One surveyed marker: ArUco ``id``, centre ``(x, y)`` and side ``size`` in metres (world
    frame, on the floor Z = 0), and ``yaw`` in radians about world Z."""

    id: int
    x: float
    y: float
    size: float
    yaw: float = 0.0

    def corners(self) -> np.ndarray:
        """The four corners in ArUco order, world frame, ``(4, 3)`` metres, Z = 0."""
        h = 0.5 * self.size
        local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, -s], [s, c]])
        xy = local @ rot.T + np.array([self.x, self.y])
        return np.column_stack([xy, np.zeros(4)])


@dataclass(frozen=True)
class FloorSurvey:
    """A survey of floor markers from one ArUco ``dictionary`` (a predefined name)."""

    dictionary: str
    markers: tuple[FloorMarker, ...]

    def __post_init__(self) -> None:
        if not hasattr(cv2.aruco, self.dictionary):
            raise CalibrationError(f"markers: unknown ArUco dictionary {self.dictionary!r}")
        ids = [m.id for m in self.markers]
        if len(set(ids)) != len(ids):
            raise CalibrationError(f"markers: duplicate marker ids in {sorted(ids)}")

    @property
    def ids(self) -> np.ndarray:
        """Marker ids, ``(M,)`` int."""
        return np.array([m.id for m in self.markers], dtype=np.int64)

    def by_id(self) -> dict[int, FloorMarker]:
        """The markers keyed by id."""
        return {m.id: m for m in self.markers}

    def cv_dictionary(self) -> cv2.aruco.Dictionary:
        """The OpenCV dictionary."""
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def spec(self) -> BoardSpec:
        """What a calibration file records of this survey as a pose target: loose ``aruco``
        markers, with the largest marker side as ``spacing_m``."""
        return BoardSpec("aruco", None, max(m.size for m in self.markers), None, self.dictionary)

    def subset(self, ids: set[int] | frozenset[int]) -> FloorSurvey:
        """The markers whose id is in ``ids``."""
        return FloorSurvey(self.dictionary, tuple(m for m in self.markers if m.id in ids))


def load_survey(path: str | PathLike[str]) -> FloorSurvey:
    """Read a marker survey TOML file (see the module docstring).

    Raises
    ------
    CalibrationFileError
        Naming the file and the field when the file cannot be read or a field is missing or wrong.
    """
    path = Path(path)
    data = read_toml(path)
    dictionary = data.get("dictionary", "DICT_4X4_50")
    if not isinstance(dictionary, str) or not hasattr(cv2.aruco, dictionary):
        raise CalibrationFileError(path, "dictionary", f"unknown ArUco dictionary {dictionary!r}")
    default_size = data.get("size_mm")
    entries = data.get("marker")
    if not isinstance(entries, list) or not entries:
        raise CalibrationFileError(path, "marker", "no [[marker]] entries")
    markers = []
    for k, entry in enumerate(entries):
        where = f"marker[{k}]"
        if not isinstance(entry, dict):
            raise CalibrationFileError(path, where, "must be a table")
        unknown = set(entry) - {"id", "x_mm", "y_mm", "size_mm", "yaw_deg"}
        if unknown:
            raise CalibrationFileError(path, f"{where}.{sorted(unknown)[0]}", "unknown field")
        values = {}
        for name in ("id", "x_mm", "y_mm", "size_mm", "yaw_deg"):
            value = entry.get(name)
            if value is None and name == "size_mm":
                value = default_size
            if value is None and name == "yaw_deg":
                value = 0.0
            if value is None:
                raise CalibrationFileError(path, f"{where}.{name}", "missing")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise CalibrationFileError(path, f"{where}.{name}", f"{value!r} is not a number")
            if not math.isfinite(value):
                raise CalibrationFileError(path, f"{where}.{name}", f"{value!r} is not finite")
            values[name] = value
        if int(values["id"]) != values["id"] or values["id"] < 0:
            raise CalibrationFileError(path, f"{where}.id", f"{values['id']!r} is not a marker id")
        if values["size_mm"] <= 0:
            raise CalibrationFileError(path, f"{where}.size_mm", "must be positive")
        markers.append(
            FloorMarker(
                int(values["id"]),
                values["x_mm"] / 1000.0,
                values["y_mm"] / 1000.0,
                values["size_mm"] / 1000.0,
                math.radians(values["yaw_deg"]),
            )
        )
    try:
        return FloorSurvey(dictionary, tuple(markers))
    except CalibrationError as exc:
        raise CalibrationFileError(path, "marker", str(exc)) from exc


def save_survey(path: str | PathLike[str], survey: FloorSurvey) -> None:
    """Write a marker survey TOML file that :func:`load_survey` reads back."""
    lines = [f'dictionary = "{survey.dictionary}"', ""]
    for m in survey.markers:
        lines += [
            "[[marker]]",
            f"id = {m.id}",
            f"x_mm = {m.x * 1000:.6g}",
            f"y_mm = {m.y * 1000:.6g}",
            f"size_mm = {m.size * 1000:.6g}",
            f"yaw_deg = {math.degrees(m.yaw):.6g}",
            "",
        ]
    write_text_atomic(path, "\n".join(lines))
