"""The per-robot NSB law, the readable reference: one robot's :class:`LocalView` in, its velocity
and active tasks out. It follows the paper line by line: the supervisor (Sec. IV-B) picks and
orders the tasks, each task gives its CLIK velocity (eq. 8), and eq. (9) composes them with
SVD-based pseudo-inverses of the stacked Jacobians.

:class:`ReferenceFleetController` runs it for every robot of a fleet (building each robot's view
with :func:`control.local_view.sense`); it is the baseline the vectorised
:class:`control.fleet.NSBFleetController` must equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.interface import ControlOutput, Obstacles, Rendezvous
from control.local_view import LocalView, sense
from control.params import NSBParams
from control.supervisor import composed_velocity, select_tasks, task_codes


@dataclass(frozen=True)
class RobotCommand:
    """One robot's output for one tick.

    Attributes
    ----------
    velocity:
        ``(l,)`` desired velocity, world frame, m/s.
    tasks:
        ``(l,)`` int8 :class:`control.interface.TaskKind` codes in priority order, padded with
        ``NONE``. At most ``l`` tasks are ever active (see :mod:`control.supervisor`).
    targets:
        ``(l,)`` int32 neighbour id / obstacle index of each task, -1 otherwise.
    task_velocities:
        ``(l, l)`` each task's own CLIK velocity (eq. 8), m/s, in priority order; zero rows pad.
    """

    velocity: np.ndarray
    tasks: np.ndarray
    targets: np.ndarray
    task_velocities: np.ndarray


class NSBController:
    """The NSB flocking law of one robot.

    Parameters
    ----------
    params:
        Controller parameters.
    """

    def __init__(self, params: NSBParams) -> None:
        self.params = params

    @np.errstate(under="ignore")
    def command(self, view: LocalView) -> RobotCommand:
        """Velocity and active tasks for the robot whose local view is ``view``."""
        tasks = select_tasks(view, self.params)
        velocity = composed_velocity(tasks, view.dim, self.params)
        kinds, targets, own = task_codes(tasks, view.dim)
        return RobotCommand(velocity=velocity, tasks=kinds, targets=targets, task_velocities=own)


class ReferenceFleetController:
    """:class:`control.interface.FleetController` by a plain loop over the per-robot law.

    Slow (Python per robot) but obviously decentralised: robot ``i`` gets only
    ``sense(i, ...)``. Neighbour velocities are not used: the NSB tasks need positions only.

    Parameters
    ----------
    params:
        Controller parameters, shared by every robot.
    """

    def __init__(self, params: NSBParams) -> None:
        self.params = params
        self.robot = NSBController(params)

    def step(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        t: float,
        rendezvous: Rendezvous | None,
        obstacles: Obstacles,
    ) -> ControlOutput:
        """One tick for all robots; see :class:`control.interface.FleetController`."""
        positions = np.asarray(positions, dtype=float)
        n, dim = positions.shape
        velocity = np.zeros((n, dim))
        kinds = np.full((n, dim), -1, dtype=np.int8)
        targets = np.full((n, dim), -1, dtype=np.int32)
        own = np.zeros((n, dim, dim))
        for i in range(n):
            view = sense(i, positions, t, rendezvous, obstacles, self.params.r)
            out = self.robot.command(view)
            velocity[i], kinds[i], targets[i], own[i] = out.velocity, out.tasks, out.targets, out.task_velocities
        return ControlOutput(velocity=velocity, tasks=kinds, targets=targets, task_velocities=own)
