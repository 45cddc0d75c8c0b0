"""Host commands of the Khepera II serial protocol: the command table, encoding and parsing.

A command is one upper-case letter, then comma-separated decimal integers (the turret command T
ends with a text), then one terminator (``b"\\r"`` by default; the robot accepts CR or LF). The
host encodes with :func:`encode`; the robot side (the emulator) parses with :func:`parse_command`.
Every value is in device units (speeds in pulses per 10 ms, positions in pulses); see
``docs/khepera-protocol.md`` for each command's meaning and units.
"""

from __future__ import annotations

import operator
import re
from dataclasses import dataclass

from robots.errors import ProtocolError

__all__ = [
    "COMMANDS",
    "ArgSpec",
    "Command",
    "CommandSpec",
    "command_spec",
    "encode",
    "parse_command",
]

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1

INTEGER = re.compile(rb"[+-]?[0-9]{1,11}")
"""A decimal integer field as the protocol writes it."""
PRINTABLE = re.compile(rb"[\x20-\x7e]*")
"""Printable ASCII without a terminator: what a text field or a whole line may hold."""


@dataclass(frozen=True)
class ArgSpec:
    """One argument of a host command.

    ``kind`` is ``"int"`` (a decimal integer within ``low..high``) or ``"text"`` (printable ASCII
    without CR/LF, passed through verbatim; only the turret command T has one, as its last
    argument).
    """

    name: str
    low: int = INT32_MIN
    high: int = INT32_MAX
    kind: str = "int"


@dataclass(frozen=True)
class CommandSpec:
    """What one command letter takes and what its reply carries.

    Attributes
    ----------
    letter:
        The upper-case command letter.
    args:
        The arguments in order.
    reply:
        The kinds of the reply's values in order: ``"int"`` (a signed decimal) or ``"text"``
        (kept as a string when not an integer, e.g. the versions ``5.02`` of B).
    reply_variable:
        True when the reply carries at least ``len(reply)`` values and possibly more (T).
    meaning:
        One line for humans.
    """

    letter: str
    args: tuple[ArgSpec, ...]
    reply: tuple[str, ...]
    meaning: str
    reply_variable: bool = False


def _ints(*names: str, low: int = INT32_MIN, high: int = INT32_MAX) -> tuple[ArgSpec, ...]:
    return tuple(ArgSpec(n, low, high) for n in names)


# Argument ranges that no source states (PID gains, J's profile, T's id) are the widest values that
# make sense for them; a stricter robot would answer them as it answers any bad argument.
_GAIN = {"low": 0, "high": 65535}
COMMANDS: dict[str, CommandSpec] = {
    spec.letter: spec
    for spec in (
        CommandSpec("A", _ints("kp", "ki", "kd", **_GAIN), (), "set speed PID gains"),
        CommandSpec("B", (), ("text", "text"), "read BIOS and protocol versions"),
        CommandSpec("C", _ints("pos_left", "pos_right"), (), "move to target positions (pulses)"),
        CommandSpec(
            "D", _ints("speed_left", "speed_right", low=-127, high=127), (),
            "set wheel speeds (pulses per 10 ms)",
        ),
        CommandSpec("E", (), ("int", "int"), "read wheel speeds (pulses per 10 ms)"),
        CommandSpec("F", _ints("kp", "ki", "kd", **_GAIN), (), "set position PID gains"),
        CommandSpec("G", _ints("pos_left", "pos_right"), (), "set position counters (pulses)"),
        CommandSpec("H", (), ("int", "int"), "read position counters (pulses, signed 32-bit)"),
        CommandSpec("I", (ArgSpec("channel", 0, 5),), ("int",), "read A/D channel (10-bit)"),
        CommandSpec(
            "J",
            (
                ArgSpec("max_speed_left", 0, 127),
                ArgSpec("acc_left", 0, 255),
                ArgSpec("max_speed_right", 0, 127),
                ArgSpec("acc_right", 0, 255),
            ),
            (),
            "set speed profile of C",
        ),
        CommandSpec("K", (), ("int",) * 6, "read motion controller status"),
        CommandSpec(
            "L", (ArgSpec("led", 0, 1), ArgSpec("action", 0, 2)), (),
            "LED 0/1: 0 off, 1 on, 2 toggle",
        ),
        CommandSpec("N", (), ("int",) * 8, "read 8 proximity sensors (0-1023, higher = closer)"),
        CommandSpec("O", (), ("int",) * 8, "read 8 ambient light sensors (lower = brighter)"),
        CommandSpec("P", _ints("pwm_left", "pwm_right", low=-255, high=255), (), "set motor PWM"),
        CommandSpec("R", (ArgSpec("address", 0, 63),), ("int",), "read extension bus byte"),
        CommandSpec(
            "W", (ArgSpec("data", 0, 255), ArgSpec("address", 0, 63)), (),
            "write extension bus byte",
        ),
        CommandSpec(
            "T", (ArgSpec("turret", 0, 255), ArgSpec("text", kind="text")), ("int",),
            "turret pass-through", reply_variable=True,
        ),
    )
}


@dataclass(frozen=True)
class Command:
    """A host command as the robot parsed it: the upper-case letter and its argument values."""

    letter: str
    args: tuple[int | str, ...]


def command_spec(letter: str) -> CommandSpec:
    """The :class:`CommandSpec` of an upper-case command letter.

    Raises
    ------
    ProtocolError
        The letter is not a command of the protocol (the robot answers ``Command not found``).
    """
    spec = COMMANDS.get(letter)
    if spec is None:
        raise ProtocolError(f"unknown command letter {letter!r}")
    return spec


def _check_arg(letter: str, arg: ArgSpec, value: object) -> bytes:
    if arg.kind == "text":
        if not isinstance(value, str) or not value.isascii():
            raise ProtocolError(f"{letter}: argument {arg.name} must be ASCII text, got {value!r}")
        raw = value.encode("ascii")
        if PRINTABLE.fullmatch(raw) is None:
            raise ProtocolError(f"{letter}: argument {arg.name} must be printable, without CR/LF")
        return raw
    if isinstance(value, bool | float) or not hasattr(value, "__index__"):
        raise ProtocolError(f"{letter}: argument {arg.name} must be an integer, got {value!r}")
    number = operator.index(value)  # accepts numpy integers
    if not arg.low <= number <= arg.high:
        raise ProtocolError(
            f"{letter}: argument {arg.name}={number} outside {arg.low}..{arg.high}"
        )
    return str(number).encode("ascii")


def encode(letter: str, *args: int | str, terminator: bytes = b"\r") -> bytes:
    """Encode one host command.

    Parameters
    ----------
    letter:
        Upper-case command letter, a key of :data:`COMMANDS`.
    *args:
        The integer arguments in device units (T takes an integer and a text).
    terminator:
        The line terminator: ``b"\\r"`` (default), ``b"\\n"`` or ``b"\\r\\n"``.

    Returns
    -------
    bytes
        E.g. ``encode("D", 5, -5) == b"D,5,-5\\r"``.

    Raises
    ------
    ProtocolError
        Unknown letter, wrong number of arguments, a non-integer or an out-of-range argument,
        or a terminator other than CR, LF or CRLF.
    """
    spec = command_spec(letter)
    if terminator not in (b"\r", b"\n", b"\r\n"):
        raise ProtocolError(f"terminator must be CR, LF or CRLF, got {terminator!r}")
    if len(args) != len(spec.args):
        raise ProtocolError(
            f"{letter} takes {len(spec.args)} argument(s), got {len(args)}"
        )
    parts = [letter.encode("ascii")]
    parts.extend(_check_arg(letter, a, v) for a, v in zip(spec.args, args, strict=True))
    return b",".join(parts) + terminator


def parse_command(line: bytes) -> Command:
    """Parse one host command line (without its terminator), as the robot does.

    Raises
    ------
    ProtocolError
        Unknown letter (the robot answers ``Command not found``), or bad arguments.
    """
    if not line or not (0x41 <= line[0] <= 0x5A):
        raise ProtocolError(f"not a command line: {line[:40]!r}")
    letter = chr(line[0])
    spec = command_spec(letter)
    if len(line) > 1 and line[1:2] != b",":
        raise ProtocolError(f"{letter}: expected ',' after the letter in {line[:40]!r}")
    rest = line[2:] if len(line) > 1 else b""
    has_text = bool(spec.args) and spec.args[-1].kind == "text"
    if not spec.args:
        fields: list[bytes] = [] if len(line) == 1 else [rest]
    elif has_text:
        fields = rest.split(b",", len(spec.args) - 1)
    else:
        fields = rest.split(b",") if len(line) > 1 else []
    if len(fields) != len(spec.args):
        raise ProtocolError(f"{letter} takes {len(spec.args)} argument(s): {line[:40]!r}")
    values: list[int | str] = []
    for arg, field in zip(spec.args, fields, strict=True):
        if arg.kind == "text":
            if PRINTABLE.fullmatch(field) is None:
                raise ProtocolError(f"{letter}: argument {arg.name} is not printable ASCII")
            values.append(field.decode("ascii"))
            continue
        if INTEGER.fullmatch(field) is None:
            raise ProtocolError(f"{letter}: argument {arg.name}={field[:20]!r} is not an integer")
        value = int(field)
        if not arg.low <= value <= arg.high:
            raise ProtocolError(
                f"{letter}: argument {arg.name}={value} outside {arg.low}..{arg.high}"
            )
        values.append(value)
    return Command(letter, tuple(values))

