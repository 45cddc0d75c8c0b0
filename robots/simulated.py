"""Simulated robots: Khepera IIs moved by the robot model directly, with no serial link.

:class:`SimulatedFleet` is the robots' side of a lab loop for ``simulated`` robots: it takes the
same calls as :class:`robots.Fleet` (``send_wheel_speeds``, ``health``, ``halt``) and hands each
robot's wheel speeds straight to an :class:`robots.world.EmulatedWorld`, where they move by the one
Khepera model (:meth:`robots.model.KheperaModel.arc_step`, with the speed controller's
acceleration limit in 10 ms ticks, as an emulated robot does). No pseudo-terminal, no thread, no
protocol: a command takes effect at the world's time of the call, every command and every stop is
confirmed at once, and every link is always ``ok``.

Units: wheel speeds in speed units (pulses per 10 ms), as :class:`robots.Fleet` takes them.

>>> from robots.simulated import SimulatedFleet
>>> from robots.world import EmulatedWorld
>>> t = [0.0]
>>> fleet = SimulatedFleet(EmulatedWorld(clock=lambda: t[0]), [(0.0, 0.0, 0.0)])
>>> fleet.send_wheel_speeds([[12, 12]])
1
>>> t[0] = 1.0
>>> round(float(fleet.world.pose(0)[0]), 3)  # 12 units = 0.1 m/s, after the 40 ms ramp
0.099
>>> fleet.halt().all_confirmed, [h.state for h in fleet.health()]
(True, ['ok'])
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from robots.emulator_config import EmulatorConfig
from robots.errors import RobotConfigError, RobotError
from robots.fleet import OK, RobotHealth
from robots.safety import StopReport
from robots.world import EmulatedWorld

__all__ = ["SimulatedFleet"]


class SimulatedFleet:
    """Robots added to ``world`` at ``poses`` and commanded like a :class:`robots.Fleet`.

    Parameters
    ----------
    world:
        The world the robots move in (its clock is the run's).
    poses:
        Start poses ``(x, y, theta)``, metres and radians, one per robot (fleet order).
    config:
        The robot's speed controller and model (:class:`robots.emulator.EmulatorConfig`: its
        ``model``, ``accel_units_per_tick``, ``profile_acc_divisor``, ``pwm_full_scale_units`` and
        ``profile``), the same an emulated robot gets.
    """

    def __init__(self, world: EmulatedWorld, poses: Sequence[Sequence[float]], *,
                 config: EmulatorConfig | None = None) -> None:
        c = config or EmulatorConfig(model=world.model)
        if not poses:
            raise RobotConfigError("poses: need at least one simulated robot")
        self.world = world
        self.model = c.model
        self.indices = [world.add_robot(tuple(p), model=c.model, accel_units_per_tick=c.accel_units_per_tick,
                                        profile_acc_divisor=c.profile_acc_divisor,
                                        pwm_full_scale_units=c.pwm_full_scale_units, profile=c.profile)
                        for p in poses]
        self.names = tuple(f"simulated{k:02d}" for k in range(len(self.indices)))
        self._tick = 0
        self._halted: StopReport | None = None

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def ports(self) -> tuple[str, ...]:
        """The robots' names (``simulated00``, ...), where a fleet has ports."""
        return self.names

    def send_wheel_speeds(self, wheels: ArrayLike, *,
                          before_replies: Callable[[], object] | None = None) -> int:
        """Set every robot's wheel speeds ``(n, 2)`` (left, right), speed units; returns the tick.
        There are no replies to hold back: ``before_replies`` (as in
        :meth:`robots.fleet.Fleet.send_wheel_speeds`) is not called.

        Raises
        ------
        RobotConfigError
            Not integers of shape ``(n, 2)``, or a speed beyond ``model.max_units``.
        RobotError
            After :meth:`halt`.
        """
        array = np.asarray(wheels)
        if array.shape != (len(self), 2) or not np.issubdtype(array.dtype, np.integer):
            raise RobotConfigError(f"wheels: expected integers of shape ({len(self)}, 2), got {array.dtype} {array.shape}")
        if np.any(np.abs(array) > self.model.max_units):
            raise RobotConfigError(f"wheels: a speed beyond +-{self.model.max_units} units: {array.tolist()}")
        if self._halted is not None:
            raise RobotError("the simulated fleet was halted; no more commands")
        for i, (left, right) in zip(self.indices, array.tolist(), strict=True):
            self.world.set_speeds(i, left, right)
        self._tick += 1
        return self._tick

    def health(self) -> tuple[RobotHealth, ...]:
        """Every robot's link: always ``ok``, every command confirmed, no round trip."""
        now = time.monotonic()
        return tuple(RobotHealth(index=k, port=name, state=OK, rtt_last=0.0, rtt_median=0.0, timeouts=0,
                                 retries=0, reconnects=0, last_contact=now, commands_confirmed=self._tick,
                                 ticks_skipped=0, watchdog_stops=0, last_error="")
                     for k, name in enumerate(self.names))

    def halt(self, timeout: float | None = None) -> StopReport:
        """Stop every robot (wheel speeds 0, confirmed) and refuse further commands."""
        if self._halted is None:
            for i in self.indices:
                self.world.set_speeds(i, 0, 0)
            n = len(self)
            self._halted = StopReport(ports=self.names, confirmed=(True,) * n, errors=("",) * n)
        return self._halted

    def close(self) -> StopReport:
        """Same as :meth:`halt` (nothing to close)."""
        return self.halt()
