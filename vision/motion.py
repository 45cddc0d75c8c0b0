"""Moving robots for synthetic runs: smooth random paths on the table that never overlap.

Each generator yields :class:`~vision.world.WorldState` at a fixed period, deterministic for a
given ``rng``. Robots drive like unicycles (they move along their heading), so the heading a test
measures is the direction of motion.

Frames and units: world frame (the table's centre at the origin, its long side along ``X``),
metres, seconds, radians counter-clockwise from ``+X``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from vision.errors import VisionError
from vision.world import WorldState


def _ids(n_robots: int, ids: np.ndarray | list[int] | None) -> np.ndarray:
    if n_robots < 0:
        raise VisionError(f"motion: n_robots must be >= 0, got {n_robots}")
    out = np.arange(1, n_robots + 1) if ids is None else np.asarray(ids, dtype=np.int64).reshape(-1)
    if out.shape[0] != n_robots:
        raise VisionError(f"motion: {out.shape[0]} ids given for {n_robots} robots")
    return out


def random_placement(
    n_robots: int,
    *,
    table: tuple[float, float] = (1.6, 1.0),
    margin: float = 0.06,
    min_separation: float = 0.10,
    rng: np.random.Generator | int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Random positions (``(N, 2)`` m) and headings (``(N,)`` rad) at least ``min_separation`` apart.

    Positions lie at least ``margin`` inside the table's edges.

    Raises
    ------
    VisionError
        When the robots do not fit (after many attempts).
    """
    gen = np.random.default_rng(rng)
    half = np.array([table[0] / 2 - margin, table[1] / 2 - margin])
    if np.any(half <= 0):
        raise VisionError(f"motion: table {table} leaves no room inside a {margin} m margin")
    xy = np.empty((0, 2))
    for _ in range(200):
        need = n_robots - xy.shape[0]
        if need == 0:
            break
        cand = gen.uniform(-half, half, size=(4 * need + 8, 2))
        for p in cand:  # sequential acceptance over candidates (placement only, not a hot path)
            if xy.shape[0] == n_robots:
                break
            if xy.shape[0] == 0 or np.min(np.hypot(*(xy - p).T)) >= min_separation:
                xy = np.vstack([xy, p])
    if xy.shape[0] < n_robots:
        raise VisionError(f"motion: cannot place {n_robots} robots {min_separation} m apart on a {table} m table")
    return xy, gen.uniform(-math.pi, math.pi, size=n_robots)


def _separate(xy: np.ndarray, min_separation: float, half: np.ndarray) -> np.ndarray:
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
        xy = np.clip(xy + push.sum(axis=1) * 1.05, -half, half)
    return xy


def random_motion(
    n_robots: int,
    *,
    ids: np.ndarray | list[int] | None = None,
    table: tuple[float, float] = (1.6, 1.0),
    period: float = 0.1,
    speed: float = 0.08,
    turn_sigma: float = 1.0,
    turn_tau: float = 2.0,
    margin: float = 0.06,
    min_separation: float = 0.10,
    t0: float = 0.0,
    rng: np.random.Generator | int | None = None,
) -> Iterator[WorldState]:
    """Smooth random motion of ``n_robots`` robots, forever (use :func:`itertools.islice`).

    Each robot drives forward at a speed that wanders around ``speed`` and turns with a turn rate
    that is an Ornstein-Uhlenbeck process (stationary spread ``turn_sigma`` rad/s, correlation time
    ``turn_tau`` s), steered away from the table's edges and from its neighbours; a final
    relaxation keeps every pair at least ``min_separation`` apart (centre to centre) and every
    robot ``margin`` inside the table.

    Parameters
    ----------
    n_robots:
        Number of robots.
    ids:
        Their ids (default ``1..n_robots``).
    table:
        ``(length, width)`` of the table, metres.
    period:
        Time between states, seconds.
    speed:
        Mean forward speed, m/s.
    turn_sigma, turn_tau:
        Spread (rad/s) and correlation time (s) of the random turn rate.
    margin:
        Closest approach of a robot's centre to the table's edge, metres.
    min_separation:
        Closest approach of two robots' centres, metres (the Khepera is 0.07 m wide).
    t0:
        Time of the first state, seconds.
    rng:
        Seed or generator: the same seed gives the same motion.
    """
    gen = np.random.default_rng(rng)
    id_arr = _ids(n_robots, ids)
    half = np.array([table[0] / 2 - margin, table[1] / 2 - margin])
    xy, theta = random_placement(n_robots, table=table, margin=margin, min_separation=min_separation, rng=gen)
    omega = np.zeros(n_robots)
    v = np.full(n_robots, speed)
    decay = math.exp(-period / turn_tau)
    kick = turn_sigma * math.sqrt(1.0 - decay * decay)
    k = 0
    while True:
        yield WorldState(t=t0 + k * period, ids=id_arr, xy=xy.copy(), theta=np.angle(np.exp(1j * theta)))
        k += 1
        if n_robots == 0:
            continue
        omega = decay * omega + kick * gen.standard_normal(n_robots)
        v = decay * v + (1 - decay) * speed + 0.2 * speed * kick * gen.standard_normal(n_robots)
        v = np.clip(v, 0.3 * speed, 1.6 * speed)
        heading = np.column_stack([np.cos(theta), np.sin(theta)])
        # Steering: away from the edges (towards the centre when an edge is near) and from neighbours.
        edge = np.minimum(half - np.abs(xy), 0.15).min(axis=1)
        wall_weight = np.clip(1.0 - edge / 0.15, 0.0, 1.0) ** 2
        diff = xy[:, None, :] - xy[None, :, :]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        np.fill_diagonal(dist, np.inf)
        near = np.clip(1.0 - (dist - min_separation) / 0.1, 0.0, 1.0)
        away = (near / np.where(np.isfinite(dist) & (dist > 1e-12), dist, 1.0))[..., None] * diff
        desire = -xy * wall_weight[:, None] / np.maximum(np.hypot(xy[:, 0], xy[:, 1]), 1e-6)[:, None] + away.sum(axis=1)
        steer = heading[:, 0] * desire[:, 1] - heading[:, 1] * desire[:, 0]
        theta = theta + (omega + 4.0 * steer) * period
        step = v * period
        new_xy = xy + step[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
        xy = _separate(np.clip(new_xy, -half, half), min_separation, half)


def circle_motion(
    n_robots: int,
    *,
    ids: np.ndarray | list[int] | None = None,
    radius: float = 0.3,
    centre: tuple[float, float] = (0.0, 0.0),
    period: float = 0.1,
    speed: float = 0.05,
    t0: float = 0.0,
) -> Iterator[WorldState]:
    """Robots evenly spaced on a circle, all driving counter-clockwise along it, forever.

    Parameters as for :func:`random_motion`; ``radius`` and ``centre`` in metres, ``speed`` in m/s
    along the circle. The robots' centres are ``2 radius sin(pi / n)`` apart.
    """
    id_arr = _ids(n_robots, ids)
    phase0 = 2 * math.pi * np.arange(n_robots) / max(n_robots, 1)
    w = speed / radius
    k = 0
    while True:
        t = t0 + k * period
        phase = phase0 + w * (t - t0)
        xy = np.column_stack([centre[0] + radius * np.cos(phase), centre[1] + radius * np.sin(phase)])
        yield WorldState(t=t, ids=id_arr, xy=xy, theta=np.angle(np.exp(1j * (phase + math.pi / 2))))
        k += 1
