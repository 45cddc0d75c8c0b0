"""What every fleet controller takes and returns, as plain data a recorder can log.

Frames and units: positions and velocities are in the world frame, metres and metres per second;
time in seconds. Arrays hold one row per robot, ``(N, l)`` with ``l`` = 2 or 3.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from control.neighbours import RangePairs


class TaskKind(IntEnum):
    """Codes of the elementary NSB tasks, as stored in :attr:`ControlOutput.tasks`."""

    NONE = -1
    LATTICE = 0
    RENDEZVOUS = 1
    OBSTACLE = 2


@dataclass(frozen=True)
class Rendezvous:
    """A rendez-vous point, fixed or moving at constant velocity.

    Parameters
    ----------
    position:
        ``(l,)`` world position at time 0, metres.
    velocity:
        ``(l,)`` world velocity, metres per second; zero for a fixed point. It is the
        feed-forward term of the rendez-vous task.
    """

    position: np.ndarray
    velocity: np.ndarray | None = None

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position (m) and velocity (m/s) of the point at time ``t`` (s)."""
        p0 = np.asarray(self.position, dtype=float)
        v = np.zeros_like(p0) if self.velocity is None else np.asarray(self.velocity, dtype=float)
        return p0 + v * t, v


@dataclass(frozen=True)
class Obstacles:
    """Point obstacles, each to be kept at a distance ``d_o`` from every robot.

    Parameters
    ----------
    positions:
        ``(M, l)`` obstacle centres in the world frame, metres.
    clearance:
        ``(M,)`` desired distance ``d_o`` from each centre, metres (obstacle radius plus a margin).
    """

    positions: np.ndarray
    clearance: np.ndarray

    @classmethod
    def none(cls, dim: int) -> Obstacles:
        return cls(np.empty((0, dim)), np.empty((0,)))


@dataclass(frozen=True)
class ControlOutput:
    """One tick of a fleet controller.

    Attributes
    ----------
    velocity:
        ``(N, l)`` desired velocity of each robot, world frame, m/s (before vehicle limits).
    tasks:
        ``(N, K)`` int8 :class:`TaskKind` codes of each robot's active tasks in priority order
        (column 0 is the highest priority), padded with ``TaskKind.NONE``. ``K`` is 0 for
        controllers without tasks (Olfati-Saber).
    targets:
        ``(N, K)`` int32 index of each task's other party: the neighbour's robot index for a
        lattice task, the obstacle index for an obstacle task, -1 otherwise.
    task_velocities:
        ``(N, K, l)`` each active task's own CLIK velocity ``u_k`` (eq. 8), world frame, m/s,
        before the null-space composition of eq. (9); zeros where ``tasks`` is ``NONE``. Empty
        ``(0, 0, 0)`` when the controller does not fill them (Olfati-Saber, or an NSB controller
        built without them).
    pairs:
        The r-graph of the positions given to ``step``, when the controller found it on the way
        (the NSB controller's neighbour grid), else ``None``: the simulator's metrics reuse it
        when the true positions are the measured ones.
    """

    velocity: np.ndarray
    tasks: np.ndarray = field(default_factory=lambda: np.empty((0, 0), dtype=np.int8))
    targets: np.ndarray = field(default_factory=lambda: np.empty((0, 0), dtype=np.int32))
    task_velocities: np.ndarray = field(default_factory=lambda: np.empty((0, 0, 0)))
    pairs: RangePairs | None = None


class FleetController(Protocol):
    """The interface the simulator and the lab loop drive every control period.

    ``step`` receives what the fleet's sensors report (the tracked positions and their finite-
    difference velocities); a decentralised controller must only let robot ``i`` use what lies
    within its interaction range. ``rendezvous`` and ``obstacles`` are the mission's.
    """

    def step(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        t: float,
        rendezvous: Rendezvous | None,
        obstacles: Obstacles,
    ) -> ControlOutput: ...
