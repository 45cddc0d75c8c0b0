"""Regions of a frame that show a marker colour: what an operator declares for colour calibration.

A region is a disc or an axis-aligned box in pixels of the image frame (``u`` right, ``v`` down,
the centre of the top-left pixel at ``(0, 0)``). An operator types one as ``"circle:CX,CY,R"`` or
``"box:X,Y,W,H"``; a regions file (TOML) lists them per colour name (see
``docs/calibration-files.md``)::

    [regions]
    red = ["circle:120.5,80,10", "box:300,40,16,12"]
    green = "circle:410,220,9"       # one region may stand alone

:func:`load_regions` reads it (other tables are ignored), :func:`save_regions` writes it, and
:func:`format_region` is the inverse of :func:`parse_region`, so a file reloads exactly.

>>> from calibration.colour_regions import BoxRegion, CircleRegion, format_regions, parse_region
>>> regions = {"red": [CircleRegion(120.5, 80.0, 10.0), BoxRegion(300, 40, 16, 12)]}
>>> print(format_regions(regions), end="")
# flocklab colour regions: pixels, image frame (u right, v down, top-left pixel centre at 0,0)
[regions]
red = ["circle:120.5,80.0,10.0", "box:300,40,16,12"]
>>> parse_region("circle:120.5,80.0,10.0") == regions["red"][0]
True
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from calibration.colours import COLOUR_NAME
from calibration.errors import CalibrationError, CalibrationFileError
from calibration.text_files import read_toml, write_text_atomic

_SYNTAX = "'circle:CX,CY,R' or 'box:X,Y,W,H' in pixels"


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
        numbers = [float(p) for p in parts] if kind == "circle" else [int(p) for p in parts]
    except ValueError:
        numbers = []
    if kind == "circle" and len(numbers) == 3:
        return CircleRegion(*numbers)  # its own checks name the bad value (radius, not finite)
    if kind == "box" and len(numbers) == 4:
        return BoxRegion(*numbers)
    raise CalibrationError(f"region: expected {_SYNTAX}, got {text!r}")


def format_region(region: Region) -> str:
    """The text :func:`parse_region` reads back as ``region`` (numbers in Python's exact form)."""
    if isinstance(region, CircleRegion):
        return f"circle:{float(region.cx)!r},{float(region.cy)!r},{float(region.radius)!r}"
    if isinstance(region, BoxRegion):
        return f"box:{int(region.x)},{int(region.y)},{int(region.w)},{int(region.h)}"
    raise CalibrationError(f"region: expected a CircleRegion or BoxRegion, got {region!r}")


def parse_regions_table(table: Any, *, source: str | os.PathLike[str]) -> dict[str, list[Region]]:
    """Regions per colour from the ``[regions]`` table of a TOML file.

    Parameters
    ----------
    table:
        ``{colour: ["circle:CX,CY,R" | "box:X,Y,W,H", ...]}``; a single string stands for a list
        of one.
    source:
        The file (or other origin) for error messages.

    Raises
    ------
    CalibrationFileError
        Naming ``source`` and the field: ``regions`` (missing or empty), ``regions.<colour>``
        (a bad colour name, not a list of strings, an empty list), ``regions.<colour>[<i>]``
        (a region that does not parse or has a bad size).
    """
    if not isinstance(table, Mapping) or not table:
        raise CalibrationFileError(source, "regions", f"missing or empty table of colour = [{_SYNTAX}]")
    out: dict[str, list[Region]] = {}
    for name, items in table.items():
        where = f"regions.{name}"
        if not isinstance(name, str) or not COLOUR_NAME.match(name):
            raise CalibrationFileError(source, where, "a colour name is letters, digits, '_' and '-'")
        items = [items] if isinstance(items, str) else items
        if not isinstance(items, list) or not all(isinstance(i, str) for i in items):
            raise CalibrationFileError(source, where, f"expected a list of {_SYNTAX}")
        if not items:
            raise CalibrationFileError(source, where, "no regions given")
        regions = []
        for i, item in enumerate(items):
            try:
                regions.append(parse_region(item))
            except CalibrationError as exc:
                detail = str(exc).removeprefix("region").removeprefix(".").removeprefix(": ")
                raise CalibrationFileError(source, f"{where}[{i}]", detail) from None
        out[name] = regions
    return out


def load_regions(path: str | os.PathLike[str]) -> dict[str, list[Region]]:
    """Regions per colour from the ``[regions]`` table of a TOML file (other tables are ignored).

    Raises
    ------
    CalibrationFileError
        Naming the file and the field: unreadable, not TOML, or a bad ``[regions]`` table (see
        :func:`parse_regions_table`).
    """
    return parse_regions_table(read_toml(path).get("regions"), source=path)


def format_regions(regions: Mapping[str, Sequence[Region]]) -> str:
    """The TOML text :func:`save_regions` writes.

    Raises
    ------
    CalibrationError
        A bad colour name (``regions.<colour>``), a colour without regions, or an item that is
        not a region.
    """
    lines = [
        "# flocklab colour regions: pixels, image frame (u right, v down, top-left pixel centre at 0,0)",
        "[regions]",
    ]
    for name, items in regions.items():
        if not isinstance(name, str) or not COLOUR_NAME.match(name):
            raise CalibrationError(f"regions.{name}: a colour name is letters, digits, '_' and '-'")
        if not items:
            raise CalibrationError(f"regions.{name}: no regions given")
        lines.append(f"{name} = [" + ", ".join(f'"{format_region(r)}"' for r in items) + "]")
    return "\n".join(lines) + "\n"


def save_regions(path: str | os.PathLike[str], regions: Mapping[str, Sequence[Region]]) -> None:
    """Write a regions file that :func:`load_regions` reads back to the same regions.

    The file is written to a temporary file beside ``path`` and renamed over it.

    Raises
    ------
    CalibrationError
        As :func:`format_regions`; :class:`CalibrationFileError` naming the file when it cannot
        be written.
    """
    write_text_atomic(path, format_regions(regions))
