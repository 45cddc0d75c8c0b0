"""Hostile values and broken files: one clear line and the right exit code, never a traceback or a wrong answer (issue 11)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from calibration.camera import CameraModel
from calibration.errors import CalibrationFileError
from calibration.files import format_camera, load_camera
from control.metrics import FlockMetrics
from flocklab import scenario as scen
from flocklab.cli import main
from vision.rig import synthetic_rig

REPO = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "flocklab"]


def _one_line_error(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["sim", "paper-7", "--seed", "-1"], "--seed"),
        (["render", "-o", "x", "--seed", "-1"], "--seed"),
        (["track", "--source", "synthetic", "--seed", "-1"], "--seed"),
        (["sim", "paper-7", "--dt", "1e300"], "--dt"),
        (["sim", "paper-7", "--rendezvous", "1e300,0", "--json"], "--rendezvous"),
        (["sim", "paper-7", "--agents", "10000000"], "--agents"),
        (["render", "-o", "x", "--table", "nan", "1"], "--table"),
        (["render", "-o", "x", "--table", "1e9", "1e9"], "--table"),
    ],
)
def test_hostile_options_give_one_line(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str],
                                       tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) if "--seed" in argv else _nothing():
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


class _nothing:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> bool:
        return False


def test_scenario_file_fields_name_the_file_and_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = (REPO / "flocklab" / "scenarios" / "paper-7.toml").read_text()
    for old, new, field in [("seed = 0", "seed = -1", "seed"),
                            ("look_ahead = 0.03", "look_ahead = nan", "vehicle.look_ahead")]:
        assert old in base, old
        path = tmp_path / "s.toml"
        path.write_text(base.replace(old, new, 1))
        assert main(["sim", str(path), "--steps", "2"]) == 2
        _one_line_error(capsys, str(path), f"'{field}'")


def test_no_edges_is_not_convergence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Robots too far apart to see each other: E = 0 over no edges, which is no lattice."""
    base = scen.load("paper-7")
    sc = scen.with_overrides(base, agents=3, steps=5)
    sc = scen.dataclasses.replace(sc, start_side=50.0)
    summary = scen.simulate_scenario(sc)
    assert summary.final.edges == 0 and summary.final.deviation_energy == 0.0
    assert summary.convergence_time is None
    assert main(["sim", "paper-7", "--steps", "5", "--obstacle", "0,0,1e9", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["edges"] > 0 or data["convergence_time"] is None


def test_sim_json_is_always_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "paper-7", "--steps", "3", "--json"]) == 0
    json.loads(capsys.readouterr().out)  # strict: no NaN or Infinity


def test_stdout_full_or_closed_is_reported(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with open("/dev/full", "w") as full:
        done = subprocess.run([*CLI, "sim", "paper-7", "--steps", "2"], stdout=full, stderr=subprocess.PIPE,
                              text=True, env=env, timeout=120)
    assert done.returncode == 1 and "standard output" in done.stderr and "Traceback" not in done.stderr
    done = subprocess.run([*CLI, "sim", "paper-7", "--steps", "2", "--json"], stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True, env=env, timeout=120,
                          preexec_fn=lambda: os.close(1))
    assert done.returncode == 1 and "standard output" in done.stderr and "Traceback" not in done.stderr


def test_ctrl_c_during_the_imports_prints_no_traceback(spawn) -> None:  # noqa: ANN001
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = spawn([*CLI, "sim", "paper-7", "--steps", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                 env=env)
    maps = Path(f"/proc/{proc.pid}/maps")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and "numpy" not in maps.read_text():
        time.sleep(0.005)  # the command modules' imports have begun (numpy comes first)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert proc.returncode in (0, 130)


def test_truncated_calibration_files_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = format_camera(synthetic_rig()[0])
    data = text.encode()
    refused = 0
    for n in range(len(data) // 4, len(data) - 1):
        path = tmp_path / "cut.yaml"
        path.write_bytes(data[:n])
        with pytest.raises(CalibrationFileError):
            load_camera(path)
        refused += 1
    assert refused > 100
    path.write_bytes(data[:700])
    assert main(["calibrate", "check", str(path), "x.png", "--pattern", "chessboard", "--size", "9x6",
                 "--spacing", "20"]) == 2
    _one_line_error(capsys, "truncated")


def test_check_json_with_a_huge_distortion_is_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from calibration import synthetic as syn
    from calibration.boards import Board
    from calibration.files import save_camera
    from calibration.image_io import write_image_file

    K = np.array([[520.0, 0.0, 322.0], [0.0, 521.0, 238.0], [0.0, 0.0, 1.0]])
    lens = CameraModel(K, np.zeros(5), (640, 480))
    board = Board("charuco", 8, 6, 0.03)
    pose = syn.random_board_poses(board, lens, 1, rng=2, fill=(0.5, 0.7))[0]
    write_image_file(tmp_path / "v.png", syn.render_board(board, lens, pose, rng=0, supersample=2))
    huge = tmp_path / "hugedist.yaml"
    save_camera(huge, CameraModel(K, np.array([1e150, 1e150, 0.0, 0.0, 1e150]), (640, 480)))
    code = main(["calibrate", "check", str(huge), str(tmp_path / "v.png"), "--pattern", "charuco", "--size", "8x6",
                 "--spacing", "30", "--json"])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    if code == 0:
        json.loads(out)
    else:
        assert err.count("\n") == 1


def test_track_save_never_replaces_a_dataset_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    assert main(["render", "-o", str(out), "--robots", "2", "--frames", "2"]) == 0
    before = (out / "cam0.yaml").read_bytes()
    capsys.readouterr()
    assert main(["track", "--source", str(out), "--save", str(out / "cam0.yaml"), "--force"]) == 2
    _one_line_error(capsys, "--save", "one of the inputs")
    assert (out / "cam0.yaml").read_bytes() == before
    assert main(["track", "--source", str(out), "--save", str(tmp_path / "nodir" / "x.rrd")]) == 2
    _one_line_error(capsys, "--save")


def test_render_interrupted_leaves_no_half_dataset(tmp_path: Path, spawn) -> None:  # noqa: ANN001
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = tmp_path / "ds"
    proc = spawn([*CLI, "render", "-o", str(out), "--robots", "3", "--frames", "3000"],
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(p.name.endswith(".partial") for p in tmp_path.iterdir()):
        time.sleep(0.05)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert list(tmp_path.iterdir()) == []
