"""What an emulated Khepera II answers to each line it receives, with the injected faults.

:class:`Responder` is the robot's side of one exchange, without a port: it parses a command line,
lets :class:`~robots.firmware.Firmware` carry it out, and shapes the reply as the
:class:`~robots.emulator_config.Faults` say (lost commands, silence, latency and jitter, lost
replies, garbage before a reply, spontaneous garbage bursts). :mod:`robots.emulator` serves it on
a pseudo-terminal and does the waiting. All randomness comes from one seeded generator, so a
seeded emulator repeats its faults.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from robots import protocol
from robots.emulator_config import EmulatorConfig, Faults
from robots.errors import ProtocolError
from robots.firmware import Firmware

__all__ = ["Received", "Responder", "Response"]


@dataclass(frozen=True)
class Received:
    """One command line the emulator received.

    Attributes
    ----------
    t:
        ``time.monotonic()`` when its last byte arrived (after the emulated wire time), seconds.
    raw:
        The line without its terminator.
    command:
        The parsed command, or None if the line was not a valid command.
    applied:
        False when the line was lost by the ``drop_command`` fault (no effect, no reply).
    """

    t: float
    raw: bytes
    command: protocol.Command | None
    applied: bool = True

    @property
    def letter(self) -> str:
        """The command letter, or ``""`` for an invalid line."""
        return self.command.letter if self.command else ""

    @property
    def args(self) -> tuple[int | str, ...]:
        """The command's arguments (empty for an invalid line)."""
        return self.command.args if self.command else ()


@dataclass(frozen=True)
class Response:
    """What the robot does with one line: its log entry, and the reply after ``delay`` seconds.

    ``reply`` is None when the robot says nothing (lost command, silent bad arguments, mute);
    the reply is still subject to :meth:`Responder.deliver_parts` once the delay has passed.
    """

    received: Received
    reply: bytes | None
    delay: float


class Responder:
    """The reply behaviour of one emulated robot.

    Parameters
    ----------
    config:
        The robot's fixed behaviour (reply terminator, handling of bad arguments, seed).
    firmware:
        Carries out the valid commands.
    """

    def __init__(self, config: EmulatorConfig, firmware: Firmware) -> None:
        self.config = config
        self.firmware = firmware
        self._rng = np.random.default_rng(config.seed)

    def respond(self, line: bytes, faults: Faults) -> Response:
        """Parse and carry out one received line (without its terminator)."""
        try:
            command: protocol.Command | None = protocol.parse_command(line)
        except ProtocolError:
            command = None
        applied = not self._chance(faults.drop_command)
        received = Received(time.monotonic(), line, command, applied)
        if not applied:
            return Response(received, None, 0.0)
        restart = self.config.restart_command
        if command is None and restart is not None and line == restart.encode("ascii"):
            self.firmware.reset()
            reply = self.banner()
        elif command is None:
            known = bool(line) and chr(line[0]) in protocol.COMMANDS
            if known and self.config.bad_arguments == "silent":
                return Response(received, None, 0.0)
            reply = protocol.NOT_FOUND_LINE + self.config.reply_terminator
        else:
            values = self.firmware.execute(command)
            reply = protocol.encode_reply(
                command.letter, *values, terminator=self.config.reply_terminator
            )
        if faults.mute:
            return Response(received, None, 0.0)
        delay = faults.latency_s
        if faults.jitter_s > 0:
            delay += float(self._rng.uniform(0.0, faults.jitter_s))
        return Response(received, reply, delay)

    def deliver_parts(self, reply: bytes, faults: Faults) -> tuple[bytes, ...]:
        """What goes out for ``reply``, in the order sent: a garbage burst (if the fault draws
        one), then the reply; empty when the reply is lost. The emulator writes each part
        separately, as a robot's noise reaches the line before its reply."""
        if self._chance(faults.drop_reply):
            return ()
        if self._chance(faults.garbage_before_reply):
            return self.garbage(faults), reply
        return (reply,)

    def banner(self) -> bytes:
        """The banner's lines, each with the reply terminator (start-up, reset, ``restart``)."""
        terminator = self.config.reply_terminator
        return b"".join(line.encode("ascii") + terminator for line in self.config.banner)

    def garbage_interval(self, rate_hz: float) -> float:
        """Seconds until the next spontaneous garbage burst at mean rate ``rate_hz`` (Poisson)."""
        return float(self._rng.exponential(1.0 / rate_hz))

    def garbage(self, faults: Faults) -> bytes:
        """One garbage burst: no CR/LF inside, never a lower-case first byte (never a reply)."""
        size = int(self._rng.integers(1, faults.garbage_max_bytes + 1))
        body = self._rng.integers(0, 256, size=size, dtype=np.uint8)
        body[(body == 0x0A) | (body == 0x0D)] = 0xFF
        if 0x61 <= body[0] <= 0x7A:
            body[0] = 0xFE
        return body.tobytes() + (b"\r\n" if faults.garbage_terminated else b"")

    def _chance(self, probability: float) -> bool:
        """True with ``probability`` (no random number is drawn when it is 0)."""
        return probability > 0 and bool(self._rng.random() < probability)
