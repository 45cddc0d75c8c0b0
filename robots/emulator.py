"""A Khepera II emulator that serves the serial protocol on a real pseudo-terminal.

The host (our driver, pyserial, a terminal program) opens :attr:`KheperaEmulator.path` like any
serial device and talks the Khepera II protocol to it; the emulated robot moves in an
:class:`~robots.world.EmulatedWorld`, which a fleet shares so that robots see one another with
their proximity sensors.

Stable path and link loss
-------------------------
A pseudo-terminal's slave (``/dev/pts/N``) changes whenever one is reopened, so the emulator
publishes a stable symbolic link, ``<link_dir>/<name>`` (e.g. ``/tmp/flocklab-emu-x/khepera00``),
pointing at the current slave, and :meth:`KheperaEmulator.start` returns that path. This mimics
``/dev/rfcommN``: :meth:`KheperaEmulator.lose_link` closes the master (the host's reads and writes
fail with ``EIO``, pyserial raises ``SerialException``) and removes the link (reopening fails with
``FileNotFoundError`` until the link is back); :meth:`KheperaEmulator.restore_link` opens a new
pseudo-terminal and re-points the link atomically. A host reconnects by closing its port and
reopening the same path with back-off. The robot keeps moving while the link is down, as a real
Khepera would (it has no watchdog) unless ``EmulatorConfig.stop_on_link_loss`` is set.

Threads
-------
One thread per emulated robot, each blocked in ``select`` on its pty master and a wake-up pipe.
A real robot is an independent computer: a slow, delayed or wire-timed reply of one robot must
never hold up another, and a blocking thread per robot says exactly that with the least code.
Threads waiting in ``select`` cost nothing; 30 robots are 30 sleeping threads.
"""

from __future__ import annotations

import errno
import math
import os
import select
import shutil
import tempfile
import threading
import time
import tty
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from types import TracebackType

import numpy as np

from robots import protocol
from robots.emulator_config import EmulatorConfig, Faults
from robots.errors import EmulatorError, ProtocolError
from robots.firmware import Firmware
from robots.world import EmulatedWorld

__all__ = [
    "EmulatorConfig",
    "EmulatorFleet",
    "Faults",
    "KheperaEmulator",
    "Received",
]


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


class KheperaEmulator:
    """One emulated Khepera II on a pseudo-terminal.

    Parameters
    ----------
    config:
        Behaviour of the robot; the defaults of :class:`EmulatorConfig` when None.
    world:
        A world shared with other robots (for proximity); a private one when None.
    faults:
        Initial fault settings (copied); :attr:`faults` can be changed at run time.
    """

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        world: EmulatedWorld | None = None,
        *,
        faults: Faults | None = None,
    ) -> None:
        self.config = config or EmulatorConfig()
        self.world = world if world is not None else EmulatedWorld(model=self.config.model)
        self.index = self.world.add_robot(
            self.config.pose,
            model=self.config.model,
            accel_units_per_tick=self.config.accel_units_per_tick,
            profile_acc_divisor=self.config.profile_acc_divisor,
            pwm_full_scale_units=self.config.pwm_full_scale_units,
            profile=self.config.profile,
        )
        self._wake_r, self._wake_w = -1, -1
        initial = {f.name: getattr(faults, f.name) for f in fields(Faults)} if faults else {}
        self.faults = Faults(**initial)
        self.firmware = Firmware(self.config, self.world, self.index)
        self._rng = np.random.default_rng(self.config.seed)
        self._log: list[Received] = []
        self._log_changed = threading.Condition()
        self._actions: list[tuple[str, threading.Event]] = []
        self._actions_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._own_dir = False
        self._dir: Path | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._device: str | None = None
        self._restore_at: float | None = None
        self._next_garbage: float | None = None
        self._garbage_rate = 0.0
        self._rx_free = 0.0
        self._tx_free = 0.0
        self._inbox = bytearray()
        self._discarding = False
        self.error: BaseException | None = None

    # -- life cycle ----------------------------------------------------------------------------

    def start(self) -> str:
        """Open the pseudo-terminal, print the banner and serve; return the stable path."""
        if self._thread is not None:
            raise EmulatorError(f"{self.config.name}: already started")
        if self.config.link_dir is None:
            self._dir = Path(tempfile.mkdtemp(prefix="flocklab-emu-"))
            self._own_dir = True
        else:
            self._dir = Path(self.config.link_dir)
            self._dir.mkdir(parents=True, exist_ok=True)
        self._stopping.clear()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._open_pty()
        self._send_banner()
        self._thread = threading.Thread(
            target=self._serve, name=f"khepera-emulator-{self.config.name}", daemon=True
        )
        self._thread.start()
        return self.path

    def stop(self, timeout: float = 10.0) -> None:
        """Stop serving, close the pseudo-terminal and remove the link. Idempotent."""
        thread = self._thread
        if thread is None:
            return
        self._stopping.set()
        self._wake()
        thread.join(timeout)
        if thread.is_alive():
            raise EmulatorError(f"{self.config.name}: emulator thread did not stop in {timeout} s")
        self._thread = None
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)
        self._wake_r, self._wake_w = -1, -1
        if self._own_dir and self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> KheperaEmulator:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    @property
    def faults(self) -> Faults:
        """This robot's fault settings: change fields at run time, or assign new ones."""
        return self._faults

    @faults.setter
    def faults(self, faults: Faults) -> None:
        faults._listen(self._wake)
        self._faults = faults
        self._wake()

    # -- what a test observes ------------------------------------------------------------------

    @property
    def path(self) -> str:
        """The stable path a host opens (a symbolic link to the current pty slave)."""
        if self._dir is None:
            raise EmulatorError(f"{self.config.name}: not started")
        return str(self._dir / self.config.name)

    @property
    def device(self) -> str | None:
        """The current pty slave (``/dev/pts/N``), None while the link is down."""
        return self._device

    @property
    def link_up(self) -> bool:
        """True while the pseudo-terminal is open."""
        return self._master is not None

    @property
    def received(self) -> list[Received]:
        """A copy of every command line received so far, oldest first."""
        with self._log_changed:
            return list(self._log)

    def wait_for(
        self, predicate: Callable[[Received], bool], timeout: float = 5.0, *, since: int = 0
    ) -> Received | None:
        """Wait until a received line with index ``>= since`` satisfies ``predicate``.

        Returns the first such line, or None after ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        checked = since
        with self._log_changed:
            while True:
                for item in self._log[checked:]:
                    if predicate(item):
                        return item
                checked = max(checked, len(self._log))
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._log_changed.wait(left)

    def mark(self) -> int:
        """The number of lines received so far (pass it as ``since`` to :meth:`wait_for`)."""
        with self._log_changed:
            return len(self._log)

    @property
    def pose(self) -> tuple[float, float, float]:
        """The robot's pose ``(x, y, theta)``: world metres and radians."""
        return self.world.pose(self.index)

    @property
    def wheel_speeds(self) -> tuple[int, int]:
        """Actual wheel speeds ``(left, right)``, speed units (what E reports)."""
        return self.world.speeds(self.index)

    @property
    def counters(self) -> tuple[int, int]:
        """Position counters ``(left, right)``, pulses (what H reports)."""
        return self.world.counters(self.index)

    @property
    def leds(self) -> tuple[bool, bool]:
        """The two LEDs."""
        return self.firmware.leds[0], self.firmware.leds[1]

    # -- run-time faults -----------------------------------------------------------------------

    def reset(self, timeout: float = 5.0) -> None:
        """Reset the robot now (as if it rebooted): banner, motors stopped, counters zero."""
        self._do("reset", timeout)

    def lose_link(self, down_for: float | None = None, timeout: float = 5.0) -> None:
        """Close the pseudo-terminal (the host sees the device vanish) and remove the link.

        With ``down_for`` (seconds) the link comes back by itself after that time; otherwise
        it stays down until :meth:`restore_link`.
        """
        if down_for is not None and not (math.isfinite(down_for) and down_for >= 0):
            raise EmulatorError(f"{self.config.name}: down_for must be >= 0, got {down_for!r}")
        self._do("lose", timeout)
        self._restore_at = None if down_for is None else time.monotonic() + down_for
        self._wake()

    def restore_link(self, timeout: float = 5.0) -> None:
        """Open a new pseudo-terminal and re-point the stable link at it."""
        self._do("restore", timeout)

    def _do(self, action: str, timeout: float) -> None:
        if self._thread is None:
            raise EmulatorError(f"{self.config.name}: not started")
        done = threading.Event()
        with self._actions_lock:
            self._actions.append((action, done))
        self._wake()
        if not done.wait(timeout):
            raise EmulatorError(f"{self.config.name}: {action} not done within {timeout} s")

    def _wake(self) -> None:
        if self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"x")
            except BlockingIOError:
                pass  # already awake

    # -- the pseudo-terminal -------------------------------------------------------------------

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation: a plain 8-bit line
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._device = os.ttyname(slave)
        link = Path(self.path)
        temporary = link.with_name(f".{link.name}.new")
        temporary.unlink(missing_ok=True)
        os.symlink(self._device, temporary)
        os.replace(temporary, link)
        self._inbox.clear()
        self._discarding = False
        self._rx_free = self._tx_free = 0.0

    def _close_pty(self) -> None:
        if self._dir is not None:
            (self._dir / self.config.name).unlink(missing_ok=True)
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        self._device = None

    # -- the serving thread --------------------------------------------------------------------

    def _serve(self) -> None:
        try:
            while not self._stopping.is_set():
                self._run_actions()
                timeout = self._next_timer()
                watched = [self._wake_r] + ([self._master] if self._master is not None else [])
                ready, _, _ = select.select(watched, [], [], timeout)
                if self._wake_r in ready:
                    try:
                        os.read(self._wake_r, 4096)
                    except BlockingIOError:
                        pass
                now = time.monotonic()
                due = self._restore_at is not None and now >= self._restore_at
                if due and self._master is None:
                    self._restore_at = None
                    self._open_pty()
                if self._next_garbage is not None and now >= self._next_garbage:
                    self._next_garbage = None
                    if self._master is not None:
                        self._send(self._garbage())
                if self._master is not None and self._master in ready:
                    self._receive()
        except BaseException as error:  # keep the failure for the test that owns the emulator
            self.error = error
            raise
        finally:
            with self._actions_lock:
                pending, self._actions = self._actions, []
            for _, done in pending:
                done.set()

    def _run_actions(self) -> None:
        with self._actions_lock:
            pending, self._actions = self._actions, []
        for action, done in pending:
            if action == "reset":
                self._reset_robot()
            elif action == "lose":
                if self.config.stop_on_link_loss:
                    self.world.set_speeds(self.index, 0, 0)
                self._close_pty()
            elif action == "restore":
                self._restore_at = None
                if self._master is None:
                    self._open_pty()
            done.set()

    def _next_timer(self) -> float | None:
        now = time.monotonic()
        rate = self.faults.garbage_rate_hz
        if rate != self._garbage_rate:
            self._garbage_rate = rate
            self._next_garbage = None
        if rate > 0 and self._next_garbage is None:
            self._next_garbage = now + float(self._rng.exponential(1.0 / rate))
        timers = [t for t in (self._restore_at, self._next_garbage) if t is not None]
        return max(0.0, min(timers) - now) if timers else None

    def _receive(self) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError as error:
            if error.errno == errno.EIO:  # cannot happen while we hold the slave; be safe
                return
            raise
        byte_time = self.faults.byte_time_s
        start = max(time.monotonic(), self._rx_free)
        self._rx_free = start + len(data) * byte_time
        position = 0
        for end in range(len(data)):
            if data[end] not in (0x0A, 0x0D):
                continue
            self._append(data[position:end])
            position = end + 1
            line = bytes(self._inbox)
            discarded = self._discarding
            self._inbox.clear()
            self._discarding = False
            if line and not discarded:
                self._sleep_until(start + (end + 1) * byte_time)
                self._handle(line)
                if self._master is None or self._stopping.is_set():
                    return
        self._append(data[position:])

    def _append(self, chunk: bytes) -> None:
        if self._discarding:
            return
        self._inbox += chunk
        if len(self._inbox) > self.config.max_line:
            self._inbox.clear()
            self._discarding = True

    def _sleep_until(self, when: float) -> None:
        delay = when - time.monotonic()
        if delay > 0:
            self._stopping.wait(delay)

    def _handle(self, line: bytes) -> None:
        try:
            command: protocol.Command | None = protocol.parse_command(line)
        except ProtocolError:
            command = None
        applied = not self._chance(self.faults.drop_command)
        with self._log_changed:
            self._log.append(Received(time.monotonic(), line, command, applied))
            self._log_changed.notify_all()
        if not applied:
            return
        if command is None:
            known = bool(line) and chr(line[0]) in protocol.COMMANDS
            if known and self.config.bad_arguments == "silent":
                return
            reply = protocol.NOT_FOUND_LINE + self.config.reply_terminator
        else:
            values = self.firmware.execute(command)
            reply = protocol.encode_reply(
                command.letter, *values, terminator=self.config.reply_terminator
            )
        faults = self.faults
        if faults.mute:
            return
        delay = faults.latency_s
        if faults.jitter_s > 0:
            delay += float(self._rng.uniform(0.0, faults.jitter_s))
        if delay > 0:
            self._stopping.wait(delay)
        if self._chance(faults.drop_reply):
            return
        if self._chance(faults.garbage_before_reply):
            reply = self._garbage() + reply
        self._send(reply)

    def _reset_robot(self) -> None:
        self.firmware.reset()
        self._inbox.clear()
        self._discarding = False
        self._send_banner()

    def _send_banner(self) -> None:
        terminator = self.config.reply_terminator
        self._send(b"".join(line.encode("ascii") + terminator for line in self.config.banner))

    def _chance(self, probability: float) -> bool:
        """True with ``probability`` (no random number is drawn when it is 0)."""
        return probability > 0 and bool(self._rng.random() < probability)

    def _garbage(self) -> bytes:
        faults = self.faults
        size = int(self._rng.integers(1, faults.garbage_max_bytes + 1))
        body = self._rng.integers(0, 256, size=size, dtype=np.uint8)
        body[(body == 0x0A) | (body == 0x0D)] = 0xFF
        if 0x61 <= body[0] <= 0x7A:
            body[0] = 0xFE
        return body.tobytes() + (b"\r\n" if faults.garbage_terminated else b"")

    def _send(self, data: bytes) -> None:
        """Write to the host, after the wire time of everything sent before and of ``data``."""
        byte_time = self.faults.byte_time_s
        if byte_time > 0:
            self._tx_free = max(time.monotonic(), self._tx_free) + len(data) * byte_time
            self._sleep_until(self._tx_free)
        if self._master is None:
            return
        try:
            os.write(self._master, data)
        except BlockingIOError:
            pass  # the host does not read and its buffer is full: bytes are lost, as on a UART
        except OSError as error:
            if error.errno != errno.EIO:
                raise


class EmulatorFleet:
    """Many emulated robots in one shared world, each on its own pseudo-terminal.

    Parameters
    ----------
    count:
        Number of robots.
    world:
        The shared world; a new :class:`EmulatedWorld` when None.
    poses:
        Start poses ``(x, y, theta)`` (metres, radians); by default a row along x, 0.2 m apart.
    config:
        Template for every robot (its ``name``, ``pose`` and ``seed`` are replaced per robot:
        ``khepera00``, ``khepera01``, ...; seeds ``seed + k`` when a seed is given).
    faults:
        Initial faults of every robot (each robot gets its own copy).
    link_dir:
        Directory holding all links; a fresh temporary directory when None.
    """

    def __init__(
        self,
        count: int,
        *,
        world: EmulatedWorld | None = None,
        poses: Sequence[Sequence[float]] | None = None,
        config: EmulatorConfig | None = None,
        faults: Faults | None = None,
        link_dir: str | None = None,
    ) -> None:
        if count < 1:
            raise EmulatorError(f"count: need at least one robot, got {count}")
        if poses is not None and len(poses) != count:
            raise EmulatorError(f"poses: {len(poses)} poses for {count} robots")
        template = config or EmulatorConfig()
        self.world = world if world is not None else EmulatedWorld(model=template.model)
        self._own_dir = link_dir is None
        self._dir = Path(link_dir or tempfile.mkdtemp(prefix="flocklab-fleet-"))
        self.emulators: list[KheperaEmulator] = []
        for k in range(count):
            pose = tuple(float(c) for c in poses[k]) if poses is not None else (0.2 * k, 0.0, 0.0)
            robot = replace(
                template,
                name=f"khepera{k:02d}",
                pose=pose,
                link_dir=str(self._dir),
                seed=None if template.seed is None else template.seed + k,
            )
            self.emulators.append(KheperaEmulator(robot, self.world, faults=faults))

    def start(self) -> list[str]:
        """Start every robot; return their stable paths. Stops those started if one fails."""
        try:
            for emulator in self.emulators:
                emulator.start()
        except BaseException:
            self.stop()
            raise
        return self.paths

    def stop(self) -> None:
        """Stop every robot and remove the links."""
        for emulator in self.emulators:
            emulator.stop()
        if self._own_dir:
            shutil.rmtree(self._dir, ignore_errors=True)

    @property
    def paths(self) -> list[str]:
        """The stable paths, in robot order."""
        return [e.path for e in self.emulators]

    def __len__(self) -> int:
        return len(self.emulators)

    def __getitem__(self, k: int) -> KheperaEmulator:
        return self.emulators[k]

    def __iter__(self) -> Iterator[KheperaEmulator]:
        return iter(self.emulators)

    def __enter__(self) -> EmulatorFleet:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
