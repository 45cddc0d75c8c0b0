"""Frames of another size than their camera's calibration are refused, never tracked (issue 11)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.files import save_camera
from calibration.image_io import read_image_file, write_image_file
from flocklab.cli import main
from vision.errors import SourceError, VisionError
from vision.frames import Frame
from vision.markers import default_markers
from vision.rig import synthetic_rig
from vision.sources import ImageFolderSource, ReplaySource, VideoFileSource
from vision.tracker import Tracker

CAMS = synthetic_rig()
W, H = CAMS[0].image_size


def _folder(path: Path, size: tuple[int, int], n: int = 2) -> Path:
    path.mkdir()
    for k in range(n):
        write_image_file(path / f"{k:04d}.png", np.full((size[1], size[0], 3), 40 + k, np.uint8))
    return path


def test_image_folder_refuses_cropped_frames_naming_the_file_and_both_sizes(tmp_path: Path) -> None:
    folder = _folder(tmp_path / "cam0", (900, 700))
    with ImageFolderSource(folder, period=0.1, image_size=(W, H)) as src, pytest.raises(SourceError) as exc:
        src.read()
    assert exc.value.source == str(folder / "0000.png")
    assert "900x700" in str(exc.value) and f"{W}x{H}" in str(exc.value)
    with ImageFolderSource(_folder(tmp_path / "ok", (W, H)), period=0.1, image_size=(W, H)) as src:
        assert src.read() is not None


def test_video_refuses_frames_of_another_size(tmp_path: Path) -> None:
    path = tmp_path / "cam0.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 240))
    for _ in range(2):
        writer.write(np.zeros((240, 320, 3), np.uint8))
    writer.release()
    with VideoFileSource(path, image_size=(W, H)) as src, pytest.raises(SourceError, match=f"320x240.*{W}x{H}") as exc:
        src.read()
    assert str(path) in exc.value.source


def test_dataset_frames_are_checked_against_the_dataset_calibration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    assert main(["render", "-o", str(out), "--robots", "3", "--frames", "2"]) == 0
    frame = sorted((out / "frames" / "cam1").iterdir())[1]
    image = read_image_file(frame)
    write_image_file(frame, image[:700, :900])
    capsys.readouterr()
    assert main(["track", "--source", str(out), "--json-lines"]) == 1
    err = capsys.readouterr().err
    assert str(frame) in err and "900x700" in err and f"{W}x{H}" in err
    src = ReplaySource(out, "cam1")
    src.read()
    with pytest.raises(SourceError):
        src.read()


def test_track_cli_refuses_a_cropped_image_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    calibs = []
    for cam in CAMS:
        save_camera(tmp_path / f"{cam.name}.yaml", cam)
        calibs.append(str(tmp_path / f"{cam.name}.yaml"))
    a = _folder(tmp_path / "a", (W, H))
    b = _folder(tmp_path / "b", (900, 700))
    (tmp_path / "m.toml").write_text((Path(__file__).parent.parent / "flocklab/configs/markers-7.toml").read_text())
    code = main(["track", "--calib", *calibs, "--markers", str(tmp_path / "m.toml"), "--source", str(a), str(b)])
    assert code == 1
    err = capsys.readouterr().err
    assert "900x700" in err and f"{W}x{H}" in err and str(b) in err


def test_tracker_refuses_a_frame_of_another_size() -> None:
    tracker = Tracker(list(CAMS), default_markers(3))
    frames = [Frame(np.zeros((H, W, 3), np.uint8), 0.0, c.name, 0) for c in CAMS]
    tracker.process(frames)
    frames[1] = Frame(np.zeros((700, 900, 3), np.uint8), 0.1, CAMS[1].name, 1)
    with pytest.raises(VisionError, match=f"900x700.*{W}x{H}"):
        tracker.process(frames)


def test_non_utf8_file_names_are_read_and_written(tmp_path: Path) -> None:
    """cv2.imread / imwrite crash the process on such a name; the package goes through bytes."""
    name = tmp_path / os.fsdecode(b"l\xe9ft01.png")
    image = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    write_image_file(name, image)
    assert np.array_equal(read_image_file(name), image)
    with ImageFolderSource(tmp_path, period=0.1) as src:
        assert np.array_equal(src.read().image, image)
    video = tmp_path / os.fsdecode(b"v\xe9deo.avi")
    video.write_bytes(b"not a video")
    with pytest.raises(SourceError, match="not UTF-8"):
        VideoFileSource(video)
