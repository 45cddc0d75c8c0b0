"""The paper's elementary tasks (Sec. IV-A) in 2-D and 3-D: lattice, rendez-vous, obstacle.

Each task of robot ``i`` has a task function ``sigma`` (eq. 4), its desired value ``sigma_d`` and
rate ``dsigma_d``, the error ``sigma~ = sigma_d - sigma``, the Jacobian ``J = d sigma / d p_i``
(eq. 5, other robots held still), the CLIK velocity ``u = J^+ (dsigma_d + lambda sigma~)`` (eq. 8)
and the null-space projector ``N = I - J^+ J``. Positions are world-frame metres, velocities m/s.

- Lattice toward neighbour ``j``: ``sigma = |p_i - p_j|``, ``sigma_d = d``, ``J = p^_ij^T``.
- Obstacle ``o``: ``sigma = |p_i - p_o|``, ``sigma_d = d_o``, ``J = p^_io^T``.
- Rendez-vous: ``sigma = p_i``, ``sigma_d = p_rv(t)``, ``dsigma_d`` = the point's velocity (the
  feed-forward of a moving rendez-vous), ``J = I``, ``N = 0``.

Coincident points: the unit vector ``p^`` is undefined when the robot sits on its neighbour or on
the obstacle centre (distance ``<= coincident_tol``). The task then uses a fallback axis: for a
lattice task ``+e_x`` when the robot's id is below the neighbour's and ``-e_x`` otherwise, so the
two robots, each using only its own view, push apart in opposite directions; for an obstacle
``+e_x``. The output stays finite and the pair separates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.interface import TaskKind
from control.nsb import null_space_projector, pinv


def squared_norm(vectors: np.ndarray) -> np.ndarray:
    """Squared Euclidean norm over the last axis, summed in a fixed order.

    Every evaluation of the law (per robot, fleet, neighbour search) uses this function, so a
    distance compared with the range ``r`` or used to sort neighbours is bit-identical in all.
    Underflow of tiny components to zero is harmless here and not reported.
    """
    with np.errstate(under="ignore"):
        out = vectors[..., 0] * vectors[..., 0]
        for axis in range(1, vectors.shape[-1]):
            out = out + vectors[..., axis] * vectors[..., axis]
    return out


def unit_direction(
    delta: np.ndarray, distance: float, fallback: np.ndarray, coincident_tol: float
) -> np.ndarray:
    """``delta / distance``, or ``fallback`` (a unit vector) when ``distance <= coincident_tol``."""
    if distance <= coincident_tol:
        return np.asarray(fallback, dtype=float)
    return delta / distance


def fallback_axis(dim: int, sign: float) -> np.ndarray:
    """``sign * e_x`` in ``dim`` dimensions: the direction used for coincident points."""
    axis = np.zeros(dim)
    axis[0] = sign
    return axis


@dataclass(frozen=True)
class DistanceTask:
    """Keep robot ``i`` at distance ``desired`` from a point: the lattice and obstacle tasks.

    Parameters
    ----------
    kind:
        :attr:`TaskKind.LATTICE` or :attr:`TaskKind.OBSTACLE`.
    target:
        Robot id of the neighbour, or index of the obstacle.
    position:
        ``(l,)`` robot position, world frame, m.
    other:
        ``(l,)`` neighbour position or obstacle centre, m.
    desired:
        Desired distance (``d`` or ``d_o``), m.
    gain:
        CLIK gain ``lambda``, 1/s.
    fallback:
        ``(l,)`` unit direction used when the two points coincide.
    coincident_tol:
        Distance at or below which the points coincide, m.
    rank_tol:
        Rank tolerance of the pseudo-inverse.
    """

    kind: TaskKind
    target: int
    position: np.ndarray
    other: np.ndarray
    desired: float
    gain: float
    fallback: np.ndarray
    coincident_tol: float
    rank_tol: float

    @property
    def dimension(self) -> int:
        """Dimension ``m`` of the task function (1)."""
        return 1

    def sigma(self) -> np.ndarray:
        """``(1,)`` current distance ``|p_i - p_other|``, m."""
        return np.array([np.sqrt(squared_norm(self.position - self.other))])

    def sigma_desired_rate(self) -> np.ndarray:
        """``(1,)`` desired rate of the distance, m/s (0: ``d`` and obstacles are constant)."""
        return np.zeros(1)

    def error(self) -> np.ndarray:
        """``(1,)`` task error ``desired - sigma``, m."""
        return self.desired - self.sigma()

    @np.errstate(under="ignore")
    def direction(self) -> np.ndarray:
        """``(l,)`` unit vector ``p^`` from the other point toward the robot."""
        return unit_direction(
            self.position - self.other, float(self.sigma()[0]), self.fallback, self.coincident_tol
        )

    def jacobian(self) -> np.ndarray:
        """``(1, l)`` Jacobian ``p^^T``."""
        return self.direction()[None, :]

    @np.errstate(under="ignore")
    def velocity(self) -> np.ndarray:
        """``(l,)`` CLIK velocity ``J^+ (dsigma_d + lambda sigma~)``, m/s (eq. 8)."""
        rate = self.sigma_desired_rate() + self.gain * self.error()
        return pinv(self.jacobian(), self.rank_tol) @ rate

    def projector(self) -> np.ndarray:
        """``(l, l)`` null-space projector ``I - p^ p^^T``."""
        return null_space_projector(self.jacobian(), self.rank_tol)


@dataclass(frozen=True)
class RendezvousTask:
    """Move robot ``i`` to the rendez-vous point: ``sigma = p_i``, ``sigma_d = p_rv``.

    Parameters
    ----------
    position:
        ``(l,)`` robot position, world frame, m.
    point:
        ``(l,)`` rendez-vous position now, m.
    point_velocity:
        ``(l,)`` rendez-vous velocity, m/s: the feed-forward ``dsigma_d``.
    gain:
        CLIK gain ``lambda_r``, 1/s.
    rank_tol:
        Rank tolerance of the pseudo-inverse.
    """

    position: np.ndarray
    point: np.ndarray
    point_velocity: np.ndarray
    gain: float
    rank_tol: float

    kind: TaskKind = TaskKind.RENDEZVOUS
    target: int = -1

    @property
    def dimension(self) -> int:
        """Dimension ``m = l`` of the task function."""
        return int(np.shape(self.position)[0])

    def sigma(self) -> np.ndarray:
        """``(l,)`` the robot position, m."""
        return np.asarray(self.position, dtype=float)

    def sigma_desired_rate(self) -> np.ndarray:
        """``(l,)`` the rendez-vous velocity, m/s."""
        return np.asarray(self.point_velocity, dtype=float)

    def error(self) -> np.ndarray:
        """``(l,)`` ``p_rv - p_i``, m."""
        return self.point - self.sigma()

    def jacobian(self) -> np.ndarray:
        """``(l, l)`` identity."""
        return np.eye(self.dimension)

    @np.errstate(under="ignore")
    def velocity(self) -> np.ndarray:
        """``(l,)`` CLIK velocity ``v_rv + lambda_r (p_rv - p_i)``, m/s."""
        rate = self.sigma_desired_rate() + self.gain * self.error()
        return pinv(self.jacobian(), self.rank_tol) @ rate

    def projector(self) -> np.ndarray:
        """``(l, l)`` zero matrix: no DOF is left below this task."""
        return null_space_projector(self.jacobian(), self.rank_tol)


Task = DistanceTask | RendezvousTask
