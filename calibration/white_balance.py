"""White balance: the per-channel gains that make a frame's neutral surfaces grey again.

A camera's white balance drifts (a lamp warms up, daylight comes in, the automatic white balance
of a webcam wanders): all colours of the frame are scaled per channel, a neutral surface takes a
tint, and hues move (10 % more blue and 10 % less red turn a magenta 15 degrees towards blue).
The marker detector undoes that before it looks at colours, with gains estimated from the frame
itself: the pixels that look the most neutral (the least saturated fraction of the well exposed
ones) are, in a lab, the floor, the table and the robots' tops, and their median colour is taken
as grey. The estimate is iterated, since the least saturated pixels of a tinted frame are only
found once the tint is mostly removed.

Gains are ``(b, g, r)`` factors, normalised to a mean of 1 (a white balance, not an exposure
change). Images are 8-bit BGR.

>>> import numpy as np
>>> from calibration.white_balance import apply_gains, neutral_gains
>>> grey = np.full((40, 40, 3), 120, np.uint8)
>>> tinted = apply_gains(grey, np.array([1.1, 1.0, 0.9]))
>>> tinted[0, 0].tolist()
[132, 120, 108]
>>> gains = neutral_gains(tinted)
>>> np.round(gains, 3).tolist()
[0.903, 0.993, 1.104]
>>> apply_gains(tinted, gains)[0, 0].tolist()
[119, 119, 119]
"""

from __future__ import annotations

import cv2
import numpy as np

from calibration.errors import CalibrationError

#: Pixels darker than this (DN, brightest channel) or brighter than the clip level are not used.
_DARK_DN = 20.0
_CLIP_DN = 250.0


def neutral_gains(
    image: np.ndarray, *, fraction: float = 0.3, iterations: int = 3, mask: np.ndarray | None = None
) -> np.ndarray:
    """``(3,)`` gains ``(b, g, r)`` (mean 1) that make the most neutral pixels of ``image`` grey.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (a downscaled frame is enough: a few thousand pixels).
    fraction:
        The fraction of the well exposed pixels (brightest channel between 20 and 250 DN) taken
        as neutral at each iteration: the least saturated ones once the current gains are applied.
    iterations:
        Rounds of select-and-estimate.
    mask:
        Optional ``(H, W)`` bool: only these pixels may be taken as neutral (e.g. the robots' tops).

    Returns
    -------
    The gains; ``(1, 1, 1)`` when fewer than 16 pixels are usable.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise CalibrationError(f"white balance: expected an (H, W, 3) uint8 BGR image, got {img.shape} {img.dtype}")
    if not 0 < fraction <= 1:
        raise CalibrationError(f"white balance: fraction must lie in (0, 1], got {fraction!r}")
    px = img.reshape(-1, 3)
    if mask is not None:
        px = px[np.asarray(mask, dtype=bool).reshape(-1)]
    b, g, r = (px[:, i].astype(np.float32) for i in range(3))  # one row per channel: fast reductions
    top = np.maximum(np.maximum(b, g), r)
    usable = (top >= _DARK_DN) & (top <= _CLIP_DN) & (np.minimum(np.minimum(b, g), r) > 0)
    gains = np.ones(3)
    if np.count_nonzero(usable) < 16:
        return gains
    log = np.log(np.stack([b[usable], g[usable], r[usable]]))
    rel_all = log - (log[0] + log[1] + log[2]) / 3  # each pixel's colour, its brightness removed
    k = max(int(fraction * (rel_all.shape[1] - 1)), 0)
    for _ in range(iterations):
        c = rel_all + np.log(gains).astype(np.float32)[:, None]
        spread = np.maximum(np.maximum(c[0], c[1]), c[2]) - np.minimum(np.minimum(c[0], c[1]), c[2])
        keep = spread <= np.partition(spread, k)[k]  # log of max / min: the least saturated pixels
        sel = rel_all[:, keep]
        m = sel.shape[1] // 2
        rel = np.array([np.partition(row, m)[m] for row in sel], dtype=np.float64)  # median colour
        gains = np.exp(-rel)
        gains /= gains.mean()
    return gains


def frame_gains(image: np.ndarray, *, pixels: int = 3600) -> np.ndarray:
    """:func:`neutral_gains` of a whole frame from a regular subsample of about ``pixels`` pixels.

    What the tracker (:mod:`vision.tracker`) and the colour calibration
    (:mod:`calibration.colour_calibration`) both use, so that colours are calibrated in the
    space they are detected in.
    """
    img = np.asarray(image)
    if img.ndim != 3:
        raise CalibrationError(f"white balance: expected an (H, W, 3) uint8 BGR image, got {img.shape} {img.dtype}")
    stride = max(int(np.sqrt(img.shape[0] * img.shape[1] / max(pixels, 1))), 1)
    return neutral_gains(np.ascontiguousarray(img[stride // 2 :: stride, stride // 2 :: stride]))


def gains_lut(gains: np.ndarray) -> np.ndarray:
    """``(1, 256, 3)`` uint8 lookup table that applies ``(b, g, r)`` gains with :func:`cv2.LUT`."""
    g = np.asarray(gains, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(g) & (g > 0)):
        raise CalibrationError(f"white balance: gains must be three positive numbers, got {gains!r}")
    levels = np.arange(256, dtype=np.float64)[:, None] * g[None, :]
    return np.clip(np.rint(levels), 0, 255).astype(np.uint8).reshape(1, 256, 3)


def apply_gains(image: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``image`` (uint8 BGR) with each channel scaled by its gain, rounded and clipped to 0..255."""
    return cv2.LUT(np.asarray(image), gains_lut(gains))
