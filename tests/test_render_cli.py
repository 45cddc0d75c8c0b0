"""``flocklab render``: the dataset it writes, and its errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calibration.files import load_camera
from flocklab.cli import main
from vision.dataset import load_dataset
from vision.marker_files import load_markers
from vision.markers import default_markers
from vision.rig import synthetic_rig
from vision.sources import ReplaySource

REPO = Path(__file__).resolve().parent.parent
FLOCKLAB = Path(sys.executable).with_name("flocklab")  # the console script of this interpreter


def _render(out: Path, *extra: str) -> int:
    return main(["render", "-o", str(out), "--frames", "3", "--robots", "4", *extra])


def test_render_writes_a_complete_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    assert _render(out, "--seed", "3", "--cups", "1") == 0
    assert "wrote 3 frames x 2 cameras" in capsys.readouterr().out
    ds = load_dataset(out)
    assert ds.cameras == ("cam0", "cam1") and ds.n_frames == 3 and ds.period_s == 0.1
    rig = synthetic_rig()
    for cam in rig:
        assert load_camera(out / f"{cam.name}.yaml") == cam
        assert sorted(p.name for p in (out / "frames" / cam.name).iterdir()) == ["000000.png", "000001.png", "000002.png"]
    assert load_markers(out / "markers.toml") == default_markers(4)
    lines = [json.loads(line) for line in (out / "truth.jsonl").read_text().splitlines()]
    assert [d["index"] for d in lines] == [0, 1, 2]
    assert [d["t"] for d in lines] == pytest.approx([0.0, 0.1, 0.2])
    assert set(lines[0]["cameras"]) == {"cam0", "cam1"} and lines[0]["ids"] == [1, 2, 3, 4]
    # Every robot is on the table, so every robot is wholly seen by at least one camera.
    for d in lines:
        seen = np.array(d["cameras"]["cam0"]["visible"]) | np.array(d["cameras"]["cam1"]["visible"])
        assert seen.all()
    frames = list(ReplaySource(out, "cam1"))
    assert len(frames) == 3 and frames[2].truth is not None
    np.testing.assert_allclose(frames[2].truth.xy, lines[2]["xy"])


def test_same_seed_same_dataset(tmp_path: Path) -> None:
    assert _render(tmp_path / "a", "--seed", "9") == 0
    assert _render(tmp_path / "b", "--seed", "9") == 0
    assert _render(tmp_path / "c", "--seed", "10") == 0
    a = (tmp_path / "a" / "frames" / "cam0" / "000002.png").read_bytes()
    assert a == (tmp_path / "b" / "frames" / "cam0" / "000002.png").read_bytes()
    assert a != (tmp_path / "c" / "frames" / "cam0" / "000002.png").read_bytes()
    assert (tmp_path / "a" / "truth.jsonl").read_text() == (tmp_path / "b" / "truth.jsonl").read_text()


def test_own_calibration_markers_and_options(tmp_path: Path) -> None:
    assert _render(tmp_path / "first", "--degrade", "none") == 0
    first = tmp_path / "first"
    out = tmp_path / "second"
    code = main([
        "render", "-o", str(out), "--frames", "2", "--robots", "2", "--markers", str(first / "markers.toml"),
        "--calib", str(first / "cam1.yaml"), "--motion", "circle", "--format", "jpg", "--degrade", "none",
    ])
    assert code == 0
    ds = load_dataset(out)
    assert ds.cameras == ("cam1",) and ds.image_format == "jpg"
    assert (out / "frames" / "cam1" / "000001.jpg").is_file()
    assert len(load_markers(out / "markers.toml").robots) == 2


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robots", "31"], "--robots: the built-in markers have 1..30 identities"),
        (["--frames", "0"], "--frames: must be at least 1"),
        (["--period", "-1"], "--period"),
        (["--calib", "/nonexistent/cam0.yaml"], "--calib: /nonexistent/cam0.yaml"),
        (["--markers", "/nonexistent/m.toml"], "--markers: /nonexistent/m.toml"),
        (["--robots", "40", "--motion", "static", "--markers", str(REPO / "flocklab/configs/markers-30.toml")],
         "markers-30.toml defines 30 robots, got 40"),
    ],
)
def test_bad_options_exit_2_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    code = main(["render", "-o", str(tmp_path / "out"), "--frames", "2", *args])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_bad_marker_file_names_file_and_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "m.toml"
    bad.write_text((REPO / "flocklab/configs/markers-7.toml").read_text().replace("height_m = 0.031", "height_m = 0.01"))
    assert main(["render", "-o", str(tmp_path / "out"), "--markers", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "markers.height_m" in err


def test_refuses_to_overwrite_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "keep.txt").write_text("precious")
    assert main(["render", "-o", str(tmp_path), "--frames", "1"]) == 2
    assert "--output" in capsys.readouterr().err
    assert (tmp_path / "keep.txt").read_text() == "precious"


def test_console_script_runs(tmp_path: Path) -> None:
    done = subprocess.run(
        [str(FLOCKLAB), "render", "-o", str(tmp_path / "ds"), "--frames", "1", "--robots", "2", "--degrade", "none"],
        capture_output=True, text=True, check=False, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "ds" / "frames" / "cam0" / "000000.png").is_file()
    helped = subprocess.run([str(FLOCKLAB), "render", "--help"], capture_output=True, text=True, check=False, timeout=120)
    assert helped.returncode == 0 and "--degrade" in helped.stdout and "--calib" in helped.stdout
