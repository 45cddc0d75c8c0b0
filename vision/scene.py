"""The scene: the state of the arena at one instant, as the renderer draws it and a recorder logs it.

One small frozen dataclass of arrays, owned here (the renderer is its main consumer): the robots'
ids (their marker identities), their poses, the obstacles with their clearance radii, the arena's
bounds, and the renderer's extras (distractors on the table, occluders between cameras and table).
The simulator and the emulator produce plain arrays; the composition root (:mod:`flocklab`)
builds a :class:`Scene` from them. :meth:`Scene.to_dict` is its plain-data form (lists and floats,
JSON-ready) and :meth:`Scene.from_dict` reads it back exactly.

Frames and units (``docs/frames-and-units.md``): world frame, right-handed, metres, the floor is
``Z = 0`` with ``Z`` up, the table's centre is the origin and its long side runs along ``X``;
headings are radians counter-clockwise from world ``+X``; times are seconds on the run clock.

>>> from vision.scene import Scene
>>> s = Scene(t=0.5, ids=[1, 2], xy=[[0.0, 0.1], [0.3, -0.2]], theta=[0.0, 1.5],
...           obstacles=[[0.5, 0.0, 0.12]], bounds=(-0.8, -0.5, 0.8, 0.5))
>>> s.n_robots, s.obstacles.shape
(2, (1, 3))
>>> Scene.from_dict(s.to_dict()) == s
True
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from vision.errors import VisionError


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _checked_xy(xy: Sequence[float], what: str) -> tuple[float, float]:
    if len(xy) != 2 or not all(math.isfinite(float(c)) for c in xy):
        raise VisionError(f"{what}: xy must be two finite metres, got {xy!r}")
    return (float(xy[0]), float(xy[1]))


def _checked_colour(colour: tuple[int, int, int] | tuple[float, float, float], what: str) -> tuple[int, int, int]:
    if len(colour) != 3 or not all(0 <= c <= 255 for c in colour):
        raise VisionError(f"{what}: colour_bgr must be three values 0..255, got {colour!r}")
    return (int(round(colour[0])), int(round(colour[1])), int(round(colour[2])))


@dataclass(frozen=True)
class Distractor:
    """A non-robot object on the table: a vertical cylinder (a red cup, a pen holder, a sheet).

    Attributes
    ----------
    kind:
        A label for displays and truth (``"cup"``).
    xy:
        ``(2,)`` centre on the floor, world frame, metres.
    radius_m:
        Cylinder radius, metres.
    height_m:
        Cylinder height above the floor, metres (0 for a flat sheet lying on the table).
    colour_bgr:
        BGR colour 0..255 of its top and (darkened) side.
    """

    kind: str
    xy: tuple[float, float]
    radius_m: float
    height_m: float
    colour_bgr: tuple[int, int, int]

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and math.isfinite(self.radius_m)):
            raise VisionError(f"distractor {self.kind!r}: radius_m must be positive, got {self.radius_m}")
        if not (self.height_m >= 0 and math.isfinite(self.height_m)):
            raise VisionError(f"distractor {self.kind!r}: height_m must be >= 0, got {self.height_m}")
        object.__setattr__(self, "xy", _checked_xy(self.xy, f"distractor {self.kind!r}"))
        object.__setattr__(self, "radius_m", float(self.radius_m))
        object.__setattr__(self, "height_m", float(self.height_m))
        object.__setattr__(self, "colour_bgr", _checked_colour(self.colour_bgr, f"distractor {self.kind!r}"))

    def to_dict(self) -> dict[str, Any]:
        """Plain data (str, floats, lists), the inverse of :meth:`from_dict`."""
        return {"kind": self.kind, "xy": list(self.xy), "radius_m": self.radius_m, "height_m": self.height_m,
                "colour_bgr": list(self.colour_bgr)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Distractor:
        """Rebuild from :meth:`to_dict`'s output."""
        return cls(str(d["kind"]), tuple(d["xy"]), float(d["radius_m"]), float(d["height_m"]), tuple(d["colour_bgr"]))


@dataclass(frozen=True)
class Occluder:
    """Something between a camera and the table: an arm, a hand, a cable. A flat horizontal disc.

    Attributes
    ----------
    xy:
        ``(2,)`` centre of the disc, world frame, metres.
    radius_m:
        Disc radius, metres.
    height_m:
        Height of the disc above the floor, metres (above the markers to hide them).
    colour_bgr:
        BGR colour 0..255 (default: a grey-beige sleeve, too pale to pass for a marker colour).
    cameras:
        Names of the cameras that see it (an arm reaching in under one camera); ``None`` for every
        camera (then it hides what lies behind it along each camera's own rays).
    """

    xy: tuple[float, float]
    radius_m: float
    height_m: float
    colour_bgr: tuple[int, int, int] = (112, 120, 134)
    cameras: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and math.isfinite(self.radius_m)):
            raise VisionError(f"occluder: radius_m must be positive, got {self.radius_m}")
        if not (self.height_m >= 0 and math.isfinite(self.height_m)):
            raise VisionError(f"occluder: height_m must be >= 0, got {self.height_m}")
        object.__setattr__(self, "xy", _checked_xy(self.xy, "occluder"))
        object.__setattr__(self, "radius_m", float(self.radius_m))
        object.__setattr__(self, "height_m", float(self.height_m))
        object.__setattr__(self, "colour_bgr", _checked_colour(self.colour_bgr, "occluder"))
        if self.cameras is not None:
            object.__setattr__(self, "cameras", tuple(str(c) for c in self.cameras))

    def to_dict(self) -> dict[str, Any]:
        """Plain data (floats, lists, ``None``), the inverse of :meth:`from_dict`."""
        return {"xy": list(self.xy), "radius_m": self.radius_m, "height_m": self.height_m,
                "colour_bgr": list(self.colour_bgr), "cameras": None if self.cameras is None else list(self.cameras)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Occluder:
        """Rebuild from :meth:`to_dict`'s output."""
        cams = d.get("cameras")
        return cls(tuple(d["xy"]), float(d["radius_m"]), float(d["height_m"]), tuple(d["colour_bgr"]),
                   None if cams is None else tuple(cams))

    def seen_by(self, camera: str) -> bool:
        """Whether the camera named ``camera`` sees this occluder."""
        return self.cameras is None or camera in self.cameras


@dataclass(frozen=True, eq=False)
class Scene:
    """The state of the arena at one instant.

    Attributes
    ----------
    t:
        Time, seconds on the run clock.
    ids:
        ``(N,)`` int64 robot ids, non-negative and distinct: the ids of the marker configuration,
        so a robot's id is its marker assignment (its colour pair).
    xy:
        ``(N, 2)`` robot positions (their axis on the floor), world frame, metres.
    theta:
        ``(N,)`` headings, radians counter-clockwise from world ``+X`` (stored as given).
    obstacles:
        ``(M, 3)`` obstacles as rows ``(x, y, clearance radius)``, metres: the disc the robots must
        keep out of. ``(0, 3)`` when there are none.
    bounds:
        The arena ``(x0, y0, x1, y1)``, metres, ``x0 < x1`` and ``y0 < y1``; ``None`` when unbounded.
    distractors:
        Non-robot objects on the table (the renderer draws them).
    occluders:
        Objects between cameras and table (the renderer draws them).

    Arrays are read-only copies. Two scenes are equal when every field is exactly equal.
    """

    t: float
    ids: np.ndarray
    xy: np.ndarray
    theta: np.ndarray
    obstacles: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    bounds: tuple[float, float, float, float] | None = None
    distractors: tuple[Distractor, ...] = ()
    occluders: tuple[Occluder, ...] = ()

    def __post_init__(self) -> None:
        try:
            ids = np.array(self.ids, dtype=np.int64).reshape(-1)
            xy = np.array(self.xy, dtype=np.float64).reshape(-1, 2)
            theta = np.array(self.theta, dtype=np.float64).reshape(-1)
            obstacles = np.array(self.obstacles, dtype=np.float64).reshape(-1, 3)
        except (TypeError, ValueError) as exc:
            raise VisionError(f"scene: ids (N,), xy (N, 2), theta (N,) and obstacles (M, 3) expected: {exc}") from exc
        if not (ids.shape[0] == xy.shape[0] == theta.shape[0]):
            raise VisionError(f"scene: ids {ids.shape}, xy {xy.shape} and theta {theta.shape} disagree")
        if np.unique(ids).size != ids.size:
            raise VisionError(f"scene: repeated robot ids {ids.tolist()}")
        if np.any(ids < 0):
            raise VisionError(f"scene: robot ids must be non-negative (marker ids), got {ids.tolist()}")
        if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(theta)) and math.isfinite(self.t)):
            raise VisionError("scene: positions, headings and time must be finite")
        if not np.all(np.isfinite(obstacles)) or np.any(obstacles[:, 2] <= 0):
            raise VisionError(f"scene: obstacles must be finite (x, y, radius) rows with radius > 0, got {obstacles.tolist()}")
        bounds = self.bounds
        if bounds is not None:
            if len(bounds) != 4 or not all(math.isfinite(float(b)) for b in bounds):
                raise VisionError(f"scene: bounds must be four finite metres (x0, y0, x1, y1), got {bounds!r}")
            bounds = (float(bounds[0]), float(bounds[1]), float(bounds[2]), float(bounds[3]))
            if not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
                raise VisionError(f"scene: bounds (x0, y0, x1, y1) need x0 < x1 and y0 < y1, got {bounds}")
        object.__setattr__(self, "t", float(self.t))
        object.__setattr__(self, "ids", _readonly(ids))
        object.__setattr__(self, "xy", _readonly(xy))
        object.__setattr__(self, "theta", _readonly(theta))
        object.__setattr__(self, "obstacles", _readonly(obstacles))
        object.__setattr__(self, "bounds", bounds)
        object.__setattr__(self, "distractors", tuple(self.distractors))
        object.__setattr__(self, "occluders", tuple(self.occluders))

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return int(self.ids.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scene):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            same = np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
            if not same:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # arrays inside: equal scenes need not hash alike

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists, floats, ints, ``None``; JSON-ready), the exact inverse of :meth:`from_dict`."""
        return {
            "t": self.t,
            "ids": self.ids.tolist(),
            "xy": self.xy.tolist(),
            "theta": self.theta.tolist(),
            "obstacles": self.obstacles.tolist(),
            "bounds": None if self.bounds is None else list(self.bounds),
            "distractors": [d.to_dict() for d in self.distractors],
            "occluders": [o.to_dict() for o in self.occluders],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scene:
        """Rebuild a scene from :meth:`to_dict`'s output; :class:`VisionError` names a missing key."""
        missing = [k for k in ("t", "ids", "xy", "theta") if k not in d]
        if missing:
            raise VisionError(f"scene: plain data lacks {', '.join(missing)}")
        bounds = d.get("bounds")
        return cls(
            t=float(d["t"]),
            ids=np.array(d["ids"], dtype=np.int64),
            xy=np.array(d["xy"], dtype=np.float64).reshape(-1, 2),
            theta=np.array(d["theta"], dtype=np.float64),
            obstacles=np.array(d.get("obstacles", []), dtype=np.float64).reshape(-1, 3),
            bounds=None if bounds is None else tuple(bounds),
            distractors=tuple(Distractor.from_dict(x) for x in d.get("distractors", ())),
            occluders=tuple(Occluder.from_dict(x) for x in d.get("occluders", ())),
        )
