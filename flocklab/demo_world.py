"""The demo's stand-ins for hardware: emulated Khepera IIs on pseudo-terminals moving in one world
(or simulated ones, moved by the model with no pty), and the synthetic cameras that render that
world (the robots move, the cameras then see them), with the demo's fault schedule.

:class:`DemoWorld` is the same object whether it runs inside the lab process (``world="inline"``,
the simulated clock's deterministic path) or in a process of its own (``world="process"``,
:mod:`flocklab.world_process`), so both paths render the same scenes with the same noise.

Frames and units: world frame, metres, radians; times in seconds on the run clock.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from calibration.camera import CameraModel
from flocklab import scenario as scen
from flocklab.scenes import TABLE_M, TABLE_ROBOTS, table_bounds, table_cameras, table_for
from robots.emulator_config import EmulatorConfig
from robots.emulator_fleet import EmulatorFleet
from robots.simulated import SimulatedFleet
from robots.world import EmulatedWorld
from vision.degrade import Degradations
from vision.errors import MarkerConfigError
from vision.markers import MarkerConfig, default_markers
from vision.render import Renderer
from vision.scene import Occluder, Scene
from vision.synthetic_sources import synthetic_sources

#: Table of the 7-robot demo, (length along X, width along Y), m; larger fleets get a larger one.
BASE_TABLE_M = TABLE_M
BASE_ROBOTS = TABLE_ROBOTS

#: The kinds of robots a demo world holds: emulated Khepera IIs on ptys, or robots moved by the model.
ROBOT_KINDS = ("emulated", "simulated")


@dataclass(frozen=True)
class DemoFault:
    """A fault ``at`` seconds after the run's first vision tick, lasting ``seconds`` (``None``: to
    the end).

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


@dataclass(frozen=True)
class DemoLayout:
    """What the demo's cameras see and how: the table ``(length along X, width along Y)`` (m), the
    robots' marker ids (link order), the markers they wear and the calibrated synthetic cameras."""

    table: tuple[float, float]
    ids: tuple[int, ...]
    markers: MarkerConfig
    cameras: tuple[CameraModel, ...]


def demo_layout(robots: int, *, ids: Sequence[int] | None = None, markers: MarkerConfig | None = None,
                cameras: Sequence[CameraModel] | None = None, table: tuple[float, float] | None = None) -> DemoLayout:
    """The layout of a demo of ``robots`` robots; each part defaults to the demo's own: ids ``1..N``,
    the built-in markers, :func:`flocklab.scenes.table_for` the robots and the two cameras of
    :func:`flocklab.scenes.table_cameras` over that table.

    Raises
    ------
    ValueError
        Ids that are not one per robot, or without a marker.
    """
    ids = tuple(range(1, robots + 1)) if ids is None else tuple(int(i) for i in ids)
    if len(ids) != robots or len(set(ids)) != robots:
        raise ValueError(f"demo: {robots} robots need {robots} distinct ids, got {list(ids)}")
    if markers is None:
        try:
            markers = default_markers(max(ids))
        except MarkerConfigError as exc:
            raise ValueError(f"demo: robot id {max(ids)}: {exc} (give markers)") from None
    missing = sorted(set(ids) - set(markers.ids.tolist()))
    if missing:
        raise ValueError(f"demo: no marker for robot ids {missing} ({markers.source})")
    table = table_for(robots) if table is None else (float(table[0]), float(table[1]))
    cams = tuple(cameras) if cameras is not None else table_cameras(table)
    return DemoLayout(table=table, ids=ids, markers=markers, cameras=cams)


class DemoWorld:
    """The emulated robots and the cameras that see them.

    Parameters
    ----------
    scenario:
        Number of robots, robot model, random start (its seed), obstacles.
    clock:
        Run-clock seconds now: the world moves on it and the scenes carry its time.
    simulated:
        The clock is simulated: the world then reads half a 10 ms tick ahead once it has started,
        so its count of whole ticks never falls one short by rounding.
    faults:
        The fault schedule, applied by :meth:`apply_faults` (``"link"`` faults need emulated robots).
    degradations:
        What the cameras do to their images (default: none).
    layout:
        Table, robot ids, markers and cameras (default: :func:`demo_layout` of the scenario's robots).
    robots:
        ``"emulated"`` (:attr:`emulators` on ptys) or ``"simulated"`` (:attr:`simulated`, a
        :class:`robots.simulated.SimulatedFleet` the lab commands directly).
    """

    def __init__(self, scenario: scen.Scenario, *, clock: Callable[[], float], simulated: bool,
                 faults: Sequence[DemoFault] = (), degradations: Degradations | None = None,
                 layout: DemoLayout | None = None, robots: str = "emulated") -> None:
        sc = scenario
        n = sc.agents
        model = sc.robot
        if robots not in ROBOT_KINDS:
            raise ValueError(f"demo: robots must be one of {ROBOT_KINDS}, got {robots!r}")
        if robots != "emulated" and any(f.kind == "link" for f in faults):
            raise ValueError("demo: link faults need emulated robots")
        positions, headings = sc.start(np.random.default_rng(sc.seed))
        lay = layout if layout is not None else demo_layout(n)
        self.table, self.markers, self.cameras = lay.table, lay.markers, lay.cameras
        self.ids = np.asarray(lay.ids, dtype=np.int64)
        self.faults = tuple(faults)
        self.occluders: list[Occluder] = []
        self.camera_down = [False] * len(self.cameras)
        self._links_down: set[int] = set()
        self._obstacles = np.array([[ob.centre[0], ob.centre[1], ob.radius] for ob in sc.obstacles],
                                   dtype=float).reshape(-1, 3)
        self._bounds = table_bounds(self.table)
        offset = [0.0]
        self._now = clock
        self.world = EmulatedWorld(model=model, clock=lambda: clock() + offset[0])
        offset[0] = 0.5 * model.speed_period_s if simulated else 0.0
        poses = np.column_stack([positions, headings]).tolist()
        config = EmulatorConfig(model=model, seed=sc.seed)
        self.emulators: EmulatorFleet | None = None
        self.simulated: SimulatedFleet | None = None
        if robots == "emulated":
            self.emulators = EmulatorFleet(n, world=self.world, poses=poses, config=config)
        else:
            self.simulated = SimulatedFleet(self.world, poses, config=config)
        renderer = Renderer(self.markers, table=self.table, rng=sc.seed)
        start = Scene(0.0, self.ids, positions, headings)
        for cam in self.cameras:  # builds the renderer's per-camera floor now, not in the first tick
            renderer.render_exact(cam, start)
        self.sources = synthetic_sources(renderer, self.cameras, self.scenes(), degradations, rng=sc.seed)

    def start(self) -> list[str]:
        """Start the emulated robots; their stable pty paths, in robot order (none when simulated)."""
        return self.emulators.start() if self.emulators is not None else []

    def stop(self) -> None:
        """Stop the robots (the emulators' ptys and threads) and the cameras."""
        try:
            if self.emulators is not None:
                self.emulators.stop()
            if self.simulated is not None:
                self.simulated.halt()
        finally:
            for source in self.sources:
                source.close()

    def truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The robots' true ids, positions (m) and headings (rad) now."""
        poses = self.world.poses()
        return self.ids, poses[:, :2], poses[:, 2]

    def apply_faults(self, t: float) -> None:
        """Apply the fault schedule at run-clock time ``t`` (before the tick's frames)."""
        ids = self.ids.tolist()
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
                self.camera_down[f.target] = on
            elif on:
                poses = self.world.poses() if poses is None else poses
                x, y = poses[ids.index(f.target), :2]
                occluders.append(Occluder((float(x), float(y)), 0.07, 0.15))
        self.occluders[:] = occluders

    def scenes(self) -> Iterator[Scene]:
        """The scene the cameras see, at the clock's time, forever."""
        while True:
            poses = self.world.poses()
            yield Scene(self._now(), self.ids, poses[:, :2], poses[:, 2], obstacles=self._obstacles,
                        bounds=self._bounds, occluders=tuple(self.occluders))
