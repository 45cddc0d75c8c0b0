"""Grid neighbour search against brute force, in 2-D and 3-D, dense and sparse grids."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scipy.spatial import cKDTree

from control import neighbours
from control.errors import ControlError
from control.neighbours import edges_within, nearest_within
from control.tasks import squared_norm


def brute_force(positions, r, k):
    """Per robot: ids within r sorted by (squared distance, id), and the counts."""
    out, counts = [], []
    for i in range(len(positions)):
        d2 = squared_norm(positions - positions[i])
        near = d2 < r * r
        near[i] = False
        ids = np.flatnonzero(near)
        ids = ids[np.lexsort((ids, d2[ids]))]
        out.append(ids[:k])
        counts.append(len(ids))
    return out, np.array(counts, dtype=np.int64)


@st.composite
def clouds(draw):
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(0, 40))
    kind = draw(st.sampled_from(["uniform", "grid", "outlier"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "grid":  # coincident points, exact ties and points exactly at distance r
        positions = rng.integers(0, 4, size=(n, dim)) * 0.1
    else:
        positions = rng.random((n, dim)) * draw(st.sampled_from([0.3, 0.8, 2.0]))
        if kind == "outlier" and n:  # a huge, sparse bounding box
            positions[0] = 1e4
    return positions


@settings(max_examples=80, deadline=None)
@given(clouds(), st.integers(0, 4), st.sampled_from([1, 3, 65536]))
def test_nearest_within_matches_brute_force(positions, k, chunk):
    r = 0.3
    # Small chunks put chunk boundaries inside these small clouds (the module's chunking is
    # otherwise only reached from about 10 000 robots on).
    old, neighbours._CHUNK_PAIRS = neighbours._CHUNK_PAIRS, chunk
    try:
        nb = nearest_within(positions, r, k)
    finally:
        neighbours._CHUNK_PAIRS = old
    expected, counts = brute_force(positions, r, k)
    np.testing.assert_array_equal(nb.counts, counts)
    assert nb.indices.shape == (len(positions), k) and nb.indices.dtype == np.int64
    for i, ids in enumerate(expected):
        np.testing.assert_array_equal(nb.indices[i, : len(ids)], ids)
        assert (nb.indices[i, len(ids):] == -1).all()
        np.testing.assert_array_equal(
            nb.squared_distances[i, : len(ids)], squared_norm(positions[ids] - positions[i])
        )
        assert np.isinf(nb.squared_distances[i, len(ids):]).all()


@settings(max_examples=60, deadline=None)
@given(clouds())
def test_edges_within_matches_brute_force(positions):
    r = 0.3
    edges, d2 = edges_within(positions, r)
    expected = [
        (i, j)
        for i in range(len(positions))
        for j in range(i + 1, len(positions))
        if squared_norm(positions[i] - positions[j]) < r * r
    ]
    assert edges.shape == (len(expected), 2)
    assert [tuple(e) for e in edges.tolist()] == expected
    np.testing.assert_array_equal(d2, squared_norm(positions[edges[:, 0]] - positions[edges[:, 1]]))


def test_many_chunks_agree_with_a_kd_tree():
    rng = np.random.default_rng(5)
    positions = rng.random((30_000, 2)) * np.sqrt(30_000 / 18.5)  # lattice density
    edges, d2 = edges_within(positions, 0.3)
    expected = cKDTree(positions).query_pairs(0.3 * (1 - 1e-12), output_type="ndarray")
    expected = expected[np.lexsort((expected[:, 1], expected[:, 0]))]
    np.testing.assert_array_equal(edges, expected)
    nb = nearest_within(positions, 0.3, 2)
    dist, idx = cKDTree(positions).query(positions, k=3, distance_upper_bound=0.3)
    np.testing.assert_allclose(np.sqrt(nb.squared_distances), dist[:, 1:], rtol=1e-12)
    found = np.isfinite(dist[:, 1:])
    np.testing.assert_array_equal(nb.indices[found], idx[:, 1:][found])


def test_a_lattice_at_spacing_d_has_six_neighbours_inside():
    d, r = 0.25, 0.30
    ij = np.stack(np.meshgrid(np.arange(12), np.arange(12)), -1).reshape(-1, 2).astype(float)
    positions = np.column_stack([ij[:, 0] + 0.5 * (ij[:, 1] % 2), ij[:, 1] * np.sqrt(3) / 2]) * d
    nb = nearest_within(positions, r, 2)
    interior = (ij[:, 0] > 0) & (ij[:, 0] < 11) & (ij[:, 1] > 0) & (ij[:, 1] < 11)
    assert (nb.counts[interior] == 6).all()
    np.testing.assert_allclose(np.sqrt(nb.squared_distances[interior]), d)


def test_empty_and_single_inputs_keep_their_shapes():
    nb = nearest_within(np.empty((0, 2)), 0.3, 2)
    assert nb.indices.shape == (0, 2) and nb.counts.shape == (0,)
    nb = nearest_within(np.zeros((1, 3)), 0.3, 3)
    np.testing.assert_array_equal(nb.indices, [[-1, -1, -1]])
    edges, d2 = edges_within(np.empty((0, 3)), 0.3)
    assert edges.shape == (0, 2) and d2.shape == (0,)


def test_bad_inputs_raise_control_errors():
    with pytest.raises(ControlError, match="NaN or infinite"):
        nearest_within(np.array([[0.0, np.nan]]), 0.3, 1)
    with pytest.raises(ControlError, match="shape"):
        nearest_within(np.zeros((3, 4)), 0.3, 1)
    with pytest.raises(ControlError, match="interaction range"):
        nearest_within(np.zeros((3, 2)), 0.0, 1)
    with pytest.raises(ControlError, match="k = -1"):
        nearest_within(np.zeros((3, 2)), 0.3, -1)


def test_a_span_too_large_for_a_grid_is_an_error_not_garbage():
    far = np.zeros((60, 2))  # more robots than are measured pair by pair: the grid's case
    far[-1] = 1e300
    with pytest.raises(ControlError, match="too many cells"):
        nearest_within(far, 0.3, 1)


def test_a_few_robots_any_distance_apart_are_measured_pair_by_pair():
    nb = nearest_within(np.array([[0.0, 0.0], [1e300, 1e300], [0.1, 0.0]]), 0.3, 2)
    np.testing.assert_array_equal(nb.indices, [[2, -1], [-1, -1], [0, -1]])
    np.testing.assert_array_equal(nb.counts, [1, 0, 1])


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(0, 48),
    dim=st.sampled_from([2, 3]),
    k=st.integers(0, 8),
    r=st.floats(0.05, 1.0),
    grid=st.sampled_from([0.0, 0.1]),
    seed=st.integers(0, 2**32 - 1),
)
def test_a_few_robots_pair_by_pair_equal_the_grid(n, dim, k, r, grid, seed):
    """The direct path for a lab's fleet gives the grid's pairs and neighbours, bit for bit,
    ties included (positions snapped to a 0.1 m grid make many equal distances)."""
    rng = np.random.default_rng(seed)
    positions = rng.uniform(0.0, 1.5, (n, dim))
    if grid:
        positions = np.round(positions / grid) * grid
    few = nearest_within(positions, r, k)
    saved = neighbours._ALL_PAIRS_MAX
    neighbours._ALL_PAIRS_MAX = -1
    try:
        on_grid = nearest_within(positions, r, k)
    finally:
        neighbours._ALL_PAIRS_MAX = saved
    np.testing.assert_array_equal(few.indices, on_grid.indices)
    np.testing.assert_array_equal(few.squared_distances, on_grid.squared_distances)
    np.testing.assert_array_equal(few.counts, on_grid.counts)
    for a, b in zip(few.pairs.edges(), on_grid.pairs.edges(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_dense_cluster_is_handled_in_bounded_chunks():
    # 1500 robots on one spot: about 1.1 million pairs, expanded a chunk at a time.
    positions = np.full((1500, 2), 0.7)
    nb = nearest_within(positions, 0.3, 3)
    assert (nb.counts == 1499).all()
    np.testing.assert_array_equal(nb.indices[0], [1, 2, 3])
    np.testing.assert_array_equal(nb.indices[1499], [0, 1, 2])
