"""The command interpreter of an emulated Khepera II: what its BIOS does with each command.

:class:`Firmware` turns a parsed :class:`~robots.protocol.Command` into its effect on the robot
(motion in the :class:`~robots.world.EmulatedWorld`, LEDs, extension bus, controller settings)
and the values of its reply. No bytes and no port here: :mod:`robots.emulator` frames the lines
and injects the faults.
"""

from __future__ import annotations

from robots import protocol
from robots.emulator_config import EmulatorConfig
from robots.world import MODE_POSITION, MODE_PWM, MODE_SPEED, EmulatedWorld

__all__ = ["Firmware"]


class Firmware:
    """The on-board state and command handling of robot ``index`` of ``world``.

    Parameters
    ----------
    config:
        The robot's fixed behaviour (versions, K mode codes, A/D and ambient values, defaults).
    world:
        The world the robot moves in.
    index:
        The robot's index in ``world``.
    """

    def __init__(self, config: EmulatorConfig, world: EmulatedWorld, index: int) -> None:
        self.config = config
        self.world = world
        self.index = index
        self._codes = {
            MODE_POSITION: config.mode_codes[0],
            MODE_SPEED: config.mode_codes[1],
            MODE_PWM: config.mode_codes[2],
        }
        self.leds = [False, False]
        self.bus = bytearray(64)
        self.speed_pid = config.speed_pid
        self.position_pid = config.position_pid
        self.reset()

    def reset(self) -> None:
        """What a reset does: motors stopped, counters zero, defaults back, LEDs off."""
        self.world.reset_robot(self.index)
        self.leds = [False, False]
        self.bus = bytearray(64)
        self.speed_pid = self.config.speed_pid
        self.position_pid = self.config.position_pid

    def execute(self, command: protocol.Command) -> tuple[int | str, ...]:
        """Carry out one valid command; return the values of its reply (device units)."""
        i, world, cfg = self.index, self.world, self.config
        letter = command.letter
        args = [a if isinstance(a, str) else int(a) for a in command.args]
        if letter == "A":
            self.speed_pid = (int(args[0]), int(args[1]), int(args[2]))
        elif letter == "B":
            return cfg.bios_version, cfg.protocol_version
        elif letter == "C":
            world.move_to(i, int(args[0]), int(args[1]))
        elif letter == "D":
            world.set_speeds(i, int(args[0]), int(args[1]))
        elif letter == "E":
            return world.speeds(i)
        elif letter == "F":
            self.position_pid = (int(args[0]), int(args[1]), int(args[2]))
        elif letter == "G":
            world.set_counters(i, int(args[0]), int(args[1]))
        elif letter == "H":
            return world.counters(i)
        elif letter == "I":
            return (cfg.analog[int(args[0])],)
        elif letter == "J":
            world.set_profile(i, int(args[0]), int(args[1]), int(args[2]), int(args[3]))
        elif letter == "K":
            return tuple(
                value
                for on_target, mode, error in world.status(i)
                for value in (int(on_target), self._codes[mode], error)
            )
        elif letter == "L":
            led, action = int(args[0]), int(args[1])
            self.leds[led] = (not self.leds[led]) if action == 2 else bool(action)
        elif letter == "N":
            return world.proximity(i)
        elif letter == "O":
            return (cfg.ambient,) * 8
        elif letter == "P":
            world.set_pwm(i, int(args[0]), int(args[1]))
        elif letter == "R":
            return (self.bus[int(args[0])],)
        elif letter == "W":
            self.bus[int(args[1])] = int(args[0])
        elif letter == "T":
            return (int(args[0]),)  # no turret fitted: the id comes back alone
        return ()
