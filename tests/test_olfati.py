"""Olfati-Saber's Algorithm 2: its functions, its pair law, and flocking on its own scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control import olfati
from control.errors import ConfigError
from control.interface import Obstacles, Rendezvous
from control.placement import random_headings, random_start
from control.simulator import Mission, simulate
from control.vehicles import SingleIntegrator, Unicycle
from robots.model import KheperaModel

P = olfati.OlfatiParams()


def test_sigma_norm_and_its_gradient() -> None:
    z = np.array([[3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(olfati.sigma_norm(z, 0.1), [(math.sqrt(1 + 2.5) - 1) / 0.1, 0.0])
    # The gradient is the derivative of the sigma-norm (finite differences).
    x = np.array([[0.7, -1.3]])
    h = 1e-6
    fd = [(olfati.sigma_norm(x + h * e, 0.1) - olfati.sigma_norm(x - h * e, 0.1))[0] / (2 * h)
          for e in np.eye(2)]
    np.testing.assert_allclose(olfati.sigma_grad(x, 0.1)[0], fd, rtol=1e-6)


def test_bump_function() -> None:
    z = np.array([-0.1, 0.0, 0.1, 0.2, 0.6, 1.0, 1.1])
    np.testing.assert_allclose(olfati.bump(z, 0.2), [0.0, 1.0, 1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-15)


def test_phi_alpha_vanishes_at_the_lattice_scale_and_beyond_range() -> None:
    r_a = olfati._sigma_of_length(8.4, 0.1)
    d_a = olfati._sigma_of_length(7.0, 0.1)
    assert olfati.phi_alpha(np.array([d_a]), r_a, d_a, 0.2, 5, 5)[0] == pytest.approx(0.0, abs=1e-12)
    assert olfati.phi_alpha(np.array([d_a * 0.5]), r_a, d_a, 0.2, 5, 5)[0] < 0  # repulsive
    assert olfati.phi_alpha(np.array([(d_a + r_a) / 2]), r_a, d_a, 0.2, 5, 5)[0] > 0  # attractive
    assert olfati.phi_alpha(np.array([r_a * 1.01]), r_a, d_a, 0.2, 5, 5)[0] == 0.0


@settings(max_examples=40)
@given(st.floats(0.05, 0.29))
def test_two_agents_attract_or_repel_toward_d(distance: float) -> None:
    q = np.array([[0.0, 0.0], [distance, 0.0]])
    acc = olfati.olfati_acceleration(q, np.zeros((2, 2)), P, None, Obstacles.none(2))
    np.testing.assert_allclose(acc[0], -acc[1], atol=1e-15)  # action and reaction
    assert np.sign(acc[0, 0]) == np.sign(distance - P.d) or abs(distance - P.d) < 1e-9


def test_velocity_consensus_and_navigational_feedback() -> None:
    q = np.array([[0.0, 0.0], [P.d, 0.0]])  # at the lattice scale: no gradient force
    p = np.array([[0.1, 0.0], [-0.1, 0.0]])
    acc = olfati.olfati_acceleration(q, p, P, None, Obstacles.none(2))
    assert acc[0, 0] < 0 < acc[1, 0]  # velocities pulled toward each other
    gamma = (np.array([1.0, 0.0]), np.zeros(2))
    acc = olfati.olfati_acceleration(q, np.zeros((2, 2)), P, gamma, Obstacles.none(2))
    np.testing.assert_allclose(acc, -P.c1 * (q - gamma[0]), atol=1e-12)


def test_obstacle_repels_an_agent_in_range_only() -> None:
    obstacles = Obstacles(np.array([[0.0, 0.0]]), np.array([0.1]))
    near = olfati.olfati_acceleration(np.array([[0.15, 0.0]]), np.zeros((1, 2)), P, None, obstacles)
    far = olfati.olfati_acceleration(np.array([[1.0, 0.0]]), np.zeros((1, 2)), P, None, obstacles)
    assert near[0, 0] > 0 and near[0, 1] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_array_equal(far, 0.0)


def test_controller_integrates_acceleration_into_a_clipped_velocity() -> None:
    ctl = olfati.OlfatiSaberController(P)
    q = np.array([[0.0, 0.0], [3.0, 0.0]])
    out = ctl.step(q, np.zeros((2, 2)), 0.0, Rendezvous(np.array([100.0, 0.0])), Obstacles.none(2))
    assert out.velocity.shape == (2, 2) and out.tasks.shape == (2, 0) and out.targets.shape == (2, 0)
    np.testing.assert_allclose(np.linalg.norm(out.velocity, axis=1), P.max_speed)
    slow = ctl.step(q, np.zeros((2, 2)), 0.1, Rendezvous(np.array([3.01, 0.0])), Obstacles.none(2))
    assert np.linalg.norm(slow.velocity[1]) < 0.01 * P.max_speed


def test_params_name_the_bad_field() -> None:
    with pytest.raises(ConfigError, match="eps"):
        olfati.OlfatiParams(eps=0.0)
    with pytest.raises(ConfigError, match="r"):
        olfati.OlfatiParams(r=0.2)
    with pytest.raises(ConfigError, match="h_alpha"):
        olfati.OlfatiParams(h_alpha=1.0)


@pytest.mark.parametrize(
    "vehicle", [SingleIntegrator(2, KheperaModel().v_max), Unicycle(KheperaModel())], ids=["integrator", "unicycle"]
)
def test_olfati_flocks_on_paper_7(vehicle: SingleIntegrator | Unicycle) -> None:
    """Seven robots, random start in 1 m x 1 m, rendez-vous at the origin: one lattice, no collision."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        start = random_start(7, 2, 1.0, 0.08, rng)
        mission = Mission(rendezvous=Rendezvous(np.zeros(2)))
        summary = simulate(olfati.OlfatiSaberController(P), vehicle, start, random_headings(7, rng), mission,
                           600, rng=rng, collision_distance=KheperaModel().diameter_m)
        assert summary.final.components == 1
        assert summary.min_distance >= KheperaModel().diameter_m
        assert summary.final.deviation_energy_normalized <= 0.01
        assert summary.convergence_time is not None and summary.convergence_time <= 60.0
