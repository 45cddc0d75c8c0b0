"""The byte transport under the Khepera driver: one pyserial port, opened by device path or URL.

This is the only module of :mod:`robots` that touches pyserial. It opens a port with
:func:`serial.serial_for_url`, so a device path (``/dev/ttyUSB0``, ``/dev/rfcomm0``, a pty
``/dev/pts/7``) and every pyserial URL (``spy://``, ``socket://``, ``rfc2217://``, ``loop://``) work
the same way. Every failure of the operating system or of pyserial (``OSError``,
``serial.SerialException``, ``termios.error``, an unknown URL scheme) leaves this module as a
:class:`robots.errors.PortError` that names the port, and the port is closed behind it: the
caller reopens a new :class:`Transport` to reconnect.

A port that is a non-blocking file descriptor (a device path: a tty, a pty, ``/dev/rfcommN``) is
read and written on that descriptor directly: one ``select`` and one ``read`` per arrival, one
``write`` per command. pyserial's own calls cost several system calls and a page of Python each
(its read changes the port's configuration whenever its timeout changes), and every system call
that releases the interpreter lock lets another thread take it: the caller then waits up to the
interpreter's switch interval to get it back. So the write, which on a non-blocking descriptor
only copies a few bytes into the kernel's buffer (microseconds), keeps the lock (libc's ``write``
through :class:`ctypes.PyDLL`): a thread that writes every robot's command in turn is not held up
once per robot. The bytes on the wire are the same; pyserial keeps opening, configuring, flushing
and closing the port, and serves every URL.
"""

from __future__ import annotations

import ctypes
import errno
import os
import select
import termios
import time
from dataclasses import dataclass

import serial

from robots.errors import PortError, RobotConfigError

_PARITIES = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD}
_BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)
_TERMINATORS = (b"\r", b"\n", b"\r\n")
_OS_FAULTS = (OSError, serial.SerialException, termios.error)
_TIMEOUT_SLACK = 0.001  # seconds a read may overrun its deadline


def _lock_holding(name: str) -> ctypes._CFuncPtr | None:
    """libc's ``read`` or ``write(fd, buf, n)``, called without releasing the interpreter lock
    (None where there is no C library to call)."""
    try:
        call = getattr(ctypes.PyDLL(None, use_errno=True), name)
    except (OSError, AttributeError):
        return None
    call.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t)
    call.restype = ctypes.c_ssize_t
    return call


_WRITE, _READ = _lock_holding("write"), _lock_holding("read")


def _drain_fd(fd: int) -> None:
    """Read and drop every byte waiting on a non-blocking descriptor, keeping the interpreter lock.

    Raises ``OSError`` on a fault, as :func:`os.read`."""
    if _READ is None:
        try:
            while os.read(fd, 4096):
                pass
        except BlockingIOError:
            pass
        return
    buf = ctypes.create_string_buffer(4096)
    while (got := _READ(fd, buf, 4096)) > 0:
        pass
    if got < 0:
        code = ctypes.get_errno()
        if code not in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
            raise OSError(code, os.strerror(code))


def _write_fd(fd: int, data: bytes) -> int:
    """Write to a non-blocking descriptor, keeping the interpreter lock; bytes written.

    Raises ``BlockingIOError`` when nothing fits and ``OSError`` on a fault, as :func:`os.write`."""
    if _WRITE is None:
        return os.write(fd, data)
    done = _WRITE(fd, data, len(data))
    if done < 0:
        code = ctypes.get_errno()
        if code == errno.EINTR:
            return 0
        raise OSError(code, os.strerror(code))
    return int(done)


@dataclass(frozen=True)
class SerialSettings:
    """Framing of one serial link; K-Team's FAQ gives 9600 8N2, no flow control, CR.

    Attributes
    ----------
    baudrate:
        Bits per second, one of 1200 ... 230400 (the Khepera II speaks 9600 to 115200,
        chosen on the robot by its running mode).
    bytesize:
        Data bits, 7 or 8.
    parity:
        ``"N"``, ``"E"`` or ``"O"``.
    stopbits:
        1 or 2 (8N2 by default; drivers using 8N1 also worked).
    terminator:
        Bytes that end a command sent to the robot: CR (default), LF or CR LF.
    exclusive:
        Lock the port (``flock``) so a second program cannot open it at the same time; a port
        that is already locked is reported as busy.
    write_timeout:
        Seconds a write may block before the port is reported as stuck.
    """

    baudrate: int = 9600
    bytesize: int = 8
    parity: str = "N"
    stopbits: int = 2
    terminator: bytes = b"\r"
    exclusive: bool = True
    write_timeout: float = 0.5

    def __post_init__(self) -> None:
        if self.baudrate not in _BAUDS:
            raise RobotConfigError(f"serial.baudrate: {self.baudrate} is not one of {_BAUDS}")
        if self.bytesize not in (7, 8):
            raise RobotConfigError(f"serial.bytesize: {self.bytesize} must be 7 or 8")
        if self.parity not in _PARITIES:
            raise RobotConfigError(f"serial.parity: {self.parity!r} must be one of N, E, O")
        if self.stopbits not in (1, 2):
            raise RobotConfigError(f"serial.stopbits: {self.stopbits} must be 1 or 2")
        if self.terminator not in _TERMINATORS:
            raise RobotConfigError(
                f"serial.terminator: {self.terminator!r} must be CR, LF or CR LF"
            )
        if not self.write_timeout > 0:
            raise RobotConfigError(f"serial.write_timeout: {self.write_timeout} s must be positive")

    @property
    def bits_per_byte(self) -> int:
        """Bits on the wire per byte: start bit, data bits, parity bit, stop bits."""
        return 1 + self.bytesize + (self.parity != "N") + self.stopbits


class Transport:
    """One open serial port: write bytes, read what arrives before a deadline.

    Parameters
    ----------
    port:
        A device path or a pyserial URL.
    settings:
        Framing and baud rate.

    Raises
    ------
    PortError
        The port does not exist, is busy (locked by another program), cannot be configured, or
        the URL scheme is unknown. The message names the port and says which.
    """

    def __init__(self, port: str, settings: SerialSettings | None = None) -> None:
        self.port = port
        self.settings = settings if settings is not None else SerialSettings()
        s = self.settings
        try:
            self._serial: serial.SerialBase | None = serial.serial_for_url(
                port,
                baudrate=s.baudrate,
                bytesize=s.bytesize,
                parity=_PARITIES[s.parity],
                stopbits=s.stopbits,
                timeout=0.0,
                write_timeout=s.write_timeout,
                exclusive=s.exclusive,
            )
        except ValueError as exc:  # unknown URL scheme or a setting the port refuses
            raise PortError(f"cannot open: {exc}", port=port) from exc
        except _OS_FAULTS as exc:
            raise PortError(_open_failure(exc), port=port) from exc
        self._timeout = 0.0
        self._fd = self._direct_fd()

    def _direct_fd(self) -> int | None:
        """The port's descriptor when it is non-blocking (read and written directly), else None."""
        try:
            fd = self._serial.fileno() if self._serial is not None else None
            return fd if isinstance(fd, int) and fd >= 0 and not os.get_blocking(fd) else None
        except (AttributeError, *_OS_FAULTS):
            return None

    @property
    def is_open(self) -> bool:
        """Whether the port is still usable (it closes itself on the first fault)."""
        return self._serial is not None

    def write(self, data: bytes) -> None:
        """Send ``data`` whole; raises :class:`PortError` if the port vanished or is stuck."""
        ser = self._require()
        fd = self._fd
        if fd is not None:
            try:
                done = _write_fd(fd, data)
            except BlockingIOError:
                done = 0  # the output buffer is full: pyserial waits for room, up to write_timeout
            except OSError as exc:
                raise self._fault("write failed", exc) from exc
            if done == len(data):
                return
            data = data[done:]
        try:
            sent = ser.write(data)
        except _OS_FAULTS as exc:
            raise self._fault("write failed", exc) from exc
        if sent is not None and sent != len(data):
            raise self._fault(f"write sent {sent} of {len(data)} bytes", None)

    def read_until(self, deadline: float) -> bytes:
        """Bytes that arrive before ``deadline`` (``time.monotonic()`` seconds).

        Returns as soon as at least one byte is there (everything already buffered comes with
        it); returns ``b""`` when the deadline passed with nothing.
        """
        ser = self._require()
        fd = self._fd
        if fd is not None:
            return self._read_fd(fd, deadline)
        remaining = max(0.0, deadline - time.monotonic())
        try:
            # pyserial reconfigures the port (termios, flock) on every change of its timeout:
            # change it only when it is off by more than a millisecond
            if abs(remaining - self._timeout) > _TIMEOUT_SLACK:
                ser.timeout = remaining
                self._timeout = remaining
            first = ser.read(1)
            if not first:
                return b""
            waiting = ser.in_waiting
            return first + ser.read(waiting) if waiting else first
        except _OS_FAULTS as exc:
            raise self._fault("read failed", exc) from exc

    def _read_fd(self, fd: int, deadline: float) -> bytes:
        while True:
            try:
                ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
                if not ready:
                    return b""
                data = os.read(fd, 4096)
            except BlockingIOError:
                continue  # readiness without data (another reader took it): wait on
            except OSError as exc:
                raise self._fault("read failed", exc) from exc
            if not data:  # ready but empty: the device is gone (pyserial says the same)
                raise self._fault("read failed: the device reports data but returns none", None)
            return data

    def fileno(self) -> int | None:
        """The open port's file descriptor, or None (a URL without one, or closed)."""
        if self._serial is None:
            return None
        try:
            fd = self._serial.fileno()
        except (AttributeError, *_OS_FAULTS):
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None

    def discard_input(self) -> None:
        """Throw away every byte received and not yet read.

        On a descriptor read directly, the waiting bytes are read and dropped, keeping the
        interpreter lock (one ``read`` that finds nothing, usually): ``tcflush`` hands the lock
        over and waits to get it back, once per robot and command."""
        ser = self._require()
        fd = self._fd
        try:
            if fd is None:
                ser.reset_input_buffer()
            else:
                _drain_fd(fd)
        except _OS_FAULTS as exc:
            raise self._fault("flush failed", exc) from exc

    def close(self) -> None:
        """Close the port; closing twice is harmless."""
        ser, self._serial = self._serial, None
        self._fd = None
        if ser is not None:
            try:
                ser.close()
            except _OS_FAULTS:
                pass  # the device is already gone; nothing is left to release

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _require(self) -> serial.SerialBase:
        if self._serial is None:
            raise PortError("closed after an earlier fault", port=self.port)
        return self._serial

    def _fault(self, what: str, exc: BaseException | None) -> PortError:
        self.close()
        detail = f": {exc}" if exc is not None else ""
        return PortError(f"{what}{detail} (link lost?)", port=self.port)


def _open_failure(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if code is None and exc.args and isinstance(exc.args[0], int):
        code = exc.args[0]
    if code in (errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in str(exc):
        return f"busy (another program has it open)"
    if code == errno.ENOENT:
        return f"no such device"
    if code in (errno.EACCES, errno.EPERM):
        return f"permission denied (is the user in the dialout group?)"
    return f"cannot open: {exc}"
