"""What the synthetic cameras look at, and what they are known to have seen.

Frames and units: the world frame is right-handed, metres, the floor is ``Z = 0`` with ``Z`` up;
the table's centre is the origin and its long side runs along ``X``. Headings are radians,
counter-clockwise from world ``+X``. Pixels follow OpenCV's convention: ``(u, v)``, ``u`` right,
``v`` down, the centre of the top-left pixel at ``(0, 0)``. Times are seconds on the run clock.

Everything here is plain data (numpy arrays in frozen dataclasses), so a recorder can log it and a
dataset (``flocklab render``) can store it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vision.errors import VisionError


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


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
        object.__setattr__(self, "xy", (float(self.xy[0]), float(self.xy[1])))
        object.__setattr__(self, "colour_bgr", _checked_colour(self.colour_bgr, f"distractor {self.kind!r}"))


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
        object.__setattr__(self, "xy", (float(self.xy[0]), float(self.xy[1])))
        object.__setattr__(self, "colour_bgr", _checked_colour(self.colour_bgr, "occluder"))
        if self.cameras is not None:
            object.__setattr__(self, "cameras", tuple(str(c) for c in self.cameras))

    def seen_by(self, camera: str) -> bool:
        """Whether the camera named ``camera`` sees this occluder."""
        return self.cameras is None or camera in self.cameras


@dataclass(frozen=True)
class WorldState:
    """The state of the table at one instant.

    Attributes
    ----------
    t:
        Time, seconds on the run clock.
    ids:
        ``(N,)`` int64 robot ids (as in the marker configuration).
    xy:
        ``(N, 2)`` robot positions (their axis on the floor), world frame, metres.
    theta:
        ``(N,)`` headings, radians counter-clockwise from world ``+X``.
    distractors:
        Non-robot objects on the table.
    occluders:
        Objects between cameras and table.
    """

    t: float
    ids: np.ndarray
    xy: np.ndarray
    theta: np.ndarray
    distractors: tuple[Distractor, ...] = ()
    occluders: tuple[Occluder, ...] = ()

    def __post_init__(self) -> None:
        ids = np.array(self.ids, dtype=np.int64).reshape(-1)
        xy = np.array(self.xy, dtype=np.float64).reshape(-1, 2)
        theta = np.array(self.theta, dtype=np.float64).reshape(-1)
        if not (ids.shape[0] == xy.shape[0] == theta.shape[0]):
            raise VisionError(f"world state: ids {ids.shape}, xy {xy.shape} and theta {theta.shape} disagree")
        if np.unique(ids).size != ids.size:
            raise VisionError(f"world state: repeated robot ids {ids.tolist()}")
        if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(theta)) and math.isfinite(self.t)):
            raise VisionError("world state: positions, headings and time must be finite")
        object.__setattr__(self, "t", float(self.t))
        object.__setattr__(self, "ids", _readonly(ids))
        object.__setattr__(self, "xy", _readonly(xy))
        object.__setattr__(self, "theta", _readonly(theta))
        object.__setattr__(self, "distractors", tuple(self.distractors))
        object.__setattr__(self, "occluders", tuple(self.occluders))

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class FrameTruth:
    """What one camera truly saw of a :class:`WorldState`: the answer key of a rendered frame.

    Rows follow the world state's robots.

    Attributes
    ----------
    camera:
        The camera's name.
    t:
        Time of the world state, seconds (the frame's mid-exposure timestamp).
    ids:
        ``(N,)`` robot ids.
    xy:
        ``(N, 2)`` true robot positions, world frame, metres.
    theta:
        ``(N,)`` true headings, radians.
    body_px, heading_px:
        ``(N, 2)`` pixels of the two disc centres, projected at the marker height through the
        camera's projection and distortion (NaN when behind the camera).
    visible:
        ``(N,)`` bool: both discs lie wholly inside the image and no occluder or taller object hides
        any part of them from this camera.
    """

    camera: str
    t: float
    ids: np.ndarray
    xy: np.ndarray
    theta: np.ndarray
    body_px: np.ndarray
    heading_px: np.ndarray
    visible: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        n = np.asarray(self.ids).shape[0]
        for name, dtype, shape in (
            ("ids", np.int64, (n,)),
            ("xy", np.float64, (n, 2)),
            ("theta", np.float64, (n,)),
            ("body_px", np.float64, (n, 2)),
            ("heading_px", np.float64, (n, 2)),
            ("visible", np.bool_, (n,)),
        ):
            a = np.array(getattr(self, name), dtype=dtype).reshape(shape)
            object.__setattr__(self, name, _readonly(a))
        object.__setattr__(self, "t", float(self.t))

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary (lists of floats), the inverse of :meth:`from_dict`."""
        return {
            "camera": self.camera,
            "t": self.t,
            "ids": self.ids.tolist(),
            "xy": self.xy.tolist(),
            "theta": self.theta.tolist(),
            "body_px": self.body_px.tolist(),
            "heading_px": self.heading_px.tolist(),
            "visible": self.visible.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> FrameTruth:
        """Rebuild from :meth:`to_dict`'s output (JSON ``null`` reads back as NaN)."""

        def arr(key: str) -> np.ndarray:
            value = d[key]
            a = np.array(value, dtype=np.float64) if key != "visible" else np.array(value, dtype=bool)
            return a

        ids = np.array(d["ids"], dtype=np.int64)
        n = ids.shape[0]
        return cls(
            camera=str(d["camera"]),
            t=float(d["t"]),  # type: ignore[arg-type]
            ids=ids,
            xy=arr("xy").reshape(n, 2),
            theta=arr("theta").reshape(n),
            body_px=arr("body_px").reshape(n, 2),
            heading_px=arr("heading_px").reshape(n, 2),
            visible=arr("visible").reshape(n),
        )
