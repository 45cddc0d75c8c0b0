"""The marker convention and its configuration files."""

from __future__ import annotations

import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.errors import MarkerConfigError
from vision.marker_files import default_markers_dict, load_markers, markers_from_dict, markers_to_dict, markers_to_toml
from vision.markers import DEFAULT_HUES, default_markers, paint_from_hue
from vision.rig import synthetic_rig

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "flocklab" / "configs"


@pytest.mark.parametrize("n", [1, 7, 30])
def test_default_markers_give_distinct_identities(n: int) -> None:
    m = default_markers(n)
    assert len(m.robots) == n
    assert len(m.pairs()) == n
    assert m.ids.tolist() == list(range(1, n + 1))
    assert all(spec.body != spec.heading for spec in m.robots)


def test_seven_robots_use_every_body_colour() -> None:
    bodies = [spec.body for spec in default_markers(7).robots]
    assert set(bodies) == set(DEFAULT_HUES)


def test_more_robots_than_identities_is_an_error() -> None:
    with pytest.raises(MarkerConfigError, match="30 identities"):
        default_markers(31)


@pytest.mark.parametrize("n", [7, 30])
def test_example_files_are_the_defaults(n: int) -> None:
    assert load_markers(CONFIGS / f"markers-{n}.toml") == default_markers(n)


def test_paint_has_its_hue_and_passes_its_own_colour_class() -> None:
    m = default_markers(30)
    for name, cls in m.colours.items():
        patch = np.full((4, 4, 3), m.paint[name], dtype=np.uint8)
        hsv = cv2.cvtColor(patch, cv2.COLOR_BGR2HSV)
        assert cls.contains(hsv).all(), name
        others = [c for c in m.colours.values() if c.name != name]
        assert not any(o.contains(hsv).any() for o in others), name
    assert paint_from_hue(0.0) == (51, 51, 204)


def test_disc_sizes_in_pixels_over_the_whole_table() -> None:
    """Discs >= 8 px and centres >= 15 px apart everywhere on the table, in both cameras."""
    m = default_markers(7)
    xs, ys = np.meshgrid(np.linspace(-0.76, 0.76, 9), np.linspace(-0.46, 0.46, 7))
    centres = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, m.height_m)])
    for cam in synthetic_rig():
        seen = cam.is_visible(centres)
        c = centres[seen]
        for theta in np.linspace(0, np.pi, 5):
            d = np.array([np.cos(theta), np.sin(theta), 0.0])
            uv0 = cam.world_to_image(c)
            offset = np.linalg.norm(cam.world_to_image(c + m.heading_offset_m * d) - uv0, axis=1)
            heading = np.linalg.norm(cam.world_to_image(c + m.heading_diameter_m * d) - uv0, axis=1)
            body = np.linalg.norm(cam.world_to_image(c + m.body_diameter_m * d) - uv0, axis=1)
            gap = np.linalg.norm(cam.world_to_image(c + m.gap_m * d) - uv0, axis=1)
            assert heading.min() >= 8.0
            assert body.min() >= 15.0
            assert offset.min() >= 15.0
            assert gap.min() >= 3.0


def test_toml_round_trip_keeps_every_field(tmp_path: Path) -> None:
    m = default_markers(12)
    path = tmp_path / "m.toml"
    path.write_text(markers_to_toml(m), encoding="utf-8")
    again = load_markers(path)
    assert again == m
    assert again.source == str(path)


@settings(max_examples=40, deadline=None)
@given(
    body=st.floats(0.012, 0.04),
    ratio=st.floats(0.3, 0.95),
    gap=st.floats(0.0005, 0.01),
    order=st.permutations(list(range(30))),
    n=st.integers(1, 30),
)
def test_valid_geometries_round_trip(body: float, ratio: float, gap: float, order: list[int], n: int) -> None:
    """Any geometry that fits on the robot is accepted and survives writing and reading back."""
    heading = body * ratio
    offset = (body + heading) / 2 + gap
    doc = default_markers_dict(30)
    doc["robots"] = [doc["robots"][i] for i in order[:n]]
    doc["markers"].update(body_diameter_m=body, heading_diameter_m=heading, heading_offset_m=offset)
    fits = offset + heading / 2 <= 0.035
    if not fits:
        with pytest.raises(MarkerConfigError, match="markers.heading_offset_m"):
            markers_from_dict(doc)
        return
    m = markers_from_dict(doc)
    assert m.gap_m == pytest.approx(gap)
    assert markers_from_dict(tomllib.loads(markers_to_toml(m))) == m


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "markers.toml"
    path.write_text(text, encoding="utf-8")
    return path


BASE = (CONFIGS / "markers-7.toml").read_text(encoding="utf-8")


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("heading_offset_m = 0.027", "heading_offset_m = 0.02", "markers.heading_offset_m"),  # discs overlap
        ("heading_offset_m = 0.027", "heading_offset_m = 0.03", "markers.heading_offset_m"),  # off the robot
        ("heading_diameter_m = 0.014", "heading_diameter_m = 0.03", "markers.heading_diameter_m"),
        ("body_diameter_m = 0.03", "body_diameter_m = -0.03", "markers.body_diameter_m"),
        ("body_diameter_m = 0.03", 'body_diameter_m = "big"', "markers.body_diameter_m"),
        ("height_m = 0.031", "height_m = 0.02", "markers.height_m"),
        ("height_m = 0.031\n", "", "markers.height_m"),  # missing
        ("robot_height_m = 0.03", "robot_height = 0.03", "markers.robot_height"),  # unknown
        ('heading = "yellow"', 'heading = "red"', "robots[0].heading"),  # same as body
        ('heading = "yellow"', 'heading = "purple"', "robots[0].heading"),  # undefined colour
        ('body = "yellow"\nheading = "green"', 'body = "red"\nheading = "yellow"', "robots[1].heading"),  # pair reused
        ("id = 2", "id = 1", "robots[1].id"),
        ("id = 2", "id = -2", "robots[1].id"),
        ('name = "k2"', 'name = "k1"', "robots[1].name"),
        ("paint = [51, 51, 204]", "paint = [51, 51, 300]", "colours.red.paint"),
        ("paint = [51, 51, 204]", "paint = [51, 51]", "colours.red.paint"),
        ("hue_tolerance = 25.0\nsaturation_min = 0.35\nvalue_min = 0.25\npaint = [51, 51, 204]",
         "hue_tolerance = 0.0\nsaturation_min = 0.35\nvalue_min = 0.25\npaint = [51, 51, 204]",
         "colours.red.hue_tolerance"),
        ("value_min = 0.25\npaint = [51, 51, 204]", "paint = [51, 51, 204]", "colours.red.value_min"),
    ],
)
def test_bad_files_name_the_file_and_field(tmp_path: Path, old: str, new: str, field: str) -> None:
    assert old in BASE
    path = _write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(MarkerConfigError) as exc:
        load_markers(path)
    assert exc.value.field == field
    assert exc.value.path == str(path)
    assert str(path) in str(exc.value) and field in str(exc.value)


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(MarkerConfigError, match="cannot read") as exc:
        load_markers(tmp_path / "missing.toml")
    assert exc.value.field == ""
    with pytest.raises(MarkerConfigError, match="not valid TOML"):
        load_markers(_write(tmp_path, "[markers\n"))
    with pytest.raises(MarkerConfigError, match="robots"):
        load_markers(_write(tmp_path, BASE.split("[[robots]]")[0]))


def test_paint_defaults_to_the_hue() -> None:
    doc = default_markers_dict(3)
    del doc["colours"]["blue"]["paint"]
    m = markers_from_dict(doc)
    assert m.paint["blue"] == paint_from_hue(240.0)


@pytest.mark.parametrize("n", [1, 7, 30])
def test_the_defaults_built_in_code_are_the_defaults_read_from_their_document(n: int) -> None:
    doc = markers_to_dict(default_markers(n))
    assert doc == default_markers_dict(n)
    assert markers_from_dict(doc) == default_markers(n)


@pytest.mark.parametrize(("hue", "tolerance"), [("0.0", "25.0"), ("30.0", "25.0"), ("50.0", "25.0")])
def test_overlapping_hues_are_refused_naming_both_colours(tmp_path: Path, hue: str, tolerance: str) -> None:
    """Yellow moved onto red's hue (or within both tolerances of it): the tracker could not tell them apart."""
    old = "[colours.yellow]\nhue = 60.0\nhue_tolerance = 25.0"
    assert old in BASE
    path = _write(tmp_path, BASE.replace(old, f"[colours.yellow]\nhue = {hue}\nhue_tolerance = {tolerance}", 1))
    with pytest.raises(MarkerConfigError) as exc:
        load_markers(path)
    assert exc.value.field == "colours.yellow"
    assert "'red'" in str(exc.value) and "'yellow'" in str(exc.value) and str(path) in str(exc.value)


def test_hues_that_meet_only_outside_each_others_value_range_are_kept(tmp_path: Path) -> None:
    old = "[colours.yellow]\nhue = 60.0\nhue_tolerance = 25.0\nsaturation_min = 0.35\nvalue_min = 0.25"
    new = "[colours.yellow]\nhue = 20.0\nhue_tolerance = 25.0\nsaturation_min = 0.35\nvalue_min = 0.25\nvalue_max = 0.2"
    assert old in BASE
    text = BASE.replace(old, new, 1).replace("value_min = 0.25\nvalue_max = 0.2", "value_min = 0.1\nvalue_max = 0.2", 1)
    assert load_markers(_write(tmp_path, text)).colours["yellow"].val_max == 0.2
