"""Colour regions: the shapes an operator declares, their text form and the regions file."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.colour_regions import (
    BoxRegion,
    CircleRegion,
    format_region,
    format_regions,
    load_regions,
    parse_region,
    save_regions,
)
from calibration.errors import CalibrationError, CalibrationFileError


def test_regions_masks_and_parsing() -> None:
    circle = CircleRegion(10.0, 5.0, 2.0)
    mask = circle.mask((20, 30))
    assert mask.sum() == 13 and mask[5, 10] and mask[5, 12] and not mask[6, 12]
    box = BoxRegion(-2, 3, 5, 2)
    assert box.mask((20, 30)).sum() == 3 * 2
    assert parse_region("circle: 10.5, 5, 2") == CircleRegion(10.5, 5.0, 2.0)
    assert parse_region("box:1,2,3,4") == BoxRegion(1, 2, 3, 4)
    for bad in ("disc:1,2,3", "circle:1,2", "box:1,2,3,4.5", "circle:1,2,-3"):
        with pytest.raises(CalibrationError, match="region"):
            parse_region(bad)


coordinate = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
circles = st.builds(CircleRegion, coordinate, coordinate, st.floats(min_value=1e-3, max_value=1e4))
boxes = st.builds(
    BoxRegion,
    st.integers(-10_000, 10_000),
    st.integers(-10_000, 10_000),
    st.integers(1, 10_000),
    st.integers(1, 10_000),
)
region_lists = st.lists(circles | boxes, min_size=1, max_size=4)
colour_names = st.from_regex(r"[A-Za-z0-9_-]{1,12}", fullmatch=True)


@given(st.dictionaries(colour_names, region_lists, min_size=1, max_size=5))
@settings(deadline=None, max_examples=60)
def test_regions_file_round_trip(tmp_path_factory: pytest.TempPathFactory, regions: dict) -> None:
    path = tmp_path_factory.mktemp("regions") / "regions.toml"
    save_regions(path, regions)
    assert load_regions(path) == regions


@given(circles | boxes)
@settings(deadline=None)
def test_format_region_is_the_inverse_of_parse_region(region: CircleRegion | BoxRegion) -> None:
    assert parse_region(format_region(region)) == region


def test_a_single_string_stands_for_a_list_of_one(tmp_path: Path) -> None:
    path = tmp_path / "regions.toml"
    path.write_text('[notes]\nwho = "operator"\n[regions]\nred = "circle:1,2,3"\n')
    assert load_regions(path) == {"red": [CircleRegion(1.0, 2.0, 3.0)]}


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ("", "regions", "missing"),
        ("[regions]\n", "regions", "empty"),
        ("regions = 3\n", "regions", "missing or empty"),
        ('[regions]\nred = ["ellipse:1,2"]\n', "regions.red[0]", "circle:CX,CY,R"),
        ('[regions]\nred = ["circle:1,2,3", "box:1,2,0,4"]\n', "regions.red[1]", "width and height"),
        ('[regions]\nred = ["circle:1,2,-3"]\n', "regions.red[0]", "radius"),
        ("[regions]\nred = [1, 2]\n", "regions.red", "list of"),
        ("[regions]\nred = []\n", "regions.red", "no regions"),
        ('[regions]\n"dark red" = ["circle:1,2,3"]\n', "regions.dark red", "colour name"),
        ("[regions\n", "", "not TOML"),
    ],
)
def test_regions_file_errors_name_the_file_and_field(tmp_path: Path, text: str, field: str, words: str) -> None:
    path = tmp_path / "regions.toml"
    path.write_text(text)
    with pytest.raises(CalibrationFileError) as info:
        load_regions(path)
    assert info.value.path == str(path) and info.value.field == field
    assert words in info.value.detail and str(path) in str(info.value)


def test_missing_regions_file_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(CalibrationFileError, match="no such file") as info:
        load_regions(tmp_path / "nope.toml")
    assert info.value.path == str(tmp_path / "nope.toml")


def test_saving_bad_regions_names_the_colour(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="regions.dark red"):
        format_regions({"dark red": [CircleRegion(1.0, 2.0, 3.0)]})
    with pytest.raises(CalibrationError, match="regions.red: no regions"):
        format_regions({"red": []})
    with pytest.raises(CalibrationFileError, match="cannot be written"):
        save_regions(tmp_path / "missing" / "regions.toml", {"red": [BoxRegion(1, 2, 3, 4)]})
