"""A raw pseudo-terminal behind a stable symbolic link: the serial device an emulated robot serves.

A pty's slave (``/dev/pts/N``) changes whenever a new one is opened, so :class:`PtyLink` publishes
a symbolic link (e.g. ``/tmp/flocklab-emu-x/khepera00``) that points at the current slave and is
re-pointed atomically, as ``/dev/rfcommN`` stays put while a Bluetooth link comes and goes.
Closing removes the link, so a host reopening it gets ``FileNotFoundError`` until it is back.

Ownership
---------
An emulator killed with SIGKILL leaves its link behind, pointing at a pty number that another
program may own later. So every link has an owner record beside it, ``.<name>.owner``, holding
the owner's process id and start time. :meth:`PtyLink.claim` takes over a link whose owner is
gone (a stale link, replaced), refuses one whose owner still runs, and never replaces a file or
link without an owner record (not ours): each refusal is an :class:`EmulatorError` naming the
path.
"""

from __future__ import annotations

import errno
import os
import tty
from pathlib import Path

from robots.errors import EmulatorError

__all__ = ["PtyLink"]

_HELD: set[Path] = set()  # owner records claimed by the links of this process


class PtyLink:
    """One pseudo-terminal at a time behind the symbolic link ``link``.

    The slave is raw (no echo, no CR/LF translation: a plain 8-bit line); the master, which the
    emulator reads and writes, is non-blocking. The emulator keeps the slave open too, so the
    master never reads ``EIO`` while the link is up.
    """

    def __init__(self, link: Path) -> None:
        self.link = link
        self.owner = link.with_name(f".{link.name}.owner")
        """The owner record beside the link: ``<pid> <start time>`` of the emulator process."""
        self._claimed = False
        self.master: int | None = None
        self._slave: int | None = None
        self.device: str | None = None
        """The current slave (``/dev/pts/N``), None while closed."""

    @property
    def is_open(self) -> bool:
        """True while a pseudo-terminal is open."""
        return self.master is not None

    def claim(self) -> None:
        """Make the link's name ours: replace a stale link, refuse a live or foreign one.

        Raises
        ------
        EmulatorError
            The link belongs to a running emulator, or something that is not an emulator's link
            (no owner record) is at its path.
        """
        if self._claimed:
            return
        record = _read_owner(self.owner)
        if os.path.lexists(self.link) and record is None:
            raise EmulatorError(
                f"{self.link}: exists and is not an emulator's link (no owner record "
                f"{self.owner.name}); remove it or choose another link directory"
            )
        mine = record == _me()
        if record is not None and (self.owner in _HELD if mine else _alive(*record)):
            raise EmulatorError(f"{self.link}: held by a running emulator (pid {record[0]})")
        temporary = self.owner.with_name(f"{self.owner.name}.new")
        temporary.write_text("{} {}\n".format(*_me()))
        os.replace(temporary, self.owner)
        _HELD.add(self.owner)
        self._claimed = True

    def release(self) -> None:
        """Close, and give the link's name up (remove the owner record)."""
        self.close()
        if self._claimed:
            _HELD.discard(self.owner)
            if _read_owner(self.owner) == _me():
                self.owner.unlink(missing_ok=True)
        self._claimed = False

    def open(self) -> None:
        """Open a new pseudo-terminal and point the link at its slave (claiming it first)."""
        self.claim()
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self._slave = master, slave
        self.device = os.ttyname(slave)
        temporary = self.link.with_name(f".{self.link.name}.new")
        temporary.unlink(missing_ok=True)
        os.symlink(self.device, temporary)
        os.replace(temporary, self.link)

    def close(self) -> None:
        """Remove the link and close the pseudo-terminal (the host's I/O fails with ``EIO``)."""
        self.link.unlink(missing_ok=True)
        for fd in (self.master, self._slave):
            if fd is not None:
                os.close(fd)
        self.master = self._slave = None
        self.device = None

    def read(self) -> bytes:
        """The bytes the host wrote that are waiting now (empty when none, or while closed)."""
        if self.master is None:
            return b""
        try:
            return os.read(self.master, 4096)
        except BlockingIOError:
            return b""
        except OSError as error:
            if error.errno == errno.EIO:  # cannot happen while we hold the slave; be safe
                return b""
            raise

    def write(self, data: bytes) -> None:
        """Write to the host; bytes are lost when it does not read (as on a UART) or when closed."""
        if self.master is None:
            return
        try:
            os.write(self.master, data)
        except BlockingIOError:
            pass  # the host does not read and its buffer is full
        except OSError as error:
            if error.errno != errno.EIO:
                raise


def _start_time(pid: int) -> int | None:
    """The process's start time (clock ticks since boot, from ``/proc``), None when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rpartition(")")[2].split()
    return int(fields[19]) if len(fields) > 19 and fields[0] not in ("Z", "X") else None


def _me() -> tuple[int, int]:
    return os.getpid(), _start_time(os.getpid()) or 0


def _alive(pid: int, start: int) -> bool:
    """Whether the process that wrote an owner record still runs (not a reused pid)."""
    now = _start_time(pid)
    return now is not None and (start == 0 or now == start)


def _read_owner(path: Path) -> tuple[int, int] | None:
    try:
        pid, start = path.read_text().split()
        return int(pid), int(start)
    except (OSError, ValueError):
        return None
