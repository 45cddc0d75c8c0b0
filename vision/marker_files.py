"""Marker configuration files: the TOML form of :class:`~vision.markers.MarkerConfig`.

:func:`load_markers` reads and validates a file (errors name the file and the field at fault),
:func:`markers_from_dict` builds a configuration from a parsed document, :func:`markers_to_dict`
and :func:`markers_to_toml` write one back (``load_markers`` of the text gives an equal
configuration). The format, field by field, is in ``docs/markers.md``::

    [markers]
    body_diameter_m = 0.030
    heading_diameter_m = 0.014
    heading_offset_m = 0.027
    height_m = 0.031
    robot_diameter_m = 0.070
    robot_height_m = 0.030

    [colours.red]          # thresholds as calibration.colours reads them, plus the paint
    hue = 0
    hue_tolerance = 25
    saturation_min = 0.35
    value_min = 0.25
    paint = [51, 51, 204]  # B, G, R

    [[robots]]
    id = 1
    name = "k1"
    body = "red"
    heading = "yellow"

See ``flocklab/configs/markers-7.toml`` and ``markers-30.toml``.

>>> import tomllib
>>> from vision.marker_files import markers_from_dict, markers_to_toml
>>> from vision.markers import default_markers
>>> text = markers_to_toml(default_markers(3))
>>> markers_from_dict(tomllib.loads(text)) == default_markers(3)
True
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping
from os import PathLike
from pathlib import Path
from typing import Any

from calibration.colours import ColourClass, parse_colour_table
from calibration.errors import CalibrationError
from vision.errors import MarkerConfigError
from vision.markers import (
    DEFAULT_GEOMETRY,
    DEFAULT_SOURCE,
    GEOMETRY_FIELDS,
    MarkerConfig,
    MarkerSpec,
    checked_paint,
    default_markers,
    paint_from_hue,
)


def _colours_from_table(table: Any, src: str) -> tuple[dict[str, ColourClass], dict[str, tuple[int, int, int]]]:
    if not isinstance(table, dict) or not table:
        raise MarkerConfigError(src, "colours", "must be a table of [colours.<name>] tables")
    thresholds: dict[str, dict[str, Any]] = {}
    paint: dict[str, tuple[int, int, int]] = {}
    for cname, entry in table.items():
        if not isinstance(entry, dict):
            raise MarkerConfigError(src, f"colours.{cname}", "must be a table")
        entry = dict(entry)
        raw_paint = entry.pop("paint", None)
        thresholds[cname] = entry
        if raw_paint is not None:
            paint[cname] = checked_paint(raw_paint, src, f"colours.{cname}.paint")
    try:
        colours = parse_colour_table(thresholds, source=src)
    except CalibrationError as exc:
        field_name = getattr(exc, "field", "")
        detail = getattr(exc, "detail", str(exc))
        raise MarkerConfigError(src, field_name or "colours", detail) from exc
    for cname, cls in colours.items():
        paint.setdefault(cname, paint_from_hue(cls.hue_deg))
    return colours, paint


def markers_from_dict(doc: Mapping[str, Any], *, source: str = DEFAULT_SOURCE) -> MarkerConfig:
    """Build a validated :class:`MarkerConfig` from a parsed TOML document.

    Parameters
    ----------
    doc:
        The document: a ``markers`` table of geometry (metres), a ``colours`` table of colour
        tables and a ``robots`` array of tables (``id``, ``name``, ``body``, ``heading``).
    source:
        The file name for messages.

    Raises
    ------
    MarkerConfigError
        Naming ``source`` and the field at fault.
    """
    known = {"markers", "colours", "robots"}
    for key in doc:
        if key not in known:
            raise MarkerConfigError(source, str(key), f"unknown table (expected {', '.join(sorted(known))})")
    geometry = doc.get("markers")
    if not isinstance(geometry, dict):
        raise MarkerConfigError(source, "markers", "missing [markers] table of disc sizes and heights")
    for key in geometry:
        if key not in GEOMETRY_FIELDS:
            raise MarkerConfigError(source, f"markers.{key}", f"unknown field (expected {', '.join(GEOMETRY_FIELDS)})")
    values: dict[str, Any] = {}
    for name in GEOMETRY_FIELDS:
        if name in geometry:
            values[name] = geometry[name]
        elif name in ("robot_diameter_m", "robot_height_m"):
            values[name] = DEFAULT_GEOMETRY[name]
        else:
            raise MarkerConfigError(source, f"markers.{name}", "missing")
    colours, paint = _colours_from_table(doc.get("colours"), source)
    raw_robots = doc.get("robots")
    if not isinstance(raw_robots, list) or not raw_robots:
        raise MarkerConfigError(source, "robots", "missing [[robots]] entries (id, name, body, heading)")
    robots = []
    for i, entry in enumerate(raw_robots):
        where = f"robots[{i}]"
        if not isinstance(entry, dict):
            raise MarkerConfigError(source, where, "must be a table")
        for key in entry:
            if key not in ("id", "name", "body", "heading"):
                raise MarkerConfigError(source, f"{where}.{key}", "unknown field (expected id, name, body, heading)")
        for key in ("id", "body", "heading"):
            if key not in entry:
                raise MarkerConfigError(source, f"{where}.{key}", "missing")
        for key in ("body", "heading"):
            if not isinstance(entry[key], str):
                raise MarkerConfigError(source, f"{where}.{key}", f"must be a colour name, got {entry[key]!r}")
        robot_id = entry["id"]
        name = entry.get("name", f"robot-{robot_id}")
        if not isinstance(name, str):
            raise MarkerConfigError(source, f"{where}.name", f"must be a string, got {name!r}")
        robots.append(MarkerSpec(robot_id=robot_id, name=name, body=entry["body"], heading=entry["heading"]))
    return MarkerConfig(colours=colours, paint=paint, robots=tuple(robots), source=source, **values)


def load_markers(path: str | PathLike[str]) -> MarkerConfig:
    """Read and validate a marker configuration file (TOML, see the module docstring).

    Raises
    ------
    MarkerConfigError
        Naming the file and the field at fault (``field ''`` for a missing or unparsable file).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MarkerConfigError(p, "", f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError:
        raise MarkerConfigError(p, "", "not a text (UTF-8) file") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MarkerConfigError(p, "", f"not valid TOML: {exc}") from exc
    return markers_from_dict(doc, source=str(p))


def markers_to_dict(config: MarkerConfig) -> dict[str, Any]:
    """The TOML document of a configuration (the tables :func:`markers_from_dict` reads).

    Colour thresholds are written from the :class:`~calibration.colours.ColourClass` fields
    ``hue_deg``, ``hue_tol_deg``, ``sat_min`` and ``val_min`` (and ``sat_max``, ``val_max`` when
    they bound anything).
    """
    colours: dict[str, dict[str, Any]] = {}
    for cname, cls in config.colours.items():
        entry: dict[str, Any] = {
            "hue": float(cls.hue_deg),
            "hue_tolerance": float(cls.hue_tol_deg),
            "saturation_min": float(cls.sat_min),
            "value_min": float(cls.val_min),
        }
        if cls.sat_max != 1.0:
            entry["saturation_max"] = float(cls.sat_max)
        if cls.val_max != 1.0:
            entry["value_max"] = float(cls.val_max)
        entry["paint"] = list(config.paint[cname])
        colours[cname] = entry
    robots = [{"id": s.robot_id, "name": s.name, "body": s.body, "heading": s.heading} for s in config.robots]
    return {"markers": {name: getattr(config, name) for name in GEOMETRY_FIELDS}, "colours": colours, "robots": robots}


def default_markers_dict(n_robots: int) -> dict[str, Any]:
    """The TOML document of :func:`~vision.markers.default_markers` (what ``markers-7.toml`` holds)."""
    return markers_to_dict(default_markers(n_robots))


def markers_to_toml(config: MarkerConfig) -> str:
    """The TOML text of a configuration (the format :func:`load_markers` reads)."""
    doc = markers_to_dict(config)
    lines = ["# flocklab marker configuration: see docs/markers.md for the convention and format.", "", "[markers]"]
    for name, value in doc["markers"].items():
        lines.append(f"{name} = {value!r}")
    for cname, entry in doc["colours"].items():
        lines += ["", f"[colours.{cname}]"]
        for key, value in entry.items():
            if key == "paint":
                b, g, r = value
                lines.append(f"paint = [{b}, {g}, {r}]  # B, G, R")
            else:
                lines.append(f"{key} = {value!r}")
    for robot in doc["robots"]:
        lines += ["", "[[robots]]", f"id = {robot['id']}", f"name = {_toml_str(robot['name'])}"]
        lines += [f"body = {_toml_str(robot['body'])}", f"heading = {_toml_str(robot['heading'])}"]
    return "\n".join(lines) + "\n"


def _toml_str(text: str) -> str:
    """A TOML basic string (JSON's escapes are valid TOML for these names)."""
    return json.dumps(text)
