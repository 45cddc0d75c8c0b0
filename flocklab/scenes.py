"""Scenes for the synthetic cameras, assembled from control's start placements.

The composition root's part of the one-scene rule: :mod:`control.placement` draws the start
(positions a minimum spacing apart inside a box, headings), :class:`vision.scene.Scene` holds it,
and :func:`vision.motion.random_motion` moves it. ``flocklab render``, ``flocklab track --source
synthetic``, the tests and the benches all start their synthetic robots here.

Frames and units (``docs/frames-and-units.md``): world frame, metres, radians, seconds; the table
is centred on the world origin with its long side along ``X``.

>>> from flocklab.scenes import random_scene
>>> s = random_scene(7, rng=0)
>>> s.ids.tolist(), s.bounds
([1, 2, 3, 4, 5, 6, 7], (-0.8, -0.5, 0.8, 0.5))
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np

from calibration.camera import CameraModel
from control.placement import random_headings, random_start
from vision.motion import random_motion
from vision.rig import synthetic_rig
from vision.scene import Scene

#: The synthetic table, ``(length along X, width along Y)``, metres.
TABLE_M = (1.6, 1.0)

#: Robots the synthetic table :data:`TABLE_M` is sized for; larger fleets get a larger table.
TABLE_ROBOTS = 7


def table_for(robots: int) -> tuple[float, float]:
    """The synthetic table for ``robots`` robots: :data:`TABLE_M` grown so the area per robot stays
    that of :data:`TABLE_ROBOTS` robots, metres.

    >>> from flocklab.scenes import table_for
    >>> table_for(7), [round(x, 3) for x in table_for(28)]
    ((1.6, 1.0), [3.2, 2.0])
    """
    grow = max(1.0, math.sqrt(robots / TABLE_ROBOTS))
    return (TABLE_M[0] * grow, TABLE_M[1] * grow)


def table_cameras(table: Sequence[float]) -> tuple[CameraModel, CameraModel]:
    """The built-in synthetic cameras ``cam0`` and ``cam1`` over ``table`` (metres): the
    :func:`vision.rig.synthetic_rig` preset, 2 m up over the 1.6 m table and raised in proportion
    over a longer one (so a robot keeps its size in pixels)."""
    length, width = float(table[0]), float(table[1])
    return synthetic_rig(table=(length, width), height=2.0 * max(1.0, length / TABLE_M[0]))


def table_bounds(table: Sequence[float] = TABLE_M) -> tuple[float, float, float, float]:
    """The arena ``(x0, y0, x1, y1)`` of a table ``(length, width)`` centred on the origin, metres."""
    length, width = float(table[0]), float(table[1])
    return (-length / 2, -width / 2, length / 2, width / 2)


def _id_array(robots: int | Sequence[int] | np.ndarray) -> np.ndarray:
    if isinstance(robots, (int, np.integer)):
        return np.arange(1, int(robots) + 1, dtype=np.int64)
    return np.asarray(robots, dtype=np.int64).reshape(-1)


def random_scene(
    robots: int | Sequence[int] | np.ndarray,
    *,
    table: Sequence[float] = TABLE_M,
    margin: float = 0.06,
    min_separation: float = 0.10,
    t: float = 0.0,
    rng: np.random.Generator | int | None = None,
) -> Scene:
    """A scene of robots at random poses on the table.

    Parameters
    ----------
    robots:
        The robots' ids (the marker configuration's ``ids``), or a count ``n`` for ids ``1..n``.
    table:
        ``(length, width)`` of the table, metres, centred on the origin: the scene's bounds.
    margin:
        Closest approach of a robot's centre to the table's edge, metres.
    min_separation:
        Closest approach of two robots' centres, metres.
    t:
        Time of the scene, seconds.
    rng:
        Seed or generator (positions first, then headings, from the same stream).

    Raises
    ------
    control.errors.ConfigError
        When the robots do not fit on the table at that separation.
    """
    ids = _id_array(robots)
    bounds = table_bounds(table)
    box = (bounds[2] - bounds[0] - 2 * margin, bounds[3] - bounds[1] - 2 * margin)
    gen = np.random.default_rng(rng)
    xy = random_start(ids.size, 2, box, min_separation, gen)
    return Scene(t=t, ids=ids, xy=xy, theta=random_headings(ids.size, gen), bounds=bounds)


def random_walk(
    robots: int | Sequence[int] | np.ndarray,
    *,
    table: Sequence[float] = TABLE_M,
    margin: float = 0.06,
    min_separation: float = 0.10,
    t0: float = 0.0,
    rng: np.random.Generator | int | None = None,
    **motion: float,
) -> Iterator[Scene]:
    """Robots placed by :func:`random_scene` and moved by :func:`vision.motion.random_motion`, forever.

    ``motion`` takes the other options of :func:`~vision.motion.random_motion` (``period`` s,
    ``speed`` m/s, ``turn_sigma`` rad/s, ``turn_tau`` s). One generator drawn from ``rng`` serves
    the placement and then the motion: the same seed gives the same scenes.
    """
    gen = np.random.default_rng(rng)
    start = random_scene(robots, table=table, margin=margin, min_separation=min_separation, t=t0, rng=gen)
    return random_motion(start, margin=margin, min_separation=min_separation, rng=gen, **motion)
