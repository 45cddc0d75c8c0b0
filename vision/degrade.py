"""What a real camera does to the ideal image: optics, lighting, sensor, compression.

:class:`Degradations` is the frozen configuration; :func:`degrade` applies it to an exact render:
the lens blurs it (Gaussian, plus a symmetric linear motion blur whose centroid is that of
mid-exposure), the scene illumination (a lighting gradient across the table and a global exposure
change), the lens's vignetting and the white balance scale it, the sensor adds noise and quantises
to 8 bits (optionally through a Bayer colour mosaic, demosaiced again), and the camera's encoder subsamples chroma (4:2:0) or compresses (JPEG; OpenCV's
encoder subsamples chroma 4:2:0 by itself).

Units: blur and motion lengths in pixels, noise in digital numbers (DN, 0..255), gains and
fractions dimensionless, angles in radians (the gradient's direction in the world frame, the
motion blur's in the image, from ``+u`` towards ``+v``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vision.errors import VisionError


@dataclass(frozen=True)
class Degradations:
    """Image degradations, all off by default (:meth:`none`); :meth:`realistic` is a lab webcam.

    Attributes
    ----------
    blur_sigma_px:
        Gaussian optical blur, sigma in pixels (0: none).
    motion_blur_px:
        Length of a linear, symmetric motion blur, pixels (0: none).
    motion_blur_angle_rad:
        Its direction in the image, radians from ``+u`` towards ``+v``.
    noise_sigma:
        Gaussian sensor noise, DN (0..255 scale).
    exposure:
        Global brightness gain (a lighting change: 0.6 is a lamp switched off).
    gradient:
        Illumination change across the table along ``gradient_angle_rad``: 0.2 means the light
        goes from 10 % below to 10 % above its mean between the table's edges.
    gradient_angle_rad:
        Direction of increasing light, radians counter-clockwise from world ``+X``.
    vignetting:
        Fraction of light lost at the image corners (quadratic in the distance from the centre).
    white_balance:
        Per-channel gains ``(b, g, r)`` of a drifting white balance.
    jpeg_quality:
        JPEG quality 1..100 of a compressing camera (``None``: no JPEG).
    chroma_420:
        Subsample chroma 4:2:0 without JPEG (a YUV camera format).
    bayer:
        Sample the image through an RGGB colour filter mosaic and demosaic it again (OpenCV's
        bilinear demosaicing), as a single-sensor camera does: colour fringes along every edge.
    """

    blur_sigma_px: float = 0.0
    motion_blur_px: float = 0.0
    motion_blur_angle_rad: float = 0.0
    noise_sigma: float = 0.0
    exposure: float = 1.0
    gradient: float = 0.0
    gradient_angle_rad: float = 0.0
    vignetting: float = 0.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    jpeg_quality: int | None = None
    chroma_420: bool = False
    bayer: bool = False

    def __post_init__(self) -> None:
        for name in ("blur_sigma_px", "motion_blur_px", "noise_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise VisionError(f"degradations: {name} must be >= 0, got {value!r}")
        if not (math.isfinite(self.exposure) and self.exposure > 0):
            raise VisionError(f"degradations: exposure must be > 0, got {self.exposure!r}")
        if not (math.isfinite(self.gradient) and 0 <= self.gradient < 2):
            raise VisionError(f"degradations: gradient must be in [0, 2), got {self.gradient!r}")
        if not (math.isfinite(self.vignetting) and 0 <= self.vignetting < 1):
            raise VisionError(f"degradations: vignetting must be in [0, 1), got {self.vignetting!r}")
        wb = tuple(float(g) for g in self.white_balance)
        if len(wb) != 3 or not all(math.isfinite(g) and g > 0 for g in wb):
            raise VisionError(
                f"degradations: white_balance must be three positive gains (b, g, r), got {self.white_balance!r}"
            )
        object.__setattr__(self, "white_balance", wb)
        if self.jpeg_quality is not None and not (isinstance(self.jpeg_quality, int) and 1 <= self.jpeg_quality <= 100):
            raise VisionError(
                f"degradations: jpeg_quality must be an integer 1..100 or None, got {self.jpeg_quality!r}"
            )

    @classmethod
    def none(cls) -> Degradations:
        """The exact render: no blur, noise, lighting change or compression."""
        return cls()

    @classmethod
    def realistic(cls) -> Degradations:
        """A lab webcam: 0.8 px blur, 2.5 DN noise, 20 % lighting gradient, 20 % vignetting,
        a 3 % white-balance drift and JPEG at quality 90 (with its 4:2:0 chroma)."""
        return cls(
            blur_sigma_px=0.8,
            noise_sigma=2.5,
            gradient=0.2,
            gradient_angle_rad=0.5,
            vignetting=0.2,
            white_balance=(1.03, 1.0, 0.97),
            jpeg_quality=90,
        )

    @classmethod
    def hard(cls) -> Degradations:
        """A cheap webcam, badly set up: 1.5 px blur, 5 DN noise, JPEG at quality 75, a 10 %
        white-balance tint (blue up, red down), 20 % lighting gradient and 20 % vignetting."""
        return cls(
            blur_sigma_px=1.5,
            noise_sigma=5.0,
            gradient=0.2,
            gradient_angle_rad=0.5,
            vignetting=0.2,
            white_balance=(1.1, 1.0, 0.9),
            jpeg_quality=75,
        )

    @classmethod
    def harsh(cls) -> Degradations:
        """A poor camera in a poor room, for robustness checks: 4 DN noise, 1 px blur, 3 px motion
        blur, 30 % gradient, 30 % vignetting, an 8 % white-balance drift, a Bayer sensor and JPEG
        at quality 75."""
        return cls(
            blur_sigma_px=1.0,
            motion_blur_px=3.0,
            motion_blur_angle_rad=0.3,
            noise_sigma=4.0,
            gradient=0.3,
            gradient_angle_rad=-1.0,
            vignetting=0.3,
            white_balance=(1.08, 1.0, 0.92),
            jpeg_quality=75,
            bayer=True,
        )

    @property
    def is_none(self) -> bool:
        """True when nothing would change the exact render."""
        return self == Degradations()

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary (the inverse of ``Degradations(**d)`` after list -> tuple)."""
        return {
            "blur_sigma_px": self.blur_sigma_px,
            "motion_blur_px": self.motion_blur_px,
            "motion_blur_angle_rad": self.motion_blur_angle_rad,
            "noise_sigma": self.noise_sigma,
            "exposure": self.exposure,
            "gradient": self.gradient,
            "gradient_angle_rad": self.gradient_angle_rad,
            "vignetting": self.vignetting,
            "white_balance": list(self.white_balance),
            "jpeg_quality": self.jpeg_quality,
            "chroma_420": self.chroma_420,
            "bayer": self.bayer,
        }

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> Degradations:
        """Rebuild from :meth:`to_dict`'s output."""
        values = dict(d)
        if "white_balance" in values:
            values["white_balance"] = tuple(values["white_balance"])  # type: ignore[arg-type]
        return cls(**values)  # type: ignore[arg-type]


def motion_kernel(length_px: float, angle_rad: float) -> np.ndarray:
    """A normalised, symmetric linear blur kernel of ``length_px`` pixels (odd square, float32).

    The kernel is a line segment centred on the kernel's centre, drawn with sub-pixel weights, so
    blurring moves no centroid.
    """
    half = length_px / 2
    size = 2 * int(math.ceil(half)) + 1
    c = size // 2
    n = max(8, int(math.ceil(length_px * 8)))
    t = (np.arange(n) + 0.5) / n - 0.5
    xs = c + t * length_px * math.cos(angle_rad)
    ys = c + t * length_px * math.sin(angle_rad)
    kernel = np.zeros((size, size), dtype=np.float64)
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (np.clip(y0 + dy, 0, size - 1), np.clip(x0 + dx, 0, size - 1)), w)
    kernel /= kernel.sum()
    return kernel.astype(np.float32)


def illumination_gain(
    floor_xy: np.ndarray, image_size: tuple[int, int], deg: Degradations, table: tuple[float, float]
) -> np.ndarray:
    """``(H, W, 3)`` float32 gain of lighting gradient, exposure, vignetting and white balance.

    Parameters
    ----------
    floor_xy:
        ``(H, W, 2)`` world ``(X, Y)`` (metres) of each pixel's ray on the floor: the lighting
        gradient is a property of the room, the same for every camera.
    image_size:
        ``(width, height)``.
    deg:
        The degradations.
    table:
        ``(length, width)`` of the table, metres: the gradient's span.
    """
    width, height = image_size
    d = np.array([math.cos(deg.gradient_angle_rad), math.sin(deg.gradient_angle_rad)])
    span = abs(d[0]) * table[0] + abs(d[1]) * table[1]
    along = np.clip((floor_xy @ d) / span, -1.0, 1.0)
    gain = deg.exposure * (1.0 + deg.gradient * along)
    if deg.vignetting > 0:
        vv, uu = np.mgrid[0:height, 0:width]
        half_w, half_h = (width - 1) / 2, (height - 1) / 2
        r2 = ((uu - half_w) ** 2 + (vv - half_h) ** 2) / (half_w**2 + half_h**2)
        gain = gain * (1.0 - deg.vignetting * r2)
    out = gain[..., None] * np.array(deg.white_balance)[None, None, :]
    return out.astype(np.float32)


def bayer_demosaic(image: np.ndarray) -> np.ndarray:
    """Sample a BGR image through an RGGB mosaic (R at even rows and columns) and demosaic it."""
    raw = np.empty(image.shape[:2], np.uint8)
    raw[0::2, 0::2] = image[0::2, 0::2, 2]
    raw[0::2, 1::2] = image[0::2, 1::2, 1]
    raw[1::2, 0::2] = image[1::2, 0::2, 1]
    raw[1::2, 1::2] = image[1::2, 1::2, 0]
    # OpenCV names the pattern by the second row's second and third pixels: RGGB is "BayerBG".
    return cv2.cvtColor(raw, cv2.COLOR_BayerBG2BGR)


def chroma_subsample_420(image: np.ndarray) -> np.ndarray:
    """Average chroma over 2x2 blocks, keeping luma (YCrCb), as a 4:2:0 camera format does."""
    ycc = cv2.cvtColor(image, cv2.COLOR_BGR2YCrCb)
    h, w = ycc.shape[:2]
    small = cv2.resize(ycc[..., 1:], ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
    ycc[..., 1:] = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.cvtColor(ycc, cv2.COLOR_YCrCb2BGR)


def degrade(
    exact: np.ndarray,
    gain: np.ndarray | None,
    deg: Degradations,
    noise: np.ndarray | None,
) -> np.ndarray:
    """Turn an exact render into a camera image.

    Parameters
    ----------
    exact:
        ``(H, W, 3)`` uint8 BGR exact render (not modified).
    gain:
        :func:`illumination_gain` for this camera and ``deg`` (``None``: unity gain).
    deg:
        The degradations.
    noise:
        ``(H, W, 3)`` float32 standard normal noise (``None`` when ``deg.noise_sigma`` is 0).

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR image.

    Notes
    -----
    The blurs run on the 8-bit exact render (OpenCV's fixed-point path, several times faster than
    on floats); the render's own rounding (0.29 DN RMS) is far below the sensor noise. Illumination
    and vignetting are smooth, so applying them after the blur instead of before changes nothing
    measurable.
    """
    img = exact
    if deg.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), deg.blur_sigma_px, borderType=cv2.BORDER_REPLICATE)
    if deg.motion_blur_px > 0:
        kernel = motion_kernel(deg.motion_blur_px, deg.motion_blur_angle_rad)
        img = cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    if gain is not None or deg.noise_sigma > 0:
        f = cv2.multiply(img, gain, dtype=cv2.CV_32F) if gain is not None else img.astype(np.float32)
        if deg.noise_sigma > 0:
            if noise is None:
                raise VisionError("degrade: noise_sigma > 0 needs a noise field")
            cv2.scaleAdd(noise, float(deg.noise_sigma), f, dst=f)
        cv2.max(f, 0.0, dst=f)
        img = cv2.convertScaleAbs(f)  # rounds and saturates at 255 (f >= 0, so abs is a no-op)
    elif img is exact:
        img = exact.copy()
    if deg.bayer:
        img = bayer_demosaic(img)
    if deg.chroma_420:
        img = chroma_subsample_420(img)
    if deg.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, deg.jpeg_quality])
        if not ok:
            raise VisionError("degrade: JPEG encoding failed")
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return img
