"""Colour-blob detection on real image arrays: sub-pixel centroids, colour classes, rejections.

Discs are drawn with OpenCV's anti-aliased ``cv2.circle`` at sub-pixel centres (8 fractional
bits); the renderer-based accuracy figures are in ``test_tracker_accuracy.py``.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from vision.detect import (
    Blobs,
    ColourTable,
    DetectConfig,
    detect,
    find_candidates,
    refine,
    refine_frames,
    search_candidates,
    search_frames,
)
from vision.errors import VisionError
from vision.markers import default_markers

MARKERS = default_markers(7)
TABLE = ColourTable(MARKERS.colours)
SHIFT = 8
CFG = DetectConfig(patch_px=36)


def floor(rng: np.random.Generator, noise: float = 2.0) -> np.ndarray:
    img = np.full((768, 1024, 3), (118, 122, 126), np.float64)
    img += rng.normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def disc(img: np.ndarray, uv: tuple[float, float], radius: float, bgr) -> None:
    s = 1 << SHIFT
    centre = (int(round(uv[0] * s)), int(round(uv[1] * s)))
    cv2.circle(img, centre, int(round(radius * s)), tuple(int(c) for c in bgr), -1, cv2.LINE_AA, SHIFT)


def match(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Distance from each true centre to the nearest detection (KD-tree; no order assumed)."""
    d, _ = cKDTree(found).query(truth)
    return d


def test_every_colour_is_found_and_classified_with_subpixel_centroids() -> None:
    rng = np.random.default_rng(1)
    img = floor(rng)
    names = MARKERS.colour_names
    truth = []
    for i, name in enumerate(names):
        for j in range(3):
            uv = (80.0 + 150 * i + rng.uniform(0, 1), 100.0 + 200 * j + rng.uniform(0, 1))
            disc(img, uv, 10.5 if j else 5.0, MARKERS.paint[name])
            truth.append((uv, i))
    blobs = detect(img, TABLE, CFG)
    assert len(blobs) == len(truth)
    uv_true = np.array([t[0] for t in truth])
    d, idx = cKDTree(blobs.uv).query(uv_true)
    assert d.max() < 0.1
    np.testing.assert_array_equal(blobs.colour[idx], [t[1] for t in truth])
    assert blobs.colour_names == names
    assert np.all(blobs.roundness > 0.9) and np.all(np.abs(blobs.fill - 1) < 0.2)


def test_nothing_found_keeps_the_shapes() -> None:
    blobs = detect(floor(np.random.default_rng(2)), TABLE, CFG)
    assert len(blobs) == 0
    assert blobs.uv.shape == (0, 2) and blobs.colour.dtype == np.int64 and blobs.area.shape == (0,)
    assert detect(floor(np.random.default_rng(2)), TABLE, CFG, targets=np.empty((0, 2))).uv.shape == (0, 2)


def test_a_hue_between_classes_is_unclassified() -> None:
    img = floor(np.random.default_rng(3))
    disc(img, (300.3, 300.6), 10.5, (30, 140, 230))  # orange: hue 30 deg, between red and yellow
    blobs = detect(img, TABLE, CFG)
    assert len(blobs) == 1 and blobs.colour[0] == -1
    assert 20 < blobs.hue_deg[0] < 40


def test_blobs_cut_by_the_border_or_too_large_are_dropped() -> None:
    img = floor(np.random.default_rng(4))
    disc(img, (3.0, 300.0), 10.5, MARKERS.paint["red"])  # cut by the image border
    disc(img, (500.0, 400.0), 60.0, MARKERS.paint["red"])  # a red sheet, not a marker disc
    disc(img, (800.2, 200.7), 10.5, MARKERS.paint["blue"])
    blobs = detect(img, TABLE, CFG)
    assert len(blobs) == 1
    assert match(blobs.uv, np.array([[800.2, 200.7]]))[0] < 0.1


def test_a_ring_has_a_low_fill() -> None:
    img = floor(np.random.default_rng(5))
    s = 1 << SHIFT
    cv2.circle(img, (400 * s, 300 * s), 11 * s, MARKERS.paint["red"], 3, cv2.LINE_AA, SHIFT)
    disc(img, (600.0, 300.0), 11.0, MARKERS.paint["red"])
    blobs = detect(img, TABLE, CFG)
    ring = int(np.argmin(np.abs(blobs.uv[:, 0] - 400)))
    solid = 1 - ring
    assert blobs.fill[ring] < 0.75 < blobs.fill[solid]


def test_targets_give_the_same_blobs_as_the_whole_frame() -> None:
    rng = np.random.default_rng(6)
    img = floor(rng)
    uv = rng.uniform(60, 700, (12, 2))
    uv[:, 0] += rng.uniform(0, 250, 12)
    for k, p in enumerate(uv):
        disc(img, tuple(p), 10.0, MARKERS.paint[MARKERS.colour_names[k % 6]])
    full = detect(img, TABLE, CFG)
    near = detect(img, TABLE, DetectConfig(patch_px=48), targets=uv + rng.normal(0, 3, uv.shape))
    assert len(full) == len(near) == 12
    i = cKDTree(near.uv).query(full.uv)[1]
    np.testing.assert_allclose(near.uv[i], full.uv, atol=1e-9)
    np.testing.assert_array_equal(near.colour[i], full.colour)


def test_find_pass_positions_are_near_the_blobs() -> None:
    img = floor(np.random.default_rng(7))
    disc(img, (321.4, 222.8), 10.5, MARKERS.paint["green"])
    cand = find_candidates(img, TABLE, CFG)
    assert cand.shape == (1, 2)
    assert np.hypot(*(cand[0] - (321.4, 222.8))) < 1.0


def test_regions_give_the_candidates_of_the_whole_frame_within_them() -> None:
    rng = np.random.default_rng(9)
    img = floor(rng)
    uv = np.array([[100.0, 100.0], [140.0, 110.0], [500.0, 400.0], [900.0, 700.0], [700.0, 200.0]])
    for k, p in enumerate(uv):
        disc(img, tuple(p + rng.uniform(-0.5, 0.5, 2)), 10.0, MARKERS.paint[MARKERS.colour_names[k % 6]])
    whole = find_candidates(img, TABLE, CFG)
    # Two overlapping regions (merged), one elsewhere, one reaching out of the frame; the disc
    # at (700, 200) lies in none.
    regions = np.array([[60, 60, 130, 150], [110, 70, 200, 160], [450, 350, 560, 450], [860, 660, 1100, 800]])
    got = find_candidates(img, TABLE, CFG, regions=regions)
    want = whole[np.hypot(whole[:, 0] - 700.0, whole[:, 1] - 200.0) > 20]
    assert got.shape == want.shape == (4, 2)
    assert cKDTree(got).query(want)[0].max() <= 1.0  # the centres of the blobs' boxes
    # ... and the blobs measured there are the whole frame's.
    blobs, full = refine(img, got, TABLE, CFG), detect(img, TABLE, CFG)
    i = cKDTree(full.uv).query(blobs.uv)[1]
    np.testing.assert_allclose(blobs.uv, full.uv[i], atol=1e-9)
    assert find_candidates(img, TABLE, CFG, regions=np.array([[-50, -50, -10, -10]])).shape == (0, 2)


def _blob_arrays(b: Blobs) -> tuple[np.ndarray, ...]:
    return (b.uv, b.area, b.colour, b.hue_deg, b.sat, b.val, b.roundness, b.fill)


def test_several_frames_at_once_give_each_frame_its_own_results_bit_for_bit() -> None:
    """refine_frames and search_frames (the tracker's one pass over both cameras) equal one
    refine or search per frame exactly, whatever the frames' sizes, gains and targets."""
    rng = np.random.default_rng(12)
    images = [floor(rng), floor(rng)[:600, :900].copy(), floor(rng)]
    targets = []
    for img in images[:2]:
        uv = rng.uniform(60, 540, (12, 2))
        for k, p in enumerate(uv):
            disc(img, tuple(p), 10.0 if k % 2 else 5.0, MARKERS.paint[MARKERS.colour_names[k % 6]])
        # The same blob from two targets (one copy kept), a target on the floor, one near the border.
        targets.append(np.concatenate([uv + rng.normal(0, 1.5, uv.shape), uv[:1] + 0.4, [[300.0, 5.0], [2.0, 2.0]]]))
    targets.append(np.empty((0, 2)))  # a frame with nothing to look at
    gains = [np.array([1.08, 1.0, 0.93]), None, None]
    many = refine_frames(images, targets, TABLE, CFG, gains)
    for img, t, g, got in zip(images, targets, gains, many, strict=True):
        one = refine(img, t, TABLE, CFG, g)
        assert len(one) == len(got) and got.colour_names == TABLE.names
        for a, b in zip(_blob_arrays(one), _blob_arrays(got), strict=True):
            np.testing.assert_array_equal(a, b)
    assert len(many[0]) >= 12 and len(many[2]) == 0
    found = search_frames(images, TABLE, CFG, 7, gains)
    for img, g, got in zip(images, gains, found, strict=True):
        np.testing.assert_array_equal(search_candidates(img, TABLE, CFG, 7, g), got)
    assert found[0].shape[0] >= 12 and search_frames([], TABLE, CFG, 7, []) == []


def test_merged_keeps_one_copy_of_each_blob() -> None:
    img = floor(np.random.default_rng(10))
    disc(img, (100.0, 100.0), 10.5, MARKERS.paint["red"])
    disc(img, (300.0, 100.0), 10.5, MARKERS.paint["blue"])
    blobs = detect(img, TABLE, CFG)
    both = blobs.take(np.array([0])).merged(blobs)
    assert len(both) == 2 and both.colour_names == blobs.colour_names
    np.testing.assert_array_equal(np.sort(both.uv, axis=0), np.sort(blobs.uv, axis=0))
    assert len(Blobs().merged(blobs)) == 2 and blobs.merged(Blobs()) is blobs


def test_bad_images_and_configs_are_errors() -> None:
    with pytest.raises(VisionError, match="uint8"):
        detect(np.zeros((10, 10), np.uint8), TABLE)
    with pytest.raises(VisionError, match="downscale"):
        DetectConfig(downscale=0)
    with pytest.raises(VisionError, match="patch_px"):
        DetectConfig(patch_px=3)
    with pytest.raises(VisionError, match="patch_px"):
        DetectConfig(patch_px=256)
    with pytest.raises(VisionError, match="no colour"):
        ColourTable({})


def test_take_selects_rows() -> None:
    img = floor(np.random.default_rng(8))
    disc(img, (100.0, 100.0), 10.5, MARKERS.paint["red"])
    disc(img, (300.0, 100.0), 10.5, MARKERS.paint["blue"])
    blobs = detect(img, TABLE, CFG)
    one = blobs.take(blobs.colour == MARKERS.colour_names.index("blue"))
    assert isinstance(one, Blobs) and len(one) == 1 and one.colour_names == blobs.colour_names


@settings(max_examples=25, deadline=None)
@given(
    st.floats(40, 980, allow_subnormal=False),
    st.floats(40, 720, allow_subnormal=False),
    st.floats(4.5, 13.0),
    st.integers(0, 5),
)
def test_centroid_is_subpixel_anywhere(u: float, v: float, radius: float, colour: int) -> None:
    img = floor(np.random.default_rng(9), noise=2.0)
    disc(img, (u, v), radius, MARKERS.paint[MARKERS.colour_names[colour]])
    blobs = detect(img, TABLE, CFG)
    assert len(blobs) == 1
    assert np.hypot(blobs.uv[0, 0] - u, blobs.uv[0, 1] - v) < 0.1
    assert blobs.colour[0] == colour
