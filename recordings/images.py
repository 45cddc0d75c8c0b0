"""Camera frames in the run log: JPEG bytes in Foxglove's ``CompressedImage`` (JSON, data base64).

>>> import numpy as np
>>> from recordings.images import compressed_image, decode_image, encode_jpeg
>>> bgr = np.zeros((48, 64, 3), np.uint8); bgr[:, 32:] = (0, 0, 255)
>>> msg = compressed_image(encode_jpeg(bgr), stamp=1.25, frame_id="cam0")
>>> msg["timestamp"], msg["format"], decode_image(msg).shape
({'sec': 1, 'nsec': 250000000}, 'jpeg', (48, 64, 3))
"""

from __future__ import annotations

import base64
import math
from typing import Any

import cv2
import numpy as np

from recordings.errors import PayloadError

#: JPEG quality of recorded frames (OpenCV's 0..100).
DEFAULT_JPEG_QUALITY = 90


def encode_jpeg(bgr: np.ndarray, quality: int = DEFAULT_JPEG_QUALITY) -> bytes:
    """JPEG bytes of an ``(H, W, 3)`` uint8 BGR image."""
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise PayloadError(f"cannot encode a {getattr(bgr, 'shape', None)} image as JPEG")
    return buf.tobytes()


def compressed_image(jpeg: bytes, *, stamp: float, frame_id: str) -> dict[str, Any]:
    """A ``foxglove.CompressedImage`` payload: ``stamp`` is the frame's time (s, run clock)."""
    if not (math.isfinite(stamp) and stamp >= 0):
        raise PayloadError(f"frame of {frame_id!r}: stamp must be a finite time >= 0 s, got {stamp!r}")
    ns = int(round(stamp * 1e9))
    return {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "frame_id": frame_id,
        "data": base64.b64encode(jpeg).decode("ascii"),
        "format": "jpeg",
    }


def stamp_of(payload: dict[str, Any]) -> float:
    """The frame time (s) of a ``CompressedImage`` payload."""
    ts = payload["timestamp"]
    return int(ts["sec"]) + int(ts["nsec"]) * 1e-9


def decode_image(payload: dict[str, Any]) -> np.ndarray:
    """The ``(H, W, 3)`` uint8 BGR image of a ``CompressedImage`` payload."""
    try:
        raw = np.frombuffer(base64.b64decode(payload["data"], validate=True), dtype=np.uint8)
    except (KeyError, ValueError) as exc:
        raise PayloadError(f"image of {payload.get('frame_id')!r}: bad data ({exc})") from None
    image = cv2.imdecode(raw, cv2.IMREAD_COLOR)
    if image is None:
        raise PayloadError(f"image of {payload.get('frame_id')!r}: not a decodable {payload.get('format')} image")
    return image
