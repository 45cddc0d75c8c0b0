"""Flocking metrics on hand-made configurations with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from control import NSBFleetController, NSBParams, Obstacles, Rendezvous, metrics
from control.errors import ControlError
from robots.model import KheperaModel

D, R = 0.25, 0.30


def test_equilateral_triangle_is_an_alpha_lattice() -> None:
    p = np.array([[0.0, 0.0], [D, 0.0], [D / 2, D * math.sqrt(3) / 2]])
    m = metrics.measure(p, D, R, rendezvous=np.array([D / 2, D * math.sqrt(3) / 6]))
    assert m.edges == 3 and m.components == 1
    assert m.deviation_energy == pytest.approx(0.0, abs=1e-30)
    assert m.delta == pytest.approx(0.0, abs=1e-15)
    assert m.min_distance == pytest.approx(D)
    assert m.centroid_to_rendezvous == pytest.approx(0.0, abs=1e-15)


def test_deviation_energy_counts_each_edge_twice_over_edges_plus_one() -> None:
    # A path of three robots with edges 0.27 and 0.22 (the ends are 0.49 apart: no edge).
    p = np.array([[0.0, 0.0], [0.27, 0.0], [0.49, 0.0]])
    expected = 2 * (0.02**2 + 0.03**2) / (2 + 1)
    assert metrics.deviation_energy(p, D, R) == pytest.approx(expected)
    assert metrics.lattice_tolerance(p, D, R) == pytest.approx(0.03)
    m = metrics.measure(p, D, R)
    assert m.deviation_energy == pytest.approx(expected)
    assert m.deviation_energy_normalized == pytest.approx(expected / D**2)
    assert m.centroid_to_rendezvous is None


def test_edges_use_a_strict_range_and_come_sorted() -> None:
    p = np.array([[0.0, 0.0], [0.125, 0.0], [0.375, 0.0], [0.6, 0.0]])  # 1-2 exactly 0.25 apart
    np.testing.assert_array_equal(metrics.edges(p, 0.25), [[0, 1], [2, 3]])
    assert metrics.edges(p[::-1], 0.5).tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]


def test_components_and_labels() -> None:
    p = np.array([[0.0, 0.0], [0.2, 0.0], [5.0, 5.0], [5.0, 5.2], [9.0, 0.0]])
    count, labels = metrics.components(p, R)
    assert count == 3
    assert labels[0] == labels[1] != labels[2] == labels[3] != labels[4]


def test_empty_and_single_robot() -> None:
    for p in (np.empty((0, 2)), np.array([[1.0, 2.0]])):
        m = metrics.measure(p, D, R)
        assert m.edges == 0 and m.deviation_energy == 0.0 and m.delta == 0.0
        assert m.min_distance == math.inf
        assert metrics.edges(p, R).shape == (0, 2)
    assert metrics.components(np.empty((0, 3)), R)[0] == 0
    assert metrics.components(np.array([[1.0, 2.0]]), R)[0] == 1


def test_min_distance_flags_a_collision_and_works_in_3d() -> None:
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.05, 0.0], [1.0, 1.0, 1.0]])
    assert metrics.min_distance(p) == pytest.approx(0.05)
    assert metrics.min_distance(p) < KheperaModel().diameter_m


def test_centroid_distance() -> None:
    p = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])
    assert metrics.centroid_distance(p, np.array([1.0, 0.0])) == pytest.approx(1.0)


def test_convergence_time_is_the_start_of_the_final_run_below_threshold() -> None:
    t = np.arange(8) * 0.1
    e = np.array([5.0, 0.5, 2.0, 0.9, 0.8, 0.2, 0.1, 0.0])
    assert metrics.convergence_time(t, e, 1.0) == pytest.approx(0.3)
    assert metrics.convergence_time(t, e, 10.0) == pytest.approx(0.0)
    assert metrics.convergence_time(t, np.append(e[:-1], 3.0), 1.0) is None
    assert metrics.convergence_time(t[:0], e[:0], 1.0) is None


@settings(max_examples=50)
@given(st.lists(st.floats(0.0, 2.0), min_size=1, max_size=30), st.floats(0.1, 1.5))
def test_streaming_tracker_matches_the_batch_function(values: list[float], threshold: float) -> None:
    t = np.arange(len(values)) * 0.1
    tracker = metrics.ConvergenceTracker(threshold)
    for ti, v in zip(t, values):
        tracker.update(float(ti), v)
    expected = metrics.convergence_time(t, np.array(values), threshold)
    assert tracker.time == expected


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1), st.integers(2, 40))
def test_edges_match_all_pairs(seed: int, n: int) -> None:
    p = np.random.default_rng(seed).uniform(0, 1.0, (n, 2))
    diff = np.linalg.norm(p[:, None] - p[None], axis=2)
    i, j = np.nonzero(np.triu(diff < R, k=1))
    np.testing.assert_array_equal(metrics.edges(p, R), np.stack([i, j], axis=1))
    dev = diff[i, j] - D
    assert metrics.deviation_energy(p, D, R) == pytest.approx(2 * np.sum(dev**2) / (len(i) + 1))
    assert metrics.min_distance(p) == pytest.approx(np.min(diff + np.eye(n) * 9))


# -- the grid metrics against the KD-tree implementation they replaced ------------------------------


def kd_tree_edges(p: np.ndarray, r: float) -> np.ndarray:
    """The r-graph's edges as found before the grid: a KD-tree's pairs, filtered strictly, sorted."""
    pairs = np.sort(cKDTree(p).query_pairs(r, output_type="ndarray"), axis=1).reshape(-1, 2)
    diff = p[pairs[:, 0]] - p[pairs[:, 1]]
    e = pairs[np.sum(diff * diff, axis=1) < r * r]
    return e[np.lexsort((e[:, 1], e[:, 0]))]


def kd_tree_labels(p: np.ndarray, e: np.ndarray) -> tuple[int, np.ndarray]:
    graph = coo_array((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(p), len(p)))
    return connected_components(graph, directed=False)


def kd_tree_measure(p: np.ndarray, d: float, r: float) -> metrics.FlockMetrics:
    """The metrics as computed before the grid: fresh KD-trees for the edges and the closest pair."""
    n = len(p)
    e = kd_tree_edges(p, r) if n >= 2 else np.empty((0, 2), dtype=np.intp)
    dev = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1) - d
    energy = float(2.0 * np.sum(dev**2) / (len(e) + 1))
    return metrics.FlockMetrics(
        deviation_energy=energy,
        deviation_energy_normalized=energy / d**2,
        delta=float(np.max(np.abs(dev))) if len(e) else 0.0,
        edges=int(len(e)),
        components=int(kd_tree_labels(p, e)[0]) if n else 0,
        min_distance=float(np.min(cKDTree(p).query(p, k=2)[0][:, 1])) if n >= 2 else math.inf,
        centroid_to_rendezvous=None,
    )


@st.composite
def fleets(draw):
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(0, 300))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["uniform", "sparse", "grid", "lattice"]))
    if kind == "grid":  # coincident robots, exact ties, pairs exactly r apart
        return rng.integers(0, 6, size=(n, dim)) * 0.1
    if kind == "lattice":  # a quasi-lattice near d, as a converged flock
        side = max(1, math.ceil(n ** (1 / dim)))
        idx = np.stack(np.meshgrid(*[np.arange(side)] * dim), -1).reshape(-1, dim)[:n]
        return idx * D + rng.normal(0.0, 0.01, size=(len(idx), dim))
    spread = 40.0 if kind == "sparse" else draw(st.sampled_from([0.5, 2.0, 5.0]))  # sparse: no edge
    return rng.uniform(-spread, spread, size=(n, dim))


@settings(max_examples=150, deadline=None)
@given(fleets())
def test_grid_metrics_equal_the_kd_tree_ones_to_the_last_bit(p: np.ndarray) -> None:
    assert metrics.measure(p, D, R) == kd_tree_measure(p, D, R)
    if len(p) >= 2:
        e = kd_tree_edges(p, R)
        np.testing.assert_array_equal(metrics.edges(p, R), e)
        count, labels = metrics.components(p, R)
        expected_count, expected_labels = kd_tree_labels(p, e)
        assert count == expected_count
        np.testing.assert_array_equal(labels, expected_labels)


def test_the_controllers_graph_gives_the_same_metrics_and_a_foreign_one_is_refused() -> None:
    p = np.random.default_rng(3).uniform(-3.0, 3.0, size=(400, 2))
    out = NSBFleetController(NSBParams(d=D, r=R)).step(p, np.zeros_like(p), 0.0, Rendezvous(np.zeros(2)),
                                                      Obstacles.none(2))
    assert out.pairs is not None
    assert metrics.measure(p, D, R, pairs=out.pairs) == metrics.measure(p, D, R) == kd_tree_measure(p, D, R)
    with pytest.raises(ControlError, match="r = 0.3 m, not of these 399 robots"):
        metrics.measure(p[:-1], D, R, pairs=out.pairs)
    with pytest.raises(ControlError, match="r = 0.4 m"):
        metrics.measure(p, D, 0.4, pairs=out.pairs)


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(2, 60),
    span=st.floats(0.1, 3.0),
    r=st.floats(0.05, 0.8),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_component_count_equals_scipys_for_few_and_many_robots(n, span, r, seed):
    """The union-find of a lab's fleet and scipy's sparse graph (beyond it) count the same
    components of the r-graph, checked against scipy on the brute-force pairs."""
    positions = np.random.default_rng(seed).uniform(0.0, span, (n, 2))
    diff = positions[:, None, :] - positions[None, :, :]
    i, j = np.nonzero(np.triu((diff**2).sum(axis=2) < r * r, 1))
    expected = connected_components(coo_array((np.ones(len(i)), (i, j)), shape=(n, n)), directed=False)[0]
    assert metrics.measure(positions, 0.8 * r, r).components == expected
