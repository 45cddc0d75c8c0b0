"""Stopping robots for sure: on exit, on Ctrl-C, on SIGTERM, on an exception, and by watchdog.

A stop is ``D,0,0`` confirmed by the robot's ``d`` reply. Every stop here is tried until it is
confirmed or a deadline passes (a link that is being reconnected gets the rest of the time), all
robots in parallel so a dead one does not hold up the others, and ends in a :class:`StopReport`
that says which robots confirmed.

- :class:`StopOnExit` is the guarantee for a controlling program: ``with StopOnExit(fleet):``
  stops every robot when the block ends for any reason, normal exit, ``KeyboardInterrupt``
  (Ctrl-C), an unhandled exception, ``sys.exit``, SIGTERM or SIGHUP (turned into
  ``SystemExit(128 + signum)`` so the block unwinds). While the stop runs, further signals are
  held back.
- :class:`Watchdog` is the policy that stops a robot whose commands stop arriving; the fleet runs
  one per robot (:mod:`robots.fleet`).

A process killed with SIGKILL, or frozen, cannot stop its robots (the Khepera II has no watchdog
of its own): the fleet's guardian process does (:mod:`robots.guardian`, ``docs/safety.md``).
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from types import FrameType, TracebackType
from typing import Protocol

from robots.errors import PortError, RobotConfigError, RobotError

__all__ = [
    "Haltable",
    "Stoppable",
    "StopOnExit",
    "StopReport",
    "Watchdog",
    "stop_robots",
    "stop_until",
]


class Stoppable(Protocol):
    """What a stop needs of a robot: its port name and a confirmed ``stop()``."""

    port: str

    def stop(self) -> None: ...


class Haltable(Protocol):
    """A group of robots that stops itself (a :class:`robots.fleet.Fleet`)."""

    def halt(self, timeout: float | None = None) -> StopReport: ...


@dataclass(frozen=True)
class StopReport:
    """Which robots confirmed a stop.

    Attributes
    ----------
    ports:
        Port of each robot, in fleet order.
    confirmed:
        Whether each robot answered ``d`` to ``D,0,0``.
    errors:
        The last error for each unconfirmed robot; empty strings for the confirmed ones.
    """

    ports: tuple[str, ...]
    confirmed: tuple[bool, ...]
    errors: tuple[str, ...]

    @property
    def all_confirmed(self) -> bool:
        """True when every robot confirmed its stop."""
        return all(self.confirmed)

    def unconfirmed(self) -> tuple[str, ...]:
        """One line per robot that did not confirm, naming its port and the reason."""
        return tuple(
            err or f"{port}: stop not confirmed"
            for port, ok, err in zip(self.ports, self.confirmed, self.errors, strict=True)
            if not ok
        )


def stop_until(robot: Stoppable, deadline: float, *, pause: float = 0.02) -> str:
    """Stop one robot, trying again until it confirms or ``time.monotonic()`` passes ``deadline``.

    Returns
    -------
    str
        An empty string when the stop was confirmed, else the last error message.
    """
    error = f"{robot.port}: stop not attempted (no time left)"
    while time.monotonic() < deadline:
        try:
            robot.stop()
            return ""
        except PortError as exc:  # vanished or reconnecting: wait for the back-off, then retry
            error = str(exc)
            time.sleep(max(0.0, min(pause, deadline - time.monotonic())))
        except RobotError as exc:
            error = str(exc)
    return error


def stop_robots(robots: Sequence[Stoppable], timeout: float = 2.0) -> StopReport:
    """Stop every robot in parallel (one thread each) within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    errors = [f"{r.port}: stop did not finish in {timeout:.1f} s" for r in robots]

    def run(i: int) -> None:
        errors[i] = stop_until(robots[i], deadline)

    threads = [
        threading.Thread(target=run, args=(i,), name=f"stop {r.port}", daemon=True)
        for i, r in enumerate(robots)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(max(0.0, deadline - time.monotonic()) + 0.5)
    return StopReport(
        ports=tuple(r.port for r in robots),
        confirmed=tuple(not e for e in errors),
        errors=tuple(errors),
    )


class Watchdog:
    """Fires when no command has been fed for ``timeout`` seconds; time is passed in.

    Disarmed until the first :meth:`feed`; after it fires, call :meth:`disarm` (the robot was
    stopped) or :meth:`feed` again to re-arm it.
    """

    def __init__(self, timeout: float) -> None:
        if not (isinstance(timeout, int | float) and 0 < timeout < 3600):
            raise RobotConfigError(f"watchdog_timeout: must be within 0..3600 s, got {timeout!r}")
        self.timeout = float(timeout)
        self._deadline: float | None = None

    def feed(self, now: float) -> None:
        """A command arrived at ``now`` (seconds, ``time.monotonic()``)."""
        self._deadline = now + self.timeout

    def disarm(self) -> None:
        """Stop watching until the next :meth:`feed`."""
        self._deadline = None

    def due(self, now: float) -> bool:
        """Whether the watchdog is armed and its time ran out at ``now``."""
        return self._deadline is not None and now >= self._deadline

    def remaining(self, now: float) -> float | None:
        """Seconds until it fires (0 when due), or None when disarmed."""
        return None if self._deadline is None else max(0.0, self._deadline - now)


class StopOnExit:
    """Context manager: stop every robot when the block ends, whatever ends it.

    Parameters
    ----------
    target:
        A fleet (anything with ``halt(timeout)``) or a sequence of robots with ``stop()``.
    timeout:
        Seconds the stop may take in all.
    signals:
        Signals turned into ``SystemExit(128 + signum)`` inside the block: SIGTERM, and SIGHUP
        (the operator's terminal or ssh session went away) by default; SIGINT already raises
        ``KeyboardInterrupt``. Installed only from the main thread.
    on_report:
        Called with the :class:`StopReport` once the robots are stopped (the CLI prints the
        unconfirmed ones).

    Attributes
    ----------
    report:
        The :class:`StopReport` after the block ended, else None.
    """

    def __init__(
        self,
        target: Haltable | Sequence[Stoppable],
        *,
        timeout: float = 2.0,
        signals: Iterable[signal.Signals] = (signal.SIGTERM, signal.SIGHUP),
        on_report: Callable[[StopReport], None] | None = None,
    ) -> None:
        self.target = target
        self.timeout = float(timeout)
        self.signals = tuple(signals)
        self.on_report = on_report
        self.report: StopReport | None = None
        self._previous: dict[signal.Signals, object] = {}
        self._held: list[int] = []

    def __enter__(self) -> StopOnExit:
        if threading.current_thread() is threading.main_thread():
            for sig in self.signals:
                self._previous[sig] = signal.signal(sig, self._raise_exit)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        held = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (*self.signals, signal.SIGINT):
                held[sig] = signal.signal(sig, self._hold)
        try:
            self.report = self._stop()
            if self.on_report is not None:
                self.on_report(self.report)
        finally:
            for sig, handler in held.items():
                signal.signal(sig, handler)  # type: ignore[arg-type]
            for sig, handler in self._previous.items():
                signal.signal(sig, handler)  # type: ignore[arg-type]
            self._previous.clear()
        if exc_type is None and self._held:
            raise SystemExit(128 + self._held[0])

    def _stop(self) -> StopReport:
        halt = getattr(self.target, "halt", None)
        if callable(halt):
            return halt(self.timeout)
        return stop_robots(list(self.target), self.timeout)  # type: ignore[arg-type]

    def _raise_exit(self, signum: int, frame: FrameType | None) -> None:
        raise SystemExit(128 + signum)

    def _hold(self, signum: int, frame: FrameType | None) -> None:
        self._held.append(signum)
