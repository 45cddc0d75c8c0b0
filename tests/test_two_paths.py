"""One stream of (v, omega) requests, two paths, the same wheels and the same poses.

Simulator path: :class:`control.vehicles.Unicycle` with the injected :class:`robots.KheperaModel`
(its wheel grid with carried error, then its arc step over the 0.1 s period).

Lab path: :class:`robots.Fleet` to emulated robots on real pseudo-terminals; the emulator records
the ``D,l,r`` lines it receives and moves its robots in an :class:`robots.world.EmulatedWorld` on a
clock this test holds, so time advances only when the test says (no sleeping for motion).

The emulator's integration error: with an acceleration limit of 254 units per tick the wheels
reach any commanded speed within the first 10 ms tick, and the world then moves each robot along
the same exact arc in 10 ms ticks (one tick, then the rest coasted in one step). Composing those
arcs equals the simulator's single 0.1 s arc up to floating-point rounding, so the poses must agree
to 1e-9 m and 1e-9 rad after 300 ticks. (With the emulator's default acceleration limit of 3 units
per tick, the emulated wheels lag the command, which models the robot's speed controller, not an
integration error, and is not compared here.)
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from control.vehicles import Unicycle
from robots.emulator import EmulatorConfig
from robots.emulator_fleet import EmulatorFleet
from robots.fleet import Fleet, FleetConfig
from robots.khepera import KheperaConfig
from robots.model import KheperaModel
from robots.world import EmulatedWorld

MODEL = KheperaModel()
DT = 0.1
TICK = MODEL.speed_period_s
TICKS_PER_PERIOD = 10
PERIODS = 300
START = np.array([[0.0, 0.0, 0.0], [0.5, 0.2, 1.0], [-0.4, 0.3, -2.5]])


class HeldClock:
    """Seconds on the emulator's world clock: ``n`` whole ticks plus half a tick, so the world's
    count of whole ticks since it started never falls one short by rounding."""

    def __init__(self) -> None:
        self.ticks = 0
        self.offset = 0.0  # 0 while the world reads its start time, half a tick afterwards

    def __call__(self) -> float:
        return (self.ticks + self.offset) * TICK


def requests(periods: int) -> tuple[np.ndarray, np.ndarray]:
    """``(periods, 3)`` forward speeds (m/s) and turn rates (rad/s): robot 0 asks for less than
    one wheel step, robot 1 alternates saturating requests and stops, robot 2 draws at random."""
    rng = np.random.default_rng(8)
    k = np.arange(periods)
    v = np.empty((periods, 3))
    omega = np.empty((periods, 3))
    v[:, 0] = 0.003 + 0.002 * np.sin(k / 7.0)  # below one wheel step (8.3 mm/s)
    omega[:, 0] = 0.05 * np.cos(k / 11.0)  # below one difference step (0.157 rad/s)
    phase = (k // 20) % 3
    v[:, 1] = np.choose(phase, [0.9, -0.9, 0.0])
    omega[:, 1] = np.choose(phase, [5.0, -0.3, 0.0])
    v[:, 2] = rng.uniform(-0.3, 0.3, periods)
    omega[:, 2] = rng.uniform(-2.0, 2.0, periods)
    return v, omega


@pytest.fixture
def lab() -> Iterator[tuple[Fleet, EmulatorFleet, HeldClock]]:
    clock = HeldClock()
    world = EmulatedWorld(clock=clock, model=MODEL)
    clock.offset = 0.5
    config = EmulatorConfig(model=MODEL, accel_units_per_tick=254.0)
    fleet_config = FleetConfig(
        robot=KheperaConfig(model=MODEL, reply_timeout=2.0), watchdog_timeout=60.0, lost_after=60.0
    )
    with (
        EmulatorFleet(len(START), world=world, poses=START.tolist(), config=config) as emulators,
        Fleet(emulators.paths, fleet_config) as fleet,
    ):
        yield fleet, emulators, clock


def wait_confirmed(fleet: Fleet, count: int, timeout: float = 20.0) -> None:
    """Until every robot confirmed ``count`` fleet commands (its ``d`` reply arrived)."""
    deadline = time.monotonic() + timeout
    pause = threading.Event()
    while not all(h.commands_confirmed >= count for h in fleet.health()):
        assert time.monotonic() < deadline, f"not every robot confirmed command {count}"
        pause.wait(0.0005)


def test_simulator_and_lab_send_the_same_wheels_and_reach_the_same_poses(
    lab: tuple[Fleet, EmulatorFleet, HeldClock],
) -> None:
    fleet, emulators, clock = lab
    v, omega = requests(PERIODS)
    car = Unicycle(MODEL)
    xy, theta = START[:, :2].copy(), START[:, 2].copy()
    carry = None
    marks = [emu.mark() for emu in emulators]
    sim_wheels = []
    worst = 0.0
    for k in range(PERIODS):
        wheels, command, carry = car.drive(v[k], omega[k], carry)
        sim_wheels.append(wheels.tolist())
        xy, theta = car.integrate(xy, theta, command, DT)
        fleet.send(v[k], omega[k])
        wait_confirmed(fleet, k + 1)
        clock.ticks += TICKS_PER_PERIOD
        poses = emulators.world.poses()
        worst = max(worst, float(np.abs(poses[:, :2] - xy).max()))
        np.testing.assert_allclose(poses[:, :2], xy, rtol=0, atol=1e-9, err_msg=f"tick {k}")
        dtheta = np.angle(np.exp(1j * (poses[:, 2] - theta)))
        np.testing.assert_allclose(dtheta, 0.0, rtol=0, atol=1e-9, err_msg=f"tick {k}")
    for i, emu in enumerate(emulators):
        lab_wheels = [list(r.args) for r in emu.received[marks[i]:] if r.letter == "D"]
        assert lab_wheels == [w[i] for w in sim_wheels], f"robot {i}: wheel speeds differ"
    sent = np.array(sim_wheels)
    # the stream did what it claims: sub-quantum requests moved robot 0 (by the carried error),
    # robot 1 hit the limits, and the robots travelled far enough for pose errors to show
    delivered, _ = MODEL.body_velocity(sent[:, 0])
    assert np.abs(sent[:, 0]).max() <= 2 and np.any(sent[:, 0] != 0)
    assert delivered.mean() == pytest.approx(v[:, 0].mean(), abs=1e-4)
    assert np.abs(sent[:, 1]).max() >= 50
    assert np.linalg.norm(xy - START[:, :2], axis=1).min() > 0.05
    assert worst < 1e-9
