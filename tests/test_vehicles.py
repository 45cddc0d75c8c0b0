"""Vehicle models: heading controllers and integrators, driving the injected Khepera model
(saturation, wheel-speed grid with carried error, arc step)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.errors import ConfigError
from control.vehicles import HeadingMode, SingleIntegrator, Unicycle, WheelPlant, saturate_norm
from robots.errors import RobotConfigError
from robots.model import KheperaModel

MODEL = KheperaModel()
STEP = MODEL.speed_unit_mps
MAX_SPEED = MODEL.v_max


def physical(low: float, high: float) -> st.SearchStrategy[float]:
    """Floats in [low, high]; magnitudes below 1e-100 (whose squares underflow under np.seterr) become 0."""
    return st.floats(low, high).map(lambda x: 0.0 if abs(x) < 1e-100 else x)


speeds = physical(-2.0, 2.0)
rates = physical(-10.0, 10.0)


def quantise(v: float, omega: float) -> tuple[np.ndarray, np.ndarray]:
    """The model's grid point for one request, without carried error, as (v, omega)."""
    wheels, _ = MODEL.wheel_commands(np.array([v]), np.array([omega]), feedback=False)
    return MODEL.body_velocity(wheels)


def test_paper_limits_and_grid() -> None:
    assert MODEL.v_max == pytest.approx(0.40)
    assert MODEL.omega_max == pytest.approx(math.radians(100))
    assert STEP == pytest.approx(8.333e-3, rel=1e-3)
    # The paper's 0.8 cm/s and 9 deg/s: one wheel step, and one step of wheel difference.
    assert math.degrees(STEP / MODEL.wheel_base_m) == pytest.approx(9.0, abs=0.05)
    assert MODEL.max_sum_steps == 96 and MODEL.max_diff_steps == 11


def test_the_khepera_model_is_a_wheel_plant() -> None:
    plant: WheelPlant = MODEL
    assert isinstance(Unicycle(plant).plant, KheperaModel)


@settings(max_examples=200, deadline=None)
@given(v=speeds, omega=rates)
def test_quantised_command_is_within_limits_and_on_the_wheel_grid(v: float, omega: float) -> None:
    qv, qw = quantise(v, omega)
    assert abs(qv[0]) <= MODEL.v_max + 1e-12
    assert abs(qw[0]) <= MODEL.omega_max + 1e-12
    half = 0.5 * MODEL.wheel_base_m * qw
    for wheel in (qv - half, qv + half):
        steps = wheel[0] / STEP
        assert steps == pytest.approx(round(steps), abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(v=physical(-0.4, 0.4), omega=physical(-1.7, 1.7))
def test_quantisation_error_is_bounded_and_idempotent(v: float, omega: float) -> None:
    qv, qw = quantise(v, omega)
    # Turn rate to half a difference step; speed to one wheel step, or the clip at max speed.
    assert abs(qw[0] - omega) <= 0.5 * STEP / MODEL.wheel_base_m + 1e-12
    assert abs(qv[0] - v) <= STEP + 1e-12
    again = quantise(float(qv[0]), float(qw[0]))
    np.testing.assert_allclose(again, (qv, qw), atol=1e-12)


@settings(max_examples=100)
@given(u=st.lists(physical(-3.0, 3.0), min_size=3, max_size=3))
def test_integrator_saturates_the_norm_and_keeps_direction(u: list[float]) -> None:
    vel = np.array([u])
    out, residual, wheels = SingleIntegrator(3, MAX_SPEED).command(vel, np.zeros(1))
    assert residual.shape == (1, 0) and wheels is None
    norm = np.linalg.norm(out)
    assert norm <= MAX_SPEED + 1e-12
    if np.linalg.norm(vel) > 1e-9:
        cos = float(out[0] @ vel[0]) / (norm * np.linalg.norm(vel))
        assert cos == pytest.approx(1.0, abs=1e-9)
    if np.linalg.norm(vel) <= MAX_SPEED:
        np.testing.assert_allclose(out, vel)


def test_saturate_norm_of_zero_is_zero_and_empty_stays_empty() -> None:
    np.testing.assert_array_equal(saturate_norm(np.zeros((2, 2)), 0.4), np.zeros((2, 2)))
    assert saturate_norm(np.empty((0, 2)), 0.4).shape == (0, 2)


def test_look_ahead_point_moves_with_the_desired_velocity() -> None:
    """Feedback linearisation: unsaturated, unquantised, the point ahead moves with exactly u."""
    car = Unicycle(MODEL, HeadingMode.LOOK_AHEAD, 0.05)
    rng = np.random.default_rng(1)
    theta = rng.uniform(-np.pi, np.pi, 20)
    u = rng.uniform(-0.2, 0.2, (20, 2))
    v, w = car.heading_control(u, theta)
    point_velocity = np.stack([v * np.cos(theta) - 0.05 * w * np.sin(theta),
                               v * np.sin(theta) + 0.05 * w * np.cos(theta)], axis=1)
    np.testing.assert_allclose(point_velocity, u, atol=1e-12)


def test_turn_in_place_turns_first_then_drives() -> None:
    car = Unicycle(MODEL, HeadingMode.TURN_IN_PLACE, heading_gain=1.0, reverse=False)
    u = np.array([[0.0, 0.2], [0.2, 0.0], [0.0, 0.0], [-0.2, 0.0]])
    v, w = car.heading_control(u, np.zeros(4))
    assert v[0] == pytest.approx(0.0, abs=1e-12)  # u across the heading: no forward speed
    assert w[0] == pytest.approx(math.pi / 2)  # turns toward it
    assert w[3] == pytest.approx(math.pi)  # a half turn...
    cmd, _, _ = car.command(u, np.zeros(4))
    assert cmd[3, 1] == pytest.approx(MODEL.omega_max, abs=0.5 * MODEL.omega_unit_radps)  # ...saturated
    np.testing.assert_allclose([v[1], w[1]], [0.2, 0.0])  # aligned: drives, no turn
    np.testing.assert_allclose([v[2], w[2]], [0.0, 0.0])  # no desired velocity: stands still
    np.testing.assert_allclose(cmd[2], [0.0, 0.0])


def test_turn_in_place_reverses_when_backwards_is_closer() -> None:
    car = Unicycle(MODEL, HeadingMode.TURN_IN_PLACE, heading_gain=2.0)
    v, w = car.heading_control(np.array([[-0.2, 0.02]]), np.zeros(1))
    assert v[0] == pytest.approx(-0.2)
    assert abs(w[0]) < 0.2  # a small correction, not a half turn


@settings(max_examples=50, deadline=None)
@given(u=st.lists(physical(-0.6, 0.6), min_size=2, max_size=2), theta=physical(-3.1, 3.1))
def test_unicycle_commands_are_on_the_grid_and_within_limits_with_feedback(u: list[float], theta: float) -> None:
    car = Unicycle(MODEL)
    residual = None
    for _ in range(5):
        cmd, residual, _ = car.command(np.array([u]), np.array([theta]), residual)
        assert abs(cmd[0, 0]) <= MODEL.v_max + 1e-12 and abs(cmd[0, 1]) <= MODEL.omega_max + 1e-12
        half = 0.5 * MODEL.wheel_base_m * cmd[:, 1]
        for wheel in (cmd[:, 0] - half, cmd[:, 0] + half):
            assert wheel[0] / STEP == pytest.approx(round(wheel[0] / STEP), abs=1e-9)
        assert np.all(np.abs(residual) <= STEP + 1e-15)


def test_error_feedback_delivers_speeds_below_one_wheel_step_on_average() -> None:
    """2 mm/s straight ahead: a quarter of a wheel step, zero without feedback."""
    u = np.array([[0.002, 0.0]])
    plain = Unicycle(MODEL, dither=False)
    assert np.all(plain.command(u, np.zeros(1))[0] == 0.0)
    car = Unicycle(MODEL)
    residual = None
    speeds = []
    for _ in range(400):
        cmd, residual, _ = car.command(u, np.zeros(1), residual)
        speeds.append(cmd[0, 0])
    assert np.mean(speeds) == pytest.approx(0.002, abs=2e-5)
    assert set(np.round(np.array(speeds) / STEP, 9)) <= {0.0, 1.0}


def test_unicycle_integration_is_exact_on_circles_and_lines() -> None:
    car = Unicycle(MODEL)
    p = np.zeros((2, 2))
    h = np.array([0.0, np.pi / 2])
    cmd = np.array([[0.1, 0.0], [0.1, 0.5]])
    # Many small steps and one big step land on the same arc (exact integration).
    fine_p, fine_h = p, h
    for _ in range(100):
        fine_p, fine_h = car.integrate(fine_p, fine_h, cmd, 0.01)
    big_p, big_h = car.integrate(p, h, cmd, 1.0)
    np.testing.assert_allclose(big_p, fine_p, atol=1e-12)
    np.testing.assert_allclose(big_h, fine_h, atol=1e-12)
    np.testing.assert_allclose(big_p[0], [0.1, 0.0], atol=1e-15)
    radius = 0.1 / 0.5
    centre = np.array([-radius, 0.0])  # heading +y, turning left: centre on the -x side
    assert np.linalg.norm(big_p[1] - centre) == pytest.approx(radius)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"v_max": 0.0}, "v_max"), ({"omega_max": -1.0}, "omega_max"),
     ({"wheel_base_m": float("nan")}, "wheel_base_m"), ({"metres_per_pulse": -0.1}, "metres_per_pulse")],
)
def test_limits_name_the_bad_field(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(RobotConfigError, match=name):
        KheperaModel(**kwargs)


def test_bad_vehicle_parameters_are_errors() -> None:
    with pytest.raises(ConfigError, match="dim"):
        SingleIntegrator(4, MAX_SPEED)
    with pytest.raises(ConfigError, match="max_speed"):
        SingleIntegrator(2, 0.0)
    with pytest.raises(ConfigError, match="look_ahead"):
        Unicycle(MODEL, look_ahead=0.0)
    with pytest.raises(ValueError):
        Unicycle(MODEL, mode="sideways")  # type: ignore[arg-type]
