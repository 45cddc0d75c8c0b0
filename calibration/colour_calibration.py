"""Colour calibration: each marker colour's thresholds from the pixels of declared regions.

The operator declares which regions of a frame show which colour
(:mod:`calibration.colour_regions`: discs around robots at known places, or clicked), and each
colour's thresholds (:class:`~calibration.colours.ColourClass`) are derived from its pixel
statistics: the median hue on the circle, the spread of hue as quantiles around it, and lower
quantiles of saturation and value, each widened by a margin. Then every pair of colours is
checked: the **hue margin** (the hue distance between the two centres minus both tolerances,
degrees; negative when the ranges overlap) and the **confusion** (the fraction of one colour's
pixels the other class accepts). A pair whose margin is below a threshold, or whose confusion is
above one, gets a warning: those two colours are too close for this lighting.

The frame is white-balanced first (:func:`calibration.white_balance.frame_gains`), as the
tracker does with every frame, so the classes describe the colours the detector will see.

The robot's top around each region is checked too (``docs/tracking.md``, "What a robot's top
must be"): the top is the tracker's neutral reference and must not itself be marker coloured. A
region whose surrounding ring (from its edge out to half its radius further, at least 3 px) is
mostly saturated gets a warning naming the image, the colour and the region: cover that top with a
neutral card.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.colour_regions import BoxRegion, CircleRegion, Region, format_region
from calibration.colours import ColourClass, hsv_float, hue_difference
from calibration.errors import CalibrationError
from calibration.white_balance import apply_gains, frame_gains

#: A top pixel counts as marker coloured at this chroma (max - min of BGR over 255) and HSV
#: saturation; a top with more than ``_TOP_COLOURED_FRACTION`` of such pixels around a disc
#: breaks the convention.
_TOP_CHROMA = 0.15
_TOP_SAT = 0.3
_TOP_COLOURED_FRACTION = 0.25
#: Pixels of the disc's own hue around a region are its rim unless they fill this much of the ring.
_TOP_OWN_FRACTION = 0.6


@dataclass(frozen=True)
class ColourCalibration:
    """The result of :func:`calibrate_colours`.

    Attributes
    ----------
    classes:
        The derived colour classes, by name, in the order given.
    margins:
        For each unordered pair ``(a, b)`` (in the order given), the hue margin in degrees: hue
        distance between the centres minus both tolerances (negative: the ranges overlap).
    confusion:
        For each ordered pair ``(a, b)``, the fraction of ``a``'s pixels that ``b``'s class accepts.
    pixels:
        Number of pixels each colour's statistics used (after dropping edge pixels).
    warnings:
        One line per problem for the operator: pairs too close for the lighting, colours with
        few or barely saturated pixels.
    """

    classes: dict[str, ColourClass]
    margins: dict[tuple[str, str], float]
    confusion: dict[tuple[str, str], float]
    pixels: dict[str, int]
    warnings: tuple[str, ...] = field(default=())

    @property
    def min_margin(self) -> float:
        """The smallest pair margin, degrees (``inf`` with fewer than two colours)."""
        return min(self.margins.values(), default=math.inf)

    def summary(self) -> dict[str, object]:
        """A JSON-ready summary (the CLI's ``--json``): per colour its thresholds (hue degrees,
        saturation and value 0-1) and pixel count, the pair margins keyed ``"a/b"`` (degrees),
        the smallest margin (``None`` with fewer than two colours) and the warnings."""
        return {
            "colours": {
                n: {"hue": c.hue_deg, "hue_tolerance": c.hue_tol_deg, "saturation_min": c.sat_min,
                    "value_min": c.val_min, "pixels": self.pixels[n]}
                for n, c in self.classes.items()
            },
            "margins": {f"{a}/{b}": m for (a, b), m in self.margins.items()},
            "min_margin": None if not self.margins else self.min_margin,
            "warnings": list(self.warnings),
        }


def _circular_median(hue_deg: np.ndarray) -> float:
    """Median hue on the circle: median of the hues unwrapped around their circular mean."""
    rad = np.deg2rad(hue_deg)
    centre = math.degrees(math.atan2(float(np.mean(np.sin(rad))), float(np.mean(np.cos(rad)))))
    return (centre + float(np.median(hue_difference(hue_deg, centre)))) % 360.0


def _colour_pixels(
    planes: tuple[np.ndarray, np.ndarray, np.ndarray], name: str, regions: Sequence[Region]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hue (deg), saturation and value of one colour's region pixels, background and rims dropped.

    Dropped: pixels less than half as saturated as the region's 90th saturation percentile
    (background caught by a loose region, anti-aliased rims), then those less than half as
    bright as the median of the rest (shadowed rims).
    """
    hue_img, sat_img, val_img = planes
    shape = hue_img.shape
    if not regions:
        raise CalibrationError(f"regions.{name}: no regions given")
    mask = np.zeros(shape, dtype=bool)
    for i, region in enumerate(regions):
        if not isinstance(region, (CircleRegion, BoxRegion)):
            raise CalibrationError(f"regions.{name}[{i}]: expected a CircleRegion or BoxRegion, got {region!r}")
        one = region.mask(shape)
        if not one.any():
            raise CalibrationError(f"regions.{name}[{i}]: {region} has no pixels inside the {shape[1]}x{shape[0]} image")
        mask |= one
    hue, sat, val = hue_img[mask], sat_img[mask], val_img[mask]
    saturated = sat >= 0.5 * np.quantile(sat, 0.9)
    keep = saturated & (val >= 0.5 * np.median(val[saturated]))
    return hue[keep], sat[keep], val[keep]


def _ring(region: Region, shape: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` bool: the ring around a region, from its edge out to half its size further (>= 3 px)."""
    if isinstance(region, CircleRegion):
        grow = max(0.5 * region.radius, 3.0)
        return CircleRegion(region.cx, region.cy, region.radius + grow).mask(shape) & ~CircleRegion(
            region.cx, region.cy, region.radius + 1.0
        ).mask(shape)
    grow_px = max(int(np.ceil(0.25 * min(region.w, region.h))), 3)
    outer = BoxRegion(region.x - grow_px, region.y - grow_px, region.w + 2 * grow_px, region.h + 2 * grow_px)
    inner = BoxRegion(region.x - 1, region.y - 1, region.w + 2, region.h + 2)
    return outer.mask(shape) & ~inner.mask(shape)


def top_warnings(
    planes: tuple[np.ndarray, np.ndarray, np.ndarray],
    regions: Mapping[str, Sequence[Region]],
    classes: Mapping[str, ColourClass],
    image_name: str,
) -> list[str]:
    """Warnings for the regions whose surrounding robot top is marker coloured (saturated).

    ``planes`` are the white-balanced frame's hue (degrees), saturation and value (0-1). A ring
    pixel counts as coloured when its chroma (saturation times value) reaches 0.15 and its
    saturation 0.3. Pixels of the region's own hue (within its class's tolerance: the disc's rim
    reaching past a tight region) are the disc unless they fill most of the ring. A region whose
    ring holds more than a quarter of other coloured pixels breaks the convention that the discs
    lie on a neutral top.
    """
    hue_img, sat_img, val_img = planes
    out = []
    for name, regs in regions.items():
        for region in regs:
            ring = _ring(region, hue_img.shape)
            if not ring.any():
                continue
            hue, sat, val = hue_img[ring], sat_img[ring], val_img[ring]
            coloured = (sat * val >= _TOP_CHROMA) & (sat >= _TOP_SAT)
            own = name in classes and np.abs(hue_difference(hue, classes[name].hue_deg)) <= classes[name].hue_tol_deg
            if float(np.mean(coloured & own)) <= _TOP_OWN_FRACTION:
                coloured &= ~own
            share = float(np.mean(coloured))
            if share > _TOP_COLOURED_FRACTION:
                top_hue = _circular_median(hue[coloured])
                out.append(
                    f"{image_name}: the robot top around the {name} disc ({format_region(region)}) is not "
                    f"neutral: {share:.0%} of it is saturated (hue {top_hue:.0f} deg, saturation "
                    f"{float(np.median(sat[coloured])):.2f}), like a marker colour; the discs must lie on an "
                    "unsaturated top (white, grey or black): cover that top with a neutral card"
                )
    return out


def calibrate_colours(
    image_bgr: np.ndarray,
    regions: Mapping[str, Sequence[Region]],
    *,
    hue_quantile: float = 0.01,
    hue_margin_deg: float = 4.0,
    sv_quantile: float = 0.01,
    sv_margin: float = 0.08,
    min_sat: float = 0.15,
    min_margin_deg: float = 10.0,
    max_confusion: float = 0.01,
    min_pixels: int = 20,
    image_name: str = "image",
) -> ColourCalibration:
    """Derive each marker colour's thresholds from declared regions of a frame.

    For each colour, the pixels of its regions give its thresholds, once background and rim
    pixels are dropped (those less than half as saturated as the region's 90th saturation
    percentile, or less than half as bright as the median of the rest), so a region may be loose
    as long as the colour fills more than about a fifth of it. The remaining pixels give: the
    centre hue (the median on the circle); the tolerance (the larger distance from the centre
    of the ``hue_quantile`` and ``1 - hue_quantile`` hue quantiles, plus ``hue_margin_deg``);
    and ``sat_min`` / ``val_min`` (the ``sv_quantile`` quantile minus ``sv_margin``, with
    ``sat_min`` at least ``min_sat`` so grey never passes).

    Thresholds only cover the lighting the regions saw: place the robots (or pick regions)
    across the whole table, in its darkest and brightest parts, with the camera's exposure and
    white balance locked as they will be during runs.

    Parameters
    ----------
    image_bgr:
        ``(height, width, 3)`` 8-bit BGR frame, as the camera gives it.
    regions:
        For each colour name, the regions (:class:`CircleRegion`, :class:`BoxRegion`, pixels)
        that show that colour, e.g. discs around robots placed at known positions.
    hue_quantile, hue_margin_deg, sv_quantile, sv_margin, min_sat:
        How the thresholds are widened from the statistics (see above; degrees, 0-1).
    min_margin_deg:
        Pairs with a hue margin below this (degrees) are warned about: a white-balance drift
        of 10 % moves hues by up to ~18 deg.
    max_confusion:
        Pairs where one class accepts more than this fraction of the other's pixels are warned
        about.
    min_pixels:
        Fewest pixels a colour needs after dropping edge pixels.
    image_name:
        The image's name (its file) in the warnings about robot tops.

    Raises
    ------
    CalibrationError
        A bad image, an empty ``regions``, a region outside the image, or a colour with fewer
        than ``min_pixels`` usable pixels (naming the colour).
    """
    image = np.asarray(image_bgr)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise CalibrationError(f"image_bgr: must be an 8-bit BGR image (H, W, 3), got {image.dtype} {image.shape}")
    if not regions:
        raise CalibrationError("regions: give at least one colour's regions")
    for option, value in (("hue_quantile", hue_quantile), ("sv_quantile", sv_quantile)):
        if not 0.0 <= value < 0.5:
            raise CalibrationError(f"{option}: must be in [0, 0.5), got {value!r}")
    for option, value in (("sv_margin", sv_margin), ("min_sat", min_sat), ("max_confusion", max_confusion)):
        if not 0.0 <= value <= 1.0:
            raise CalibrationError(f"{option}: must be in [0, 1], got {value!r}")
    if not 0.0 <= hue_margin_deg < 90.0:
        raise CalibrationError(f"hue_margin_deg: must be in [0, 90) degrees, got {hue_margin_deg!r}")
    image = apply_gains(image, frame_gains(image))
    hsv = cv2.cvtColor(image.astype(np.float32) / np.float32(255.0), cv2.COLOR_BGR2HSV)
    planes = hsv_float(hsv)
    classes: dict[str, ColourClass] = {}
    samples: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    warnings: list[str] = []
    for name, regs in regions.items():
        hue, sat, val = _colour_pixels(planes, name, regs)
        if hue.size < min_pixels:
            raise CalibrationError(f"regions.{name}: only {hue.size} usable pixels (need {min_pixels})")
        centre = _circular_median(hue)
        lo_q, hi_q = np.quantile(hue_difference(hue, centre), [hue_quantile, 1.0 - hue_quantile])
        sat_q = float(np.quantile(sat, sv_quantile))
        val_q = float(np.quantile(val, sv_quantile))
        if sat_q < min_sat:
            warnings.append(
                f"colour {name}: barely saturated (saturation {sat_q:.2f} at the {sv_quantile:.0%} quantile): "
                "it will be hard to tell from the floor"
            )
        classes[name] = ColourClass(
            name=name,
            hue_deg=centre,
            hue_tol_deg=min(max(abs(float(lo_q)), abs(float(hi_q))) + hue_margin_deg, 180.0),
            sat_min=min(max(sat_q - sv_margin, min_sat), 1.0),
            val_min=min(max(val_q - sv_margin, 0.0), 1.0),
        )
        samples[name] = (hue, sat, val)
    margins: dict[tuple[str, str], float] = {}
    confusion: dict[tuple[str, str], float] = {}
    for a, b in itertools.combinations(classes, 2):
        margins[(a, b)] = classes[a].hue_margin(classes[b])
    for a, b in itertools.permutations(classes, 2):
        confusion[(a, b)] = float(np.mean(classes[b].contains_hsv(*samples[a])))
    for (a, b), margin in margins.items():
        worst = max(confusion[(a, b)], confusion[(b, a)])
        if margin < min_margin_deg or worst > max_confusion:
            warnings.append(
                f"colours {a} and {b} are too close for this lighting: hue margin {margin:.1f} deg "
                f"(want at least {min_margin_deg:g}), {confusion[(a, b)]:.1%} of {a} pixels pass as {b}, "
                f"{confusion[(b, a)]:.1%} of {b} pixels pass as {a}"
            )
    warnings += top_warnings(planes, regions, classes, image_name)
    return ColourCalibration(
        classes=classes,
        margins=margins,
        confusion=confusion,
        pixels={name: int(s[0].size) for name, s in samples.items()},
        warnings=tuple(warnings),
    )
