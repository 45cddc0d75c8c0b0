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

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flocklab import scenario as scen
from flocklab.clock import Clock, SimulatedClock
from flocklab.loop import DryLink, LabParts, LoopSettings
from flocklab.scenes import table_bounds
from robots.emulator_config import EmulatorConfig
from robots.emulator_fleet import EmulatorFleet
from robots.fleet import Fleet, FleetConfig
from robots.khepera import KheperaConfig
from robots.world import EmulatedWorld
from vision.degrade import Degradations
from vision.frames import Frame
from vision.markers import default_markers
from vision.render import Renderer
from vision.rig import synthetic_rig
from vision.scene import Occluder, Scene
from vision.synthetic_sources import synthetic_sources
from vision.tracker import Tracker, TrackerConfig

#: Table of the 7-robot demo, (length along X, width along Y), m; larger fleets get a larger one.
BASE_TABLE_M = (1.6, 1.0)
BASE_ROBOTS = 7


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


def table_for(robots: int) -> tuple[float, float]:
    """The demo table for ``robots`` robots: the 7-robot table grown so the area per robot stays."""
    grow = max(1.0, math.sqrt(robots / BASE_ROBOTS))
    return (BASE_TABLE_M[0] * grow, BASE_TABLE_M[1] * grow)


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
        The emulated world, the emulated robots (pty side) and the driver (``None`` in a dry run).
    cameras:
        The synthetic cameras' models.
    faults:
        The fault schedule.
    """

    parts: LabParts
    settings: LoopSettings
    scenario: scen.Scenario
    world: EmulatedWorld
    emulators: EmulatorFleet
    fleet: Fleet | None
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
            if f.kind == "link":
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
    """
    sc = scenario if scenario is not None else demo_scenario()
    n = sc.agents
    if not 1 <= n <= 30:
        raise ValueError(f"demo: 1..30 robots (the built-in markers), got {n}")
    model = sc.robot
    rng = np.random.default_rng(sc.seed)
    positions, headings = sc.start(rng)
    table = table_for(n)
    simulated = isinstance(clock, SimulatedClock)
    offset = [0.0]
    # On a simulated clock the world reads half a 10 ms tick ahead once it has started, so its
    # count of whole ticks never falls one short by rounding.
    world = EmulatedWorld(model=model, clock=lambda: clock.now() + offset[0])
    offset[0] = 0.5 * model.speed_period_s if simulated else 0.0
    poses = np.column_stack([positions, headings]).tolist()
    emulators = EmulatorFleet(n, world=world, poses=poses, config=EmulatorConfig(model=model, seed=sc.seed))
    emulators.start()
    fleet = None
    try:
        if not dry_run:
            fleet = Fleet(emulators.paths, FleetConfig(
                robot=KheperaConfig(model=model), period=0.08,
                watchdog_timeout=600.0 if simulated else 0.5, lost_after=1.0))
        markers = default_markers(n)
        ids = tuple(int(i) for i in markers.ids)
        cameras = synthetic_rig(table=table, height=2.0 * max(1.0, table[0] / BASE_TABLE_M[0]))
        renderer = Renderer(markers, table=table, rng=sc.seed)
        start = Scene(0.0, np.asarray(ids), positions, headings)
        for cam in cameras:  # builds the renderer's per-camera floor now, not in the first tick
            renderer.render_exact(cam, start)
        mission = sc.make_mission()
        settings = LoopSettings(
            robot_ids=ids, nsb=sc.nsb_params(), rendezvous=mission.rendezvous,
            obstacles=mission.obstacles if sc.obstacles else None,
            obstacle_radii=tuple(ob.radius for ob in sc.obstacles) or None,
            duration=seconds, dry_run=dry_run, frames_every=frames_every, stale_after=stale_after,
            convergence_threshold=sc.convergence_threshold, collision_distance=model.diameter_m,
            name=f"demo-{sc.name}", seed=sc.seed)
        rig = DemoRig(parts=None, settings=settings, scenario=sc, world=world, emulators=emulators,  # type: ignore[arg-type]
                      fleet=fleet, cameras=cameras, markers=markers, table=table, faults=tuple(faults))
        sources = synthetic_sources(renderer, cameras, rig.scenes(clock), degradations, rng=sc.seed)
        rig._wrapped = [_Camera(s) for s in sources]
        tracker = Tracker(cameras, markers, TrackerConfig(period_s=settings.vision_period))
        rig.parts = LabParts(sources=rig._wrapped, tracker=tracker, vehicle=sc.make_vehicle(),
                             link=fleet if fleet is not None else DryLink(n), truth=rig.truth,
                             on_vision=rig.on_vision)
        return rig
    except BaseException:
        if fleet is not None:
            fleet.close()
        emulators.stop()
        raise
