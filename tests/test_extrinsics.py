"""Camera poses in the world frame from floor fiducials, floor mapping errors, two-camera agreement.

Synthetic scenes: ArUco markers (or a ChArUco board) on the floor at surveyed positions, rendered
through two known cameras with distortion, blur and noise. The slow test runs the whole procedure
the lab runs (intrinsics from 25 board views per camera, then each pose from the floor markers)
and checks the figures the issue asks for.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration import synthetic as syn
from calibration.boards import Board, floor_board_pose
from calibration.camera import CameraModel, look_at
from calibration.check import check_markers, check_overlap_markers
from calibration.detect import detect
from calibration.errors import CalibrationError, PatternNotFound
from calibration.extrinsics import (
    detect_markers,
    fit_pose,
    overlap_agreement,
    pose_from_board,
    pose_from_markers,
    refine_marker_corners,
)
from calibration.intrinsics import IntrinsicsOptions, calibrate_views

SIZE = (800, 600)
K0 = np.array([[640.0, 0.0, 405.0], [0.0, 641.0, 296.0], [0.0, 0.0, 1.0]])
K1 = np.array([[652.0, 0.0, 398.0], [0.0, 652.5, 303.0], [0.0, 0.0, 1.0]])
D0 = np.array([-0.21, 0.075, 0.0006, -0.0004, -0.012])
D1 = np.array([-0.19, 0.06, -0.0003, 0.0005, -0.008])
H_CAM = 1.6
CAM0 = look_at(K0, D0, SIZE, eye=(0.6, 0.7, H_CAM), target=(0.65, 0.72, 0.0), name="cam0")
CAM1 = look_at(K1, D1, SIZE, eye=(1.45, 0.7, H_CAM), target=(1.4, 0.68, 0.0), name="cam1")
SURVEY = syn.marker_grid((0.0, 2.1), (0.05, 1.45), 0.35, 0.1)
MARKER_H = 0.05


def intrinsic(camera: CameraModel) -> CameraModel:
    """The camera without its pose (what an intrinsic calibration knows)."""
    return CameraModel(camera.K, camera.dist, camera.image_size, name=camera.name)


def rotation_angle_deg(a: CameraModel, b: CameraModel) -> float:
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(a.R @ b.R.T)[0])))


@pytest.fixture(scope="module")
def floor_images() -> dict[str, np.ndarray]:
    return {
        cam.name: syn.render_floor(SURVEY, cam, texel=0.001, blur_sigma=0.6, noise_sigma=2.0, rng=i, supersample=2)
        for i, cam in enumerate((CAM0, CAM1))
    }


def test_refined_marker_corners_beat_opencv_subpixel(floor_images: dict) -> None:
    img = floor_images["cam0"]
    found = detect_markers(img, SURVEY, name="cam0.png")
    assert found.ids.size >= 12 and found.corners.shape == (found.ids.size, 4, 2)
    by_id = SURVEY.by_id()
    truth = np.stack([syn.true_pixels(CAM0, by_id[int(i)].corners()) for i in found.ids])
    raw = np.sqrt(np.mean(np.sum((found.corners - truth) ** 2, axis=2)))
    refined = refine_marker_corners(img, intrinsic(CAM0), found.corners)
    fine = np.sqrt(np.mean(np.sum((refined - truth) ** 2, axis=2)))
    print(f"marker corners: OpenCV subpix {raw:.3f} px, edge fit {fine:.3f} px")
    assert fine < 0.12
    assert fine < 0.6 * raw
    assert refine_marker_corners(img, CAM0, np.empty((0, 4, 2))).shape == (0, 4, 2)


def test_no_markers_gives_correctly_shaped_empty_arrays() -> None:
    found = detect_markers(np.full((120, 160), 150, np.uint8), SURVEY)
    assert found.ids.shape == (0,) and found.corners.shape == (0, 4, 2)


@pytest.mark.parametrize("cam", [CAM0, CAM1], ids=["cam0", "cam1"])
def test_pose_from_markers_with_true_intrinsics(cam: CameraModel, floor_images: dict) -> None:
    result = pose_from_markers(intrinsic(cam), floor_images[cam.name], SURVEY, name=f"{cam.name}.png")
    err = result.held_out_errors_m
    print(f"{cam.name}: centre error {np.linalg.norm(result.camera.center - cam.center) * 1000:.3f} mm, "
          f"rms {result.rms_px:.3f} px, held-out rms {np.sqrt(np.mean(err**2)) * 1000:.3f} mm max {err.max() * 1000:.3f} mm")
    assert np.linalg.norm(result.camera.center - cam.center) < 0.002
    assert rotation_angle_deg(result.camera, cam) < 0.05
    assert result.rms_px < 0.15
    assert err.size == 4 * len(result.fit_groups)  # leave-one-out over every marker seen
    assert np.sqrt(np.mean(err**2)) < 0.0006 and err.max() < 0.0015
    assert result.summary()["held_out_points"] == err.size


def test_explicit_hold_out_is_left_out_of_the_fit(floor_images: dict) -> None:
    seen = pose_from_markers(intrinsic(CAM0), floor_images["cam0"], SURVEY).fit_groups
    hold = (seen[0], seen[len(seen) // 2], 999)
    result = pose_from_markers(intrinsic(CAM0), floor_images["cam0"], SURVEY, hold_out=hold)
    assert not set(hold) & set(result.fit_groups)
    assert sorted(set(result.held_out_groups.tolist())) == sorted(hold[:2])
    assert result.held_out_errors_m.shape == (8,)
    assert result.held_out_errors_m.max() < 0.0015
    assert any("999" in w for w in result.warnings)


def test_too_few_markers_names_the_image() -> None:
    blank = np.full((SIZE[1], SIZE[0]), 150, np.uint8)
    with pytest.raises(PatternNotFound, match="floor.png"):
        pose_from_markers(intrinsic(CAM0), blank, SURVEY, name="floor.png")


def test_pose_from_a_charuco_board_on_the_floor() -> None:
    board = Board("charuco", 9, 6, 0.06)
    pose = floor_board_pose(0.35, 0.95, math.radians(15))
    img = syn.render_board(board, CAM0, pose, blur_sigma=0.6, noise_sigma=2.0, rng=3, supersample=2)
    result = pose_from_board(intrinsic(CAM0), img, board, pose, name="board.png")
    err = result.held_out_errors_m
    print(f"floor board: centre error {np.linalg.norm(result.camera.center - CAM0.center) * 1000:.3f} mm, "
          f"held-out rms {np.sqrt(np.mean(err**2)) * 1000:.3f} mm")
    # one board covers a small part of the view: the pose is less certain than from markers spread
    # over the floor, but the floor under the board is mapped to a fraction of a millimetre
    assert np.linalg.norm(result.camera.center - CAM0.center) < 0.02
    assert err.size == result.n_points and np.sqrt(np.mean(err**2)) < 0.0005
    with pytest.raises(CalibrationError, match="ChArUco"):
        pose_from_board(intrinsic(CAM0), img, Board("chessboard", 9, 6, 0.06), pose)


def test_overlap_agreement_is_exact_for_exact_models_and_shows_the_height_error() -> None:
    gx, gy = np.meshgrid(np.linspace(0.8, 1.2, 9), np.linspace(0.4, 1.0, 7))
    world = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, MARKER_H)])
    assert CAM0.is_visible(world).all() and CAM1.is_visible(world).all()
    p0, p1 = syn.true_pixels(CAM0, world), syn.true_pixels(CAM1, world)
    assert overlap_agreement(CAM0, p0, CAM1, p1, z=MARKER_H).max() < 1e-9
    # mapped onto the floor instead of the marker plane, the two cameras disagree by about
    # h * baseline / (H - h) (VISION.md's e = h r / (H - h) for each camera)
    wrong = overlap_agreement(CAM0, p0, CAM1, p1, z=0.0)
    baseline = np.linalg.norm(CAM0.center[:2] - CAM1.center[:2])
    assert np.median(wrong) == pytest.approx(MARKER_H * baseline / (H_CAM - MARKER_H), rel=0.1)


def test_check_markers_and_overlap_on_rendered_images(floor_images: dict) -> None:
    posed = [pose_from_markers(intrinsic(c), floor_images[c.name], SURVEY).camera for c in (CAM0, CAM1)]
    res = check_markers(posed[0], floor_images["cam0"], SURVEY, name="cam0.png")
    assert res.rms_px < 0.15 and res.floor_errors_m.max() < 0.0015
    agree = check_overlap_markers(posed[0], floor_images["cam0"], posed[1], floor_images["cam1"], SURVEY)
    print(f"overlap on floor markers: {agree.distances_m.size} corners, max {agree.distances_m.max() * 1000:.3f} mm")
    assert agree.distances_m.size >= 16
    assert agree.distances_m.max() < 0.001


# --------------------------------------------------------------------- the whole procedure
BIG = (1024, 768)
TRUE_CAMERAS = (
    look_at(np.array([[820.0, 0.0, 518.0], [0.0, 818.0, 377.0], [0.0, 0.0, 1.0]]),
            np.array([-0.21, 0.08, 0.0006, -0.0004, -0.015]), BIG,
            eye=(0.9, 1.0, 2.0), target=(1.0, 1.05, 0.0), name="cam0"),
    look_at(np.array([[805.0, 0.0, 507.0], [0.0, 806.0, 388.0], [0.0, 0.0, 1.0]]),
            np.array([-0.19, 0.06, -0.0003, 0.0005, -0.01]), BIG,
            eye=(2.3, 1.0, 2.0), target=(2.2, 0.95, 0.0), name="cam1"),
)
VIEWS = 40
LAB_SURVEY = syn.marker_grid((0.1, 3.3), (0.2, 1.8), 0.4, 0.12)


@pytest.mark.slow
def test_whole_procedure_on_synthetic_lab() -> None:
    board = Board("charuco", 10, 7, 0.03)
    calibrated = []
    for i, truth in enumerate(TRUE_CAMERAS):
        lens = intrinsic(truth)
        poses = syn.random_board_poses(board, lens, VIEWS, rng=10 + i, partial=True, fill=(0.4, 0.8))
        dets = [
            detect(syn.render_board(board, lens, p, blur_sigma=0.7, noise_sigma=2.0, rng=100 * i + j, supersample=2),
                   board, name=f"{truth.name}-{j:02d}.png")
            for j, p in enumerate(poses)
        ]
        result = calibrate_views(dets, board, IntrinsicsOptions(point_outlier_factor=5.0))
        f_err = (result.K[0, 0] / truth.fx - 1, result.K[1, 1] / truth.fy - 1)
        print(f"{truth.name}: rms {result.rms_px:.4f} px, views {result.views_used}/{VIEWS}, "
              f"{result.points_rejected} outlier points dropped, "
              f"fx {100 * f_err[0]:+.3f} % fy {100 * f_err[1]:+.3f} %, dist {np.round(result.dist, 4)}")
        assert max(abs(e) for e in f_err) < 0.002
        xy = truth.undistort_pixels(np.column_stack([np.linspace(0, BIG[0] - 1, 50), np.linspace(0, BIG[1] - 1, 50)]))
        through_result = CameraModel(truth.K, result.dist, truth.image_size).distort_normalised(xy)
        shift = through_result - truth.distort_normalised(xy)
        print(f"  distortion recovered to {np.abs(shift).max():.3f} px along the image diagonal")
        assert np.abs(shift).max() < 0.2
        floor = syn.render_floor(LAB_SURVEY, truth, texel=0.001, blur_sigma=0.6, noise_sigma=2.0, rng=7 + i, supersample=2)
        posed = pose_from_markers(result.camera_model(truth.name), floor, LAB_SURVEY, name=f"{truth.name}-floor.png")
        e = posed.held_out_errors_m
        print(f"  pose: rms {posed.rms_px:.3f} px, held-out floor points rms {np.sqrt(np.mean(e**2)) * 1000:.3f} mm "
              f"max {e.max() * 1000:.3f} mm")
        calibrated.append(posed.camera)
    # image -> floor mapping at marker height, over the whole view
    gx, gy = np.meshgrid(np.linspace(-0.5, 4.0, 226), np.linspace(-0.5, 2.5, 151))
    world = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, MARKER_H)])
    visible = [t.is_visible(world, margin=10.0) for t in TRUE_CAMERAS]
    for truth, cam, vis in zip(TRUE_CAMERAS, calibrated, visible, strict=True):
        mapped = cam.image_to_plane(syn.true_pixels(truth, world[vis]), z=MARKER_H)
        err = np.linalg.norm(mapped[:, :2] - world[vis, :2], axis=1)
        print(f"{truth.name}: mapping at h = {MARKER_H} m over {vis.sum()} points of the view: "
              f"rms {np.sqrt(np.mean(err**2)) * 1000:.3f} mm, max {err.max() * 1000:.3f} mm")
        assert err.max() < 0.0005
    both = visible[0] & visible[1]
    agree = overlap_agreement(calibrated[0], syn.true_pixels(TRUE_CAMERAS[0], world[both]),
                              calibrated[1], syn.true_pixels(TRUE_CAMERAS[1], world[both]), z=MARKER_H)
    print(f"overlap: {both.sum()} points, rms {np.sqrt(np.mean(agree**2)) * 1000:.3f} mm, max {agree.max() * 1000:.3f} mm")
    assert agree.max() < 0.001


@settings(max_examples=30, deadline=None)
@given(
    x=st.floats(0.3, 1.8), y=st.floats(0.3, 1.2), height=st.floats(1.2, 3.0),
    dx=st.floats(-0.4, 0.4), dy=st.floats(-0.4, 0.4),
)
def test_fit_pose_is_exact_on_exact_pixels(x: float, y: float, height: float, dx: float, dy: float) -> None:
    truth = look_at(K0, D0, SIZE, eye=(x, y, height), target=(x + dx, y + dy, 0.0), name="t")
    corners = np.concatenate([m.corners() for m in SURVEY.markers])
    groups = np.repeat(SURVEY.ids, 4)
    seen = truth.is_visible(corners, margin=5.0)
    if seen.sum() < 8:
        return  # the camera sees too little of the survey for a pose: nothing to check
    rvec, tvec, rms = fit_pose(intrinsic(truth), corners[seen], syn.true_pixels(truth, corners[seen]), groups[seen],
                               squares=True)
    fitted = truth.with_pose(rvec, tvec)
    assert rms < 1e-4  # pixels: the solver's tolerance
    assert np.linalg.norm(fitted.center - truth.center) < 1e-5
