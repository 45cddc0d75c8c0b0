"""Moving robots for synthetic runs: smooth random paths in the arena that never overlap.

Each generator yields :class:`~vision.scene.Scene` at a fixed period, deterministic for a given
``rng``. Robots drive like unicycles (they move along their heading), so the heading a test
measures is the direction of motion. :func:`random_motion` starts from a given scene: vision
places no robots itself; the start placements are :mod:`control`'s (``control.placement``), and
the composition root (``flocklab.scenes``) builds the start scene from them.

Frames and units: world frame (``docs/frames-and-units.md``: the table's centre at the origin,
its long side along ``X``), metres, seconds, radians counter-clockwise from ``+X``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace

import numpy as np

from vision.errors import VisionError
from vision.poses import wrap_angle
from vision.scene import Scene


def _ids(n_robots: int, ids: np.ndarray | list[int] | None) -> np.ndarray:
    if n_robots < 0:
        raise VisionError(f"motion: n_robots must be >= 0, got {n_robots}")
    out = np.arange(1, n_robots + 1) if ids is None else np.asarray(ids, dtype=np.int64).reshape(-1)
    if out.shape[0] != n_robots:
        raise VisionError(f"motion: {out.shape[0]} ids given for {n_robots} robots")
    return out


def _separate(xy: np.ndarray, min_separation: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Push overlapping robots apart (a few relaxation sweeps, all pairs at once) and keep them in bounds."""
    for _ in range(4):
        diff = xy[:, None, :] - xy[None, :, :]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        np.fill_diagonal(dist, np.inf)
        overlap = np.maximum(min_separation - dist, 0.0)
        if not np.any(overlap > 0):
            break
        safe = np.where(np.isfinite(dist) & (dist > 1e-12), dist, 1.0)
        push = (overlap / safe)[..., None] * diff * 0.5
        xy = np.clip(xy + push.sum(axis=1) * 1.05, lo, hi)
    return xy


def random_motion(
    start: Scene,
    *,
    period: float = 0.1,
    speed: float = 0.08,
    turn_sigma: float = 1.0,
    turn_tau: float = 2.0,
    margin: float = 0.06,
    min_separation: float = 0.10,
    rng: np.random.Generator | int | None = None,
) -> Iterator[Scene]:
    """Smooth random motion of the robots of ``start``, forever (use :func:`itertools.islice`).

    Each robot drives forward at a speed that wanders around ``speed`` and turns with a turn rate
    that is an Ornstein-Uhlenbeck process (stationary spread ``turn_sigma`` rad/s, correlation time
    ``turn_tau`` s), steered away from the arena's edges and from its neighbours; a final
    relaxation keeps every pair at least ``min_separation`` apart (centre to centre) and every
    robot ``margin`` inside the arena. The first scene is ``start`` itself (headings wrapped);
    every scene keeps its ids, obstacles, bounds, distractors and occluders (the robots do not
    avoid the obstacles: the motion is for cameras, not for control).

    Parameters
    ----------
    start:
        The first scene: its robots' ids and start poses, its time and its arena ``bounds``
        (required), e.g. from ``flocklab.scenes.random_scene``.
    period:
        Time between scenes, seconds.
    speed:
        Mean forward speed, m/s.
    turn_sigma, turn_tau:
        Spread (rad/s) and correlation time (s) of the random turn rate.
    margin:
        Closest approach of a robot's centre to the arena's edge, metres.
    min_separation:
        Closest approach of two robots' centres, metres (the Khepera is 0.07 m wide).
    rng:
        Seed or generator: the same seed gives the same motion.

    Raises
    ------
    VisionError
        When ``start`` has no bounds, or its bounds leave no room inside the margin.
    """
    if start.bounds is None:
        raise VisionError("motion: the start scene needs arena bounds to keep the robots inside")
    x0, y0, x1, y1 = start.bounds
    lo = np.array([x0 + margin, y0 + margin])
    hi = np.array([x1 - margin, y1 - margin])
    if np.any(hi <= lo):
        raise VisionError(f"motion: arena {start.bounds} leaves no room inside a {margin} m margin")
    gen = np.random.default_rng(rng)
    n_robots = start.n_robots
    middle = (lo + hi) / 2
    half = (hi - lo) / 2
    xy = np.array(start.xy)
    theta = np.array(start.theta)
    omega = np.zeros(n_robots)
    v = np.full(n_robots, speed)
    decay = math.exp(-period / turn_tau)
    kick = turn_sigma * math.sqrt(1.0 - decay * decay)
    k = 0
    while True:
        yield replace(start, t=start.t + k * period, xy=xy.copy(), theta=wrap_angle(theta))
        k += 1
        if n_robots == 0:
            continue
        omega = decay * omega + kick * gen.standard_normal(n_robots)
        v = decay * v + (1 - decay) * speed + 0.2 * speed * kick * gen.standard_normal(n_robots)
        v = np.clip(v, 0.3 * speed, 1.6 * speed)
        heading = np.column_stack([np.cos(theta), np.sin(theta)])
        # Steering: away from the edges (towards the middle when an edge is near) and from neighbours.
        rel = xy - middle
        edge = np.minimum(half - np.abs(rel), 0.15).min(axis=1)
        wall_weight = np.clip(1.0 - edge / 0.15, 0.0, 1.0) ** 2
        diff = xy[:, None, :] - xy[None, :, :]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        np.fill_diagonal(dist, np.inf)
        near = np.clip(1.0 - (dist - min_separation) / 0.1, 0.0, 1.0)
        away = (near / np.where(np.isfinite(dist) & (dist > 1e-12), dist, 1.0))[..., None] * diff
        to_middle = -rel / np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-6)[:, None]
        desire = to_middle * wall_weight[:, None] + away.sum(axis=1)
        steer = heading[:, 0] * desire[:, 1] - heading[:, 1] * desire[:, 0]
        theta = theta + (omega + 4.0 * steer) * period
        step = v * period
        new_xy = xy + step[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
        xy = _separate(np.clip(new_xy, lo, hi), min_separation, lo, hi)


def circle_motion(
    n_robots: int,
    *,
    ids: np.ndarray | list[int] | None = None,
    radius: float = 0.3,
    centre: tuple[float, float] = (0.0, 0.0),
    period: float = 0.1,
    speed: float = 0.05,
    t0: float = 0.0,
    bounds: tuple[float, float, float, float] | None = None,
) -> Iterator[Scene]:
    """Robots evenly spaced on a circle, all driving counter-clockwise along it, forever.

    ``ids`` default to ``1..n_robots``; ``radius`` and ``centre`` in metres, ``period`` and ``t0``
    in seconds, ``speed`` in m/s along the circle, ``bounds`` the arena of the scenes (metres, or
    ``None``). The robots' centres are ``2 radius sin(pi / n)`` apart.
    """
    id_arr = _ids(n_robots, ids)
    phase0 = 2 * math.pi * np.arange(n_robots) / max(n_robots, 1)
    w = speed / radius
    k = 0
    while True:
        t = t0 + k * period
        phase = phase0 + w * (t - t0)
        xy = np.column_stack([centre[0] + radius * np.cos(phase), centre[1] + radius * np.sin(phase)])
        yield Scene(t=t, ids=id_arr, xy=xy, theta=wrap_angle(phase + math.pi / 2), bounds=bounds)
        k += 1
