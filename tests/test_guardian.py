"""The guardian stops every robot when its controller is killed (SIGKILL) or frozen (SIGSTOP).

The controller is a real process running a :class:`robots.fleet.Fleet` with a guardian against
emulated robots (real ptys) that live in this test process; the emulators' received-command logs,
with their arrival times, show when each robot got ``D,0,0``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from conftest import Spawn
from robots.emulator_config import EmulatorConfig
from robots.emulator_fleet import EmulatorFleet
from robots.errors import PortError, RobotConfigError, Unguarded
from robots.fleet import Fleet, FleetConfig
from robots.guardian import Guardian, GuardianConfig
from robots.khepera import Khepera, KheperaConfig

REPO = Path(__file__).resolve().parent.parent
# Every robot must be at D,0,0 this soon after the controller was killed or frozen (the
# guardian's silence is 0.25 s; the rest is margin for a loaded machine).
WITHIN = 0.5

CONTROLLER = """
import sys
import time
import numpy as np
from robots.fleet import Fleet, FleetConfig, Ticker
from robots.guardian import GuardianConfig
from robots.khepera import KheperaConfig

mode, paths = sys.argv[1], sys.argv[2:]
# the fleet's own watchdog is far away: the stop must come from the guardian
config = FleetConfig(
    robot=KheperaConfig(reply_timeout=0.5), watchdog_timeout=600.0, guardian=GuardianConfig()
)
with Fleet(paths, config) as fleet:
    print(fleet.guardian.pid, flush=True)
    for tick, _ in Ticker(config.period):
        fleet.send_wheel_speeds(np.full((len(paths), 2), 20))
        if mode == "hog" and tick == 10:
            # hold the interpreter: no thread of this process runs any more (a C call that never
            # returns would do the same); the guardian must freeze the process before it writes
            sys.setswitchinterval(1000.0)
            print("hogging", flush=True)
            while True:
                pass
        if mode == "stall" and tick == 10:
            # hold the interpreter for 0.6 s once, then drive on: the robot threads that waited
            # for their replies (which the guardian flushed) retry once they run again
            sys.setswitchinterval(1000.0)
            print("stalling", flush=True)
            start = time.monotonic()
            while time.monotonic() - start < 0.6:
                pass
            sys.setswitchinterval(0.005)
"""


@pytest.fixture
def emulators() -> Iterator[EmulatorFleet]:
    with EmulatorFleet(3, config=EmulatorConfig(seed=11)) as fleet:
        yield fleet
        assert all(e.error is None for e in fleet)


@pytest.fixture
def controller(
    request: pytest.FixtureRequest, spawn: Spawn, emulators: EmulatorFleet
) -> Iterator[tuple[subprocess.Popen[str], int]]:
    mode = getattr(request, "param", "run")
    proc = spawn([sys.executable, "-c", CONTROLLER, mode, *emulators.paths], cwd=REPO)
    try:
        assert proc.stdout is not None
        guardian = int(proc.stdout.readline() or 0)
        for emu in emulators:  # wait until every robot is being driven
            if emu.wait_for(lambda r: r.letter == "D" and r.args == (20, 20), 30.0) is None:
                proc.kill()
                pytest.fail(f"the controller never drove {emu.path}: {proc.communicate()[1]}")
        yield proc, guardian
    finally:
        if proc.poll() is None:  # a stopped controller must run again to die
            os.kill(proc.pid, signal.SIGCONT)
        if guardian and _running(guardian):
            os.kill(guardian, signal.SIGKILL)


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _gone_within(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.01)
    return not _running(pid)


def assert_every_robot_stopped_by_the_guardian(
    emulators: EmulatorFleet, marks: list[int], at: float
) -> None:
    for emu, mark in zip(emulators, marks, strict=True):
        stop = emu.wait_for(lambda r: r.letter == "D" and r.args == (0, 0), 10.0, since=mark)
        assert stop is not None, f"{emu.path} was never stopped"
        assert stop.t - at <= WITHIN, f"{emu.path} stopped {stop.t - at:.3f} s after the signal"
    time.sleep(0.3)  # and nothing moved them again
    for emu in emulators:
        assert [r.args for r in emu.received if r.letter == "D"][-1] == (0, 0)
        assert emu.world.targets(emu.index) == (0.0, 0.0)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_a_killed_or_frozen_controller_leaves_every_robot_stopped(
    emulators: EmulatorFleet, controller: tuple[subprocess.Popen[str], int], sig: signal.Signals
) -> None:
    proc, guardian = controller
    marks = [e.mark() for e in emulators]
    at = time.monotonic()
    os.kill(proc.pid, sig)
    assert_every_robot_stopped_by_the_guardian(emulators, marks, at)
    if sig == signal.SIGSTOP:
        # A controller stopped by somebody else stays stopped. When the stop caught a write under
        # way (the signal lands right after the robots received their commands), the guardian
        # waits until it is continued and that write went out, and stops that robot again.
        os.kill(proc.pid, signal.SIGCONT)
    assert _gone_within(guardian, 10.0)  # the guardian ends itself after acting
    if sig == signal.SIGSTOP:
        # continued, the controller finds its guardian gone and refuses to drive on
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 1 and "guardian" in err, err
        for emu in emulators:
            assert [r.args for r in emu.received if r.letter == "D"][-1] == (0, 0)


@pytest.mark.parametrize("controller", ["hog"], indirect=True)
def test_a_controller_that_holds_the_interpreter_is_frozen_then_its_robots_stopped(
    emulators: EmulatorFleet, controller: tuple[subprocess.Popen[str], int]
) -> None:
    proc, guardian = controller
    marks = [e.mark() for e in emulators]
    assert proc.stdout is not None and proc.stdout.readline().strip() == "hogging"
    at = time.monotonic()
    assert_every_robot_stopped_by_the_guardian(emulators, marks, at)
    assert _gone_within(guardian, 10.0)
    # the guardian continued the process it froze (it is running, hogging, not stopped)
    state = Path(f"/proc/{proc.pid}/stat").read_text().rpartition(")")[2].split()[0]
    assert state in ("R", "S"), state


def _moves_after_the_first_stop(emu: object, mark: int) -> list[tuple[int, ...]]:
    speeds = [r.args for r in emu.received[mark:] if r.letter == "D"]  # type: ignore[attr-defined]
    assert (0, 0) in speeds, f"{emu.path} was never stopped: {speeds}"  # type: ignore[attr-defined]
    return [s for s in speeds[speeds.index((0, 0)):] if s != (0, 0)]


@pytest.mark.parametrize("controller", ["stall"], indirect=True)
def test_a_controller_continued_after_a_freeze_sends_no_moving_command(
    emulators: EmulatorFleet, controller: tuple[subprocess.Popen[str], int]
) -> None:
    proc, guardian = controller
    marks = [e.mark() for e in emulators]
    assert proc.stdout is not None and proc.stdout.readline().strip() == "stalling"
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1 and "guardian" in err, err
    assert _gone_within(guardian, 10.0)
    for emu, mark in zip(emulators, marks, strict=True):
        assert _moves_after_the_first_stop(emu, mark) == [], f"{emu.path}; stderr: {err}"
        assert emu.world.targets(emu.index) == (0.0, 0.0)


@pytest.fixture
def robot(emulators: EmulatorFleet) -> Iterator[Khepera]:
    with Khepera(emulators[0].path, KheperaConfig(reply_timeout=0.5)) as robot:
        yield robot


@pytest.fixture
def guardian(robot: Khepera) -> Iterator[Guardian]:
    fd = robot.fileno()
    assert fd is not None
    guardian = Guardian.start([(fd, robot.port)], GuardianConfig(reply_timeout=1.0, settle=1.0))
    try:
        yield guardian
    finally:
        if guardian.process.poll() is None:
            guardian.process.kill()
        guardian.close()


def test_a_guarded_link_refuses_moving_commands_once_the_guardian_has_gone(
    emulators: EmulatorFleet, robot: Khepera, guardian: Guardian
) -> None:
    robot.guard(guardian.gate, 0)
    robot.set_wheel_speeds(10, 10)
    guardian.process.kill()  # its end of the heartbeat pipe closes with it
    guardian.process.wait()
    mark = emulators[0].mark()
    with pytest.raises(Unguarded, match="guardian has gone"):
        robot.set_wheel_speeds(20, 20)
    assert not robot.write_ahead_wheel_speeds(20, 20)
    robot.stop()  # a stop is never refused
    assert [r.raw for r in emulators[0].received[mark:]] == [b"D,0,0"]


def test_a_port_closed_while_guarded_cannot_be_reopened_and_the_error_says_why(
    robot: Khepera, guardian: Guardian
) -> None:
    robot.guard(guardian.gate, 0)
    robot.version()
    robot.close()  # as the link does after a fault while the device stays
    with pytest.raises(PortError, match="guardian holds the port"):
        robot.version()
    robot.guard(None)
    guardian.close()  # the guardian lets go of the port: it reopens
    time.sleep(0.3)  # the link's reconnect back-off
    assert robot.version()[0]


def test_a_write_under_way_when_the_guardian_acts_is_followed_by_its_stop(
    emulators: EmulatorFleet, robot: Khepera, guardian: Guardian
) -> None:
    emu = emulators[0]
    robot.guard(guardian.gate, 0)
    guardian.gate.enter(0)  # a write has passed its check when the guardian acts ...
    closing = threading.Thread(target=guardian.close)
    closing.start()
    try:
        first = emu.wait_for(lambda r: r.letter == "D" and r.args == (0, 0), 10.0)
        assert first is not None
        time.sleep(0.2)
        assert guardian.alive  # it waits for that write
        robot.guard(None)  # ... and goes out now, late
        robot.write_ahead_wheel_speeds(20, 20)
        guardian.gate.leave(0)
    finally:
        closing.join(30)
    assert not closing.is_alive() and guardian.process.returncode == 0
    assert _moves_after_the_first_stop(emu, emu.received.index(first)) == [(20, 20)]
    assert [r.args for r in emu.received if r.letter == "D"][-1] == (0, 0)
    assert emu.world.targets(emu.index) == (0.0, 0.0)


def test_a_late_d_does_not_pass_for_the_guardians_confirmation(
    emulators: EmulatorFleet, robot: Khepera, guardian: Guardian
) -> None:
    emu = emulators[0]
    emu.faults.latency_s = 0.3  # every reply comes 0.3 s late
    robot.write_ahead_wheel_speeds(20, 20)  # the controller's last command; its d is on the way
    assert emu.wait_for(lambda r: r.letter == "D" and r.args == (20, 20), 10.0) is not None
    emu.faults.drop_command = 1.0  # and the guardian's first stop is lost on the line
    closing = threading.Thread(target=guardian.close)
    closing.start()
    try:
        lost = emu.wait_for(lambda r: r.letter == "D" and not r.applied, 10.0)
        assert lost is not None
        emu.faults.drop_command = 0.0
    finally:
        closing.join(30)
    assert not closing.is_alive() and guardian.process.returncode == 0
    stops = [r for r in emu.received if r.letter == "D" and r.args == (0, 0)]
    assert [r.applied for r in stops][:1] == [False] and any(r.applied for r in stops)
    assert emu.world.targets(emu.index) == (0.0, 0.0)


def test_a_clean_close_ends_the_guardian_and_releases_the_ports(emulators: EmulatorFleet) -> None:
    config = FleetConfig(robot=KheperaConfig(reply_timeout=0.5), guardian=GuardianConfig())
    with Fleet(emulators.paths, config) as fleet:
        assert fleet.guardian is not None and fleet.guardian.alive
        fleet.send_wheel_speeds(np.full((3, 2), 5))
        guardian = fleet.guardian
    assert not guardian.alive and guardian.process.returncode == 0
    with Fleet(emulators.paths, FleetConfig(robot=KheperaConfig(reply_timeout=0.5))):
        pass  # not busy: the guardian let go of the ports
    for emu in emulators:
        assert [r.args for r in emu.received if r.letter == "D"][-1] == (0, 0)


def test_a_url_port_cannot_be_guarded() -> None:
    with pytest.raises(RobotConfigError, match="loop://"):
        Fleet(["loop://"], FleetConfig(guardian=GuardianConfig()))


@pytest.mark.parametrize(
    "kwargs", [{"silence": 0.05, "heartbeat_period": 0.05}, {"attempts": 0}, {"silence": -1.0}]
)
def test_guardian_config_is_validated(kwargs: dict[str, float]) -> None:
    with pytest.raises(RobotConfigError, match="guardian"):
        GuardianConfig(**kwargs)  # type: ignore[arg-type]
