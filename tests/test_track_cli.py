"""``flocklab track`` end to end: synthetic rig, rendered dataset, video and image files, rerun."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader

from calibration.files import save_camera
from flocklab.cli import main
from flocklab.scenes import random_walk
from vision.degrade import Degradations
from vision.marker_files import markers_to_toml
from vision.markers import default_markers
from vision.render import Renderer
from vision.rig import synthetic_rig

FLOCKLAB = Path(sys.executable).with_name("flocklab")  # the console script of this interpreter


def json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_synthetic_run_prints_one_json_object_per_tick(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["track", "--source", "synthetic", "--ticks", "3", "--json-lines", "--robots", "7"]) == 0
    ticks = json_lines(capsys.readouterr().out)
    assert len(ticks) == 3
    assert [t["t"] for t in ticks] == pytest.approx([0.0, 0.1, 0.2])
    for tick in ticks:
        assert [r["id"] for r in tick["robots"]] == list(range(1, 8))
        assert all(r["age"] == 0 and 0 < r["quality"] <= 1 and r["cameras"] in (1, 2, 3) for r in tick["robots"])
        assert tick["health"]["uncovered"] == [] and tick["lost"] == []


def test_console_script_prints_text_poses(tmp_path: Path) -> None:
    done = subprocess.run(
        [str(FLOCKLAB), "track", "--source", "synthetic", "--ticks", "2", "--robots", "3", "--degrade", "none"],
        capture_output=True, text=True, check=False, cwd=tmp_path, timeout=120,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert sum(line.startswith("t=") for line in lines) == 2
    assert sum("theta=" in line for line in lines) == 6


def test_rerun_recording_holds_poses_and_detections(tmp_path: Path) -> None:
    out = tmp_path / "track.rrd"
    assert main(["track", "--source", "synthetic", "--ticks", "4", "--robots", "3", "--save", str(out), "--json-lines"]) == 0
    store = RrdReader(out).stream().collect()
    rows = {c.entity_path: c.num_rows for c in store.stream()}
    for path in ("/arena/world/robots", "/arena/world/headings", "/cameras/cam0/blobs", "/cameras/cam1/markers"):
        assert rows.get(path) == 4, rows
    robots = next(c for c in store.stream() if c.entity_path == "/arena/world/robots" and not c.is_static).to_record_batch()
    assert "tick" in robots.schema.names
    assert sorted(robots.column("tick").to_pylist()) == [0, 1, 2, 3]


def test_rendered_dataset_is_tracked_against_its_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ds = tmp_path / "ds"
    assert main(["render", "-o", str(ds), "--robots", "7", "--frames", "3", "--seed", "3"]) == 0
    capsys.readouterr()
    assert main(["track", "--source", str(ds), "--json-lines"]) == 0
    ticks = json_lines(capsys.readouterr().out)
    truth = json_lines((ds / "truth.jsonl").read_text())
    assert len(ticks) == len(truth) == 3
    for tick, true in zip(ticks, truth, strict=True):
        xy = {int(i): p for i, p in zip(true["ids"], true["xy"], strict=True)}
        assert [r["id"] for r in tick["robots"]] == sorted(xy)
        err = [np.hypot(r["x"] - xy[r["id"]][0], r["y"] - xy[r["id"]][1]) for r in tick["robots"]]
        assert max(err) < 1e-3


def test_video_file_and_image_folder_sources(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    markers = default_markers(7)
    cams = synthetic_rig()
    renderer = Renderer(markers, rng=4)
    worlds = [w for _, w in zip(range(3), random_walk(markers.ids, rng=4), strict=False)]
    (tmp_path / "markers.toml").write_text(markers_to_toml(markers))
    calibs = []
    for cam in cams:
        path = tmp_path / f"{cam.name}.yaml"
        save_camera(path, cam)
        calibs.append(str(path))
    video = tmp_path / "cam0.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, cams[0].image_size)
    folder = tmp_path / "cam1"
    folder.mkdir()
    for k, w in enumerate(worlds):
        writer.write(renderer.render(cams[0], w, Degradations.realistic(), k).image)
        cv2.imwrite(str(folder / f"{k:04d}.png"), renderer.render(cams[1], w, Degradations.realistic(), k).image)
    writer.release()
    code = main(["track", "--calib", *calibs, "--markers", str(tmp_path / "markers.toml"),
                 "--source", str(video), str(folder), "--json-lines"])
    assert code == 0
    ticks = json_lines(capsys.readouterr().out)
    assert len(ticks) == 3
    for tick, w in zip(ticks, worlds, strict=True):
        assert [r["id"] for r in tick["robots"]] == list(range(1, 8))
        xy = np.array([[r["x"], r["y"]] for r in tick["robots"]])
        assert np.hypot(*(xy - w.xy).T).max() < 2e-3  # MJPEG on top of the realistic degradations


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--source", __file__, __file__], "--calib"),  # existing files, no calibration
        (["--source", "synthetic", "--ticks", "0"], "--ticks"),
        (["--source", "synthetic", "--robots", "31"], "--robots"),
        (["--source", "synthetic", "--calib", "nope.yaml"], "--calib"),
        (["--source", "synthetic", "--markers", "nope.toml"], "--markers"),
    ],
)
def test_operator_errors_exit_2_with_one_line(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["track", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_a_mistyped_source_is_not_blamed_on_calib(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["track", "--source", "nonexist"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("flocklab track: error: --source: nonexist: no such") and "--calib" not in err


def test_missing_files_and_cameras(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    calibs = []
    for cam in synthetic_rig():
        path = tmp_path / f"{cam.name}.yaml"
        save_camera(path, cam)
        calibs.append(str(path))
    (tmp_path / "m.toml").write_text(markers_to_toml(default_markers(7)))
    base = ["track", "--calib", *calibs]
    assert main([*base, "--source", "a.avi", "b.avi"]) == 2
    assert "--markers" in capsys.readouterr().err
    assert main([*base, "--markers", str(tmp_path / "m.toml"), "--source", "a.avi"]) == 2
    assert "1 sources for 2" in capsys.readouterr().err
    assert main([*base, "--markers", str(tmp_path / "m.toml"), "--source", "a.avi", "b.avi"]) == 2
    assert "no such video file" in capsys.readouterr().err
    # Camera indices that do not exist: a device failure, exit code 1.
    assert main([*base, "--markers", str(tmp_path / "m.toml"), "--source", "97", "98"]) == 1
    assert "--source" in capsys.readouterr().err
