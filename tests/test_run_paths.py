"""``flocklab run`` honours the whole file: emulated robots get the file's cameras (synthetic ones
with calibration files of their own), table, markers, robot ids, rates, [serial] and [link];
simulated robots run the same loop with no pty and send the same wheel speeds as emulated ones;
missing devices stop a lab run before anything opens.

Emulated and simulated runs use ``--fast`` (a simulated clock: deterministic for the seed); the
rig's emulators, ptys and driver threads are ended inside the command, also when it fails.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from calibration.files import save_camera
from flocklab.cli import main
from recordings import schema
from recordings.reader import RunLog
from vision.rig import synthetic_rig

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "flocklab" / "experiments"

IDS = [3, 5, 8, 9, 12]


def _file(folder: Path, kind: str = "emulated", *, extra: str = "") -> Path:
    """An experiment with non-default cameras (calibration files of their own: 800x600, 2.3 m
    up, named top0/top1), table, robot ids, rates, serial and link settings."""
    for cam in synthetic_rig(table=(2.0, 1.2), height=2.3, image_size=(800, 600), names=("top0", "top1")):
        save_camera(folder / f"{cam.name}.yaml", cam)
    text = f"""
[experiment]
name = "paths"
seed = 3
duration = 2.0
[[cameras]]
synthetic = true
calibration = "top0.yaml"
[[cameras]]
synthetic = true
calibration = "top1.yaml"
[table]
size = [2.0, 1.2]
[[robots]]
ids = {IDS}
{kind} = true
[start]
side = 0.5
min_spacing = 0.09
[rates]
vision = 0.1
commands = 0.05
stale_after = 0.35
{"" if kind == "simulated" else '''[serial]
baudrate = 19200
terminator = "LF"
[link]
reply_timeout = 0.3
lost_after = 2.5
watchdog_timeout = 0.7
'''}
[recording]
path = "paths.mcap"
frames_every = 4
{extra}
"""
    path = folder / f"{kind}.toml"
    path.write_text(text)
    return path


def _run(path: Path, record: Path, capsys: pytest.CaptureFixture[str], *more: str) -> dict:
    assert main(["run", str(path), "--fast", "--record", str(record), "--overwrite", "--json", *more]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_an_emulated_run_uses_the_file_s_cameras_table_ids_rates_and_link(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    record = tmp_path / "emulated.mcap"
    summary = _run(_file(tmp_path), record, capsys)
    assert summary["robots_stopped"] == IDS and summary["stop_confirmed"] and summary["agents"] == len(IDS)
    run = RunLog.open(record)
    m = run.manifest
    assert m["cameras"] == ["top0", "top1"]
    assert "800" in m["calibration"]["top0"] and "600" in m["calibration"]["top0"]
    assert m["config"]["table"] == [-1.0, -0.6, 1.0, 0.6]
    link = m["config"]["link"]
    assert link["kind"] == "Fleet"
    assert link["config"]["robot"]["serial"]["baudrate"] == 19200 and link["config"]["robot"]["serial"]["terminator"] == "\n"
    assert link["config"]["robot"]["reply_timeout"] == 0.3 and link["config"]["lost_after"] == 2.5
    assert link["config"]["period"] == 0.05
    assert m["config"]["loop"]["robot_ids"] == IDS and m["config"]["loop"]["command_period"] == 0.05
    assert m["config"]["loop"]["stale_after"] == 0.35
    scene = next(p for _, _, _, p in run.messages([schema.SCENE]))
    assert scene["bounds"] == [-1.0, -0.6, 1.0, 0.6] and scene["ids"] == IDS
    # the tracker found the robots with the file's cameras: every robot controlled at the end
    poses = [p for _, _, _, p in run.messages([schema.POSES])]
    assert sorted(poses[-1]["ids"]) == IDS
    frames = [t for t, _, _, _ in run.messages([schema.image_topic("top0")])]
    assert len(frames) == -(-summary["steps"] // 4)
    commands = [p for _, _, _, p in run.messages([schema.COMMANDS])]
    assert any(np.any(np.array(p["wheels"]) != 0) for p in commands)


def test_a_simulated_run_sends_the_same_wheel_speeds_as_the_emulated_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The two robot kinds are one code path: the same rig, loop and model (the emulator moves
    its robot in the same world by the same model, at the time its command arrives, which on the
    simulated clock is the time it was sent)."""
    wheels = {}
    for kind in ("emulated", "simulated"):
        record = tmp_path / f"{kind}.mcap"
        summary = _run(_file(tmp_path, kind), record, capsys)
        assert summary["stop_confirmed"] and summary["robots_stopped"] == IDS
        wheels[kind] = [p["wheels"] for _, _, _, p in RunLog.open(record).messages([schema.COMMANDS])]
        if kind == "simulated":
            assert RunLog.open(record).manifest["config"]["link"]["kind"] == "SimulatedFleet"
    assert len(wheels["emulated"]) == len(wheels["simulated"]) == summary["steps"] > 10
    assert wheels["emulated"] == wheels["simulated"]


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        ("[table]\nsize = [20.0, 1.2]", "table.size"),
        ("[table]\nsize = [2.0]", "table.size"),
        ("[table]\nsize = [0.4, 0.4]", "start.side"),
        ("no-such.yaml", "cameras[0].calibration"),
    ],
)
def test_bad_rig_settings_exit_2_naming_the_file_and_the_field(
    edit: str, named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _file(tmp_path)
    text = path.read_text()
    text = text.replace("\"top0.yaml\"", "\"no-such.yaml\"") if edit == "no-such.yaml" else text.replace(
        "[table]\nsize = [2.0, 1.2]", edit)
    path.write_text(text)
    assert main(["run", str(path), "--fast"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and named in err and err.count("\n") == 1, err


def test_a_table_with_cameras_on_devices_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shutil.copytree(EXPERIMENTS / "lab-7", tmp_path / "lab-7")
    (tmp_path / "configs").mkdir()
    shutil.copy(ROOT / "flocklab" / "configs" / "markers-7.toml", tmp_path / "configs")
    path = tmp_path / "lab.toml"
    path.write_text((EXPERIMENTS / "lab-7.toml").read_text().replace("../configs/", "configs/") + "\n[table]\nsize = [2.0, 1.0]\n")
    assert main(["run", str(path), "--check"]) == 2
    err = capsys.readouterr().err
    assert "lab.toml" in err and "'table'" in err


def _lab_with_cameras(tmp_path: Path, devices: tuple[object, object]) -> Path:
    shutil.copytree(EXPERIMENTS / "lab-7", tmp_path / "exp" / "lab-7")
    (tmp_path / "configs").mkdir()
    shutil.copy(ROOT / "flocklab" / "configs" / "markers-7.toml", tmp_path / "configs")
    text = (EXPERIMENTS / "lab-7.toml").read_text()
    text = text.replace("device = 0", f"device = {json.dumps(devices[0])}").replace("device = 1", f"device = {json.dumps(devices[1])}")
    path = tmp_path / "exp" / "lab.toml"
    path.write_text(text)
    return path


def test_a_camera_device_that_does_not_exist_stops_the_run_before_anything_opens(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A dry run needs no robot ports, so only the cameras can be at fault: the first camera is
    a V4L2 index with no device, the second a path that is no device; the message names the file,
    both fields and both cameras, and no recording is left behind."""
    index = next(k for k in range(40, 200) if not Path(f"/dev/video{k}").exists())
    path = _lab_with_cameras(tmp_path, (index, str(tmp_path / "video-absent")))
    record = tmp_path / "lab.mcap"
    assert main(["run", str(path), "--dry-run", "--record", str(record)]) == 1
    err = capsys.readouterr().err
    assert "lab.toml" in err and err.count("\n") == 1, err
    assert f"field 'cameras[0].device': camera cam0: /dev/video{index} does not exist" in err
    assert "field 'cameras[1].device': camera cam1:" in err
    assert not record.exists()


def test_a_camera_device_that_is_not_a_camera_is_named_with_its_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A device path that exists but OpenCV cannot open as a camera: exit 1 naming the field."""
    fake = tmp_path / "video-fake"
    fake.write_bytes(b"not a camera")
    path = _lab_with_cameras(tmp_path, (str(fake), str(fake)))
    assert main(["run", str(path), "--dry-run", "--no-record"]) == 1
    err = capsys.readouterr().err
    assert "lab.toml" in err and "field 'cameras[0].device'" in err and "cam0" in err and err.count("\n") == 1, err


def test_check_on_the_lab_template_names_devices_and_fields(capsys: pytest.CaptureFixture[str]) -> None:
    """``--check`` on the shipped lab-7.toml: the file is valid; what would run is printed with the
    serial and link settings; missing cameras and ports are listed (exit 1) unless present."""
    code = main(["run", "lab-7", "--check", "--no-record"])
    out = capsys.readouterr().out
    assert "cameras (2):" in out and "cam0: device 0, calibration" in out and "cam1: device 1" in out
    assert "serial 9600 8N2, reply timeout 0.1 s, watchdog 0.5 s, lost after 1 s" in out
    assert "table" not in out.split("markers")[0].split("cameras")[1]  # no synthetic table for device cameras
    cameras_present = Path("/dev/video0").exists() and Path("/dev/video1").exists()
    assert ("MISSING camera cam0: /dev/video0 does not exist" in out) == (not Path("/dev/video0").exists())
    assert code == (0 if cameras_present and all(Path(f"/dev/rfcomm{k}").exists() for k in range(7)) else 1)


def _video_of(frames: Path, video: Path) -> None:
    """Write the PNG frames of the folder ``frames`` (in name order) as an MJPG video at 10 fps."""
    import cv2

    paths = sorted(frames.glob("*.png"))
    first = cv2.imread(str(paths[0]))
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (first.shape[1], first.shape[0]))
    try:
        for path in paths:
            writer.write(cv2.imread(str(path)))
    finally:
        writer.release()


def test_file_cameras_are_read_as_an_image_folder_and_a_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A lab file whose cameras are recorded frames: cam0 an image folder, cam1 a video (MJPG,
    written from the same rendered frames), each with its calibration file; robots on ports, a dry
    run (nothing is sent, so no port is opened): the tracker finds the robots in both."""
    assert main(["render", "-o", str(tmp_path / "ds"), "--robots", "3", "--frames", "12"]) == 0
    capsys.readouterr()
    _video_of(tmp_path / "ds" / "frames" / "cam1", tmp_path / "cam1.avi")
    text = "\n".join([
        "[experiment]\nduration = 1.0",
        "[[cameras]]\nfile = \"ds/frames/cam0\"\ncalibration = \"ds/cam0.yaml\"",
        "[[cameras]]\nfile = \"cam1.avi\"\ncalibration = \"ds/cam1.yaml\"",
        *[f"[[robots]]\nid = {k + 1}\nport = \"{tmp_path / f'absent{k}'}\"" for k in range(3)],
    ])
    (tmp_path / "lab.toml").write_text(text)
    record = tmp_path / "files.mcap"
    assert main(["run", str(tmp_path / "lab.toml"), "--dry-run", "--record", str(record), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["dry_run"] and summary["stop_confirmed"] and summary["steps"] >= 5
    run = RunLog.open(record)
    assert run.manifest["cameras"] == ["cam0", "cam1"] and run.manifest["config"]["link"]["kind"] == "DryLink"
    seen = {name: set() for name in ("cam0", "cam1")}
    for name in seen:
        for _, _, _, p in run.messages([schema.detections_topic(name)]):
            seen[name] |= {int(i) for i in p["markers"]["ids"]}
    assert seen["cam0"] | seen["cam1"] == {1, 2, 3}, seen
    assert seen["cam0"] and seen["cam1"], seen


def test_device_cameras_stamp_their_frames_on_the_run_clock(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Cameras on devices (here videos that OpenCV opens as it opens a device node): their frames
    are stamped on the loop's run clock, so the capture-to-command latency and the pose age at
    send are fractions of a second, not the machine's uptime."""
    assert main(["render", "-o", str(tmp_path / "ds"), "--robots", "3", "--frames", "30"]) == 0
    capsys.readouterr()
    for cam in ("cam0", "cam1"):
        _video_of(tmp_path / "ds" / "frames" / cam, tmp_path / f"{cam}.avi")
    text = "\n".join([
        "[experiment]\nduration = 1.5",
        *[f"[[cameras]]\nname = \"{cam}\"\ndevice = \"{tmp_path / f'{cam}.avi'}\"\ncalibration = \"ds/{cam}.yaml\""
          for cam in ("cam0", "cam1")],
        *[f"[[robots]]\nid = {k + 1}\nport = \"{tmp_path / f'absent{k}'}\"" for k in range(3)],
    ])
    (tmp_path / "lab.toml").write_text(text)
    assert main(["run", str(tmp_path / "lab.toml"), "--dry-run", "--no-record", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["steps"] >= 5, summary
    assert 0.0 <= summary["capture_latency_median"] < 1.0, summary
    assert summary["send_age_median"] is None or 0.0 <= summary["send_age_median"] < 1.0, summary
