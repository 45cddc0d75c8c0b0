"""Outputs are checked before the work, never replace an input, and computed work is never lost (issue 11)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration import synthetic as syn
from calibration.boards import Board
from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.files import load_camera, save_camera
from calibration.image_io import write_image_file
from calibration.intrinsics import calibrate_images
from calibration.text_files import write_text_atomic
from flocklab.cli import CliError, main
from flocklab.outputs import write_or_rescue

SIZE = (640, 480)
K = np.array([[520.0, 0.0, 322.0], [0.0, 521.0, 238.0], [0.0, 0.0, 1.0]])
LENS = CameraModel(K, np.zeros(5), SIZE, name="cam0")
BOARD = Board("charuco", 8, 6, 0.03)
BOARD_ARGS = ["--pattern", "charuco", "--size", "8x6", "--spacing", "30"]


@pytest.fixture(scope="module")
def views(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("views")
    for i, pose in enumerate(syn.random_board_poses(BOARD, LENS, 6, rng=3, partial=True, fill=(0.4, 0.8))):
        img = syn.render_board(BOARD, LENS, pose, blur_sigma=0.7, noise_sigma=1.0, rng=i, supersample=2)
        write_image_file(folder / f"left{i:02d}.png", img)
    return folder


def test_output_that_is_an_input_image_is_refused_before_the_work(views: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = views / "left01.png"
    before = target.read_bytes()
    files = sorted(str(p) for p in views.glob("*.png"))
    assert main(["calibrate", "intrinsics", *files, *BOARD_ARGS, "-o", str(target), "--force"]) == 2
    err = capsys.readouterr().err
    assert "-o" in err and str(target) in err and "one of the inputs" in err
    assert target.read_bytes() == before


def test_existing_output_needs_force(views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cam.yaml"
    out.write_text("keep me\n")
    assert main(["calibrate", "intrinsics", str(views), *BOARD_ARGS, "-o", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_text() == "keep me\n"
    assert main(["calibrate", "intrinsics", str(views), *BOARD_ARGS, "-o", str(out), "--force"]) == 0
    assert load_camera(out).fx == pytest.approx(520.0, rel=0.01)


def test_unwritable_output_is_refused_before_the_work(views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for out in (tmp_path / "nodir" / "cam.yaml", tmp_path):
        assert main(["calibrate", "intrinsics", str(views), *BOARD_ARGS, "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert "-o" in err and str(out) in err and "rms" not in capsys.readouterr().out


def test_annotate_folder_that_cannot_be_made_is_an_option_error(views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "intrinsics", str(views), *BOARD_ARGS, "-o", str(tmp_path / "c.yaml"),
                 "--annotate", "/proc/x"]) == 2
    err = capsys.readouterr().err
    assert "--annotate /proc/x" in err and err.count("\n") == 1


def test_nan_principal_point_names_the_option(views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "intrinsics", str(views), *BOARD_ARGS, "-o", str(tmp_path / "c.yaml"),
                 "--fix-principal-point", "nan,nan"]) == 2
    err = capsys.readouterr().err
    assert "--fix-principal-point" in err and err.count("\n") == 1


def test_a_result_that_cannot_be_written_is_rescued(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = "camera_name: cam0\n"
    with pytest.raises(CliError, match="saved to") as exc:
        write_or_rescue("/dev/full", text, lambda: Path("/dev/full").write_text(text), option="-o")
    assert exc.value.exit_code == 1
    rescued = Path(str(exc.value).rsplit("saved to ", 1)[1].split(" instead")[0])
    try:
        assert rescued.read_text() == text
    finally:
        rescued.unlink()


def test_identical_views_are_refused_naming_the_duplicates(views: Path, tmp_path: Path) -> None:
    one = sorted(views.glob("*.png"))[0]
    with pytest.raises(CalibrationError, match="distinct views") as exc:
        calibrate_images([one] * 5, BOARD)
    assert str(one.name) in str(exc.value) or str(one) in str(exc.value)
    # a static video: the same view with a little sensor noise
    frames = []
    img = cv2.imread(str(one), cv2.IMREAD_GRAYSCALE)
    rng = np.random.default_rng(0)
    for k in range(5):
        noisy = np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)
        write_image_file(tmp_path / f"still{k}.png", noisy)
        frames.append(tmp_path / f"still{k}.png")
    with pytest.raises(CalibrationError, match="distinct views.*still1.png"):
        calibrate_images(frames, BOARD)


def test_identical_views_on_the_command_line(views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one = str(sorted(views.glob("*.png"))[0])
    assert main(["calibrate", "intrinsics", *[one] * 5, *BOARD_ARGS, "-o", str(tmp_path / "c.yaml")]) == 2
    assert "distinct views" in capsys.readouterr().err and not (tmp_path / "c.yaml").exists()


def test_atomic_writes_keep_the_mode_or_take_the_umask_default(tmp_path: Path) -> None:
    new = tmp_path / "new.yaml"
    old_mask = os.umask(0o022)
    try:
        write_text_atomic(new, "a\n")
        assert stat.S_IMODE(new.stat().st_mode) == 0o644
        new.chmod(0o640)
        write_text_atomic(new, "b\n")
        assert stat.S_IMODE(new.stat().st_mode) == 0o640 and new.read_text() == "b\n"
        save_camera(tmp_path / "cam.yaml", LENS)
        assert stat.S_IMODE((tmp_path / "cam.yaml").stat().st_mode) == 0o644
    finally:
        os.umask(old_mask)
