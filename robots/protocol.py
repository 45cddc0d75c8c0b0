"""The Khepera II serial protocol as pure functions over bytes (no I/O).

Host to robot: one upper-case letter, then comma-separated decimal integers, then one terminator
(``b"\\r"`` by default; the robot accepts CR or LF). Robot to host: the same letter in lower case,
then comma-separated values, then ``b"\\r\\n"``. An unknown letter is answered with the line
``Command not found``; after a reset the BIOS prints a banner. See ``docs/khepera-protocol.md``.

The host side uses :func:`encode`, :class:`LineReader` (or :func:`parse_line`), :func:`check_reply`
and the typed decoders (:func:`speeds`, :func:`positions`, ...). The robot side (the emulator)
uses :func:`parse_command` and :func:`encode_reply`. Every value here is in device units: speeds in
pulses per 10 ms, positions in pulses; :mod:`robots.model` and :mod:`robots.units` convert to SI.
"""

from __future__ import annotations

import operator
import re
from dataclasses import dataclass

from robots.errors import ProtocolError

__all__ = [
    "COMMANDS",
    "NOT_FOUND_LINE",
    "ArgSpec",
    "Command",
    "Item",
    "CommandSpec",
    "ControllerStatus",
    "Junk",
    "LineReader",
    "NotFound",
    "Reply",
    "WheelStatus",
    "ambient",
    "analog",
    "check_reply",
    "encode",
    "encode_reply",
    "extension_byte",
    "parse_command",
    "parse_line",
    "positions",
    "proximity",
    "speeds",
    "status",
    "version",
]

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
NOT_FOUND_LINE = b"Command not found"

_INT = re.compile(rb"[+-]?[0-9]{1,11}")
_TEXT_OK = re.compile(rb"[\x20-\x7e]*")  # printable ASCII, no terminator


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


@dataclass(frozen=True)
class Reply:
    """A robot reply line: the lower-case ``letter``, its ``values`` and the ``raw`` line."""

    letter: str
    values: tuple[int | str, ...]
    raw: bytes


@dataclass(frozen=True)
class NotFound:
    """The line ``Command not found``: the robot did not know the letter (or its arguments)."""

    raw: bytes = NOT_FOUND_LINE


@dataclass(frozen=True)
class Junk:
    """Any other line: the reset banner, line noise, a truncated or over-long line."""

    raw: bytes


Item = Reply | NotFound | Junk
"""What :func:`parse_line` and :meth:`LineReader.feed` return for one line."""


def _spec(letter: str) -> CommandSpec:
    spec = COMMANDS.get(letter)
    if spec is None:
        raise ProtocolError(f"unknown command letter {letter!r}")
    return spec


def _check_arg(letter: str, arg: ArgSpec, value: object) -> bytes:
    if arg.kind == "text":
        if not isinstance(value, str) or not value.isascii():
            raise ProtocolError(f"{letter}: argument {arg.name} must be ASCII text, got {value!r}")
        raw = value.encode("ascii")
        if _TEXT_OK.fullmatch(raw) is None:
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
    spec = _spec(letter)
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
    spec = _spec(letter)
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
            if _TEXT_OK.fullmatch(field) is None:
                raise ProtocolError(f"{letter}: argument {arg.name} is not printable ASCII")
            values.append(field.decode("ascii"))
            continue
        if _INT.fullmatch(field) is None:
            raise ProtocolError(f"{letter}: argument {arg.name}={field[:20]!r} is not an integer")
        value = int(field)
        if not arg.low <= value <= arg.high:
            raise ProtocolError(
                f"{letter}: argument {arg.name}={value} outside {arg.low}..{arg.high}"
            )
        values.append(value)
    return Command(letter, tuple(values))


def encode_reply(letter: str, *values: int | str, terminator: bytes = b"\r\n") -> bytes:
    """Encode a robot reply (the emulator's side).

    E.g. ``encode_reply("e", 5, -5) == b"e,5,-5\\r\\n"``.

    ``letter`` is the command letter in either case; values are integers or printable text
    without commas.
    """
    if len(letter) != 1 or letter.upper() not in COMMANDS:
        raise ProtocolError(f"unknown reply letter {letter!r}")
    parts = [letter.lower().encode("ascii")]
    for value in values:
        if isinstance(value, str):
            raw = value.encode("ascii") if value.isascii() else b"\x00"
            if b"," in raw or _TEXT_OK.fullmatch(raw) is None:
                raise ProtocolError(f"{letter}: reply text {value!r} is not plain ASCII")
            parts.append(raw)
        else:
            parts.append(str(int(value)).encode("ascii"))
    return b",".join(parts) + terminator


def parse_line(line: bytes) -> Item:
    """Classify one line from the robot (its terminator already removed).

    Returns
    -------
    Reply | NotFound | Junk
        A :class:`Reply` when the line is a lower-case letter optionally followed by
        comma-separated printable values (integers become ``int``, anything else stays ``str``),
        :class:`NotFound` for ``Command not found``, and :class:`Junk` for everything else.
        Never raises: garbage is Junk.
    """
    stripped = line.strip(b" \t\r\n")
    if stripped == NOT_FOUND_LINE:
        return NotFound(line)
    if not stripped or not (0x61 <= stripped[0] <= 0x7A):
        return Junk(line)
    if len(stripped) > 1 and stripped[1:2] != b",":
        return Junk(line)
    if _TEXT_OK.fullmatch(stripped) is None:
        return Junk(line)
    values: list[int | str] = []
    if len(stripped) > 1:
        for field in stripped[2:].split(b","):
            field = field.strip(b" ")
            values.append(int(field) if _INT.fullmatch(field) else field.decode("ascii"))
    return Reply(chr(stripped[0]), tuple(values), line)


class LineReader:
    """Incremental framing of the byte stream from a robot.

    Splits on ``\\n`` and on ``\\r`` (so CRLF, LF and bare CR all end a line), ignores empty
    lines, and keeps a partial line for the next :meth:`feed`. A line longer than ``max_line``
    bytes is returned once as :class:`Junk` (its first ``max_line`` bytes) and the rest of it, up
    to the next terminator, is discarded, so the buffer stays bounded.
    """

    def __init__(self, max_line: int = 256) -> None:
        if max_line < 8:
            raise ProtocolError(f"max_line must be at least 8 bytes, got {max_line}")
        self.max_line = max_line
        self._buffer = bytearray()
        self._discarding = False

    @property
    def pending(self) -> bytes:
        """The bytes of the unfinished line held for the next feed."""
        return bytes(self._buffer)

    def clear(self) -> None:
        """Forget any partial line (after a flush of the port)."""
        self._buffer.clear()
        self._discarding = False

    def feed(self, data: bytes) -> list[Item]:
        """Add received bytes; return the complete lines they finish, classified."""
        items: list[Item] = []
        start = 0
        n = len(data)
        while start < n:
            cr = data.find(b"\r", start)
            lf = data.find(b"\n", start)
            ends = [i for i in (cr, lf) if i >= 0]
            end = min(ends) if ends else -1
            chunk = data[start:] if end < 0 else data[start:end]
            if not self._discarding:
                room = self.max_line - len(self._buffer)
                if len(chunk) > room:
                    self._buffer += chunk[:room]
                    items.append(Junk(bytes(self._buffer)))
                    self._buffer.clear()
                    self._discarding = True
                else:
                    self._buffer += chunk
            if end < 0:
                break
            if not self._discarding and self._buffer:
                items.append(parse_line(bytes(self._buffer)))
            self._buffer.clear()
            self._discarding = False
            start = end + 1
        return items


def check_reply(command_letter: str, item: Item) -> Reply:
    """Check that ``item`` is the reply to ``command_letter`` and return it.

    Raises
    ------
    ProtocolError
        For ``Command not found``, junk, a reply with another letter, or a reply with the wrong
        number or kinds of values.
    """
    spec = _spec(command_letter)
    if isinstance(item, NotFound):
        raise ProtocolError(f"{command_letter}: the robot answered 'Command not found'")
    if not isinstance(item, Reply):
        raise ProtocolError(f"{command_letter}: expected a reply, got junk {item.raw[:40]!r}")
    expected = command_letter.lower()
    if item.letter != expected:
        raise ProtocolError(
            f"{command_letter}: expected reply {expected!r}, got {item.raw[:40]!r}"
        )
    count = len(item.values)
    if count != len(spec.reply) and not (spec.reply_variable and count >= len(spec.reply)):
        raise ProtocolError(
            f"{command_letter}: expected {len(spec.reply)} value(s), got {count} in "
            f"{item.raw[:60]!r}"
        )
    for i, (kind, value) in enumerate(zip(spec.reply, item.values, strict=False)):
        if kind == "int" and not isinstance(value, int):
            raise ProtocolError(
                f"{command_letter}: value {i} is not an integer in {item.raw[:60]!r}"
            )
    return item


def _ints_of(letter: str, reply: Item) -> tuple[int, ...]:
    checked = check_reply(letter, reply)
    return tuple(int(v) for v in checked.values)


def speeds(reply: Item) -> tuple[int, int]:
    """Wheel speeds ``(left, right)`` from an ``e`` reply, in pulses per 10 ms."""
    left, right = _ints_of("E", reply)
    return left, right


def positions(reply: Item) -> tuple[int, int]:
    """Position counters ``(left, right)`` from an ``h`` reply, in pulses (signed 32-bit)."""
    left, right = _ints_of("H", reply)
    return left, right


def proximity(reply: Item) -> tuple[int, int, int, int, int, int, int, int]:
    """The 8 proximity readings from an ``n`` reply (0-1023, higher = closer), sensors 0..7."""
    v = _ints_of("N", reply)
    return v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]


def ambient(reply: Item) -> tuple[int, int, int, int, int, int, int, int]:
    """The 8 ambient light readings from an ``o`` reply (lower = brighter), sensors 0..7."""
    v = _ints_of("O", reply)
    return v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]


def analog(reply: Item) -> int:
    """The 10-bit A/D value of an ``i`` reply."""
    return _ints_of("I", reply)[0]


def extension_byte(reply: Item) -> int:
    """The extension-bus byte of an ``r`` reply."""
    return _ints_of("R", reply)[0]


def version(reply: Item) -> tuple[str, str]:
    """``(bios, protocol)`` version strings from a ``b`` reply, e.g. ``("5.02", "5.01")``."""
    checked = check_reply("B", reply)
    bios, proto = checked.values
    return str(bios), str(proto)


@dataclass(frozen=True)
class WheelStatus:
    """One wheel's motion controller state from K.

    Attributes
    ----------
    on_target:
        The controller's target flag (position mode: the target position is reached).
    mode:
        The raw mode code; its encoding is not confirmed by any source (see KHEPERA.md).
    error:
        The controller error in device units (pulses, or pulses per 10 ms in speed mode).
    """

    on_target: bool
    mode: int
    error: int


@dataclass(frozen=True)
class ControllerStatus:
    """Both wheels' motion controller states from a ``k`` reply."""

    left: WheelStatus
    right: WheelStatus


def status(reply: Item) -> ControllerStatus:
    """Decode a ``k,stL,modeL,errL,stR,modeR,errR`` reply."""
    st_l, mode_l, err_l, st_r, mode_r, err_r = _ints_of("K", reply)
    return ControllerStatus(
        WheelStatus(bool(st_l), mode_l, err_l), WheelStatus(bool(st_r), mode_r, err_r)
    )
