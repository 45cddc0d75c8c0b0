"""Calibration files: exact round trips, OpenCV and ROS interoperability, clear errors on bad files."""

from __future__ import annotations

import doctest
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import calibration.camera
from calibration.camera import CameraModel, look_at
from calibration.errors import CalibrationError, CalibrationFileError
from calibration.files import (
    format_camera,
    load_camera,
    load_camera_with_meta,
    save_camera,
)
from calibration.meta import BoardSpec, CalibrationMeta
from calibration.yaml_subset import YamlSubsetError, parse

W, H = 1024, 768


def make_model(rng: np.random.Generator | None = None, *, pose: bool = True) -> CameraModel:
    rng = np.random.default_rng(rng)
    f = 800.0 + rng.uniform(-50, 50)
    K = np.array([[f, 0.0, 511.5 + rng.normal()], [0.0, f * (1 + rng.normal(0, 1e-3)), 383.5 + rng.normal()], [0, 0, 1]])
    dist = np.array([-0.28, 0.09, 0.001, -0.0005, -0.01]) * (1 + rng.normal(0, 0.1, 5))
    cam = look_at(K, dist, (W, H), eye=(0.4 + rng.normal(0, 0.01), 0.0, 2.0), target=(0.4, 0.0, 0.0), name="cam0")
    return cam if pose else cam.with_pose(np.zeros(3), np.zeros(3))


def make_meta() -> CalibrationMeta:
    return CalibrationMeta(
        date="2026-12-14T22:45:00+00:00",
        board=BoardSpec("acircles", (4, 11), 0.02),
        flags=("fix_aspect_ratio", "zero_tangent_dist"),
        rms_px=0.0812,
        per_view_errors_px=(0.071, 0.09, 0.083),
        views=("left01.jpg", "left02.jpg", 'odd "name" \\ here.jpg'),
        views_rejected=("left03.jpg",),
        extrinsics_board=BoardSpec("aruco", None, 0.1, dictionary="DICT_4X4_50"),
        extrinsics_rms_px=0.21,
        floor_errors_m=(0.0004, 0.0011, 0.0007),
        notes="lab B, lights on",
    )


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, CameraModel, CalibrationMeta]:
    model, meta = make_model(1), make_meta()
    path = tmp_path / "cam0.yaml"
    save_camera(path, model, meta)
    return path, model, meta


# ---------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("seed", range(5))
def test_save_and_load_round_trip_bit_for_bit(tmp_path: Path, seed: int) -> None:
    model, meta = make_model(seed), make_meta()
    path = tmp_path / "cam.yaml"
    save_camera(path, model, meta)
    loaded, loaded_meta = load_camera_with_meta(path, image_size=(W, H))
    assert loaded == model  # every float exactly
    assert loaded_meta == meta
    assert load_camera(path) == model


def test_a_model_without_extrinsics_writes_no_pose(tmp_path: Path) -> None:
    model = make_model(2, pose=False)
    path = tmp_path / "intrinsics.yaml"
    save_camera(path, model)
    text = path.read_text()
    assert "rvec" not in text and "tvec" not in text
    loaded, meta = load_camera_with_meta(path)
    assert loaded == model and not loaded.has_extrinsics
    assert meta.date is not None  # dated when written


def test_written_file_is_read_by_opencv_filestorage(saved: tuple[Path, CameraModel, CalibrationMeta]) -> None:
    path, model, meta = saved
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        assert fs.isOpened()
        np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), model.K)
        np.testing.assert_array_equal(fs.getNode("distortion_coefficients").mat().ravel(), model.dist)
        np.testing.assert_array_equal(fs.getNode("rvec").mat().ravel(), model.rvec)
        np.testing.assert_array_equal(fs.getNode("tvec").mat().ravel(), model.tvec)
        assert int(fs.getNode("image_width").real()) == W and int(fs.getNode("image_height").real()) == H
        assert fs.getNode("calibration_date").string() == meta.date
        assert fs.getNode("avg_reprojection_error").real() == meta.rms_px
        assert fs.getNode("views").at(2).string() == meta.views[2]
        assert fs.getNode("board").getNode("pattern").string() == "acircles"
        np.testing.assert_array_equal(fs.getNode("per_view_reprojection_errors").mat().ravel(), meta.per_view_errors_px)
    finally:
        fs.release()


def test_a_file_written_by_opencv_filestorage_loads(tmp_path: Path) -> None:
    model = make_model(3)
    path = tmp_path / "opencv.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", W)
    fs.write("image_height", H)
    fs.write("camera_matrix", model.K)
    fs.write("distortion_coefficients", model.dist.reshape(1, -1))
    fs.write("avg_reprojection_error", 0.1)
    fs.write("rvec", model.rvec.reshape(3, 1))
    fs.write("tvec", model.tvec.reshape(3, 1))
    fs.release()
    loaded, meta = load_camera_with_meta(path)
    np.testing.assert_allclose(loaded.K, model.K, rtol=1e-15)
    np.testing.assert_allclose(loaded.dist, model.dist, rtol=1e-15)
    np.testing.assert_allclose(loaded.rvec, model.rvec, rtol=1e-15)
    assert loaded.name == "opencv"  # no camera_name: the file's stem
    assert meta.rms_px == 0.1 and meta.date is None


def test_resaving_is_stable_and_one_change_is_one_diff_line(tmp_path: Path) -> None:
    model, meta = make_model(4), make_meta()
    first = format_camera(model, meta)
    path = tmp_path / "cam.yaml"
    save_camera(path, model, meta)
    assert path.read_text() == first
    save_camera(path, *load_camera_with_meta(path))
    assert path.read_text() == first
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind
    dist = model.dist.copy()
    dist[4] += 1e-3
    second = format_camera(CameraModel(model.K, dist, model.image_size, model.rvec, model.tvec, model.name), meta)
    changed = [(a, b) for a, b in zip(first.splitlines(), second.splitlines(), strict=True) if a != b]
    assert len(changed) == 1 and "e" not in changed[0][1].split("[")[0]


ROS_PLUMB_BOB = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [430.215550, 0.000000, 306.691343, 0.000000, 430.531693, 227.224800, 0.000000, 0.000000, 1.000000]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.337586, 0.111369, -0.000087, 0.000783, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0]
"""


def test_ros_camera_info_loads(tmp_path: Path) -> None:
    path = tmp_path / "ost.yaml"
    path.write_text(ROS_PLUMB_BOB)
    model, meta = load_camera_with_meta(path, image_size=(640, 480))
    assert model.name == "narrow_stereo"
    assert (model.fx, model.fy, model.cx, model.cy) == (430.21555, 430.531693, 306.691343, 227.2248)
    np.testing.assert_array_equal(model.dist, [-0.337586, 0.111369, -0.000087, 0.000783, 0.0])
    assert not model.has_extrinsics and meta.date is None
    rational = ROS_PLUMB_BOB.replace("plumb_bob", "rational_polynomial").replace(
        "cols: 5\n  data: [-0.337586, 0.111369, -0.000087, 0.000783, 0.000000]",
        "cols: 8\n  data: [-0.3, 0.1, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0]",
    )
    path.write_text(rational)
    assert load_camera(path).dist.size == 8


def test_ros_fisheye_model_is_refused_naming_the_field(tmp_path: Path) -> None:
    path = tmp_path / "fisheye.yaml"
    path.write_text(ROS_PLUMB_BOB.replace("plumb_bob", "equidistant"))
    with pytest.raises(CalibrationFileError) as info:
        load_camera(path)
    assert info.value.field == "distortion_model" and info.value.path == str(path)


# ---------------------------------------------------------------------------- errors


def test_wrong_image_size_names_file_and_field(saved: tuple[Path, CameraModel, CalibrationMeta]) -> None:
    path, _, _ = saved
    with pytest.raises(CalibrationFileError) as info:
        load_camera(path, image_size=(640, 768))
    assert info.value.field == "image_width" and str(path) in str(info.value) and "1024x768" in str(info.value)
    with pytest.raises(CalibrationFileError) as info:
        load_camera(path, image_size=(1024, 480))
    assert info.value.field == "image_height"


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


K_BLOCK = "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n"


@pytest.mark.parametrize(
    ("mangle", "field"),
    [
        (lambda t: _edit(t, "image_width: 1024\n", ""), "image_width"),
        (lambda t: _edit(t, "image_width: 1024", "image_width: wide"), "image_width"),
        (lambda t: _edit(t, "image_height: 768", "image_height: 768.5"), "image_height"),
        (lambda t: _edit(t, "image_height: 768", "image_height: -768"), "image_height"),
        (lambda t: _edit(t, K_BLOCK, "camera_matrix_old: !!opencv-matrix\n   rows: 3\n   cols: 3\n"), "camera_matrix"),
        (lambda t: _edit(t, K_BLOCK, "camera_matrix: !!opencv-matrix\n   rows: 1\n   cols: 9\n"), "camera_matrix"),
        (lambda t: _edit(t, K_BLOCK + "   dt: d\n   data: [ ", K_BLOCK + "   dt: d\n   data: [ 1.0, "), "camera_matrix.data"),
        (lambda t: _edit(t, K_BLOCK + "   dt: d\n   data: [ ", K_BLOCK + '   dt: d\n   data: [ "x", '), "camera_matrix.data"),
        (lambda t: _edit(t, K_BLOCK, "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: three\n"), "camera_matrix.cols"),
        (lambda t: _edit(t, K_BLOCK + "   dt: d\n   data: [ ", K_BLOCK + "   dt: d\n   data: [ -"), "camera_matrix"),
        (lambda t: _edit(t, K_BLOCK + "   dt: d\n   data: [ ", K_BLOCK + "   dt: d\n   data: [ .nan, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0 ]\n   old: [ "), "camera_matrix"),
        (lambda t: _edit(t, "   cols: 5\n", "   cols: 6\n"), "distortion_coefficients.data"),
        (lambda t: t.replace("tvec: !!opencv-matrix", "tvec_old: !!opencv-matrix"), "tvec"),
        (lambda t: _edit(t, 'calibration_date: "2026-12-14T22:45:00+00:00"', 'calibration_date: "yesterday"'), "calibration_date"),
        (lambda t: _edit(t, 'pattern: "acircles"', 'pattern: "hexagons"'), "board.pattern"),
        (lambda t: _edit(t, "spacing_m: 0.02", "spacing_m: -0.02"), "board.spacing_m"),
        (lambda t: _edit(t, "avg_reprojection_error: 0.0812", "avg_reprojection_error: [ 1 ]"), "avg_reprojection_error"),
        (lambda t: _edit(t, 'views: [ "left01.jpg", ', "views: [ "), "per_view_reprojection_errors"),
    ],
)
def test_bad_fields_name_the_file_and_field(
    saved: tuple[Path, CameraModel, CalibrationMeta], mangle, field: str
) -> None:
    path, _, _ = saved
    path.write_text(mangle(path.read_text()))
    with pytest.raises(CalibrationFileError) as info:
        load_camera(path)
    assert info.value.field == field, str(info.value)
    assert info.value.path == str(path)
    assert str(info.value).startswith(f"{path}: field '{field}': ")


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"", "empty"),
        (b"\n\n   \n# only a comment\n", "empty"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not a text"),
        (b"a: 1\x00\x00\n", "NUL"),
        (b"\xff\xfe\xfa not utf-8", "UTF-8"),
        (b"just some words", "key: value"),
        (b"- a\n- b\n", "mapping"),
        (b"%YAML:1.0\n---\na: 1\na: 2\n", "duplicate"),
        (b"%YAML:1.0\n---\ncamera_matrix: {rows: 3}\n", "unsupported"),
        (b"a: [1, 2\nb: 3\n", "never closed"),
        (b"a:\n\t- 1\n", "tabs"),
        (b'a: "unterminated\n', "unterminated"),
        (b"a: 1\n   b: 2\n", "indentation"),
    ],
)
def test_files_that_are_not_calibrations_give_a_clear_error(tmp_path: Path, content: bytes, words: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    with pytest.raises(CalibrationFileError, match=words) as info:
        load_camera(path)
    assert info.value.path == str(path) and str(path) in str(info.value)


def test_missing_file_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(CalibrationFileError, match="no such file"):
        load_camera(tmp_path / "nope.yaml")
    with pytest.raises(CalibrationFileError, match="cannot be read"):
        load_camera(tmp_path)


def test_unwritable_destination_names_the_file(tmp_path: Path) -> None:
    target = tmp_path / "no-such-dir" / "cam0.yaml"
    with pytest.raises(CalibrationFileError, match="cannot be written") as info:
        save_camera(target, make_model(0))
    assert info.value.path == str(target)
    existing = tmp_path / "cam0.yaml"
    existing.mkdir()  # a directory where the file should go: the rename fails, nothing is left
    with pytest.raises(CalibrationFileError, match="cannot be written"):
        save_camera(existing, make_model(0))
    assert [p.name for p in tmp_path.iterdir()] == ["cam0.yaml"] and existing.is_dir()


def test_every_truncation_and_random_corruption_gives_a_clear_error_or_a_model(
    saved: tuple[Path, CameraModel, CalibrationMeta], tmp_path: Path
) -> None:
    """The inputs that made cv2.FileStorage abort the process: only CalibrationFileError here."""
    path, _, _ = saved
    good = path.read_bytes()
    rng = np.random.default_rng(7)
    variants = [good[:n] for n in range(0, len(good), 5)]
    for _ in range(300):
        b = bytearray(good)
        for _ in range(int(rng.integers(1, 5))):
            b[int(rng.integers(len(b)))] = int(rng.choice(list(b'[]{}:-,"\'!#%\n \t0a.\xff')))
        variants.append(bytes(b))
    target = tmp_path / "mangled.yaml"
    errors = 0
    for content in variants:
        target.write_bytes(content)
        try:
            model = load_camera(target)
        except CalibrationFileError as exc:
            errors += 1
            assert exc.path == str(target)
        else:
            assert isinstance(model, CameraModel)
    assert errors > len(variants) // 2


def test_meta_is_validated() -> None:
    with pytest.raises(CalibrationError, match="date"):
        CalibrationMeta(date="14/12/2026")
    with pytest.raises(CalibrationError, match="per_view_errors_px"):
        CalibrationMeta(views=("a", "b"), per_view_errors_px=(0.1,))
    with pytest.raises(CalibrationError, match="flags"):
        CalibrationMeta(flags=("Fix Aspect",))
    with pytest.raises(CalibrationError, match="rms_px"):
        CalibrationMeta(rms_px=float("nan"))
    with pytest.raises(CalibrationError, match="board.size"):
        BoardSpec("chessboard", None, 0.025)


# ---------------------------------------------------------------------------- the YAML subset


def test_yaml_subset_reads_what_opencv_and_ros_write() -> None:
    doc = parse(
        '%YAML:1.0\n---\n# comment\nname: "a # not a comment"  # a comment\n'
        "m: !!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: d\n   data: [ 1., .5,\n      -2e-3, 4 ]\n"
        "seq:\n   - x\n   - 'it''s'\n   - 3\nempty: [ ]\nnothing:\nspecial: [ .nan, -.inf ]\n...\nignored: 1\n"
    )
    assert doc["name"] == "a # not a comment"
    assert doc["m"].tag == "opencv-matrix" and doc["m"]["data"] == [1.0, 0.5, -0.002, 4]
    assert doc["seq"] == ["x", "it's", 3] and doc["empty"] == [] and doc["nothing"] is None
    assert np.isnan(doc["special"][0]) and doc["special"][1] == -np.inf
    assert "ignored" not in doc
    assert parse("\ufeffa: 1\r\nb: x\r\n") == {"a": 1, "b": "x"}  # BOM and CRLF from an editor


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet=st.sampled_from(list("ab1.:-[]{}'\"#!% \n\t,\\e")), max_size=80))
def test_yaml_subset_parses_or_raises_its_own_error_on_any_text(text: str) -> None:
    try:
        doc = parse(text)
    except YamlSubsetError:
        return
    assert isinstance(doc, dict)


def test_yaml_subset_errors_name_the_line() -> None:
    with pytest.raises(YamlSubsetError) as info:
        parse("a: 1\nb: [1, [2]]\n")
    assert info.value.line == 2


def test_docstring_examples_run() -> None:
    result = doctest.testmod(calibration.camera)
    assert result.attempted > 0 and result.failed == 0


def test_a_camera_without_a_pose_is_refused_where_a_pose_is_needed(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    import dataclasses

    from calibration.errors import CalibrationError
    from calibration.files import load_camera, save_camera
    from flocklab.cli import main
    from vision.rig import synthetic_rig

    cam = synthetic_rig()[0]
    bare = dataclasses.replace(cam, rvec=np.zeros(3), tvec=np.zeros(3))
    path = tmp_path / "intrinsics.txt"
    save_camera(path, bare)
    assert not load_camera(path).has_extrinsics  # loading alone is fine: intrinsics are a calibration
    with pytest.raises(CalibrationError, match="has no pose in the world frame"):
        load_camera(path, posed=True)
    posed = tmp_path / "posed.txt"
    save_camera(posed, cam)
    assert load_camera(posed, posed=True).has_extrinsics
    assert main(["render", "-o", str(tmp_path / "ds"), "--calib", str(path), "--frames", "1"]) != 0
    assert f"--calib: {path} has no pose in the world frame" in capsys.readouterr().err
