"""Fusion of the cameras' measurements: inverse-variance weights, circular headings, disagreement."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.fusion import fuse


def _two(xy0, xy1, e0, e1, th0=0.0, th1=0.0, seen0=True, seen1=True):
    xy = np.array([[xy0], [xy1]], dtype=float)
    theta = np.array([[th0], [th1]], dtype=float)
    err = np.array([[e0], [e1]], dtype=float)
    seen = np.array([[seen0], [seen1]])
    return fuse(xy, theta, err, seen)


def test_one_camera_is_taken_as_it_is() -> None:
    f = _two((0.1, 0.2), (5.0, 5.0), 0.001, 0.002, th0=0.3, th1=2.0, seen1=False)
    np.testing.assert_allclose(f.xy[0], (0.1, 0.2))
    assert f.theta[0] == pytest.approx(0.3)
    assert f.error_m[0] == pytest.approx(0.001)
    assert f.cameras[0] == 0b01
    assert np.isnan(f.disagreement_m[0])
    assert np.isnan(f.median_disagreement_m) and f.n_both == 0


def test_two_cameras_are_weighted_by_their_expected_errors() -> None:
    # Camera 1 is three times less accurate: weights 9 : 1.
    f = _two((0.0, 0.0), (0.010, 0.0), 0.001, 0.003)
    assert f.xy[0, 0] == pytest.approx(0.001)
    assert f.error_m[0] == pytest.approx(1 / np.sqrt(1 / 0.001**2 + 1 / 0.003**2))
    assert f.cameras[0] == 0b11
    assert f.disagreement_m[0] == pytest.approx(0.010)
    assert f.median_disagreement_m == pytest.approx(0.010) and f.n_both == 1


def test_headings_are_averaged_on_the_circle() -> None:
    f = _two((0, 0), (0, 0), 0.001, 0.001, th0=np.pi - 0.1, th1=-np.pi + 0.1)
    assert abs(abs(f.theta[0]) - np.pi) < 1e-9


def test_unseen_robots_are_nan_and_empty_input_is_empty() -> None:
    f = _two((1, 1), (2, 2), 0.001, 0.001, seen0=False, seen1=False)
    assert not f.seen[0] and np.isnan(f.xy[0]).all() and np.isnan(f.error_m[0])
    assert f.cameras[0] == 0
    e = fuse(np.zeros((2, 0, 2)), np.zeros((2, 0)), np.ones((2, 0)), np.zeros((2, 0), bool))
    assert e.xy.shape == (0, 2) and e.theta.shape == (0,) and e.cameras.dtype == np.uint8
    assert np.isnan(e.median_disagreement_m)


def test_median_disagreement_over_robots_seen_by_both() -> None:
    xy = np.zeros((2, 4, 2))
    xy[1, :, 0] = [0.001, 0.002, 0.004, 0.5]
    seen = np.array([[True, True, True, True], [True, True, True, False]])
    f = fuse(xy, np.zeros((2, 4)), np.full((2, 4), 0.001), seen)
    assert f.median_disagreement_m == pytest.approx(0.002)
    assert f.n_both == 3
    np.testing.assert_array_equal(f.cameras, [3, 3, 3, 1])


@settings(max_examples=60, deadline=None)
@given(
    # Positions on a micrometre grid over a 2 m table (no sub-atomic coordinates).
    st.lists(st.integers(-10**6, 10**6).map(lambda i: i * 1e-6), min_size=4, max_size=4),
    st.floats(1e-4, 1e-2),
    st.floats(1e-4, 1e-2),
)
def test_fused_position_lies_between_and_is_more_accurate(coords, e0, e1) -> None:
    a, b = np.array(coords[:2]), np.array(coords[2:])
    f = _two(a, b, e0, e1)
    # A convex combination of the two, nearer to the more accurate camera.
    lam = (1 / e1**2) / (1 / e0**2 + 1 / e1**2)
    np.testing.assert_allclose(f.xy[0], a + lam * (b - a), atol=1e-12)
    assert f.error_m[0] <= min(e0, e1) + 1e-15
    assert f.disagreement_m[0] == pytest.approx(np.hypot(*(a - b)), abs=1e-12)
