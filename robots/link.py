"""The link to one Khepera II: one command in flight, checked replies, retries, resync, reconnect.

A :class:`Link` sits on a :class:`robots.transport.Transport` (bytes) and speaks
:mod:`robots.protocol` (frames) in device units; :class:`robots.khepera.Khepera` builds the SI
commands on top of it. The policy (described with the protocol in ``docs/khepera-protocol.md``):

- One command in flight per robot: every exchange holds the link's lock, so a fleet thread, a
  watchdog and a stop on exit can share one robot safely.
- Before a command is written, bytes already waiting are discarded (a late reply to an earlier,
  timed-out command cannot be taken for this one). Replies with another letter that still arrive
  are skipped; the reply letter is always checked.
- Each attempt waits ``reply_timeout`` plus the wire time of the exchange at the configured baud
  rate. A failed attempt is retried up to ``retries`` times. After junk (a reset banner, line
  noise), a malformed reply or ``Command not found`` the link is resynchronised first: a bare
  terminator ends whatever partial line the robot holds, the input is flushed, and a ``B`` probe
  is answered before the command is sent again.
- When the port vanishes (a Bluetooth link dropping, ``/dev/rfcommN``), the call raises
  :class:`PortError` and the robot is marked disconnected. Each later call first tries to reopen
  the same path, at most once per back-off interval (doubling from ``reconnect_initial`` up to
  ``reconnect_max`` seconds), so a caller ticking every 80 ms never blocks on a dead link.
- A link guarded by a guardian (:meth:`Link.guard`) marks each write on the guardian's board and,
  once the guardian has gone, refuses every write but those that cannot move the robot (the stop
  ``D,0,0``, a bare terminator, the ``B`` probe) with :class:`robots.errors.Unguarded`
  (:mod:`robots.write_gate`).
"""

from __future__ import annotations

import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

from robots import protocol
from robots.errors import (
    NotAKhepera,
    PortError,
    ProtocolError,
    RobotConfigError,
    RobotError,
    RobotTimeout,
    Unguarded,
)
from robots.protocol import Junk, LineReader, NotFound, Reply
from robots.transport import SerialSettings, Transport
from robots.model import KheperaModel
from robots.write_gate import WriteGate

__all__ = ["KheperaConfig", "Link", "LinkStats"]

# Longest reply the host waits for, in bytes ("n," + 8 values of up to 4 digits, commas, CRLF).
_LONGEST_REPLY = 48


@dataclass(frozen=True)
class KheperaConfig:
    """How the driver talks to one robot; validated on construction.

    Attributes
    ----------
    serial:
        Framing, baud rate, terminator and port locking.
    model:
        Geometry, units, limits and the wheel-speed grid (:class:`robots.model.KheperaModel`).
    reply_timeout:
        Seconds to wait for a reply on top of the wire time of the exchange (Player waits 0.1 s,
        RoadNarrows 0.3 s).
    retries:
        Further attempts after a failed one (RoadNarrows: 3 attempts in all).
    stop_retries:
        Further attempts for ``D,0,0`` in :meth:`robots.khepera.Khepera.stop`, which tries harder.
    resync_settle:
        Seconds to let the robot answer a bare terminator before the input is flushed.
    reconnect_initial, reconnect_max:
        Back-off between attempts to reopen a vanished port, seconds (doubling from the first to
        the second).
    rtt_window:
        Number of recent round trips the link statistics take their median over.
    """

    serial: SerialSettings = field(default_factory=SerialSettings)
    model: KheperaModel = field(default_factory=KheperaModel)
    reply_timeout: float = 0.1
    retries: int = 2
    stop_retries: int = 5
    resync_settle: float = 0.005
    reconnect_initial: float = 0.1
    reconnect_max: float = 2.0
    rtt_window: int = 64

    def __post_init__(self) -> None:
        for name in ("reply_timeout", "reconnect_initial", "reconnect_max"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 < value < 60):
                raise RobotConfigError(f"{name}: must be within 0..60 s, got {value!r}")
        if not (isinstance(self.resync_settle, int | float) and 0 <= self.resync_settle < 1):
            raise RobotConfigError(
                f"resync_settle: must be within 0..1 s, got {self.resync_settle!r}"
            )
        if self.reconnect_max < self.reconnect_initial:
            raise RobotConfigError(
                f"reconnect_max: {self.reconnect_max} s is below reconnect_initial "
                f"{self.reconnect_initial} s"
            )
        for name, low in (("retries", 0), ("stop_retries", 0), ("rtt_window", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= 1000:
                raise RobotConfigError(
                    f"{name}: must be an integer within {low}..1000, got {value!r}"
                )

    def attempt_timeout(self, frame_bytes: int) -> float:
        """Seconds one attempt waits: ``reply_timeout`` plus the exchange's wire time."""
        bits = self.serial.bits_per_byte * (frame_bytes + _LONGEST_REPLY)
        return self.reply_timeout + bits / self.serial.baudrate


@dataclass(frozen=True)
class LinkStats:
    """Health of one robot's link, as plain data (a snapshot; times in seconds).

    Attributes
    ----------
    port:
        Device path or URL.
    connected:
        Whether the port is open now.
    commands:
        Commands asked for (each counted once, however many attempts it took).
    replies:
        Commands answered with a valid reply.
    failures:
        Commands that failed after every attempt.
    timeouts:
        Attempts that saw no valid reply in time.
    retries:
        Attempts beyond the first.
    stale_replies:
        Replies with another command's letter (late answers to earlier commands), skipped.
    junk_lines:
        Lines that were neither a reply nor ``Command not found`` (banners, noise).
    resyncs:
        Resynchronisations (bare terminator, flush, ``B`` probe).
    reconnects:
        Successful reopenings of a vanished port.
    port_faults:
        Times the port failed under the driver (vanished, I/O error).
    rtt_last:
        Round trip of the latest answered command (write to reply), seconds; NaN before any.
    rtt_median:
        Median round trip over the recent window, seconds; NaN before any.
    last_contact:
        ``time.monotonic()`` of the latest valid reply; NaN before any.
    last_error:
        The message of the latest failure, or an empty string.
    """

    port: str
    connected: bool
    commands: int
    replies: int
    failures: int
    timeouts: int
    retries: int
    stale_replies: int
    junk_lines: int
    resyncs: int
    reconnects: int
    port_faults: int
    rtt_last: float
    rtt_median: float
    last_contact: float
    last_error: str


class _Outcome(Enum):
    TIMEOUT = "no valid reply in time"
    JUNK = "junk instead of a reply"
    NOT_FOUND = "'Command not found'"
    MALFORMED = "a malformed reply"


class Link:
    """The link to one robot on one serial port or pyserial URL, in device units.

    Parameters
    ----------
    port:
        Device path (``/dev/ttyUSB0``, ``/dev/rfcomm0``, a pty) or pyserial URL.
    config:
        Link settings (its ``model`` is not used here).

    Raises
    ------
    PortError
        The port does not exist, is busy, or cannot be configured.

    Notes
    -----
    Thread-safe: every exchange holds the link's lock.
    """

    def __init__(self, port: str, config: KheperaConfig) -> None:
        self.port = port
        self.config = config
        self._lock = threading.Lock()
        self._reader = LineReader()
        self._rtts: deque[float] = deque(maxlen=self.config.rtt_window)
        self._counts = dict.fromkeys(
            ("commands", "replies", "failures", "timeouts", "retries", "stale_replies",
             "junk_lines", "resyncs", "reconnects", "port_faults"), 0,
        )
        self._last_contact = float("nan")
        self._last_error = ""
        self._answered_ever = False
        self._backoff = self.config.reconnect_initial
        self._next_reconnect = 0.0
        self.last_attempts = 0
        """Attempts the latest command took (1 when it went through at once)."""
        self._ahead: tuple[bytes, float] | None = None  # a frame written ahead, and when
        self._gate: WriteGate | None = None
        self._slot = 0
        terminator = self.config.serial.terminator
        self._harmless = frozenset(
            (terminator, protocol.encode("D", 0, 0, terminator=terminator),
             protocol.encode("B", terminator=terminator))
        )
        self._transport: Transport | None = Transport(port, self.config.serial)

    def command(self, letter: str, *args: int | str, retries: int | None = None) -> Reply:
        """Send one command and return its checked reply (the generic form of every method).

        Parameters
        ----------
        letter:
            Upper-case command letter (see :data:`robots.protocol.COMMANDS`).
        *args:
            Its arguments in device units.
        retries:
            Further attempts after a failed one; ``config.retries`` when None.

        Raises
        ------
        ProtocolError
            Bad arguments, or the robot kept answering junk or ``Command not found``.
        RobotTimeout
            No valid reply after every attempt.
        NotAKhepera
            The port answered, but never like a Khepera.
        PortError
            The port vanished or is still being reconnected.
        """
        try:
            frame = protocol.encode(letter, *args, terminator=self.config.serial.terminator)
        except ProtocolError as exc:
            raise ProtocolError(exc.detail, port=self.port) from None
        attempts = 1 + (self.config.retries if retries is None else int(retries))
        with self._lock:
            self._counts["commands"] += 1
            try:
                return self._exchange(letter, frame, attempts)
            except RobotError as exc:
                self._counts["failures"] += 1
                self._last_error = str(exc)
                raise

    def write_ahead(self, letter: str, *args: int | str) -> float | None:
        """Write a command's first attempt now, from the calling thread, without waiting for its
        reply: the next :meth:`command` with the same letter and arguments (from the robot's own
        thread) then only waits for the reply, and retries as usual.

        A fleet's ticker writes every robot's command this way, one write each, so they leave at
        the deadline and not when each robot's thread gets to run. Nothing is written when the link
        is busy (an exchange is under way) or down: that :meth:`command` writes as it would have.

        Returns
        -------
        ``time.monotonic()`` of the write, or ``None`` when nothing was written.
        """
        try:
            frame = protocol.encode(letter, *args, terminator=self.config.serial.terminator)
        except ProtocolError:
            return None
        if not self._lock.acquire(blocking=False):
            return None
        try:
            transport = self._transport
            if transport is None:
                return None
            transport.discard_input()
            self._reader.clear()
            start = time.monotonic()
            try:
                self._write(transport, frame)
            except PortError:
                self._port_lost()
                return None
            except Unguarded:
                return None  # the robot's own exchange reports it
            self._ahead = (frame, start)
            return start
        finally:
            self._lock.release()

    def guard(self, gate: WriteGate | None, slot: int = 0) -> None:
        """Write through ``gate`` (a running guardian's), as robot ``slot`` of its board; None:
        unguarded writes again."""
        with self._lock:
            self._gate, self._slot = gate, int(slot)

    def stats(self) -> LinkStats:
        """A snapshot of the link's health."""
        rtts = list(self._rtts)  # one atomic copy (a loop reads every robot's stats every tick)
        return LinkStats(
            port=self.port,
            connected=self._transport is not None,
            rtt_last=rtts[-1] if rtts else float("nan"),
            rtt_median=statistics.median(rtts) if rtts else float("nan"),
            last_contact=self._last_contact,
            last_error=self._last_error,
            **self._counts,
        )

    @property
    def connected(self) -> bool:
        """Whether the port is open now (False after it vanished, until a reconnect)."""
        return self._transport is not None

    def fileno(self) -> int | None:
        """The port's file descriptor while it is open, else None (see :mod:`robots.guardian`)."""
        transport = self._transport
        return transport.fileno() if transport is not None else None

    def close(self) -> None:
        """Close the port (does not stop the robot: call :meth:`stop` first)."""
        with self._lock:
            if self._transport is not None:
                self._transport.close()
                self._transport = None

    def _exchange(self, letter: str, frame: bytes, attempts: int) -> Reply:
        timeout = self.config.attempt_timeout(len(frame))
        ahead, self._ahead = self._ahead, None
        written_at = ahead[1] if ahead is not None and ahead[0] == frame else None
        outcome = _Outcome.TIMEOUT
        heard = b""
        for attempt in range(attempts):
            self.last_attempts = attempt + 1
            if attempt:
                self._counts["retries"] += 1
            transport = self._open()
            try:
                if attempt and outcome is not _Outcome.TIMEOUT:
                    self._resync(transport, timeout)
                result, raw = self._attempt(transport, letter, frame, timeout,
                                            written_at if attempt == 0 else None)
            except PortError:
                self._port_lost()
                raise
            if isinstance(result, Reply):
                return result
            outcome, heard = result, heard or raw
            if outcome in (_Outcome.TIMEOUT, _Outcome.JUNK):  # no answer before the deadline
                self._counts["timeouts"] += 1
        tries = f"{attempts} attempt{'s' if attempts > 1 else ''}"
        if heard and not self._answered_ever:
            raise NotAKhepera(
                f"answers {heard[:40]!r} to {letter!r}, not a Khepera II reply ({tries})",
                port=self.port,
            )
        if outcome is _Outcome.TIMEOUT:
            raise RobotTimeout(
                f"no reply to {letter!r} within {timeout:.2f} s ({tries})", port=self.port
            )
        raise ProtocolError(f"{outcome.value} to {letter!r} ({tries})", port=self.port)

    def _attempt(
        self, transport: Transport, letter: str, frame: bytes, timeout: float,
        written_at: float | None = None,
    ) -> tuple[Reply | _Outcome, bytes]:
        """One write and the wait for its reply; returns the reply or why there was none.
        With ``written_at`` the frame was written then (:meth:`write_ahead`): only the wait.

        Junk lines (a reset banner, line noise) that arrive ahead of the reply are counted and
        skipped: on a real line they come byte by byte before the reply, so the attempt keeps
        reading until its deadline. ``Command not found`` and a malformed reply with the
        command's letter are the robot's answer and end the attempt at once.
        """
        expected = letter.lower()
        if written_at is None:
            transport.discard_input()
            self._reader.clear()
            start = time.monotonic()
            self._write(transport, frame)
        else:
            start = written_at
        deadline = start + timeout
        heard = bytearray()
        outcome = _Outcome.TIMEOUT
        while True:
            data = transport.read_until(deadline)
            if not data:
                return outcome, bytes(heard)
            heard += data
            for item in self._reader.feed(data):
                if isinstance(item, Reply) and item.letter != expected:
                    self._counts["stale_replies"] += 1  # a late answer to an earlier command
                    self._answered_ever = True  # ... so the device does speak the protocol
                    continue
                if isinstance(item, Reply):
                    try:
                        reply = protocol.check_reply(letter, item)
                    except ProtocolError:
                        return _Outcome.MALFORMED, bytes(heard)  # this command's answer, corrupt
                    self._answered(time.monotonic() - start)
                    return reply, bytes(heard)
                if isinstance(item, NotFound):
                    return _Outcome.NOT_FOUND, bytes(heard)  # the robot's answer to this command
                # junk (a banner, a noise line) is no answer: count it, keep waiting for the reply
                self._counts["junk_lines"] += 1
                outcome = _Outcome.JUNK

    def _resync(self, transport: Transport, timeout: float) -> None:
        """Bare terminator, flush, then a ``B`` probe whose reply (if any) is awaited."""
        self._counts["resyncs"] += 1
        self._write(transport, self.config.serial.terminator)
        if self.config.resync_settle:
            time.sleep(self.config.resync_settle)
        probe = protocol.encode("B", terminator=self.config.serial.terminator)
        transport.discard_input()
        self._reader.clear()
        self._write(transport, probe)
        deadline = time.monotonic() + timeout
        while data := transport.read_until(deadline):
            for item in self._reader.feed(data):
                if isinstance(item, Reply) and item.letter == "b":
                    return
                if isinstance(item, Junk):
                    self._counts["junk_lines"] += 1

    def _write(self, transport: Transport, data: bytes) -> None:
        """Write ``data`` whole, through the guardian's gate when there is one."""
        gate = self._gate
        if gate is None:
            transport.write(data)
            return
        gate.enter(self._slot)
        try:
            if data not in self._harmless and not gate.is_open(self._slot):
                raise Unguarded(
                    f"{data.strip().decode(errors='replace')!r} refused: the guardian has gone "
                    "(it stops the robots when this process freezes or dies)",
                    port=self.port,
                )
            transport.write(data)
        finally:
            gate.leave(self._slot)

    def _answered(self, rtt: float) -> None:
        self._counts["replies"] += 1
        self._rtts.append(rtt)
        self._last_contact = time.monotonic()
        self._answered_ever = True

    def _open(self) -> Transport:
        if self._transport is not None:
            return self._transport
        now = time.monotonic()
        if now < self._next_reconnect:
            raise PortError(
                f"link lost; next reconnect attempt in {self._next_reconnect - now:.2f} s",
                port=self.port,
            )
        try:
            self._transport = Transport(self.port, self.config.serial)
        except PortError as exc:
            self._next_reconnect = now + self._backoff
            self._backoff = min(2.0 * self._backoff, self.config.reconnect_max)
            if self._gate is not None and exc.detail.startswith("busy"):
                raise PortError(
                    "busy: this process's guardian holds the port (it inherited it with its "
                    "exclusive lock), so it cannot be reopened while the guardian runs",
                    port=self.port,
                ) from exc
            raise
        self._backoff = self.config.reconnect_initial
        self._counts["reconnects"] += 1
        self._reader.clear()
        return self._transport

    def _port_lost(self) -> None:
        self._counts["port_faults"] += 1
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self._next_reconnect = time.monotonic() + self._backoff

