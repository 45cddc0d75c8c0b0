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
:mod:`robots.model` and :mod:`robots.units` convert to SI.

>>> from robots.protocol import encode, parse_line, speeds
>>> encode("D", 5, -5)
b'D,5,-5\\r'
>>> speeds(parse_line(b"e,5,-5\\r\\n"))
(5, -5)
"""

from __future__ import annotations

from robots import commands, replies
from robots.commands import *  # noqa: F403  (the face re-exports both halves)
from robots.replies import *  # noqa: F403

__all__ = [*commands.__all__, *replies.__all__]
