"""Colour classes of the robots' markers: thresholds, files, and their calibration from an image.

A colour class accepts a pixel when its hue lies within ``hue_tol_deg`` of ``hue_deg`` on the hue
circle (so red, around 0 deg, wraps) and its saturation and value lie in
``[sat_min, sat_max]`` and ``[val_min, val_max]``.

Units: hue in degrees on ``[0, 360)``; saturation and value on ``[0, 1]``. OpenCV's HSV images
come in two forms and :meth:`ColourClass.contains` takes both: 8-bit (``uint8``: hue 0-180 in
steps of 2 deg, saturation and value 0-255) and floating point (``cv2.cvtColor`` of a float
image in ``[0, 1]``: hue 0-360 deg, saturation and value 0-1). ``COLOR_BGR2HSV_FULL`` (hue
0-255) is not supported.

Colour calibration (:func:`calibrate_colours`): the operator declares which pixels of a frame show
which colour (regions around robots at known places, or clicked), and each colour's thresholds are
derived from its pixel statistics: the median hue on the circle, the spread of hue as quantiles
around it, and lower quantiles of saturation and value, each widened by a margin. Then every pair
of colours is checked: the **hue margin** (the hue distance between the two centres minus both
tolerances, degrees; negative when the ranges overlap) and the **confusion** (the fraction of one
colour's pixels the other class accepts). A pair whose margin is below a threshold, or whose
confusion is above one, gets a warning: those two colours are too close for this lighting.

File format (TOML; :func:`save_colours` writes it by hand, :func:`load_colours` reads it)::

    [colours.red]
    hue = 358.5             # degrees, 0-360
    hue_tolerance = 12.0    # degrees either side
    saturation_min = 0.45   # 0-1
    value_min = 0.3         # 0-1
    # optional: saturation_max = 1.0, value_max = 1.0

    [margins]               # written by the calibration, for the operator; not read back
    "red/yellow" = 31.4     # degrees
"""

from __future__ import annotations

import itertools
import math
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from calibration.errors import CalibrationError, CalibrationFileError
from calibration.files import write_text_atomic

_NAME = re.compile(r"[A-Za-z0-9_-]+\Z")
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
        if not isinstance(self.name, str) or not _NAME.match(self.name):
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
        if not isinstance(name, str) or not _NAME.match(name):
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
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise CalibrationFileError(path, "", "no such file") from None
    except OSError as exc:
        raise CalibrationFileError(path, "", f"cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise CalibrationFileError(path, "", "not a text (UTF-8) file") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationFileError(path, "", f"not TOML ({exc})") from None
    if "colours" not in doc:
        raise CalibrationFileError(path, "colours", "missing (expected [colours.<name>] tables)")
    return parse_colour_table(doc["colours"], source=str(path))


def _toml_float(x: float) -> str:
    return repr(float(x) + 0.0)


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
        lines += [
            "",
            f"[colours.{name}]",
            f"hue = {_toml_float(cls.hue_deg)}",
            f"hue_tolerance = {_toml_float(cls.hue_tol_deg)}",
            f"saturation_min = {_toml_float(cls.sat_min)}",
            f"value_min = {_toml_float(cls.val_min)}",
        ]
        if cls.sat_max != 1.0:
            lines.append(f"saturation_max = {_toml_float(cls.sat_max)}")
        if cls.val_max != 1.0:
            lines.append(f"value_max = {_toml_float(cls.val_max)}")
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


# ---------------------------------------------------------------------------------------- regions


@dataclass(frozen=True)
class CircleRegion:
    """The pixels whose centres lie within ``radius`` of ``(cx, cy)`` (pixels, image frame)."""

    cx: float
    cy: float
    radius: float

    def __post_init__(self) -> None:
        for attr in ("cx", "cy", "radius"):
            if not math.isfinite(getattr(self, attr)):
                raise CalibrationError(f"region.{attr}: must be finite")
        if self.radius <= 0:
            raise CalibrationError(f"region.radius: must be positive, got {self.radius}")

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        """``(height, width)`` bool mask of the region in an image of that shape."""
        v, u = np.ogrid[: shape[0], : shape[1]]
        return (u - self.cx) ** 2 + (v - self.cy) ** 2 <= self.radius**2


@dataclass(frozen=True)
class BoxRegion:
    """The pixels ``x <= u < x + w``, ``y <= v < y + h`` (integer pixels, image frame)."""

    x: int
    y: int
    w: int
    h: int

    def __post_init__(self) -> None:
        for attr in ("x", "y", "w", "h"):
            value = getattr(self, attr)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise CalibrationError(f"region.{attr}: must be an integer, got {value!r}")
        if self.w <= 0 or self.h <= 0:
            raise CalibrationError(f"region: width and height must be positive, got {self.w}x{self.h}")

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        """``(height, width)`` bool mask of the region in an image of that shape."""
        out = np.zeros(shape, dtype=bool)
        out[max(self.y, 0) : max(self.y + self.h, 0), max(self.x, 0) : max(self.x + self.w, 0)] = True
        return out


Region = CircleRegion | BoxRegion


def parse_region(text: str) -> Region:
    """A region from ``"circle:CX,CY,R"`` or ``"box:X,Y,W,H"`` (pixels), as an operator types it."""
    kind, sep, body = text.strip().partition(":")
    parts = [p.strip() for p in body.split(",")] if sep else []
    try:
        if kind == "circle" and len(parts) == 3:
            cx, cy, r = (float(p) for p in parts)
            return CircleRegion(cx, cy, r)
        if kind == "box" and len(parts) == 4:
            x, y, w, h = (int(p) for p in parts)
            return BoxRegion(x, y, w, h)
    except ValueError:
        pass
    raise CalibrationError(f"region: expected 'circle:CX,CY,R' or 'box:X,Y,W,H' in pixels, got {text!r}")


# ---------------------------------------------------------------------------------------- calibration


@dataclass(frozen=True)
class ColourCalibration:
    """The result of :func:`calibrate_colours`.

    Attributes
    ----------
    classes:
        The derived colour classes, by name, in the order given.
    margins:
        For each unordered pair ``(a, b)`` (in the order given), the hue margin in degrees: hue
        distance between the centres minus both tolerances (negative: the ranges overlap).
    confusion:
        For each ordered pair ``(a, b)``, the fraction of ``a``'s pixels that ``b``'s class accepts.
    pixels:
        Number of pixels each colour's statistics used (after dropping edge pixels).
    warnings:
        One line per problem for the operator: pairs too close for the lighting, colours with
        few or barely saturated pixels.
    """

    classes: dict[str, ColourClass]
    margins: dict[tuple[str, str], float]
    confusion: dict[tuple[str, str], float]
    pixels: dict[str, int]
    warnings: tuple[str, ...] = field(default=())

    @property
    def min_margin(self) -> float:
        """The smallest pair margin, degrees (``inf`` with fewer than two colours)."""
        return min(self.margins.values(), default=math.inf)


def _circular_median(hue_deg: np.ndarray) -> float:
    """Median hue on the circle: median of the hues unwrapped around their circular mean."""
    rad = np.deg2rad(hue_deg)
    centre = math.degrees(math.atan2(float(np.mean(np.sin(rad))), float(np.mean(np.cos(rad)))))
    return (centre + float(np.median(hue_difference(hue_deg, centre)))) % 360.0


def _colour_pixels(
    planes: tuple[np.ndarray, np.ndarray, np.ndarray], name: str, regions: Sequence[Region]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hue (deg), saturation and value of one colour's region pixels, background and rims dropped.

    Dropped: pixels less than half as saturated as the region's 90th saturation percentile
    (background caught by a loose region, anti-aliased rims), then those less than half as
    bright as the median of the rest (shadowed rims).
    """
    hue_img, sat_img, val_img = planes
    shape = hue_img.shape
    if not regions:
        raise CalibrationError(f"regions.{name}: no regions given")
    mask = np.zeros(shape, dtype=bool)
    for i, region in enumerate(regions):
        if not isinstance(region, (CircleRegion, BoxRegion)):
            raise CalibrationError(f"regions.{name}[{i}]: expected a CircleRegion or BoxRegion, got {region!r}")
        one = region.mask(shape)
        if not one.any():
            raise CalibrationError(f"regions.{name}[{i}]: {region} has no pixels inside the {shape[1]}x{shape[0]} image")
        mask |= one
    hue, sat, val = hue_img[mask], sat_img[mask], val_img[mask]
    saturated = sat >= 0.5 * np.quantile(sat, 0.9)
    keep = saturated & (val >= 0.5 * np.median(val[saturated]))
    return hue[keep], sat[keep], val[keep]


def calibrate_colours(
    image_bgr: np.ndarray,
    regions: Mapping[str, Sequence[Region]],
    *,
    hue_quantile: float = 0.01,
    hue_margin_deg: float = 4.0,
    sv_quantile: float = 0.01,
    sv_margin: float = 0.08,
    min_sat: float = 0.15,
    min_margin_deg: float = 10.0,
    max_confusion: float = 0.01,
    min_pixels: int = 20,
) -> ColourCalibration:
    """Derive each marker colour's thresholds from declared regions of a frame.

    For each colour, the pixels of its regions give its thresholds, once background and rim
    pixels are dropped (those less than half as saturated as the region's 90th saturation
    percentile, or less than half as bright as the median of the rest), so a region may be loose
    as long as the colour fills more than about a fifth of it. The remaining pixels give: the
    centre hue (the median on the circle); the tolerance (the larger distance from the centre
    of the ``hue_quantile`` and ``1 - hue_quantile`` hue quantiles, plus ``hue_margin_deg``);
    and ``sat_min`` / ``val_min`` (the ``sv_quantile`` quantile minus ``sv_margin``, with
    ``sat_min`` at least ``min_sat`` so grey never passes).

    Thresholds only cover the lighting the regions saw: place the robots (or pick regions)
    across the whole table, in its darkest and brightest parts, with the camera's exposure and
    white balance locked as they will be during runs.

    Parameters
    ----------
    image_bgr:
        ``(height, width, 3)`` 8-bit BGR frame, as the camera gives it.
    regions:
        For each colour name, the regions (:class:`CircleRegion`, :class:`BoxRegion`, pixels)
        that show that colour, e.g. discs around robots placed at known positions.
    hue_quantile, hue_margin_deg, sv_quantile, sv_margin, min_sat:
        How the thresholds are widened from the statistics (see above; degrees, 0-1).
    min_margin_deg:
        Pairs with a hue margin below this (degrees) are warned about: a white-balance drift
        of 10 % moves hues by up to ~18 deg.
    max_confusion:
        Pairs where one class accepts more than this fraction of the other's pixels are warned
        about.
    min_pixels:
        Fewest pixels a colour needs after dropping edge pixels.

    Raises
    ------
    CalibrationError
        A bad image, an empty ``regions``, a region outside the image, or a colour with fewer
        than ``min_pixels`` usable pixels (naming the colour).
    """
    image = np.asarray(image_bgr)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise CalibrationError(f"image_bgr: must be an 8-bit BGR image (H, W, 3), got {image.dtype} {image.shape}")
    if not regions:
        raise CalibrationError("regions: give at least one colour's regions")
    for option, value in (("hue_quantile", hue_quantile), ("sv_quantile", sv_quantile)):
        if not 0.0 <= value < 0.5:
            raise CalibrationError(f"{option}: must be in [0, 0.5), got {value!r}")
    for option, value in (("sv_margin", sv_margin), ("min_sat", min_sat), ("max_confusion", max_confusion)):
        if not 0.0 <= value <= 1.0:
            raise CalibrationError(f"{option}: must be in [0, 1], got {value!r}")
    if not 0.0 <= hue_margin_deg < 90.0:
        raise CalibrationError(f"hue_margin_deg: must be in [0, 90) degrees, got {hue_margin_deg!r}")
    hsv = cv2.cvtColor(image.astype(np.float32) / np.float32(255.0), cv2.COLOR_BGR2HSV)
    planes = hsv_float(hsv)
    classes: dict[str, ColourClass] = {}
    samples: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    warnings: list[str] = []
    for name, regs in regions.items():
        hue, sat, val = _colour_pixels(planes, name, regs)
        if hue.size < min_pixels:
            raise CalibrationError(f"regions.{name}: only {hue.size} usable pixels (need {min_pixels})")
        centre = _circular_median(hue)
        lo_q, hi_q = np.quantile(hue_difference(hue, centre), [hue_quantile, 1.0 - hue_quantile])
        sat_q = float(np.quantile(sat, sv_quantile))
        val_q = float(np.quantile(val, sv_quantile))
        if sat_q < min_sat:
            warnings.append(
                f"colour {name}: barely saturated (saturation {sat_q:.2f} at the {sv_quantile:.0%} quantile): "
                "it will be hard to tell from the floor"
            )
        classes[name] = ColourClass(
            name=name,
            hue_deg=centre,
            hue_tol_deg=min(max(abs(float(lo_q)), abs(float(hi_q))) + hue_margin_deg, 180.0),
            sat_min=min(max(sat_q - sv_margin, min_sat), 1.0),
            val_min=min(max(val_q - sv_margin, 0.0), 1.0),
        )
        samples[name] = (hue, sat, val)
    margins: dict[tuple[str, str], float] = {}
    confusion: dict[tuple[str, str], float] = {}
    for a, b in itertools.combinations(classes, 2):
        margins[(a, b)] = classes[a].hue_margin(classes[b])
    for a, b in itertools.permutations(classes, 2):
        confusion[(a, b)] = float(np.mean(classes[b].contains_hsv(*samples[a])))
    for (a, b), margin in margins.items():
        worst = max(confusion[(a, b)], confusion[(b, a)])
        if margin < min_margin_deg or worst > max_confusion:
            warnings.append(
                f"colours {a} and {b} are too close for this lighting: hue margin {margin:.1f} deg "
                f"(want at least {min_margin_deg:g}), {confusion[(a, b)]:.1%} of {a} pixels pass as {b}, "
                f"{confusion[(b, a)]:.1%} of {b} pixels pass as {a}"
            )
    return ColourCalibration(
        classes=classes,
        margins=margins,
        confusion=confusion,
        pixels={name: int(s[0].size) for name, s in samples.items()},
        warnings=tuple(warnings),
    )
