"""The supervisor of paper Sec. IV-B (both priority tables), the per-robot law, its parameters."""

from __future__ import annotations

import numpy as np
import pytest

from control.controller import NSBController
from control.errors import ConfigError
from control.interface import Obstacles, Rendezvous, TaskKind
from control.local_view import sense
from control.params import NSBParams
from control.supervisor import drop_last, select_tasks, sorted_neighbours, task_codes
from control.tasks import fallback_axis

L, RV, OB, NONE = TaskKind.LATTICE, TaskKind.RENDEZVOUS, TaskKind.OBSTACLE, TaskKind.NONE
PARAMS = NSBParams()  # d = 0.25, r = 0.30, lambda_l = 0.3, lambda_r = 0.5


def view_of(positions, *, rv=None, rv_velocity=None, obstacles=None, t=0.0, params=PARAMS):
    positions = np.asarray(positions, dtype=float)
    dim = positions.shape[1]
    rendezvous = None if rv is None else Rendezvous(np.asarray(rv, float), rv_velocity)
    if obstacles is None:
        obs = Obstacles.none(dim)
    else:
        centres, clearance = zip(*obstacles, strict=True)
        obs = Obstacles(np.array(centres, dtype=float), np.array(clearance, dtype=float))
    return sense(0, positions, t, rendezvous, obs, params.r)


def plan(view, params=PARAMS):
    return [(task.kind, task.target) for task in select_tasks(view, params)]


def around(directions, distances, dim=3):
    """Robot 0 at the origin, robot k+1 at ``distances[k] * unit(directions[k])``."""
    rows = [np.zeros(dim)]
    for d, dist in zip(directions, distances, strict=True):
        d = np.asarray(d, dtype=float)
        rows.append(dist * d / np.linalg.norm(d))
    return np.array(rows)


# The paper's first table: one neighbour -> lattice (dim 1), then rendez-vous (dim 3).
@pytest.mark.parametrize("dim", [2, 3])
def test_paper_table_one_neighbour_then_rendezvous(dim):
    positions = around([fallback_axis(dim, 1.0)], [0.2], dim)
    view = view_of(positions, rv=np.full(dim, 2.0))
    assert plan(view) == [(L, 1), (RV, -1)]
    out = NSBController(PARAMS).command(view)
    np.testing.assert_array_equal(out.tasks, [L, RV] + [NONE] * (dim - 2))
    np.testing.assert_array_equal(out.targets, [1, -1] + [-1] * (dim - 2))
    # The lattice task is exact: the distance grows at lambda_l (d - 0.2).
    p_hat = -fallback_axis(dim, 1.0)
    assert float(p_hat @ out.velocity) == pytest.approx(0.3 * (0.25 - 0.2))


NEAR_X = [(1, 0.2, 0), (1, -0.2, 0.1), (1, 0, -0.3), (1, 0.1, 0.3)]


# The paper's second table: several robots and an approached obstacle in range (3-D).
@pytest.mark.parametrize("rule", ["dofs", "dimension"])
def test_paper_table_obstacle_first_then_two_closest(rule):
    params = NSBParams(drop_rule=rule)
    positions = around(NEAR_X, [0.29, 0.26, 0.28, 0.27])  # k(1) = 2, k(2) = 4, k(3) = 3
    obstacle = ([0.15, 0.0, 0.0], 0.05)  # surface 0.10 away: in range
    view = view_of(positions, rv=[5.0, 5.0, 5.0], obstacles=[obstacle], params=params)
    assert plan(view, params) == [(OB, 0), (L, 2), (L, 4)]
    out = NSBController(params).command(view)
    # The obstacle task is exact: the robot closes in at lambda_o (|p - p_o| - d_o) only.
    assert float(np.array([-1.0, 0, 0]) @ out.velocity) == pytest.approx(1.0 * (0.05 - 0.15))


def test_obstacle_table_in_the_plane_keeps_the_closest_neighbour():
    positions = around([(1, 0.3), (1, -0.3), (1, 0)], [0.27, 0.26, 0.29], 2)
    view = view_of(positions, rv=[3.0, 0.0], obstacles=[([0.15, 0.0], 0.05)])
    assert plan(view) == [(OB, 0), (L, 2)]


def test_without_obstacles_three_lattice_tasks_discard_the_rendezvous_in_space():
    positions = around(NEAR_X, [0.29, 0.26, 0.28, 0.27])
    assert plan(view_of(positions, rv=[5.0, 5.0, 5.0])) == [(L, 2), (L, 4), (L, 3)]
    assert plan(view_of(positions[:3], rv=[5.0, 5.0, 5.0])) == [(L, 2), (L, 1), (RV, -1)]


def test_two_neighbours_discard_the_rendezvous_in_the_plane():
    positions = around([(1, 0), (0, 1), (-1, 0)], [0.2, 0.22, 0.24], 2)
    assert plan(view_of(positions, rv=[1.0, 1.0])) == [(L, 1), (L, 2)]
    assert plan(view_of(positions[:2], rv=[1.0, 1.0])) == [(L, 1), (RV, -1)]


def test_lattice_count_is_a_parameter():
    params = NSBParams(lattice_neighbours_2d=1)
    positions = around([(1, 0), (0, 1), (-1, 0)], [0.2, 0.22, 0.24], 2)
    assert plan(view_of(positions, rv=[1.0, 1.0], params=params), params) == [(L, 1), (RV, -1)]


def test_obstacle_left_behind_changes_nothing():
    # The neighbours pull the robot toward -x, away from the obstacle at +x.
    positions = around([(-1, 0.2, 0), (-1, -0.2, 0.1), (-1, 0, -0.3)], [0.29, 0.28, 0.27])
    view = view_of(positions, obstacles=[([0.15, 0.0, 0.0], 0.05)])
    assert plan(view) == [(L, 3), (L, 2), (L, 1)]


def test_obstacle_out_of_range_is_ignored_and_range_is_measured_to_its_surface():
    positions = around([(1, 0)], [0.29], 2)  # pulled toward +x
    far = ([0.5, 0.0], 0.19)  # surface 0.31 away: out of range
    assert plan(view_of(positions, rv=[1.0, 0.0], obstacles=[far])) == [(L, 1), (RV, -1)]
    big = ([0.5, 0.0], 0.25)  # centre 0.5 > r away, surface 0.25 < r: in range
    assert plan(view_of(positions, rv=[1.0, 0.0], obstacles=[big])) == [(OB, 0), (L, 1)]


def test_closest_approached_obstacle_is_chosen_not_a_closer_receding_one():
    lone = np.zeros((1, 2))
    behind = ([-0.1, 0.0], 0.05)  # closer, but the robot moves away from it
    ahead = ([0.2, 0.0], 0.05)
    view = view_of(lone, rv=[1.0, 0.0], obstacles=[behind, ahead])
    assert plan(view) == [(OB, 1), (RV, -1)]


def test_drop_rules_differ_for_a_lone_robot_heading_to_the_rendezvous():
    lone = np.zeros((1, 2))
    obstacle = [([0.2, 0.05], 0.1)]
    dofs, literal = NSBParams(drop_rule="dofs"), NSBParams(drop_rule="dimension")
    # "dofs": the rendez-vous keeps acting in the obstacle's null space (slides around it).
    view = view_of(lone, rv=[1.0, 0.0], obstacles=obstacle, params=dofs)
    assert plan(view, dofs) == [(OB, 0), (RV, -1)]
    u = NSBController(dofs).command(view).velocity
    assert abs(u[1]) > 1e-3
    # "dimension": 1 + 2 > 2, the rendez-vous is removed and only the obstacle task is left.
    assert plan(view_of(lone, rv=[1.0, 0.0], obstacles=obstacle, params=literal), literal) == [
        (OB, 0)
    ]


def test_no_neighbour_and_no_rendezvous_stands_still_even_near_an_obstacle():
    out = NSBController(PARAMS).command(view_of(np.zeros((1, 3)), obstacles=[([0.1, 0, 0], 0.05)]))
    np.testing.assert_array_equal(out.velocity, np.zeros(3))
    np.testing.assert_array_equal(out.tasks, [NONE] * 3)


def test_neighbours_are_strictly_within_r_and_sorted_with_ties_by_id():
    positions = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.2], [0.2, 0.0], [-0.2, 0.0]])
    view = view_of(positions)
    ids, _ = sorted_neighbours(view)
    np.testing.assert_array_equal(ids, [2, 3, 4])  # robot 1 at exactly r is not a neighbour


def test_moving_rendezvous_is_fed_forward():
    v = np.array([0.05, 0.0])
    view = view_of(np.array([[1.0, 1.0]]), rv=[0.0, 1.0], rv_velocity=v, t=20.0)
    # At t = 20 s the point is at (1, 1): on the robot, which then moves with it.
    np.testing.assert_allclose(NSBController(PARAMS).command(view).velocity, v, atol=1e-15)


def test_coincident_and_collinear_neighbours_give_finite_output():
    positions = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    for i in range(len(positions)):
        view = sense(i, positions, 0.0, Rendezvous(np.ones(3)), Obstacles.none(3), PARAMS.r)
        out = NSBController(PARAMS).command(view)
        assert np.isfinite(out.velocity).all()


def test_drop_last_and_task_codes():
    positions = around([(1, 0)], [0.2], 2)
    tasks = select_tasks(view_of(positions, rv=[1.0, 0.0]), PARAMS)
    assert drop_last(tasks, 2, "dofs") == tasks
    assert drop_last(tasks, 2, "dimension") == tasks[:1]
    kinds, targets, velocities = task_codes(tasks, 3)
    assert kinds.dtype == np.int8 and targets.dtype == np.int32
    np.testing.assert_array_equal(kinds, [L, RV, NONE])
    assert velocities.shape == (3, 2)  # one row per column, the plane's velocity in each
    np.testing.assert_array_equal(velocities[0], tasks[0].velocity())
    np.testing.assert_array_equal(velocities[1], tasks[1].velocity())
    np.testing.assert_array_equal(velocities[2], [0.0, 0.0])
    with pytest.raises(ValueError, match="do not fit"):
        task_codes(tasks, 1)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("d", 0.0, "field 'd'"),
        ("r", 0.2, "field 'r' = 0.2 must be larger than 'd'"),
        ("lambda_lattice", -1.0, "field 'lambda_lattice'"),
        ("lambda_obstacle", float("nan"), "field 'lambda_obstacle'"),
        ("lattice_neighbours_2d", 3, "field 'lattice_neighbours_2d'"),
        ("lattice_neighbours_3d", 0, "field 'lattice_neighbours_3d'"),
        ("drop_rule", "never", "field 'drop_rule'"),
        ("rank_tol", 0.0, "field 'rank_tol'"),
        ("coincident_tol", -1e-9, "field 'coincident_tol'"),
        ("approach_tol", "x", "field 'approach_tol'"),
    ],
)
def test_params_errors_name_the_field(field, value, message):
    with pytest.raises(ConfigError, match=message):
        NSBParams(**{field: value})


def test_params_from_mapping_names_the_source():
    assert NSBParams.from_mapping({"d": 0.2, "r": 0.3}).d == 0.2
    with pytest.raises(ConfigError, match="paper-7.toml: unknown field 'lambda_l'"):
        NSBParams.from_mapping({"lambda_l": 0.3}, source="paper-7.toml")
    with pytest.raises(ConfigError, match="paper-7.toml: field 'r'"):
        NSBParams.from_mapping({"r": 0.1}, source="paper-7.toml")
    assert PARAMS.lattice_neighbours(2) == 2 and PARAMS.lattice_neighbours(3) == 3
    with pytest.raises(ConfigError, match="dimension 4"):
        PARAMS.lattice_neighbours(4)
