"""What one robot can sense: the input of the per-robot (decentralised) NSB law.

:func:`sense` filters the fleet's positions down to one robot's view, by brute force, as the lab PC
does for each of its independent controllers (paper Sec. V-A: "filtering the non accessible
information for each robot"). World frame, metres, metres per second, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.interface import Obstacles, Rendezvous
from control.tasks import squared_norm


@dataclass(frozen=True)
class LocalView:
    """One robot's local information at one instant.

    Attributes
    ----------
    robot_id:
        This robot's id (its row in the fleet arrays); used only to break the tie of coincident
        robots.
    position:
        ``(l,)`` own position, m.
    neighbour_ids:
        ``(n,)`` int ids of the robots within the interaction range ``r`` (strictly closer).
    neighbour_positions:
        ``(n, l)`` their positions, m.
    rendezvous_position:
        ``(l,)`` rendez-vous point now, m, or ``None`` when the mission has none.
    rendezvous_velocity:
        ``(l,)`` its velocity, m/s (zeros for a fixed point), or ``None``.
    obstacle_ids:
        ``(m,)`` int indices of the obstacles in range.
    obstacle_positions:
        ``(m, l)`` their centres, m.
    obstacle_clearance:
        ``(m,)`` their desired distances ``d_o``, m.
    """

    robot_id: int
    position: np.ndarray
    neighbour_ids: np.ndarray
    neighbour_positions: np.ndarray
    rendezvous_position: np.ndarray | None
    rendezvous_velocity: np.ndarray | None
    obstacle_ids: np.ndarray
    obstacle_positions: np.ndarray
    obstacle_clearance: np.ndarray

    @property
    def dim(self) -> int:
        """Dimension ``l`` of the space."""
        return int(self.position.shape[0])


def obstacle_in_range(distance: np.ndarray, clearance: np.ndarray, r: float) -> np.ndarray:
    """Whether an obstacle is sensed: its clearance surface lies closer than ``r``.

    The range is measured to the surface ``|p_i - p_o| = d_o`` rather than to the centre, so a
    large obstacle is seen before the robot reaches it; for a point obstacle (``d_o = 0``) this is
    the paper's ``p_o in N_i``. ``distance`` is ``|p_i - p_o|``, metres.
    """
    return distance - clearance < r


def sense(
    index: int,
    positions: np.ndarray,
    t: float,
    rendezvous: Rendezvous | None,
    obstacles: Obstacles,
    r: float,
) -> LocalView:
    """Build robot ``index``'s :class:`LocalView` from the whole fleet's positions.

    Parameters
    ----------
    index:
        The robot's row in ``positions``.
    positions:
        ``(N, l)`` world positions of all robots, m.
    t:
        Time, s (to place a moving rendez-vous point).
    rendezvous:
        The mission's rendez-vous point, or ``None``.
    obstacles:
        The mission's obstacles.
    r:
        Interaction range, m.
    """
    positions = np.asarray(positions, dtype=float)
    own = positions[index]
    d2 = squared_norm(positions - own)
    near = d2 < r * r
    near[index] = False
    ids = np.flatnonzero(near)
    if rendezvous is None:
        rv_position = rv_velocity = None
    else:
        rv_position, rv_velocity = rendezvous.at(t)
    centres = np.asarray(obstacles.positions, dtype=float).reshape(-1, own.shape[0])
    clearance = np.asarray(obstacles.clearance, dtype=float).reshape(-1)
    seen = np.flatnonzero(obstacle_in_range(np.sqrt(squared_norm(centres - own)), clearance, r))
    return LocalView(
        robot_id=index,
        position=own,
        neighbour_ids=ids,
        neighbour_positions=positions[ids],
        rendezvous_position=rv_position,
        rendezvous_velocity=rv_velocity,
        obstacle_ids=seen,
        obstacle_positions=centres[seen],
        obstacle_clearance=clearance[seen],
    )
