"""The whole lab without hardware: emulated Khepera IIs on real pseudo-terminals in one emulated
world, two synthetic cameras that render that world, the real tracker and the real serial driver.

:func:`build_demo_rig` assembles the :class:`flocklab.loop.LabParts` and
:class:`flocklab.loop.LoopSettings` of a demo run from a scenario (``paper-7`` by default: its
``d``, ``r``, gains, rendez-vous, obstacles, vehicle and random start) and returns a
:class:`DemoRig`, a context manager that ends every emulator thread, pty and driver thread. The
experiment configuration (``flocklab run``) reuses it for its ``emulated`` robots and
``synthetic`` cameras.

The cameras see the world at each vision tick: their scene is built from
:meth:`robots.EmulatedWorld.poses` at the loop clock's time. On a simulated clock the world lives
on that clock (time moves only when the loop moves it, and the loop waits for every command's
delivery before it does), so a run is deterministic for its seed.

Faults (:class:`DemoFault`, scheduled on the run clock): a robot's link dropped and restored, a
camera that stops delivering, a robot occluded in both cameras (a disc held over it).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from calibration.camera import CameraModel
from flocklab import scenario as scen
from flocklab.clock import Clock, SimulatedClock
from flocklab.loop import DryLink, LabParts, LoopSettings, RobotLink
from flocklab.scenes import table_bounds, table_cameras, table_for
from robots.emulator_config import EmulatorConfig
from robots.emulator_fleet import EmulatorFleet
from robots.fleet import Fleet, FleetConfig
from robots.khepera import KheperaConfig
from robots.simulated import SimulatedFleet
from robots.world import EmulatedWorld
from vision.degrade import Degradations
from vision.frames import Frame
from vision.markers import MarkerConfig, default_markers
from vision.render import Renderer
from vision.scene import Occluder, Scene
from vision.synthetic_sources import synthetic_sources
from vision.tracker import Tracker, TrackerConfig

#: The kinds of robots a rig drives: emulated Khepera IIs on ptys, or robots moved by the model.
ROBOT_KINDS = ("emulated", "simulated")


@dataclass(frozen=True)
class DemoFault:
    """A fault at run-clock time ``at`` (s), lasting ``seconds`` (``None``: to the end).

    ``kind`` is ``"link"`` (robot ``target``'s link drops, and comes back after ``seconds``),
    ``"camera"`` (camera index ``target`` stops delivering) or ``"occlude"`` (robot id ``target``
    hidden from both cameras).
    """

    kind: str
    target: int
    at: float
    seconds: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("link", "camera", "occlude"):
            raise ValueError(f"demo fault kind {self.kind!r}: one of link, camera, occlude")

    def active(self, t: float) -> bool:
        """Whether the fault holds at ``t``."""
        return t >= self.at and (self.seconds is None or t < self.at + self.seconds)


class _Camera:
    """A synthetic source that a fault can switch off (it still consumes its scene, so the two
    cameras' shared scene stream stays in step)."""

    def __init__(self, source: Any) -> None:
        self.source = source
        self.camera = source.camera
        self.down = False

    def read(self) -> Frame | None:
        frame = self.source.read()
        return None if self.down else frame

    def close(self) -> None:
        self.source.close()


@dataclass
class DemoRig:
    """The assembled demo; ``with`` it to start and end every emulator, pty and thread.

    Attributes
    ----------
    parts, settings:
        What :func:`flocklab.loop.run_loop` takes.
    scenario:
        The scenario the mission, the controller and the start come from.
    world, emulators, fleet:
        The world, the emulated robots (pty side; ``None`` for simulated robots) and the robots'
        link: the driver's :class:`robots.Fleet` or a :class:`robots.simulated.SimulatedFleet`
        (``None`` in a dry run).
    cameras:
        The synthetic cameras' models.
    table:
        The table they see, ``(length along X, width along Y)``, metres.
    faults:
        The fault schedule.
    """

    parts: LabParts
    settings: LoopSettings
    scenario: scen.Scenario
    world: EmulatedWorld
    emulators: EmulatorFleet | None
    fleet: Fleet | SimulatedFleet | None
    cameras: tuple[Any, ...]
    markers: Any
    table: tuple[float, float]
    faults: tuple[DemoFault, ...] = ()
    occluders: list[Occluder] = field(default_factory=list)
    _links_down: set[int] = field(default_factory=set)
    _wrapped: list[_Camera] = field(default_factory=list)

    def __enter__(self) -> DemoRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Halt and close the driver, stop the emulators (their ptys and threads), close sources."""
        try:
            if self.fleet is not None:
                self.fleet.close()
        finally:
            if self.emulators is not None:
                self.emulators.stop()
            for cam in self._wrapped:
                cam.close()

    def truth(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The robots' true ids, positions (m) and headings (rad) now."""
        poses = self.world.poses()
        return np.asarray(self.settings.robot_ids), poses[:, :2], poses[:, 2]

    def on_vision(self, t: float) -> None:
        """Apply the fault schedule at run-clock time ``t`` (before the tick's frames)."""
        ids = list(self.settings.robot_ids)
        poses = None
        occluders = []
        for f in self.faults:
            on = f.active(t)
            if f.kind == "link" and self.emulators is not None:
                emu = self.emulators[f.target]
                if on and f.target not in self._links_down:
                    emu.lose_link()
                    self._links_down.add(f.target)
                elif not on and f.target in self._links_down:
                    emu.restore_link()
                    self._links_down.discard(f.target)
            elif f.kind == "camera":
                self._wrapped[f.target].down = on
            elif on:
                poses = self.world.poses() if poses is None else poses
                x, y = poses[ids.index(f.target), :2]
                occluders.append(Occluder((float(x), float(y)), 0.07, 0.15))
        self.occluders[:] = occluders

    def scenes(self, clock: Clock) -> Iterator[Scene]:
        """The scene the cameras see, at the clock's time, forever."""
        ids = np.asarray(self.settings.robot_ids, dtype=np.int64)
        obstacles = np.array([[ob.centre[0], ob.centre[1], ob.radius] for ob in self.scenario.obstacles],
                             dtype=float).reshape(-1, 3)
        bounds = table_bounds(self.table)
        while True:
            poses = self.world.poses()
            yield Scene(clock.now(), ids, poses[:, :2], poses[:, 2], obstacles=obstacles, bounds=bounds,
                        occluders=tuple(self.occluders))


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
    robots: str = "emulated",
    robot_ids: Sequence[int] | None = None,
    markers: MarkerConfig | None = None,
    cameras: Sequence[CameraModel] | None = None,
    table: tuple[float, float] | None = None,
    fleet_config: FleetConfig | None = None,
    vision_period: float = 0.1,
    command_period: float = 0.08,
) -> DemoRig:
    """Assemble the demo (the emulators are started, the driver's ports open).

    Parameters
    ----------
    clock:
        The loop's clock; on a :class:`flocklab.clock.SimulatedClock` the world lives on it.
    scenario:
        Mission, controller, vehicle and random start (default :func:`demo_scenario`).
    seconds:
        Duration of the run (``None``: until stopped).
    dry_run:
        Send nothing (the robots stay where they are; the commands are still computed).
    frames_every:
        Record the camera frames every this many vision ticks.
    faults:
        The fault schedule (``"link"`` faults need emulated robots).
    degradations:
        What the synthetic cameras do to their images (default: none).
    stale_after:
        Seconds after which a robot not seen is stopped.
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
        default :class:`robots.FleetConfig` over the scenario's robot model. On a simulated clock
        the watchdog is raised to 600 s: wall time there is not run time.
    vision_period, command_period:
        The loop's periods, s.
    """
    sc = scenario if scenario is not None else demo_scenario()
    n = sc.agents
    if robots not in ROBOT_KINDS:
        raise ValueError(f"demo rig: robots must be one of {ROBOT_KINDS}, got {robots!r}")
    ids = tuple(range(1, n + 1)) if robot_ids is None else tuple(int(i) for i in robot_ids)
    if len(ids) != n:
        raise ValueError(f"demo rig: {len(ids)} robot ids for the scenario's {n} robots")
    if markers is None:
        if max(ids) > 30:
            raise ValueError(f"demo rig: the built-in markers have ids 1..30, got robot id {max(ids)} (give markers)")
        markers = default_markers(max(ids))
    missing = sorted(set(ids) - set(markers.ids.tolist()))
    if missing:
        raise ValueError(f"demo rig: no marker for robot ids {missing}")
    if any(f.kind == "link" for f in faults) and robots != "emulated":
        raise ValueError("demo rig: link faults need emulated robots")
    model = sc.robot
    rng = np.random.default_rng(sc.seed)
    positions, headings = sc.start(rng)
    table = table_for(n) if table is None else (float(table[0]), float(table[1]))
    simulated = isinstance(clock, SimulatedClock)
    offset = [0.0]
    # On a simulated clock the world reads half a 10 ms tick ahead once it has started, so its
    # count of whole ticks never falls one short by rounding.
    world = EmulatedWorld(model=model, clock=lambda: clock.now() + offset[0])
    offset[0] = 0.5 * model.speed_period_s if simulated else 0.0
    poses = np.column_stack([positions, headings]).tolist()
    emulator = EmulatorConfig(model=model, seed=sc.seed)
    emulators = None
    fleet: Fleet | SimulatedFleet | None = None
    if robots == "emulated":
        emulators = EmulatorFleet(n, world=world, poses=poses, config=emulator)
        emulators.start()
    try:
        if robots == "simulated":
            fleet = SimulatedFleet(world, poses, config=emulator)
        elif not dry_run:
            config = fleet_config if fleet_config is not None else FleetConfig(
                robot=KheperaConfig(model=model), period=command_period)
            if simulated:
                config = replace(config, watchdog_timeout=max(config.watchdog_timeout, 600.0))
            fleet = Fleet(emulators.paths, config)  # type: ignore[union-attr]
        cameras = tuple(cameras) if cameras is not None else table_cameras(table)
        renderer = Renderer(markers, table=table, rng=sc.seed)
        start = Scene(0.0, np.asarray(ids), positions, headings)
        for cam in cameras:  # builds the renderer's per-camera floor now, not in the first tick
            renderer.render_exact(cam, start)
        mission = sc.make_mission()
        settings = LoopSettings(
            robot_ids=ids, nsb=sc.nsb_params(), rendezvous=mission.rendezvous,
            obstacles=mission.obstacles if sc.obstacles else None,
            obstacle_radii=tuple(ob.radius for ob in sc.obstacles) or None,
            vision_period=vision_period, command_period=command_period,
            duration=seconds, dry_run=dry_run, frames_every=frames_every, stale_after=stale_after,
            convergence_threshold=sc.convergence_threshold, collision_distance=model.diameter_m,
            name=f"demo-{sc.name}", seed=sc.seed)
        rig = DemoRig(parts=None, settings=settings, scenario=sc, world=world, emulators=emulators,  # type: ignore[arg-type]
                      fleet=fleet, cameras=cameras, markers=markers, table=table, faults=tuple(faults))
        sources = synthetic_sources(renderer, cameras, rig.scenes(clock), degradations, rng=sc.seed)
        rig._wrapped = [_Camera(s) for s in sources]
        tracker = Tracker(cameras, markers, TrackerConfig(period_s=settings.vision_period))
        link: RobotLink = DryLink(n) if dry_run or fleet is None else fleet
        rig.parts = LabParts(sources=rig._wrapped, tracker=tracker, vehicle=sc.make_vehicle(), link=link,
                             truth=rig.truth, on_vision=rig.on_vision)
        return rig
    except BaseException:
        if fleet is not None:
            fleet.close()
        if emulators is not None:
            emulators.stop()
        raise
