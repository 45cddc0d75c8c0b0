"""The NSB law evaluated for the whole fleet at once: the vectorised fast path.

:class:`NSBFleetController` gives, for every robot, the velocity and the active tasks that the
per-robot reference (:class:`control.controller.NSBController` on the robot's
:func:`control.local_view.sense` view) gives, to rounding (tested to 1e-9), without a per-robot
Python loop:

- neighbours: the uniform grid of :mod:`control.neighbours` (cost linear in N), the same
  ``squared_norm`` and the same ``(distance, id)`` order as the reference;
- tasks: for each of the ``K`` lattice slots, the unit vectors and CLIK velocities of all robots
  at once (robots with fewer neighbours get a zero velocity in the unused slots);
- composition (eq. 9): the supervisor never activates more than ``l`` tasks, so a projector is
  needed over at most ``l - 1`` stacked unit rows (one in 2-D, two in 3-D). It is built by
  Gram-Schmidt in closed form instead of per-robot SVDs. The rank decision is the reference's:
  for two unit rows ``a, b`` the smallest singular value of ``[a; b]`` is
  ``sqrt(1 - |a . b|)``, so ``b`` adds a rank when ``1 - |a . b| > rank_tol^2``;
- obstacles: the supervisor's approach test on the obstacle-free velocity, then a second
  composition for the robots that turn an obstacle into their first task. Cost ``O(N M)`` for
  ``M`` obstacles (a lab has a few).

Vectors are held as one contiguous array per axis (``[x, y]`` or ``[x, y, z]``, each ``(N,)``):
numpy gathers and arithmetic on 1-D arrays are several times faster than on ``(N, l)`` rows.
"""

from __future__ import annotations

import numpy as np

from control.interface import ControlOutput, Obstacles, Rendezvous, TaskKind
from control.local_view import obstacle_in_range
from control.neighbours import nearest_within
from control.params import NSBParams

Vec = list[np.ndarray]  # one (n,) array per axis


def _dot(a: Vec, b: Vec) -> np.ndarray:
    """Per-robot dot product, summed over the axes in order."""
    out = a[0] * b[0]
    for ax, bx in zip(a[1:], b[1:], strict=True):
        out = out + ax * bx
    return out


def _norm2(a: Vec) -> np.ndarray:
    """Per-robot squared norm, the same sum as :func:`control.tasks.squared_norm`."""
    out = a[0] * a[0]
    for ax in a[1:]:
        out = out + ax * ax
    return out


def _direction(delta: Vec, dist: np.ndarray, fallback: Vec, tol: float) -> Vec:
    """``delta / dist``, or ``fallback`` where ``dist <= tol`` (coincident points)."""
    coincident = dist <= tol
    safe = np.where(coincident, 1.0, dist)
    return [np.where(coincident, f, d / safe) for d, f in zip(delta, fallback, strict=True)]


class _Basis:
    """Per-robot orthonormal basis of the Jacobian rows stacked so far.

    At most ``l`` tasks are active, so a projector is never needed over more than ``l - 1`` rows
    (one in 2-D, two in 3-D): further rows are not stored. Unused basis vectors are zero, so
    projecting needs no mask.
    """

    def __init__(self, n: int, dim: int, rank_tol: float) -> None:
        self.e1: Vec = [np.zeros(n) for _ in range(dim)]
        self.e2: Vec = [np.zeros(n) for _ in range(dim)]
        self.rows = np.zeros(n, dtype=np.int64)
        self.max_rows = dim - 1
        self.tol2 = rank_tol * rank_tol

    def project(self, v: Vec) -> Vec:
        """``N v``: ``v`` minus its components along the stored rows."""
        c1 = _dot(self.e1, v)
        out = [vx - ex * c1 for vx, ex in zip(v, self.e1, strict=True)]
        if self.max_rows < 2:
            return out
        c2 = _dot(self.e2, out)
        return [ox - ex * c2 for ox, ex in zip(out, self.e2, strict=True)]

    def add(self, row: Vec, active: np.ndarray) -> None:
        """Stack the unit ``row`` for the robots where ``active``.

        The second row adds a rank when ``1 - |e1 . row| > rank_tol^2``: the smallest singular
        value of two stacked unit rows is ``sqrt(1 - |cos|)``, the reference's SVD criterion.
        """
        first = active & (self.rows == 0)
        self.e1 = [np.where(first, rx, ex) for rx, ex in zip(row, self.e1, strict=True)]
        if self.max_rows >= 2:
            second = active & (self.rows == 1)
            if second.any():
                cos = _dot(self.e1, row)
                independent = second & (1.0 - np.abs(cos) > self.tol2)
                w = [rx - ex * cos for rx, ex in zip(row, self.e1, strict=True)]
                norm = np.sqrt(np.where(independent, _norm2(w), 1.0))
                self.e2 = [
                    np.where(independent, wx / norm, ex) for wx, ex in zip(w, self.e2, strict=True)
                ]
        self.rows += active


def _compose(
    rows: list[Vec | None], slots: list[tuple[Vec, np.ndarray]], rank_tol: float, n: int, dim: int
) -> Vec:
    """Eq. (9) for every robot over task slots in priority order.

    ``rows[s]`` is the unit Jacobian row of slot ``s``, or ``None`` for the rendez-vous task
    (identity Jacobian, always last). ``slots[s]`` is ``(velocity, active)``: the slot's CLIK
    velocity, which must be zero where the slot is not a task (a zero adds nothing, so the sum
    needs no mask), and the ``(n,)`` mask of robots for which it is one (their row is stacked).
    """
    basis = _Basis(n, dim, rank_tol)
    u = [np.zeros(n) for _ in range(dim)]
    for row, (velocity, mask) in zip(rows, slots, strict=True):
        projected = basis.project(velocity)
        u = [ux + px for ux, px in zip(u, projected, strict=True)]
        if row is not None:
            basis.add(row, mask)
    return u


class NSBFleetController:
    """:class:`control.interface.FleetController` for NSB flocking, vectorised over robots.

    Stateless: each :meth:`step` depends only on its arguments. Neighbour velocities are not used
    (the NSB tasks need positions only). Each output carries the r-graph of the positions it was
    given (``ControlOutput.pairs``), so that metrics of the same positions need not search again.

    Parameters
    ----------
    params:
        Controller parameters, shared by every robot.
    task_velocities:
        Fill ``ControlOutput.task_velocities`` (what a recorder logs). Without them (a run that
        is only summarised) a tick is about 15 % cheaper and the field is the empty default.
    """

    def __init__(self, params: NSBParams, *, task_velocities: bool = True) -> None:
        self.params = params
        self.task_velocities = task_velocities

    @np.errstate(under="ignore")
    def step(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        t: float,
        rendezvous: Rendezvous | None,
        obstacles: Obstacles,
    ) -> ControlOutput:
        """One tick for all robots; see :class:`control.interface.FleetController`.

        Returns velocities ``(N, l)`` (m/s, world frame) and ``(N, l)`` task codes / targets.
        """
        prm = self.params
        positions = np.asarray(positions, dtype=float)
        n, dim = positions.shape
        k = prm.lattice_neighbours(dim)
        p = [np.ascontiguousarray(positions[:, axis]) for axis in range(dim)]

        # Lattice tasks toward the k closest neighbours (supervisor rule 1).
        nb = nearest_within(positions, prm.r, k)
        lat_active = nb.indices >= 0  # (n, k), a prefix of each row
        n_lat = np.minimum(nb.counts, k)
        lat_rows, lat_vels = [], []
        for s in range(k):
            row, vel = self._lattice_slot(p, nb.indices[:, s], lat_active[:, s])
            lat_rows.append(row)
            lat_vels.append(vel)

        # Rendez-vous last when the lattice tasks leave DOFs (rule 2).
        if rendezvous is None:
            rv_active = np.zeros(n, dtype=bool)
            rv_vel: Vec = [np.zeros(n) for _ in range(dim)]
        else:
            point, point_velocity = rendezvous.at(t)
            rv_active = n_lat < dim
            rv_vel = [
                np.where(rv_active, point_velocity[a] + prm.lambda_rendezvous * (point[a] - p[a]),
                         0.0)
                for a in range(dim)
            ]
        u = _compose(
            [*lat_rows, None],
            [*zip(lat_vels, lat_active.T, strict=True), (rv_vel, rv_active)],
            prm.rank_tol, n, dim,
        )

        # Obstacles (rule 4), only for the robots whose obstacle-free velocity approaches one.
        obs_active = np.zeros(n, dtype=bool)
        obs_index = np.full(n, -1, dtype=np.int64)
        obs_vel = np.zeros((n, dim))
        centres = np.asarray(obstacles.positions, dtype=float).reshape(-1, dim)
        clearance = np.asarray(obstacles.clearance, dtype=float).reshape(-1)
        if len(centres) and n:
            best_gap = np.full(n, np.inf)
            for o, (centre, d_o) in enumerate(zip(centres, clearance, strict=True)):
                towards = [centre[a] - p[a] for a in range(dim)]
                dist_o = np.sqrt(_norm2(towards))
                candidate = obstacle_in_range(dist_o, d_o, prm.r) & (
                    _dot(u, towards) > prm.approach_tol
                )
                closer = candidate & (dist_o - d_o < best_gap)
                best_gap = np.where(closer, dist_o - d_o, best_gap)
                obs_index = np.where(closer, o, obs_index)
            obs_active = obs_index >= 0
            sel = np.flatnonzero(obs_active)
            if len(sel):
                sub_u, lat_keep, n_keep, rv_keep, sub_obs_vel = self._with_obstacle(
                    [px[sel] for px in p], centres[obs_index[sel]], clearance[obs_index[sel]],
                    [[rx[sel] for rx in row] for row in lat_rows],
                    [[vx[sel] for vx in vel] for vel in lat_vels],
                    lat_active[sel], n_lat[sel], [vx[sel] for vx in rv_vel], rv_active[sel],
                )
                for a in range(dim):
                    u[a][sel] = sub_u[a]
                    obs_vel[sel, a] = sub_obs_vel[a]
                n_lat[sel] = n_keep
                rv_active[sel] = rv_keep

        own = None
        if self.task_velocities:
            lat_own = np.stack([np.column_stack(v) for v in lat_vels], axis=1)  # (n, k, dim); k >= 1
            own = (obs_vel, lat_own, np.column_stack(rv_vel))
        tasks, targets, own = _codes(obs_active, obs_index, n_lat, nb.indices, rv_active, dim,
                                     velocities=own)
        extra = {} if own is None else {"task_velocities": own}
        return ControlOutput(velocity=np.column_stack(u), tasks=tasks, targets=targets, pairs=nb.pairs,
                             **extra)

    def _lattice_slot(self, p: Vec, other: np.ndarray, active: np.ndarray) -> tuple[Vec, Vec]:
        """Unit rows ``p^_ij`` and CLIK velocities of one lattice slot for all robots.

        ``other`` holds each robot's neighbour for this slot (-1 where ``active`` is False; the
        velocity is then zero). Coincident robots use ``+e_x`` / ``-e_x`` by id order.
        """
        prm = self.params
        n, dim = len(active), len(p)
        ids = np.arange(n)
        other = np.where(active, other, ids)
        delta = [px - px[other] for px in p]
        dist = np.sqrt(_norm2(delta))
        fallback = [np.where(ids < other, 1.0, -1.0)] + [np.zeros(n)] * (dim - 1)
        row = _direction(delta, dist, fallback, prm.coincident_tol)
        gain = np.where(active, prm.lambda_lattice * (prm.d - dist), 0.0)
        return row, [rx * gain for rx in row]

    def _with_obstacle(
        self,
        p: Vec,
        centre: np.ndarray,
        clearance: np.ndarray,
        lat_rows: list[Vec],
        lat_vels: list[Vec],
        lat_active: np.ndarray,
        n_lat: np.ndarray,
        rv_vel: Vec,
        rv_active: np.ndarray,
    ) -> tuple[Vec, np.ndarray, np.ndarray, np.ndarray, Vec]:
        """Velocity with the obstacle first and the last task dropped per the drop rule.

        Works on the robots that took an obstacle task; returns their velocities, the lattice
        masks and counts and the rendez-vous mask that remain active, and the obstacle task's own
        velocity.
        """
        prm = self.params
        m, dim = len(clearance), len(p)
        delta = [p[a] - centre[:, a] for a in range(dim)]
        dist = np.sqrt(_norm2(delta))
        fallback = [np.ones(m)] + [np.zeros(m)] * (dim - 1)
        obs_dir = _direction(delta, dist, fallback, prm.coincident_tol)
        gain = prm.lambda_obstacle * (clearance - dist)
        obs_vel = [dx * gain for dx in obs_dir]
        total = 1 + n_lat + np.where(rv_active, dim, 0)
        last_dim = np.where(rv_active, dim, 1)
        drop = (total - last_dim >= dim) if prm.drop_rule == "dofs" else (total > dim)
        rv_keep = rv_active & ~drop
        lat_keep = lat_active.copy()
        drop_lat = np.flatnonzero(drop & ~rv_active)
        lat_keep[drop_lat, n_lat[drop_lat] - 1] = False
        n_keep = n_lat.copy()
        n_keep[drop_lat] -= 1
        slots: list[tuple[Vec, np.ndarray]] = [(obs_vel, np.ones(m, dtype=bool))]
        for s, vel in enumerate(lat_vels):
            keep = lat_keep[:, s]
            slots.append(([np.where(keep, vx, 0.0) for vx in vel], keep))
        slots.append(([np.where(rv_keep, vx, 0.0) for vx in rv_vel], rv_keep))
        velocity = _compose([obs_dir, *lat_rows, None], slots, prm.rank_tol, m, dim)
        return velocity, lat_keep, n_keep, rv_keep, obs_vel


def _codes(
    obs_active: np.ndarray,
    obs_index: np.ndarray,
    n_lat: np.ndarray,
    lat_index: np.ndarray,
    rv_active: np.ndarray,
    dim: int,
    *,
    velocities: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(n, dim)`` task codes and targets in priority order: obstacle, ``n_lat`` lattice tasks
    toward the first neighbours of ``lat_index``, rendez-vous; and ``(n, dim, dim)`` each task's own
    velocity, from ``velocities`` = (obstacle ``(n, dim)``, lattice slots ``(n, k, dim)``,
    rendez-vous ``(n, dim)``), or ``None`` without ``velocities``."""
    n, k = lat_index.shape
    offset = obs_active.astype(np.int64)
    columns_kind, columns_target = [], []
    own = None if velocities is None else np.zeros((n, dim, dim))
    obs_vel, lat_vel, rv_vel = (None, None, None) if velocities is None else velocities
    for col in range(dim):
        slot = col - offset  # which lattice slot lands in this column
        is_rv = rv_active & (slot == n_lat)
        kind = np.where(is_rv, TaskKind.RENDEZVOUS, TaskKind.NONE)
        if own is not None:
            own[is_rv, col] = rv_vel[is_rv]
        target = np.full(n, -1, dtype=np.int64)
        for s in range(min(k, col + 1)):
            here = (slot == s) & (s < n_lat)
            kind = np.where(here, TaskKind.LATTICE, kind)
            target = np.where(here, lat_index[:, s], target)
            if own is not None:
                own[here, col] = lat_vel[here, s]
        if col == 0:
            kind = np.where(obs_active, TaskKind.OBSTACLE, kind)
            target = np.where(obs_active, obs_index, target)
            if own is not None:
                own[obs_active, col] = obs_vel[obs_active]
        columns_kind.append(kind)
        columns_target.append(target)
    return (
        np.column_stack(columns_kind).astype(np.int8),
        np.column_stack(columns_target).astype(np.int32),
        own,
    )
