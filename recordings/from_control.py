"""Messages of the control side of a tick, shared by every recorder (simulator and lab loop):
local views, tasks, commands, metrics, link health and events.

Robots are named by id (``ids[row]``); positions in the world frame (m), velocities m/s, turn
rates rad/s, wheel speeds m/s, latencies s.

>>> import numpy as np
>>> from recordings.from_control import local_views_payload
>>> local_views_payload([1, 2, 3], np.array([[0.0, 0.0], [0.2, 0.0], [0.5, 0.0]]), 0.3)["neighbours"]
[[2], [1], []]

(robots 2 and 3 are exactly r apart: not neighbours, the range is strict.)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from control.interface import TaskKind
from control.metrics import FlockMetrics
from control.neighbours import RangePairs, edges_within

_TASK_NAMES = {int(k): k.name.lower() for k in TaskKind if k is not TaskKind.NONE}
LEVELS = ("info", "warning", "error")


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


def local_views_payload(ids: Sequence[int], positions: np.ndarray, r: float, *,
                        pairs: RangePairs | None = None) -> dict[str, Any]:
    """``/control/local_views``: each robot's neighbours strictly within ``r`` (m) of ``positions``.

    ``pairs``: the r-graph of exactly these positions with this ``r`` (``ControlOutput.pairs`` of
    the controller that was given them), or ``None`` to find it here.
    """
    if pairs is None:
        edges, _ = edges_within(np.asarray(positions, dtype=float), r)
    elif pairs.r != r or len(pairs.order) != len(ids):
        raise ValueError(f"local views: the r-graph given is of {len(pairs.order)} robots and r = {pairs.r} m, "
                         f"not of these {len(ids)} robots and r = {r} m")
    else:
        edges, _ = pairs.edges()
    neighbours: list[list[int]] = [[] for _ in ids]
    for i, j in edges.tolist():
        neighbours[i].append(int(ids[j]))
        neighbours[j].append(int(ids[i]))
    return {"r": float(r), "ids": [int(i) for i in ids], "neighbours": neighbours}


def tasks_payload(ids: Sequence[int], tasks: np.ndarray, targets: np.ndarray,
                  velocities: np.ndarray | None = None) -> dict[str, Any]:
    """``/control/tasks`` from a :class:`control.interface.ControlOutput`'s task codes, targets and
    task velocities (rows; ``velocities`` ``(N, K, l)`` m/s, each task's own CLIK velocity, or
    ``None`` / empty when the controller has none)."""
    names: list[list[str]] = []
    others: list[list[int]] = []
    speeds: list[list[list[float]]] = []
    codes = np.asarray(tasks).tolist() if np.size(tasks) else [[] for _ in ids]
    parties = np.asarray(targets).tolist() if np.size(targets) else [[] for _ in ids]
    own = np.asarray(velocities, dtype=float).tolist() if velocities is not None and np.size(velocities) else None
    for r, (row_codes, row_parties) in enumerate(zip(codes, parties, strict=True)):
        row_names, row_others, row_speeds = [], [], []
        for k, (code, target) in enumerate(zip(row_codes, row_parties, strict=True)):
            if code == TaskKind.NONE:
                continue
            row_names.append(_TASK_NAMES[code])
            row_others.append(int(ids[target]) if code == TaskKind.LATTICE and target >= 0 else int(target))
            if own is not None:
                row_speeds.append(own[r][k])
        names.append(row_names)
        others.append(row_others)
        speeds.append(row_speeds)
    payload: dict[str, Any] = {"ids": [int(i) for i in ids], "tasks": names, "targets": others}
    if own is not None:
        payload["velocities"] = speeds
    return payload


def commands_payload(ids: Sequence[int], velocity: np.ndarray, command: np.ndarray, *,
                     wheels: np.ndarray | None, sent: bool) -> dict[str, Any]:
    """``/control/commands``: desired velocity (N, l), vehicle command, and the wheel speeds that
    deliver it, in the robot's speed units (``None`` for integrators, which have no wheels).

    The command is ``(v, omega)`` when there are wheels, a world velocity otherwise.
    """
    command = np.asarray(command, dtype=float)
    kind = "velocity" if wheels is None else "v_omega"
    wheel_rows = None if wheels is None else np.asarray(wheels, dtype=np.int64).tolist()
    return {"ids": [int(i) for i in ids], "velocity": np.asarray(velocity, dtype=float).tolist(), "kind": kind,
            "command": command.tolist(), "wheels": wheel_rows, "sent": bool(sent)}


def metrics_payload(ids: Sequence[int], positions: np.ndarray, m: FlockMetrics) -> dict[str, Any]:
    """``/metrics`` of the configuration ``positions`` (rows of ``ids``) whose metrics are ``m``."""
    pair = closest_pair(positions)
    return {
        "energy": float(m.deviation_energy), "energy_normalized": float(m.deviation_energy_normalized),
        "delta": float(m.delta), "edges": int(m.edges), "components": int(m.components),
        "min_distance": _num(m.min_distance),
        "closest_pair": None if pair is None else [int(ids[pair[0]]), int(ids[pair[1]])],
        "centroid_to_rendezvous": _num(m.centroid_to_rendezvous),
    }


def links_payload(ids: Sequence[int], replied: Sequence[bool], latency: Sequence[float | None],
                  health: Sequence[str]) -> dict[str, Any]:
    """``/robots/links``: per robot, whether it replied, the round trip (s, or None), ``ok|late|lost``."""
    return {"ids": [int(i) for i in ids], "replied": [bool(r) for r in replied],
            "latency": [_num(x) for x in latency], "health": [str(h) for h in health]}


def event_payload(level: str, kind: str, text: str, robot: int | None = None) -> dict[str, Any]:
    """An ``/events`` message."""
    if level not in LEVELS:
        raise ValueError(f"event level {level!r}: one of {', '.join(LEVELS)}")
    return {"level": level, "kind": kind, "text": text, "robot": None if robot is None else int(robot)}
