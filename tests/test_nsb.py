"""Null-space composition (paper eq. 9): projector laws, priority, singularity robustness."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from control.nsb import compose, null_space_projector, pinv

TOL = 1e-6
# Rounded: no subnormal inputs, whose products would underflow in the checks themselves.
unit = st.floats(-1.0, 1.0).map(lambda x: round(x, 9))


@st.composite
def unit_rows(draw, max_rows=3):
    """Stacks of unit rows, often collinear or repeated (rank-deficient)."""
    dim = draw(st.sampled_from([2, 3]))
    rows = []
    for _ in range(draw(st.integers(1, max_rows))):
        if rows and draw(st.booleans()):
            rows.append(rows[draw(st.integers(0, len(rows) - 1))] * draw(st.sampled_from([1, -1])))
            continue
        v = np.array(draw(st.lists(unit, min_size=dim, max_size=dim)))
        norm = np.linalg.norm(v)
        rows.append(v / norm if norm > 1e-3 else np.eye(dim)[0])
    return np.array(rows)


@settings(max_examples=100, deadline=None)
@given(unit_rows())
@example(np.array([[1.0, 0.0], [1.0, 1.19e-7]]))  # found by CI: nearly collinear rows
def test_projector_laws_hold_for_any_stack(j):
    n = null_space_projector(j, TOL)
    # Singularity-robust: directions whose singular value is <= TOL count as no constraint, so
    # J N = 0 holds exactly for the rank-truncated J, and J N itself is bounded by TOL (rows such
    # as (1, 0) and (1, 1e-7) are one constraint, not two).
    u, sv, vt = np.linalg.svd(j)
    k = int(np.sum(sv > TOL))
    j_kept = (u[:, :k] * sv[:k]) @ vt[:k]
    np.testing.assert_allclose(j_kept @ n, 0.0, atol=1e-12)
    assert np.linalg.norm(j @ n, 2) <= TOL
    np.testing.assert_allclose(n @ n, n, atol=1e-12)
    np.testing.assert_allclose(n, n.T, atol=1e-12)
    rank = np.linalg.matrix_rank(j, tol=TOL)
    assert np.trace(n) == pytest.approx(j.shape[1] - rank)


def test_pinv_matches_numpy_at_full_rank_and_drops_tiny_singular_values():
    j = np.array([[1.0, 0.0, 0.0], [0.6, 0.8, 0.0]])
    np.testing.assert_allclose(pinv(j, TOL), np.linalg.pinv(j), atol=1e-12)
    nearly = np.array([[1.0, 0.0], [1.0, 1e-9]])
    np.testing.assert_allclose(pinv(nearly, TOL), np.linalg.pinv(nearly[:1]) @ [[0.5, 0.5]],
                               atol=1e-9)
    assert pinv(np.zeros((0, 3)), TOL).shape == (3, 0)


@st.composite
def task_stack(draw):
    j = draw(unit_rows(max_rows=4))
    dim = j.shape[1]
    vel = [np.array(draw(st.lists(unit, min_size=dim, max_size=dim))) for _ in j]
    return [row[None, :] for row in j], vel


@settings(max_examples=100, deadline=None)
@given(task_stack())
def test_highest_priority_task_is_exact_and_output_bounded(stack):
    jac, vel = stack
    # Task velocities of 1-D tasks lie along their Jacobian row (u_k = J_k^+ rate).
    vel = [j[0] * float(j[0] @ v) for j, v in zip(jac, vel, strict=True)]
    u = compose(jac, vel, dim=jac[0].shape[1], rank_tol=TOL)
    assert np.isfinite(u).all()
    np.testing.assert_allclose(jac[0] @ u, jac[0] @ vel[0], atol=1e-12)
    assert np.linalg.norm(u) <= sum(np.linalg.norm(v) for v in vel) + 1e-12


def test_compatible_lower_priority_task_is_also_exact():
    # Orthogonal lattice rows in the plane: both tasks are fulfilled.
    j1, j2 = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])
    u = compose([j1, j2], [np.array([0.2, 0.0]), np.array([0.0, -0.1])], dim=2, rank_tol=TOL)
    np.testing.assert_allclose(u, [0.2, -0.1])


def test_collinear_neighbours_give_a_finite_velocity_with_the_first_task_exact():
    # Neighbours on both sides of the robot on a line: J_12 has rank 1.
    a = np.array([[1.0, 0.0, 0.0]])
    rv = np.eye(3)
    u = compose([a, -a, rv], [np.array([0.03, 0, 0]), np.array([0.05, 0, 0]),
                              np.array([0.1, 0.2, 0.3])], dim=3, rank_tol=TOL)
    assert np.isfinite(u).all()
    np.testing.assert_allclose(a @ u, [0.03])
    # The rendez-vous acts in the two DOFs the lattice line leaves free.
    np.testing.assert_allclose(u, [0.03, 0.2, 0.3])


def test_rendezvous_below_a_full_rank_stack_has_no_effect():
    a, b = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])
    u = compose([a, b, np.eye(2)], [np.zeros(2), np.zeros(2), np.array([1.0, 1.0])], dim=2,
                rank_tol=TOL)
    np.testing.assert_allclose(u, 0.0, atol=1e-15)


def test_no_task_gives_zero_velocity_and_mismatched_lengths_are_errors():
    np.testing.assert_array_equal(compose([], [], dim=3, rank_tol=TOL), np.zeros(3))
    with pytest.raises(ValueError, match="2 Jacobians but 1"):
        compose([np.eye(2), np.eye(2)], [np.zeros(2)], dim=2, rank_tol=TOL)
