"""The Khepera II serial protocol as pure functions over bytes (no I/O): one face for both sides.

Host to robot: one upper-case letter, then comma-separated decimal integers, then one terminator
(``b"\\r"`` by default; the robot accepts CR or LF); :mod:`robots.commands` holds the command table,
:func:`encode` and :func:`parse_command`. Robot to host: the same letter in lower case, then
comma-separated values, then ``b"\\r\\n"``; an unknown letter is answered with the line
``Command not found``, and after a reset the BIOS prints a banner; :mod:`robots.replies` holds
the framing (:class:`LineReader`, :func:`parse_line`), :func:`check_reply`, the typed decoders
and :func:`encode_reply`. The protocol as the driver and the emulator implement it is described in
``docs/khepera-protocol.md``.

Every value here is in device units: speeds in pulses per 10 ms, positions in pulses;
:mod:`robots.units` converts to SI.

>>> from robots.protocol import encode, parse_line, speeds
>>> encode("D", 5, -5)
b'D,5,-5\\r'
>>> speeds(parse_line(b"e,5,-5\\r\\n"))
(5, -5)
"""

from __future__ import annotations

from robots.commands import (
    COMMANDS,
    ArgSpec,
    Command,
    CommandSpec,
    command_spec,
    encode,
    parse_command,
)
from robots.replies import (
    NOT_FOUND_LINE,
    ControllerStatus,
    Item,
    Junk,
    LineReader,
    NotFound,
    Reply,
    WheelStatus,
    ambient,
    analog,
    check_reply,
    encode_reply,
    extension_byte,
    parse_line,
    positions,
    proximity,
    speeds,
    status,
    version,
)

__all__ = [
    "COMMANDS",
    "NOT_FOUND_LINE",
    "ArgSpec",
    "Command",
    "CommandSpec",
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
    "command_spec",
    "encode",
    "encode_reply",
    "extension_byte",
    "parse_line",
    "positions",
    "proximity",
    "speeds",
    "status",
    "version",
]
