"""Many emulated Khepera IIs in one shared world, each on its own pseudo-terminal.

The robots of a fleet move in one :class:`~robots.world.EmulatedWorld`, so they see one another
with their proximity sensors; their stable links live in one directory (``khepera00``,
``khepera01``, ...), as a lab's ``/dev/rfcomm0``, ``/dev/rfcomm1``, ... do.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import replace
from pathlib import Path

from robots.emulator import KheperaEmulator
from robots.emulator_config import EmulatorConfig, Faults
from robots.errors import EmulatorError
from robots.world import EmulatedWorld

__all__ = ["EmulatorFleet"]


class EmulatorFleet:
    """Many emulated robots in one shared world, each on its own pseudo-terminal.

    Parameters
    ----------
    count:
        Number of robots.
    world:
        The shared world; a new :class:`EmulatedWorld` when None.
    poses:
        Start poses ``(x, y, theta)`` (metres, radians); by default a row along x, 0.2 m apart.
    config:
        Template for every robot (its ``name``, ``pose`` and ``seed`` are replaced per robot:
        ``khepera00``, ``khepera01``, ...; seeds ``seed + k`` when a seed is given).
    faults:
        Initial faults of every robot (each robot gets its own copy).
    link_dir:
        Directory holding all links; a fresh temporary directory when None.
    """

    def __init__(
        self,
        count: int,
        *,
        world: EmulatedWorld | None = None,
        poses: Sequence[Sequence[float]] | None = None,
        config: EmulatorConfig | None = None,
        faults: Faults | None = None,
        link_dir: str | None = None,
    ) -> None:
        if count < 1:
            raise EmulatorError(f"count: need at least one robot, got {count}")
        if poses is not None and len(poses) != count:
            raise EmulatorError(f"poses: {len(poses)} poses for {count} robots")
        template = config or EmulatorConfig()
        self.world = world if world is not None else EmulatedWorld(model=template.model)
        self._own_dir = link_dir is None
        self._dir = Path(link_dir or tempfile.mkdtemp(prefix="flocklab-fleet-"))
        self.emulators: list[KheperaEmulator] = []
        for k in range(count):
            pose = tuple(float(c) for c in poses[k]) if poses is not None else (0.2 * k, 0.0, 0.0)
            robot = replace(
                template,
                name=f"khepera{k:02d}",
                pose=pose,
                link_dir=str(self._dir),
                seed=None if template.seed is None else template.seed + k,
            )
            self.emulators.append(KheperaEmulator(robot, self.world, faults=faults))

    def start(self) -> list[str]:
        """Start every robot; return their stable paths. Stops those started if one fails."""
        try:
            for emulator in self.emulators:
                emulator.start()
        except BaseException:
            self.stop()
            raise
        return self.paths

    def stop(self) -> None:
        """Stop every robot and remove the links."""
        for emulator in self.emulators:
            emulator.stop()
        if self._own_dir:
            shutil.rmtree(self._dir, ignore_errors=True)

    @property
    def paths(self) -> list[str]:
        """The stable paths, in robot order."""
        return [e.path for e in self.emulators]

    def __len__(self) -> int:
        return len(self.emulators)

    def __getitem__(self, k: int) -> KheperaEmulator:
        return self.emulators[k]

    def __iter__(self) -> Iterator[KheperaEmulator]:
        return iter(self.emulators)

    def __enter__(self) -> EmulatorFleet:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
