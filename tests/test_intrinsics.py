"""Intrinsic calibration on boards rendered through a known camera (distortion, blur, noise)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration import synthetic as syn
from calibration.boards import Board
from calibration.camera import CameraModel
from calibration.detect import Detection, detect
from calibration.errors import CalibrationError
from calibration.files import load_camera_with_meta, save_camera
from calibration.intrinsics import IntrinsicsOptions, calibrate_images, calibrate_views, coverage_grid

SIZE = (800, 600)
TRUTH = CameraModel(
    np.array([[640.0, 0.0, 405.0], [0.0, 641.0, 296.0], [0.0, 0.0, 1.0]]),
    np.array([-0.21, 0.075, 0.0006, -0.0004, -0.012]),
    SIZE,
)
BOARD = Board("charuco", 10, 7, 0.025)


def distortion_field_error(model: CameraModel, truth: CameraModel, margin: float = 10.0) -> float:
    """Largest difference, pixels, between the lens distortion (displacement of each point from
    its ideal pinhole position) of two models, over a grid of points filling the truth's image."""
    w, h = truth.image_size
    u, v = np.meshgrid(np.linspace(margin, w - 1 - margin, 41), np.linspace(margin, h - 1 - margin, 31))
    xy = truth.undistort_pixels(np.column_stack([u.ravel(), v.ravel()]))
    # the same ideal points through both lenses (and the truth's K): the difference, in pixels
    through_model = CameraModel(truth.K, model.dist, truth.image_size).distort_normalised(xy)
    return float(np.abs(through_model - truth.distort_normalised(xy)).max())


@pytest.fixture(scope="module")
def views() -> list[tuple[np.ndarray, Detection]]:
    poses = syn.random_board_poses(BOARD, TRUTH, 14, rng=21, partial=True, fill=(0.4, 0.8))
    out = []
    for i, pose in enumerate(poses):
        img = syn.render_board(BOARD, TRUTH, pose, blur_sigma=0.7, noise_sigma=2.0, rng=i, supersample=2)
        out.append((img, detect(img, BOARD, name=f"view{i:02d}.png")))
    return out


def test_recovers_the_camera(views: list) -> None:
    result = calibrate_views([d for _, d in views], BOARD)
    print(f"rms {result.rms_px:.4f} fx {result.K[0, 0]:.2f} fy {result.K[1, 1]:.2f} "
          f"c {result.K[0, 2]:.2f} {result.K[1, 2]:.2f} dist {np.round(result.dist, 4)}")
    assert result.rms_px < 0.15
    assert result.K[0, 0] == pytest.approx(TRUTH.fx, rel=0.002)
    assert result.K[1, 1] == pytest.approx(TRUTH.fy, rel=0.002)
    assert result.K[0, 2] == pytest.approx(TRUTH.cx, abs=1.0)
    assert result.K[1, 2] == pytest.approx(TRUTH.cy, abs=1.0)
    assert result.dist[0] == pytest.approx(TRUTH.dist[0], abs=0.01)
    assert distortion_field_error(result.camera_model(), TRUTH) < 0.15
    # a strongly foreshortened ChArUco view can carry a few corners off by ~1 px: rejected, named
    assert result.views_total == 14 and result.views_used + len(result.rejected) == 14
    assert result.views_used >= 12
    n = result.views_used
    assert result.per_view_errors_px.shape == (n,)
    assert result.rvecs.shape == result.tvecs.shape == (n, 3)
    assert result.mean_error_px < result.rms_px


def test_an_outlier_view_is_rejected_and_named(views: list) -> None:
    dets = [d for _, d in views]
    rng = np.random.default_rng(5)
    bad = dataclasses.replace(dets[3], image_points=dets[3].image_points + rng.normal(0, 2.0, dets[3].image_points.shape))
    dets[3] = bad
    result = calibrate_views(dets, BOARD)
    assert "view03.png" in [name for name, _ in result.rejected]
    assert result.rejected[0][0] == "view03.png"  # the worst goes first
    assert "view03.png" not in result.views
    assert any("rejected view03.png" in w for w in result.warnings)
    assert result.K[0, 0] == pytest.approx(TRUTH.fx, rel=0.003)
    assert "view03.png" in result.meta().views_rejected


def test_coverage_warning_names_the_empty_cells(views: list) -> None:
    dets = [d for _, d in views]
    full = calibrate_views(dets, BOARD)
    assert full.coverage.all() and not any("coverage" in w for w in full.warnings)
    # keep only the corners each view shows in the left half of the image (ChArUco corners are
    # identified one by one, so a part of a view is still a valid view)
    left = []
    for d in dets:
        keep = d.image_points[:, 0] < SIZE[0] / 2 - 1
        if keep.sum() >= 8:
            left.append(dataclasses.replace(d, image_points=d.image_points[keep],
                                            object_points=d.object_points[keep], ids=d.ids[keep]))
    assert len(left) >= 6
    half = calibrate_views(left, BOARD)
    np.testing.assert_array_equal(half.coverage, coverage_grid(left, SIZE, (4, 4)))
    assert not half.coverage[:, 2:].any() and half.coverage[:, :2].any()
    warning = next(w for w in half.warnings if w.startswith("coverage"))
    assert "r0c3" in warning and "r3c2" in warning and "r0c0" not in warning


def test_model_constraints(views: list) -> None:
    dets = [d for _, d in views]
    opts = IntrinsicsOptions(fix_aspect_ratio=True, fix_principal_point=True, zero_tangent_dist=True, radial=2)
    result = calibrate_views(dets, BOARD, opts)
    assert result.K[0, 0] == result.K[1, 1]
    assert (result.K[0, 2], result.K[1, 2]) == ((SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2)
    assert result.dist.shape == (5,)
    assert np.all(result.dist[2:] == 0)
    assert result.options.names() == ("fix_aspect_ratio", "fix_principal_point", "zero_tangent_dist", "radial_2")
    aspect = calibrate_views(dets, BOARD, IntrinsicsOptions(fix_aspect_ratio=True))
    assert aspect.K[0, 0] == aspect.K[1, 1] and aspect.K[0, 0] == pytest.approx(TRUTH.fx, rel=0.003)
    pp = calibrate_views(dets, BOARD, IntrinsicsOptions(fix_principal_point=True, principal_point=(400.0, 300.0)))
    assert (pp.K[0, 2], pp.K[1, 2]) == (400.0, 300.0)
    rational = calibrate_views(dets, BOARD, IntrinsicsOptions(radial=6))
    assert rational.dist.shape == (8,) and "rational_model" in rational.options.names()
    assert rational.rms_px <= result.rms_px
    none = calibrate_views(dets, BOARD, IntrinsicsOptions(radial=0, zero_tangent_dist=True))
    assert np.all(none.dist == 0) and none.rms_px > 1.0  # this lens is far from a pinhole


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        (dict(radial=7), "radial"),
        (dict(principal_point=(1.0, 2.0)), "principal_point"),
        (dict(outlier_factor=1.0), "outlier_factor"),
        (dict(min_views=2), "min_views"),
    ],
)
def test_bad_options_name_the_field(kwargs: dict, word: str) -> None:
    with pytest.raises(CalibrationError, match=word):
        IntrinsicsOptions(**kwargs)


def test_too_few_views_is_an_error(views: list) -> None:
    with pytest.raises(CalibrationError, match="at least 4 views"):
        calibrate_views([d for _, d in views][:3], BOARD, not_found=("a.png",))


def test_folder_of_images_with_annotations(views: list, tmp_path: Path) -> None:
    folder = tmp_path / "images"
    folder.mkdir()
    for i, (img, _) in enumerate(views[:8]):
        cv2.imwrite(str(folder / f"view{i:02d}.png"), img)
    cv2.imwrite(str(folder / "empty.png"), np.full((SIZE[1], SIZE[0]), 90, np.uint8))
    (folder / "notes.txt").write_text("not an image")
    calls: list[tuple[int, int]] = []
    annotate = tmp_path / "annotated"
    result = calibrate_images(folder, BOARD, annotate_dir=annotate, progress=lambda d, t: calls.append((d, t)))
    assert result.views_total == 9 and result.views_used + len(result.rejected) == 8
    assert result.not_found == ("empty.png",)
    assert sorted(p.name for p in annotate.iterdir()) == sorted([f"view{i:02d}.png" for i in range(8)] + ["empty.png"])
    assert calls[-1] == (9, 9)
    assert any("not found in 1 view(s): empty.png" in w for w in result.warnings)
    # the file written from it loads back with its residuals and board
    path = tmp_path / "cam.yaml"
    save_camera(path, result.camera_model("cam0"), result.meta())
    model, meta = load_camera_with_meta(path, image_size=SIZE)
    np.testing.assert_allclose(model.K, result.K)
    assert meta.rms_px == pytest.approx(result.rms_px)
    assert meta.views == result.views and "empty.png" in meta.views_rejected
    assert meta.board is not None and meta.board.pattern == "charuco"


def test_images_of_two_sizes_name_the_odd_one(views: list, tmp_path: Path) -> None:
    files = []
    for i, (img, _) in enumerate(views[:5]):
        files.append(tmp_path / f"v{i}.png")
        cv2.imwrite(str(files[-1]), img)
    small = cv2.resize(views[5][0], (640, 480))
    files.append(tmp_path / "small.png")
    cv2.imwrite(str(files[-1]), small)
    try:
        detect(small, BOARD)
    except CalibrationError:
        pytest.skip("the shrunken view lost the board; nothing to compare")
    with pytest.raises(CalibrationError, match="small.png: image size 640x480"):
        calibrate_images(files, BOARD)


def test_outlier_points_are_dropped_when_asked(views: list) -> None:
    dets = [d for _, d in views]
    moved = dets[2].image_points.copy()
    moved[[0, 5, 9]] += [1.5, -1.2]
    dets[2] = dataclasses.replace(dets[2], image_points=moved)
    kept = calibrate_views(dets, BOARD, IntrinsicsOptions(point_outlier_factor=5.0))
    assert kept.points_rejected >= 3
    assert "view02.png" in kept.views
    assert any("dropped" in w and "point" in w for w in kept.warnings)
    assert kept.summary()["points_rejected"] == kept.points_rejected
    assert kept.K[0, 0] == pytest.approx(TRUTH.fx, rel=0.002)
    plain = calibrate_views(dets, BOARD)
    assert plain.points_rejected == 0
    assert kept.rms_px < plain.rms_px
