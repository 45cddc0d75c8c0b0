"""The supervisor of paper Sec. IV-B: which tasks are active for one robot, in which priority.

Rules, for a robot in an ``l``-dimensional space (``l`` = 2 or 3) seeing ``n`` neighbours:

1. Neighbours within ``r`` are sorted by distance (ties by robot id); lattice tasks go to the
   closest ``K = min(n, K_l)``, the closest first. ``K_l`` is
   :meth:`NSBParams.lattice_neighbours`: 3 in space as in the paper, 2 in the plane. Each lattice
   task is 1-D, so ``K_l = l`` lattice tasks use every DOF.
2. The rendez-vous task (if the mission has one) is added last when the lattice tasks leave DOFs,
   i.e. when ``K < l``. In 3-D this is the paper's rule ("if at least three robots belong to N_i
   the moving-to-rendez-vous task is discarded; otherwise it is added as the lowest"); in 2-D it
   means fewer than two neighbours.
3. No neighbour and no rendez-vous: no task, the robot stands still.
4. Obstacles in range (:func:`control.local_view.obstacle_in_range`): the obstacle-free velocity
   ``u`` is composed first. If it approaches an obstacle, ``u . (p_o - p_i) > approach_tol``, the
   closest approached obstacle (distance to its clearance surface, ties by index) becomes the first
   task, the others are lowered by one and the last is removed according to
   :attr:`NSBParams.drop_rule`. Otherwise nothing changes. One obstacle task at a time, as in the
   paper.

The result is plain data: :func:`task_codes` turns it into the ``TaskKind`` codes and targets
that :class:`control.interface.ControlOutput` carries.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from control.interface import TaskKind
from control.local_view import LocalView
from control.nsb import compose
from control.params import NSBParams
from control.tasks import DistanceTask, RendezvousTask, Task, fallback_axis, squared_norm


def sorted_neighbours(view: LocalView) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour ids and positions sorted by distance, closest first (ties: lower id first)."""
    d2 = squared_norm(view.neighbour_positions - view.position)
    order = np.lexsort((view.neighbour_ids, d2))
    return view.neighbour_ids[order], view.neighbour_positions[order]


def lattice_tasks(view: LocalView, params: NSBParams) -> list[DistanceTask]:
    """Lattice tasks toward the closest ``min(n, K_l)`` neighbours, closest first."""
    ids, positions = sorted_neighbours(view)
    count = min(len(ids), params.lattice_neighbours(view.dim))
    return [
        DistanceTask(
            kind=TaskKind.LATTICE,
            target=int(ids[k]),
            position=view.position,
            other=positions[k],
            desired=params.d,
            gain=params.lambda_lattice,
            fallback=fallback_axis(view.dim, 1.0 if view.robot_id < ids[k] else -1.0),
            coincident_tol=params.coincident_tol,
            rank_tol=params.rank_tol,
        )
        for k in range(count)
    ]


def obstacle_free_tasks(view: LocalView, params: NSBParams) -> list[Task]:
    """Rules 1-3: the lattice tasks, then the rendez-vous task if they leave DOFs."""
    tasks: list[Task] = list(lattice_tasks(view, params))
    if view.rendezvous_position is not None and len(tasks) < view.dim:
        tasks.append(
            RendezvousTask(
                position=view.position,
                point=view.rendezvous_position,
                point_velocity=view.rendezvous_velocity,
                gain=params.lambda_rendezvous,
                rank_tol=params.rank_tol,
            )
        )
    return tasks


def composed_velocity(tasks: Sequence[Task], dim: int, params: NSBParams) -> np.ndarray:
    """``(l,)`` NSB velocity of a prioritised task list, m/s (zeros when empty)."""
    return compose(
        [task.jacobian() for task in tasks],
        [task.velocity() for task in tasks],
        dim=dim,
        rank_tol=params.rank_tol,
    )


@np.errstate(under="ignore")
def approached_obstacle(view: LocalView, velocity: np.ndarray, params: NSBParams) -> int | None:
    """Row in the view's obstacles of the closest one that ``velocity`` approaches, or ``None``.

    "Approaches" means ``velocity . (p_o - p_i) > approach_tol``; "closest" is measured to the
    clearance surface, ``|p_i - p_o| - d_o``.
    """
    best: int | None = None
    best_gap = np.inf
    for row in range(len(view.obstacle_ids)):
        towards = view.obstacle_positions[row] - view.position
        if not float(velocity @ towards) > params.approach_tol:
            continue
        gap = float(np.sqrt(squared_norm(towards))) - float(view.obstacle_clearance[row])
        if gap < best_gap:
            best, best_gap = row, gap
    return best


def drop_last(tasks: list[Task], dim: int, rule: str) -> list[Task]:
    """Remove the last task once, when ``rule`` says the list over-constrains ``dim`` DOFs.

    ``"dofs"``: when the tasks above the last already sum to ``dim`` or more.
    ``"dimension"``: when all the tasks together sum to more than ``dim``.
    """
    dims = [task.dimension for task in tasks]
    above = sum(dims[:-1])
    if (rule == "dofs" and above >= dim) or (rule == "dimension" and sum(dims) > dim):
        return tasks[:-1]
    return tasks


def select_tasks(view: LocalView, params: NSBParams) -> list[Task]:
    """All of Sec. IV-B for one robot: its active tasks, highest priority first."""
    tasks = obstacle_free_tasks(view, params)
    if not tasks or len(view.obstacle_ids) == 0:
        return tasks
    row = approached_obstacle(view, composed_velocity(tasks, view.dim, params), params)
    if row is None:
        return tasks
    obstacle = DistanceTask(
        kind=TaskKind.OBSTACLE,
        target=int(view.obstacle_ids[row]),
        position=view.position,
        other=view.obstacle_positions[row],
        desired=float(view.obstacle_clearance[row]),
        gain=params.lambda_obstacle,
        fallback=fallback_axis(view.dim, 1.0),
        coincident_tol=params.coincident_tol,
        rank_tol=params.rank_tol,
    )
    return drop_last([obstacle, *tasks], view.dim, params.drop_rule)


def task_codes(tasks: Sequence[Task], width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(width,)`` int8 :class:`TaskKind` codes, int32 targets and ``(width, l)`` task velocities
    (each task's own CLIK velocity, m/s), padded with NONE / -1 / zeros."""
    if len(tasks) > width:
        raise ValueError(f"{len(tasks)} tasks do not fit in {width} columns")
    kinds = np.full(width, TaskKind.NONE, dtype=np.int8)
    targets = np.full(width, -1, dtype=np.int32)
    own = [task.velocity() for task in tasks]
    velocities = np.zeros((width, len(own[0]) if own else width))
    for k, task in enumerate(tasks):
        kinds[k] = task.kind
        targets[k] = task.target
        velocities[k] = own[k]
    return kinds, targets, velocities
