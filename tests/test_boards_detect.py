"""Boards (object points, validation), the synthetic renderer, and detection in one image."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from calibration import synthetic as syn
from calibration.boards import Board, board_from_options, floor_board_pose
from calibration.camera import CameraModel
from calibration.detect import detect, draw_detection, read_image
from calibration.errors import CalibrationError, CalibrationFileError, PatternNotFound
from calibration.fiducials import FloorMarker, FloorSurvey, load_survey, save_survey

SIZE = (800, 600)
K = np.array([[700.0, 0.0, 402.0], [0.0, 701.0, 297.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.2, 0.07, 0.0005, -0.0004, -0.01])
CAMERA = CameraModel(K, DIST, SIZE)

BOARDS = {
    "chessboard": Board("chessboard", 9, 6, 0.025),
    "circles": Board("circles", 7, 6, 0.025),
    "acircles": Board("acircles", 4, 11, 0.02),
    "charuco": Board("charuco", 8, 6, 0.025),
}


def matched_errors(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Distance of each detected point to the nearest true point (detections have no fixed order
    for symmetric grids)."""
    dist, _ = cKDTree(truth).query(found)
    return dist


# ---------------------------------------------------------------------------- board geometry
def test_acircles_object_points_follow_opencv_sample_convention() -> None:
    b = Board("acircles", 4, 11, 0.02)
    pts = b.object_points
    assert pts.shape == (44, 3)
    for i in range(11):
        for j in range(4):
            np.testing.assert_allclose(pts[i * 4 + j], [(2 * j + i % 2) * 0.02, i * 0.02, 0.0])
    # spacing is the distance between rows; neighbours in a row are 2 s apart, diagonals s*sqrt(2)
    assert np.linalg.norm(pts[1] - pts[0]) == pytest.approx(0.04)
    assert np.linalg.norm(pts[4] - pts[0]) == pytest.approx(0.02 * math.sqrt(2))


def test_chessboard_and_circles_points_row_by_row() -> None:
    for kind in ("chessboard", "circles"):
        b = Board(kind, 5, 3, 0.03)
        pts = b.object_points
        assert pts.shape == (15, 3)
        np.testing.assert_allclose(pts[6], [0.03, 0.03, 0.0])
        assert np.all(pts[:, 2] == 0)


def test_charuco_points_are_opencv_chessboard_corners_by_id() -> None:
    b = Board("charuco", 5, 7, 0.04, marker=0.03)
    assert b.n_points == 4 * 6
    np.testing.assert_allclose(b.object_points, np.asarray(b.cv_board.getChessboardCorners()).reshape(-1, 3))
    assert b.cv_board.getLegacyPattern() is False


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        (dict(kind="hexagons", cols=4, rows=4, spacing=0.02), "kind"),
        (dict(kind="chessboard", cols=1, rows=6, spacing=0.02), "too small"),
        (dict(kind="chessboard", cols=9, rows=6, spacing=-0.02), "spacing"),
        (dict(kind="charuco", cols=5, rows=5, spacing=0.02, marker=0.03), "marker"),
        (dict(kind="chessboard", cols=9, rows=6, spacing=0.02, marker=0.01), "marker"),
        (dict(kind="charuco", cols=20, rows=20, spacing=0.02, dictionary="DICT_4X4_50"), "dictionary"),
    ],
)
def test_bad_boards_name_the_field(kwargs: dict[str, object], words: str) -> None:
    with pytest.raises(CalibrationError, match=words):
        Board(**kwargs)  # type: ignore[arg-type]


def test_board_from_options_parses_millimetres_and_size() -> None:
    b = board_from_options("charuco", "8x6", 25, marker_mm=18)
    assert (b.cols, b.rows, b.spacing, b.marker) == (8, 6, 0.025, pytest.approx(0.018))
    assert "charuco 8x6, 25 mm" in b.describe()
    with pytest.raises(CalibrationError, match="--size"):
        board_from_options("chessboard", "9by6", 25)


def test_floor_board_pose_is_a_rotation_with_z_into_the_floor() -> None:
    R, t = floor_board_pose(0.5, 0.2, math.radians(30))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0, 0, -1])
    np.testing.assert_allclose(R[:, 0], [math.cos(math.radians(30)), math.sin(math.radians(30)), 0])
    np.testing.assert_allclose(t, [0.5, 0.2, 0.0])


# ------------------------------------------------------------------------------ the renderer
@settings(max_examples=25, deadline=None)
@given(
    k1=st.floats(-0.4, 0.1, allow_subnormal=False), k2=st.floats(-0.1, 0.2, allow_subnormal=False),
    p1=st.floats(-0.003, 0.003, allow_subnormal=False), p2=st.floats(-0.003, 0.003, allow_subnormal=False),
    k3=st.floats(-0.05, 0.05, allow_subnormal=False),
)
def test_renderer_rays_are_exact_undistortions(k1: float, k2: float, p1: float, p2: float, k3: float) -> None:
    # every sub-pixel sample's ray, pushed back through OpenCV's own projection, lands on its sample
    K = np.array([[300.0, 0, 79.5], [0, 300.0, 59.5], [0, 0, 1]])
    dist = np.array([k1, k2, p1, p2, k3])
    try:
        rays = syn.camera_rays(K, dist, (160, 120), 2)
    except CalibrationError:
        return  # beyond the fold of the polynomial: refused, never wrong
    offsets = np.array([-0.25, 0.25])
    uu, vv = np.meshgrid((np.arange(160)[:, None] + offsets).ravel(), (np.arange(120)[:, None] + offsets).ravel())
    xy = rays.reshape(-1, 2).astype(np.float64)
    img, _ = cv2.projectPoints(np.column_stack([xy, np.ones(len(xy))]), np.zeros(3), np.zeros(3), K, dist)
    # float32 rays: 1e-7 relative in normalised units is about 1e-4 px here
    np.testing.assert_allclose(img.reshape(-1, 2), np.column_stack([uu.ravel(), vv.ravel()]), atol=2e-3)


def test_board_texture_edges_lie_where_the_board_says() -> None:
    b = Board("chessboard", 5, 4, 0.03)
    tex, affine = syn.board_texture(b, texel=0.0005)
    inv = cv2.invertAffineTransform(affine)
    # the square edge at board x = 0 crosses the middle grey level exactly there
    v = int(round(inv[1, 1] * 0.015 + inv[1, 2]))
    row = tex[v].astype(float)
    u_edge = inv[0, 0] * 0.0 + inv[0, 2]
    lo, hi = int(math.floor(u_edge)), int(math.ceil(u_edge))
    level = (20 + 235) / 2
    crossing = lo + (level - row[lo]) / (row[hi] - row[lo])
    assert crossing == pytest.approx(u_edge, abs=0.02)


@pytest.fixture(scope="module")
def rendered() -> dict[str, list[tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]]]:
    out = {}
    for kind, board in BOARDS.items():
        poses = syn.random_board_poses(board, CAMERA, 3, rng=7)
        out[kind] = [
            (syn.render_board(board, CAMERA, p, blur_sigma=0.7, noise_sigma=2.0, rng=i, supersample=2), p)
            for i, p in enumerate(poses)
        ]
    return out


@pytest.mark.parametrize("kind", list(BOARDS))
def test_detection_matches_the_rendered_truth(kind: str, rendered: dict) -> None:
    board = BOARDS[kind]
    for k, (image, pose) in enumerate(rendered[kind]):
        det = detect(image, board, name=f"view{k}.png")
        assert det.image_size == SIZE
        assert det.image_points.shape == (det.n_points, 2)
        assert det.object_points.shape == (det.n_points, 3)
        if kind != "charuco":
            assert det.n_points == board.n_points
        truth = syn.true_pixels(CAMERA, det.object_points @ pose[0].T + pose[1])
        err = matched_errors(det.image_points, syn.true_pixels(CAMERA, board.object_points @ pose[0].T + pose[1]))
        assert np.sqrt(np.mean(err**2)) < 0.15, kind
        if kind in ("chessboard", "acircles", "charuco"):
            # these boards fix their orientation: the points come back in the board's own order
            np.testing.assert_allclose(det.image_points, truth, atol=0.8)


def test_charuco_partial_view_gives_the_visible_corners_by_id() -> None:
    board = BOARDS["charuco"]
    poses = syn.random_board_poses(board, CAMERA, 6, rng=3, partial=True, fill=(0.6, 0.9))
    partial = 0
    for i, pose in enumerate(poses):
        img = syn.render_board(board, CAMERA, pose, blur_sigma=0.6, noise_sigma=1.0, rng=i, supersample=2)
        det = detect(img, board, name=f"p{i}")
        truth = syn.true_pixels(CAMERA, det.object_points @ pose[0].T + pose[1])
        assert np.median(np.linalg.norm(det.image_points - truth, axis=1)) < 0.15
        partial += det.n_points < board.n_points
    assert partial >= 1


@pytest.mark.parametrize("kind", list(BOARDS))
def test_pattern_not_found_names_the_image(kind: str) -> None:
    blank = np.full((480, 640), 128, dtype=np.uint8)
    with pytest.raises(PatternNotFound, match="blank.png"):
        detect(blank, BOARDS[kind], name="blank.png")


def test_detect_accepts_bgr_and_rejects_other_types(rendered: dict) -> None:
    image, _ = rendered["acircles"][0]
    bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    a = detect(image, BOARDS["acircles"])
    b = detect(bgr, BOARDS["acircles"])
    np.testing.assert_allclose(a.image_points, b.image_points)
    with pytest.raises(CalibrationError, match="8-bit"):
        detect(image.astype(np.float32), BOARDS["acircles"], name="float.png")


def test_draw_detection_and_read_image(tmp_path: Path, rendered: dict) -> None:
    image, _ = rendered["chessboard"][0]
    det = detect(image, BOARDS["chessboard"])
    drawn = draw_detection(image, det, BOARDS["chessboard"])
    assert drawn.shape == (*image.shape, 3)
    assert np.any(drawn[..., 0] != drawn[..., 2])  # colour was drawn
    cross = draw_detection(image, None, BOARDS["chessboard"])
    assert cross[0, 0, 2] == 255 and cross[0, 0, 0] == 0
    path = tmp_path / "v.png"
    cv2.imwrite(str(path), image)
    np.testing.assert_array_equal(read_image(path), image)
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(CalibrationError, match="bad.png"):
        read_image(tmp_path / "bad.png")


# -------------------------------------------------------------------------- the marker survey
def test_marker_corners_in_aruco_order_seen_from_above() -> None:
    m = FloorMarker(3, 1.0, 2.0, 0.1)
    c = m.corners()
    np.testing.assert_allclose(c[0], [0.95, 2.05, 0.0])  # top-left: -x, +y
    np.testing.assert_allclose(c[2], [1.05, 1.95, 0.0])
    turned = FloorMarker(3, 1.0, 2.0, 0.1, math.pi / 2).corners()
    np.testing.assert_allclose(turned[0], [0.95, 1.95, 0.0], atol=1e-12)


def test_survey_file_round_trip_and_errors(tmp_path: Path) -> None:
    survey = FloorSurvey("DICT_4X4_50", (FloorMarker(1, 0.1, 0.2, 0.08), FloorMarker(7, 1.5, 0.25, 0.1, 0.3)))
    path = tmp_path / "survey.toml"
    save_survey(path, survey)
    back = load_survey(path)
    assert back.dictionary == survey.dictionary
    for a, b in zip(back.markers, survey.markers, strict=True):
        assert a.id == b.id
        np.testing.assert_allclose([a.x, a.y, a.size, a.yaw], [b.x, b.y, b.size, b.yaw], rtol=1e-5)
    bad = tmp_path / "bad.toml"
    bad.write_text('size_mm = 100\n[[marker]]\nid = 2\nx_mm = 10\n')
    with pytest.raises(CalibrationFileError) as exc:
        load_survey(bad)
    assert exc.value.field == "marker[0].y_mm" and "bad.toml" in str(exc.value)
    bad.write_text('dictionary = "DICT_9X9"\n[[marker]]\nid = 2\nx_mm = 1\ny_mm = 1\nsize_mm = 5\n')
    with pytest.raises(CalibrationFileError, match="dictionary"):
        load_survey(bad)
    bad.write_text('[[marker]]\nid = 2\nx_mm = 1\ny_mm = 1\nsize_mm = 5\n[[marker]]\nid = 2\nx_mm = 3\ny_mm = 1\nsize_mm = 5\n')
    with pytest.raises(CalibrationFileError, match="duplicate"):
        load_survey(bad)
    bad.write_text("not toml [")
    with pytest.raises(CalibrationFileError, match="TOML"):
        load_survey(bad)


def test_charuco_texture_corners_lie_where_the_board_says() -> None:
    board = BOARDS["charuco"]
    tex, affine = syn.board_texture(board)
    det = detect(tex, board, name="texture")
    assert det.n_points == board.n_points
    inv = cv2.invertAffineTransform(affine)
    expected = det.object_points[:, :2] @ inv[:, :2].T + inv[:, 2]
    assert np.abs(det.image_points - expected).max() < 0.1
