"""The lab's control step: one NSB controller per robot, each given only its local view.

As the paper's lab does on one PC (Sec. V-A), every robot's controller sees only its local view
built from the tracker's poses: its own position, the robots strictly within ``r``, the
rendez-vous point and the obstacles in range. The law is evaluated for all robots at once by
:class:`control.NSBFleetController`, which equals the per-robot law
(:class:`control.controller.NSBController` on :func:`control.local_view.sense`, the readable
reference; ``tests/test_fleet.py`` keeps the two equal) and whose row ``i`` depends on robot
``i``'s local view only. At 30 robots it takes a fraction of a millisecond where the per-robot
Python loop took several, time the vision tick and the command ticker need.

Who is in the views: the *known* robots, those the controller is given a position for. A robot
seen recently enough (``active``) is controlled; a robot that went stale is commanded to stop and
is held, as a neighbour, at the position it was last seen at (it is stopped there), so the others
keep their distance from it. A robot never seen is in nobody's view.

The step is a pure function of its :class:`ControlInput` and the carried wheel rounding error, so
the run log's ``/control/inputs`` (positions and headings as the controllers saw them, the time,
the active mask) replays to the same commands bit for bit.

Frames and units: world frame, metres, radians, seconds; wheel speeds in the plant's units.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from control.fleet import NSBFleetController
from control.interface import Obstacles, Rendezvous, TaskKind
from control.neighbours import RangePairs
from control.params import NSBParams
from control.vehicles import Vehicle


@dataclass(frozen=True)
class ControlInput:
    """What the controllers are given at one vision tick.

    Attributes
    ----------
    t:
        Time of the poses, s on the run clock (places a moving rendez-vous point).
    ids:
        ``(k,)`` ids of the known robots, ascending.
    xy, theta:
        ``(k, 2)`` positions (m) and ``(k,)`` headings (rad) as the controllers see them.
    active:
        ``(k,)`` bool: controlled this tick (else stopped and held as a neighbour).
    """

    t: float
    ids: np.ndarray
    xy: np.ndarray
    theta: np.ndarray
    active: np.ndarray

    def to_payload(self) -> dict[str, Any]:
        """The ``/control/inputs`` message (floats exact: JSON writes ``repr``)."""
        return {"t": float(self.t), "ids": [int(i) for i in self.ids], "x": self.xy[:, 0].tolist(),
                "y": self.xy[:, 1].tolist(), "theta": self.theta.tolist(),
                "active": [bool(a) for a in self.active]}

    @classmethod
    def from_payload(cls, p: dict[str, Any]) -> ControlInput:
        """Inverse of :meth:`to_payload`."""
        n = len(p["ids"])
        return cls(float(p["t"]), np.array(p["ids"], dtype=np.int64),
                   np.array([p["x"], p["y"]], dtype=float).T.reshape(n, 2),
                   np.array(p["theta"], dtype=float).reshape(n), np.array(p["active"], dtype=bool).reshape(n))


@dataclass(frozen=True)
class ControlStep:
    """The commands of one vision tick, one row per fleet robot (``fleet_ids`` order).

    Attributes
    ----------
    velocity:
        ``(n, 2)`` desired world velocity, m/s (zeros for robots not controlled).
    command:
        ``(n, 2)`` vehicle command, (v m/s, omega rad/s) on the wheel grid.
    wheels:
        ``(n, 2)`` int64 wheel speeds (left, right), plant units: what goes to the robots.
    carry:
        ``(n, 2)`` rounding error carried to the next tick, m/s.
    controlled:
        ``(n,)`` bool: robot controlled this tick.
    tasks, targets:
        ``(k, 2)`` task codes and other parties of the known robots (``ControlInput`` rows).
    task_velocities:
        ``(k, 2, 2)`` each of those tasks' own CLIK velocity (eq. 8), m/s, world frame.
    pairs:
        The r-graph of the known robots' positions (``ControlInput.xy``) the controllers found, or
        ``None`` when no robot was controlled (the local views and metrics of those positions
        reuse it).
    """

    velocity: np.ndarray
    command: np.ndarray
    wheels: np.ndarray
    carry: np.ndarray
    controlled: np.ndarray
    tasks: np.ndarray
    targets: np.ndarray
    task_velocities: np.ndarray
    pairs: RangePairs | None = None


class LocalControl:
    """One :class:`NSBController` per robot and the shared vehicle model (heading control, wheels).

    Parameters
    ----------
    fleet_ids:
        Ids of the commanded robots, in fleet (link) order.
    params:
        NSB parameters (``d``, ``r``, gains) of every robot.
    vehicle:
        The vehicle model (a :class:`control.vehicles.Unicycle` over ``robots.KheperaModel``).
    rendezvous, obstacles:
        The mission.
    """

    def __init__(self, fleet_ids: Sequence[int], params: NSBParams, vehicle: Vehicle, *,
                 rendezvous: Rendezvous | None = None, obstacles: Obstacles | None = None) -> None:
        self.fleet_ids = np.asarray(fleet_ids, dtype=np.int64)
        if len(set(self.fleet_ids.tolist())) != len(self.fleet_ids):
            raise ValueError(f"fleet ids {self.fleet_ids.tolist()}: an id is listed twice")
        self.params = params
        self.vehicle = vehicle
        self.rendezvous = rendezvous
        self.obstacles = obstacles if obstacles is not None else Obstacles.none(2)
        self.law = NSBFleetController(params)
        self._row = {int(i): k for k, i in enumerate(self.fleet_ids)}

    def step(self, inp: ControlInput, carry: np.ndarray) -> ControlStep:
        """Commands of one tick from ``inp``, with each robot's carried rounding error ``(n, 2)``.

        A robot not controlled gets zeros and its carry cleared (its chain of commands broke).
        """
        n = len(self.fleet_ids)
        velocity = np.zeros((n, 2))
        command = np.zeros((n, 2))
        wheels = np.zeros((n, 2), dtype=np.int64)
        new_carry = np.zeros((n, 2))
        k = len(inp.ids)
        tasks = np.full((k, 2), int(TaskKind.NONE), dtype=np.int8)
        targets = np.full((k, 2), -1, dtype=np.int32)
        own = np.zeros((k, 2, 2))
        rows, known_rows = [], []
        pairs = None
        for j in range(k):
            rid = int(inp.ids[j])
            if inp.active[j] and rid in self._row:
                rows.append(self._row[rid])
                known_rows.append(j)
        if rows:
            # Every known robot is a neighbour (a stale one where it was last seen); the rows of
            # the robots not controlled this tick are not used.
            out = self.law.step(inp.xy, np.zeros_like(inp.xy), inp.t, self.rendezvous, self.obstacles)
            j = np.array(known_rows)
            tasks[j], targets[j], own[j] = out.tasks[j], out.targets[j], out.task_velocities[j]
            pairs = out.pairs
            r = np.array(rows)
            vel = out.velocity[j]
            cmd, c, w = self.vehicle.command(vel, inp.theta[np.array(known_rows)], carry[r])
            velocity[r], command[r], new_carry[r] = vel, cmd, c
            wheels[r] = np.asarray(w, dtype=np.int64)
        controlled = np.zeros(n, dtype=bool)
        controlled[rows] = True
        return ControlStep(velocity, command, wheels, new_carry, controlled, tasks, targets, own, pairs)
