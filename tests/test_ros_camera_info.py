"""ROS camera_info export, read as ROS reads it (PyYAML safe_load), and import keeping R and P (issue 11)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.files import load_camera_with_meta, save_camera
from calibration.meta import CalibrationMeta
from calibration.ros_camera_info import format_camera_info
from flocklab.cli import main

K = np.array([[527.1, 0.0, 322.5], [0.0, 526.8, 238.25], [0.0, 0.0, 1.0]])
KEYS = ["image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
        "distortion_coefficients", "rectification_matrix", "projection_matrix"]


def _matrix(doc: dict, key: str) -> np.ndarray:
    m = doc[key]
    assert set(m) == {"rows", "cols", "data"} and len(m["data"]) == m["rows"] * m["cols"]
    return np.array(m["data"], dtype=float).reshape(m["rows"], m["cols"])


@pytest.mark.parametrize(("dist", "model"), [(np.array([-0.2, 0.05, 1e-3, -2e-4, 0.01]), "plumb_bob"),
                                             (np.array([-0.2, 0.05, 0.0, 0.0]), "plumb_bob"),
                                             (np.zeros(0), "plumb_bob"),
                                             (np.arange(1, 9) * 1e-3, "rational_polynomial")])
def test_export_reads_back_with_safe_load_in_camera_calibration_parsers_layout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], dist: np.ndarray, model: str
) -> None:
    cam = tmp_path / "cam0.yaml"
    save_camera(cam, CameraModel(K, dist, (640, 480), name="left"))
    out = tmp_path / "left_info.yaml"
    assert main(["calibrate", "export", str(cam), "--ros", "-o", str(out)]) == 0
    doc = yaml.safe_load(out.read_text())
    assert list(doc) == KEYS
    assert (doc["image_width"], doc["image_height"], doc["camera_name"]) == (640, 480, "left")
    assert doc["distortion_model"] == model
    assert np.array_equal(_matrix(doc, "camera_matrix"), K)
    d = _matrix(doc, "distortion_coefficients")
    assert d.shape == (1, 8 if model == "rational_polynomial" else 5)
    assert np.array_equal(d[0, : dist.size], dist) and not d[0, dist.size :].any()
    assert np.array_equal(_matrix(doc, "rectification_matrix"), np.eye(3))
    assert np.array_equal(_matrix(doc, "projection_matrix"), np.hstack([K, np.zeros((3, 1))]))
    # and flocklab reads its own export as a ROS file
    back, meta = load_camera_with_meta(out)
    assert np.array_equal(back.K, K) and back.name == "left"
    assert meta.rectification == tuple(np.eye(3).ravel())
    # an existing output needs --force; the input is never replaced
    assert main(["calibrate", "export", str(cam), "--ros", "-o", str(out)]) == 2
    assert main(["calibrate", "export", str(cam), "--ros", "-o", str(cam), "--force"]) == 2
    assert "one of the inputs" in capsys.readouterr().err


def test_import_keeps_rectification_and_projection(tmp_path: Path) -> None:
    R = np.array([[0.999, 0.01, -0.04], [-0.01, 0.9999, 0.002], [0.04, -0.002, 0.999]])
    P = np.array([[500.0, 0.0, 310.0, -35.5], [0.0, 500.0, 240.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    meta = CalibrationMeta(date=None, rectification=tuple(R.ravel()), projection=tuple(P.ravel()))
    text = format_camera_info(CameraModel(K, np.zeros(5), (640, 480), name="right"), meta)
    ros = tmp_path / "right.yaml"
    ros.write_text(text)
    model, loaded = load_camera_with_meta(ros)
    assert loaded.rectification == tuple(R.ravel()) and loaded.projection == tuple(P.ravel())
    ours = tmp_path / "ours.yaml"
    save_camera(ours, model, loaded)  # our file keeps them too
    again = format_camera_info(*load_camera_with_meta(ours))
    assert yaml.safe_load(again) == yaml.safe_load(text)


def test_thin_prism_terms_are_refused() -> None:
    dist = np.zeros(12)
    dist[9] = 1e-3
    with pytest.raises(CalibrationError, match="thin-prism"):
        format_camera_info(CameraModel(K, dist, (640, 480)))
    assert "rational_polynomial" in format_camera_info(CameraModel(K, np.r_[np.ones(8) * 1e-3, np.zeros(4)], (640, 480)))
