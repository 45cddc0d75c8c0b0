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

It then sends a bare terminator (ending any partial line) and ``D,0,0`` to every robot, waits for
the ``d`` replies (retrying), prints one line to stderr, closes the heartbeat pipe and ends.

Never two writers on a live line
--------------------------------
The guardian writes to a port only when the controller cannot: after end of file it is dead; on
silence the guardian freezes it first (SIGSTOP, unless it is already stopped) and waits until the
kernel reports it stopped. A controller the guardian froze itself is continued (SIGCONT) once the
robots are stopped; its next heartbeat then fails (the pipe is closed), and a fleet that lost its
guardian refuses further commands (what it had under way still goes out: see the known window in
``docs/safety.md``). A controller stopped by somebody else stays stopped.

Run as ``python -m robots.guardian``; the options are internal (written by :meth:`Guardian.start`).
"""

from __future__ import annotations

import argparse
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
from robots.errors import RobotConfigError, RobotError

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
        How long one ``D,0,0`` attempt waits for the ``d`` replies, on top of the wire time.
    attempts:
        ``D,0,0`` attempts per robot.
    start_timeout:
        How long :meth:`Guardian.start` waits for the guardian process to be ready.
    """

    heartbeat_period: float = 0.05
    silence: float = 0.25
    reply_timeout: float = 0.1
    attempts: int = 3
    start_timeout: float = 20.0

    def __post_init__(self) -> None:
        for name in ("heartbeat_period", "silence", "reply_timeout", "start_timeout"):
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
    ends it (the robots get ``D,0,0`` once more, harmlessly, and the ports are released).
    """

    def __init__(self, process: subprocess.Popen[bytes], beat_fd: int, config: GuardianConfig):
        self.process = process
        self.config = config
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
        beat_r, beat_w = os.pipe()
        ready_r, ready_w = os.pipe()
        argv = [
            sys.executable, "-m", "robots.guardian",
            "--controller", str(os.getpid()),
            "--heartbeat-fd", str(beat_r),
            "--ready-fd", str(ready_w),
            "--silence", repr(config.silence),
            "--reply-timeout", repr(config.reply_timeout + bits_per_byte * 16 / baudrate),
            "--attempts", str(config.attempts),
            "--terminator", names[terminator],
        ]
        for fd, path in ports:
            argv += ["--port", f"{fd}={path}"]
        root = str(Path(__file__).resolve().parent.parent)
        path_var = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
        try:
            process = subprocess.Popen(
                argv,
                pass_fds=(beat_r, ready_w, *(fd for fd, _ in ports)),
                env=os.environ | {"PYTHONPATH": path_var},
                stdin=subprocess.DEVNULL,
            )
        except OSError as exc:
            for fd in (beat_r, beat_w, ready_r, ready_w):
                os.close(fd)
            raise RobotError(f"guardian: cannot start {sys.executable}: {exc}") from exc
        os.close(beat_r)
        os.close(ready_w)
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
        return cls(process, beat_w, config)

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


class _Port:
    def __init__(self, spec: str) -> None:
        fd, _, self.path = spec.partition("=")
        self.fd = int(fd)
        self.reader = protocol.LineReader()
        self.confirmed = False
        self.error = ""

    def write(self, data: bytes) -> None:
        for attempt in range(2):
            try:
                termios.tcflush(self.fd, termios.TCIFLUSH)
            except (termios.error, OSError):
                pass  # not a terminal (or gone): nothing to flush
            try:
                os.write(self.fd, data)
                return
            except OSError as exc:
                self.error = f"{self.path}: {exc}"
                if attempt == 0:  # the descriptor died (a reconnected port): reopen the path
                    try:
                        self.fd = os.open(self.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
                    except OSError as again:
                        self.error = f"{self.path}: {again}"
                        return

    def read(self) -> None:
        try:
            data = os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self.error = f"{self.path}: {exc}"
            return
        for item in self.reader.feed(data):
            if isinstance(item, protocol.Reply) and item.letter == "d":
                self.confirmed = True


def _stop_all(ports: list[_Port], terminator: bytes, reply_timeout: float, attempts: int) -> None:
    frame = terminator + protocol.encode("D", 0, 0, terminator=terminator)
    for _ in range(attempts):
        waiting = [p for p in ports if not p.confirmed]
        if not waiting:
            return
        for port in waiting:
            port.reader.clear()
            port.write(frame)
        deadline = time.monotonic() + reply_timeout
        while (pending := [p for p in waiting if not p.confirmed]) and (
            left := deadline - time.monotonic()
        ) > 0:
            try:
                ready = select.select([p.fd for p in pending], [], [], left)[0]
            except (OSError, ValueError):
                return
            for port in pending:
                if port.fd in ready:
                    port.read()


def main(argv: Sequence[str] | None = None) -> int:
    """The guardian process: wait for the heartbeat to stop, stop every robot, end."""
    parser = argparse.ArgumentParser(prog="python -m robots.guardian", description=__doc__)
    parser.add_argument("--controller", type=int, required=True)
    parser.add_argument("--heartbeat-fd", type=int, required=True)
    parser.add_argument("--ready-fd", type=int, required=True)
    parser.add_argument("--silence", type=float, required=True)
    parser.add_argument("--reply-timeout", type=float, required=True)
    parser.add_argument("--attempts", type=int, required=True)
    parser.add_argument("--terminator", choices=sorted(_TERMINATORS), required=True)
    parser.add_argument("--port", action="append", default=[])
    args = parser.parse_args(argv)
    # The terminal's signals go to the whole process group: the guardian must outlive them.
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU):
        signal.signal(sig, signal.SIG_IGN)
    ports = [_Port(spec) for spec in args.port]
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
    _stop_all(ports, _TERMINATORS[args.terminator], args.reply_timeout, args.attempts)
    os.close(beat)  # the controller's next heartbeat fails: its fleet refuses more commands
    if froze:
        try:
            os.kill(args.controller, signal.SIGCONT)
        except ProcessLookupError:
            pass
    confirmed = sum(p.confirmed for p in ports)
    if not clean or confirmed < len(ports):
        lines = [
            f"flocklab guardian: controller pid {args.controller} {reason}: D,0,0 confirmed by "
            f"{confirmed} of {len(ports)} robots"
        ]
        lines += [f"  {p.error or p.path + ': no d reply'}" for p in ports if not p.confirmed]
        print("\n".join(lines), file=sys.stderr, flush=True)
    return 0 if confirmed == len(ports) else 1


if __name__ == "__main__":
    sys.exit(main())
