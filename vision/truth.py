"""The answer key of a rendered frame: what one camera truly saw of a scene's robots.

Frames and units: world frame in metres and radians (``docs/frames-and-units.md``); pixels in
OpenCV's convention, ``(u, v)`` with ``u`` right and ``v`` down, the centre of the top-left pixel at
``(0, 0)`` (``docs/calibration-files.md``); times in seconds. A dataset stores it per frame
(``docs/datasets.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class FrameTruth:
    """What one camera truly saw of a :class:`~vision.scene.Scene`: the answer key of a rendered frame.

    Rows follow the scene's robots.

    Attributes
    ----------
    camera:
        The camera's name.
    t:
        Time of the scene, seconds (the frame's mid-exposure timestamp).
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
