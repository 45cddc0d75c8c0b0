"""The camera model: projection against OpenCV, exact inverse mappings, conventions, validation."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from calibration.camera import CameraModel, look_at
from calibration.errors import CalibrationError

W, H = 1024, 768
K = np.array([[800.0, 0.0, 511.5], [0.0, 795.0, 383.5], [0.0, 0.0, 1.0]])
# Real-size coefficients of a wide webcam lens, all 14 terms of OpenCV's model.
DIST14 = np.array(
    [-0.28, 0.09, 0.0012, -0.0008, -0.012, 0.02, -0.004, 0.001, 0.0015, -0.0003, -0.001, 0.0002, 0.004, -0.003]
)
STRONG_BARREL = np.array([-0.4, 0.15, 0.0, 0.0, 0.0])


def overhead(dist: np.ndarray = DIST14, eye: tuple[float, float, float] = (0.12, -0.08, 2.0)) -> CameraModel:
    """A camera about 2 m above the table, slightly off the nadir, looking at the table."""
    return look_at(K, dist, (W, H), eye=eye, target=(0.05, 0.03, 0.0), name="cam0")


def image_grid(n_u: int = 41, n_v: int = 31) -> np.ndarray:
    """Pixels over the whole image, border included ([-0.5, W - 0.5] x [-0.5, H - 0.5])."""
    u, v = np.meshgrid(np.linspace(-0.5, W - 0.5, n_u), np.linspace(-0.5, H - 0.5, n_v))
    return np.column_stack([u.ravel(), v.ravel()])


# ---------------------------------------------------------------------------- projection


@pytest.mark.parametrize("n_dist", [0, 4, 5, 8, 12, 14])
def test_world_to_image_matches_opencv_project_points(n_dist: int) -> None:
    rng = np.random.default_rng(n_dist)
    cam = overhead(DIST14[:n_dist])
    points = np.column_stack([rng.uniform(-0.9, 0.9, (500, 2)), rng.uniform(0.0, 0.1, 500)])
    ours = cam.world_to_image(points)
    ref, _ = cv2.projectPoints(points, cam.rvec, cam.tvec, cam.K, cam.dist if n_dist else None)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), rtol=0, atol=1e-9)


def test_pixel_convention_principal_point_and_map_orientation() -> None:
    """Straight down with the default ``up``: +X right, +Y up the image; the axis at (cx, cy)."""
    cam = look_at(K, np.zeros(5), (W, H), eye=(0.0, 0.0, 2.0), target=(0.0, 0.0, 0.0))
    uv = cam.world_to_image([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
    np.testing.assert_allclose(uv[0], [511.5, 383.5], atol=1e-12)  # centre of a 1024x768 image
    np.testing.assert_allclose(uv[1], [511.5 + 800.0 * 0.05, 383.5], atol=1e-9)  # 0.1 m at 2 m
    np.testing.assert_allclose(uv[2], [511.5, 383.5 - 795.0 * 0.05], atol=1e-9)
    np.testing.assert_allclose(cam.center, [0.0, 0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(cam.R @ np.array([0.0, 0.0, -1.0]), [0.0, 0.0, 1.0], atol=1e-12)


def test_look_at_puts_target_on_the_optical_axis_and_eye_at_the_centre() -> None:
    eye = np.array([0.7, -0.4, 1.8])
    target = np.array([-0.1, 0.2, 0.05])
    cam = look_at(K, DIST14, (W, H), eye=eye, target=target, up=(0.0, 0.0, 1.0))
    np.testing.assert_allclose(cam.center, eye, atol=1e-12)
    np.testing.assert_allclose(cam.world_to_image(target[None]), [[cam.cx, cam.cy]], atol=1e-9)
    # up (world +Z) points up the image: a point above the target has a smaller v.
    above = cam.world_to_image((target + [0.0, 0.0, 0.1])[None])[0]
    assert above[1] < cam.cy


def test_look_at_rejects_degenerate_directions() -> None:
    with pytest.raises(CalibrationError, match="up"):
        look_at(K, np.zeros(5), (W, H), eye=(0, 0, 2), target=(0, 0, 0), up=(0, 0, 1))
    with pytest.raises(CalibrationError, match="target"):
        look_at(K, np.zeros(5), (W, H), eye=(0, 0, 2), target=(0, 0, 2))


# ---------------------------------------------------------------------------- inverse


@settings(max_examples=60, deadline=None)
@given(
    u=st.floats(-0.5, W - 0.5),
    v=st.floats(-0.5, H - 0.5),
    z=st.floats(0.0, 0.12),
    n_dist=st.sampled_from([5, 8, 14]),
)
def test_image_to_plane_round_trips_every_pixel(u: float, v: float, z: float, n_dist: int) -> None:
    cam = overhead(DIST14[:n_dist])
    world = cam.image_to_plane([[u, v]], z)
    assert world.shape == (1, 3)
    assert world[0, 2] == z
    np.testing.assert_allclose(cam.world_to_image(world), [[u, v]], rtol=0, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-1.2, 1.2),
    y=st.floats(-1.0, 1.0),
    z=st.floats(0.0, 0.12),
)
def test_world_to_image_round_trips_visible_plane_points(x: float, y: float, z: float) -> None:
    cam = overhead()
    point = np.array([[x, y, z]])
    assume(cam.is_visible(point)[0])  # the view covers most of the range; the grid test the rest
    back = cam.image_to_plane(cam.world_to_image(point), z)
    np.testing.assert_allclose(back, point, rtol=0, atol=1e-6)


def test_round_trip_over_the_whole_image_vectorised() -> None:
    cam = overhead()
    pixels = image_grid()
    heights = np.linspace(0.0, 0.1, pixels.shape[0])  # one plane height per pixel
    world = cam.image_to_plane(pixels, heights)
    assert np.all(np.isfinite(world))
    np.testing.assert_array_equal(world[:, 2], heights)
    np.testing.assert_allclose(cam.world_to_image(world), pixels, rtol=0, atol=1e-6)
    # Border pixels image back to the border within rounding, so visibility is checked inside it.
    inside = (pixels[:, 0] > -0.5) & (pixels[:, 0] < W - 0.5) & (pixels[:, 1] > -0.5) & (pixels[:, 1] < H - 0.5)
    assert np.all(cam.is_visible(world[inside]))


def test_strong_barrel_distortion_is_inverted_exactly_at_the_corners() -> None:
    """OpenCV's default five iterations leave an error at the corners; ours converge."""
    cam = CameraModel(K, STRONG_BARREL, (W, H))
    corners = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [-0.5, H - 0.5], [W - 0.5, H - 0.5]])
    xy = cam.undistort_pixels(corners)
    np.testing.assert_allclose(cam.distort_normalised(xy), corners, rtol=0, atol=1e-9)
    five = cv2.undistortPoints(corners.reshape(-1, 1, 2), K, STRONG_BARREL).reshape(-1, 2)
    assert np.max(np.abs(cam.distort_normalised(five) - corners)) > 0.01  # why we iterate ourselves
    converged = cv2.undistortPoints(
        corners.reshape(-1, 1, 2),
        K,
        STRONG_BARREL,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-14),
    ).reshape(-1, 2)
    np.testing.assert_allclose(xy, converged, rtol=0, atol=1e-10)


@settings(max_examples=80, deadline=None)
@given(
    # Coefficients on a 1e-4 grid: real lenses, not subnormal numbers.
    k1=st.integers(-5000, 3000).map(lambda i: i * 1e-4),
    k2=st.integers(-2000, 3000).map(lambda i: i * 1e-4),
    k3=st.integers(-1000, 1000).map(lambda i: i * 1e-4),
    p1=st.integers(-30, 30).map(lambda i: i * 1e-4),
    p2=st.integers(-30, 30).map(lambda i: i * 1e-4),
    radius=st.integers(1, 980).map(lambda i: i * 1e-3),
    angle=st.integers(-180, 180).map(np.deg2rad),
)
def test_undistort_finds_the_preimage_inside_the_fold_for_any_lens(
    k1: float, k2: float, k3: float, p1: float, p2: float, radius: float, angle: float
) -> None:
    """For any realistic lens: a point inside the fold radius is recovered from its pixel."""
    cam = CameraModel(K, np.array([k1, k2, p1, p2, k3]), (W, H))
    r = radius * min(cam.distortion.r_fold, 1.2)  # up to 50 degrees off axis
    xy = np.array([[r * np.cos(angle), r * np.sin(angle)]])
    jacobian = cam.distortion.jacobian(xy)[1][0]
    assume(np.linalg.det(jacobian) > 1e-3)  # tangential terms can still fold a sliver
    pixel = cam.distort_normalised(xy)
    np.testing.assert_allclose(cam.undistort_pixels(pixel), xy, rtol=0, atol=1e-9)


def test_pixels_beyond_the_distortion_fold_are_nan_not_wrong() -> None:
    """With k1 = -0.6 the radial polynomial folds inside the image: no preimage for the corners."""
    cam = CameraModel(K, np.array([-0.6, 0.1, 0.0, 0.0, 0.0]), (W, H))
    xy = cam.undistort_pixels([[-0.5, -0.5], [511.5, 383.5]])
    assert np.all(np.isnan(xy[0]))
    np.testing.assert_allclose(xy[1], [0.0, 0.0], atol=1e-15)
    # A world point past the fold projects into the image but is not "visible".
    far = np.array([[3.0, 2.5, 1.0]])  # normalised radius about 1.95
    assert not cam.is_visible(far)[0]


def test_points_behind_the_camera_and_rays_missing_the_plane_are_nan() -> None:
    cam = overhead()
    uv = cam.world_to_image([[0.0, 0.0, 3.0], [0.0, 0.0, 0.0]])
    assert np.all(np.isnan(uv[0])) and np.all(np.isfinite(uv[1]))
    assert not cam.is_visible([[0.0, 0.0, 3.0]])[0]
    # The plane Z = 2.5 is above the camera: looking down, no ray meets it.
    assert np.all(np.isnan(cam.image_to_plane([[511.5, 383.5]], 2.5)))
    assert np.isnan(cam.pixel_footprint([[0.0, 0.0, 3.0]])[0])


def test_marker_height_displacement_law() -> None:
    """A marker at height h mapped onto the floor moves out by h r / (H - h) (VISION.md)."""
    cam = look_at(K, np.zeros(5), (W, H), eye=(0.0, 0.0, 2.0), target=(0.0, 0.0, 0.0))
    h = 0.05
    marker = np.array([[0.5, 0.0, h], [0.0, 0.6, h]])
    floor = cam.image_to_plane(cam.world_to_image(marker), 0.0)
    r = np.hypot(floor[:, 0], floor[:, 1])
    r_true = np.hypot(marker[:, 0], marker[:, 1])
    np.testing.assert_allclose(r - r_true, h * r_true / (2.0 - h), atol=1e-12)


def test_undistort_and_distort_are_inverse_with_opencv_normalised_coordinates() -> None:
    cam = overhead()
    pixels = image_grid(17, 13)
    xy = cam.undistort_pixels(pixels)
    np.testing.assert_allclose(cam.distort_normalised(xy), pixels, atol=1e-9)
    ref, _ = cv2.projectPoints(np.column_stack([xy, np.ones(len(xy))]), np.zeros(3), np.zeros(3), K, DIST14)
    np.testing.assert_allclose(ref.reshape(-1, 2), pixels, atol=1e-9)


# ---------------------------------------------------------------------------- footprint, visibility


def test_pixel_footprint_is_height_over_focal_at_the_nadir() -> None:
    K_square = np.array([[800.0, 0.0, 511.5], [0.0, 800.0, 383.5], [0.0, 0.0, 1.0]])
    cam = look_at(K_square, np.zeros(5), (W, H), eye=(0.0, 0.0, 2.0), target=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(cam.pixel_footprint([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05]]), [2.0 / 800, 1.95 / 800])


def test_pixel_footprint_matches_finite_differences_of_image_to_plane() -> None:
    cam = overhead()
    pixels = image_grid(9, 7)
    z = 0.04
    world = cam.image_to_plane(pixels, z)
    e = 1e-3
    du = (cam.image_to_plane(pixels + [e, 0.0], z) - cam.image_to_plane(pixels - [e, 0.0], z))[:, :2] / (2 * e)
    dv = (cam.image_to_plane(pixels + [0.0, e], z) - cam.image_to_plane(pixels - [0.0, e], z))[:, :2] / (2 * e)
    inverse_jacobian = np.stack([du, dv], axis=2)  # metres per pixel
    expected = np.sqrt(np.sum(inverse_jacobian**2, axis=(1, 2)) / 2.0)
    np.testing.assert_allclose(cam.pixel_footprint(world), expected, rtol=1e-6)


def test_is_visible_respects_the_image_border_and_margin() -> None:
    cam = look_at(K, np.zeros(5), (W, H), eye=(0.0, 0.0, 2.0), target=(0.0, 0.0, 0.0))
    # Points imaging just inside the left edge of pixel 0 (u = -0.5), at u = 3.2, just outside
    # the left edge, and just inside the bottom-right corner.
    pixels = np.array([[-0.4, 383.5], [3.2, 383.5], [-0.6, 383.5], [W - 0.6, H - 0.6]])
    world = cam.image_to_plane(pixels, 0.0)
    np.testing.assert_array_equal(cam.is_visible(world), [True, True, False, True])
    np.testing.assert_array_equal(cam.is_visible(world, margin=3.5), [False, True, False, False])
    np.testing.assert_array_equal(cam.is_visible(world, margin=3.8), [False, False, False, False])


# ---------------------------------------------------------------------------- shapes


def test_empty_inputs_give_empty_outputs_of_the_right_shape() -> None:
    cam = overhead()
    assert cam.world_to_image(np.empty((0, 3))).shape == (0, 2)
    assert cam.image_to_plane(np.empty((0, 2))).shape == (0, 3)
    assert cam.undistort_pixels(np.empty((0, 2))).shape == (0, 2)
    assert cam.distort_normalised(np.empty((0, 2))).shape == (0, 2)
    assert cam.pixel_footprint(np.empty((0, 3))).shape == (0,)
    assert cam.is_visible(np.empty((0, 3))).shape == (0,)


def test_bad_point_shapes_are_rejected_naming_the_argument() -> None:
    cam = overhead()
    with pytest.raises(CalibrationError, match="points"):
        cam.world_to_image(np.zeros((4, 2)))
    with pytest.raises(CalibrationError, match="pixels"):
        cam.image_to_plane(np.zeros((4, 3)))
    with pytest.raises(CalibrationError, match="z"):
        cam.image_to_plane(np.zeros((4, 2)), np.zeros(3))


def test_homography_and_projection_matrix_agree_without_distortion() -> None:
    cam = overhead(np.zeros(0))
    points = np.array([[0.1, -0.2, 0.03], [-0.4, 0.3, 0.03]])
    uv = cam.world_to_image(points)
    h = cam.plane_homography(0.03) @ np.column_stack([points[:, :2], np.ones(2)]).T
    np.testing.assert_allclose((h[:2] / h[2]).T, uv, atol=1e-9)
    p = cam.projection_matrix @ np.column_stack([points, np.ones(2)]).T
    np.testing.assert_allclose((p[:2] / p[2]).T, uv, atol=1e-9)


# ---------------------------------------------------------------------------- the dataclass


def test_model_is_frozen_with_read_only_arrays_and_value_equality() -> None:
    cam = overhead()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cam.name = "other"  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        cam.K[0, 0] = 1.0
    twin = CameraModel(cam.K.copy(), list(cam.dist), (W, H), cam.rvec.reshape(3, 1), cam.tvec.copy(), "cam0")
    assert twin == cam
    assert cam.with_pose(np.zeros(3), np.zeros(3)) != cam
    assert not cam.with_pose(np.zeros(3), np.zeros(3)).has_extrinsics
    assert cam.has_extrinsics


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"K": np.eye(2)}, "K"),
        ({"K": np.diag([-800.0, 800.0, 1.0])}, "K"),
        ({"K": np.array([[800.0, 1.0, 511.5], [0.0, 800.0, 383.5], [0.0, 0.0, 1.0]])}, "K"),
        ({"K": np.full((3, 3), np.nan)}, "K"),
        ({"dist": np.zeros(6)}, "dist"),
        ({"dist": np.array([np.inf, 0, 0, 0])}, "dist"),
        ({"image_size": (1024, 0)}, "image_size"),
        ({"image_size": (1024.5, 768)}, "image_size"),
        ({"image_size": "1024x768"}, "image_size"),
        ({"rvec": np.zeros(4)}, "rvec"),
        ({"tvec": ["a", "b", "c"]}, "tvec"),
        ({"tvec": [0.0, np.nan, 0.0]}, "tvec"),
    ],
)
def test_invalid_models_are_rejected_naming_the_field(changes: dict, field: str) -> None:
    args = {"K": K, "dist": DIST14[:5], "image_size": (W, H)} | changes
    with pytest.raises(CalibrationError, match=rf"^{field}:"):
        CameraModel(**args)


def test_undistort_recovers_a_point_whose_pixel_lies_beyond_the_fold_radius() -> None:
    """A pincushion-then-barrel lens pushes a point just inside the fold out past it: Newton must not
    start where the Jacobian vanishes (found by the property test above, once, under load)."""
    cam = CameraModel(K, np.array([0.1657, 0.0, -0.003, -0.0028, -0.0656]), (W, H))
    r = 0.98 * min(cam.distortion.r_fold, 1.2)
    angle = np.deg2rad(-110)
    xy = np.array([[r * np.cos(angle), r * np.sin(angle)]])
    assert np.hypot(*cam.distortion.distort(xy)[0]) > cam.distortion.r_fold
    np.testing.assert_allclose(cam.undistort_pixels(cam.distort_normalised(xy)), xy, rtol=0, atol=1e-9)
