"""The physical side of emulated Khepera II robots: motion, encoders and proximity sensors.

:class:`EmulatedWorld` holds every emulated robot of a scene as numpy arrays and advances them all
at once in the robot's own control period (10 ms ticks), so robots that share a world see each
other with their IR sensors. The protocol side lives in :mod:`robots.emulator`.

Model, per robot and tick (``tick_s``, 10 ms):

1. each wheel's speed moves toward its target by at most its acceleration (speed units per tick),
   like the on-board PID would; in position mode (C) the target speed follows a trapezoidal
   profile toward the target position (J's maximum speed and acceleration);
2. the encoder counters advance by the speed (a speed unit *is* pulses per tick);
3. the pose follows the exact arc of a unicycle with those wheel speeds
   (:meth:`robots.model.KheperaModel.arc_step`, the simulator's step).

Frames: world ``x, y`` in metres, heading ``theta`` in radians counter-clockwise from the world x
axis, in [-pi, pi) (see ``docs/frames-and-units.md``). Robots are discs of the model's
``diameter_m``; they do not collide (they pass through each other and through walls), which the
tests of a controller must keep in mind.

Time comes from a clock (``time.monotonic`` by default); a test may pass its own and call
:meth:`EmulatedWorld.advance_to`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robots.errors import RobotConfigError
from robots.model import KheperaModel
from robots.units import wrap_int32

__all__ = [
    "MODE_POSITION",
    "MODE_PWM",
    "MODE_SPEED",
    "EmulatedWorld",
    "WorldConfig",
]

MODE_POSITION = 0
MODE_SPEED = 1
MODE_PWM = 2

# Khepera II IR sensors, counter-clockwise from the heading: 0 left, 1 front-left 45, 2 and 3
# nearly straight ahead, 4 front-right 45, 5 right, 6 and 7 at the back (K-Team's layout).
KHEPERA_SENSOR_ANGLES_DEG = (90.0, 45.0, 10.0, -10.0, -45.0, -90.0, -170.0, 170.0)


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """The z component of the cross product of 2-vectors along the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _rectangle(x0: float, y0: float, x1: float, y1: float) -> tuple[tuple[float, ...], ...]:
    return ((x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0))


@dataclass(frozen=True)
class WorldConfig:
    """The scene and the sensor model, validated on construction.

    Attributes
    ----------
    walls:
        Wall segments ``(x0, y0, x1, y1)`` in world metres. :meth:`arena` builds a rectangle.
    sensor_angles_rad:
        Mounting angles of the 8 IR sensors, radians counter-clockwise from the heading; each
        sensor sits on the body's rim and looks radially outward.
    sensor_range_m:
        Distance beyond which a sensor reads 0, metres (about 5 cm on a Khepera II).
    sensor_half_angle_rad:
        Half the opening angle of a sensor's cone, radians.
    proximity_max:
        The reading at contact (10-bit: 1023).
    proximity_noise:
        Standard deviation of additive Gaussian noise on every reading, counts (0: none).
    tick_s:
        The robot's control period, seconds; it must equal the model's ``speed_period_s`` (a
        speed unit is pulses per tick).
    """

    walls: tuple[tuple[float, float, float, float], ...] = ()
    sensor_angles_rad: tuple[float, ...] = tuple(map(math.radians, KHEPERA_SENSOR_ANGLES_DEG))
    sensor_range_m: float = 0.05
    sensor_half_angle_rad: float = math.radians(20.0)
    proximity_max: int = 1023
    proximity_noise: float = 0.0
    tick_s: float = 0.010

    def __post_init__(self) -> None:
        for name in ("sensor_range_m", "sensor_half_angle_rad", "tick_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise RobotConfigError(f"{name}: must be a positive finite number, got {value!r}")
        if not (math.isfinite(self.proximity_noise) and self.proximity_noise >= 0):
            raise RobotConfigError(f"proximity_noise: must be >= 0, got {self.proximity_noise!r}")
        if not 1 <= self.proximity_max <= 1023:
            raise RobotConfigError(
                f"proximity_max: must be in 1..1023, got {self.proximity_max!r}"
            )
        if len(self.sensor_angles_rad) != 8:
            raise RobotConfigError(
                "sensor_angles_rad: the Khepera II has 8 sensors, "
                f"got {len(self.sensor_angles_rad)}"
            )
        for i, wall in enumerate(self.walls):
            if len(wall) != 4 or not all(math.isfinite(c) for c in wall):
                raise RobotConfigError(f"walls[{i}]: must be 4 finite numbers (x0, y0, x1, y1)")

    @classmethod
    def arena(cls, x0: float, y0: float, x1: float, y1: float, **kwargs: object) -> WorldConfig:
        """A world walled in by the rectangle with corners ``(x0, y0)``, ``(x1, y1)``, metres."""
        return cls(walls=_rectangle(x0, y0, x1, y1), **kwargs)  # type: ignore[arg-type]


@dataclass
class _Robot:
    """Per-robot parameters fixed when the robot is added."""

    model: KheperaModel
    accel: float  # speed units per tick
    profile_acc_divisor: float
    pwm_full_scale_units: float
    start_pose: tuple[float, float, float]
    default_profile: tuple[int, int, int, int]


class EmulatedWorld:
    """Robots and walls in one plane, advanced together in 10 ms ticks. Thread-safe.

    Parameters
    ----------
    config:
        Walls and the sensor model.
    model:
        The robots' body: wheel base, speed unit, size (every robot of a world shares it).
    clock:
        Seconds, monotonic; :func:`time.monotonic` by default.
    rng:
        Seed or generator for the sensor noise.
    """

    def __init__(
        self,
        config: WorldConfig | None = None,
        *,
        model: KheperaModel | None = None,
        clock: Callable[[], float] = time.monotonic,
        rng: int | np.random.Generator | None = None,
    ) -> None:
        self.config = config or WorldConfig()
        self.model = model or KheperaModel()
        if self.model.speed_period_s != self.config.tick_s:
            raise RobotConfigError(
                f"model.speed_period_s: {self.model.speed_period_s} s differs from the world's "
                f"tick_s {self.config.tick_s} s (a speed unit is pulses per tick)"
            )
        self._clock = clock
        self._rng = np.random.default_rng(rng)
        self._lock = threading.RLock()
        self._robots: list[_Robot] = []
        self._time = clock()
        self._pose = np.empty((0, 3))
        self._counters = np.empty((0, 2))  # pulses, unwrapped, float (fractional while ramping)
        self._speed = np.empty((0, 2))  # actual speed, units (pulses per tick)
        self._target = np.empty((0, 2))  # speed target, units (speed and PWM modes)
        self._goal = np.empty((0, 2))  # position target, pulses (position mode)
        self._vmax = np.empty((0, 2))  # J: maximum speed in position mode, units
        self._acc = np.empty((0, 2))  # per-wheel acceleration limit in use, units per tick
        self._profile_acc = np.empty((0, 2))  # J: acceleration of position mode, units per tick
        self._mode = np.empty((0, 2), dtype=np.int64)
        self._walls = np.asarray(self.config.walls, dtype=np.float64).reshape(-1, 4)
        self._angles = np.asarray(self.config.sensor_angles_rad, dtype=np.float64)

    # -- robots -------------------------------------------------------------------------------

    def add_robot(
        self,
        pose: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        model: KheperaModel | None = None,
        accel_units_per_tick: float = 3.0,
        profile_acc_divisor: float = 64.0,
        pwm_full_scale_units: float = 127.0,
        profile: tuple[int, int, int, int] = (20, 64, 20, 64),
    ) -> int:
        """Add a robot at ``pose`` ``(x, y, theta)`` (metres, radians); return its index.

        ``model`` must be the world's (None: the world's); ``accel_units_per_tick`` limits the
        speed controller (speed units per 10 ms tick);
        ``profile_acc_divisor``, ``pwm_full_scale_units`` and ``profile`` (J's default
        ``vmax_l, acc_l, vmax_r, acc_r``) are as in :class:`robots.emulator.EmulatorConfig`.
        """
        if model is not None and model != self.model:
            raise RobotConfigError(
                f"model: a robot's model {model} differs from the world's {self.model}"
            )
        if len(pose) != 3 or not all(math.isfinite(c) for c in pose):
            raise RobotConfigError(f"pose: must be 3 finite numbers (x, y, theta), got {pose!r}")
        for name, value in (
            ("accel_units_per_tick", accel_units_per_tick),
            ("profile_acc_divisor", profile_acc_divisor),
            ("pwm_full_scale_units", pwm_full_scale_units),
        ):
            if not (math.isfinite(value) and value > 0):
                raise RobotConfigError(f"{name}: must be a positive finite number, got {value!r}")
        robot = _Robot(
            model=self.model,
            accel=float(accel_units_per_tick),
            profile_acc_divisor=float(profile_acc_divisor),
            pwm_full_scale_units=float(pwm_full_scale_units),
            start_pose=(float(pose[0]), float(pose[1]), float(pose[2])),
            default_profile=tuple(int(v) for v in profile),  # type: ignore[arg-type]
        )
        with self._lock:
            self._advance(self._clock())
            self._robots.append(robot)
            vmax_l, acc_l, vmax_r, acc_r = robot.default_profile
            self._pose = np.vstack([self._pose, robot.start_pose])
            self._counters = np.vstack([self._counters, [0.0, 0.0]])
            self._speed = np.vstack([self._speed, [0.0, 0.0]])
            self._target = np.vstack([self._target, [0.0, 0.0]])
            self._goal = np.vstack([self._goal, [0.0, 0.0]])
            self._vmax = np.vstack([self._vmax, [vmax_l, vmax_r]])
            self._acc = np.vstack([self._acc, [robot.accel, robot.accel]])
            divisor = robot.profile_acc_divisor
            self._profile_acc = np.vstack([self._profile_acc, [acc_l / divisor, acc_r / divisor]])
            self._mode = np.vstack([self._mode, [MODE_SPEED, MODE_SPEED]])
            return len(self._robots) - 1

    def __len__(self) -> int:
        with self._lock:
            return len(self._robots)

    # -- time ---------------------------------------------------------------------------------

    def advance_to(self, now: float) -> None:
        """Integrate every robot up to ``now`` (seconds on the world's clock), in whole ticks."""
        with self._lock:
            self._advance(now)

    def _advance(self, now: float) -> None:
        ticks = int((now - self._time) / self.config.tick_s)
        if ticks <= 0:
            return
        self._time += ticks * self.config.tick_s
        if not self._robots:
            return
        with np.errstate(under="ignore"):  # subnormal angles or speeds flush to zero: harmless
            while ticks > 0 and not self._steady():
                self._tick()
                ticks -= 1
            if ticks > 0:
                self._coast(ticks)

    def _steady(self) -> bool:
        return bool(np.all(self._mode != MODE_POSITION) and np.all(self._speed == self._target))

    def _tick(self) -> None:
        desired = self._target.copy()
        pos = self._mode == MODE_POSITION
        if np.any(pos):
            remaining = self._goal - self._counters
            # the fastest speed from which decelerating by acc per tick stops within remaining
            braking = self._acc * (np.sqrt(2.0 * np.abs(remaining) / self._acc + 0.25) - 0.5)
            magnitude = np.minimum(np.abs(remaining), self._vmax)
            magnitude = np.minimum(magnitude, np.maximum(braking, 1.0))
            desired = np.where(pos, np.sign(remaining) * magnitude, desired)
        gap = desired - self._speed
        within = np.abs(gap) <= self._acc
        self._speed = np.where(within, desired, self._speed + np.sign(gap) * self._acc)
        self._counters = self._counters + self._speed
        self._move(self._speed, 1)

    def _coast(self, ticks: int) -> None:
        self._counters = self._counters + self._speed * ticks
        self._move(self._speed, ticks)

    def _move(self, speed: NDArray[np.float64], ticks: int) -> None:
        """Exact unicycle arc for wheel speeds (speed units) held ``ticks`` ticks."""
        v, omega = self.model.body_velocity(speed)
        xy, theta = self.model.arc_step(
            self._pose[:, :2], self._pose[:, 2], v, omega, ticks * self.config.tick_s
        )
        self._pose[:, :2] = xy
        self._pose[:, 2] = theta

    # -- commands (device units) ----------------------------------------------------------------

    def set_speeds(self, i: int, left: float, right: float) -> None:
        """D: speed mode with targets ``left, right`` in speed units."""
        with self._lock:
            self._advance(self._clock())
            self._mode[i] = MODE_SPEED
            self._target[i] = (left, right)
            self._acc[i] = self._robots[i].accel

    def set_pwm(self, i: int, left: int, right: int) -> None:
        """P: open-loop PWM -255..255, emulated as a speed target proportional to the PWM."""
        with self._lock:
            self._advance(self._clock())
            scale = self._robots[i].pwm_full_scale_units / 255.0
            self._mode[i] = MODE_PWM
            self._target[i] = (round(left * scale), round(right * scale))
            self._acc[i] = self._robots[i].accel

    def move_to(self, i: int, left: int, right: int) -> None:
        """C: position mode toward counter values ``left, right`` (pulses), with J's profile."""
        with self._lock:
            self._advance(self._clock())
            self._mode[i] = MODE_POSITION
            self._goal[i] = (left, right)
            self._target[i] = (0.0, 0.0)
            self._acc[i] = self._profile_acc[i]

    def set_profile(
        self, i: int, vmax_left: int, acc_left: int, vmax_right: int, acc_right: int
    ) -> None:
        """J: maximum speed (units) and acceleration (J units) of position mode.

        One J acceleration unit is taken as ``1 / profile_acc_divisor`` speed units per tick
        (unconfirmed by any source); 0 is raised to one J unit so a profile always moves.
        """
        with self._lock:
            self._advance(self._clock())
            divisor = self._robots[i].profile_acc_divisor
            self._vmax[i] = (vmax_left, vmax_right)
            self._profile_acc[i] = np.maximum([acc_left, acc_right], 1.0) / divisor
            if np.any(self._mode[i] == MODE_POSITION):
                self._acc[i] = self._profile_acc[i]

    def set_counters(self, i: int, left: int, right: int) -> None:
        """G: set the position counters (pulses)."""
        with self._lock:
            self._advance(self._clock())
            self._counters[i] = (left, right)

    def reset_robot(self, i: int) -> None:
        """A robot reset: stopped, speed mode, counters 0, default profile. The pose is kept."""
        with self._lock:
            self._advance(self._clock())
            robot = self._robots[i]
            self._mode[i] = MODE_SPEED
            self._speed[i] = 0.0
            self._target[i] = 0.0
            self._counters[i] = 0.0
            self._goal[i] = 0.0
            self._vmax[i] = (robot.default_profile[0], robot.default_profile[2])
            self._acc[i] = robot.accel
            self._profile_acc[i] = (
                robot.default_profile[1] / robot.profile_acc_divisor,
                robot.default_profile[3] / robot.profile_acc_divisor,
            )

    # -- readings -----------------------------------------------------------------------------

    def counters(self, i: int) -> tuple[int, int]:
        """H: the position counters, pulses, as the robot reports them (signed 32-bit wrap)."""
        with self._lock:
            self._advance(self._clock())
            wrapped = wrap_int32(np.rint(self._counters[i]).astype(np.int64))
            return int(wrapped[0]), int(wrapped[1])

    def speeds(self, i: int) -> tuple[int, int]:
        """E: the actual wheel speeds, speed units (rounded to whole units)."""
        with self._lock:
            self._advance(self._clock())
            left, right = np.rint(self._speed[i])
            return int(left), int(right)

    def targets(self, i: int) -> tuple[float, float]:
        """The speed targets of speed/PWM mode, speed units."""
        with self._lock:
            return float(self._target[i, 0]), float(self._target[i, 1])

    def status(self, i: int) -> tuple[tuple[bool, int, int], tuple[bool, int, int]]:
        """K: per wheel ``(on_target, mode, error)``, error in pulses or speed units."""
        with self._lock:
            self._advance(self._clock())
            wheels = []
            for w in (0, 1):
                mode = int(self._mode[i, w])
                if mode == MODE_POSITION:
                    error = self._goal[i, w] - self._counters[i, w]
                    on_target = abs(error) < 0.5 and abs(self._speed[i, w]) < 0.5
                else:
                    error = self._target[i, w] - self._speed[i, w]
                    on_target = abs(error) < 0.5
                wheels.append((bool(on_target), mode, int(round(error))))
            return wheels[0], wheels[1]

    def pose(self, i: int) -> tuple[float, float, float]:
        """The robot's pose ``(x, y, theta)``: world metres and radians."""
        with self._lock:
            self._advance(self._clock())
            x, y, theta = self._pose[i]
            return float(x), float(y), float(theta)

    def poses(self) -> NDArray[np.float64]:
        """Every robot's pose, shape ``(n, 3)``: world metres and radians."""
        with self._lock:
            self._advance(self._clock())
            return self._pose.copy()

    def proximity(self, i: int) -> tuple[int, ...]:
        """N: the 8 IR proximity readings of robot ``i`` (0..proximity_max, higher = closer).

        Each sensor reads ``max * (1 - d / range)**2`` for the distance ``d`` to the nearest
        surface inside its cone (another robot's disc, or a wall), 0 beyond ``range``, plus the
        configured noise.
        """
        with self._lock:
            self._advance(self._clock())
            distance = self._sensor_distances(i)
            cfg = self.config
            with np.errstate(under="ignore"):
                closeness = np.clip(1.0 - distance / cfg.sensor_range_m, 0.0, 1.0) ** 2
                value = cfg.proximity_max * closeness
                if cfg.proximity_noise > 0:
                    value = value + self._rng.normal(0.0, cfg.proximity_noise, size=value.shape)
            readings = np.clip(np.rint(value), 0, cfg.proximity_max).astype(np.int64)
            return tuple(int(v) for v in readings)

    def _sensor_distances(self, i: int) -> NDArray[np.float64]:
        """Distance from each of robot i's 8 sensors to the nearest surface in its cone, metres."""
        x, y, theta = self._pose[i]
        directions = theta + self._angles
        unit = np.stack([np.cos(directions), np.sin(directions)], axis=1)  # (8, 2)
        origin = np.array([x, y]) + 0.5 * self.model.diameter_m * unit
        with np.errstate(under="ignore"):
            others = np.delete(self._pose[:, :2], i, axis=0)
            return np.minimum(
                self._disc_distances(origin, unit, others),
                self._wall_distances(origin, directions),
            )

    def _disc_distances(
        self, origin: NDArray[np.float64], unit: NDArray[np.float64], centres: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Per sensor, the distance to the nearest robot disc inside its cone (inf if none)."""
        if len(centres) == 0:
            return np.full(len(origin), np.inf)
        radius = 0.5 * self.model.diameter_m
        offset = centres[None, :, :] - origin[:, None, :]  # (8, m, 2)
        dist = np.hypot(offset[..., 0], offset[..., 1])
        along = np.sum(offset * unit[:, None, :], axis=-1)
        across = _cross(unit[:, None, :], offset)
        off_axis = np.abs(np.arctan2(across, along))
        widen = np.arcsin(np.clip(radius / np.maximum(dist, radius), 0.0, 1.0))
        seen = off_axis <= self.config.sensor_half_angle_rad + widen
        return np.where(seen, np.maximum(dist - radius, 0.0), np.inf).min(axis=1)

    def _wall_distances(
        self, origin: NDArray[np.float64], directions: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Per sensor, the nearest wall hit by its axis or its cone's two edges (inf if none)."""
        if len(self._walls) == 0:
            return np.full(len(origin), np.inf)
        half = self.config.sensor_half_angle_rad
        ray_angle = directions[:, None] + np.array([-half, 0.0, half])[None, :]  # (8, 3)
        ray = np.stack([np.cos(ray_angle), np.sin(ray_angle)], axis=-1)[:, :, None, :]  # (8,3,1,2)
        p0 = self._walls[:, :2]
        edge = (self._walls[:, 2:] - p0)[None, None, :, :]  # (1, 1, w, 2)
        rel = (p0[None, :, :] - origin[:, None, :])[:, None, :, :]  # (8, 1, w, 2)
        denom = _cross(ray, edge)  # origin + t * ray == p0 + s * edge
        ok = np.abs(denom) > 1e-12
        safe = np.where(ok, denom, 1.0)
        t = _cross(rel, edge) / safe
        s = _cross(rel, ray) / safe
        hit = ok & (t >= 0.0) & (s >= 0.0) & (s <= 1.0)
        return np.where(hit, t, np.inf).min(axis=(1, 2))
