"""``flocklab robots ping | drive | stop | emulate`` against emulated robots on real ptys."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from flocklab.cli import main
from conftest import Spawn
from robots.emulator_fleet import EmulatorFleet
from robots.emulator_config import EmulatorConfig, Faults
from robots.khepera import Khepera
from robots.model import KheperaModel

FLOCKLAB = Path(sys.executable).with_name("flocklab")
# A reply timeout far beyond a round trip on a loaded machine, for the tests that count exactly
# what a robot received (a retried command would arrive twice).
PATIENT = ["--timeout", "1"]


@pytest.fixture
def emulators() -> Iterator[EmulatorFleet]:
    with EmulatorFleet(2, config=EmulatorConfig(seed=9)) as fleet:
        yield fleet
        assert all(e.error is None for e in fleet)


def one_error_line(err: str, port: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("flocklab robots: error: ") and port in lines[0]


def test_ping_prints_version_and_round_trip(
    emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["robots", "ping", *emulators.paths, "--count", "3", *PATIENT]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "rtt median ms" in out[0]
    for path, line in zip(emulators.paths, out[1:], strict=True):
        fields = line.split()
        assert fields[:3] == [path, "5.02", "5.01"]
        assert float(fields[3]) > 0
    assert all(len([r for r in e.received if r.letter == "B"]) == 3 for e in emulators)


def test_ping_a_missing_port_console_script(tmp_path: Path) -> None:
    missing = str(tmp_path / "rfcomm7")
    done = subprocess.run(
        [str(FLOCKLAB), "robots", "ping", missing], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 1
    one_error_line(done.stderr, missing)
    assert "no such device" in done.stderr


def test_ping_a_busy_port(emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str]) -> None:
    path = emulators.paths[0]
    with Khepera(path):
        assert main(["robots", "ping", path]) == 1
    err = capsys.readouterr().err
    one_error_line(err, path)
    assert "busy" in err


def test_ping_a_robot_that_does_not_answer(
    emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str]
) -> None:
    emulators[1].faults.mute = True
    assert main(["robots", "ping", *emulators.paths, "--timeout", "0.5"]) == 1
    captured = capsys.readouterr()
    assert emulators.paths[0] in captured.out  # the robot that answers is still reported
    one_error_line(captured.err, emulators.paths[1])
    assert "no reply" in captured.err


def test_ping_something_that_is_not_a_khepera(capsys: pytest.CaptureFixture[str]) -> None:
    # loop:// echoes every command back: an answer, but never a Khepera reply
    assert main(["robots", "ping", "loop://", "--timeout", "0.02"]) == 1
    err = capsys.readouterr().err
    one_error_line(err, "loop://")
    assert "not a Khepera" in err


def test_drive_then_stop(emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str]) -> None:
    emu = emulators[0]
    args = ["robots", "drive", emu.path, "--v", "0.1", "--omega", "0.4", "--seconds", "0.4",
            "--baud", "115200", *PATIENT]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "stop confirmed" in out
    left, right = KheperaModel().wheel_commands(0.1, 0.4, feedback=False)[0][0].tolist()
    wheels = [r.args for r in emu.received if r.letter == "D"]
    assert wheels.count((left, right)) == 5  # 0.4 s at 80 ms
    assert wheels[-1] == (0, 0)
    assert any(r.letter == "G" for r in emu.received)  # odometry was reset before the drive
    assert "travel left" in out


def test_drive_a_robot_that_falls_silent_still_ends_stopped_or_says_so(
    emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str]
) -> None:
    emulators[0].faults.mute = True
    assert main(["robots", "drive", emulators.paths[0], "--timeout", "0.02"]) == 1
    err = capsys.readouterr().err
    one_error_line(err, emulators.paths[0])
    assert "STOP NOT CONFIRMED" in err


@pytest.mark.parametrize(
    "sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 128 + signal.SIGTERM)]
)
def test_drive_interrupted_stops_the_robot(
    emulators: EmulatorFleet, spawn: Spawn, sig: signal.Signals, code: int
) -> None:
    emu = emulators[0]
    proc = spawn([str(FLOCKLAB), "robots", "drive", emu.path, "--v", "0.1", "--seconds", "60"])
    moving = emu.wait_for(lambda r: r.letter == "D" and r.args == (12, 12), 30.0)
    assert moving is not None, "the drive never started"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err
    assert [r.args for r in emu.received if r.letter == "D"][-1] == (0, 0)
    assert emu.world.targets(emu.index) == (0.0, 0.0)


def test_stop(emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["robots", "stop", *emulators.paths, *PATIENT]) == 0
    out = capsys.readouterr().out
    for emu in emulators:
        assert f"{emu.path}: stopped (d confirmed)" in out
        assert [r.args for r in emu.received if r.letter == "D"] == [(0, 0)]


def test_stop_an_unreachable_robot_fails(
    emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str]
) -> None:
    emulators[0].faults.mute = True
    assert main(["robots", "stop", emulators.paths[0], "--timeout", "0.02",
                 "--stop-timeout", "0.3"]) == 1
    one_error_line(capsys.readouterr().err, emulators.paths[0])


@pytest.mark.parametrize(
    "argv, option",
    [
        (["drive", "X", "--seconds", "0"], "--seconds"),
        (["drive", "X", "--seconds", "61"], "--seconds"),
        (["drive", "X", "--v", "nan"], "--v"),
        (["ping", "X", "--baud", "1234"], "--baud"),
        (["ping", "X", "--timeout", "0"], "--timeout"),
        (["ping", "X", "--retries", "-1"], "--retries"),
        (["ping", "X", "--count", "0"], "--count"),
        (["emulate", "--count", "0"], "--count"),
    ],
)
def test_bad_options_exit_2_naming_the_option(
    argv: list[str], option: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["robots", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and option in err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_emulate_prints_paths_and_runs_until_a_signal(spawn: Spawn, sig: signal.Signals) -> None:
    proc = spawn([str(FLOCKLAB), "robots", "emulate", "--count", "3"])
    assert proc.stdout is not None
    paths = [proc.stdout.readline().strip() for _ in range(3)]
    assert all(os.path.islink(p) for p in paths), paths
    assert main(["robots", "ping", *paths, *PATIENT]) == 0
    assert main(["robots", "drive", paths[1], "--seconds", "0.16", *PATIENT]) == 0
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert not any(os.path.exists(p) for p in paths)  # the links were removed


def test_emulate_bounded_run_with_wire_time() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "flocklab", "robots", "emulate", "--count", "2",
         "--wire-baud", "9600", "--seconds", "0.3"],
        capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert len(done.stdout.split()) == 2


def test_ping_through_a_noise_line_before_every_reply_at_9600_baud(
    capsys: pytest.CaptureFixture[str],
) -> None:
    faults = Faults(baud=9600, bits_per_byte=11, garbage_before_reply=1.0)
    with EmulatorFleet(1, config=EmulatorConfig(seed=3), faults=faults) as fleet:
        assert main(["robots", "ping", *fleet.paths, "--count", "5"]) == 0, capsys.readouterr()
        assert fleet[0].error is None
    out = capsys.readouterr().out.splitlines()
    assert out[1].split()[:3] == [fleet.paths[0], "5.02", "5.01"]


@pytest.mark.parametrize(
    ("v", "omega", "keep", "said"),
    [
        (100.0, 0.0, False, "shape (straight or on the spot) is kept"),
        (0.05, 1e9, False, "curvature omega/v is NOT kept"),
        (0.3, 3.0, True, "curvature omega/v 10 1/m is kept"),
    ],
)
def test_drive_warns_when_the_request_is_clamped(
    emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str],
    v: float, omega: float, keep: bool, said: str,
) -> None:
    emu = emulators[0]
    args = ["robots", "drive", emu.path, "--v", str(v), "--omega", str(omega), "--seconds", "0.08",
            *(["--keep-curvature"] if keep else []), "--baud", "115200", *PATIENT]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "warning" in err and said in err
    model = KheperaModel(saturation="scale" if keep else "clip")
    left, right = model.wheel_commands(v, omega, feedback=False)[0][0].tolist()
    assert f"--v {v:g} m/s --omega {omega:g} rad/s" in err
    assert f"wheel speeds {left},{right}" in err
    assert [r.args for r in emu.received if r.letter == "D"][0] == (left, right)
    if keep:  # one factor on both: the wheels turn in the ratio the request asked for
        sent_v, sent_omega = model.body_velocity([[left, right]])
        assert sent_omega[0] / sent_v[0] == pytest.approx(omega / v, rel=0.05)


def test_drive_within_the_limits_says_nothing(
    emulators: EmulatorFleet, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["robots", "drive", emulators[0].path, "--seconds", "0.08", *PATIENT]
    assert main(args) == 0
    assert "warning" not in capsys.readouterr().err


def test_emulate_replaces_the_stale_links_of_a_killed_emulator(spawn: Spawn, tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "flocklab", "robots", "emulate", "--count", "2",
            "--link-dir", str(tmp_path)]
    first = spawn(argv)
    assert first.stdout is not None
    paths = [first.stdout.readline().strip() for _ in range(2)]
    os.killpg(first.pid, signal.SIGKILL)
    first.communicate()
    assert all(os.path.islink(p) for p in paths)  # left behind, pointing at freed pty numbers
    # another program takes a pty: maybe the number a stale link points at
    master, slave = os.openpty()
    try:
        second = spawn(argv)
        assert second.stdout is not None
        assert [second.stdout.readline().strip() for _ in range(2)] == paths
        for path in paths:  # re-pointed at the new emulator's ptys, which answer
            assert os.readlink(path) != os.ttyname(slave)
        assert main(["robots", "ping", *paths, *PATIENT]) == 0
        # while it runs, a third emulator on the same links is refused, naming the link
        third = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        assert third.returncode == 1 and "held by a running emulator" in third.stderr
        assert paths[0] in third.stderr
        second.send_signal(signal.SIGTERM)
        second.communicate(timeout=30)
        assert second.returncode == 0
    finally:
        os.close(master)
        os.close(slave)
    assert not any(os.path.lexists(p) for p in paths)  # removed at a clean end


def test_emulate_never_replaces_a_link_that_is_not_its_own(tmp_path: Path) -> None:
    foreign = tmp_path / "khepera00"
    foreign.symlink_to("/dev/null")
    done = subprocess.run(
        [sys.executable, "-m", "flocklab", "robots", "emulate", "--count", "2",
         "--link-dir", str(tmp_path), "--seconds", "0.2"],
        capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 1
    one_error_line(done.stderr, str(foreign))
    assert "not an emulator's link" in done.stderr
    assert os.readlink(foreign) == "/dev/null"
    assert not (tmp_path / "khepera01").exists()
