"""The lab loop: cameras -> tracker -> one NSB controller per robot -> driver, recorded, supervised.

One scheduler on a :mod:`flocklab.clock` clock runs two schedules on absolute deadlines (no drift):

- the **vision tick** every ``vision_period`` (0.1 s): one frame per camera, the tracker's poses,
  each robot's controller on its local view (:mod:`flocklab.lab_control`), the heading controller
  and the wheel grid, and the tick's messages in the run log. The commands are ready at once; the
  *frame-to-command latency* is the time from the frames' delivery to this process (the latest of
  the tick's frames: a frame's ``delivered`` time, else when its source's ``read()`` returned it)
  to that moment. The *capture-to-command latency* counts from the frames' timestamps (capture)
  instead: it adds the cameras' exposure and transfer (and, for rendered frames, the rendering).
- the **command tick** every ``command_period`` (0.08 s): the newest wheel speeds go to every
  robot, except to a robot whose pose is stale (last seen more than ``stale_after`` ago) or that
  was not controlled: it gets ``D,0,0`` until it is seen again. The *pose age at send* is the time
  from the frame to the command's dispatch (it includes the wait for the 80 ms schedule).

A tick released later than ``miss_tolerance`` after its deadline is a deadline miss; ticks whose
deadline passed by more than a period are skipped (and counted), the schedule is not shifted.

In real time the command tick runs in a thread of its own (:class:`_CommandTicker`), so a vision
tick that takes longer than usual (a whole-frame search, rendering in the demo) does not delay the
robots' commands: the vision tick publishes the newest wheel speeds in an :class:`_Outbox` and the
ticker sends whatever is there at each deadline. The commands leave at the deadline, but the
robots' replies wait (``reply_hold``) while a vision tick computes, until it has published: the
driver's threads that read them (one per robot) would each take the interpreter lock from the
tracker. OpenCV and numpy release the interpreter lock, and the interpreter's switch interval
is shortened during the run (``switch_interval``) so that Python work of the vision tick hands
over to the waking ticker within a millisecond. With
``ticker_priority`` the ticker's thread runs on ``SCHED_FIFO``: the operating system wakes it at
its deadline ahead of every ordinary process of a busy machine. The loop's own thread (the vision
tick, which computes for milliseconds) gets a lower nice value instead (``vision_nice``): on
``SCHED_FIFO`` it would keep the kernel's workers, which carry the commands' bytes to the serial
lines, off its processor (:mod:`robots.realtime`). OpenCV runs in the loop's thread during the run
(``opencv_threads``). The work that can wait for the commands (metrics, the run log, the status)
comes after they are published. On the simulated clock both schedules run in turn in one thread,
deterministically.

Supervision: a camera that fails (returns None or raises) is reported and the run goes on; its
robots' poses go stale and they stop. A robot whose link is lost is reported (an event) and the
others go on. Ctrl-C, SIGTERM, SIGHUP, the end of the run and any exception stop every robot with
the link's ``halt()`` (``D,0,0`` confirmed by each robot's reply), log it and close the recording.
With ``dry_run`` the commands are computed and recorded but nothing is sent.

Frames and units: world frame, metres, radians; times in seconds on the run clock (0 at start).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from control import metrics as flock_metrics
from control.interface import Obstacles, Rendezvous
from control.params import NSBParams
from control.vehicles import Vehicle
from flocklab.clock import Clock
from flocklab.lab_control import ControlInput, LocalControl
from flocklab.supervision import CameraWatch, LinkWatch, stop_on_signals
from recordings.from_control import event_payload
from robots.realtime import nice_threads, realtime_threads, thread_nice
from robots.safety import StopReport
from vision.poses import PoseSet


class RobotLink(Protocol):
    """What the loop needs of the robots' side (:class:`robots.Fleet`, or :class:`DryLink`)."""

    def send_wheel_speeds(self, wheels: Any, *, before_replies: Callable[[], object] | None = None) -> int: ...

    def health(self) -> Sequence[Any]: ...

    def halt(self, timeout: float | None = None) -> StopReport: ...


class DryLink:
    """A robot link that sends nothing (``--dry-run``): every halt is trivially confirmed.

    Parameters
    ----------
    count:
        Number of robots.
    """

    def __init__(self, count: int) -> None:
        self.count = int(count)
        self.sent = 0

    def send_wheel_speeds(self, wheels: Any, *, before_replies: Callable[[], object] | None = None) -> int:
        """Count the tick; nothing leaves the process (no replies: ``before_replies`` is not called)."""
        self.sent += 1
        return self.sent - 1

    def health(self) -> Sequence[Any]:
        """No links, no health."""
        return ()

    def halt(self, timeout: float | None = None) -> StopReport:
        """Nothing moves: an empty, confirmed report."""
        return StopReport(ports=(), confirmed=(), errors=())


@dataclass(frozen=True)
class LoopSettings:
    """How the loop runs and what the fleet is asked to do.

    Attributes
    ----------
    robot_ids:
        Ids of the commanded robots (marker ids), in link order.
    nsb:
        NSB parameters; its ``d`` (lattice scale, m) and ``r`` (interaction range, m) are the run's.
    rendezvous, obstacles:
        The mission (``None``: free flocking; no obstacles). Obstacle clearances are the
        controller's ``d_o``.
    obstacle_radii:
        ``(M,)`` obstacle radii, m, for the scene (``None``: the clearances).
    vision_period, command_period:
        Periods of the two schedules, s (paper: 0.1 and 0.08).
    stale_after:
        A robot not seen for longer than this (s) is stopped until seen again.
    duration:
        Seconds to run; ``None``: until stopped.
    dry_run:
        Compute and record commands, send nothing.
    miss_tolerance:
        A tick released later than this after its deadline (s) counts as a deadline miss.
    frames_every:
        Record the camera frames every this many vision ticks (``None``: never).
    convergence_threshold:
        ``E / d^2`` level of the convergence time.
    collision_distance:
        Two robots closer than this (m; the robot diameter) count as a collision.
    link_grace:
        Seconds from the start during which a robot that never answered is not reported lost.
    deliver_timeout:
        On a simulated clock: real seconds to wait for every robot to receive a command before
        the clock moves on (a dead link answers at once; this bounds a stuck one).
    name, seed:
        What the summary calls the run, and the seed of its random start (or ``None``).
    ticker_priority:
        In real time, run the command ticker's thread on ``SCHED_FIFO`` at this priority (1..99,
        :mod:`robots.realtime`); ``None``: the ordinary policy. Refused by the system, the run goes
        on with the ordinary policy and an event says why.
    vision_nice:
        In real time, run the loop's own thread (the vision tick: tracker, control, recording) at
        this nice value during the run (-20..19; below the current one needs ``CAP_SYS_NICE``), so
        that busy processes do not hold it off its processor while it holds the interpreter lock;
        restored at the end. ``None``: unchanged. Refused, the run goes on and an event says why.
    switch_interval:
        The interpreter's switch interval during a real-time run, s: the longest a waking ticker
        waits for the interpreter lock while another thread computes.
    reply_hold:
        In real time, the longest the robots' replies to a command tick wait (s) while a vision
        tick computes, from its release to its commands' publication: the command tick writes
        every command at its deadline, then wakes the driver's robot threads (which read the
        replies with the interpreter lock, and retry a lost command) only once the vision tick
        has published, or after this long. ``0``: at once. Less than ``command_period``.
    opencv_threads:
        OpenCV's threads during a real-time run (``cv2.setNumThreads``; restored at the end). The
        tracker's OpenCV calls work on windows of a frame, too small to share out: with 1 they run
        in the loop's thread, where a pool of workers only adds their wake-ups to the lab's
        processor time. ``None``: unchanged.
    """

    robot_ids: tuple[int, ...]
    nsb: NSBParams = field(default_factory=NSBParams)
    rendezvous: Rendezvous | None = None
    obstacles: Obstacles | None = None
    obstacle_radii: tuple[float, ...] | None = None
    vision_period: float = 0.1
    command_period: float = 0.08
    stale_after: float = 0.25
    duration: float | None = None
    dry_run: bool = False
    miss_tolerance: float = 0.02
    frames_every: int | None = None
    convergence_threshold: float = 0.01
    collision_distance: float = 0.07
    deliver_timeout: float = 2.0
    link_grace: float = 1.5
    name: str = "lab"
    seed: int | None = None
    ticker_priority: int | None = None
    vision_nice: int | None = None
    switch_interval: float = 0.001
    reply_hold: float = 0.025
    opencv_threads: int | None = 1

    def __post_init__(self) -> None:
        for key in ("vision_period", "command_period", "stale_after", "miss_tolerance", "deliver_timeout",
                    "switch_interval"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"loop settings: {key} = {value!r} must be a positive number of seconds")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"loop settings: duration = {self.duration!r} must be positive seconds or None")
        if not self.robot_ids:
            raise ValueError("loop settings: robot_ids is empty")
        if self.frames_every is not None and self.frames_every < 1:
            raise ValueError(f"loop settings: frames_every = {self.frames_every!r} must be >= 1")
        if not (math.isfinite(self.reply_hold) and 0 <= self.reply_hold < self.command_period):
            raise ValueError(f"loop settings: reply_hold = {self.reply_hold!r} must be >= 0 s and less than "
                             f"command_period ({self.command_period!r} s)")
        if self.opencv_threads is not None and self.opencv_threads < 1:
            raise ValueError(f"loop settings: opencv_threads = {self.opencv_threads!r} must be >= 1 or None")

    @property
    def d(self) -> float:
        """Lattice scale, m."""
        return self.nsb.d

    @property
    def r(self) -> float:
        """Interaction range, m."""
        return self.nsb.r


@dataclass
class LabParts:
    """The plain parts the loop composes.

    Attributes
    ----------
    sources:
        One frame source per camera, in the tracker's camera order.
    tracker:
        The :class:`vision.Tracker`.
    vehicle:
        The vehicle model (:class:`control.vehicles.Unicycle` over ``robots.KheperaModel``).
    link:
        The robots: a :class:`robots.Fleet` in ``robot_ids`` order, or :class:`DryLink`.
    recording:
        A :class:`flocklab.loop_record.LoopRecording` or ``None``.
    live:
        A :class:`recordings.rerun_live.LiveRerunLog` or ``None``.
    truth:
        ``t -> (ids, xy, theta)``: the robots' true state (emulated world), or ``None`` in a lab;
        the metrics use it when given, else the tracked positions.
    on_vision:
        Called with the time before each vision tick reads its frames (fault schedules, scene
        updates), or ``None``.
    """

    sources: Sequence[Any]
    tracker: Any
    vehicle: Vehicle
    link: RobotLink
    recording: Any = None
    live: Any = None
    truth: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
    on_vision: Callable[[float], None] | None = None


@dataclass
class LoopSummary:
    """Figures of a loop run (plain data; :meth:`to_json` gives the keys of ``flocklab sim --json``
    plus the loop's own)."""

    name: str
    agents: int
    seed: int | None
    d: float
    r: float
    dt: float
    ticks: int
    command_ticks: int
    sim_time: float
    wall_time: float
    final: flock_metrics.FlockMetrics | None
    convergence_time: float | None
    connected_time: float | None
    min_distance: float
    collisions: int
    convergence_threshold: float
    latency_median: float | None
    latency_p99: float | None
    latency_max: float | None
    capture_latency_median: float | None
    capture_latency_p99: float | None
    send_age_median: float | None
    send_age_p99: float | None
    deadline_misses: int
    skipped_ticks: int
    robots_stopped: list[int]
    stop_confirmed: bool
    stop_errors: list[str]
    link_lost_events: int
    stopped_by: str
    dry_run: bool
    clock: str
    recording: str | None
    events: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict, SI units."""
        f = self.final

        def num(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "scenario": self.name, "agents": self.agents, "dim": 2, "vehicle": "unicycle", "controller": "nsb",
            "seed": self.seed, "dt": self.dt, "steps": self.ticks, "sim_time": round(self.sim_time, 9),
            "d": self.d, "r": self.r,
            "deviation_energy": None if f is None else num(f.deviation_energy),
            "deviation_energy_normalized": None if f is None else num(f.deviation_energy_normalized),
            "delta": None if f is None else num(f.delta),
            "edges": None if f is None else int(f.edges),
            "components": None if f is None else int(f.components),
            "connected_time": self.connected_time,
            "min_distance": num(self.min_distance),
            "final_min_distance": None if f is None else num(f.min_distance),
            "collisions": self.collisions,
            "centroid_to_rendezvous": None if f is None else num(f.centroid_to_rendezvous),
            "convergence_threshold": self.convergence_threshold,
            "convergence_time": self.convergence_time,
            "wall_time": self.wall_time,
            "latency_median": self.latency_median, "latency_p99": self.latency_p99,
            "latency_max": self.latency_max,
            "capture_latency_median": self.capture_latency_median, "capture_latency_p99": self.capture_latency_p99,
            "send_age_median": self.send_age_median, "send_age_p99": self.send_age_p99,
            "deadline_misses": self.deadline_misses, "skipped_ticks": self.skipped_ticks,
            "command_ticks": self.command_ticks,
            "robots_stopped": self.robots_stopped, "stop_confirmed": self.stop_confirmed,
            "stop_errors": self.stop_errors, "link_lost_events": self.link_lost_events,
            "stopped_by": self.stopped_by, "dry_run": self.dry_run, "clock": self.clock,
            "recording": self.recording,
        }


def _quantiles(values: list[float]) -> tuple[float | None, float | None, float | None]:
    if not values:
        return None, None, None
    a = np.asarray(values)
    return float(np.median(a)), float(np.quantile(a, 0.99)), float(a.max())


def _link_states(health: Sequence[Any]) -> list[str]:
    return [h.state for h in health]


class _Schedule:
    """Absolute deadlines ``start + k * period``; counts late releases and skipped ticks."""

    def __init__(self, start: float, period: float, tolerance: float) -> None:
        self.start, self.period, self.tolerance = start, period, tolerance
        self.k = 0
        self.misses = 0
        self.skipped = 0

    @property
    def due(self) -> float:
        return self.start + self.k * self.period

    def release(self, now: float) -> None:
        """The tick due now was released at ``now``: count a miss, skip deadlines long gone."""
        late = now - self.due
        if late > self.tolerance:
            self.misses += 1
        self.k += 1
        while now - self.due > self.period:
            self.k += 1
            self.skipped += 1


class _Outbox:
    """The newest wheel speeds and what the stop rule needs, handed from the vision tick (which
    publishes them) to the command tick (which sends them); safe across threads.

    Between :meth:`hold` (a vision tick's release) and :meth:`publish` (its commands) the vision
    tick computes: :meth:`wait_published` lets the command tick hold the robots' replies back
    until then."""

    def __init__(self, n: int, stale_after: float) -> None:
        self._published = threading.Event()
        self._published.set()
        self._lock = threading.Lock()
        self._stale_after = stale_after
        self._wheels = np.zeros((n, 2), dtype=np.int64)
        self._controlled = np.zeros(n, dtype=bool)
        self._seen_at = np.full(n, -math.inf)  # run-clock time each robot was last seen, s
        self._commands_from = math.nan  # time of the poses the current wheels come from
        self._pending = False
        self.send_ages: list[float] = []

    def publish(self, wheels: np.ndarray, controlled: np.ndarray, seen_at: np.ndarray,
                commands_from: float | None) -> None:
        """New wheel speeds (speed units), who is controlled, when each robot was last seen (s), and
        the time of the poses they come from (``None``: no camera delivered, the age is unknown)."""
        with self._lock:
            self._wheels, self._controlled, self._seen_at = wheels.copy(), controlled.copy(), seen_at.copy()
            if commands_from is not None:
                self._commands_from, self._pending = commands_from, True
        self.release()

    def hold(self) -> None:
        """A vision tick starts computing: replies wait until :meth:`publish` (or :meth:`release`)."""
        self._published.clear()

    def release(self) -> None:
        """No vision tick computes (published, or the loop is ending)."""
        self._published.set()

    def wait_published(self, timeout: float) -> None:
        """Return when no vision tick computes, or after ``timeout`` seconds (wall time)."""
        if timeout > 0:
            self._published.wait(timeout)

    def take(self, now: float) -> np.ndarray:
        """The wheel speeds to send at ``now``: ``D,0,0`` to a robot stale or not controlled."""
        with self._lock:
            stale = (now - self._seen_at) > self._stale_after
            if self._pending and math.isfinite(self._commands_from):
                self.send_ages.append(now - self._commands_from)
                self._pending = False
            return np.where((self._controlled & ~stale)[:, None], self._wheels, 0)


class _CommandTicker(threading.Thread):
    """The command schedule in a thread of its own (real time): every deadline, the outbox's wheel
    speeds go to the link. An error ends the ticker and is kept for the loop to raise."""

    def __init__(self, schedule: _Schedule, outbox: _Outbox, link: RobotLink, clock: Clock, *,
                 end: float, dry_run: bool, stop: threading.Event, priority: int | None = None,
                 reply_hold: float = 0.0) -> None:
        super().__init__(name="flocklab-command-ticker", daemon=True)
        self.schedule, self.outbox, self.link, self.clock = schedule, outbox, link, clock
        self.end, self.dry_run, self.stop, self.error = end, dry_run, stop, None
        self.reply_hold = reply_hold
        self.failed = threading.Event()
        self.priority = priority
        self.priority_error: str | None = None
        self.started_up = threading.Event()

    def run(self) -> None:
        if self.priority is not None:
            self.priority_error = realtime_threads([0], self.priority)
        self.started_up.set()
        try:
            while self.schedule.due < self.end and self.clock.sleep_until(self.schedule.due, self.stop):
                now = self.clock.now()
                self.schedule.release(now)
                send = self.outbox.take(now)
                if not self.dry_run:
                    self.link.send_wheel_speeds(send, before_replies=self._hold_replies)
        except BaseException as exc:  # raised again by the loop, after every robot is stopped
            self.error = exc
            self.failed.set()

    def _hold_replies(self) -> None:
        self.outbox.wait_published(self.reply_hold)


def run_loop(parts: LabParts, settings: LoopSettings, clock: Clock, *,
             stop_event: threading.Event | None = None,
             status: Callable[[dict[str, Any]], None] | None = None) -> LoopSummary:
    """Run the lab loop until ``settings.duration`` has passed or ``stop_event`` is set.

    Parameters
    ----------
    parts:
        Sources, tracker, vehicle, robot link, recording, live view, truth.
    settings:
        Periods, mission, limits (:class:`LoopSettings`).
    clock:
        :class:`flocklab.clock.MonotonicClock` (real time) or :class:`flocklab.clock.SimulatedClock`
        (as fast as possible; the robots' world must live on it).
    stop_event:
        Set it (from another thread, a signal handler) to end the run; every robot is then stopped.
    status:
        Called after every vision tick with a dict: ``t``, ``tick_rate`` (Hz), ``ok``, ``stale``,
        ``lost_links``, ``energy_normalized``, ``latency`` (s).

    Returns
    -------
    The :class:`LoopSummary`. ``KeyboardInterrupt`` ends the run like a stop (``stopped_by``
    ``"interrupt"``); any other exception stops the robots, is logged and propagates.
    """
    stop = stop_event if stop_event is not None else threading.Event()
    ids = np.asarray(settings.robot_ids, dtype=np.int64)
    n = len(ids)
    row_of = {int(i): k for k, i in enumerate(ids)}
    control = LocalControl(ids, settings.nsb, parts.vehicle, rendezvous=settings.rendezvous,
                           obstacles=settings.obstacles)
    cameras = CameraWatch(parts.sources, list(parts.tracker.names))
    links = LinkWatch(ids)
    rec = parts.recording
    wall0 = time.perf_counter()
    t0 = clock.now()
    vision = _Schedule(t0, settings.vision_period, settings.miss_tolerance)
    command = _Schedule(t0, settings.command_period, settings.miss_tolerance)
    end = math.inf if settings.duration is None else t0 + settings.duration
    seen_at = np.full(n, -math.inf)  # frame time (the tracker's) each robot was last seen, s
    held_xy = np.full((n, 2), np.nan)
    held_theta = np.zeros(n)
    carry = np.zeros((n, 2))
    controlled = np.zeros(n, dtype=bool)
    was_controlled = np.zeros(n, dtype=bool)
    outbox = _Outbox(n, settings.stale_after)
    latencies: list[float] = []
    capture_latencies: list[float] = []
    ticker_stop = threading.Event()
    ticker = None if clock.simulated else _CommandTicker(command, outbox, parts.link, clock, end=end,
                                                         dry_run=settings.dry_run, stop=ticker_stop,
                                                         priority=settings.ticker_priority,
                                                         reply_hold=settings.reply_hold)
    switch_interval = sys.getswitchinterval()
    opencv_threads = cv2.getNumThreads()
    conv = flock_metrics.ConvergenceTracker(settings.convergence_threshold)
    connected = flock_metrics.ConvergenceTracker(1.5)
    closest, collisions = math.inf, 0
    final = None
    tick = 0
    stopped_by = "duration"
    events_all: list[dict[str, Any]] = []
    rate_window: list[float] = []
    error: BaseException | None = None
    report: StopReport | None = None
    nice = None  # the loop thread's nice value before the run, when it was changed

    def log_events(evs: list[dict[str, Any]]) -> None:
        events_all.extend(evs)

    try:
        with stop_on_signals(stop) as received:
            if ticker is not None:
                sys.setswitchinterval(settings.switch_interval)
                if settings.opencv_threads is not None:
                    cv2.setNumThreads(settings.opencv_threads)
                ticker.start()
                ticker.started_up.wait()
                if ticker.priority_error:
                    log_events([event_payload("warning", "realtime", f"command ticker: {ticker.priority_error}")])
                if settings.vision_nice is not None:
                    nice = thread_nice()
                    why = nice_threads([0], settings.vision_nice)
                    if why:
                        nice = None
                        log_events([event_payload("warning", "realtime", f"vision tick: {why}")])
            while True:
                due = vision.due if ticker is not None else min(vision.due, command.due)
                if due >= end:
                    break
                if not clock.sleep_until(due, stop):
                    stopped_by = "signal" if received else "stop"
                    break
                if ticker is not None and ticker.failed.is_set():
                    raise ticker.error  # type: ignore[misc]
                now = clock.now()
                if ticker is None and command.due <= vision.due:
                    command.release(now)
                    send = outbox.take(now)
                    if not settings.dry_run:
                        k = parts.link.send_wheel_speeds(send)
                        if hasattr(parts.link, "wait_done"):
                            parts.link.wait_done(k, settings.deliver_timeout)
                    continue
                vision.release(now)
                outbox.hold()
                if parts.on_vision is not None:
                    parts.on_vision(now)
                frames, evs = cameras.read()
                read_done = clock.now()
                arrived = max((read_done if f.delivered is None else f.delivered for f in frames if f is not None),
                              default=read_done)
                poses: PoseSet = parts.tracker.process(frames)
                delivered = len(poses.health.uncovered) < len(frames)
                # known robots: fresh ones where tracked, stale ones held where last seen
                for j, rid in enumerate(poses.ids.tolist()):
                    k = row_of.get(int(rid))
                    if k is None:
                        continue
                    seen = poses.t - float(poses.age[j])
                    if seen > seen_at[k]:
                        seen_at[k] = seen
                    if poses.t - seen <= settings.stale_after:
                        held_xy[k] = poses.xy[j]
                        held_theta[k] = poses.theta[j]
                tracked = {int(i): j for j, i in enumerate(poses.ids.tolist())}
                known = np.flatnonzero(np.isfinite(held_xy[:, 0]))
                known = known[np.argsort(ids[known], kind="stable")]
                xy = held_xy[known].copy()
                theta = held_theta[known].copy()
                active = np.zeros(len(known), dtype=bool)
                for m, k in enumerate(known):
                    j = tracked.get(int(ids[k]))
                    if j is not None and poses.t - seen_at[k] <= settings.stale_after:
                        xy[m], theta[m] = poses.xy[j], poses.theta[j]
                        active[m] = True
                inp = ControlInput(float(poses.t), ids[known], xy, theta, active)
                step = control.step(inp, carry)
                carry, controlled = step.carry, step.controlled
                ready = clock.now()
                latency = ready - arrived if delivered else None
                # The stop rule of the command ticks runs on the run clock; a pose's age is a duration
                # in the frames' own time base (a replay's is the recording's, a device's its clock).
                outbox.publish(step.wheels, controlled, ready - (poses.t - seen_at),
                               float(poses.t) if delivered else None)
                if latency is not None:
                    latencies.append(latency)
                    capture_latencies.append(ready - poses.t)
                health = parts.link.health()
                states = _link_states(health)
                evs += links.update(health, settled=now - t0 >= settings.link_grace)
                for k in np.flatnonzero(controlled != was_controlled):
                    rid = int(ids[k])
                    evs.append(event_payload("info", "control", f"robot {rid}: seen, controlled", rid)
                               if controlled[k] else
                               event_payload("warning", "stale", f"robot {rid}: pose stale or lost, stopped", rid))
                was_controlled = controlled.copy()
                log_events(evs)
                # metrics: the truth when the world is known, else the tracked positions
                truth = None if parts.truth is None else parts.truth(now)
                if truth is not None:
                    mpos, graph = np.asarray(truth[1], dtype=float), None
                else:  # the controllers' positions: their r-graph when every one is in
                    mpos, graph = xy[active], step.pairs if active.all() else None
                point = None if settings.rendezvous is None else settings.rendezvous.at(now)[0]
                if len(mpos):
                    final = flock_metrics.measure(mpos, settings.d, settings.r, point, pairs=graph)
                    conv.update(now - t0, final.deviation_energy_normalized)
                    connected.update(now - t0, final.components)
                    closest = min(closest, final.min_distance)
                    collisions += final.min_distance < settings.collision_distance
                if rec is not None:
                    rec.record_tick(tick, now, poses=poses, cameras=parts.tracker.last, frames=frames,
                                    inputs=inp, step=step, fleet_ids=ids, health=health, metrics_positions=mpos,
                                    metrics=final, truth=truth,
                                    events=evs, sent=not settings.dry_run)
                if parts.live is not None:
                    parts.live.log_poses(tick, poses)
                tick += 1
                if status is not None:
                    rate_window.append(time.perf_counter())
                    del rate_window[:-11]
                    span = rate_window[-1] - rate_window[0]
                    status({
                        "t": now - t0, "tick": tick,
                        "tick_rate": (len(rate_window) - 1) / span if span > 0 else None,
                        "ok": int(np.sum(controlled)), "stale": int(n - np.sum(controlled)),
                        "lost_links": sum(s == "lost" for s in states),
                        "energy_normalized": None if final is None else final.deviation_energy_normalized,
                        "latency": latency,
                    })
    except KeyboardInterrupt:
        stopped_by = "interrupt"
    except BaseException as exc:
        error = exc
        stopped_by = f"error: {type(exc).__name__}: {exc}"
    finally:
        ticker_stop.set()
        outbox.release()  # a vision tick that raised published nothing
        if ticker is not None and ticker.is_alive():
            ticker.join()  # the ticker's last command goes out before the stop
        sys.setswitchinterval(switch_interval)
        cv2.setNumThreads(opencv_threads)
        if nice is not None:
            nice_threads([0], nice)
        try:
            report = parts.link.halt()
        except Exception as exc:  # the report below says the stop failed
            report = StopReport(ports=(), confirmed=(False,), errors=(f"halt failed: {exc}",))
        stop_evs = [event_payload("info" if error is None else "error", "stop", f"run stopped ({stopped_by})")]
        if report.all_confirmed:
            stop_evs.append(event_payload("info", "stop", "every robot confirmed D,0,0"))
        else:
            for e in report.errors:
                if e:
                    stop_evs.append(event_payload("error", "stop", f"stop not confirmed: {e}"))
        log_events(stop_evs)
        if rec is not None:
            rec.close(tick, clock.now(), stop_evs)
    if error is not None:
        raise error
    med, p99, mx = _quantiles(latencies)
    cmed, cp99, _ = _quantiles(capture_latencies)
    amed, ap99, _ = _quantiles(outbox.send_ages)
    stopped = [int(ids[k]) for k in range(n) if len(report.confirmed) == n and report.confirmed[k]]
    return LoopSummary(
        name=settings.name, agents=n, seed=settings.seed, d=settings.d, r=settings.r,
        dt=settings.vision_period, ticks=tick, command_ticks=command.k - command.skipped,
        sim_time=clock.now() - t0, wall_time=time.perf_counter() - wall0, final=final,
        convergence_time=conv.time, connected_time=connected.time, min_distance=closest,
        collisions=int(collisions), convergence_threshold=settings.convergence_threshold,
        latency_median=med, latency_p99=p99, latency_max=mx, capture_latency_median=cmed,
        capture_latency_p99=cp99, send_age_median=amed, send_age_p99=ap99,
        deadline_misses=vision.misses + command.misses, skipped_ticks=vision.skipped + command.skipped,
        robots_stopped=stopped, stop_confirmed=report.all_confirmed,
        stop_errors=[e for e in report.errors if e], link_lost_events=links.lost_events,
        stopped_by=stopped_by, dry_run=settings.dry_run, clock="simulated" if clock.simulated else "monotonic",
        recording=None if rec is None else str(rec.path), events=events_all,
    )
