"""The elementary tasks of paper Sec. IV-A: values, Jacobians, CLIK velocities, projectors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.interface import TaskKind
from control.tasks import DistanceTask, RendezvousTask, fallback_axis, squared_norm, unit_direction

TOL = 1e-6


def lattice(p, q, *, d=0.25, gain=0.3, own_id=0, other_id=1):
    dim = len(p)
    return DistanceTask(
        kind=TaskKind.LATTICE,
        target=other_id,
        position=np.asarray(p, dtype=float),
        other=np.asarray(q, dtype=float),
        desired=d,
        gain=gain,
        fallback=fallback_axis(dim, 1.0 if own_id < other_id else -1.0),
        coincident_tol=1e-9,
        rank_tol=TOL,
    )


# Rounded to 1e-9 m: no subnormal inputs, whose products would underflow in the checks below.
coord = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False).map(lambda x: round(x, 9))


def points(dim):
    return st.lists(coord, min_size=dim, max_size=dim).map(np.array)


@st.composite
def separated_pair(draw):
    dim = draw(st.sampled_from([2, 3]))
    p, q = draw(points(dim)), draw(points(dim))
    if np.sqrt(squared_norm(p - q)) < 1e-3:
        q = p + fallback_axis(dim, 0.5)
    return p, q


def test_lattice_values_in_the_plane():
    task = lattice([0.0, 0.0], [0.3, 0.4], d=0.25, gain=0.3)
    assert task.sigma() == pytest.approx([0.5])
    assert task.error() == pytest.approx([-0.25])
    np.testing.assert_allclose(task.jacobian(), [[-0.6, -0.8]])
    # Too far: move toward the neighbour at lambda * error along p^.
    np.testing.assert_allclose(task.velocity(), 0.3 * -0.25 * np.array([-0.6, -0.8]))
    np.testing.assert_allclose(task.projector(), np.eye(2) - np.outer([0.6, 0.8], [0.6, 0.8]))


@settings(max_examples=60, deadline=None)
@given(separated_pair())
def test_distance_jacobian_is_the_derivative_of_sigma(pair):
    p, q = pair
    task = lattice(p, q)
    h = 1e-6
    numeric = np.array(
        [(lattice(p + h * e, q).sigma() - lattice(p - h * e, q).sigma())[0] / (2 * h)
         for e in np.eye(len(p))]
    )
    np.testing.assert_allclose(task.jacobian()[0], numeric, atol=1e-5)


@settings(max_examples=60, deadline=None)
@given(separated_pair(), st.floats(0.05, 2.0), st.floats(0.0, 1.0))
def test_distance_task_laws(pair, gain, d):
    p, q = pair
    task = lattice(p, q, d=d, gain=gain)
    j, n = task.jacobian(), task.projector()
    np.testing.assert_allclose(j @ n, 0.0, atol=1e-12)
    np.testing.assert_allclose(n @ n, n, atol=1e-12)
    np.testing.assert_allclose(n, n.T, atol=1e-12)
    # CLIK: the task moves at dsigma_d + lambda * error, exactly.
    np.testing.assert_allclose(j @ task.velocity(), gain * task.error(), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from([2, 3]), st.data())
def test_rendezvous_task_with_feed_forward(dim, data):
    p, point, vel = (data.draw(points(dim)) for _ in range(3))
    task = RendezvousTask(position=p, point=point, point_velocity=vel, gain=0.5, rank_tol=TOL)
    assert task.kind == TaskKind.RENDEZVOUS and task.dimension == dim
    np.testing.assert_allclose(task.jacobian(), np.eye(dim))
    np.testing.assert_allclose(task.projector(), np.zeros((dim, dim)), atol=1e-15)
    np.testing.assert_allclose(task.velocity(), vel + 0.5 * (point - p), atol=1e-12)


def test_robot_on_a_moving_rendezvous_point_moves_with_it():
    v = np.array([0.05, -0.02, 0.01])
    task = RendezvousTask(position=np.ones(3), point=np.ones(3), point_velocity=v, gain=0.5,
                          rank_tol=TOL)
    np.testing.assert_allclose(task.velocity(), v)


def test_obstacle_task_is_formally_a_lattice_task():
    p, o = np.array([1.0, 0.2, 0.0]), np.array([1.1, 0.2, 0.0])
    obstacle = DistanceTask(kind=TaskKind.OBSTACLE, target=4, position=p, other=o, desired=0.3,
                            gain=1.0, fallback=fallback_axis(3, 1.0), coincident_tol=1e-9,
                            rank_tol=TOL)
    np.testing.assert_allclose(obstacle.jacobian(), [[-1.0, 0.0, 0.0]], atol=1e-12)
    # Inside the clearance: pushed away from the obstacle at lambda_o (d_o - |p - p_o|).
    np.testing.assert_allclose(obstacle.velocity(), [-0.2, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_coincident_robots_push_apart_along_the_fallback_axis(dim):
    p = np.full(dim, 0.4)
    mine, theirs = lattice(p, p, own_id=2, other_id=5), lattice(p, p, own_id=5, other_id=2)
    for task in (mine, theirs):
        assert np.isfinite(task.velocity()).all() and np.isfinite(task.projector()).all()
    np.testing.assert_allclose(mine.velocity(), 0.3 * 0.25 * fallback_axis(dim, 1.0))
    np.testing.assert_allclose(theirs.velocity(), -mine.velocity())


def test_unit_direction_and_squared_norm():
    np.testing.assert_allclose(unit_direction(np.array([3.0, 4.0]), 5.0, np.array([1.0, 0.0]),
                                              1e-9), [0.6, 0.8])
    np.testing.assert_array_equal(unit_direction(np.zeros(2), 0.0, np.array([1.0, 0.0]), 1e-9),
                                  [1.0, 0.0])
    v = np.arange(12.0).reshape(4, 3)
    np.testing.assert_allclose(squared_norm(v), (v**2).sum(axis=1))
