"""Frame sources: real video files, image folders, OpenCV devices, synthetic and replayed frames."""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest

from flocklab.scenes import random_walk
from vision.dataset import format_rig, frame_name, load_dataset, save_cameras, truth_line
from vision.degrade import Degradations
from vision.errors import DatasetError, SourceError
from vision.frames import Frame
from vision.markers import default_markers
from vision.render import Renderer
from vision.rig import synthetic_rig
from vision.sources import FrameSource, ImageFolderSource, OpenCVDeviceSource, ReplaySource, VideoFileSource
from vision.synthetic_sources import SyntheticSource, synthetic_sources

MARKERS = default_markers(7)
CAMS = synthetic_rig()


def _pattern(k: int, size: tuple[int, int] = (320, 240)) -> np.ndarray:
    """A frame whose content says which frame it is (a bright square moving with k)."""
    img = np.full((size[1], size[0], 3), 60, np.uint8)
    cv2.rectangle(img, (10 + 12 * k, 40), (50 + 12 * k, 80), (20, 200, 240), -1)
    return img


def _write_video(path: Path, n: int, size: tuple[int, int] = (320, 240), fps: float = 10.0) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for k in range(n):
        writer.write(_pattern(k, size))
    writer.release()


def test_video_file_source_reads_a_real_mjpg_avi(tmp_path: Path) -> None:
    path = tmp_path / "cam0.avi"
    _write_video(path, 6)
    with VideoFileSource(path, camera="cam0", start_time=5.0) as src:
        assert isinstance(src, FrameSource)
        frames = list(src)
    assert [f.index for f in frames] == list(range(6))
    assert [f.timestamp for f in frames] == pytest.approx([5.0 + 0.1 * k for k in range(6)])
    for k, f in enumerate(frames):
        assert f.image.shape == (240, 320, 3) and f.image.dtype == np.uint8 and f.camera == "cam0"
        assert np.abs(f.image.astype(int) - _pattern(k)).mean() < 3.0  # MJPG is lossy
        square = np.flatnonzero(f.image[60, :, 2] > 150)
        assert (square.min(), square.max()) == (10 + 12 * k, 50 + 12 * k)  # and this is frame k
    assert src.read() is None


def test_video_file_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="no such video file") as exc:
        VideoFileSource(tmp_path / "missing.avi")
    assert exc.value.source.endswith("missing.avi")
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video at all" * 100)
    with pytest.raises(SourceError, match="junk.avi"):
        VideoFileSource(junk)


def test_device_source_errors_name_the_device(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="camera 97: cannot be opened"):
        OpenCVDeviceSource(97)
    with pytest.raises(SourceError, match="camera 98: cannot be opened"):
        OpenCVDeviceSource("98")
    with pytest.raises(SourceError, match="/dev/video-none"):
        OpenCVDeviceSource("/dev/video-none")


def test_device_source_reads_what_opencv_opens_and_checks_the_size(tmp_path: Path) -> None:
    """A path OpenCV opens (here a real video file standing in for a device node)."""
    path = tmp_path / "dev.avi"
    _write_video(path, 3, size=(1024, 768))
    clock = itertools.count(100.0, 0.1)
    src = OpenCVDeviceSource(path, camera="cam1", exposure_s=0.02, clock=lambda: next(clock))
    assert set(src.locked) == {"exposure", "white_balance"}
    frames = list(src)
    src.close()
    assert len(frames) == 3 and frames[0].camera == "cam1" and frames[0].size == (1024, 768)
    assert frames[0].timestamp == pytest.approx(100.0 - 0.01)  # mid-exposure
    with pytest.raises(SourceError, match=r"delivers 1024x768 images, not the 640x480"):
        OpenCVDeviceSource(path, width=640, height=480).read()


def test_image_folder_with_period_sidecar_and_glob(tmp_path: Path) -> None:
    for k in (2, 0, 1):
        cv2.imwrite(str(tmp_path / f"f{k:03d}.png"), _pattern(k))
    (tmp_path / "notes.txt").write_text("not an image")
    src = ImageFolderSource(tmp_path, period=0.5, start_time=1.0, camera="cam1")
    assert len(src) == 3
    frames = list(src)
    assert [f.timestamp for f in frames] == [1.0, 1.5, 2.0]
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.image, _pattern(k))
    with pytest.raises(SourceError, match="timestamps.csv"):
        ImageFolderSource(tmp_path)
    (tmp_path / "timestamps.csv").write_text("filename,timestamp_s\nf000.png,3.25\nf001.png,3.35\nf002.png,3.46\n")
    assert [f.timestamp for f in ImageFolderSource(tmp_path)] == [3.25, 3.35, 3.46]
    assert len(ImageFolderSource(str(tmp_path / "f00[01].png"), period=1.0)) == 2
    (tmp_path / "timestamps.csv").write_text("f000.png,3.25\n")
    with pytest.raises(SourceError, match="no timestamp for f001.png"):
        ImageFolderSource(tmp_path)


def test_image_folder_errors(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="no such folder"):
        ImageFolderSource(tmp_path / "none", period=0.1)
    with pytest.raises(SourceError, match="no image files"):
        ImageFolderSource(tmp_path, period=0.1)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG broken")
    src = ImageFolderSource(tmp_path, period=0.1)
    with pytest.raises(SourceError, match="broken.png: cannot be read as an image"):
        src.read()


def test_real_greyscale_images_come_out_bgr(shared_dir: Path) -> None:
    src = ImageFolderSource(str(shared_dir / "datasets" / "stereo-circles-4x11" / "left*.jpg"), period=0.1)
    frame = src.read()
    assert frame is not None and frame.image.shape == (512, 640, 3)
    np.testing.assert_array_equal(frame.image[..., 0], frame.image[..., 2])


def test_synthetic_source_frames_carry_truth_and_time() -> None:
    renderer = Renderer(MARKERS, rng=0)
    worlds = list(itertools.islice(random_walk(7, rng=1), 4))
    src = SyntheticSource(renderer, CAMS[0], worlds, Degradations.realistic(), rng=2)
    frames = list(src)
    assert [f.timestamp for f in frames] == [w.t for w in worlds]
    assert all(f.truth is not None and f.truth.camera == "cam0" for f in frames)
    np.testing.assert_array_equal(frames[2].truth.xy, worlds[2].xy)  # type: ignore[union-attr]
    assert frames[0].image.shape == (768, 1024, 3)


def test_synthetic_sources_share_one_world_stream_and_a_camera_can_go_dark() -> None:
    renderer = Renderer(MARKERS, rng=0)
    a, b = synthetic_sources(renderer, CAMS, itertools.islice(random_walk(7, rng=3), 3), rng=4)
    for _ in range(3):
        fa, fb = a.read(), b.read()
        assert fa is not None and fb is not None
        np.testing.assert_array_equal(fa.truth.xy, fb.truth.xy)  # type: ignore[union-attr]
        assert fa.timestamp == fb.timestamp and (fa.camera, fb.camera) == ("cam0", "cam1")
    assert a.read() is None and b.read() is None
    dark = SyntheticSource(renderer, CAMS[0], itertools.islice(random_walk(2, rng=3), 5), fail_after=2)
    assert [dark.read() is not None for _ in range(5)] == [True, True, False, False, False]


def _dataset(root: Path, n: int = 3) -> list[list[Frame]]:
    """A small dataset written with the dataset module, as ``flocklab render`` does."""
    renderer = Renderer(MARKERS, rng=0)
    sources = synthetic_sources(renderer, CAMS, itertools.islice(random_walk(7, rng=5), n), Degradations.realistic(), rng=6)
    save_cameras(root, CAMS)
    (root / "rig.yaml").write_text(format_rig([c.name for c in CAMS], n, 0.1, "png", {"seed": 5}))
    frames: list[list[Frame]] = [[], []]
    with (root / "truth.jsonl").open("w") as f:
        for k in range(n):
            tick = [s.read() for s in sources]
            for j, fr in enumerate(tick):
                assert fr is not None
                (root / "frames" / fr.camera).mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(root / "frames" / fr.camera / frame_name(k, "png")), fr.image)
                frames[j].append(fr)
            f.write(truth_line(k, [fr.truth for fr in tick]) + "\n")  # type: ignore[misc]
    return frames


def test_replay_gives_back_the_rendered_frames_times_and_truth(tmp_path: Path) -> None:
    written = _dataset(tmp_path)
    for j, cam in enumerate(CAMS):
        with ReplaySource(tmp_path, cam.name) as src:
            assert src.calibration() == cam
            got = list(src)
        assert len(got) == 3
        for a, b in zip(got, written[j], strict=True):
            np.testing.assert_array_equal(a.image, b.image)
            assert a.timestamp == b.timestamp and a.camera == cam.name
            assert a.truth is not None and b.truth is not None
            np.testing.assert_array_equal(a.truth.body_px, b.truth.body_px)
            np.testing.assert_array_equal(a.truth.visible, b.truth.visible)
            np.testing.assert_allclose(a.truth.theta, b.truth.theta)


def test_replay_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="rig.yaml: cannot read"):
        ReplaySource(tmp_path, "cam0")
    _dataset(tmp_path, n=1)
    with pytest.raises(SourceError, match="no camera 'cam7'"):
        ReplaySource(tmp_path, "cam7")
    rig = (tmp_path / "rig.yaml").read_text()
    (tmp_path / "rig.yaml").write_text(rig.replace("version: 1", "version: 9"))
    with pytest.raises(DatasetError, match="field 'version'"):
        load_dataset(tmp_path)
    (tmp_path / "rig.yaml").write_text(rig)
    (tmp_path / "truth.jsonl").write_text('{"index": 0, "t": "soon"}\n')
    with pytest.raises(DatasetError, match="truth.jsonl: line 1"):
        ReplaySource(tmp_path, "cam0")


def test_synthetic_lighting_can_change_mid_run() -> None:
    renderer = Renderer(MARKERS, floor_texture="plain", rng=0)
    world = next(random_walk(3, rng=1))
    src = SyntheticSource(renderer, CAMS[0], [world, world])
    bright = src.read()
    src.degradations = Degradations(exposure=0.5)
    dark = src.read()
    assert bright is not None and dark is not None
    assert float(dark.image.mean()) == pytest.approx(0.5 * float(bright.image.mean()), rel=0.02)
