"""The kinematic simulation: clock, determinism, measurement noise and delay, tick data, start areas."""

from __future__ import annotations

import numpy as np
import pytest

from control import NSBFleetController, NSBParams, metrics
from control.errors import ConfigError
from control.interface import ControlOutput, Obstacles, Rendezvous
from control.noise import MeasurementNoise, Sensor, ball_samples
from control.olfati import OlfatiParams, OlfatiSaberController
from control.placement import random_headings, random_start
from control.simulator import Mission, SimClock, run, simulate
from control.vehicles import SingleIntegrator, Unicycle
from robots.model import KheperaModel

MODEL = KheperaModel()


class ConstantVelocity:
    """A fleet controller that asks every robot for the same velocity and records what it saw."""

    def __init__(self, velocity: np.ndarray) -> None:
        self.velocity = velocity
        self.seen: list[tuple[float, np.ndarray, np.ndarray]] = []

    def step(self, positions, velocities, t, rendezvous, obstacles) -> ControlOutput:  # noqa: ANN001
        self.seen.append((t, positions.copy(), velocities.copy()))
        return ControlOutput(velocity=np.tile(self.velocity, (len(positions), 1)))


def test_clock_counts_ticks_without_drift() -> None:
    clock = SimClock(0.1)
    for _ in range(1000):
        clock.advance()
    assert clock.now == pytest.approx(100.0, abs=1e-12)
    with pytest.raises(ConfigError, match="dt"):
        SimClock(0.0)


def test_ticks_carry_state_commands_and_metrics() -> None:
    ctl = ConstantVelocity(np.array([0.1, 0.0]))
    start = np.array([[0.0, 0.0], [0.25, 0.0]])
    ticks = list(run(ctl, SingleIntegrator(2, MODEL.v_max), start, None, Mission(), 5))
    assert [t.step for t in ticks] == list(range(5))
    assert [t.t for t in ticks] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(ticks[-1].positions, start + [0.04, 0.0])
    assert ticks[0].command.shape == (2, 2) and ticks[0].velocity.shape == (2, 2)
    assert ticks[0].tasks.shape == (0, 0)
    assert ticks[2].metrics.edges == 1 and ticks[2].metrics.deviation_energy == pytest.approx(0.0, abs=1e-20)
    # The controller got finite-difference velocities: zero at first, then the motion.
    np.testing.assert_allclose(ctl.seen[0][2], 0.0)
    np.testing.assert_allclose(ctl.seen[3][2], [[0.1, 0.0], [0.1, 0.0]])


@pytest.mark.parametrize("noise", [MeasurementNoise(), MeasurementNoise.lab(), MeasurementNoise(delay_ticks=2)])
def test_the_metrics_of_a_tick_are_those_of_its_true_positions(noise: MeasurementNoise) -> None:
    # Without noise and delay the metrics reuse the controller's r-graph; with them they may not.
    rng = np.random.default_rng(4)
    start = random_start(60, 2, 2.0, 0.08, rng)
    mission = Mission(rendezvous=Rendezvous(np.zeros(2)), noise=noise)
    ticks = list(run(NSBFleetController(NSBParams()), SingleIntegrator(2, MODEL.v_max), start, None, mission,
                     20, rng=rng))
    for tick in ticks:
        assert tick.metrics == metrics.measure(tick.positions, mission.d, mission.r, np.zeros(2))
    assert ticks[-1].metrics.edges > 0


def test_unicycle_ticks_command_v_omega() -> None:
    ctl = ConstantVelocity(np.array([0.0, 0.1]))
    ticks = list(run(ctl, Unicycle(MODEL), np.zeros((3, 2)) + [[0, 0], [1, 0], [2, 0]], np.zeros(3), Mission(), 30))
    assert ticks[0].command.shape == (3, 2)
    assert ticks[0].command[0, 1] > 0  # turns left toward +y
    assert ticks[-1].positions[0, 1] > 0.05


def test_measurement_noise_is_bounded_and_deterministic_per_seed() -> None:
    noise = MeasurementNoise.lab()
    p = np.zeros((500, 2))
    a = Sensor(noise, 7).measure(p, np.zeros(500))
    b = Sensor(noise, 7).measure(p, np.zeros(500))
    c = Sensor(noise, 8).measure(p, np.zeros(500))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert np.max(np.linalg.norm(a[0], axis=1)) <= 0.005
    assert np.max(np.abs(a[1])) <= np.radians(1.0)
    assert np.max(np.linalg.norm(a[0], axis=1)) > 0.004  # the bound is reached, not a tiny noise
    assert ball_samples(0, 3, 1.0, np.random.default_rng(0)).shape == (0, 3)


def test_delay_hands_over_the_measurement_of_k_ticks_ago() -> None:
    sensor = Sensor(MeasurementNoise(delay_ticks=2))
    seen = [sensor.measure(np.array([[float(k), 0.0]]), np.zeros(1))[0][0, 0] for k in range(6)]
    assert seen == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]


def _noisy_run(seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    start = random_start(7, 2, 1.0, 0.08, rng)
    mission = Mission(rendezvous=Rendezvous(np.zeros(2)), noise=MeasurementNoise.lab(delay_ticks=1))
    ticks = run(OlfatiSaberController(OlfatiParams()), Unicycle(MODEL), start, random_headings(7, rng), mission,
                50, rng=rng)
    return [t.positions for t in ticks]


def test_a_run_is_deterministic_given_its_seed() -> None:
    first, again, other = _noisy_run(3), _noisy_run(3), _noisy_run(4)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[-1], other[-1])


def test_simulate_summarises_and_reports_progress() -> None:
    calls: list[tuple[int, int]] = []
    start = np.array([[0.0, 0.0], [0.05, 0.0], [1.0, 0.0]])
    summary = simulate(ConstantVelocity(np.zeros(2)), SingleIntegrator(2, MODEL.v_max), start, None,
                       Mission(rendezvous=Rendezvous(np.array([0.0, 0.0]))), 4,
                       collision_distance=MODEL.diameter_m, progress=lambda done, total: calls.append((done, total)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert summary.collision_ticks == 4 and summary.min_distance == pytest.approx(0.05)
    assert summary.final.components == 2 and summary.max_components == 2
    assert summary.sim_time == pytest.approx(0.3) and summary.steps == 4
    assert summary.final.centroid_to_rendezvous == pytest.approx(1.05 / 3)


def test_run_rejects_bad_shapes() -> None:
    ctl = ConstantVelocity(np.zeros(2))
    with pytest.raises(ConfigError, match="positions"):
        list(run(ctl, Unicycle(MODEL), np.zeros((3, 3)), None, Mission(), 1))
    with pytest.raises(ConfigError, match="headings"):
        list(run(ctl, Unicycle(MODEL), np.zeros((3, 2)), np.zeros(2), Mission(), 1))
    with pytest.raises(ConfigError, match="steps"):
        simulate(ctl, Unicycle(MODEL), np.zeros((3, 2)), None, Mission(), 0, collision_distance=0.07)
    with pytest.raises(ConfigError, match="Mission.dt"):
        Mission(dt=-1.0)
    assert Obstacles.none(2).positions.shape == (0, 2)
