"""A synthetic two-camera rig over the table, for tests, the demo and ``flocklab render``.

World frame: metres, the table's centre at the origin, its long side along ``X``, floor ``Z = 0``,
``Z`` up. Two cameras hang side by side along ``X`` at the same height, each looking straight down
at the centre of its half of the table; their views overlap over a band ``overlap`` metres wide
around ``X = 0``, where a robot is seen by both.

Two presets: :func:`synthetic_rig`'s defaults, the reference set-up of ``docs/markers.md``
(1024x768 cameras over a 1.6 m x 1.0 m table, about 0.78 px/mm), and :func:`wide_rig`, a rig a lab
is more likely to have (1280x720 cameras with f = 900 px over a 2 m x 1.5 m arena, about 0.45 px/mm
on the marker plane, stronger barrel distortion).
"""

from __future__ import annotations

import numpy as np

from calibration.camera import CameraModel, look_at
from vision.errors import VisionError

#: Distortion of the default rig (OpenCV order k1 k2 p1 p2 k3): a webcam's mild barrel distortion,
#: about 13 px at the image corners.
DEFAULT_DISTORTION: tuple[float, ...] = (-0.12, 0.03, 4e-4, -3e-4, 0.0)

#: Distortion of the wide rig: a wider lens's barrel distortion (k1 = -0.15).
WIDE_DISTORTION: tuple[float, ...] = (-0.15, 0.03, 4e-4, -3e-4, 0.0)

#: The wide rig's arena, ``(length along X, width along Y)`` metres, and its cameras' focal length
#: (pixels) and image size.
WIDE_TABLE_M: tuple[float, float] = (2.0, 1.5)
WIDE_FOCAL_PX: float = 900.0
WIDE_IMAGE_SIZE: tuple[int, int] = (1280, 720)

#: Offset of the principal point from the image centre, pixels: real lenses are never centred.
PRINCIPAL_OFFSET_PX: tuple[float, float] = (3.7, -2.9)


def synthetic_rig(
    table: tuple[float, float] = (1.6, 1.0),
    height: float = 2.0,
    overlap: float = 0.3,
    image_size: tuple[int, int] = (1024, 768),
    distortion: tuple[float, ...] | np.ndarray = DEFAULT_DISTORTION,
    *,
    margin: float = 0.05,
    names: tuple[str, str] = ("cam0", "cam1"),
    focal_px: float | None = None,
) -> tuple[CameraModel, CameraModel]:
    """Two overhead cameras side by side whose views overlap over the middle of the table.

    Camera ``names[0]`` covers ``X`` in ``[-table[0]/2 - margin, overlap/2]``, camera ``names[1]``
    the mirror image, both ``Y`` in ``[-table[1]/2 - margin, table[1]/2 + margin]`` (on the floor,
    ignoring distortion, which only widens the view). The focal length is the largest that covers
    that; the image's long side lies along whichever world axis gives the finer resolution (for the
    default table, along ``Y``: image ``u`` runs along world ``-Y``, image up is world ``+X``;
    about 0.78 px per mm on the marker plane).

    Parameters
    ----------
    table:
        ``(length along X, width along Y)`` of the table, metres.
    height:
        Height of both optical centres above the floor, metres.
    overlap:
        Width of the band around ``X = 0`` that both cameras see, metres.
    image_size:
        ``(width, height)`` in pixels.
    distortion:
        OpenCV distortion coefficients of both cameras.
    margin:
        Floor seen beyond the table's edges, metres.
    names:
        The cameras' names.
    focal_px:
        The cameras' focal length (pixels); None takes the largest that covers the view. A given
        focal length must cover it in one of the two orientations (the finer-resolution one when
        both do; an error names the shortfall otherwise).

    Returns
    -------
    The two :class:`~calibration.camera.CameraModel` (``X < 0`` side first).
    """
    length, width = (float(table[0]), float(table[1]))
    if not (length > 0 and width > 0):
        raise VisionError(f"synthetic_rig: table must be two positive lengths, got {table!r}")
    if not height > 0.2:
        raise VisionError(f"synthetic_rig: height must exceed 0.2 m, got {height!r}")
    if not 0 <= overlap < length:
        raise VisionError(f"synthetic_rig: overlap must be in [0, {length}) m, got {overlap!r}")
    w_px, h_px = (int(image_size[0]), int(image_size[1]))
    x_lo, x_hi = -length / 2 - margin, overlap / 2
    half_x = (x_hi - x_lo) / 2
    half_y = width / 2 + margin
    # Focal length (px) if the image's u axis runs along world X (landscape) or along Y (portrait).
    half_u, half_v = (w_px - 1) / 2, (h_px - 1) / 2
    f_landscape = min(half_u / half_x, half_v / half_y) * height
    f_portrait = min(half_v / half_x, half_u / half_y) * height
    if focal_px is None:
        portrait = f_portrait > f_landscape
        f = max(f_portrait, f_landscape)
    else:
        f = float(focal_px)
        if not (np.isfinite(f) and f > 0):
            raise VisionError(f"synthetic_rig: focal_px must be positive, got {focal_px!r}")
        if f > max(f_portrait, f_landscape):
            raise VisionError(
                f"synthetic_rig: focal_px {f:.0f} px is too long to cover the view from {height} m "
                f"(at most {max(f_portrait, f_landscape):.0f} px)"
            )
        portrait = f <= f_portrait
    up = (1.0, 0.0, 0.0) if portrait else (0.0, 1.0, 0.0)
    K = np.array(
        [
            [f, 0.0, half_u + PRINCIPAL_OFFSET_PX[0]],
            [0.0, f, half_v + PRINCIPAL_OFFSET_PX[1]],
            [0.0, 0.0, 1.0],
        ]
    )
    dist = np.asarray(distortion, dtype=np.float64)
    centre_x = (x_lo + x_hi) / 2
    cams = []
    for name, cx in zip(names, (centre_x, -centre_x), strict=True):
        cams.append(
            look_at(K, dist, (w_px, h_px), eye=(cx, 0.0, height), target=(cx, 0.0, 0.0), up=up, name=name)
        )
    return cams[0], cams[1]


def wide_rig(*, height: float = 2.0, overlap: float = 0.3, names: tuple[str, str] = ("cam0", "cam1")) -> tuple[CameraModel, CameraModel]:
    """The wide rig: two 1280x720 cameras, f = 900 px, ``height`` m up, over a 2 m x 1.5 m arena.

    About 0.45 px/mm on the marker plane at 2 m (a 30 mm body disc is 14 px wide, the 5 mm gap
    between a marker's discs 2 px), barrel distortion ``WIDE_DISTORTION``; each camera's image
    ``u`` runs along world ``-Y``, so the two views overlap by well over ``overlap``.

    >>> from vision.rig import wide_rig
    >>> cams = wide_rig()
    >>> [c.image_size for c in cams]
    [(1280, 720), (1280, 720)]
    """
    return synthetic_rig(
        WIDE_TABLE_M, height, overlap, WIDE_IMAGE_SIZE, WIDE_DISTORTION, names=names, focal_px=WIDE_FOCAL_PX
    )
