"""The exceptions of :mod:`robots`.

Every error a lab operator may see names the port when it is known, so that a message such as
``/dev/rfcomm3: no reply to 'E' within 0.30 s (3 attempts)`` says which robot to look at.

Hierarchy::

    RobotError
    +-- ProtocolError        malformed reply, wrong letter, bad command argument
    +-- RobotTimeout         no (valid) reply in time
    +-- PortError            missing, busy or vanished port (``.port``)
    +-- NotAKhepera          the port answers, but not like a Khepera II
    +-- Unguarded            a moving command refused: the guardian has gone
    +-- RobotConfigError     a configuration field out of range (also a ``ValueError``)
    +-- EmulatorError        the pseudo-terminal emulator could not do what was asked
"""

from __future__ import annotations

__all__ = [
    "EmulatorError",
    "NotAKhepera",
    "PortError",
    "ProtocolError",
    "RobotConfigError",
    "RobotError",
    "RobotTimeout",
    "Unguarded",
]


class RobotError(Exception):
    """Base of every error raised by :mod:`robots`.

    Parameters
    ----------
    message:
        What went wrong, in words an operator can act on.
    port:
        The device path or pyserial URL concerned, if known. When given, the message is prefixed
        with it (``"<port>: <message>"``).
    """

    def __init__(self, message: str, *, port: str | None = None) -> None:
        self.port = port
        self.detail = message
        super().__init__(f"{port}: {message}" if port else message)


class ProtocolError(RobotError):
    """A malformed reply, a reply with the wrong letter or values, or a bad command argument."""


class RobotTimeout(RobotError):
    """No valid reply arrived in time."""


class PortError(RobotError):
    """The port is missing, busy, or vanished while in use (a Bluetooth link that dropped)."""


class NotAKhepera(RobotError):
    """Something answers on the port, but not the Khepera II protocol."""


class Unguarded(RobotError):
    """A command that could move the robot was refused: the guardian that stops the robots when
    the controller freezes or dies has gone (:mod:`robots.write_gate`)."""


class RobotConfigError(RobotError, ValueError):
    """A configuration field is out of range; the message names the field (and file if known)."""


class EmulatorError(RobotError):
    """The robot emulator could not start, stop, or carry out a requested fault."""
