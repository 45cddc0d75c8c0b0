"""Stop guarantees: every reachable robot gets ``D,0,0``, confirmed, however the controller ends.

The controlling process runs in a subprocess driving emulated robots that live in this test
process; it is ended by SIGTERM, SIGHUP, SIGINT (Ctrl-C) and by an unhandled exception, and the
emulators must have received ``D,0,0`` as their last wheel command.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.emulator_fleet import EmulatorFleet
from robots.emulator_config import EmulatorConfig
from robots.errors import RobotConfigError
from robots.khepera import Khepera, KheperaConfig
from robots.safety import StopOnExit, Watchdog, stop_robots
from conftest import Spawn

REPO = Path(__file__).resolve().parent.parent

CONTROLLER = """
import sys
import numpy as np
from robots.fleet import Fleet, FleetConfig, Ticker
from robots.safety import StopOnExit

mode, paths = sys.argv[1], sys.argv[2:]
# the watchdog is far away: the stop must come from the exit path
config = FleetConfig(watchdog_timeout=600.0)
with Fleet(paths, config) as fleet, StopOnExit(fleet):
    for tick, _ in Ticker(config.period):
        fleet.send_wheel_speeds(np.full((len(paths), 2), 20))
        if mode == "exception" and tick == 5:
            raise RuntimeError("controller bug")
"""

# A reply timeout far beyond a round trip on a loaded machine: only injected faults time out.
ROBOT = KheperaConfig(reply_timeout=0.5, reconnect_initial=0.02, reconnect_max=0.1)
# For a robot that is made mute: one short attempt per stop, so that stop_until's loop ends each
# try well within the stop's deadline and reports the robot's own error.
MUTE = KheperaConfig(reply_timeout=0.05, stop_retries=0)


@pytest.fixture
def emulators() -> Iterator[EmulatorFleet]:
    with EmulatorFleet(3, config=EmulatorConfig(seed=5)) as fleet:
        yield fleet
        assert all(e.error is None for e in fleet)


def last_d(emu: object) -> tuple[int | str, ...]:
    return [r.args for r in emu.received if r.letter == "D"][-1]  # type: ignore[attr-defined]


def start_controller(spawn: Spawn, mode: str, emulators: EmulatorFleet) -> subprocess.Popen[str]:
    proc = spawn([sys.executable, "-c", CONTROLLER, mode, *emulators.paths], cwd=REPO)
    for emu in emulators:  # wait until every robot is being driven
        if emu.wait_for(lambda r: r.letter == "D" and r.args == (20, 20), 30.0) is None:
            proc.kill()
            out, err = proc.communicate()
            pytest.fail(f"the controller never drove {emu.path}: {err}")
    return proc


@pytest.mark.parametrize(
    "sig, codes",
    [
        (signal.SIGTERM, {128 + signal.SIGTERM}),
        (signal.SIGINT, {130, -signal.SIGINT}),
        (signal.SIGHUP, {128 + signal.SIGHUP}),
    ],
)
def test_killed_controller_stops_every_robot(
    emulators: EmulatorFleet, spawn: Spawn, sig: signal.Signals, codes: set[int]
) -> None:
    proc = start_controller(spawn, "run", emulators)
    marks = [e.mark() for e in emulators]
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode in codes, err
    for emu, mark in zip(emulators, marks, strict=True):
        assert emu.wait_for(lambda r: r.letter == "D" and r.args == (0, 0), 0.0, since=mark)
        assert last_d(emu) == (0, 0)  # and nothing moved it again afterwards
        assert emu.world.targets(emu.index) == (0.0, 0.0)


def test_controller_dying_of_an_exception_stops_every_robot(
    emulators: EmulatorFleet, spawn: Spawn
) -> None:
    proc = start_controller(spawn, "exception", emulators)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1
    assert "RuntimeError: controller bug" in err
    for emu in emulators:
        assert last_d(emu) == (0, 0)
        assert emu.world.targets(emu.index) == (0.0, 0.0)


def test_stop_on_exit_with_plain_robots(emulators: EmulatorFleet) -> None:
    robots = [Khepera(p, ROBOT) for p in emulators.paths]
    try:
        guard = StopOnExit(robots)
        with pytest.raises(ZeroDivisionError), guard:
            for r in robots:
                r.set_wheel_speeds(10, -10)
            _ = 1 / 0
        assert guard.report is not None and guard.report.all_confirmed
        assert all(last_d(e) == (0, 0) for e in emulators)
    finally:
        for r in robots:
            r.close()


def test_stop_on_exit_after_a_normal_end_reports(emulators: EmulatorFleet) -> None:
    reports = []
    robots = [Khepera(p, ROBOT) for p in emulators.paths]
    try:
        with StopOnExit(robots, on_report=reports.append):
            robots[0].set_wheel_speeds(4, 4)
        assert len(reports) == 1 and reports[0].all_confirmed
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_DFL
    finally:
        for r in robots:
            r.close()


def test_an_unreachable_robot_does_not_hold_up_the_others(emulators: EmulatorFleet) -> None:
    configs = (ROBOT, MUTE, ROBOT)
    robots = [Khepera(p, c) for p, c in zip(emulators.paths, configs, strict=True)]
    try:
        for r in robots:
            r.set_wheel_speeds(6, 6)
        emulators[1].faults.mute = True
        emulators[2].lose_link()
        report = stop_robots(robots, timeout=1.0)
    finally:
        for r in robots:
            r.close()
    assert report.confirmed == (True, False, False)
    assert last_d(emulators[0]) == (0, 0)
    unconfirmed = report.unconfirmed()
    assert emulators.paths[1] in unconfirmed[0] and "no reply" in unconfirmed[0]
    assert emulators.paths[2] in unconfirmed[1]


def test_a_stop_waits_for_a_link_that_comes_back(emulators: EmulatorFleet) -> None:
    with Khepera(emulators.paths[0], ROBOT) as robot:
        robot.set_wheel_speeds(8, 8)
        emulators[0].lose_link(down_for=0.2)
        report = stop_robots([robot], timeout=10.0)
    assert report.all_confirmed
    assert last_d(emulators[0]) == (0, 0)


@settings(max_examples=60)
@given(
    timeout=st.floats(0.01, 10.0),
    feeds=st.lists(st.floats(0.0, 100.0), max_size=5).map(sorted),
    now=st.floats(0.0, 200.0),
)
def test_watchdog_fires_exactly_when_commands_stopped_long_enough(
    timeout: float, feeds: list[float], now: float
) -> None:
    dog = Watchdog(timeout)
    fed = [t for t in feeds if t <= now]
    for t in fed:
        dog.feed(t)
    if not fed:
        assert not dog.due(now) and dog.remaining(now) is None
        return
    assert dog.due(now) == (now >= fed[-1] + timeout)
    remaining = dog.remaining(now)
    assert remaining is not None and remaining == pytest.approx(max(0.0, fed[-1] + timeout - now))
    dog.disarm()
    assert not dog.due(now + 1e6)


@pytest.mark.parametrize("timeout", [0.0, -1.0, float("nan"), 1e9])
def test_watchdog_timeout_is_validated(timeout: float) -> None:
    with pytest.raises(RobotConfigError, match="watchdog_timeout"):
        Watchdog(timeout)
