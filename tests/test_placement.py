"""The one start-placement generator: spacing, the box (square or rectangle), connected starts, seeds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.errors import ConfigError
from control.metrics import components
from control.placement import random_headings, random_start


def _gaps(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(len(p), 1)]


def test_random_start_respects_the_spacing_and_the_area() -> None:
    p = random_start(50, 2, 2.67, 0.08, 5, centre=np.array([1.0, -1.0]))
    assert p.shape == (50, 2)
    diff = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(50)
    assert diff.min() >= 0.08
    assert np.all(np.abs(p - [1.0, -1.0]) <= 2.67 / 2)
    np.testing.assert_array_equal(p, random_start(50, 2, 2.67, 0.08, 5, centre=np.array([1.0, -1.0])))
    assert random_start(10, 3, 1.0, 0.08, 0).shape == (10, 3)
    assert random_headings(4, 0).shape == (4,)
    with pytest.raises(ConfigError, match="start area"):
        random_start(100, 2, 0.3, 0.08, 0)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_connected_random_start_is_connected_and_spaced(dim: int) -> None:
    for seed in range(5):
        start = random_start(40, dim, 1.5, 0.08, seed, reach=0.27)
        assert _gaps(start).min() >= 0.08
        assert components(start, 0.27)[0] == 1
        assert (np.abs(start) <= 0.75).all()
    # the same seed without reach: the uniform start (typically several components at this density)
    assert not np.array_equal(random_start(40, dim, 1.5, 0.08, 0), random_start(40, dim, 1.5, 0.08, 0, reach=0.27))


def test_a_start_reach_below_the_spacing_is_refused() -> None:
    with pytest.raises(ConfigError, match="reach"):
        random_start(5, 2, 1.0, 0.08, 0, reach=0.05)


def test_bad_spacings_and_boxes_are_refused() -> None:
    with pytest.raises(ConfigError, match="spacing"):
        random_start(5, 2, 1.0, 0.0, 0)
    with pytest.raises(ConfigError, match="start area"):
        random_start(5, 2, (1.0, 0.5, 0.2), 0.08, 0)
    with pytest.raises(ConfigError, match="start area"):
        random_start(5, 2, (1.0, -0.5), 0.08, 0)


def test_a_rectangle_holds_a_table_full_and_refuses_a_crowd() -> None:
    # The synthetic table: 1.6 x 1.0 m less a 6 cm margin; 30 robots 10 cm apart fit, 200 do not.
    p = random_start(30, 2, (1.48, 0.88), 0.10, 7)
    assert np.all(np.abs(p) <= [0.74, 0.44]) and _gaps(p).min() >= 0.10
    assert np.ptp(p[:, 0]) > 0.88  # uses the long side
    with pytest.raises(ConfigError, match=r"cannot place 200 robots .* 1\.48 x 0\.88 m"):
        random_start(200, 2, (1.48, 0.88), 0.10, 1)


def test_a_square_given_per_axis_draws_the_same_start() -> None:
    np.testing.assert_array_equal(random_start(20, 2, 1.2, 0.1, 3), random_start(20, 2, (1.2, 1.2), 0.1, 3))


@settings(deadline=None, max_examples=40)
@given(
    n=st.integers(0, 25),
    length=st.floats(0.8, 3.0),
    width=st.floats(0.8, 3.0),
    spacing=st.floats(0.02, 0.08),  # at most a fifth of the box covered: dart throwing always fits
    cx=st.floats(-2.0, 2.0),
    cy=st.floats(-2.0, 2.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_every_start_is_spaced_inside_its_box_and_fixed_by_its_seed(
    n: int, length: float, width: float, spacing: float, cx: float, cy: float, seed: int
) -> None:
    centre = np.array([cx, cy])
    p = random_start(n, 2, (length, width), spacing, seed, centre)
    assert p.shape == (n, 2)
    if n > 1:
        assert _gaps(p).min() >= spacing
    assert np.all(np.abs(p - centre) <= np.array([length, width]) / 2 + 1e-12)
    np.testing.assert_array_equal(p, random_start(n, 2, (length, width), spacing, seed, centre))
    h = random_headings(n, seed)
    assert h.shape == (n,) and np.all((h >= -np.pi) & (h < np.pi))
    np.testing.assert_array_equal(h, random_headings(n, seed))


# -- the batch decision against the loop over candidates it replaced --------------------------------


def loop_start(n, dim, side, min_spacing, gen, reach=None):  # noqa: ANN001, ANN201
    """The dart throwing as a plain loop: each candidate of each batch tested against the points
    kept so far in a dict of cells (the implementation before the batch decision)."""
    edges = np.asarray(side, dtype=float)
    half = (np.full(dim, float(edges)) if edges.ndim == 0 else edges) / 2
    offsets = list(itertools.product((-1, 0, 1), repeat=dim))
    grids = [(min_spacing, {})] + ([] if reach is None else [(reach, {})])
    kept = np.empty((n, dim))

    def within(size, cells, point):  # noqa: ANN001, ANN202
        key = tuple(int(k) for k in np.floor(point / size))
        near = [j for off in offsets for j in cells.get(tuple(k + o for k, o in zip(key, off)), ())]
        return bool(near) and bool(np.min(np.sum((kept[near] - point) ** 2, axis=1)) < size**2)

    count, budget = 0, 200 * n + 1000
    while count < n and budget > 0:
        batch = gen.uniform(-half, half, size=(min(budget, 4 * (n - count) + 16), dim))
        budget -= len(batch)
        for candidate in batch:
            if within(*grids[0], candidate):
                continue
            if reach is not None and count > 0 and not within(*grids[1], candidate):
                continue
            kept[count] = candidate
            for size, cells in grids:
                cells.setdefault(tuple(int(k) for k in np.floor(candidate / size)), []).append(count)
            count += 1
            if count == n:
                break
    return kept[:count]


@settings(deadline=None, max_examples=60)
@given(
    n=st.integers(0, 150),
    dim=st.sampled_from([2, 3]),
    density=st.floats(0.05, 0.6),  # robots' spacing cells per box volume: sparse to nearly full
    reach=st.sampled_from([None, 0.12, 0.27]),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_batch_decision_keeps_what_the_loop_over_candidates_kept(
    n: int, dim: int, density: float, reach: float | None, seed: int
) -> None:
    spacing = 0.08
    side = (max(n, 1) * spacing**dim / density) ** (1 / dim)
    g_loop, g_batch = np.random.default_rng(seed), np.random.default_rng(seed)
    expected = loop_start(n, dim, side, spacing, g_loop, reach)
    if len(expected) < n:
        with pytest.raises(ConfigError, match="cannot place"):
            random_start(n, dim, side, spacing, g_batch, reach=reach)
    else:
        np.testing.assert_array_equal(random_start(n, dim, side, spacing, g_batch, reach=reach), expected)
    assert g_batch.random() == g_loop.random()  # the same draws: what comes next (headings) too


@pytest.mark.parametrize(("dim", "side"), [(2, 1e9), (3, 1e7), (2, (1e10, 0.5))])
def test_a_box_of_more_cells_than_int64_keys_draws_what_the_loop_drew(dim: int, side: object) -> None:
    expected = loop_start(30, dim, side, 0.1, np.random.default_rng(3))
    np.testing.assert_array_equal(random_start(30, dim, side, 0.1, 3), expected)
