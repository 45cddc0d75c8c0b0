"""Settings of an emulated Khepera II: its fixed behaviour and its run-time faults.

:class:`EmulatorConfig` is what the robot is (frozen, validated once); :class:`Faults` is what goes
wrong with it, changeable while it runs. Both belong to :mod:`robots.emulator`, which re-exports
them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields

from robots import protocol
from robots.errors import EmulatorError, ProtocolError, RobotConfigError
from robots.model import KheperaModel

__all__ = ["BAD_ARGUMENT_POLICIES", "DEFAULT_BANNER", "EmulatorConfig", "Faults"]

BAD_ARGUMENT_POLICIES = ("not_found", "silent")
DEFAULT_BANNER = (
    "ROM of minirobot KHEPERA II Rev. 5.02 (flocklab emulator)",
    "Serial Communication Protocol Rev. 5.01",
)


@dataclass(frozen=True)
class EmulatorConfig:
    """How one emulated Khepera II behaves, validated on construction.

    Points that no source confirms (the banner text, the K mode codes, J's acceleration unit, the
    reply to a known letter with bad arguments) are fields here, with the emulator's guess as
    default.

    Attributes
    ----------
    name:
        File name of the stable link in ``link_dir``.
    pose:
        Start pose ``(x, y, theta)`` in the world: metres, radians.
    model:
        Geometry (wheel base, encoder resolution, size) of the robot.
    bios_version, protocol_version:
        What B answers.
    banner:
        Lines printed at start-up and on every reset.
    reply_terminator:
        The end of every reply line (``b"\\r\\n"`` on a real robot).
    accel_units_per_tick:
        Acceleration limit of the speed controller, speed units per 10 ms tick.
    profile_acc_divisor:
        J's acceleration unit is ``1 / profile_acc_divisor`` speed units per tick.
    pwm_full_scale_units:
        Speed reached at PWM 255 (P), speed units.
    mode_codes:
        Codes K reports for ``(position, speed, pwm)`` control.
    speed_pid, position_pid, profile:
        Defaults restored at reset (A, F and J values).
    analog:
        What I answers for channels 0..5 (10-bit).
    ambient:
        What O answers for every sensor (dark: about 450-500).
    bad_arguments:
        Reply to a known letter with bad arguments: ``"not_found"`` (``Command not found``) or
        ``"silent"`` (no reply).
    restart_command:
        The line that reboots the robot as a reset does (the banner is its answer); some
        clients send ``restart`` at start-up and wait for the banner. None: the firmware does
        not know it and answers ``Command not found``.
    stop_on_link_loss:
        Stop the motors when the link is lost (a real Khepera does not).
    max_line:
        Longest command line kept, bytes; longer lines are discarded.
    link_dir:
        Directory for the stable link; a fresh temporary directory when None.
    seed:
        Seed of the fault-injection random numbers.
    """

    name: str = "khepera"
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    model: KheperaModel = field(default_factory=KheperaModel)
    bios_version: str = "5.02"
    protocol_version: str = "5.01"
    banner: tuple[str, ...] = DEFAULT_BANNER
    reply_terminator: bytes = b"\r\n"
    accel_units_per_tick: float = 3.0
    profile_acc_divisor: float = 64.0
    pwm_full_scale_units: float = 127.0
    mode_codes: tuple[int, int, int] = (0, 1, 2)
    speed_pid: tuple[int, int, int] = (3800, 800, 100)
    position_pid: tuple[int, int, int] = (3000, 20, 4000)
    profile: tuple[int, int, int, int] = (20, 64, 20, 64)
    analog: tuple[int, int, int, int, int, int] = (512, 512, 512, 512, 512, 512)
    ambient: int = 480
    bad_arguments: str = "not_found"
    restart_command: str | None = "restart"
    stop_on_link_loss: bool = False
    max_line: int = 256
    link_dir: str | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or self.name in (".", ".."):
            raise RobotConfigError(f"name: must be a plain file name, got {self.name!r}")
        if len(self.pose) != 3 or not all(math.isfinite(c) for c in self.pose):
            raise RobotConfigError(f"pose: must be 3 finite numbers, got {self.pose!r}")
        if self.reply_terminator not in (b"\r", b"\n", b"\r\n"):
            raise RobotConfigError(
                f"reply_terminator: must be CR, LF or CRLF, got {self.reply_terminator!r}"
            )
        if self.bad_arguments not in BAD_ARGUMENT_POLICIES:
            raise RobotConfigError(
                f"bad_arguments: must be one of {', '.join(BAD_ARGUMENT_POLICIES)}, "
                f"got {self.bad_arguments!r}"
            )
        restart = self.restart_command
        if restart is not None and not (
            isinstance(restart, str) and restart.isascii() and restart.isprintable() and restart
        ):
            raise RobotConfigError(
                f"restart_command: must be printable ASCII text or None, got {restart!r}"
            )
        for name in ("accel_units_per_tick", "profile_acc_divisor", "pwm_full_scale_units"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise RobotConfigError(f"{name}: must be a positive finite number, got {value!r}")
        if len(self.analog) != 6 or not all(0 <= v <= 1023 for v in self.analog):
            raise RobotConfigError(f"analog: must be 6 values in 0..1023, got {self.analog!r}")
        if not 0 <= self.ambient <= 1023:
            raise RobotConfigError(f"ambient: must be in 0..1023, got {self.ambient!r}")
        if self.max_line < 16:
            raise RobotConfigError(f"max_line: must be at least 16, got {self.max_line!r}")
        for name in ("bios_version", "protocol_version"):
            try:
                protocol.encode_reply("b", getattr(self, name))
            except ProtocolError:
                raise RobotConfigError(f"{name}: must be printable ASCII without commas") from None
        for i, line in enumerate(self.banner):
            if not line.isascii() or "\r" in line or "\n" in line:
                raise RobotConfigError(f"banner[{i}]: must be one line of ASCII")
        try:
            protocol.encode("J", *self.profile)
            protocol.encode("A", *self.speed_pid)
            protocol.encode("F", *self.position_pid)
        except ProtocolError as error:
            raise RobotConfigError(f"profile/speed_pid/position_pid: {error}") from None


@dataclass
class Faults:
    """Fault injection of one emulated robot; change any field at run time (thread-safe).

    Attributes
    ----------
    latency_s:
        Delay before every reply, seconds.
    jitter_s:
        Extra delay drawn uniformly from ``[0, jitter_s]`` for every reply, seconds.
    drop_reply:
        Probability that a reply is not sent (the command still takes effect).
    drop_command:
        Probability that a command is lost on the way (no effect, no reply).
    garbage_before_reply:
        Probability that a burst of garbage precedes a reply.
    garbage_rate_hz:
        Mean rate of spontaneous garbage bursts (Poisson), per second.
    garbage_terminated:
        End every garbage burst with CRLF, so it is a junk line of its own. When False the burst
        runs into the next line and corrupts it (line noise on a reply).
    garbage_max_bytes:
        Longest garbage burst, bytes. Bursts contain no CR/LF and never start with a lower-case
        letter, so a terminated burst can never pass for a reply.
    mute:
        Answer nothing at all (a robot that is switched off behind a live link).
    baud:
        Emulate wire time at this baud rate (each byte takes ``bits_per_byte / baud`` seconds,
        in both directions); None for no wire time.
    bits_per_byte:
        Bits on the wire per byte: 11 at 8N2, 10 at 8N1.
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    drop_reply: float = 0.0
    drop_command: float = 0.0
    garbage_before_reply: float = 0.0
    garbage_rate_hz: float = 0.0
    garbage_terminated: bool = True
    garbage_max_bytes: int = 16
    mute: bool = False
    baud: int | None = None
    bits_per_byte: int = 11

    def __setattr__(self, name: str, value: object) -> None:
        _check_fault(name, value)
        object.__setattr__(self, name, value)
        listener = self.__dict__.get("_listener")
        if listener is not None:
            listener()

    def _listen(self, listener: Callable[[], None]) -> None:
        """Call ``listener`` after every change (the emulator wakes up to re-plan its timers)."""
        self.__dict__["_listener"] = listener

    @property
    def byte_time_s(self) -> float:
        """Seconds one byte takes on the wire (0 without wire-time emulation)."""
        return 0.0 if self.baud is None else self.bits_per_byte / self.baud


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_fault(name: str, value: object) -> None:
    names = {f.name for f in fields(Faults)}
    if name not in names:
        raise EmulatorError(f"unknown fault {name!r}; known: {', '.join(sorted(names))}")
    if name in ("garbage_terminated", "mute"):
        ok = isinstance(value, bool)
    elif name == "baud":
        ok = value is None or (_is_int(value) and value > 0)  # type: ignore[operator]
    elif name in ("garbage_max_bytes", "bits_per_byte"):
        ok = _is_int(value) and value >= 1  # type: ignore[operator]
    elif name in ("drop_reply", "drop_command", "garbage_before_reply"):
        ok = isinstance(value, int | float) and 0.0 <= value <= 1.0
    else:
        ok = isinstance(value, int | float) and math.isfinite(value) and value >= 0.0
    if not ok:
        raise EmulatorError(f"fault {name}: invalid value {value!r}")
