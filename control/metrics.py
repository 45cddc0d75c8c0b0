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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

def edges(positions: np.ndarray, r: float) -> np.ndarray:
    """Undirected edges of the r-graph as an ``(E, 2)`` int array of ``i < j``, sorted.

    Found with a KD-tree, so the cost grows as ``N log N``, not ``N^2``.
    """
    p = np.asarray(positions, dtype=float)
    if len(p) < 2:
        return np.empty((0, 2), dtype=np.intp)
    pairs = cKDTree(p).query_pairs(r, output_type="ndarray")
    if len(pairs) == 0:
        return np.empty((0, 2), dtype=np.intp)
    pairs = np.sort(pairs, axis=1)
    diff = p[pairs[:, 0]] - p[pairs[:, 1]]
    pairs = pairs[np.sum(diff * diff, axis=1) < r * r]
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order].astype(np.intp)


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


def components(positions: np.ndarray, r: float) -> tuple[int, np.ndarray]:
    """Connected components of the r-graph: their number and the ``(N,)`` label of each robot."""
    n = len(positions)
    if n == 0:
        return 0, np.empty((0,), dtype=np.int32)
    e = edges(positions, r)
    graph = coo_array((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    return int(count), labels.astype(np.int32)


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
    positions: np.ndarray, d: float, r: float, rendezvous: np.ndarray | None = None
) -> FlockMetrics:
    """All metrics of a configuration, sharing one neighbour search.

    Parameters
    ----------
    positions:
        ``(N, l)`` world positions, m.
    d, r:
        Lattice scale and interaction range, m.
    rendezvous:
        ``(l,)`` rendez-vous point, m, or ``None``.
    """
    p = np.asarray(positions, dtype=float)
    n = len(p)
    e = edges(p, r)
    dev = edge_lengths(p, e) - d
    energy = float(2.0 * np.sum(dev**2) / (len(e) + 1))
    if n:
        graph = coo_array((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        count = int(connected_components(graph, directed=False)[0])
    else:
        count = 0
    return FlockMetrics(
        deviation_energy=energy,
        deviation_energy_normalized=energy / d**2,
        delta=float(np.max(np.abs(dev))) if len(e) else 0.0,
        edges=int(len(e)),
        components=count,
        min_distance=min_distance(p),
        centroid_to_rendezvous=None if rendezvous is None or n == 0 else centroid_distance(p, rendezvous),
    )
