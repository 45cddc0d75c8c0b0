"""The emulated robots' physics, on a clock the test controls (deterministic, no threads)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.errors import RobotConfigError
from robots.model import KheperaModel
from robots.world import MODE_POSITION, MODE_PWM, MODE_SPEED, EmulatedWorld, WorldConfig

TICK = 0.010
MPP = 1.0 / 12000.0


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def ticks(self, n: int) -> None:
        # a little past the tick boundary, so floating-point sums never fall one short
        self.t += n * TICK + 1e-9


def make_world(config: WorldConfig | None = None) -> tuple[EmulatedWorld, Clock]:
    clock = Clock()
    return EmulatedWorld(config, clock=clock, rng=0), clock


def test_speed_ramps_at_the_acceleration_limit() -> None:
    world, clock = make_world()
    i = world.add_robot(accel_units_per_tick=3.0)
    world.set_speeds(i, 10, -7)
    seen = []
    for _ in range(5):
        clock.ticks(1)
        seen.append(world.speeds(i))
    assert seen == [(3, -3), (6, -6), (9, -7), (10, -7), (10, -7)]
    assert world.counters(i) == (3 + 6 + 9 + 10 + 10, -(3 + 6 + 7 + 7 + 7))
    assert world.status(i) == ((True, MODE_SPEED, 0), (True, MODE_SPEED, 0))


def test_time_only_counts_whole_ticks() -> None:
    world, clock = make_world()
    i = world.add_robot(accel_units_per_tick=200.0)
    world.set_speeds(i, 12, 12)
    clock.t += 0.0099
    assert world.counters(i) == (0, 0)
    clock.t += 0.0002
    assert world.counters(i) == (12, 12)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(-127, 127),
    st.integers(-127, 127),
    st.integers(1, 400),
    st.floats(-math.pi, math.pi),
)
def test_coasting_equals_tick_by_tick(left: int, right: int, n: int, theta: float) -> None:
    """Held speeds give the same counters and pose in one jump as in n single ticks."""
    poses = []
    for step in (n, 1):
        world, clock = make_world()
        i = world.add_robot((0.1, -0.2, theta), accel_units_per_tick=255.0)
        world.set_speeds(i, left, right)
        clock.ticks(1)
        world.pose(i)
        for _ in range(n // step):
            clock.ticks(step)
            world.pose(i)
        poses.append((world.pose(i), world.counters(i)))
    (pose_a, counts_a), (pose_b, counts_b) = poses
    assert counts_a == counts_b == ((n + 1) * left, (n + 1) * right)
    assert pose_a[:2] == pytest.approx(pose_b[:2], abs=1e-9)
    assert math.remainder(pose_a[2] - pose_b[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.integers(-127, 127), st.integers(-127, 127), st.integers(1, 300))
def test_pose_follows_the_exact_arc(left: int, right: int, n: int) -> None:
    model = KheperaModel()
    world, clock = make_world()
    i = world.add_robot(accel_units_per_tick=255.0)
    world.set_speeds(i, left, right)
    clock.ticks(n)
    x, y, theta = world.pose(i)
    ds = (left + right) / 2 * MPP * n
    dtheta = (right - left) * MPP * n / model.wheel_base_m
    if abs(dtheta) < 1e-12:
        expected = (ds, 0.0)
    else:
        radius = ds / dtheta
        expected = (radius * math.sin(dtheta), radius * (1 - math.cos(dtheta)))
    assert (x, y) == pytest.approx(expected, abs=1e-9)
    assert math.remainder(theta - dtheta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert -math.pi <= theta < math.pi  # the one convention: [-pi, pi)


def test_counters_wrap_and_reset() -> None:
    world, clock = make_world()
    i = world.add_robot(accel_units_per_tick=255.0)
    world.set_counters(i, 2**31 - 5, -(2**31) + 5)
    world.set_speeds(i, 10, -10)
    clock.ticks(1)
    assert world.counters(i) == (-(2**31) + 5, 2**31 - 5)
    world.reset_robot(i)
    assert world.counters(i) == (0, 0) and world.speeds(i) == (0, 0)
    clock.ticks(10)
    assert world.counters(i) == (0, 0)


def test_position_mode_follows_the_profile() -> None:
    world, clock = make_world()
    i = world.add_robot()
    world.set_profile(i, 10, 64, 20, 128)  # 1 and 2 speed units per tick with the default divisor
    world.move_to(i, 500, -500)
    speeds = []
    for _ in range(120):
        clock.ticks(1)
        speeds.append(world.speeds(i))
    left = [s[0] for s in speeds]
    right = [s[1] for s in speeds]
    assert max(left) == 10 and min(right) == -20
    assert all(abs(b - a) <= 1 for a, b in zip(left, left[1:], strict=False))
    assert all(abs(b - a) <= 2 for a, b in zip(right, right[1:], strict=False))
    assert world.counters(i) == (500, -500)
    assert world.status(i) == ((True, MODE_POSITION, 0), (True, MODE_POSITION, 0))
    assert all(c <= 500 for c in np.cumsum(left))  # no overshoot
    world.set_speeds(i, 0, 0)
    assert world.status(i)[0][1] == MODE_SPEED


def test_pwm_is_proportional() -> None:
    world, clock = make_world()
    i = world.add_robot(accel_units_per_tick=255.0, pwm_full_scale_units=100.0)
    world.set_pwm(i, 255, -51)
    clock.ticks(1)
    assert world.speeds(i) == (100, -20)
    assert world.status(i)[1][1] == MODE_PWM


def test_robots_share_time() -> None:
    world, clock = make_world()
    a = world.add_robot((0.0, 0.0, 0.0), accel_units_per_tick=255.0)
    b = world.add_robot((1.0, 0.0, math.pi / 2), accel_units_per_tick=255.0)
    world.set_speeds(a, 12, 12)
    world.set_speeds(b, 24, 24)
    clock.ticks(100)
    poses = world.poses()
    assert poses.shape == (2, 3)
    assert poses[0, :2] == pytest.approx([0.1, 0.0])
    assert poses[1, :2] == pytest.approx([1.0, 0.2])


def test_empty_world() -> None:
    world, clock = make_world()
    clock.ticks(3)
    assert world.poses().shape == (0, 3)
    assert len(world) == 0


# -- proximity -------------------------------------------------------------------------------


def test_proximity_falls_with_distance_and_vanishes_beyond_range() -> None:
    readings = []
    for gap in (0.0, 0.005, 0.01, 0.02, 0.03, 0.04, 0.049, 0.06):
        world, _ = make_world()
        me = world.add_robot((0.0, 0.0, 0.0))
        world.add_robot((0.07 + gap, 0.0, 0.0))
        readings.append(world.proximity(me))
    front = [max(r[2], r[3]) for r in readings]
    assert front[0] > 900
    assert all(a > b for a, b in zip(front[:-2], front[1:-1], strict=False))
    assert front[-1] == 0
    assert all(r[0] == r[5] == r[6] == r[7] == 0 for r in readings)


@pytest.mark.parametrize(
    ("angle", "sensors"),
    [(90.0, {0}), (45.0, {1}), (-45.0, {4}), (-90.0, {5}), (180.0, {6, 7})],
)
def test_each_sensor_looks_its_own_way(angle: float, sensors: set[int]) -> None:
    world, _ = make_world()
    me = world.add_robot((0.0, 0.0, 0.3))
    direction = 0.3 + math.radians(angle)
    world.add_robot((0.09 * math.cos(direction), 0.09 * math.sin(direction), 0.0))
    readings = world.proximity(me)
    strongest = max(readings)
    assert strongest > 0
    assert {k for k, v in enumerate(readings) if v == strongest} <= sensors
    assert {k for k, v in enumerate(readings) if v > 0} <= sensors | {
        (k + d) % 8 for k in sensors for d in (-1, 1)
    }


def test_walls_are_seen_and_arena_builds_four() -> None:
    config = WorldConfig.arena(-0.5, -0.5, 0.5, 0.5)
    assert len(config.walls) == 4
    world, _ = make_world(config)
    centre = world.add_robot((0.0, 0.0, 0.0))
    near_east = world.add_robot((0.5 - 0.035 - 0.01, 0.0, 0.0))
    corner = world.add_robot((-0.46, -0.46, math.radians(-135)))
    assert world.proximity(centre) == (0,) * 8
    east = world.proximity(near_east)
    assert east[2] == east[3] > east[1] == east[4] > 0  # the 45-degree pair sees it too
    assert east[0] == east[5] == east[6] == east[7] == 0
    into_corner = world.proximity(corner)
    assert into_corner[2] > 0 and into_corner[3] > 0


def test_sensor_noise_is_seeded() -> None:
    config = WorldConfig(proximity_noise=20.0)
    runs = []
    for _ in range(2):
        world = EmulatedWorld(config, clock=Clock(), rng=42)
        me = world.add_robot((0.0, 0.0, 0.0))
        world.add_robot((0.08, 0.0, 0.0))
        runs.append([world.proximity(me) for _ in range(5)])
    assert runs[0] == runs[1]
    values = np.array(runs[0])
    assert np.all((values >= 0) & (values <= 1023))
    assert len({r[2] for r in runs[0]}) > 1


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("tick_s", 0.0),
        ("sensor_range_m", math.inf),
        ("proximity_noise", -1.0),
        ("proximity_max", 2000),
        ("sensor_angles_rad", (0.0,) * 7),
        ("walls", ((0.0, 0.0, 1.0),)),
    ],
)
def test_world_config_is_validated(field: str, value: object) -> None:
    with pytest.raises(RobotConfigError, match=field.split("_rad")[0]):
        WorldConfig(**{field: value})  # type: ignore[arg-type]


def test_add_robot_is_validated() -> None:
    world, _ = make_world()
    with pytest.raises(RobotConfigError, match="pose"):
        world.add_robot((0.0, math.nan, 0.0))
    with pytest.raises(RobotConfigError, match="accel"):
        world.add_robot(accel_units_per_tick=0.0)
    with pytest.raises(RobotConfigError, match="model"):
        world.add_robot(model=KheperaModel(wheel_base_m=0.052))
    with pytest.raises(RobotConfigError, match="speed_period_s"):
        EmulatedWorld(WorldConfig(tick_s=0.02))


def test_default_profile_applies_until_j_and_after_reset() -> None:
    world, clock = make_world()
    i = world.add_robot(profile=(5, 64, 7, 64))
    world.move_to(i, 300, 300)
    clock.ticks(20)
    assert world.speeds(i) == (5, 7)
    world.set_profile(i, 12, 64, 12, 64)
    clock.ticks(8)
    assert world.speeds(i) == (12, 12)
    world.reset_robot(i)
    world.move_to(i, 300, 300)
    clock.ticks(20)
    assert world.speeds(i) == (5, 7)
