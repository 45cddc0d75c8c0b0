"""The marker convention: how a robot shows the cameras who it is and where it points.

Convention
----------
Every robot wears, on the plane ``Z = height_m`` (the top of the robot, metres above the floor):

* a matte **body disc** of diameter ``body_diameter_m``, its id colour, centred on the robot's
  axis, so the disc's centre on the marker plane is the robot's position ``(x, y)``;
* a second, **smaller heading disc** of diameter ``heading_diameter_m`` and another colour, whose
  centre lies ``heading_offset_m`` ahead of the body disc's centre along the robot's ``x`` axis,
  so the direction body centre -> heading centre is the robot's heading ``theta`` (radians,
  counter-clockwise from world ``+X``).

A robot's identity is the ordered colour pair ``(body, heading)``. With ``K`` well-separated hues
there are ``K * (K - 1)`` pairs: 6 hues 60 degrees apart give 30 identities. The two discs of a
pair are told apart by their size (the heading disc is the smaller one), so ``(red, blue)`` and
``(blue, red)`` are two different robots. The discs never touch (a gap of ``gap_m``), and the heading
disc lies wholly on the robot (``heading_offset_m + heading_diameter_m / 2 <= robot_diameter_m /
2``). Use matte paper or paint: specular highlights wash a disc out to white.

Sizes for the reference set-up (1024x768 cameras 2 m above a 1.6 x 1.0 m table, the rig of
:func:`vision.rig.synthetic_rig`: about 0.78 px per mm on the marker plane): body disc 30 mm
(about 23 px), heading disc 14 mm (about 11 px), centres 27 mm apart (about 21 px; a 0.1 px
centroid error then costs ``sqrt(2) * 0.1 / 21`` rad = 0.39 degrees of heading), a 5 mm gap
(about 4 px) between them.

Colours
-------
Each colour has detection thresholds (:class:`calibration.colours.ColourClass`, read with
:func:`calibration.colours.parse_colour_table`) and a **paint**: the BGR colour, 0..255, that the
disc has under neutral white light. The paint is what the synthetic renderer draws and what viewers
display; the detector never uses it. A colour table without ``paint`` gets one derived from its
hue (HSV saturation 0.75, value 0.8).

Files
-----
The marker configuration file (TOML) is read and written by :mod:`vision.marker_files`;
``docs/markers.md`` describes the convention and the file format field by field.

>>> from vision.markers import default_markers
>>> m = default_markers(7)
>>> m.ids.tolist(), m.spec(1).body, m.spec(1).heading
([1, 2, 3, 4, 5, 6, 7], 'red', 'yellow')
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration.colours import ColourClass, parse_colour_table
from vision.errors import MarkerConfigError

#: Name used in error messages for configurations built in code.
DEFAULT_SOURCE = "<default markers>"

#: The six hues (degrees, 0..360) of the default colour set, 60 degrees apart.
DEFAULT_HUES: dict[str, float] = {
    "red": 0.0,
    "yellow": 60.0,
    "green": 120.0,
    "cyan": 180.0,
    "blue": 240.0,
    "magenta": 300.0,
}

#: Default detection thresholds of every default colour (the ``[colours.<name>]`` keys).
DEFAULT_THRESHOLDS: dict[str, float] = {"hue_tolerance": 25.0, "saturation_min": 0.35, "value_min": 0.25}

#: Default geometry (metres); see the module docstring for the pixel figures.
DEFAULT_GEOMETRY: dict[str, float] = {
    "body_diameter_m": 0.030,
    "heading_diameter_m": 0.014,
    "heading_offset_m": 0.027,
    "height_m": 0.031,
    "robot_diameter_m": 0.070,
    "robot_height_m": 0.030,
}

#: The geometry fields of a configuration (the ``[markers]`` keys), in file order.
GEOMETRY_FIELDS: tuple[str, ...] = tuple(DEFAULT_GEOMETRY)


def paint_from_hue(hue_deg: float, saturation: float = 0.75, value: float = 0.8) -> tuple[int, int, int]:
    """A BGR paint (0..255) for a hue in degrees (0..360), at HSV saturation and value 0..1."""
    r, g, b = colorsys.hsv_to_rgb((hue_deg % 360.0) / 360.0, saturation, value)
    return (round(b * 255), round(g * 255), round(r * 255))


@dataclass(frozen=True)
class MarkerSpec:
    """One robot's identity: its id, a display name and its ordered colour pair.

    Attributes
    ----------
    robot_id:
        The robot's id (a non-negative integer, unique in a configuration).
    name:
        A label for displays and messages.
    body:
        Colour name of the body disc (on the robot's axis).
    heading:
        Colour name of the smaller heading disc (ahead of the body disc).
    """

    robot_id: int
    name: str
    body: str
    heading: str


@dataclass(frozen=True)
class MarkerConfig:
    """The markers of a fleet: colours, disc geometry and the robots' colour pairs.

    Built and validated by :func:`vision.marker_files.load_markers` or :func:`default_markers`;
    constructing one directly validates it too, naming ``source`` in errors.

    Attributes
    ----------
    colours:
        Detection classes by colour name.
    paint:
        BGR paint (0..255 each) by colour name: the disc colour under neutral white light.
    body_diameter_m, heading_diameter_m:
        Disc diameters, metres.
    heading_offset_m:
        Distance between the two disc centres on the marker plane, metres.
    height_m:
        Height of the marker plane above the floor, metres (>= ``robot_height_m``).
    robot_diameter_m, robot_height_m:
        The robot's cylinder (Khepera II: 70 mm wide, 30 mm tall), metres.
    robots:
        One :class:`MarkerSpec` per robot.
    source:
        The file the configuration came from, for messages.
    """

    colours: Mapping[str, ColourClass]
    paint: Mapping[str, tuple[int, int, int]]
    body_diameter_m: float
    heading_diameter_m: float
    heading_offset_m: float
    height_m: float
    robots: tuple[MarkerSpec, ...]
    robot_diameter_m: float = 0.070
    robot_height_m: float = 0.030
    source: str = field(default=DEFAULT_SOURCE, compare=False)

    def __post_init__(self) -> None:
        src = self.source
        for name in GEOMETRY_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise MarkerConfigError(src, f"markers.{name}", f"must be a finite number of metres, got {value!r}")
            if value <= 0:
                raise MarkerConfigError(src, f"markers.{name}", f"must be positive, got {value}")
            object.__setattr__(self, name, float(value))
        if self.heading_diameter_m >= self.body_diameter_m:
            raise MarkerConfigError(
                src,
                "markers.heading_diameter_m",
                f"the heading disc ({self.heading_diameter_m} m) must be smaller than the body disc "
                f"({self.body_diameter_m} m): size tells the two discs of a pair apart",
            )
        if self.gap_m <= 0:
            raise MarkerConfigError(
                src,
                "markers.heading_offset_m",
                f"the discs overlap: centres {self.heading_offset_m} m apart but radii add up to "
                f"{(self.body_diameter_m + self.heading_diameter_m) / 2} m",
            )
        robot_r = self.robot_diameter_m / 2
        if self.heading_offset_m + self.heading_diameter_m / 2 > robot_r + 1e-12:
            raise MarkerConfigError(
                src,
                "markers.heading_offset_m",
                f"the heading disc reaches {self.heading_offset_m + self.heading_diameter_m / 2} m from "
                f"the axis, beyond the robot's radius {robot_r} m",
            )
        if self.body_diameter_m > self.robot_diameter_m:
            raise MarkerConfigError(src, "markers.body_diameter_m", "the body disc is wider than the robot")
        if self.height_m < self.robot_height_m:
            raise MarkerConfigError(
                src,
                "markers.height_m",
                f"the marker plane ({self.height_m} m) is below the robot's top ({self.robot_height_m} m)",
            )
        colours = dict(self.colours)
        paint: dict[str, tuple[int, int, int]] = {}
        for cname in colours:
            value = self.paint.get(cname)
            if value is None:
                raise MarkerConfigError(src, f"colours.{cname}.paint", "missing")
            paint[cname] = checked_paint(value, src, f"colours.{cname}.paint")
        names = list(colours)
        for i, first in enumerate(names):
            for second in names[i + 1 :]:
                a, b = colours[first], colours[second]
                if a.overlaps(b):
                    raise MarkerConfigError(
                        src,
                        f"colours.{second}",
                        f"overlaps colour {first!r}: hues {a.hue_deg:g} +- {a.hue_tol_deg:g} and "
                        f"{b.hue_deg:g} +- {b.hue_tol_deg:g} degrees share {-a.hue_margin(b):g} degrees "
                        f"(and their saturation and value ranges meet), so the tracker could not tell "
                        f"{first!r} from {second!r}",
                    )
        object.__setattr__(self, "colours", colours)
        object.__setattr__(self, "paint", paint)
        robots = tuple(self.robots)
        if not robots:
            raise MarkerConfigError(src, "robots", "no robots configured")
        seen_ids: dict[int, int] = {}
        seen_names: dict[str, int] = {}
        seen_pairs: dict[tuple[str, str], int] = {}
        for i, spec in enumerate(robots):
            where = f"robots[{i}]"
            if not isinstance(spec.robot_id, int) or isinstance(spec.robot_id, bool) or spec.robot_id < 0:
                raise MarkerConfigError(src, f"{where}.id", f"must be a non-negative integer, got {spec.robot_id!r}")
            if spec.robot_id in seen_ids:
                first = seen_ids[spec.robot_id]
                raise MarkerConfigError(src, f"{where}.id", f"id {spec.robot_id} already used by robots[{first}]")
            if spec.name in seen_names:
                first = seen_names[spec.name]
                raise MarkerConfigError(src, f"{where}.name", f"name {spec.name!r} already used by robots[{first}]")
            for part in ("body", "heading"):
                cname = getattr(spec, part)
                if cname not in colours:
                    raise MarkerConfigError(
                        src, f"{where}.{part}", f"colour {cname!r} is not defined (defined: {', '.join(colours)})"
                    )
            if spec.body == spec.heading:
                raise MarkerConfigError(src, f"{where}.heading", f"must differ from the body colour {spec.body!r}")
            pair = (spec.body, spec.heading)
            if pair in seen_pairs:
                raise MarkerConfigError(
                    src, f"{where}.heading", f"colour pair {pair} already used by robots[{seen_pairs[pair]}]"
                )
            seen_ids[spec.robot_id] = i
            seen_names[spec.name] = i
            seen_pairs[pair] = i
        object.__setattr__(self, "robots", robots)

    # ------------------------------------------------------------------ derived figures

    @property
    def gap_m(self) -> float:
        """Clear distance between the two discs' edges on the marker plane, metres."""
        return self.heading_offset_m - (self.body_diameter_m + self.heading_diameter_m) / 2

    @property
    def ids(self) -> np.ndarray:
        """``(N,)`` int64 robot ids in configuration order."""
        return np.array([spec.robot_id for spec in self.robots], dtype=np.int64)

    @property
    def colour_names(self) -> tuple[str, ...]:
        """Colour names in definition order."""
        return tuple(self.colours)

    def spec(self, robot_id: int) -> MarkerSpec:
        """The :class:`MarkerSpec` of ``robot_id``; :class:`KeyError` when there is none."""
        for spec in self.robots:
            if spec.robot_id == robot_id:
                return spec
        raise KeyError(robot_id)

    def pairs(self) -> dict[tuple[str, str], int]:
        """Robot id by ordered colour pair ``(body, heading)``."""
        return {(spec.body, spec.heading): spec.robot_id for spec in self.robots}

    def paint_array(self, robot_ids: np.ndarray, part: str) -> np.ndarray:
        """``(N, 3)`` float BGR paints of the ``part`` (``"body"`` or ``"heading"``) disc of each robot.

        Raises :class:`KeyError` for an id that is not configured.
        """
        by_id = {spec.robot_id: spec for spec in self.robots}
        rows = [self.paint[getattr(by_id[int(i)], part)] for i in np.asarray(robot_ids).ravel()]
        return np.array(rows, dtype=np.float64).reshape(-1, 3)


def checked_paint(value: Any, src: str, where: str) -> tuple[int, int, int]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise MarkerConfigError(src, where, f"must be three integers [b, g, r], got {value!r}")
    out = []
    for v in value:
        if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 255:
            raise MarkerConfigError(src, where, f"must be three integers 0..255 [b, g, r], got {value!r}")
        out.append(v)
    return (out[0], out[1], out[2])


def default_pairs(n_robots: int, colours: tuple[str, ...]) -> list[tuple[str, str]]:
    """The first ``n_robots`` ordered pairs of ``colours``, best separated first.

    Pairs are taken by hue step: first every colour with its neighbour ``(c[i], c[i+1])``, then
    with the colour two steps on, and so on, so small fleets use every body colour once before any
    repeats.
    """
    k = len(colours)
    pairs = [(colours[i], colours[(i + step) % k]) for step in range(1, k) for i in range(k)]
    if n_robots > len(pairs):
        raise MarkerConfigError(
            DEFAULT_SOURCE, "robots", f"{k} colours give {len(pairs)} identities, {n_robots} robots asked for"
        )
    return pairs[:n_robots]


def default_markers(n_robots: int) -> MarkerConfig:
    """The default marker set for ``n_robots`` robots (1..30), ids ``1..n_robots``, names ``k<id>``.

    Six hues 60 degrees apart (red, yellow, green, cyan, blue, magenta) with the thresholds of
    :data:`DEFAULT_THRESHOLDS` and paints from :func:`paint_from_hue`, the geometry of
    :data:`DEFAULT_GEOMETRY` and the pairs of :func:`default_pairs`. ``flocklab/configs/markers-7.toml``
    and ``markers-30.toml`` hold it as files.
    """
    if not isinstance(n_robots, int) or isinstance(n_robots, bool) or n_robots < 1:
        raise MarkerConfigError(DEFAULT_SOURCE, "robots", f"need at least one robot, got {n_robots!r}")
    thresholds = {name: {"hue": hue, **DEFAULT_THRESHOLDS} for name, hue in DEFAULT_HUES.items()}
    colours = parse_colour_table(thresholds, source=DEFAULT_SOURCE)
    paint = {name: paint_from_hue(hue) for name, hue in DEFAULT_HUES.items()}
    pairs = default_pairs(n_robots, tuple(DEFAULT_HUES))
    robots = tuple(MarkerSpec(i + 1, f"k{i + 1}", body, heading) for i, (body, heading) in enumerate(pairs))
    return MarkerConfig(colours=colours, paint=paint, robots=robots, source=DEFAULT_SOURCE, **DEFAULT_GEOMETRY)
