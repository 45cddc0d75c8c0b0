"""Fixed-radius neighbour search on a uniform grid, vectorised, cost linear in the number of robots.

Points are binned into cells of side ``r`` (a hair wider, against rounding) and sorted by cell
key (x fastest). The cells ``x-1 .. x+1`` of one row of the grid are then contiguous in the sorted
order, so the candidates of a point are a few contiguous ranges of that order. Each unordered pair
is measured once: a point looks only at later points (the rest of its own row range and the rows
with larger keys, half of the ``3^l`` cell stencil). Range starts come from a dense table of cell
starts (a binary search when the grid is sparse). With ``c`` robots per cell the work is
``O(N 3^l c / 2)`` plus one sort of ``N`` integer keys: linear at a given density, instead of the
``O(N^2)`` of all pairs. Robots are bodies (a Khepera is 7 cm wide), so ``c`` is bounded in
practice; a degenerate pile of robots on one spot costs quadratic time, but the candidates are
expanded in chunks, so memory stays bounded. The ``k`` nearest are then picked by scatter-minimum
(:func:`numpy.minimum.at`), which needs no grouping, in the sorted index space, where both ends of
a pair are close in memory.

A fleet of a lab's size (up to ``_ALL_PAIRS_MAX`` robots) skips the grid: every pair is
measured directly, with the same arithmetic, and the ``k`` nearest come from one stable sort of
each row of the distance matrix; both paths give the same result.

Distances are compared as ``squared_norm(p_i - p_j) < r * r``, the same expression the per-robot
view uses (:func:`control.local_view.sense`), so both agree on every boundary case.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from control.errors import ControlError
from control.tasks import squared_norm

#: Up to this many grid cells per robot, cell starts live in a dense table; beyond, the grid is
#: sparse and ranges are found by binary search (same result, ``O(N log N)``).
_DENSE_CELLS_PER_POINT = 8
#: Candidate pairs per chunk of the expansion (a chunk holds whole points, so it may exceed it).
_CHUNK_PAIRS = 65536
#: Up to this many robots, every pair is measured directly (a lab's fleet: the grid's few dozen
#: array operations cost more than the ``N (N - 1) / 2`` distances); the result is the same.
_ALL_PAIRS_MAX = 48


@dataclass(frozen=True)
class RangePairs:
    """Every unordered pair of robots strictly within ``r``, once: the r-graph as the grid found it.

    Pairs are held in the grid's cell-sorted index space (where both ends are close in memory);
    ``order`` maps it back to the callers' robot indices.

    Attributes
    ----------
    r:
        The range, m.
    order:
        ``(N,)`` int64: sorted position -> robot index.
    a, b:
        ``(P,)`` int64 sorted positions of each pair's two ends, ``a < b``, ``a`` non-decreasing.
    squared_distances:
        ``(P,)`` ``squared_norm(p_i - p_j)`` of each pair, m^2 (``< r * r``).
    """

    r: float
    order: np.ndarray
    a: np.ndarray
    b: np.ndarray
    squared_distances: np.ndarray

    def _ends(self) -> tuple[np.ndarray, np.ndarray]:
        i, j = self.order[self.a], self.order[self.b]
        return np.minimum(i, j), np.maximum(i, j)

    def edge_order(self) -> np.ndarray:
        """``(P,)`` the permutation of the pairs that sorts them as edges ``(i < j)`` by ``i``
        then ``j`` (robot indices)."""
        lo, hi = self._ends()
        # One int64 key per edge (unique, so any sort gives the same order), far cheaper to sort
        # than the two columns with a lexsort. N^2 stays below 2^63 up to N = 3e9.
        return np.argsort(lo * len(self.order) + hi)

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """``(E, 2)`` int64 robot indices ``i < j`` sorted by ``i`` then ``j``, and the ``(E,)``
        squared distances (m^2) in that order."""
        sort = self.edge_order()
        lo, hi = self._ends()
        return np.stack([lo[sort], hi[sort]], axis=1), self.squared_distances[sort]


@dataclass(frozen=True)
class Neighbours:
    """The ``k`` nearest neighbours within ``r`` of every robot.

    Attributes
    ----------
    indices:
        ``(N, k)`` int64 robot indices, closest first (equal distances: lower index first),
        padded with -1.
    squared_distances:
        ``(N, k)`` their squared distances, m^2, padded with ``inf``.
    counts:
        ``(N,)`` int64 number of robots strictly within ``r`` (all of them, not capped at ``k``).
    pairs:
        The r-graph they were picked from (for the metrics of the same positions).
    """

    indices: np.ndarray
    squared_distances: np.ndarray
    counts: np.ndarray
    pairs: RangePairs


def _check(positions: np.ndarray, r: float) -> np.ndarray:
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] not in (2, 3):
        raise ControlError(f"positions must have shape (N, 2) or (N, 3), got {positions.shape}")
    if not np.isfinite(positions).all():
        raise ControlError("positions contain NaN or infinite values")
    if not (np.isfinite(r) and r > 0.0):
        raise ControlError(f"interaction range r = {r} must be a positive finite number")
    return positions


@np.errstate(under="ignore", over="ignore")  # a span too wide to square is an inf: no pair
def _all_pairs(
    positions: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_grid_pairs` of a few robots by measuring every pair (identity order, ``a < b``).

    ``d2`` is summed as in :func:`_grid_pairs`, coordinate by coordinate of ``p_b - p_a``, so both
    give the same bits.
    """
    n, dim = positions.shape
    a, b = np.triu_indices(n, 1)
    delta = [positions[b, axis] - positions[a, axis] for axis in range(dim)]
    d2 = delta[0] * delta[0]
    for extra in delta[1:]:
        d2 = d2 + extra * extra
    keep = np.flatnonzero(d2 < r * r)
    return np.arange(n, dtype=np.int64), a[keep].astype(np.int64), b[keep].astype(np.int64), d2[keep]


@np.errstate(under="ignore")
def _grid_pairs(
    positions: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every unordered pair within ``r``, once, in cell-sorted index space.

    Returns ``order`` (``(N,)``, sorted position -> caller's index) and ``a``, ``b``, ``d2``
    (``(P,)``): sorted positions ``a < b`` with ``squared_norm(p_a - p_b) < r * r``.
    """
    n, dim = positions.shape
    # Cells a hair wider than r, so rounding can never put two points closer than r two cells
    # apart. Coordinates are shifted to be >= 0, so truncation is floor; +1 leaves a margin cell.
    inv_cell = 1.0 / (r * (1.0 + 1e-9))
    lo = positions.min(axis=0)
    with np.errstate(over="ignore"):  # an absurd span overflows to inf and is refused below
        cells_bound = float(np.prod((positions.max(axis=0) - lo) * inv_cell + 3.0))
    if not cells_bound < 2.0**62:
        raise ControlError(f"positions span too many cells of size r = {r} for a grid")
    cells = [((positions[:, a] - lo[a]) * inv_cell).astype(np.int64) + 1 for a in range(dim)]
    shape = [int(c.max()) + 2 for c in cells]  # and a margin cell on the far side
    n_cells = float(np.prod(np.array(shape, dtype=float)))
    strides = np.concatenate(([1], np.cumprod(shape[:-1]))).astype(np.int64)
    keys = cells[0]
    for axis in range(1, dim):
        keys = keys + cells[axis] * strides[axis]
    order = np.argsort(keys)  # any order within a cell will do (ties are broken by id later)
    sorted_keys = keys[order]
    # One coordinate per contiguous array: gathers from 1-D arrays are far faster than rows.
    coords = [positions[:, axis][order] for axis in range(dim)]
    # Row offsets (in the axes other than x) with a larger key: their x-1 .. x+1 ranges hold
    # only later points. The own row (offset 0) is scanned from the point itself onward.
    offsets = [np.dot(off, strides[1:]) for off in itertools.product((-1, 0, 1), repeat=dim - 1)]
    later = np.array([0] + sorted(o for o in offsets if o > 0), dtype=np.int64)
    centre = sorted_keys[:, None] + later[None, :]
    if n_cells <= _DENSE_CELLS_PER_POINT * n + 1024:
        # Dense table of the cells' first points: range lookups are plain gathers.
        count = np.bincount(sorted_keys, minlength=int(n_cells))
        first_in_cell = np.cumsum(count) - count
        start = first_in_cell[centre - 1]
        stop = first_in_cell[centre + 1] + count[centre + 1]
    else:
        # Sparse grid (robots far apart): binary search in the sorted keys instead.
        start = np.searchsorted(sorted_keys, centre - 1, side="left")
        stop = np.searchsorted(sorted_keys, centre + 1, side="right")
    start[:, 0] = np.arange(1, n + 1)  # own row: only the points after this one
    length = np.maximum(stop - start, 0)
    candidates = sum(length[:, c] for c in range(len(later)))
    # Chunks of points with about _CHUNK_PAIRS candidates each keep the work arrays in cache
    # (about 1.5x faster at 100 000 robots) and bound the memory in dense clusters.
    reach = np.cumsum(candidates)
    bounds = np.unique(np.searchsorted(reach, np.arange(0, reach[-1], _CHUNK_PAIRS), "right"))
    bounds = np.append(bounds[bounds < n], n)
    if bounds[0] != 0:
        bounds = np.insert(bounds, 0, 0)
    r2 = r * r
    pieces = []
    for lo_pt, hi_pt in zip(bounds[:-1], bounds[1:], strict=True):
        seg_start = start[lo_pt:hi_pt].ravel()
        seg_length = length[lo_pt:hi_pt].ravel()
        per_point = candidates[lo_pt:hi_pt]
        # Expand the ranges into candidate pairs (a, b), both in sorted order, a < b.
        first = np.cumsum(seg_length) - seg_length
        total = int(first[-1] + seg_length[-1])
        b = np.arange(total) - np.repeat(first - seg_start, seg_length)
        # a is non-decreasing, so p[a] is a repeat (cheaper than a gather).
        delta = [c[b] - np.repeat(c[lo_pt:hi_pt], per_point) for c in coords]
        d2 = delta[0] * delta[0]
        for extra in delta[1:]:
            d2 = d2 + extra * extra
        keep = np.flatnonzero(d2 < r2)
        a = np.repeat(np.arange(lo_pt, hi_pt), per_point)
        pieces.append((a[keep], b[keep], d2[keep]))
    a, b, d2 = (np.concatenate(part) for part in zip(*pieces, strict=True))
    return order, a, b, d2


def pairs_within(positions: np.ndarray, r: float) -> RangePairs:
    """Every unordered pair of robots strictly closer than ``r``, once: found on the grid, or, for
    up to ``_ALL_PAIRS_MAX`` robots, by measuring every pair (the same pairs and distances).

    Parameters
    ----------
    positions:
        ``(N, l)`` positions, m, ``l`` = 2 or 3.
    r:
        Range, m.
    """
    positions = _check(positions, r)
    if positions.shape[0] == 0:
        empty = np.empty(0, dtype=np.int64)
        return RangePairs(float(r), empty, empty, empty, np.empty(0))
    n = positions.shape[0]
    arrays = _all_pairs(positions, r) if n <= _ALL_PAIRS_MAX else _grid_pairs(positions, r)
    for array in arrays:  # shared by the controller and the metrics: read-only
        array.flags.writeable = False
    return RangePairs(float(r), *arrays)


def edges_within(positions: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """The edges of the paper's r-graph (Sec. II): pairs strictly closer than ``r``.

    Parameters
    ----------
    positions:
        ``(N, l)`` positions, m, ``l`` = 2 or 3.
    r:
        Range, m.

    Returns
    -------
    edges:
        ``(E, 2)`` int64 robot indices ``i < j``, sorted by ``i`` then ``j``.
    d2:
        ``(E,)`` squared distances ``squared_norm(p_i - p_j)``, m^2.
    """
    return pairs_within(positions, r).edges()


def nearest_within(positions: np.ndarray, r: float, k: int) -> Neighbours:
    """The ``k`` nearest robots strictly within ``r`` of every robot, sorted by distance.

    Parameters
    ----------
    positions:
        ``(N, l)`` positions, m.
    r:
        Interaction range, m.
    k:
        How many to return per robot (``>= 0``).
    """
    if k < 0:
        raise ControlError(f"k = {k} must be >= 0")
    pairs = pairs_within(positions, r)
    n = len(pairs.order)
    if n == 0:
        return Neighbours(
            np.full((0, k), -1, dtype=np.int64), np.full((0, k), np.inf), np.zeros(0, np.int64), pairs
        )
    order, a, b, d2 = pairs.order, pairs.a, pairs.b, pairs.squared_distances
    if n <= _ALL_PAIRS_MAX:
        return _nearest_of_few(pairs, k)
    # Work in the cell-sorted index space, where a pair's two ends are close in memory, with
    # the callers' ids only to break ties; each pair is seen from both ends (a, b) and (b, a).
    id_a, id_b = order[a], order[b]
    rem_a, rem_b = d2.copy(), d2.copy()  # pairs.squared_distances stays whole
    never = np.iinfo(np.int64).max
    columns, distances = [], []
    for _ in range(k):
        # Per row, the smallest (distance, id): scatter-min of distances, then of tied ids.
        best = np.full(n, np.inf)
        np.minimum.at(best, a, rem_a)
        np.minimum.at(best, b, rem_b)
        hit_a = np.flatnonzero(rem_a == best[a])
        hit_b = np.flatnonzero(rem_b == best[b])
        best_id = np.full(n, never)
        np.minimum.at(best_id, a[hit_a], id_b[hit_a])
        np.minimum.at(best_id, b[hit_b], id_a[hit_b])
        rem_a[hit_a[id_b[hit_a] == best_id[a[hit_a]]]] = np.inf
        rem_b[hit_b[id_a[hit_b] == best_id[b[hit_b]]]] = np.inf
        columns.append(np.where(best < np.inf, best_id, -1))
        distances.append(best)
    # Back to the callers' order.
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    counts = (np.bincount(a, minlength=n) + np.bincount(b, minlength=n))[rank].astype(np.int64)
    if k == 0:
        return Neighbours(np.full((n, 0), -1, np.int64), np.full((n, 0), np.inf), counts, pairs)
    return Neighbours(
        np.column_stack([c[rank] for c in columns]),
        np.column_stack([c[rank] for c in distances]),
        counts,
        pairs,
    )


def _nearest_of_few(pairs: RangePairs, k: int) -> Neighbours:
    """:func:`nearest_within` for the pairs of :func:`_all_pairs` (identity order): one stable
    sort of each robot's row of the distance matrix (equal distances: lower index first)."""
    n = len(pairs.order)
    table = np.full((n, n), np.inf)
    table[pairs.a, pairs.b] = pairs.squared_distances
    table[pairs.b, pairs.a] = pairs.squared_distances
    counts = np.isfinite(table).sum(axis=1).astype(np.int64)
    width = min(k, n)
    near = np.argsort(table, axis=1, kind="stable")[:, :width]
    distances = np.full((n, k), np.inf)
    distances[:, :width] = np.take_along_axis(table, near, axis=1)
    indices = np.full((n, k), -1, dtype=np.int64)
    indices[:, :width] = np.where(np.isfinite(distances[:, :width]), near, -1)
    return Neighbours(indices, distances, counts, pairs)
