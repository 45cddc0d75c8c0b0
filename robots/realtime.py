"""Real-time scheduling of the threads that keep the loop's period (Linux ``SCHED_FIFO``).

A thread on ``SCHED_FIFO`` runs as soon as it is runnable, ahead of every ordinary process: a
command ticker woken at its deadline, a driver thread handed its command, an emulated robot's
serving thread reading it. These threads sleep almost all the time, so they take little from the
others. It needs the ``CAP_SYS_NICE`` capability (or an ``rtprio`` limit); without it the threads
keep the ordinary policy and the caller is told why.

>>> from robots.realtime import realtime_threads
>>> realtime_threads([], 10) is None
True
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable


def realtime_policy() -> tuple[int, int] | None:
    """The calling thread's scheduling policy and priority now (``None`` where not available)."""
    if not hasattr(os, "sched_getscheduler"):
        return None
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


def restore_policy(policy: tuple[int, int]) -> None:
    """Put the calling thread back on a policy :func:`realtime_policy` returned."""
    os.sched_setscheduler(0, policy[0], os.sched_param(policy[1]))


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
    for thread in threads:
        tid = thread if isinstance(thread, int) else thread.native_id
        if tid is None:
            continue  # not started
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (PermissionError, ProcessLookupError, OSError) as exc:
            return f"real-time scheduling: {type(exc).__name__}: {exc}"
    return None
