"""Robot replies of the Khepera II serial protocol: framing, classification, checks and decoding.

A reply is the command's letter in lower case, then comma-separated values, then ``b"\\r\\n"``.
An unknown letter is answered with the line ``Command not found``; after a reset the BIOS prints
a banner, and line noise can arrive at any time. The host frames the byte stream with
:class:`LineReader` (or classifies one line with :func:`parse_line`), checks a reply against its
command with :func:`check_reply` and decodes it with the typed decoders (:func:`speeds`,
:func:`positions`, ...). The robot side (the emulator) writes replies with :func:`encode_reply`.
Values are in device units; see ``docs/khepera-protocol.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

from robots.commands import COMMANDS, INTEGER, PRINTABLE, command_spec
from robots.errors import ProtocolError

__all__ = [
    "NOT_FOUND_LINE",
    "ControllerStatus",
    "Item",
    "Junk",
    "LineReader",
    "NotFound",
    "Reply",
    "WheelStatus",
    "ambient",
    "analog",
    "check_reply",
    "encode_reply",
    "extension_byte",
    "parse_line",
    "positions",
    "proximity",
    "speeds",
    "status",
    "version",
]

NOT_FOUND_LINE = b"Command not found"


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
            if b"," in raw or PRINTABLE.fullmatch(raw) is None:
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
    if PRINTABLE.fullmatch(stripped) is None:
        return Junk(line)
    values: list[int | str] = []
    if len(stripped) > 1:
        for field in stripped[2:].split(b","):
            field = field.strip(b" ")
            values.append(int(field) if INTEGER.fullmatch(field) else field.decode("ascii"))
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
    spec = command_spec(command_letter)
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
        The raw mode code; its encoding is not confirmed (see ``docs/khepera-protocol.md``).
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
