"""The controller's side of the guardian's rule: no command that moves a robot once the guardian
has gone, and every write a frozen controller had under way is known to the guardian.

Two facts are shared between the controller and its guardian (:mod:`robots.guardian`):

- **The gate.** The guardian closes its read end of the heartbeat pipe before it lets a frozen
  controller run again (or when it ends for any reason). The write end then polls ``POLLERR``; a
  link checks it (one ``poll`` with no wait, about a microsecond) right before each write of a
  command that could move the robot, and refuses the write when the gate is shut.
- **The board.** One byte per robot in memory shared with the guardian (a ``memfd``), set while a
  write to that robot is under way: from before the gate check until the write returned. A
  controller frozen between its check and its write shows the byte set; the guardian continues it,
  waits until the byte is clear (the write went out) and then stops that robot once more, so the
  robot's last command is the guardian's ``D,0,0`` even then (see ``docs/safety.md``).

The check and the write keep the interpreter lock where libc can be called directly (like the
transport's writes), so a thread that writes every robot's command in turn is not held up.
"""

from __future__ import annotations

import ctypes
import mmap
import os
import select

__all__ = ["WriteGate", "new_board"]


class _PollFd(ctypes.Structure):
    _fields_ = [("fd", ctypes.c_int), ("events", ctypes.c_short), ("revents", ctypes.c_short)]


def _libc_poll() -> ctypes._CFuncPtr | None:
    """libc's ``poll``, called without releasing the interpreter lock (None without a libc)."""
    try:
        call = ctypes.PyDLL(None, use_errno=True).poll
    except (OSError, AttributeError):
        return None
    call.argtypes = (ctypes.POINTER(_PollFd), ctypes.c_ulong, ctypes.c_int)
    call.restype = ctypes.c_int
    return call


_POLL = _libc_poll()
_SHUT = select.POLLERR | select.POLLHUP | select.POLLNVAL


def new_board(robots: int) -> tuple[int, mmap.mmap]:
    """A shared board of one byte per robot, all clear: its file descriptor (for the guardian to
    inherit) and the controller's mapping of it."""
    fd = os.memfd_create("flocklab-guardian-board", 0)
    size = max(1, robots)
    os.ftruncate(fd, size)
    return fd, mmap.mmap(fd, size)


class WriteGate:
    """The gate and the board of one running guardian, as the controller's links use them.

    Parameters
    ----------
    beat_fd:
        The write end of the guardian's heartbeat pipe (the controller's; not closed here).
    board:
        The controller's mapping of the shared board (:func:`new_board`).
    """

    def __init__(self, beat_fd: int, board: mmap.mmap) -> None:
        self._fd = beat_fd
        self._board = board
        self._shut = False
        self._slots = [_PollFd(beat_fd, 0, 0) for _ in range(len(board))]

    def enter(self, slot: int) -> None:
        """Mark robot ``slot``'s write as under way (before :meth:`is_open`)."""
        self._board[slot] = 1

    def leave(self, slot: int) -> None:
        """Mark robot ``slot``'s write as done (after the write returned or was refused)."""
        self._board[slot] = 0

    def is_open(self, slot: int) -> bool:
        """Whether the guardian still reads its heartbeat pipe (False once it has gone)."""
        if self._shut:
            return False
        if _POLL is None:
            poller = select.poll()
            poller.register(self._fd, 0)
            return not any(events & _SHUT for _, events in poller.poll(0))
        entry = self._slots[slot]  # one per robot: each is used under its link's lock
        entry.revents = 0
        if _POLL(ctypes.byref(entry), 1, 0) < 0:
            return False
        return not entry.revents & _SHUT

    def shut(self) -> None:
        """Refuse every later write (the controller closes its end of the pipe next: its number
        may be reused by another file, so the poll alone would not say so any more)."""
        self._shut = True
