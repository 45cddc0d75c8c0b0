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

from control.interface import Obstacles, Rendezvous
from control.simulator import Tick
from recordings import schema
from recordings.from_control import commands_payload, local_views_payload, metrics_payload, tasks_payload
from recordings.writer import Recorder


@dataclass(frozen=True)
class SimContext:
    """What stays fixed over a simulated run, to name and complete each tick's messages.

    Attributes
    ----------
    r:
        Interaction range, m (local views).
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
    return [
        (schema.POSES, poses),
        (schema.SCENE, _scene(tick, ctx, ids)),
        (schema.LOCAL_VIEWS, local_views_payload(ids, tick.measured, ctx.r)),
        (schema.TASKS, tasks_payload(ids, tick.tasks, tick.targets, tick.task_velocities)),
        (schema.COMMANDS, commands_payload(ids, tick.velocity, tick.command, wheels=tick.wheels, sent=False)),
        (schema.METRICS, metrics_payload(ids, tick.positions, tick.metrics)),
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
