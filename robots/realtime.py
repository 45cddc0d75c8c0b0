"""Real-time scheduling of the threads that keep the loop's period (Linux ``SCHED_FIFO``).

A thread on ``SCHED_FIFO`` runs as soon as it is runnable, ahead of every ordinary process: a
command ticker woken at its deadline, a driver thread handed its command, an emulated robot's
serving thread reading it. These threads sleep almost all the time, so they take little from the
others. It needs the ``CAP_SYS_NICE`` capability (or an ``rtprio`` limit); without it the threads
keep the ordinary policy and the caller is told why.

A woken ``SCHED_FIFO`` thread takes the processor it last ran on, even from an ordinary thread
that is computing there while another processor idles. Many such threads that wake together (a
fleet of emulated robots answering one command tick) are best kept on one processor
(:func:`share_one_processor`): their burst then leaves the others to the computing threads.

A thread that computes for milliseconds at a time (a vision tick, a renderer) must not be on
``SCHED_FIFO``: while it runs it keeps ordinary threads off its processor, the kernel's own
workers among them, and those move the bytes written to a pseudo-terminal (or a USB serial
adapter) to its reader. Such a thread gets a lower nice value instead (:func:`nice_threads`): the
ordinary scheduler then prefers it to busy processes, and still runs the kernel's workers.

>>> from robots.realtime import realtime_threads
>>> realtime_threads([], 10) is None
True
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable


def _each(threads: Iterable[threading.Thread | int], apply: Callable[[int], object], what: str) -> str | None:
    """``apply`` to each thread's native id (threads not started are skipped); ``None``, or why
    the first that failed did (``what``: the setting, for the message; the rest are not tried)."""
    for thread in threads:
        tid = thread if isinstance(thread, int) else thread.native_id
        if tid is None:
            continue  # not started
        try:
            apply(tid)
        except OSError as exc:  # PermissionError, ProcessLookupError among them
            return f"{what}: {type(exc).__name__}: {exc}"
    return None


def realtime_threads(threads: Iterable[threading.Thread | int], priority: int) -> str | None:
    """Put each thread (a started :class:`threading.Thread`, or a native thread id; 0 is the
    calling thread) on ``SCHED_FIFO`` at ``priority`` (1..99).

    Returns
    -------
    ``None`` when every thread got it, else why not (the first failure; the rest are not tried).
    """
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling: not available on this system"
    if not 1 <= priority <= 99:
        return f"real-time scheduling: priority {priority} not in 1..99"
    return _each(threads, lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority)),
                 "real-time scheduling")


def thread_nice() -> int:
    """The calling thread's nice value now."""
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def nice_threads(threads: Iterable[threading.Thread | int], nice: int) -> str | None:
    """Set each thread's nice value (-20..19; a started :class:`threading.Thread`, or a native
    thread id; 0 is the calling thread). Below the current value it needs ``CAP_SYS_NICE``.

    Returns
    -------
    ``None`` when every thread got it, else why not (the first failure; the rest are not tried).
    """
    if not -20 <= nice <= 19:
        return f"nice value {nice} not in -20..19"
    return _each(threads, lambda tid: os.setpriority(os.PRIO_PROCESS, tid or threading.get_native_id(), nice),
                 f"nice {nice}")


def share_one_processor(threads: Iterable[threading.Thread | int]) -> str | None:
    """Run every thread (a started :class:`threading.Thread`, or a native thread id; 0 is the
    calling thread) on one processor: the last that the calling process may use. Nothing changes
    where it may use only one.

    Returns
    -------
    ``None`` when every thread was placed (or there was one processor), else why not.
    """
    if not hasattr(os, "sched_setaffinity"):
        return "processor affinity: not available on this system"
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        return None
    return _each(threads, lambda tid: os.sched_setaffinity(tid, {allowed[-1]}), "processor affinity")
