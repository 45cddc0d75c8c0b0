"""The lab loop's clocks: real time, or simulated time that jumps to the next deadline at once.

Both read seconds on the run clock, which starts at 0 when the clock is made. A loop asks for
``sleep_until(t)`` and gets ``True`` once ``t`` has come, or ``False`` when its stop event was set
first (Ctrl-C, SIGTERM, an operator's stop).

>>> from flocklab.clock import SimulatedClock
>>> clock = SimulatedClock()
>>> seen = []
>>> clock.listen(seen.append)
>>> clock.sleep_until(0.25), clock.now(), seen
(True, 0.25, [0.25])
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """What the loop needs of a clock: the run-clock time (s) and a sleep until an absolute time."""

    simulated: bool

    def now(self) -> float:
        """Seconds since the clock was made."""
        ...

    def sleep_until(self, t: float, stop: threading.Event | None = None) -> bool:
        """Return once the run clock reads ``t`` (s): ``True``, or ``False`` if ``stop`` was set first."""
        ...


class MonotonicClock:
    """Real time from :func:`time.monotonic`; the sleep is an interruptible wait on the stop event.

    Parameters
    ----------
    start:
        ``time.monotonic()`` value that is 0 on the run clock (default: now).
    """

    simulated = False

    def __init__(self, start: float | None = None) -> None:
        self.start = time.monotonic() if start is None else float(start)

    def now(self) -> float:
        """Seconds since :attr:`start`."""
        return time.monotonic() - self.start

    def to_monotonic(self, t: float) -> float:
        """``time.monotonic()`` value of run-clock time ``t`` (s)."""
        return self.start + t

    def sleep_until(self, t: float, stop: threading.Event | None = None) -> bool:
        """Wait until the run clock reads ``t`` (no busy wait); ``False`` if ``stop`` is set first."""
        event = stop if stop is not None else threading.Event()
        while True:
            left = t - self.now()
            if event.is_set():
                return False
            if left <= 0:
                return True
            event.wait(left)


class SimulatedClock:
    """Simulated time: :meth:`sleep_until` moves the time to the deadline at once.

    Deterministic and as fast as the machine allows. Whatever else lives on this clock (an
    emulated world) is told by the listeners, called with the new time after every move.

    Parameters
    ----------
    start:
        The time it reads at first, s.
    """

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._listeners: list[Callable[[float], None]] = []

    def now(self) -> float:
        """The simulated time, s."""
        return self._t

    def listen(self, listener: Callable[[float], None]) -> None:
        """Call ``listener(t)`` after every move of the time."""
        self._listeners.append(listener)

    def sleep_until(self, t: float, stop: threading.Event | None = None) -> bool:
        """Move the time to ``t`` (never backwards); ``False`` if ``stop`` is already set."""
        if stop is not None and stop.is_set():
            return False
        if t > self._t:
            self._t = float(t)
            for listener in self._listeners:
                listener(self._t)
        return True
