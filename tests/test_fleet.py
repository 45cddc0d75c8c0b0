"""The vectorised fleet controller equals the per-robot law on every robot's local view."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from control.controller import ReferenceFleetController
from control.fleet import NSBFleetController
from control.interface import ControlOutput, Obstacles, Rendezvous, TaskKind
from control.params import NSBParams
from control.tasks import squared_norm


@st.composite
def missions(draw):
    """Random fleets: scattered, on a 5 cm grid (collinear, coincident, equidistant), or on a line;
    with or without a fixed or moving rendez-vous point and obstacles."""
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(0, 14))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    layout = draw(st.sampled_from(["scatter", "grid", "line"]))
    if layout == "grid":
        positions = rng.integers(0, 8, size=(n, dim)) * 0.05
    else:
        positions = rng.random((n, dim)) * draw(st.sampled_from([0.3, 0.6, 1.2]))
        if layout == "line":
            positions[:, 1:] = 0.1
    rv_kind = draw(st.sampled_from(["none", "fixed", "moving"]))
    rendezvous = None
    if rv_kind != "none":
        rendezvous = Rendezvous(rng.random(dim), rng.normal(size=dim) * 0.1 if rv_kind == "moving"
                                else None)
    m = draw(st.integers(0, 3))
    obstacles = Obstacles(rng.random((m, dim)) * 0.6, rng.random(m) * 0.15)
    params = NSBParams(
        drop_rule=draw(st.sampled_from(["dofs", "dimension"])),
        lattice_neighbours_2d=draw(st.integers(1, 2)),
        lattice_neighbours_3d=draw(st.integers(1, 3)),
    )
    t = draw(st.floats(0.0, 10.0).map(lambda x: round(x, 6)))  # no subnormal times
    return params, positions, t, rendezvous, obstacles


def run(controller, mission):
    _, positions, t, rendezvous, obstacles = mission
    return controller.step(positions, np.zeros_like(positions), t, rendezvous, obstacles)


@settings(max_examples=150, deadline=None)
@given(missions())
def test_fleet_equals_the_per_robot_law(mission):
    params = mission[0]
    fast = run(NSBFleetController(params), mission)
    reference = run(ReferenceFleetController(params), mission)
    np.testing.assert_array_equal(fast.tasks, reference.tasks)
    np.testing.assert_array_equal(fast.targets, reference.targets)
    np.testing.assert_allclose(fast.velocity, reference.velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.task_velocities, reference.task_velocities, rtol=0, atol=1e-9)
    assert np.isfinite(fast.velocity).all()
    # Without the task velocities (a run that is only summarised) the rest is the same.
    lean = run(NSBFleetController(params, task_velocities=False), mission)
    for name in ("velocity", "tasks", "targets"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(fast, name))
    assert lean.task_velocities.shape == (0, 0, 0)


def test_fleet_equals_the_per_robot_law_on_a_sweep_covering_every_task_pattern():
    # A seeded sweep beside the property test, asserting that every supervisor outcome occurs.
    rng = np.random.default_rng(7)
    patterns = set()
    for trial in range(240):
        dim = 2 + trial % 2
        n = int(rng.integers(1, 10))
        positions = rng.random((n, dim)) * rng.choice([0.3, 0.6, 1.0])
        rendezvous = Rendezvous(rng.random(dim), rng.normal(size=dim) * 0.1) if trial % 4 else None
        m = int(rng.integers(0, 3))
        obstacles = Obstacles(rng.random((m, dim)) * 0.8, rng.random(m) * 0.15)
        params = NSBParams(drop_rule=str(rng.choice(["dofs", "dimension"])))
        mission = (params, positions, 1.5, rendezvous, obstacles)
        fast = run(NSBFleetController(params), mission)
        reference = run(ReferenceFleetController(params), mission)
        np.testing.assert_array_equal(fast.tasks, reference.tasks)
        np.testing.assert_allclose(fast.velocity, reference.velocity, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.task_velocities, reference.task_velocities, rtol=0, atol=1e-9)
        assert not fast.task_velocities[fast.tasks < 0].any()  # padding columns carry no velocity
        patterns.update((dim, tuple(int(k) for k in row if k >= 0)) for row in fast.tasks)
    L, RV, OB = TaskKind.LATTICE, TaskKind.RENDEZVOUS, TaskKind.OBSTACLE
    expected = {
        (2, ()), (2, (RV,)), (2, (L, RV)), (2, (L, L)), (2, (OB, L)), (2, (OB, RV)), (2, (OB,)),
        (3, (L, L, L)), (3, (L, L, RV)), (3, (OB, L, L)), (3, (OB, L, RV)), (3, (OB, RV)),
        (3, (OB, L)),
    }
    assert expected <= patterns, expected - patterns


@settings(max_examples=60, deadline=None)
@given(missions())
def test_first_task_is_exact_for_every_robot(mission):
    params, positions, t, rendezvous, obstacles = mission
    out = run(NSBFleetController(params), mission)
    for i, (kind, target) in enumerate(zip(out.tasks[:, 0], out.targets[:, 0], strict=True)):
        if kind == TaskKind.LATTICE:
            other, desired, gain = positions[target], params.d, params.lambda_lattice
        elif kind == TaskKind.OBSTACLE:
            other = obstacles.positions[target]
            desired, gain = obstacles.clearance[target], params.lambda_obstacle
        elif kind == TaskKind.RENDEZVOUS:
            point, velocity = rendezvous.at(t)
            np.testing.assert_allclose(out.velocity[i], velocity + 0.5 * (point - positions[i]))
            continue
        else:
            np.testing.assert_array_equal(out.velocity[i], 0.0)
            continue
        dist = float(np.sqrt(squared_norm(positions[i] - other)))
        if dist <= params.coincident_tol:
            continue
        p_hat = (positions[i] - other) / dist
        assert abs(p_hat @ out.velocity[i] - gain * (desired - dist)) < 1e-12


@settings(max_examples=40, deadline=None)
@given(missions(), st.data())
def test_a_robot_ignores_what_lies_beyond_its_range(mission, data):
    params, positions, t, rendezvous, obstacles = mission
    if len(positions) < 2:
        return
    i = data.draw(st.integers(0, len(positions) - 1))
    before = run(NSBFleetController(params), mission)
    # Move every robot that robot i cannot see somewhere else, still out of its range.
    far = squared_norm(positions - positions[i]) >= params.r**2
    moved = positions.copy()
    moved[far] += 10.0
    after = run(NSBFleetController(params), (params, moved, t, rendezvous, obstacles))
    np.testing.assert_array_equal(after.velocity[i], before.velocity[i])
    np.testing.assert_array_equal(after.tasks[i], before.tasks[i])


def test_all_robots_on_one_spot_separate():
    positions = np.full((5, 2), 0.4)
    out = NSBFleetController(NSBParams()).step(
        positions, np.zeros_like(positions), 0.0, None, Obstacles.none(2)
    )
    assert np.isfinite(out.velocity).all()
    # Robot 0 has the lowest id: pushed toward +x by both lattice tasks (collinear, rank 1).
    np.testing.assert_allclose(out.velocity[0], [0.3 * 0.25, 0.0])
    np.testing.assert_allclose(out.velocity[4], [-0.3 * 0.25, 0.0])


def test_empty_fleet_and_output_types():
    for n in (0, 1):
        positions = np.zeros((n, 3))
        out = NSBFleetController(NSBParams()).step(
            positions, positions, 0.0, Rendezvous(np.ones(3)), Obstacles.none(3)
        )
        assert isinstance(out, ControlOutput)
        assert out.velocity.shape == (n, 3)
        assert out.tasks.shape == (n, 3) and out.tasks.dtype == np.int8
        assert out.targets.shape == (n, 3) and out.targets.dtype == np.int32
    np.testing.assert_allclose(out.velocity, [[0.5, 0.5, 0.5]])
    np.testing.assert_array_equal(out.tasks, [[TaskKind.RENDEZVOUS, -1, -1]])


def fly(params, start, rendezvous, obstacles, ticks=600, dt=0.1):
    """Single integrators driven by the fleet controller: positions and the closest approach to
    each obstacle centre over the run."""
    controller = NSBFleetController(params)
    p = np.array(start, dtype=float)
    closest = np.full(len(obstacles.positions), np.inf)
    for k in range(ticks):
        p = p + dt * controller.step(p, np.zeros_like(p), k * dt, rendezvous, obstacles).velocity
        gaps = np.sqrt(squared_norm(p[:, None, :] - obstacles.positions[None, :, :])).min(axis=0)
        closest = np.minimum(closest, gaps)
    return p, closest


def test_lone_robot_behind_an_obstacle_slides_around_it_with_the_dofs_rule():
    rendezvous = Rendezvous(np.array([1.0, 0.0]))
    obstacles = Obstacles(np.array([[0.5, 0.02]]), np.array([0.1]))
    p, closest = fly(NSBParams(drop_rule="dofs"), [[0.0, 0.0]], rendezvous, obstacles)
    assert closest[0] >= 0.1
    np.testing.assert_allclose(p[0], [1.0, 0.0], atol=1e-3)
    # The literal rule drops the rendez-vous: the robot parks on the clearance surface.
    p, closest = fly(NSBParams(drop_rule="dimension"), [[0.0, 0.0]], rendezvous, obstacles)
    assert closest[0] >= 0.1 - 1e-9
    assert np.linalg.norm(p[0] - [1.0, 0.0]) > 0.5
