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

    Dart throwing: candidates are drawn uniformly in the box, in batches, and taken in order, each
    kept when no kept point lies closer than ``min_spacing`` (and, with ``reach``, some kept point
    lies closer than ``reach``). Every point lies in the closed box. The batch is decided at once
    rather than candidate by candidate (see :func:`_accepted`), with the same result: a seed gives
    the same start as a loop over the candidates would, to the last bit.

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
    spacing = _Range(float(min_spacing))
    reach_range = None if reach is None else _Range(float(reach))
    kept = np.empty((n, dim))
    count = 0
    budget = 200 * n + 1000
    while count < n and budget > 0:
        batch = gen.uniform(-half, half, size=(min(budget, 4 * (n - count) + 16), dim))
        budget -= len(batch)
        # The batch's candidates in prefixes of about twice the robots still missing: those
        # beyond the n-th kept one are drawn (the generator's sequence) but never looked at.
        done = 0
        while done < len(batch) and count < n:
            part = batch[done:done + max(1024, 2 * (n - count))]
            done += len(part)
            taken = _accepted(part, kept[:count], spacing, reach_range)[: n - count]
            kept[count:count + len(taken)] = part[taken]
            count += len(taken)
    if count < n:
        area = " x ".join(f"{e:g}" for e in edges)
        raise ConfigError(f"cannot place {n} robots {min_spacing} m apart in a {area} m start area: enlarge it")
    return kept + c


class _Range:
    """A distance ``size`` (m) and its hash grid: cells of ``size`` metres, cell ``floor(x / size)``
    per axis. Two points are "within" when their cells differ by at most one on every axis and
    their squared distance (summed over the axes in order) is below ``size**2``."""

    def __init__(self, size: float) -> None:
        self.size = size
        self.limit = size**2

    def pairs(self, query: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every ``(q, j)`` with ``query[q]`` within ``size`` of ``ref[j]``, as two int arrays."""
        m, dim = query.shape
        if m == 0 or len(ref) == 0:
            return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
        cq = np.floor(query / self.size).astype(np.int64)
        cr = np.floor(ref / self.size).astype(np.int64)
        lo = np.minimum(cq.min(axis=0), cr.min(axis=0)) - 1  # a margin cell on each side
        shape = np.maximum(cq.max(axis=0), cr.max(axis=0)) - lo + 2
        if float(np.prod(shape.astype(float))) >= 2.0**62:
            # A box of more cells than int64 keys: number each axis's cells c - 1, c, c + 1 of the
            # points in order. Neighbouring cells keep neighbouring numbers, others stay apart.
            cq, cr, shape = _renumbered(cq, cr)
            lo = np.zeros(dim, dtype=np.int64)
        strides = np.concatenate(([1], np.cumprod(shape[:-1]))).astype(np.int64)
        kq, kr = (cq - lo) @ strides, (cr - lo) @ strides
        order = np.argsort(kr, kind="stable")
        sorted_kr = kr[order]
        # Cells x-1 .. x+1 of one row are contiguous keys: one range per row of the 3^(l-1) rows.
        rows = np.array([np.dot(off, strides[1:]) for off in itertools.product((-1, 0, 1), repeat=dim - 1)])
        centre = (kq[:, None] + rows[None, :]).ravel()
        start = np.searchsorted(sorted_kr, centre - 1, side="left")
        length = np.searchsorted(sorted_kr, centre + 1, side="right") - start
        first = np.cumsum(length) - length
        j = order[np.arange(int(length.sum())) - np.repeat(first - start, length)]
        q = np.repeat(np.repeat(np.arange(m), len(rows)), length)
        d2 = (query[q, 0] - ref[j, 0]) ** 2
        for axis in range(1, dim):
            d2 = d2 + (query[q, axis] - ref[j, axis]) ** 2
        keep = d2 < self.limit
        return q[keep], j[keep]


def _accepted(
    candidates: np.ndarray, kept: np.ndarray, spacing: _Range, reach: _Range | None
) -> np.ndarray:
    """Indices (increasing) of the ``candidates`` that taking them one by one in order keeps.

    A candidate is kept when no kept point and no earlier kept candidate lies within the spacing
    and, with ``reach``, some does lie within reach (the very first point of a start needs none).
    The order-dependence is resolved in rounds instead of a loop over candidates: a candidate is
    kept once every earlier candidate within the spacing is dropped (and one within reach, or a
    kept point, anchors it); dropped once an earlier candidate within the spacing is kept (or,
    with ``reach``, once nothing can anchor it any more). Each round decides at least the first
    undecided candidate, and a few rounds decide them all.
    """
    m = len(candidates)
    blocked = np.zeros(m, dtype=bool)
    blocked[spacing.pairs(candidates, kept)[0]] = True
    su, sv = _earlier(*spacing.pairs(candidates, candidates))
    if reach is None:
        anchored = np.ones(m, dtype=bool)
        ru = rv = np.empty(0, dtype=np.int64)
    else:
        anchored = np.zeros(m, dtype=bool)
        anchored[reach.pairs(candidates, kept)[0]] = True
        if len(kept) == 0:
            anchored[:1] = True  # the first point of the start
        ru, rv = _earlier(*reach.pairs(candidates, candidates))
    undecided = ~blocked
    kept_now = np.zeros(m, dtype=bool)
    while undecided.any():
        alive = undecided | kept_now  # not dropped
        # Only edges into undecided candidates matter from now on.
        s_live, r_live = undecided[sv], undecided[rv]
        su, sv, ru, rv = su[s_live], sv[s_live], ru[r_live], rv[r_live]
        near_alive = _any_at(sv[alive[su]], m)
        near_kept = _any_at(sv[kept_now[su]], m)
        reach_kept = _any_at(rv[kept_now[ru]], m)
        reach_alive = _any_at(rv[alive[ru]], m)
        keep = undecided & ~near_alive & (anchored | reach_kept)
        drop = undecided & (near_kept | ~(anchored | reach_alive))
        kept_now |= keep
        undecided &= ~(keep | drop)
    return np.flatnonzero(kept_now)


def _renumbered(cq: np.ndarray, cr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells ``(m, l)`` and ``(k, l)`` renumbered per axis over the values ``c - 1, c, c + 1``
    (from 1, so 0 and the last number + 1 are margins), and the grid shape they span."""
    out_q, out_r, shape = np.empty_like(cq), np.empty_like(cr), np.empty(cq.shape[1], dtype=np.int64)
    for axis in range(cq.shape[1]):
        c = np.concatenate([cq[:, axis], cr[:, axis]])
        values = np.unique(np.concatenate([c - 1, c, c + 1]))
        out_q[:, axis] = np.searchsorted(values, cq[:, axis]) + 1
        out_r[:, axis] = np.searchsorted(values, cr[:, axis]) + 1
        shape[axis] = len(values) + 2
    return out_q, out_r, shape


def _earlier(q: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pairs of a batch with itself as ``(earlier, later)`` candidate indices."""
    ahead = j < q
    return j[ahead], q[ahead]


def _any_at(index: np.ndarray, m: int) -> np.ndarray:
    """``(m,)`` bool: True at each ``index``."""
    out = np.zeros(m, dtype=bool)
    out[index] = True
    return out


def random_headings(n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """``(n,)`` headings uniform in ``[-pi, pi)``, radians."""
    return np.random.default_rng(rng).uniform(-np.pi, np.pi, size=n)
