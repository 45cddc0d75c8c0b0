"""The whole lab without hardware: emulated Khepera IIs on real pseudo-terminals in one emulated
world, two synthetic cameras that render that world, the real tracker and the real serial driver.
Or simulated robots: the same world and cameras, the robots moved by the model with no pty
(:class:`robots.simulated.SimulatedFleet`), the same loop.

:func:`build_demo_rig` assembles the :class:`flocklab.loop.LabParts` and
:class:`flocklab.loop.LoopSettings` of a demo run from a scenario (``paper-7`` by default: its
``d``, ``r``, gains, rendez-vous, obstacles, vehicle and random start) and returns a
:class:`DemoRig`, a context manager that ends every emulator, pty, driver thread and the world
process. The experiment configuration (``flocklab run``) reuses it for its ``emulated`` and
``simulated`` robots and ``synthetic`` cameras, with the file's cameras, table, markers, robot ids,
periods and link settings as keyword options.

Where the world runs (``world=``): the stand-ins for hardware (:class:`flocklab.demo_world.DemoWorld`,
the emulated robots and the renderer) run

- ``"process"`` (the default in real time): in a second process (:mod:`flocklab.world_process`),
  so the lab process holds only what the lab's PC runs: frames arrive from "cameras" through
  shared memory with their capture and delivery times, commands leave over the ptys;
- ``"inline"`` (the default, and the only choice, on a simulated clock and for simulated robots): in the lab process. The
  world lives on the simulated clock (time moves only when the loop moves it, and the loop waits
  for every command's delivery before it does), so a run is deterministic for its seed.

Either way the same :func:`flocklab.loop.run_loop` runs it. The cameras see the world at each
vision tick: their scene is built from :meth:`robots.EmulatedWorld.poses` at that time.

Faults (:class:`DemoFault`, scheduled on the run clock): a robot's link dropped and restored, a
camera that stops delivering, a robot occluded in both cameras (a disc held over it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from flocklab import scenario as scen
from flocklab.clock import Clock, SimulatedClock
from calibration.camera import CameraModel
from flocklab.demo_world import BASE_ROBOTS, BASE_TABLE_M, ROBOT_KINDS, DemoFault, DemoWorld, demo_layout, table_for
from flocklab.loop import DryLink, LabParts, LoopSettings, RobotLink
from flocklab.world_process import RemoteEmulators, SharedFrameSource, WorldProcess
from robots.emulator_fleet import EmulatorFleet
from robots.fleet import Fleet, FleetConfig
from robots.khepera import KheperaConfig
from robots.simulated import SimulatedFleet
from robots.world import EmulatedWorld
from vision.degrade import Degradations
from vision.frames import Frame
from vision.markers import MarkerConfig
from vision.tracker import Tracker, TrackerConfig

#: ``SCHED_FIFO`` priorities of a real-time demo's threads that sleep almost all the time: the
#: emulated robots (hardware stand-ins) above the command ticker above the driver's robot threads
#: (each ticker tick wakes every one of them).
ROBOT_PRIORITY, TICKER_PRIORITY, DRIVER_PRIORITY = 40, 30, 20
#: Nice values of its threads that compute for milliseconds (the loop's vision tick, the world's
#: renderer): preferred to busy processes, without keeping the kernel's workers off a processor.
VISION_NICE, RENDER_NICE = -10, -10

__all__ = ["BASE_ROBOTS", "BASE_TABLE_M", "DemoFault", "DemoRig", "build_demo_rig", "command_jitter", "demo_scenario",
           "table_for"]


class _Camera:
    """A synthetic source of the inline world that a fault can switch off (it still consumes its
    scene, so the two cameras' shared scene stream stays in step)."""

    def __init__(self, world: DemoWorld, index: int) -> None:
        self.source = world.sources[index]
        self.camera = self.source.camera
        self._world, self._index = world, index
        self.render_s: list[float] = []
        """Seconds each read spent rendering."""

    def read(self) -> Frame | None:
        t = time.perf_counter()
        frame = self.source.read()
        self.render_s.append(time.perf_counter() - t)
        return None if self._world.camera_down[self._index] else frame

    def close(self) -> None:
        self.source.close()


@dataclass
class DemoRig:
    """The assembled demo; ``with`` it to start and end every emulator, pty, thread and process.

    Attributes
    ----------
    parts, settings:
        What :func:`flocklab.loop.run_loop` takes.
    scenario:
        The scenario the mission, the controller and the start come from.
    fleet:
        The robots' link: the driver's :class:`robots.Fleet` (emulated robots) or the
        :class:`robots.simulated.SimulatedFleet` (simulated ones); ``None`` in a dry run.
    cameras, markers, table:
        The synthetic cameras' models, the markers the robots wear, the table (m).
    faults:
        The fault schedule.
    inline:
        The world when it runs in this process (``world="inline"``), else ``None``.
    process:
        The world process's handle (``world="process"``), else ``None``.
    """

    parts: LabParts
    settings: LoopSettings
    scenario: scen.Scenario
    fleet: Fleet | SimulatedFleet | None
    cameras: tuple[Any, ...]
    markers: Any
    table: tuple[float, float]
    faults: tuple[DemoFault, ...] = ()
    inline: DemoWorld | None = None
    process: WorldProcess | None = None
    _closed: bool = field(default=False, repr=False)
    _t0: float | None = field(default=None, repr=False)

    def __enter__(self) -> DemoRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def world_mode(self) -> str:
        """``"inline"`` or ``"process"``."""
        return "inline" if self.inline is not None else "process"

    @property
    def world(self) -> EmulatedWorld | None:
        """The emulated world of the inline world (``None`` when it runs in its own process)."""
        return None if self.inline is None else self.inline.world

    @property
    def emulators(self) -> EmulatorFleet | RemoteEmulators | None:
        """The emulated robots: each one's ``received`` command lines (also from the world process);
        ``None`` for simulated robots."""
        if self.inline is not None:
            return self.inline.emulators
        assert self.process is not None
        return RemoteEmulators(self.process, len(self.settings.robot_ids))

    def close(self) -> None:
        """Halt and close the driver, then end the world (its emulators, ptys, threads, process)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.fleet is not None:
                self.fleet.close()
        finally:
            if self.inline is not None:
                self.inline.stop()
            if self.process is not None:
                self.process.close()

    def render_seconds(self) -> list[float]:
        """Seconds each vision tick spent rendering both cameras so far (in the world process: its
        whole answer to the trigger, faults and truth included)."""
        if self.process is not None:
            return list(self.process.render_s)
        cams = [c.render_s for c in self.parts.sources if isinstance(c, _Camera)]
        return [sum(r) for r in zip(*cams, strict=False)]

    def command_arrivals(self) -> list[np.ndarray]:
        """For each robot, ``time.monotonic()`` (s) of every ``D`` command it received, oldest first:
        when its last byte arrived at the robot (the emulator, in whichever process it runs)."""
        return [np.array([r.t for r in emu.received if r.command is not None and r.command.letter == "D"])
                for emu in self.emulators or ()]

    def truth(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The robots' true ids, positions (m) and headings (rad): now (inline), or at the latest
        frames' capture (world process)."""
        if self.inline is not None:
            return self.inline.truth()
        assert self.process is not None
        return np.asarray(self.settings.robot_ids), self.process.truth_xy, self.process.truth_theta

    def on_vision(self, t: float) -> None:
        """Before the tick's frames at run-clock time ``t``: apply the fault schedule (inline), or
        trigger the world process's cameras (which apply it there). The schedule counts from the
        run's first vision tick."""
        if self._t0 is None:
            self._t0 = t
        if self.inline is not None:
            self.inline.apply_faults(t - self._t0)
        elif self.process is not None:
            self.process.trigger(t - self._t0)


def command_jitter(arrivals: Sequence[np.ndarray], period: float) -> tuple[float | None, float | None]:
    """Median and 99th percentile (s) of the robot-side command jitter: ``|interval - period|``
    between consecutive ``D`` commands arriving at each robot, the final stop left out; ``None``
    when no robot received four commands.

    >>> import numpy as np
    >>> from flocklab.demo_rig import command_jitter
    >>> med, p99 = command_jitter([np.array([0.0, 0.08, 0.161, 0.24, 0.25])], 0.08)
    >>> round(med * 1e3, 3), round(p99 * 1e3, 3)
    (1.0, 1.0)
    """
    gaps = [np.abs(np.diff(a[:-1]) - period) for a in arrivals if len(a) > 3]
    if not gaps:
        return None, None
    j = np.concatenate(gaps)
    return float(np.median(j)), float(np.quantile(j, 0.99))


def demo_scenario(robots: int = 7, *, obstacles: Sequence[tuple[float, float, float]] = (),
                  moving_rendezvous: tuple[float, float] | None = None, seed: int = 0,
                  base: str = "paper-7") -> scen.Scenario:
    """The scenario of a demo: ``base`` (the paper's 7 robots) with the demo's options."""
    sc = scen.load(base)
    return scen.with_overrides(
        sc, agents=robots, seed=seed,
        obstacles=tuple(scen.Obstacle((x, y), rad) for x, y, rad in obstacles) if obstacles else None,
        rendezvous_velocity=moving_rendezvous)


def build_demo_rig(
    clock: Clock,
    *,
    scenario: scen.Scenario | None = None,
    seconds: float | None = 40.0,
    dry_run: bool = False,
    frames_every: int | None = None,
    faults: Sequence[DemoFault] = (),
    degradations: Degradations | None = None,
    stale_after: float = 0.25,
    world: str | None = None,
    robots: str = "emulated",
    robot_ids: Sequence[int] | None = None,
    markers: MarkerConfig | None = None,
    cameras: Sequence[CameraModel] | None = None,
    table: tuple[float, float] | None = None,
    fleet_config: FleetConfig | None = None,
    vision_period: float = 0.1,
    command_period: float = 0.08,
    realtime: bool = True,
) -> DemoRig:
    """Assemble the demo (the emulators are started, the driver's ports open).

    Parameters
    ----------
    clock:
        The loop's clock; on a :class:`flocklab.clock.SimulatedClock` the emulated world lives on it.
    scenario:
        Mission, controller, vehicle and random start (default :func:`demo_scenario`).
    seconds:
        Duration of the run (``None``: until stopped).
    dry_run:
        Send nothing (the robots stay where they are; the commands are still computed).
    frames_every:
        Record the camera frames every this many vision ticks.
    faults:
        The fault schedule.
    degradations:
        What the synthetic cameras do to their images (default: none).
    stale_after:
        Seconds after which a robot not seen is stopped.
    world:
        Where the emulated robots and the renderer run: ``"process"`` (a second process; real time
        and emulated robots only) or ``"inline"`` (this process). ``None``: ``"process"`` for
        emulated robots in real time, else ``"inline"``.
    robots:
        ``"emulated"`` (Khepera II emulators on pseudo-terminals, through the real driver) or
        ``"simulated"`` (:class:`robots.simulated.SimulatedFleet`: the model moves them, no link).
    robot_ids:
        Marker ids of the robots in link order (default ``1..N``); ``markers`` must hold them.
    markers:
        What the robots wear (default: the built-in set for the largest id).
    cameras:
        The synthetic cameras' calibrations, world poses included (default: ``cam0`` and ``cam1``
        of :func:`flocklab.scenes.table_cameras` over the table).
    table:
        The table the cameras render, ``(length along X, width along Y)``, metres (default:
        :func:`flocklab.scenes.table_for` the number of robots).
    fleet_config:
        The driver's settings (serial framing, timeouts, watchdog, lost-after) of emulated robots;
        default :class:`robots.FleetConfig` over the scenario's robot model at ``command_period``.
        On a simulated clock the watchdog is raised to 600 s (wall time there is not run time)
        and the commands are not written ahead (the loop waits for their delivery anyway).
    vision_period, command_period:
        The loop's periods, s.
    realtime:
        In real time, where the system allows it (Linux, ``CAP_SYS_NICE``): the emulated robots'
        threads, the command ticker and the driver's robot threads run on ``SCHED_FIFO``, the
        loop's vision tick and the world's renderer at a lower nice value (:mod:`robots.realtime`),
        so the command period holds on a busy machine. Refused, they keep the ordinary policy
        (the loop logs why).

    Raises
    ------
    ValueError
        Bad robot count, ids, markers, ``robots`` or ``world``.
    flocklab.world_process.WorldProcessError
        The world process did not start.
    """
    sc = scenario if scenario is not None else demo_scenario()
    n = sc.agents
    if robots not in ROBOT_KINDS:
        raise ValueError(f"demo: robots must be one of {ROBOT_KINDS}, got {robots!r}")
    simulated = isinstance(clock, SimulatedClock) or clock.simulated
    mode = world if world is not None else ("inline" if simulated or robots == "simulated" else "process")
    if mode not in ("inline", "process"):
        raise ValueError(f"demo: world = {mode!r}: 'process' or 'inline'")
    if mode == "process" and simulated:
        raise ValueError("demo: world = 'process' needs real time (the simulated clock keeps the world inline)")
    if mode == "process" and robots == "simulated":
        raise ValueError("demo: world = 'process' needs emulated robots (simulated ones are commanded in this process)")
    layout = demo_layout(n, ids=robot_ids, markers=markers, cameras=cameras, table=table)
    mission = sc.make_mission()
    settings = LoopSettings(
        robot_ids=layout.ids, nsb=sc.nsb_params(), rendezvous=mission.rendezvous,
        obstacles=mission.obstacles if sc.obstacles else None,
        obstacle_radii=tuple(ob.radius for ob in sc.obstacles) or None,
        vision_period=vision_period, command_period=command_period,
        duration=seconds, dry_run=dry_run, frames_every=frames_every, stale_after=stale_after,
        convergence_threshold=sc.convergence_threshold, collision_distance=sc.robot.diameter_m,
        name=f"demo-{sc.name}", seed=sc.seed,
        ticker_priority=TICKER_PRIORITY if realtime and not simulated else None,
        vision_nice=VISION_NICE if realtime and not simulated else None)
    rig = DemoRig(parts=None, settings=settings, scenario=sc, fleet=None,  # type: ignore[arg-type]
                  cameras=layout.cameras, markers=layout.markers, table=layout.table, faults=tuple(faults))
    try:
        sources: list[Any]
        if mode == "inline":
            rig.inline = DemoWorld(sc, clock=clock.now, simulated=simulated, faults=faults, degradations=degradations,
                                   layout=layout, robots=robots)
            paths = rig.inline.start()
            sources = [_Camera(rig.inline, k) for k in range(len(layout.cameras))]
        else:
            rig.process = WorldProcess(sc, start=clock.to_monotonic(0.0), faults=faults,  # type: ignore[attr-defined]
                                       degradations=degradations, frame_timeout=settings.vision_period, layout=layout,
                                       robot_priority=ROBOT_PRIORITY if realtime else None,
                                       render_nice=RENDER_NICE if realtime else None)
            paths = rig.process.paths
            sources = [SharedFrameSource(rig.process, k) for k in range(len(layout.cameras))]
        if robots == "simulated":
            rig.fleet = rig.inline.simulated  # type: ignore[union-attr]
        elif not dry_run:
            config = fleet_config if fleet_config is not None else FleetConfig(
                robot=KheperaConfig(model=sc.robot), period=command_period)
            if simulated:
                # Wall time is not run time there, and the loop waits for every delivery before
                # the clock moves: writing ahead of the robots' threads buys nothing and costs the
                # loop's thread one write per robot.
                config = replace(config, watchdog_timeout=max(config.watchdog_timeout, 600.0), write_ahead=False)
            elif realtime and config.thread_priority is None:
                config = replace(config, thread_priority=DRIVER_PRIORITY)
            rig.fleet = Fleet(paths, config)
        tracker = Tracker(layout.cameras, layout.markers, TrackerConfig(period_s=settings.vision_period))
        link: RobotLink = DryLink(n) if dry_run or rig.fleet is None else rig.fleet
        rig.parts = LabParts(sources=sources, tracker=tracker, vehicle=sc.make_vehicle(), link=link,
                             truth=rig.truth, on_vision=rig.on_vision)
        return rig
    except BaseException:
        rig.close()
        raise
