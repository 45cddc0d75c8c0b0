"""The demo's stand-ins for hardware: emulated Khepera IIs on pseudo-terminals moving in one world,
and the two synthetic cameras that render that world (the emulator moves the robots, the cameras
then see them), with the demo's fault schedule.

:class:`DemoWorld` is the same object whether it runs inside the lab process (``world="inline"``,
the simulated clock's deterministic path) or in a process of its own (``world="process"``,
:mod:`flocklab.world_process`), so both paths render the same scenes with the same noise.

Frames and units: world frame, metres, radians; times in seconds on the run clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flocklab import scenario as scen
from flocklab.scenes import table_bounds
from robots.emulator_config import EmulatorConfig
from robots.emulator_fleet import EmulatorFleet
from robots.world import EmulatedWorld
from vision.degrade import Degradations
from vision.markers import MarkerConfig, default_markers
from vision.render import Renderer
from vision.rig import synthetic_rig
from vision.scene import Occluder, Scene
from vision.synthetic_sources import synthetic_sources

#: Table of the 7-robot demo, (length along X, width along Y), m; larger fleets get a larger one.
BASE_TABLE_M = (1.6, 1.0)
BASE_ROBOTS = 7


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


def table_for(robots: int) -> tuple[float, float]:
    """The demo table for ``robots`` robots: the 7-robot table grown so the area per robot stays."""
    grow = max(1.0, math.sqrt(robots / BASE_ROBOTS))
    return (BASE_TABLE_M[0] * grow, BASE_TABLE_M[1] * grow)


def demo_layout(robots: int) -> tuple[tuple[float, float], MarkerConfig, tuple[Any, ...]]:
    """The table (m), the built-in markers and the two calibrated synthetic cameras of a demo."""
    table = table_for(robots)
    cameras = synthetic_rig(table=table, height=2.0 * max(1.0, table[0] / BASE_TABLE_M[0]))
    return table, default_markers(robots), cameras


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
        The fault schedule, applied by :meth:`apply_faults`.
    degradations:
        What the cameras do to their images (default: none).
    """

    def __init__(self, scenario: scen.Scenario, *, clock: Callable[[], float], simulated: bool,
                 faults: Sequence[DemoFault] = (), degradations: Degradations | None = None) -> None:
        sc = scenario
        n = sc.agents
        model = sc.robot
        positions, headings = sc.start(np.random.default_rng(sc.seed))
        self.table, self.markers, self.cameras = demo_layout(n)
        self.ids = np.asarray(self.markers.ids, dtype=np.int64)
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
        self.emulators = EmulatorFleet(n, world=self.world, poses=poses,
                                       config=EmulatorConfig(model=model, seed=sc.seed))
        renderer = Renderer(self.markers, table=self.table, rng=sc.seed)
        start = Scene(0.0, self.ids, positions, headings)
        for cam in self.cameras:  # builds the renderer's per-camera floor now, not in the first tick
            renderer.render_exact(cam, start)
        self.sources = synthetic_sources(renderer, self.cameras, self.scenes(), degradations, rng=sc.seed)

    def start(self) -> list[str]:
        """Start the emulated robots; their stable pty paths, in robot order."""
        return self.emulators.start()

    def stop(self) -> None:
        """Stop the emulated robots (their ptys and threads) and the cameras."""
        try:
            self.emulators.stop()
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
            if f.kind == "link":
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
