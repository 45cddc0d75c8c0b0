"""The guardian: a small separate process that stops the robots when their controller dies or freezes.

The Khepera II has no watchdog: a robot keeps its last wheel speeds when the host goes silent.
Inside the controlling process, :class:`robots.safety.StopOnExit` and the fleet's per-robot
watchdog cover every ending but two: SIGKILL, and a process that is frozen as a whole (SIGSTOP,
Ctrl-Z, a C call that holds the interpreter). The guardian covers those from outside. It is
started by the controller (:meth:`Guardian.start`, or ``FleetConfig.guardian``), inherits the
robots' open ports as file descriptors and reads a heartbeat pipe; see ``docs/safety.md``.

Heartbeat
---------
The controller writes one byte to the pipe every ``heartbeat_period`` seconds (a thread) and on
every fleet command tick. The guardian acts when

- the pipe reaches end of file: every writer is gone, so the controller exited or was killed
  (the kernel closes the pipe of a killed process at once);
- nothing arrived for ``silence`` seconds: the controller is frozen.

It then sends a bare terminator (ending any partial line) and ``D,0,0`` to every robot and counts
a robot stopped once it has answered ``d`` and then reads its wheel speeds (``E``) as ``0,0``
within ``settle`` (a late ``d`` to the controller's last command cannot pass for a confirmation);
otherwise it sends the stop again. It prints one line to stderr, closes the heartbeat pipe and ends.

Never two writers on a live line
--------------------------------
The guardian writes to a port only when the controller cannot: after end of file it is dead; on
silence the guardian freezes it first (SIGSTOP, unless it is already stopped) and waits until the
kernel reports it stopped. A controller the guardian froze itself is continued (SIGCONT) once the
robots are stopped; its next heartbeat then fails (the pipe is closed), its links refuse every
write that could move a robot, and its fleet refuses further commands. A write the freeze caught
after its check is on the shared board (:mod:`robots.write_gate`): the guardian waits until it
went out and stops that robot again. A controller stopped by somebody else stays stopped.

Run as ``python -m robots.guardian``; the options are internal (written by :meth:`Guardian.start`).
"""

from __future__ import annotations

import argparse
import mmap
import os
import select
import signal
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from robots import protocol
from robots.errors import ProtocolError, RobotConfigError, RobotError
from robots.write_gate import WriteGate, new_board

__all__ = ["Guardian", "GuardianConfig", "main"]

_READY = b"r"
_BEAT = b"."
_BYE = b"q"  # a clean close: the robots were halted, act without a report
_TERMINATORS = {"cr": b"\r", "lf": b"\n", "crlf": b"\r\n"}


@dataclass(frozen=True)
class GuardianConfig:
    """Settings of the guardian; validated on construction (seconds).

    Attributes
    ----------
    heartbeat_period:
        How often the controller's heartbeat thread writes to the pipe.
    silence:
        Heartbeat silence after which the controller counts as frozen (several periods: a loaded
        machine delays a thread by tens of milliseconds).
    reply_timeout:
        How long the guardian waits for each reply (``d``, ``e``), on top of the wire time.
    attempts:
        ``D,0,0`` attempts per robot.
    settle:
        How long after its ``d`` a robot may take to read its wheel speeds (``E``) as ``0,0``
        (it decelerates) before the stop is sent again.
    start_timeout:
        How long :meth:`Guardian.start` waits for the guardian process to be ready.
    """

    heartbeat_period: float = 0.05
    silence: float = 0.25
    reply_timeout: float = 0.1
    attempts: int = 3
    settle: float = 0.5
    start_timeout: float = 20.0

    def __post_init__(self) -> None:
        for name in ("heartbeat_period", "silence", "reply_timeout", "settle", "start_timeout"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 < value < 600):
                raise RobotConfigError(f"guardian.{name}: must be within 0..600 s, got {value!r}")
        if self.silence < 2 * self.heartbeat_period:
            raise RobotConfigError(
                f"guardian.silence: {self.silence} s must be at least two heartbeat periods "
                f"({self.heartbeat_period} s each)"
            )
        if isinstance(self.attempts, bool) or not isinstance(self.attempts, int) or not (
            1 <= self.attempts <= 100
        ):
            raise RobotConfigError(f"guardian.attempts: must be 1..100, got {self.attempts!r}")


class Guardian:
    """The controller's handle on a running guardian process; see the module docstring.

    Use :meth:`start`; :meth:`beat` reports whether the guardian is still there, :meth:`close`
    ends it (the robots get ``D,0,0`` once more, harmlessly, and the ports are released);
    :attr:`gate` is what the robots' links write through (:meth:`robots.link.Link.guard`).
    """

    def __init__(
        self, process: subprocess.Popen[bytes], beat_fd: int, board: mmap.mmap,
        config: GuardianConfig,
    ) -> None:
        self.process = process
        self.config = config
        self.gate = WriteGate(beat_fd, board)
        """Robot ``k`` of the ``ports`` given to :meth:`start` writes through it as slot ``k``."""
        self._fd = beat_fd
        self._ended = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="guardian heartbeat", daemon=True)
        self._thread.start()

    @classmethod
    def start(
        cls,
        ports: Sequence[tuple[int, str]],
        config: GuardianConfig | None = None,
        *,
        terminator: bytes = b"\r",
        baudrate: int = 9600,
        bits_per_byte: int = 11,
    ) -> Guardian:
        """Start a guardian for ``ports``: ``(file descriptor, path)`` of each robot's open port.

        The guardian inherits the descriptors; the path is its fallback when a descriptor no
        longer works (the port was reconnected). ``terminator``, ``baudrate`` and
        ``bits_per_byte`` are the link's, for the stop command and its wire time.

        Raises
        ------
        RobotError
            The guardian process did not start (its own error is on stderr).
        """
        config = config if config is not None else GuardianConfig()
        names = {v: k for k, v in _TERMINATORS.items()}
        if terminator not in names:
            raise RobotConfigError(f"guardian: terminator {terminator!r} must be CR, LF or CR LF")
        board_fd, board = new_board(len(ports))
        beat_r, beat_w = os.pipe()
        ready_r, ready_w = os.pipe()
        argv = [
            sys.executable, "-m", "robots.guardian",
            "--controller", str(os.getpid()),
            "--heartbeat-fd", str(beat_r),
            "--ready-fd", str(ready_w),
            "--board-fd", str(board_fd),
            "--silence", repr(config.silence),
            "--reply-timeout", repr(config.reply_timeout + bits_per_byte * 16 / baudrate),
            "--attempts", str(config.attempts),
            "--settle", repr(config.settle),
            "--terminator", names[terminator],
        ]
        for fd, path in ports:
            argv += ["--port", f"{fd}={path}"]
        root = str(Path(__file__).resolve().parent.parent)
        path_var = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
        try:
            process = subprocess.Popen(
                argv,
                pass_fds=(beat_r, ready_w, board_fd, *(fd for fd, _ in ports)),
                env=os.environ | {"PYTHONPATH": path_var},
                stdin=subprocess.DEVNULL,
            )
        except OSError as exc:
            for fd in (beat_r, beat_w, ready_r, ready_w, board_fd):
                os.close(fd)
            raise RobotError(f"guardian: cannot start {sys.executable}: {exc}") from exc
        os.close(beat_r)
        os.close(ready_w)
        os.close(board_fd)  # the mapping stays
        try:
            ready = select.select([ready_r], [], [], config.start_timeout)[0]
            answer = os.read(ready_r, 1) if ready else b""
        finally:
            os.close(ready_r)
        if answer != _READY:
            process.kill()
            process.wait()
            os.close(beat_w)
            raise RobotError(
                f"guardian: the process did not get ready within {config.start_timeout:g} s"
            )
        os.set_blocking(beat_w, False)
        return cls(process, beat_w, board, config)

    @property
    def pid(self) -> int:
        """The guardian's process id."""
        return self.process.pid

    @property
    def alive(self) -> bool:
        """False once the guardian has ended (it acted, or it was closed)."""
        return not self._ended and self.process.poll() is None

    def beat(self) -> bool:
        """Tell the guardian the controller is alive; False when the guardian has ended."""
        return self._write(_BEAT)

    def close(self, timeout: float = 5.0) -> None:
        """End the guardian: it stops the robots once more and exits, releasing the ports."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self._fd >= 0:
            self._write(_BYE)
            self.gate.shut()
            os.close(self._fd)
            self._fd = -1
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._ended = True

    def _write(self, byte: bytes) -> bool:
        if self._ended or self._fd < 0:
            return False
        try:
            os.write(self._fd, byte)
        except BlockingIOError:
            pass  # the pipe is full: the guardian is behind, not gone
        except (BrokenPipeError, OSError):
            self._ended = True
            return False
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.config.heartbeat_period):
            if not self.beat():
                return


# -- the guardian process -------------------------------------------------------------------------


def _state(pid: int) -> str | None:
    """The process's state letter from ``/proc`` (``T`` stopped), None when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rpartition(")")[2].split()[0]


def _freeze(pid: int) -> bool:
    """Make sure the controller cannot write any more: True if the guardian stopped it itself."""
    state = _state(pid)
    if state is None or state in "TtZX":
        return False
    try:
        os.kill(pid, signal.SIGSTOP)
    except ProcessLookupError:
        return False
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline and _state(pid) not in (None, "T", "t", "Z", "X"):
        time.sleep(0.001)
    return True


_PAUSE = 0.01  # seconds between two E readings of a robot that is still decelerating


class _Port:
    """One robot's port in the guardian process, and where its stop stands."""

    def __init__(self, spec: str) -> None:
        fd, _, self.path = spec.partition("=")
        self.fd = int(fd)
        self.reader = protocol.LineReader()
        self.confirmed = False
        self.error = ""  # the port failed
        self.why = ""  # the latest reason the stop is not confirmed yet
        self.tries = 0  # D,0,0 written
        self.expect = ""  # the reply awaited ("d" or "e"); "" when done (confirmed or given up)
        self.due = 0.0  # when that reply is late, or (``later``) when to write the next E
        self.later = False
        self.settle_until = 0.0

    def write(self, data: bytes) -> bool:
        """Flush the input, write ``data``; False (and ``error`` set) when the port is dead."""
        for attempt in range(2):
            try:
                termios.tcflush(self.fd, termios.TCIFLUSH)
            except (termios.error, OSError):
                pass  # not a terminal (or gone): nothing to flush
            try:
                self._write_whole(data)
                self.reader.clear()
                return True
            except OSError as exc:
                self.error = f"{self.path}: {exc}"
                if attempt == 0:  # the descriptor died (a reconnected port): reopen the path
                    try:
                        self.fd = os.open(self.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
                    except OSError as again:
                        self.error = f"{self.path}: {again}"
                        return False
        return False

    def _write_whole(self, data: bytes) -> None:
        # The descriptor is non-blocking (the controller's open file): a write finds the tty busy
        # while another writer's line is going in, or its buffer full (a stuck line).
        deadline = time.monotonic() + 0.5
        while data:
            try:
                data = data[os.write(self.fd, data):]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise
                select.select([], [self.fd], [], 0.01)

    def read(self) -> list[protocol.Reply]:
        try:
            data = os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            self.error = f"{self.path}: {exc}"
            return []
        return [item for item in self.reader.feed(data) if isinstance(item, protocol.Reply)]


class _Stopper:
    """Stop robots for sure: ``D,0,0``, its ``d``, then ``E`` until it reads ``0,0``.

    The ``d`` alone is ambiguous: the reply to the controller's last command may arrive after the
    input was flushed. The speeds read back after it are not: a robot whose stop was lost keeps
    its speed, and is sent the stop again.
    """

    def __init__(self, terminator: bytes, reply_timeout: float, attempts: int, settle: float):
        self.stop = terminator + protocol.encode("D", 0, 0, terminator=terminator)
        self.read = protocol.encode("E", terminator=terminator)
        self.reply_timeout = reply_timeout
        self.attempts = attempts
        self.settle = settle

    def __call__(self, ports: Sequence[_Port]) -> None:
        now = time.monotonic()
        for port in ports:
            port.confirmed, port.tries, port.why = False, 0, ""
            self._send_stop(port, now)
        while waiting := [p for p in ports if p.expect]:
            listening = [p for p in waiting if not p.later]
            left = max(0.0, min(p.due for p in waiting) - time.monotonic())
            try:
                ready = select.select([p.fd for p in listening], [], [], left)[0]
            except (OSError, ValueError):
                return
            now = time.monotonic()
            for port in listening:
                if port.fd in ready:
                    self._answer(port, port.read(), now)
            for port in waiting:
                if port.expect and port.due <= now:
                    self._late(port, now)

    def _send_stop(self, port: _Port, now: float) -> None:
        port.expect, port.later = "", False
        if port.tries >= self.attempts:
            return  # given up: port.why says why
        port.tries += 1
        if port.write(self.stop):
            port.expect, port.due = "d", now + self.reply_timeout

    def _send_read(self, port: _Port, now: float) -> None:
        port.expect, port.later = "", False
        if port.write(self.read):
            port.expect, port.due = "e", now + self.reply_timeout

    def _answer(self, port: _Port, replies: list[protocol.Reply], now: float) -> None:
        for reply in replies:
            if port.expect == "d" and reply.letter == "d":
                port.settle_until = now + self.settle
                self._send_read(port, now)
                return  # anything else read with it came before the E
            if port.expect == "e" and reply.letter == "e":
                try:
                    left, right = protocol.speeds(reply)
                except ProtocolError:
                    continue
                if (left, right) == (0, 0):
                    port.confirmed, port.expect = True, ""
                    return
                port.why = f"still reads e,{left},{right} after its d"
                if now < port.settle_until:  # decelerating (or its stop was lost): look again
                    port.later, port.due = True, now + _PAUSE
                else:
                    self._send_stop(port, now)
                return

    def _late(self, port: _Port, now: float) -> None:
        if port.later:
            self._send_read(port, now)
        elif port.expect == "e" and now < port.settle_until:
            self._send_read(port, now)
        else:
            port.why = f"no {port.expect} reply"
            self._send_stop(port, now)


def _wait_written(board: mmap.mmap, slots: Sequence[int], pid: int) -> None:
    """Wait until the controller's writes under way on ``slots`` went out (or it is gone)."""
    while any(board[k] for k in slots) and _state(pid) not in (None, "Z", "X"):
        time.sleep(0.001)


def main(argv: Sequence[str] | None = None) -> int:
    """The guardian process: wait for the heartbeat to stop, stop every robot, end."""
    parser = argparse.ArgumentParser(prog="python -m robots.guardian", description=__doc__)
    parser.add_argument("--controller", type=int, required=True)
    parser.add_argument("--heartbeat-fd", type=int, required=True)
    parser.add_argument("--ready-fd", type=int, required=True)
    parser.add_argument("--board-fd", type=int, required=True)
    parser.add_argument("--silence", type=float, required=True)
    parser.add_argument("--reply-timeout", type=float, required=True)
    parser.add_argument("--attempts", type=int, required=True)
    parser.add_argument("--settle", type=float, required=True)
    parser.add_argument("--terminator", choices=sorted(_TERMINATORS), required=True)
    parser.add_argument("--port", action="append", default=[])
    args = parser.parse_args(argv)
    # The terminal's signals go to the whole process group: the guardian must outlive them.
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU):
        signal.signal(sig, signal.SIG_IGN)
    ports = [_Port(spec) for spec in args.port]
    board = mmap.mmap(args.board_fd, 0, prot=mmap.PROT_READ)
    os.close(args.board_fd)
    stop = _Stopper(
        _TERMINATORS[args.terminator], args.reply_timeout, args.attempts, args.settle
    )
    beat = args.heartbeat_fd
    os.write(args.ready_fd, _READY)
    os.close(args.ready_fd)
    last = time.monotonic()
    clean = False
    while True:
        left = last + args.silence - time.monotonic()
        if left <= 0:
            reason = f"fell silent for {args.silence * 1000:.0f} ms (frozen)"
            break
        if select.select([beat], [], [], left)[0]:
            data = os.read(beat, 4096)
            if not data:
                reason = "exited or was killed"
                break
            clean = clean or _BYE in data
            last = time.monotonic()
    froze = _freeze(args.controller) if "frozen" in reason else False
    stop(ports)
    # The controller's links refuse any moving write from now on (the gate); a write the freeze
    # caught after its check is on the board, read while the controller cannot run.
    os.close(beat)
    under_way = [k for k in range(len(ports)) if board[k]]
    if froze:
        try:
            os.kill(args.controller, signal.SIGCONT)
        except ProcessLookupError:
            pass
    if under_way:
        _wait_written(board, under_way, args.controller)
        stop([ports[k] for k in under_way])
    confirmed = sum(p.confirmed for p in ports)
    if not clean or confirmed < len(ports):
        again = f"; stopped again after a write under way: {len(under_way)}" if under_way else ""
        lines = [
            f"flocklab guardian: controller pid {args.controller} {reason}: D,0,0 confirmed by "
            f"{confirmed} of {len(ports)} robots{again}"
        ]
        lines += [f"  {p.error or p.path + ': ' + p.why}" for p in ports if not p.confirmed]
        print("\n".join(lines), file=sys.stderr, flush=True)
    return 0 if confirmed == len(ports) else 1


if __name__ == "__main__":
    sys.exit(main())
