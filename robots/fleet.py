"""Many Khepera II robots, one port each, commanded together every control period.

One thread per robot. pyserial is a blocking API, and a robot whose link is slow (9600 baud, a
Bluetooth hiccup), silent (every attempt runs into its timeout) or gone (reconnect back-off) must
block nobody but itself; a thread per port gives exactly that with the tested, synchronous
:class:`robots.khepera.Khepera`, while the blocking reads release the GIL. An asyncio loop would
need pyserial's file descriptors in non-blocking mode (which pyserial URLs such as ``spy://`` do
not all offer) or still run each exchange in a thread. At tens of robots the threads cost
nothing worth measuring (``bench/robots.py``).

Each robot thread holds a mailbox of one command: :meth:`Fleet.send` overwrites it, so a robot
that fell behind skips to the newest command instead of working through a backlog. With
``FleetConfig.write_ahead`` (the default) :meth:`Fleet.send` first writes each command's first
attempt itself, one write per robot whose link is idle (:meth:`robots.link.Link.write_ahead`),
and only then wakes the robots' threads: the commands leave together at the caller's deadline,
not when each of the robot threads gets the processor and the interpreter lock (at 30 robots
that spread them over tens of milliseconds); the robot's thread then only waits for the reply
and retries when there is none. A robot whose commands stop arriving for ``watchdog_timeout``
seconds is stopped by its own thread.

:meth:`Fleet.send` quantises with :meth:`robots.model.KheperaModel.wheel_commands`, the simulator's
algorithm, and holds each robot's carried rounding error from tick to tick. A robot's carry is
cleared when its chain of delivered commands broke: a command that failed (timeout, lost link,
reconnect), a watchdog stop, or wheel speeds sent directly with :meth:`Fleet.send_wheel_speeds`.
The carry is speed the wheels still owe to commands the robot ran as sent; after a stop or a gap
the robot did not run them, and paying the debt would jerk it. A halted fleet sends nothing more.

Every control tick's outcome is plain data: :class:`TickDelivery` (which robots confirmed the
command of that tick before the next one was sent) and :class:`RobotHealth` per robot.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.errors import RobotConfigError, RobotError
from robots.guardian import Guardian, GuardianConfig
from robots.khepera import Khepera, KheperaConfig
from robots.realtime import realtime_threads
from robots.safety import StopReport, Watchdog, stop_until

__all__ = ["Fleet", "FleetConfig", "GuardianConfig", "RobotHealth", "Ticker", "TickDelivery"]

OK, DEGRADED, LOST = "ok", "degraded", "lost"


@dataclass(frozen=True)
class FleetConfig:
    """Settings of a fleet; validated on construction.

    Attributes
    ----------
    robot:
        Link settings shared by every robot.
    period:
        Control period, seconds (the paper commands every 80 ms).
    watchdog_timeout:
        Seconds without a new command after which a robot is stopped.
    lost_after:
        Seconds without a valid reply after which a robot counts as lost.
    stop_timeout:
        Seconds a :meth:`Fleet.halt` may take in all.
    history:
        Number of recent ticks whose :class:`TickDelivery` is kept.
    guardian:
        Start a guardian process with these settings, which stops every robot when this
        process is killed, freezes or exits (:mod:`robots.guardian`); None for none (or start
        one later with :meth:`Fleet.start_guardian`).
    thread_priority:
        Run every robot's thread on ``SCHED_FIFO`` at this priority (1..99,
        :mod:`robots.realtime`), so it answers its command as soon as the command is posted even
        on a busy machine; None: the ordinary policy. Where the system refuses it the threads keep
        the ordinary policy and :attr:`Fleet.priority_error` says why.
    write_ahead:
        The thread that calls :meth:`Fleet.send` writes every robot's command itself, one write
        each, before it wakes any robot's thread, and each robot's thread only waits for the reply
        (and retries): the commands leave together at the caller's deadline. ``False``: each
        robot's thread writes its own command when it gets the processor and the interpreter lock.
    """

    robot: KheperaConfig = field(default_factory=KheperaConfig)
    period: float = 0.08
    watchdog_timeout: float = 0.5
    lost_after: float = 1.0
    stop_timeout: float = 2.0
    history: int = 2000
    guardian: GuardianConfig | None = None
    thread_priority: int | None = None
    write_ahead: bool = True

    def __post_init__(self) -> None:
        for name in ("period", "watchdog_timeout", "lost_after", "stop_timeout"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 < value < 3600):
                raise RobotConfigError(f"{name}: must be within 0..3600 s, got {value!r}")
        if self.watchdog_timeout < self.period:
            raise RobotConfigError(
                f"watchdog_timeout: {self.watchdog_timeout} s is shorter than the period "
                f"{self.period} s (every robot would be stopped between two commands)"
            )
        if isinstance(self.history, bool) or not isinstance(self.history, int) or self.history < 1:
            raise RobotConfigError(f"history: must be a positive integer, got {self.history!r}")
        if self.guardian is not None and not isinstance(self.guardian, GuardianConfig):
            raise RobotConfigError(
                f"guardian: must be a GuardianConfig or None, got {self.guardian!r}"
            )


@dataclass(frozen=True)
class RobotHealth:
    """One robot's link health (a snapshot; times in seconds).

    Attributes
    ----------
    index, port:
        Position in the fleet and device path or URL.
    state:
        ``"ok"`` (its latest commands went through at the first attempt), ``"degraded"``
        (a recent command needed retries or failed) or ``"lost"`` (port closed, or no valid reply
        for ``lost_after`` seconds, or none yet).
    rtt_last, rtt_median:
        Round trip of the latest answered command and median over the recent window; NaN if none.
    timeouts, retries, reconnects:
        Attempts without a valid reply, attempts beyond the first, reopenings of the port.
    last_contact:
        ``time.monotonic()`` of the latest valid reply; NaN if none.
    commands_confirmed:
        Fleet commands the robot confirmed.
    ticks_skipped:
        Fleet commands overwritten by a newer one before this robot's thread could send them.
    watchdog_stops:
        Stops made because commands stopped arriving.
    last_error:
        Message of the latest failure, or an empty string.
    """

    index: int
    port: str
    state: str
    rtt_last: float
    rtt_median: float
    timeouts: int
    retries: int
    reconnects: int
    last_contact: float
    commands_confirmed: int
    ticks_skipped: int
    watchdog_stops: int
    last_error: str


@dataclass(frozen=True, eq=False)
class TickDelivery:
    """Which robots confirmed the command of one tick before the next tick was sent.

    Attributes
    ----------
    tick:
        The tick number (0 for the first :meth:`Fleet.send`).
    sent_at:
        ``time.monotonic()`` when the tick's commands were handed to the robot threads.
    delivered:
        Shape ``(n,)`` bool, one per robot in fleet order.
    latency:
        Shape ``(n,)``: seconds from ``sent_at`` until the robot's ``d`` reply arrived; NaN where
        the command was not confirmed within the tick.
    """

    tick: int
    sent_at: float
    delivered: NDArray[np.bool_]
    latency: NDArray[np.float64]

    @property
    def all_delivered(self) -> bool:
        """Whether every robot confirmed its command within the tick."""
        return bool(self.delivered.all())


class Ticker:
    """Absolute-deadline pacing: ``for tick, lateness in Ticker(0.08, count):``.

    Sleeps until ``start + tick * period`` (no busy-wait, no drift); ``lateness`` is how late the
    tick was released, seconds. A tick that is more than one period late is released at once, and
    the schedule is not shifted: the following ticks catch up.
    """

    def __init__(self, period: float, count: int | None = None) -> None:
        if not period > 0:
            raise RobotConfigError(f"period: must be positive, got {period!r}")
        self.period = float(period)
        self.count = count

    def __iter__(self) -> Iterator[tuple[int, float]]:
        start = time.monotonic()
        tick = 0
        while self.count is None or tick < self.count:
            target = start + tick * self.period
            delay = target - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            yield tick, time.monotonic() - target
            tick += 1


class _RobotThread(threading.Thread):
    """The one thread that talks to one robot: fleet commands, watchdog stops, the final halt."""

    def __init__(self, index: int, robot: Khepera, config: FleetConfig) -> None:
        super().__init__(name=f"khepera {robot.port}", daemon=True)
        self.index = index
        self.robot = robot
        self.config = config
        self._cond = threading.Condition()
        self._pending: tuple[int, int, int] | None = None
        self._halt_deadline: float | None = None
        self._closing = False
        self._watchdog = Watchdog(config.watchdog_timeout)
        self.halted = threading.Event()
        self.halt_error = ""
        self.confirmed: tuple[int, float] = (-1, float("nan"))
        """The latest confirmed fleet command: its tick and ``time.monotonic()`` of its reply."""
        self.finished = -1
        """The latest fleet tick whose exchange ended (confirmed or failed), or that was skipped."""
        self.commands_confirmed = 0
        self.ticks_skipped = 0
        self.watchdog_stops = 0
        self.interruptions = 0
        """Commands that failed plus watchdog stops: where the chain of delivered commands broke."""
        self._clean: deque[bool] = deque(maxlen=8)
        self.priority_error: str | None = None

    def post(self, tick: int, left: int, right: int) -> None:
        with self._cond:
            if self._halt_deadline is not None or self.halted.is_set():
                raise RobotError("the fleet was halted; no more commands", port=self.robot.port)
            if self._pending is not None:
                self.ticks_skipped += 1
                self.finished = self._pending[0]
            self._pending = (tick, left, right)
            self._watchdog.feed(time.monotonic())
            self._cond.notify_all()

    def request_halt(self, deadline: float) -> None:
        with self._cond:
            if self._pending is not None:
                self.finished = self._pending[0]
            self._pending = None
            self._halt_deadline = deadline
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify_all()

    def run(self) -> None:
        if self.config.thread_priority is not None:
            self.priority_error = realtime_threads([0], self.config.thread_priority)
        while True:
            job, detail = self._next_job()
            if job == "close":
                return
            if job == "halt":
                self.halt_error = stop_until(self.robot, detail)  # type: ignore[arg-type]
                self.halted.set()
            elif job == "watchdog":
                self._watchdog_stop()
            else:
                self._send(*detail)  # type: ignore[misc]

    def _next_job(self) -> tuple[str, object]:
        """Wait for the next job; a halt comes before anything else.

        Returns ``("halt", deadline)``, ``("send", (tick, left, right))``, ``("watchdog", None)``
        or ``("close", None)``.
        """
        with self._cond:
            while True:
                if self._halt_deadline is not None:
                    deadline, self._halt_deadline = self._halt_deadline, None
                    self._watchdog.disarm()
                    return "halt", deadline
                if self._pending is not None:
                    command, self._pending = self._pending, None
                    return "send", command
                if self._closing:
                    return "close", None
                now = time.monotonic()
                if self._watchdog.due(now):
                    self._watchdog.disarm()
                    return "watchdog", None
                self._cond.wait(self._watchdog.remaining(now))

    def _send(self, tick: int, left: int, right: int) -> None:
        try:
            self.robot.set_wheel_speeds(left, right)
        except RobotError:
            self._clean.append(False)
            self.interruptions += 1
        else:
            self._clean.append(self.robot.last_attempts == 1)
            self.confirmed = (tick, time.monotonic())
            self.commands_confirmed += 1
        with self._cond:
            self.finished = tick
            self._cond.notify_all()

    def wait_finished(self, tick: int, deadline: float) -> bool:
        """Wait until the exchange of fleet tick ``tick`` ended (or ``deadline``, monotonic s)."""
        with self._cond:
            while self.finished < tick:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def _watchdog_stop(self) -> None:
        try:
            self.robot.stop()
        except RobotError:
            with self._cond:  # unreachable now: try again after another timeout
                if self._pending is None:
                    self._watchdog.feed(time.monotonic())
            return
        self.watchdog_stops += 1
        self.interruptions += 1

    def health(self, lost_after: float) -> RobotHealth:
        stats = self.robot.stats()
        age = time.monotonic() - stats.last_contact
        if not stats.connected or not age <= lost_after:
            state = LOST
        elif all(list(self._clean)):  # list(): one atomic copy of a deque another thread fills
            state = OK
        else:
            state = DEGRADED
        return RobotHealth(
            index=self.index,
            port=stats.port,
            state=state,
            rtt_last=stats.rtt_last,
            rtt_median=stats.rtt_median,
            timeouts=stats.timeouts,
            retries=stats.retries,
            reconnects=stats.reconnects,
            last_contact=stats.last_contact,
            commands_confirmed=self.commands_confirmed,
            ticks_skipped=self.ticks_skipped,
            watchdog_stops=self.watchdog_stops,
            last_error=stats.last_error,
        )


class Fleet:
    """Robots on their own ports, commanded together; a context manager that halts on exit.

    Parameters
    ----------
    ports:
        One device path or pyserial URL per robot, in fleet order.
    config:
        Fleet settings; :class:`FleetConfig` defaults when None.

    Raises
    ------
    PortError
        A port is missing or busy; the ports opened before it are closed again.

    Examples
    --------
    The control loop::

        with Fleet(paths) as fleet, StopOnExit(fleet):
            for tick, _ in Ticker(fleet.config.period):
                fleet.send(v, omega)
    """

    def __init__(self, ports: Sequence[str], config: FleetConfig | None = None) -> None:
        self.config = config if config is not None else FleetConfig()
        if len(set(ports)) != len(ports):
            raise RobotConfigError(f"ports: a port is listed twice in {list(ports)}")
        robots: list[Khepera] = []
        try:
            for port in ports:
                robots.append(Khepera(port, self.config.robot))
        except RobotError:
            for robot in robots:
                robot.close()
            raise
        self.robots: tuple[Khepera, ...] = tuple(robots)
        self._threads = [_RobotThread(i, r, self.config) for i, r in enumerate(robots)]
        self._tick = -1
        self._sent_at = 0.0
        self._history: deque[TickDelivery] = deque(maxlen=self.config.history)
        self._halt_report: StopReport | None = None
        self._halting = False
        self._carry = np.zeros((len(robots), 2))  # m/s, per robot and wheel
        self._interruptions = [0] * len(robots)
        self.guardian: Guardian | None = None
        """The guardian process's handle, when one runs (:meth:`start_guardian`)."""
        for thread in self._threads:
            thread.start()
        if self.config.guardian is not None:
            try:
                self.start_guardian(self.config.guardian)
            except RobotError:
                self.close()
                raise

    def start_guardian(self, config: GuardianConfig | None = None) -> Guardian:
        """Start a guardian that stops every robot when this process dies or freezes.

        The guardian inherits the robots' open ports; this process beats its heartbeat from a
        thread and on every command tick (see :mod:`robots.guardian`). Once the guardian has
        acted (or ended), :meth:`send` refuses further commands and each robot's link refuses
        any write that could move the robot (:mod:`robots.write_gate`). Returns the running
        guardian when there is one already.

        Raises
        ------
        RobotConfigError
            A port has no file descriptor (a pyserial URL such as ``socket://``) or is closed.
        RobotError
            The guardian process did not start.
        """
        if self.guardian is not None and self.guardian.alive:
            return self.guardian
        ports = []
        for robot in self.robots:
            fd = robot.fileno()
            if fd is None:
                raise RobotConfigError(
                    f"guardian: {robot.port} has no open file descriptor (the guardian needs "
                    "device paths, not URLs, and open ports)"
                )
            ports.append((fd, robot.port))
        serial = self.config.robot.serial
        self.guardian = Guardian.start(
            ports, config, terminator=serial.terminator, baudrate=serial.baudrate,
            bits_per_byte=serial.bits_per_byte,
        )
        for k, robot in enumerate(self.robots):
            robot.guard(self.guardian.gate, k)
        return self.guardian

    def __len__(self) -> int:
        return len(self.robots)

    @property
    def ports(self) -> tuple[str, ...]:
        """The ports in fleet order."""
        return tuple(r.port for r in self.robots)

    def send(self, v: ArrayLike, omega: ArrayLike, *,
             before_replies: Callable[[], object] | None = None) -> int:
        """Command every robot with unicycle velocities, shape ``(n,)`` each (m/s, rad/s).

        The wheel speeds come from :meth:`robots.model.KheperaModel.wheel_commands` with each
        robot's carried rounding error (see the module docstring for when it is cleared).
        ``before_replies`` as in :meth:`send_wheel_speeds`.

        Returns
        -------
        int
            The tick number of this command.
        """
        for k, thread in enumerate(self._threads):
            seen = thread.interruptions
            if seen != self._interruptions[k]:
                self._interruptions[k] = seen
                self._carry[k] = 0.0
        wheels, carry = self.config.robot.model.wheel_commands(
            np.broadcast_to(np.asarray(v, dtype=np.float64), (len(self),)),
            np.broadcast_to(np.asarray(omega, dtype=np.float64), (len(self),)),
            self._carry,
        )
        tick = self._post(wheels, before_replies)
        self._carry = carry
        return tick

    def send_wheel_speeds(self, wheels: ArrayLike, *,
                          before_replies: Callable[[], object] | None = None) -> int:
        """Command every robot with wheel speeds, shape ``(n, 2)`` (left, right), pulses per 10 ms.

        Returns once every command is written (``config.write_ahead``) and the robots' threads
        are woken to read the replies (and retry a command that got none); each robot's thread
        sends its own command when nothing was written ahead. The previous tick's
        :class:`TickDelivery` is recorded first. Clears the carry of :meth:`send`.

        Parameters
        ----------
        before_replies:
            Called after the commands are written and before the robots' threads are woken:
            the replies wait in the ports' buffers until it returns (the robots already run
            their commands). A caller whose other threads compute with the interpreter lock
            (the lab loop's vision tick) holds the replies back this way, so that the robots'
            threads do not take the lock from it; the replies are read, and a lost command
            retried, that much later, and the round trips (:class:`RobotHealth`,
            :class:`TickDelivery`) count up to the read. Without ``write_ahead`` it is called
            before the threads are woken to write.
        """
        tick = self._post(wheels, before_replies)
        self._carry[:] = 0.0
        return tick

    def _post(self, wheels: ArrayLike, before_replies: Callable[[], object] | None = None) -> int:
        array = np.asarray(wheels)
        if array.shape != (len(self), 2) or not np.issubdtype(array.dtype, np.integer):
            raise RobotConfigError(
                f"wheels: expected integers of shape ({len(self)}, 2), got {array.dtype} "
                f"{array.shape}"
            )
        if self._halting:
            raise RobotError("the fleet was halted; no more commands")
        if self.guardian is not None and not self.guardian.beat():
            raise RobotError(
                f"the fleet's guardian (pid {self.guardian.pid}) has ended: it stops the robots "
                "when this process freezes, so no more commands"
            )
        self._record_previous_tick()
        self._tick += 1
        self._sent_at = time.monotonic()
        rows = array.tolist()
        if self.config.write_ahead:  # every write first: no robot thread woken yet competes with them
            for thread, (left, right) in zip(self._threads, rows, strict=True):
                try:
                    thread.robot.write_ahead_wheel_speeds(left, right)
                except RobotError:
                    pass  # the robot's thread sends it and reports the failure
        try:
            if before_replies is not None:
                before_replies()
        finally:
            if not self._halting:  # a halt requested meanwhile is the robots' next command
                for thread, (left, right) in zip(self._threads, rows, strict=True):
                    thread.post(self._tick, left, right)
        return self._tick

    def wait_done(self, tick: int, timeout: float) -> NDArray[np.bool_]:
        """Wait until every robot's exchange of fleet tick ``tick`` ended: confirmed, failed
        (timeout, lost link) or overtaken by a newer tick. At most ``timeout`` seconds in all.

        A loop on a simulated clock calls it before it moves the clock on, so every robot has
        received its command at the simulated time it was sent.

        Returns
        -------
        ``(n,)`` bool: which robots confirmed that tick's command.
        """
        deadline = time.monotonic() + float(timeout)
        for thread in self._threads:
            thread.wait_finished(tick, deadline)
        return np.array([t.confirmed[0] == tick for t in self._threads], dtype=bool)

    @property
    def priority_error(self) -> str | None:
        """Why a robot thread did not get ``config.thread_priority`` (``None``: every one did, or
        none was asked for)."""
        return next((t.priority_error for t in self._threads if t.priority_error), None)

    def deliveries(self) -> list[TickDelivery]:
        """Recent ticks' delivery records, oldest first (the latest tick once the next is sent)."""
        return list(self._history)

    def health(self) -> tuple[RobotHealth, ...]:
        """Every robot's link health, in fleet order."""
        return tuple(t.health(self.config.lost_after) for t in self._threads)

    def halt(self, timeout: float | None = None) -> StopReport:
        """Stop every robot (``D,0,0`` confirmed) and refuse further commands.

        Each robot's own thread sends the stop, after whatever exchange it is in, so the stop is
        the last command the robot receives. Waits at most ``timeout`` seconds
        (``config.stop_timeout`` when None); a second call returns the first call's report.
        """
        if self._halt_report is not None:
            return self._halt_report
        timeout = self.config.stop_timeout if timeout is None else float(timeout)
        self._halting = True
        self._record_previous_tick()
        deadline = time.monotonic() + timeout
        for thread in self._threads:
            thread.request_halt(deadline)
        errors = []
        for thread in self._threads:
            finished = thread.halted.wait(max(0.0, deadline - time.monotonic()) + 0.5)
            errors.append(
                thread.halt_error
                if finished
                else f"{thread.robot.port}: stop did not finish in {timeout:.1f} s"
            )
        self._halt_report = StopReport(
            ports=self.ports, confirmed=tuple(not e for e in errors), errors=tuple(errors)
        )
        return self._halt_report

    def close(self) -> StopReport:
        """Halt (if not yet), end the robot threads and close every port."""
        report = self.halt()
        for thread in self._threads:
            thread.close()
        for thread in self._threads:
            thread.join(self.config.stop_timeout)
        for robot in self.robots:
            robot.close()
        if self.guardian is not None:
            self.guardian.close()
        return report

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _record_previous_tick(self) -> None:
        if self._tick < 0 or (self._history and self._history[-1].tick == self._tick):
            return
        confirmed = [t.confirmed for t in self._threads]
        delivered = np.array([tick == self._tick for tick, _ in confirmed], dtype=bool)
        at = np.array([at for _, at in confirmed], dtype=np.float64)
        latency = np.where(delivered, at - self._sent_at, np.nan)
        self._history.append(TickDelivery(self._tick, self._sent_at, delivered, latency))
