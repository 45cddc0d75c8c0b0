"""Messages of one simulated tick (:class:`control.simulator.Tick`) for the run log.

The simulator knows every robot by its row; the log names robots by id (``ids[row]``, default
``0..N-1``). Positions: world frame, metres; headings radians; velocities m/s; turn rates rad/s.
In ``/poses`` the simulated sensor reports every robot, seen by no camera (mask 0), with quality 1,
error 0 and age ``delay_ticks * dt``: ``x``, ``y`` (``z``) and ``theta`` are exactly what the
controller and the heading controller were given, which is what :mod:`recordings.replay` feeds back.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from control.interface import Obstacles, Rendezvous, TaskKind
from control.neighbours import edges_within
from control.simulator import Tick
from control.vehicles import wheel_speeds
from recordings import schema
from recordings.writer import Recorder

_TASK_NAMES = {int(k): k.name.lower() for k in TaskKind if k is not TaskKind.NONE}


def _num(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def closest_pair(positions: np.ndarray) -> tuple[int, int] | None:
    """Rows ``(i, j)``, ``i < j``, of the two closest robots; ``None`` for fewer than two."""
    p = np.asarray(positions, dtype=float)
    n = len(p)
    if n < 2:
        return None
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=2)
    d2[np.diag_indices(n)] = np.inf
    i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
    return (int(min(i, j)), int(max(i, j)))


@dataclass(frozen=True)
class SimContext:
    """What stays fixed over a simulated run, to name and complete each tick's messages.

    Attributes
    ----------
    r:
        Interaction range, m (local views).
    vehicle:
        ``"unicycle"`` (commands are ``(v, omega)``) or ``"integrator"`` (commands are velocities).
    wheel_base:
        Wheel base, m, to turn ``(v, omega)`` into wheel speeds (unicycles).
    ids:
        Robot ids by row; ``None``: ``0..N-1``.
    rendezvous, obstacles:
        The mission (obstacle clearances are the controller's ``d_o``).
    obstacle_radii:
        ``(M,)`` obstacle radii, m (``None``: unknown, recorded as the clearance).
    bounds:
        ``(xmin, ymin, xmax, ymax)`` of the arena, m, or ``None``.
    age:
        Measurement delay, s (``delay_ticks * dt``).
    """

    r: float
    vehicle: str
    wheel_base: float = 0.053
    ids: Sequence[int] | None = None
    rendezvous: Rendezvous | None = None
    obstacles: Obstacles | None = None
    obstacle_radii: Sequence[float] | None = None
    bounds: tuple[float, float, float, float] | None = None
    age: float = 0.0


def sim_messages(tick: Tick, ctx: SimContext) -> list[tuple[str, dict[str, Any]]]:
    """``(topic, payload)`` of every message of ``tick``: poses, scene, local views, tasks, commands, metrics."""
    n, dim = tick.measured.shape
    ids = list(range(n)) if ctx.ids is None else [int(i) for i in ctx.ids]
    measured_h = tick.headings if tick.measured_headings is None else tick.measured_headings
    poses: dict[str, Any] = {
        "t": float(tick.t), "ids": ids,
        "x": tick.measured[:, 0].tolist(), "y": tick.measured[:, 1].tolist(),
        "theta": np.asarray(measured_h, dtype=float).tolist(),
        "quality": [1.0] * n, "error": [0.0] * n, "age": [float(ctx.age)] * n,
        "cameras": [0] * n, "lost": [],
    }
    if dim == 3:
        poses["z"] = tick.measured[:, 2].tolist()
    scene = _scene(tick, ctx, ids)
    edges, _ = edges_within(tick.measured, ctx.r)
    neighbours: list[list[int]] = [[] for _ in range(n)]
    for i, j in edges.tolist():
        neighbours[i].append(ids[j])
        neighbours[j].append(ids[i])
    tasks, targets = [], []
    for codes, other in zip(tick.tasks.tolist(), tick.targets.tolist(), strict=True):
        row_tasks, row_targets = [], []
        for code, target in zip(codes, other, strict=True):
            if code == TaskKind.NONE:
                continue
            row_tasks.append(_TASK_NAMES[code])
            row_targets.append(ids[target] if code == TaskKind.LATTICE and target >= 0 else int(target))
        tasks.append(row_tasks)
        targets.append(row_targets)
    if tick.tasks.shape[1] == 0:
        tasks, targets = [[] for _ in range(n)], [[] for _ in range(n)]
    command = np.asarray(tick.command, dtype=float)
    if ctx.vehicle == "unicycle":
        left, right = wheel_speeds(command[:, 0], command[:, 1], ctx.wheel_base)
        wheels: list[list[float]] | None = np.stack([left, right], axis=1).tolist()
        kind = "v_omega"
    else:
        wheels, kind = None, "velocity"
    m = tick.metrics
    pair = closest_pair(tick.positions)
    return [
        (schema.POSES, poses),
        (schema.SCENE, scene),
        (schema.LOCAL_VIEWS, {"r": float(ctx.r), "ids": ids, "neighbours": neighbours}),
        (schema.TASKS, {"ids": ids, "tasks": tasks, "targets": targets}),
        (schema.COMMANDS, {"ids": ids, "velocity": np.asarray(tick.velocity, dtype=float).tolist(),
                           "kind": kind, "command": command.tolist(), "wheels": wheels, "sent": False}),
        (schema.METRICS, {
            "energy": float(m.deviation_energy), "energy_normalized": float(m.deviation_energy_normalized),
            "delta": float(m.delta), "edges": int(m.edges), "components": int(m.components),
            "min_distance": _num(m.min_distance),
            "closest_pair": None if pair is None else [ids[pair[0]], ids[pair[1]]],
            "centroid_to_rendezvous": _num(m.centroid_to_rendezvous),
        }),
    ]


def _scene(tick: Tick, ctx: SimContext, ids: list[int]) -> dict[str, Any]:
    p = tick.positions
    scene: dict[str, Any] = {
        "truth": True, "ids": ids, "x": p[:, 0].tolist(), "y": p[:, 1].tolist(),
        "theta": np.asarray(tick.headings, dtype=float).tolist(),
    }
    if p.shape[1] == 3:
        scene["z"] = p[:, 2].tolist()
    obstacles = []
    if ctx.obstacles is not None:
        radii = ctx.obstacle_radii
        for k, (centre, d_o) in enumerate(zip(np.asarray(ctx.obstacles.positions).tolist(),
                                             np.asarray(ctx.obstacles.clearance).tolist(), strict=True)):
            ob = {"x": centre[0], "y": centre[1], "radius": float(radii[k]) if radii is not None else d_o,
                  "clearance": d_o}
            if len(centre) == 3:
                ob["z"] = centre[2]
            obstacles.append(ob)
    scene["obstacles"] = obstacles
    scene["rendezvous"] = None if ctx.rendezvous is None else ctx.rendezvous.at(tick.t)[0].tolist()
    scene["bounds"] = None if ctx.bounds is None else [float(b) for b in ctx.bounds]
    return scene


def record_sim_tick(rec: Recorder, tick: Tick, ctx: SimContext,
                    extra: Sequence[tuple[str, dict[str, Any]]] = ()) -> None:
    """Log every message of ``tick`` (and ``extra`` ones, e.g. frames) and end the tick."""
    k, t = int(tick.step), float(tick.t)
    for topic, payload in (*sim_messages(tick, ctx), *extra):
        rec.log(topic, payload, tick=k, t=t)
    rec.end_tick(k, t)
