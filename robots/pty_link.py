"""A raw pseudo-terminal behind a stable symbolic link: the serial device an emulated robot serves.

A pty's slave (``/dev/pts/N``) changes whenever a new one is opened, so :class:`PtyLink` publishes
a symbolic link (e.g. ``/tmp/flocklab-emu-x/khepera00``) that points at the current slave and is
re-pointed atomically, as ``/dev/rfcommN`` stays put while a Bluetooth link comes and goes.
Closing removes the link, so a host reopening it gets ``FileNotFoundError`` until it is back.
"""

from __future__ import annotations

import errno
import os
import tty
from pathlib import Path

__all__ = ["PtyLink"]


class PtyLink:
    """One pseudo-terminal at a time behind the symbolic link ``link``.

    The slave is raw (no echo, no CR/LF translation: a plain 8-bit line); the master, which the
    emulator reads and writes, is non-blocking. The emulator keeps the slave open too, so the
    master never reads ``EIO`` while the link is up.
    """

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master: int | None = None
        self._slave: int | None = None
        self.device: str | None = None
        """The current slave (``/dev/pts/N``), None while closed."""

    @property
    def is_open(self) -> bool:
        """True while a pseudo-terminal is open."""
        return self.master is not None

    def open(self) -> None:
        """Open a new pseudo-terminal and point the link at its slave."""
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
