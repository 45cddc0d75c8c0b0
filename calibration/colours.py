"""Colour classes of the robots' markers: their thresholds and the colour file.

A colour class accepts a pixel when its hue lies within ``hue_tol_deg`` of ``hue_deg`` on the hue
circle (so red, around 0 deg, wraps) and its saturation and value lie in
``[sat_min, sat_max]`` and ``[val_min, val_max]``.

Units: hue in degrees on ``[0, 360)``; saturation and value on ``[0, 1]``. OpenCV's HSV images
come in two forms and :meth:`ColourClass.contains` takes both: 8-bit (``uint8``: hue 0-180 in
steps of 2 deg, saturation and value 0-255) and floating point (``cv2.cvtColor`` of a float
image in ``[0, 1]``: hue 0-360 deg, saturation and value 0-1). ``COLOR_BGR2HSV_FULL`` (hue
0-255) is not supported.

They are calibrated from an image by :mod:`calibration.colour_calibration`.

File format (TOML; :func:`save_colours` writes it by hand, :func:`load_colours` reads it)::

    [colours.red]
    hue = 358.5             # degrees, 0-360
    hue_tolerance = 12.0    # degrees either side
    saturation_min = 0.45   # 0-1
    value_min = 0.3         # 0-1
    # optional: saturation_max = 1.0, value_max = 1.0

    [margins]               # written by the calibration, for the operator; not read back
    "red/yellow" = 31.4     # degrees

See ``docs/calibration-files.md``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from calibration.errors import CalibrationError, CalibrationFileError
from calibration.text_files import read_toml, write_text_atomic

#: A colour's name: letters, digits, ``_`` and ``-`` (a bare TOML key).
COLOUR_NAME = re.compile(r"[A-Za-z0-9_-]+\Z")
_FIELDS = {
    "hue": "hue_deg",
    "hue_tolerance": "hue_tol_deg",
    "saturation_min": "sat_min",
    "value_min": "val_min",
    "saturation_max": "sat_max",
    "value_max": "val_max",
}
_REQUIRED = ("hue", "hue_tolerance", "saturation_min", "value_min")


def hue_difference(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Signed difference ``a - b`` of hues on the circle, degrees in ``[-180, 180)``."""
    return (np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64) + 180.0) % 360.0 - 180.0


def hsv_float(hsv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hue (degrees), saturation and value (0-1) of an OpenCV HSV array ``(..., 3)``.

    ``uint8`` arrays use OpenCV's 8-bit scale (hue 0-180, the rest 0-255); floating arrays its
    float scale (hue 0-360, the rest 0-1).
    """
    hsv = np.asarray(hsv)
    if hsv.ndim == 0 or hsv.shape[-1] != 3:
        raise CalibrationError(f"hsv: must have shape (..., 3), got {hsv.shape}")
    if hsv.dtype == np.uint8:
        return hsv[..., 0] * 2.0, hsv[..., 1] / 255.0, hsv[..., 2] / 255.0
    if np.issubdtype(hsv.dtype, np.floating):
        return hsv[..., 0].astype(np.float64), hsv[..., 1].astype(np.float64), hsv[..., 2].astype(np.float64)
    raise CalibrationError(f"hsv: must be uint8 (OpenCV 8-bit HSV) or floating (OpenCV float HSV), got {hsv.dtype}")


@dataclass(frozen=True)
class ColourClass:
    """One marker colour's thresholds.

    Parameters
    ----------
    name:
        The colour's name (letters, digits, ``_`` and ``-``), as in the marker configuration.
    hue_deg:
        Centre hue, degrees; stored reduced to ``[0, 360)``.
    hue_tol_deg:
        Accepted distance from the centre on the hue circle, degrees, in ``(0, 180]``.
    sat_min, val_min:
        Lowest accepted saturation and value, 0-1.
    sat_max, val_max:
        Highest accepted saturation and value, 0-1 (default 1: no upper bound).
    """

    name: str
    hue_deg: float
    hue_tol_deg: float
    sat_min: float
    val_min: float
    sat_max: float = 1.0
    val_max: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not COLOUR_NAME.match(self.name):
            raise CalibrationError(f"name: a colour name is letters, digits, '_' and '-', got {self.name!r}")
        for attr in ("hue_deg", "hue_tol_deg", "sat_min", "val_min", "sat_max", "val_max"):
            value = getattr(self, attr)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise CalibrationError(f"{attr}: must be a number, got {value!r}")
            if not math.isfinite(value):
                raise CalibrationError(f"{attr}: must be finite, got {value!r}")
            object.__setattr__(self, attr, float(value))
        object.__setattr__(self, "hue_deg", self.hue_deg % 360.0)
        if not 0.0 < self.hue_tol_deg <= 180.0:
            raise CalibrationError(f"hue_tol_deg: must be in (0, 180] degrees, got {self.hue_tol_deg}")
        for lo, hi in (("sat_min", "sat_max"), ("val_min", "val_max")):
            lo_v, hi_v = getattr(self, lo), getattr(self, hi)
            if not 0.0 <= lo_v <= 1.0:
                raise CalibrationError(f"{lo}: must be in [0, 1], got {lo_v}")
            if not 0.0 <= hi_v <= 1.0:
                raise CalibrationError(f"{hi}: must be in [0, 1], got {hi_v}")
            if lo_v > hi_v:
                raise CalibrationError(f"{hi}: must not be below {lo} ({hi_v} < {lo_v})")

    def contains(self, hsv: np.ndarray) -> np.ndarray:
        """Which pixels of an OpenCV HSV array this class accepts.

        Parameters
        ----------
        hsv:
            ``(..., 3)`` HSV pixels, ``uint8`` (8-bit scale) or floating (float scale); see
            :func:`hsv_float`.

        Returns
        -------
        ``(...)`` bool, the shape of ``hsv`` without its last axis.
        """
        hue, sat, val = hsv_float(hsv)
        return self.contains_hsv(hue, sat, val)

    def contains_hsv(self, hue_deg: ArrayLike, sat: ArrayLike, val: ArrayLike) -> np.ndarray:
        """The same test on separate hue (degrees), saturation and value (0-1) arrays."""
        hue = np.asarray(hue_deg, dtype=np.float64)
        sat = np.asarray(sat, dtype=np.float64)
        val = np.asarray(val, dtype=np.float64)
        return (
            (np.abs(hue_difference(hue, self.hue_deg)) <= self.hue_tol_deg)
            & (sat >= self.sat_min)
            & (sat <= self.sat_max)
            & (val >= self.val_min)
            & (val <= self.val_max)
        )

    def hue_margin(self, other: ColourClass) -> float:
        """Hue distance between the two centres minus both tolerances, degrees (< 0: overlap)."""
        distance = abs(float(hue_difference(self.hue_deg, other.hue_deg)))
        return distance - self.hue_tol_deg - other.hue_tol_deg

    def overlaps(self, other: ColourClass) -> bool:
        """Whether some pixel would be accepted by both classes.

        The hue ranges meet (:meth:`hue_margin` ``<= 0``: the bounds are inclusive) and so do the
        saturation and the value ranges.

        >>> from calibration.colours import ColourClass
        >>> red = ColourClass("red", 0.0, 25.0, 0.35, 0.25)
        >>> red.overlaps(ColourClass("yellow", 60.0, 25.0, 0.35, 0.25))
        False
        >>> red.overlaps(ColourClass("orange", 40.0, 25.0, 0.35, 0.25))
        True
        """
        return (
            self.hue_margin(other) <= 0.0
            and max(self.sat_min, other.sat_min) <= min(self.sat_max, other.sat_max)
            and max(self.val_min, other.val_min) <= min(self.val_max, other.val_max)
        )


# ---------------------------------------------------------------------------------------- tables


def parse_colour_table(table: Mapping[str, Any], *, source: str) -> dict[str, ColourClass]:
    """Colour classes from the ``[colours]`` table of a TOML file.

    Parameters
    ----------
    table:
        ``{name: {"hue": ..., "hue_tolerance": ..., "saturation_min": ..., "value_min": ...,
        ["saturation_max": ..., "value_max": ...]}}``: hue and tolerance in degrees, the rest 0-1.
    source:
        The file (or other origin) for error messages.

    Raises
    ------
    CalibrationFileError
        Naming ``source`` and the field (``colours.<name>.<field>``): a missing, unknown,
        non-numeric or out-of-range field, or a bad colour name.
    """
    if not isinstance(table, Mapping):
        raise CalibrationFileError(source, "colours", "must be a table of [colours.<name>] tables")
    out: dict[str, ColourClass] = {}
    for name, entry in table.items():
        where = f"colours.{name}"
        if not isinstance(name, str) or not COLOUR_NAME.match(name):
            raise CalibrationFileError(source, where, "a colour name is letters, digits, '_' and '-'")
        if not isinstance(entry, Mapping):
            raise CalibrationFileError(source, where, "must be a table")
        for key in entry:
            if key not in _FIELDS:
                raise CalibrationFileError(
                    source, f"{where}.{key}", f"unknown field (known: {', '.join(_FIELDS)})"
                )
        for key in _REQUIRED:
            if key not in entry:
                raise CalibrationFileError(source, f"{where}.{key}", "missing")
        values: dict[str, float] = {}
        for key, value in entry.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise CalibrationFileError(source, f"{where}.{key}", f"must be a number, got {value!r}")
            values[_FIELDS[key]] = float(value)
        try:
            out[name] = ColourClass(name=name, **values)
        except CalibrationError as exc:
            attr, _, detail = str(exc).partition(": ")
            key = next((k for k, a in _FIELDS.items() if a == attr), attr)
            raise CalibrationFileError(source, f"{where}.{key}", detail) from None
    return out


def load_colours(path: str | os.PathLike[str]) -> dict[str, ColourClass]:
    """Colour classes from the ``[colours]`` table of a TOML file (other tables are ignored).

    Raises
    ------
    CalibrationFileError
        Naming the file and the field: unreadable, not TOML, no ``[colours]`` table, or a bad
        entry (see :func:`parse_colour_table`).
    """
    doc = read_toml(path)
    if "colours" not in doc:
        raise CalibrationFileError(path, "colours", "missing (expected [colours.<name>] tables)")
    return parse_colour_table(doc["colours"], source=str(path))


def _toml_float(x: float) -> str:
    return repr(float(x) + 0.0)


def colour_table_lines(cls: ColourClass) -> list[str]:
    """The ``[colours.<name>]`` table of one class, as lines of TOML (what :func:`parse_colour_table`
    reads back); the upper bounds are written only when below 1."""
    lines = [
        f"[colours.{cls.name}]",
        f"hue = {_toml_float(cls.hue_deg)}",
        f"hue_tolerance = {_toml_float(cls.hue_tol_deg)}",
        f"saturation_min = {_toml_float(cls.sat_min)}",
        f"value_min = {_toml_float(cls.val_min)}",
    ]
    if cls.sat_max != 1.0:
        lines.append(f"saturation_max = {_toml_float(cls.sat_max)}")
    if cls.val_max != 1.0:
        lines.append(f"value_max = {_toml_float(cls.val_max)}")
    return lines


def format_colours(
    classes: Mapping[str, ColourClass], margins: Mapping[tuple[str, str], float] | None = None
) -> str:
    """The TOML text :func:`save_colours` writes."""
    lines = [
        "# flocklab colour classes (calibration.colours): hue in degrees 0-360, saturation and value 0-1.",
    ]
    for name, cls in classes.items():
        if name != cls.name:
            raise CalibrationError(f"classes: key {name!r} holds the class named {cls.name!r}")
        lines += ["", *colour_table_lines(cls)]
    if margins:
        lines += ["", "# hue margin of each pair: centre distance minus both tolerances, degrees (< 0: overlap)"]
        lines.append("[margins]")
        for (a, b), value in margins.items():
            lines.append(f'"{a}/{b}" = {_toml_float(round(value, 3))}')
    return "\n".join(lines) + "\n"


def save_colours(
    path: str | os.PathLike[str],
    classes: Mapping[str, ColourClass],
    margins: Mapping[tuple[str, str], float] | None = None,
) -> None:
    """Write colour classes (and, for the operator, the pair margins in degrees) as TOML.

    The file is written to a temporary file beside ``path`` and renamed over it.
    """
    write_text_atomic(path, format_colours(classes, margins))
