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
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from conftest import Spawn
from robots.emulator_config import EmulatorConfig
from robots.emulator_fleet import EmulatorFleet
from robots.errors import RobotConfigError
from robots.fleet import Fleet, FleetConfig
from robots.guardian import GuardianConfig
from robots.khepera import KheperaConfig

REPO = Path(__file__).resolve().parent.parent
# Every robot must be at D,0,0 this soon after the controller was killed or frozen (the
# guardian's silence is 0.25 s; the rest is margin for a loaded machine).
WITHIN = 0.5

CONTROLLER = """
import sys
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
    assert _gone_within(guardian, 10.0)  # the guardian ends itself after acting
    if sig == signal.SIGSTOP:
        # continued, the controller finds its guardian gone and refuses to drive on
        os.kill(proc.pid, signal.SIGCONT)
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
