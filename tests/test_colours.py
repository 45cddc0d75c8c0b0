"""Colour classes: thresholds on OpenCV HSV images, TOML files, and calibration from synthetic frames."""

from __future__ import annotations

import colorsys
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from calibration.colour_calibration import calibrate_colours
from calibration.colour_regions import BoxRegion, CircleRegion
from calibration.colours import (
    ColourClass,
    format_colours,
    hue_difference,
    load_colours,
    parse_colour_table,
    save_colours,
)
from calibration.errors import CalibrationError, CalibrationFileError

W, H = 640, 480
SIX = {"red": 0.0, "yellow": 60.0, "green": 120.0, "cyan": 180.0, "blue": 240.0, "magenta": 300.0}


def bgr(hue_deg: float, sat: float = 0.8, val: float = 0.85) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb((hue_deg % 360.0) / 360.0, sat, val)
    return (b * 255.0, g * 255.0, r * 255.0)


def render_discs(
    hues: dict[str, float],
    *,
    per_colour: int = 3,
    radius: float = 12.0,
    noise: float = 4.0,
    rng: int = 0,
) -> tuple[np.ndarray, dict[str, list[tuple[float, float]]]]:
    """A grey floor with anti-aliased discs of the given hues, under a lighting gradient, with noise.

    Disc centres are at sub-pixel positions; the truth is recorded as it is drawn.
    """
    gen = np.random.default_rng(rng)
    shift = 4  # cv2.circle's fractional bits: centres and radius in 1/16 px
    img = np.full((H, W, 3), 140.0)
    centres: dict[str, list[tuple[float, float]]] = {}
    for i, (name, hue) in enumerate(hues.items()):
        centres[name] = []
        for k in range(per_colour):
            cx = 60.0 + 95.0 * i + gen.uniform(-5, 5)
            cy = 90.0 + 140.0 * k + gen.uniform(-5, 5)
            cv2.circle(
                img,
                (round(cx * 16), round(cy * 16)),
                round(radius * 16),
                bgr(hue),
                thickness=-1,
                lineType=cv2.LINE_AA,
                shift=shift,
            )
            centres[name].append((cx, cy))
    # Light falls off towards the left and the top (vignetting and a window): 0.6 to 1.0.
    gain = np.linspace(0.6, 1.0, W)[None, :, None] * np.linspace(0.85, 1.0, H)[:, None, None]
    img = img * gain + gen.normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), centres


def disc_regions(centres: dict[str, list[tuple[float, float]]], radius: float) -> dict[str, list[CircleRegion]]:
    return {name: [CircleRegion(cx, cy, radius) for cx, cy in pts] for name, pts in centres.items()}


# ---------------------------------------------------------------------------- classes


def test_contains_wraps_red_around_zero_in_8_bit_and_float_hsv() -> None:
    red = ColourClass("red", hue_deg=0.0, hue_tol_deg=10.0, sat_min=0.4, val_min=0.2)
    # 8-bit: hue 175 = 350 deg and 4 = 8 deg are red; 6 = 12 deg is not; grey and dark are not.
    hsv8 = np.array([[[175, 200, 200], [4, 200, 200], [6, 200, 200], [0, 50, 200], [0, 200, 30]]], np.uint8)
    np.testing.assert_array_equal(red.contains(hsv8), [[True, True, False, False, False]])
    hsvf = np.array([[350.0, 0.8, 0.8], [8.0, 0.8, 0.8], [12.0, 0.8, 0.8], [0.0, 0.2, 0.8], [0.0, 0.8, 0.1]], np.float32)
    np.testing.assert_array_equal(red.contains(hsvf), [True, True, False, False, False])
    # Both scales agree on real converted pixels.
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (50, 50, 3), dtype=np.uint8)
    a = red.contains(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    b = red.contains(cv2.cvtColor(img.astype(np.float32) / np.float32(255), cv2.COLOR_BGR2HSV))
    assert np.mean(a != b) < 0.02  # only pixels within the 8-bit hue step of a boundary differ


@settings(max_examples=80, deadline=None)
@given(
    centre=st.floats(0.0, 359.99),
    tol=st.floats(1.0, 90.0),
    offset=st.floats(-179.0, 179.0),
)
def test_contains_accepts_exactly_the_hues_within_tolerance(centre: float, tol: float, offset: float) -> None:
    cls = ColourClass("c", hue_deg=centre, hue_tol_deg=tol, sat_min=0.3, val_min=0.3)
    assume(abs(abs(offset) - tol) > 1e-6)  # on the boundary, rounding decides
    hue = (centre + offset) % 360.0
    inside = cls.contains(np.array([hue, 0.5, 0.5]))
    assert bool(inside) == (abs(offset) <= tol)


def test_hue_margin_is_distance_minus_both_tolerances() -> None:
    a = ColourClass("a", 350.0, 10.0, 0.3, 0.3)
    b = ColourClass("b", 30.0, 15.0, 0.3, 0.3)
    assert a.hue_margin(b) == pytest.approx(40.0 - 25.0)
    assert b.hue_margin(a) == pytest.approx(15.0)
    np.testing.assert_allclose(hue_difference([350.0, 10.0], [10.0, 350.0]), [-20.0, 20.0])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"name": "bad name"}, "name"),
        ({"hue_tol_deg": 0.0}, "hue_tol_deg"),
        ({"hue_tol_deg": 200.0}, "hue_tol_deg"),
        ({"sat_min": 1.5}, "sat_min"),
        ({"val_min": -0.1}, "val_min"),
        ({"sat_max": 0.2}, "sat_max"),
        ({"hue_deg": float("nan")}, "hue_deg"),
        ({"hue_deg": "red"}, "hue_deg"),
    ],
)
def test_invalid_classes_are_rejected_naming_the_field(kwargs: dict, field: str) -> None:
    args = {"name": "red", "hue_deg": 0.0, "hue_tol_deg": 10.0, "sat_min": 0.4, "val_min": 0.2} | kwargs
    with pytest.raises(CalibrationError, match=rf"^{field}:"):
        ColourClass(**args)


def test_hue_is_reduced_to_the_circle() -> None:
    assert ColourClass("red", -10.0, 10.0, 0.3, 0.3).hue_deg == 350.0
    assert ColourClass("red", 360.0, 10.0, 0.3, 0.3).hue_deg == 0.0


# ---------------------------------------------------------------------------- tables and files


GOOD_TABLE = {
    "red": {"hue": 0, "hue_tolerance": 12.5, "saturation_min": 0.4, "value_min": 0.25},
    "green": {"hue": 120.0, "hue_tolerance": 15, "saturation_min": 0.3, "value_min": 0.2, "value_max": 0.95},
}


def test_parse_colour_table() -> None:
    classes = parse_colour_table(GOOD_TABLE, source="markers.toml")
    assert list(classes) == ["red", "green"]
    assert classes["red"] == ColourClass("red", 0.0, 12.5, 0.4, 0.25)
    assert classes["green"].val_max == 0.95 and classes["green"].sat_max == 1.0


@pytest.mark.parametrize(
    ("entry", "field"),
    [
        ({"hue": 0, "saturation_min": 0.4, "value_min": 0.25}, "colours.red.hue_tolerance"),
        ({"hue": 0, "hue_tol": 10, "hue_tolerance": 10, "saturation_min": 0.4, "value_min": 0.25}, "colours.red.hue_tol"),
        ({"hue": "zero", "hue_tolerance": 10, "saturation_min": 0.4, "value_min": 0.25}, "colours.red.hue"),
        ({"hue": 0, "hue_tolerance": 10, "saturation_min": 1.4, "value_min": 0.25}, "colours.red.saturation_min"),
        ({"hue": 0, "hue_tolerance": 0, "saturation_min": 0.4, "value_min": 0.25}, "colours.red.hue_tolerance"),
        ({"hue": 0, "hue_tolerance": 10, "saturation_min": 0.4, "value_min": True}, "colours.red.value_min"),
        ({"hue": 0, "hue_tolerance": 10, "saturation_min": 0.4, "value_min": 0.5, "value_max": 0.4}, "colours.red.value_max"),
        ("red", "colours.red"),
    ],
)
def test_table_errors_name_the_source_and_field(entry: object, field: str) -> None:
    with pytest.raises(CalibrationFileError) as info:
        parse_colour_table({"red": entry}, source="lab/markers.toml")
    assert info.value.field == field and info.value.path == "lab/markers.toml"
    assert str(info.value).startswith(f"lab/markers.toml: field '{field}': ")


def test_bad_colour_name_in_table() -> None:
    with pytest.raises(CalibrationFileError) as info:
        parse_colour_table({"dark red": GOOD_TABLE["red"]}, source="x.toml")
    assert info.value.field == "colours.dark red"


def test_save_and_load_colours_round_trip_with_margins(tmp_path: Path) -> None:
    classes = parse_colour_table(GOOD_TABLE, source="t")
    classes["blue"] = ColourClass("blue", 241.123456789, 9.87654321, 0.512345, 0.3, sat_max=0.99)
    margins = {("red", "green"): 92.5, ("red", "blue"): 100.0, ("green", "blue"): 96.2}
    path = tmp_path / "colours.toml"
    save_colours(path, classes, margins)
    assert load_colours(path) == classes
    doc = tomllib.loads(path.read_text())
    assert doc["margins"]["red/green"] == 92.5
    assert list(tmp_path.iterdir()) == [path]


def test_save_colours_to_a_missing_directory_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(CalibrationFileError, match="cannot be written"):
        save_colours(tmp_path / "missing" / "colours.toml", parse_colour_table(GOOD_TABLE, source="t"))


def test_format_colours_refuses_a_mismatched_name() -> None:
    with pytest.raises(CalibrationError, match="classes"):
        format_colours({"red": ColourClass("blue", 240.0, 10.0, 0.3, 0.3)})


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ("[colours.red\nhue = 0\n", "", "not TOML"),
        ("[markers]\nheight_m = 0.03\n", "colours", "missing"),
        ("colours = 3\n", "colours", "table"),
        ("[colours.red]\nhue = 0\nhue_tolerance = 10\nsaturation_min = 0.4\n", "colours.red.value_min", "missing"),
    ],
)
def test_load_colours_errors_name_the_file_and_field(tmp_path: Path, text: str, field: str, words: str) -> None:
    path = tmp_path / "colours.toml"
    path.write_text(text)
    with pytest.raises(CalibrationFileError, match=words) as info:
        load_colours(path)
    assert info.value.field == field and info.value.path == str(path)


# ---------------------------------------------------------------------------- regions


# ---------------------------------------------------------------------------- calibration


def test_calibration_recovers_six_colours_under_a_lighting_gradient() -> None:
    img, centres = render_discs(SIX)
    cal = calibrate_colours(img, disc_regions(centres, 10.0))
    assert cal.warnings == ()
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    for name, hue in SIX.items():
        cls = cal.classes[name]
        assert abs(float(hue_difference(cls.hue_deg, hue))) < 1.5, name
        assert 3.0 < cls.hue_tol_deg < 20.0, name
        # The class finds exactly its own discs, each whole, and nothing else.
        mask = cls.contains(hsv).astype(np.uint8)
        n, labels, stats, found = cv2.connectedComponentsWithStats(mask, connectivity=8)
        assert n - 1 == len(centres[name]), name
        truth = np.array(centres[name])
        for c in found[1:]:
            assert np.min(np.hypot(*(truth - c).T)) < 0.5, name
        assert np.all(stats[1:, cv2.CC_STAT_AREA] > 0.9 * np.pi * 12.0**2), name
    for (a, b), margin in cal.margins.items():
        assert margin == pytest.approx(cal.classes[a].hue_margin(cal.classes[b]))
        assert margin > 25.0
    assert len(cal.margins) == 15 and len(cal.confusion) == 30
    assert max(cal.confusion.values()) == 0.0
    assert cal.min_margin == min(cal.margins.values())
    assert all(count > 100 for count in cal.pixels.values())


def test_two_colours_too_close_for_the_lighting_are_warned_about() -> None:
    hues = {"red": 0.0, "orange": 14.0, "blue": 240.0}
    img, centres = render_discs(hues, noise=8.0, rng=3)
    cal = calibrate_colours(img, disc_regions(centres, 10.0), min_margin_deg=10.0)
    assert cal.margins[("red", "orange")] < 10.0
    assert cal.margins[("red", "blue")] > 60.0  # 120 deg apart, minus both tolerances
    assert len(cal.warnings) == 1
    warning = cal.warnings[0]
    assert "red" in warning and "orange" in warning and "blue" not in warning
    assert f"{cal.margins[('red', 'orange')]:.1f} deg" in warning
    # The thresholds are the operator's: lax enough, and the same pair passes.
    lax = calibrate_colours(img, disc_regions(centres, 10.0), min_margin_deg=-90.0, max_confusion=1.0)
    assert lax.warnings == ()


def test_overlapping_colours_report_their_confusion() -> None:
    hues = {"red": 0.0, "scarlet": 6.0}
    img, centres = render_discs(hues, noise=8.0, rng=4)
    cal = calibrate_colours(img, disc_regions(centres, 10.0))
    assert cal.margins[("red", "scarlet")] < 0.0  # the ranges overlap
    assert cal.confusion[("red", "scarlet")] > 0.01 and cal.confusion[("scarlet", "red")] > 0.01
    assert "too close" in cal.warnings[0]


def test_red_straddling_zero_gets_a_narrow_range_around_zero() -> None:
    img, centres = render_discs({"red_lo": 356.0, "red_hi": 4.0}, rng=5)
    merged = {"red": [CircleRegion(cx, cy, 10.0) for pts in centres.values() for cx, cy in pts]}
    cal = calibrate_colours(img, merged)
    red = cal.classes["red"]
    assert abs(float(hue_difference(red.hue_deg, 0.0))) < 1.5
    assert 4.0 < red.hue_tol_deg < 15.0  # not a half circle


def test_loose_regions_and_boxes_drop_background_pixels() -> None:
    img, centres = render_discs({"green": 120.0}, per_colour=2, rng=6)
    (cx0, cy0), (cx1, cy1) = centres["green"]
    loose = {"green": [CircleRegion(cx0, cy0, 18.0), BoxRegion(int(cx1) - 15, int(cy1) - 15, 30, 30)]}
    cal = calibrate_colours(img, loose)
    green = cal.classes["green"]
    assert abs(green.hue_deg - 120.0) < 1.5 and green.sat_min > 0.5


def test_calibration_input_errors_name_the_colour() -> None:
    img, centres = render_discs({"blue": 240.0}, per_colour=1)
    with pytest.raises(CalibrationError, match=r"regions\.blue\[0\]"):
        calibrate_colours(img, {"blue": [CircleRegion(-50.0, -50.0, 5.0)]})
    with pytest.raises(CalibrationError, match=r"regions\.blue: only"):
        calibrate_colours(img, {"blue": [CircleRegion(*centres["blue"][0], 1.0)]})
    with pytest.raises(CalibrationError, match=r"regions\.blue: no regions"):
        calibrate_colours(img, {"blue": []})
    with pytest.raises(CalibrationError, match="image_bgr"):
        calibrate_colours(img[..., 0], {"blue": [CircleRegion(*centres["blue"][0], 8.0)]})
    with pytest.raises(CalibrationError, match="regions"):
        calibrate_colours(img, {})
    regions = {"blue": [CircleRegion(*centres["blue"][0], 8.0)]}
    for option, value in (("hue_quantile", 0.6), ("sv_margin", -0.1), ("hue_margin_deg", 90.0), ("max_confusion", 2.0)):
        with pytest.raises(CalibrationError, match=rf"^{option}:"):
            calibrate_colours(img, regions, **{option: value})


def test_grey_patches_are_warned_about_and_never_accept_the_floor() -> None:
    img, centres = render_discs({"blue": 240.0}, per_colour=1, rng=8)
    floor_box = BoxRegion(400, 300, 40, 40)  # plain grey floor, declared as a "colour"
    cal = calibrate_colours(img, {"blue": [CircleRegion(*centres["blue"][0], 10.0)], "grey": [floor_box]})
    assert any("grey" in w and "saturated" in w for w in cal.warnings)
    assert cal.classes["grey"].sat_min >= 0.15
