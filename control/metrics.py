"""Flocking metrics of the paper's Sec. II, on a configuration of the whole fleet.

Positions are ``(N, l)`` arrays in the world frame, metres. The r-graph has an edge between robots
``i`` and ``j`` when ``|p_i - p_j| < r`` (strictly, as the paper's neighbour set), tested as
``|p_i - p_j|^2 < r * r`` like the controllers' neighbour search, so both agree on the boundary.

Reading of eq. (3), the deviation energy::

    E(p) = 1 / (|E| + 1) * sum_i sum_{j in N_i} (|p_i - p_j| - d)^2

The double sum runs over ordered pairs, so every undirected edge counts twice; ``|E|`` is the size of
the undirected graph, i.e. the number of undirected edges (Olfati-Saber's convention, which the paper
inherits). Hence ``E = 2 * sum_edges (len - d)^2 / (n_edges + 1)``, about twice the mean squared edge
deviation: the stricter of the two readings.

The pairs closer than ``r`` come from the uniform grid of :mod:`control.neighbours` (cost linear in
N at a given density); :func:`measure` can take the r-graph a controller already found on the same
positions (``ControlOutput.pairs``) instead of searching again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from control.errors import ControlError
from control.neighbours import RangePairs, edges_within, pairs_within


def edges(positions: np.ndarray, r: float) -> np.ndarray:
    """Undirected edges of the r-graph as an ``(E, 2)`` int array of ``i < j``, sorted."""
    p = np.asarray(positions, dtype=float)
    if len(p) < 2:
        return np.empty((0, 2), dtype=np.intp)
    return edges_within(p, r)[0].astype(np.intp)


def edge_lengths(positions: np.ndarray, edge_list: np.ndarray) -> np.ndarray:
    """Length (m) of each edge of ``edge_list`` (E, 2)."""
    p = np.asarray(positions, dtype=float)
    return np.linalg.norm(p[edge_list[:, 0]] - p[edge_list[:, 1]], axis=1)


def deviation_energy(positions: np.ndarray, d: float, r: float) -> float:
    """Deviation energy of eq. (3), m^2 (see the module docstring for the reading); 0 without edges."""
    e = edges(positions, r)
    dev = edge_lengths(positions, e) - d
    return float(2.0 * np.sum(dev**2) / (len(e) + 1))


def lattice_tolerance(positions: np.ndarray, d: float, r: float) -> float:
    """Smallest ``delta`` (m) for which the configuration is a quasi-alpha-lattice (eq. 2).

    The largest ``|len - d|`` over the edges of the r-graph; 0 when there is no edge.
    """
    e = edges(positions, r)
    if len(e) == 0:
        return 0.0
    return float(np.max(np.abs(edge_lengths(positions, e) - d)))


def _graph(pairs: RangePairs) -> csr_array:
    """The r-graph in the grid's sorted index space as a CSR matrix of the pairs ``a -> b``
    (``a`` is non-decreasing: the rows are ready without a sort). Built in the types that
    :func:`scipy.sparse.csgraph.connected_components` works in (float64 data, int32 indices
    while they fit), so it makes no copy."""
    n, count = len(pairs.order), len(pairs.a)
    index = np.int32 if max(n, count) < 2**31 else np.int64
    indptr = np.zeros(n + 1, dtype=index)
    np.cumsum(np.bincount(pairs.a, minlength=n), out=indptr[1:])
    return csr_array((np.ones(count), pairs.b.astype(index), indptr), shape=(n, n))


#: Up to this many robots, the components are counted by a union-find over the pairs (a lab's
#: fleet: scipy's sparse graph costs more to build than the few pairs cost to join).
_UNION_FIND_MAX = 48


def _component_count(pairs: RangePairs) -> int:
    """The number of connected components of the r-graph ``pairs``."""
    n = len(pairs.order)
    if n > _UNION_FIND_MAX:
        return int(connected_components(_graph(pairs), directed=False, return_labels=False))
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]  # path halving
            i = parent[i]
        return i

    count = n
    for i, j in zip(pairs.a.tolist(), pairs.b.tolist(), strict=True):
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[ri] = rj
            count -= 1
    return count


def components(positions: np.ndarray, r: float) -> tuple[int, np.ndarray]:
    """Connected components of the r-graph: their number and the ``(N,)`` label of each robot.

    Labels number the components in the order of their lowest robot index (robot 0 is in 0).
    """
    p = np.asarray(positions, dtype=float)
    n = len(p)
    if n == 0:
        return 0, np.empty((0,), dtype=np.int32)
    pairs = pairs_within(p, r)
    count, sorted_labels = connected_components(_graph(pairs), directed=False)
    labels = np.empty(n, dtype=np.int64)
    labels[pairs.order] = sorted_labels
    first = np.full(count, n, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n))
    rank = np.empty(count, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(count)
    return int(count), rank[labels].astype(np.int32)


def min_distance(positions: np.ndarray) -> float:
    """Smallest distance (m) between two robot centres; ``inf`` with fewer than two robots."""
    p = np.asarray(positions, dtype=float)
    if len(p) < 2:
        return float("inf")
    dist, _ = cKDTree(p).query(p, k=2)
    return float(np.min(dist[:, 1]))


def centroid_distance(positions: np.ndarray, point: np.ndarray) -> float:
    """Distance (m) of the fleet's centroid to ``point`` (the rendez-vous point)."""
    p = np.asarray(positions, dtype=float)
    return float(np.linalg.norm(p.mean(axis=0) - np.asarray(point, dtype=float)))


def convergence_time(times: np.ndarray, energies: np.ndarray, threshold: float) -> float | None:
    """First time after which the energy stays below ``threshold`` to the end of the record.

    Parameters
    ----------
    times:
        ``(T,)`` sample times, seconds, increasing.
    energies:
        ``(T,)`` deviation energy (or any index) at those times.
    threshold:
        Level to stay strictly below.

    Returns
    -------
    The time of the first sample of the final run of samples below ``threshold``, or ``None`` when
    the last sample is not below it (or there is none).
    """
    t = np.asarray(times, dtype=float)
    e = np.asarray(energies, dtype=float)
    above = np.flatnonzero(~(e < threshold))
    if len(e) == 0 or (len(above) and above[-1] == len(e) - 1):
        return None
    first = 0 if len(above) == 0 else above[-1] + 1
    return float(t[first])


class ConvergenceTracker:
    """Streaming :func:`convergence_time`: feed ``(t, value)`` per tick, read :attr:`time`."""

    def __init__(self, threshold: float) -> None:
        self.threshold = float(threshold)
        self.time: float | None = None

    def update(self, t: float, value: float) -> None:
        """Record one sample at time ``t`` (s)."""
        if value < self.threshold:
            if self.time is None:
                self.time = float(t)
        else:
            self.time = None


@dataclass(frozen=True)
class FlockMetrics:
    """The metrics of one configuration, SI units.

    Attributes
    ----------
    deviation_energy:
        Eq. (3), m^2. ``deviation_energy_normalized`` is it divided by ``d^2``.
    delta:
        Quasi-alpha-lattice tolerance, m.
    edges:
        Number of undirected edges of the r-graph.
    components:
        Connected components of the r-graph.
    min_distance:
        Smallest distance between two robots, m (``inf`` for one robot).
    centroid_to_rendezvous:
        Distance of the centroid to the rendez-vous point, m; ``None`` without one.
    """

    deviation_energy: float
    deviation_energy_normalized: float
    delta: float
    edges: int
    components: int
    min_distance: float
    centroid_to_rendezvous: float | None


def measure(
    positions: np.ndarray,
    d: float,
    r: float,
    rendezvous: np.ndarray | None = None,
    *,
    pairs: RangePairs | None = None,
) -> FlockMetrics:
    """All metrics of a configuration, from one r-graph.

    Parameters
    ----------
    positions:
        ``(N, l)`` world positions, m (``l`` = 2 or 3).
    d, r:
        Lattice scale and interaction range, m.
    rendezvous:
        ``(l,)`` rendez-vous point, m, or ``None``.
    pairs:
        The r-graph of exactly these positions with this ``r`` (``ControlOutput.pairs`` of a
        controller that was given them), or ``None`` to find it here.

    The closest pair lies in the r-graph whenever it has an edge; only a fleet where no robot
    sees another falls back to a KD-tree for :attr:`FlockMetrics.min_distance`.
    """
    p = np.asarray(positions, dtype=float)
    n = len(p)
    if n < 2:
        return FlockMetrics(
            deviation_energy=0.0, deviation_energy_normalized=0.0, delta=0.0, edges=0,
            components=n, min_distance=float("inf"),
            centroid_to_rendezvous=None if rendezvous is None or n == 0 else centroid_distance(p, rendezvous),
        )
    if pairs is None:
        pairs = pairs_within(p, r)
    elif pairs.r != r or len(pairs.order) != n:
        raise ControlError(f"the r-graph handed to the metrics is of {len(pairs.order)} robots and r = "
                           f"{pairs.r} m, not of these {n} robots and r = {r} m")
    # Summed in the order of the sorted edge list (i, j), so E is the same to the last bit
    # whatever order the grid found the pairs in.
    d2 = pairs.squared_distances[pairs.edge_order()]
    dev = np.sqrt(d2) - d
    energy = float(2.0 * np.sum(dev**2) / (len(dev) + 1))
    count = _component_count(pairs)
    return FlockMetrics(
        deviation_energy=energy,
        deviation_energy_normalized=energy / d**2,
        delta=float(np.max(np.abs(dev))) if len(dev) else 0.0,
        edges=int(len(dev)),
        components=count,
        min_distance=float(np.sqrt(d2.min())) if len(d2) else min_distance(p),
        centroid_to_rendezvous=None if rendezvous is None else centroid_distance(p, rendezvous),
    )
