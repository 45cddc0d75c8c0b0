"""Start placements: random robot positions a minimum spacing apart, inside a box, and headings.

The one generator of random starts in the project: the simulator's scenarios and the synthetic
camera runs (through the composition root) both draw their robots here. Deterministic for a given
``rng`` (a seed or a :class:`numpy.random.Generator`, never the global state).

Frames and units: world frame, metres, radians.

>>> from control.placement import random_start
>>> p = random_start(5, 2, (1.48, 0.88), 0.10, rng=1)
>>> p.shape, bool(np.all(np.abs(p) <= [0.74, 0.44]))
((5, 2), True)
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from control.errors import ConfigError


def random_start(
    n: int,
    dim: int,
    side: float | Sequence[float],
    min_spacing: float,
    rng: np.random.Generator | int | None = None,
    centre: np.ndarray | Sequence[float] | None = None,
    *,
    reach: float | None = None,
) -> np.ndarray:
    """``(n, dim)`` random positions in a box around ``centre``, pairwise >= ``min_spacing`` apart.

    Parameters
    ----------
    n, dim:
        Number of robots and of space dimensions.
    side:
        Edge of the box, metres: one number for a square (cube), or one edge per axis
        (``(length, width)``: a rectangle such as a table less a margin on each side).
    min_spacing:
        Smallest distance between two robots' centres, metres (> 0).
    rng:
        Seed or generator: the same seed gives the same start.
    centre:
        ``(dim,)`` centre of the box, metres (default: the origin).
    reach:
        With it (metres, > ``min_spacing``), a candidate after the first is kept only when some
        kept point also lies closer than ``reach``: the start's graph of that range is then
        connected (a random connected start, grown from the first point).

    Dart throwing: candidates are drawn uniformly in the box and kept when no kept point lies
    closer than ``min_spacing``, looked up in a hash grid of cells of that size, so each candidate
    costs O(1) and the whole draw O(n). Every point lies in the closed box.

    Raises
    ------
    ConfigError
        When ``200 n + 1000`` candidates did not place ``n`` robots (the box is too small for
        them), or for a spacing, box or reach that cannot work.
    """
    if not min_spacing > 0:
        raise ConfigError(f"start minimum spacing must be a positive number of metres, got {min_spacing!r}")
    if reach is not None and not reach > min_spacing:
        raise ConfigError(f"start reach {reach!r} m must exceed the minimum spacing {min_spacing} m")
    edges = np.asarray(side, dtype=float)
    edges = np.full(dim, float(edges)) if edges.ndim == 0 else edges
    if edges.shape != (dim,) or not np.all(np.isfinite(edges)) or np.any(edges < 0):
        raise ConfigError(f"start area {side!r} must be one edge or {dim} edges of >= 0 metres")
    gen = np.random.default_rng(rng)
    c = np.zeros(dim) if centre is None else np.asarray(centre, dtype=float)
    half = edges / 2
    kept = np.empty((n, dim))
    spacing_grid = _PointGrid(min_spacing, dim)
    reach_grid = _PointGrid(reach, dim) if reach is not None else None
    count = 0
    budget = 200 * n + 1000
    while count < n and budget > 0:
        batch = gen.uniform(-half, half, size=(min(budget, 4 * (n - count) + 16), dim))
        budget -= len(batch)
        for candidate in batch:
            if spacing_grid.any_within(kept, candidate):
                continue
            if reach_grid is not None and count > 0 and not reach_grid.any_within(kept, candidate):
                continue
            kept[count] = candidate
            spacing_grid.add(candidate, count)
            if reach_grid is not None:
                reach_grid.add(candidate, count)
            count += 1
            if count == n:
                break
    if count < n:
        area = " x ".join(f"{e:g}" for e in edges)
        raise ConfigError(f"cannot place {n} robots {min_spacing} m apart in a {area} m start area: enlarge it")
    return kept + c


class _PointGrid:
    """A hash grid of kept points with cells of ``size`` metres: "is any kept point closer than
    ``size`` to this one?" in O(1)."""

    def __init__(self, size: float, dim: int) -> None:
        self.size = float(size)
        self.cells: dict[tuple[int, ...], list[int]] = {}
        self.offsets = list(itertools.product((-1, 0, 1), repeat=dim))

    def _key(self, point: np.ndarray) -> tuple[int, ...]:
        return tuple(int(k) for k in np.floor(point / self.size))

    def any_within(self, kept: np.ndarray, point: np.ndarray) -> bool:
        key = self._key(point)
        near = [j for off in self.offsets for j in self.cells.get(tuple(k + o for k, o in zip(key, off)), ())]
        return bool(near) and bool(np.min(np.sum((kept[near] - point) ** 2, axis=1)) < self.size**2)

    def add(self, point: np.ndarray, index: int) -> None:
        self.cells.setdefault(self._key(point), []).append(index)


def random_headings(n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """``(n,)`` headings uniform in ``[-pi, pi)``, radians."""
    return np.random.default_rng(rng).uniform(-np.pi, np.pi, size=n)
