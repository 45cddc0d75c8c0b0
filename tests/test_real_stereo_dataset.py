"""Real data: another lab's two-camera rig and its asymmetric circle grid (4x11, 20 mm).

``../shared/datasets/stereo-circles-4x11/``: 25 pairs of 640x512 greyscale JPEGs. That lab's own
OpenCV calibration of the left camera (aspect ratio fixed, principal point fixed at the centre, no
tangential distortion) reported fx = fy = 522.8 px and an "average reprojection error" of 0.094 px.

What reproduces it (worked out here, asserted below): the 0.094 is the RMS over all points (what
``calibrateCamera`` returns), not the mean point error (0.078); and the lab's "centre" is
``(w / 2, h / 2) = (320, 256)``, the centre of an image spanning ``[0, w]``. Our own convention
puts the centre at ``((w - 1) / 2, (h - 1) / 2) = (319.5, 255.5)``: that gives fx 522.4 px (still
within 0.5 %) but an RMS of 0.0916 px, 2.5 % off.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calibration.boards import Board
from calibration.check import check_overlap_board
from calibration.detect import Detection, detect, read_image
from calibration.files import load_camera, load_camera_with_meta
from calibration.intrinsics import IntrinsicsOptions, calibrate_views
from calibration.stereo import relative_pose
from flocklab.cli import main

BOARD = Board("acircles", 4, 11, 0.020)
LAB_FX = 522.8
LAB_RMS = 0.094
LAB_OPTIONS = IntrinsicsOptions(
    fix_aspect_ratio=True, fix_principal_point=True, principal_point=(320.0, 256.0), zero_tangent_dist=True
)


@pytest.fixture(scope="module")
def dataset() -> Path:
    path = Path(__file__).resolve().parent.parent.parent / "shared" / "datasets" / "stereo-circles-4x11"
    if not path.is_dir():
        pytest.skip(f"real dataset not found at {path} (it lies in ../shared beside the repository)")
    return path


@pytest.fixture
def files(shared_dir: Path, dataset: Path) -> dict[str, list[Path]]:
    out = {side: sorted(dataset.glob(f"{side}*.jpg")) for side in ("left", "right")}
    assert len(out["left"]) == len(out["right"]) == 25
    return out


@pytest.fixture(scope="module")
def detections(dataset: Path) -> dict[str, list[Detection]]:
    out = {}
    for side in ("left", "right"):
        out[side] = [detect(read_image(f), BOARD, name=f.name) for f in sorted(dataset.glob(f"{side}*.jpg"))]
    return out


def test_grid_found_in_every_view_of_both_cameras(files: dict[str, list[Path]], detections: dict) -> None:
    for side in ("left", "right"):
        assert len(detections[side]) == 25
        for det in detections[side]:
            assert det.n_points == 44
            assert det.image_size == (640, 512)


@pytest.mark.parametrize("side", ["left", "right"])
def test_full_model_rms_at_most_0_08_px(side: str, files: dict, detections: dict) -> None:
    result = calibrate_views(detections[side], BOARD)
    print(f"{side}: rms {result.rms_px:.4f} px fx {result.K[0, 0]:.2f} fy {result.K[1, 1]:.2f} "
          f"cx {result.K[0, 2]:.2f} cy {result.K[1, 2]:.2f} dist {np.round(result.dist, 4)}")
    assert result.views_used == 25 and not result.rejected
    assert result.rms_px <= 0.08
    assert np.all(result.per_view_errors_px < 0.12)


def test_left_camera_reproduces_the_other_labs_result(files: dict, detections: dict) -> None:
    result = calibrate_views(detections["left"], BOARD, LAB_OPTIONS)
    print(f"lab constraints: fx {result.K[0, 0]:.3f} fy {result.K[1, 1]:.3f} rms {result.rms_px:.4f} "
          f"mean {result.mean_error_px:.4f}")
    assert result.K[0, 0] == result.K[1, 1]
    assert (result.K[0, 2], result.K[1, 2]) == (320.0, 256.0)
    assert result.dist[2] == 0 and result.dist[3] == 0
    assert result.K[0, 0] == pytest.approx(LAB_FX, rel=0.005)
    assert result.rms_px == pytest.approx(LAB_RMS, rel=0.005)
    # the lab's figure is the RMS, not the mean point error
    assert abs(result.mean_error_px / LAB_RMS - 1) > 0.1


def test_our_centre_convention_gives_the_same_focal_length(files: dict, detections: dict) -> None:
    ours = IntrinsicsOptions(fix_aspect_ratio=True, fix_principal_point=True, zero_tangent_dist=True)
    result = calibrate_views(detections["left"], BOARD, ours)
    assert (result.K[0, 2], result.K[1, 2]) == (319.5, 255.5)
    assert result.K[0, 0] == pytest.approx(LAB_FX, rel=0.005)
    assert abs(result.rms_px / LAB_RMS - 1) > 0.01  # not the lab's centre


def test_relative_pose_of_the_two_cameras(files: dict, detections: dict) -> None:
    cams = {s: calibrate_views(detections[s], BOARD).camera_model(s) for s in ("left", "right")}
    result = relative_pose(list(zip(detections["left"], detections["right"], strict=True)), cams["left"], cams["right"])
    print(f"relative pose: baseline {result.baseline_m * 1000:.2f} mm, rotation {result.angle_deg:.3f} deg, "
          f"T {np.round(result.T * 1000, 2)} mm, rms {result.rms_px:.4f} px")
    assert len(result.pairs) == 25
    # a side-by-side rig: the baseline lies along camera x, a few degrees of relative rotation
    assert 0.08 < result.baseline_m < 0.10
    assert abs(result.T[0]) > 10 * max(abs(result.T[1]), abs(result.T[2]))
    assert 1.0 < result.angle_deg < 6.0
    assert result.rms_px < 0.15
    # every pair alone agrees with the joint fit
    assert np.all(np.abs(result.per_pair_baseline_m - result.baseline_m) < 0.01)
    assert np.all(result.per_pair_angle_deg < 1.0)
    # with camera 1 posed in camera 0's frame, both put the board at the same place
    right = result.camera1_in_camera0_frame(cams["right"])
    images = [read_image(files[s][4]) for s in ("left", "right")]
    agree = check_overlap_board(cams["left"], images[0], right, images[1], BOARD)
    assert agree.distances_m.size == 44
    assert np.sqrt(np.mean(agree.distances_m**2)) < 0.002


def test_cli_on_the_real_dataset(files: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "left.yaml"
    code = main(["calibrate", "intrinsics", *map(str, files["left"]), "--pattern", "acircles", "--size", "4x11",
                 "--spacing", "20", "--fix-aspect-ratio", "--fix-principal-point", "320,256",
                 "--zero-tangent-dist", "-o", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["views_total"] == summary["views_used"] == 25
    assert summary["fx"] == summary["fy"] == pytest.approx(LAB_FX, rel=0.005)
    assert summary["rms"] == pytest.approx(LAB_RMS, rel=0.005)
    model, meta = load_camera_with_meta(out)
    assert model.image_size == (640, 512)
    assert meta.rms_px == pytest.approx(summary["rms"])
    assert meta.board is not None and meta.board.pattern == "acircles"
    assert {"fix_aspect_ratio", "fix_principal_point", "zero_tangent_dist"} <= set(meta.flags)
    # stereo through the CLI: camera 1 written with its pose in camera 0's frame
    right = tmp_path / "right.yaml"
    assert main(["calibrate", "intrinsics", *map(str, files["right"]), "--pattern", "acircles", "--size", "4x11",
                 "--spacing", "20", "-o", str(right)]) == 0
    capsys.readouterr()
    posed = tmp_path / "right-posed.yaml"
    assert main(["calibrate", "stereo", str(out), str(right), "--images0", *map(str, files["left"]),
                 "--images1", *map(str, files["right"]), "--pattern", "acircles", "--size", "4x11",
                 "--spacing", "20", "-o", str(posed), "--json"]) == 0
    stereo = json.loads(capsys.readouterr().out)
    assert 0.08 < stereo["baseline_m"] < 0.10 and stereo["pairs"] == 25
    assert load_camera(posed).has_extrinsics
    # and the two calibrations agree on where the board is, pair by pair
    assert main(["calibrate", "check", str(out), str(posed), str(files["left"][4]), str(files["right"][4]),
                 str(files["left"][11]), str(files["right"][11]), "--pattern", "acircles", "--size", "4x11",
                 "--spacing", "20", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["images"]) == 4 and all(e["rms"] < 0.25 for e in report["images"])
    assert len(report["agreement"]) == 2 and all(a["rms_mm"] < 2.0 for a in report["agreement"])
