"""One image from one camera, with the time it was taken.

Pixel convention (as everywhere in :mod:`vision`): OpenCV's, ``(u, v)`` with ``u`` to the right and
``v`` down, the centre of the top-left pixel at ``(0, 0)``; images are ``(height, width, 3)``
uint8 BGR arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vision.errors import VisionError
from vision.truth import FrameTruth


@dataclass(frozen=True)
class Frame:
    """An image from a camera.

    Attributes
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR pixels.
    timestamp:
        Seconds on the run clock at mid-exposure (the instant the image's positions belong to).
    camera:
        The camera's name (``"cam0"``), as in its calibration.
    index:
        The frame's number in its source, from 0.
    truth:
        For rendered frames (synthetic or replayed datasets), what the camera truly saw; ``None``
        for real cameras.
    delivered:
        Seconds on the run clock when the image had arrived in this process (a camera's transfer
        done, a shared buffer written); ``None``: when the source's ``read()`` returned it.
    """

    image: np.ndarray
    timestamp: float
    camera: str
    index: int
    truth: FrameTruth | None = None
    delivered: float | None = None

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            shape = getattr(img, "shape", None)
            dtype = getattr(img, "dtype", None)
            raise VisionError(
                f"frame {self.index} of {self.camera!r}: image must be (H, W, 3) uint8 BGR, got {shape} {dtype}"
            )
        if not math.isfinite(self.timestamp):
            raise VisionError(f"frame {self.index} of {self.camera!r}: timestamp must be finite")
        object.__setattr__(self, "timestamp", float(self.timestamp))
        object.__setattr__(self, "index", int(self.index))

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels, the order calibrations use."""
        return (int(self.image.shape[1]), int(self.image.shape[0]))
