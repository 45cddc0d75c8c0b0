"""A Khepera II emulator that serves the serial protocol on a real pseudo-terminal.

The host (our driver, pyserial, a terminal program) opens :attr:`KheperaEmulator.path` like any
serial device and talks the Khepera II protocol to it; the emulated robot moves in an
:class:`~robots.world.EmulatedWorld`, which a fleet (:mod:`robots.emulator_fleet`) shares so
that robots see one another with their proximity sensors. This module serves the line: the
pseudo-terminal and its link (:mod:`robots.pty_link`), framing, wire time, link loss and the
serving thread. What the robot answers, faults included, is :mod:`robots.responder`;
``docs/khepera-protocol.md`` describes the protocol and the emulator's options.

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

import math
import os
import select
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path

from robots.emulator_config import EmulatorConfig, Faults
from robots.errors import EmulatorError
from robots.firmware import Firmware
from robots.pty_link import PtyLink
from robots.responder import Received, Responder
from robots.world import EmulatedWorld

__all__ = [
    "EmulatorConfig",
    "Faults",
    "KheperaEmulator",
    "Received",
]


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
        self._responder = Responder(self.config, self.firmware)
        self._log: list[Received] = []
        self._log_changed = threading.Condition()
        self._actions: list[tuple[str, threading.Event]] = []
        self._actions_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._own_dir = False
        self._dir: Path | None = None
        self._pty: PtyLink | None = None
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
        self._pty = PtyLink(self._dir / self.config.name)
        try:
            self._pty.claim()
        except EmulatorError:
            self._pty = None
            raise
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
        if self._pty is not None:
            self._pty.release()
        self._pty = None
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)
        self._wake_r, self._wake_w = -1, -1
        if self._own_dir and self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> KheperaEmulator:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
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
        return self._pty.device if self._pty is not None else None

    @property
    def link_up(self) -> bool:
        """True while the pseudo-terminal is open."""
        return self._pty is not None and self._pty.is_open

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
        if self._pty is None:
            raise EmulatorError(f"{self.config.name}: not started")
        self._pty.open()
        self._inbox.clear()
        self._discarding = False
        self._rx_free = self._tx_free = 0.0

    def _close_pty(self) -> None:
        if self._pty is not None:
            self._pty.close()

    # -- the serving thread --------------------------------------------------------------------

    def _serve(self) -> None:
        try:
            while not self._stopping.is_set():
                self._run_actions()
                timeout = self._next_timer()
                master = self._pty.master if self._pty is not None else None
                watched = [self._wake_r] + ([master] if master is not None else [])
                ready, _, _ = select.select(watched, [], [], timeout)
                if self._wake_r in ready:
                    try:
                        os.read(self._wake_r, 4096)
                    except BlockingIOError:
                        pass
                now = time.monotonic()
                due = self._restore_at is not None and now >= self._restore_at
                if due and not self.link_up:
                    self._restore_at = None
                    self._open_pty()
                if self._next_garbage is not None and now >= self._next_garbage:
                    self._next_garbage = None
                    if self.link_up:
                        self._send(self._responder.garbage(self.faults))
                if master is not None and master in ready and self.link_up:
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
                if not self.link_up:
                    self._open_pty()
            done.set()

    def _next_timer(self) -> float | None:
        now = time.monotonic()
        rate = self.faults.garbage_rate_hz
        if rate != self._garbage_rate:
            self._garbage_rate = rate
            self._next_garbage = None
        if rate > 0 and self._next_garbage is None:
            self._next_garbage = now + self._responder.garbage_interval(rate)
        timers = [t for t in (self._restore_at, self._next_garbage) if t is not None]
        return max(0.0, min(timers) - now) if timers else None

    def _receive(self) -> None:
        data = self._pty.read() if self._pty is not None else b""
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
                if not self.link_up or self._stopping.is_set():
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
        """Sleep until ``time.monotonic()`` reaches ``when`` (a timed wait may end early)."""
        while (delay := when - time.monotonic()) > 0 and not self._stopping.is_set():
            self._stopping.wait(delay)

    def _handle(self, line: bytes) -> None:
        faults = self.faults
        response = self._responder.respond(line, faults)
        with self._log_changed:
            self._log.append(response.received)
            self._log_changed.notify_all()
        if response.reply is None:
            return
        if response.delay > 0:
            self._stopping.wait(response.delay)
        for part in self._responder.deliver_parts(response.reply, faults):
            self._send(part)

    def _reset_robot(self) -> None:
        self.firmware.reset()
        self._inbox.clear()
        self._discarding = False
        self._send_banner()

    def _send_banner(self) -> None:
        self._send(self._responder.banner())

    def _send(self, data: bytes) -> None:
        """Write to the host; with wire time, byte by byte at the pace of the baud rate.

        Each byte is written when its last bit would have left a real UART (after everything
        sent before), so the host sees a line arrive piecewise, as on a real serial line. A
        byte whose time has already passed (a loaded machine) goes out with the next one.
        """
        byte_time = self.faults.byte_time_s
        if byte_time <= 0:
            if self._pty is not None:
                self._pty.write(data)
            return
        start = max(time.monotonic(), self._tx_free)
        self._tx_free = start + len(data) * byte_time
        sent = 0
        while sent < len(data) and not self._stopping.is_set():
            self._sleep_until(start + (sent + 1) * byte_time)
            due = max(sent + 1, min(len(data), int((time.monotonic() - start) / byte_time)))
            if self._pty is None:
                return
            self._pty.write(data[sent:due])
            sent = due
