"""Vehicle models: saturation, wheel-speed quantisation, heading controllers, integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.errors import ConfigError
from control.vehicles import (
    KHEPERA_SPEED_UNIT,
    HeadingMode,
    SingleIntegrator,
    Unicycle,
    VehicleLimits,
    body_velocity,
    quantise_unicycle,
    saturate_norm,
    wheel_speeds,
)

LIMITS = VehicleLimits()


def physical(low: float, high: float) -> st.SearchStrategy[float]:
    """Floats in [low, high]; magnitudes below 1e-100 (whose squares underflow under np.seterr) become 0."""
    return st.floats(low, high).map(lambda x: 0.0 if abs(x) < 1e-100 else x)


speeds = physical(-2.0, 2.0)
rates = physical(-10.0, 10.0)


def test_paper_limits_and_grid() -> None:
    assert LIMITS.max_speed == pytest.approx(0.40)
    assert LIMITS.max_turn_rate == pytest.approx(math.radians(100))
    assert KHEPERA_SPEED_UNIT == pytest.approx(8.333e-3, rel=1e-3)
    # The paper's 0.8 cm/s and 9 deg/s: one wheel step, and one step of wheel difference.
    assert math.degrees(LIMITS.wheel_step / LIMITS.wheel_base) == pytest.approx(9.0, abs=0.05)
    assert LIMITS.max_sum_steps == 96 and LIMITS.max_diff_steps == 11


@settings(max_examples=200)
@given(v=speeds, omega=rates)
def test_quantised_command_is_within_limits_and_on_the_wheel_grid(v: float, omega: float) -> None:
    qv, qw = quantise_unicycle(np.array([v]), np.array([omega]), LIMITS)
    assert abs(qv[0]) <= LIMITS.max_speed + 1e-12
    assert abs(qw[0]) <= LIMITS.max_turn_rate + 1e-12
    left, right = wheel_speeds(qv, qw, LIMITS.wheel_base)
    for wheel in (left[0], right[0]):
        steps = wheel / LIMITS.wheel_step
        assert steps == pytest.approx(round(steps), abs=1e-9)


@settings(max_examples=200)
@given(v=physical(-0.4, 0.4), omega=physical(-1.7, 1.7))
def test_quantisation_error_is_bounded_and_idempotent(v: float, omega: float) -> None:
    qv, qw = quantise_unicycle(np.array([v]), np.array([omega]), LIMITS)
    s = LIMITS.wheel_step
    # Turn rate to half a difference step; speed to one wheel step, or the clip at max speed.
    assert abs(qw[0] - omega) <= 0.5 * s / LIMITS.wheel_base + 1e-12
    assert abs(qv[0] - v) <= s + 1e-12
    again = quantise_unicycle(qv, qw, LIMITS)
    np.testing.assert_allclose(again, (qv, qw), atol=1e-12)


@settings(max_examples=100)
@given(v=speeds, omega=rates, base=st.floats(0.02, 0.2))
def test_wheel_speeds_round_trip(v: float, omega: float, base: float) -> None:
    left, right = wheel_speeds(np.array([v]), np.array([omega]), base)
    back_v, back_w = body_velocity(left, right, base)
    assert back_v[0] == pytest.approx(v, abs=1e-12)
    assert back_w[0] == pytest.approx(omega, abs=1e-9)


def test_no_quantisation_when_the_step_is_zero() -> None:
    limits = VehicleLimits(wheel_step=0.0)
    qv, qw = quantise_unicycle(np.array([0.1234, 0.9]), np.array([0.01, -5.0]), limits)
    np.testing.assert_allclose(qv, [0.1234, 0.4])
    np.testing.assert_allclose(qw, [0.01, -limits.max_turn_rate])


@settings(max_examples=100)
@given(u=st.lists(physical(-3.0, 3.0), min_size=3, max_size=3))
def test_integrator_saturates_the_norm_and_keeps_direction(u: list[float]) -> None:
    vel = np.array([u])
    out, residual = SingleIntegrator(3).command(vel, np.zeros(1))
    assert residual.shape == (1, 0)
    norm = np.linalg.norm(out)
    assert norm <= LIMITS.max_speed + 1e-12
    if np.linalg.norm(vel) > 1e-9:
        cos = float(out[0] @ vel[0]) / (norm * np.linalg.norm(vel))
        assert cos == pytest.approx(1.0, abs=1e-9)
    if np.linalg.norm(vel) <= LIMITS.max_speed:
        np.testing.assert_allclose(out, vel)


def test_saturate_norm_of_zero_is_zero_and_empty_stays_empty() -> None:
    np.testing.assert_array_equal(saturate_norm(np.zeros((2, 2)), 0.4), np.zeros((2, 2)))
    assert saturate_norm(np.empty((0, 2)), 0.4).shape == (0, 2)


def test_look_ahead_point_moves_with_the_desired_velocity() -> None:
    """Feedback linearisation: unsaturated, unquantised, the point ahead moves with exactly u."""
    car = Unicycle(VehicleLimits(wheel_step=0.0, max_turn_rate=100.0), HeadingMode.LOOK_AHEAD, 0.05)
    rng = np.random.default_rng(1)
    theta = rng.uniform(-np.pi, np.pi, 20)
    u = rng.uniform(-0.2, 0.2, (20, 2))
    cmd, _ = car.command(u, theta)
    v, w = cmd[:, 0], cmd[:, 1]
    point_velocity = np.stack([v * np.cos(theta) - 0.05 * w * np.sin(theta),
                               v * np.sin(theta) + 0.05 * w * np.cos(theta)], axis=1)
    np.testing.assert_allclose(point_velocity, u, atol=1e-12)


def test_turn_in_place_turns_first_then_drives() -> None:
    car = Unicycle(VehicleLimits(wheel_step=0.0), HeadingMode.TURN_IN_PLACE, heading_gain=1.0, reverse=False)
    cmd, _ = car.command(np.array([[0.0, 0.2], [0.2, 0.0], [0.0, 0.0], [-0.2, 0.0]]), np.zeros(4))
    assert cmd[0, 0] == pytest.approx(0.0, abs=1e-12)  # u across the heading: no forward speed
    assert cmd[0, 1] == pytest.approx(math.pi / 2)  # turns toward it
    assert cmd[3, 1] == pytest.approx(LIMITS.max_turn_rate)  # a half turn, saturated
    np.testing.assert_allclose(cmd[1], [0.2, 0.0])  # aligned: drives, no turn
    np.testing.assert_allclose(cmd[2], [0.0, 0.0])  # no desired velocity: stands still


def test_turn_in_place_reverses_when_backwards_is_closer() -> None:
    car = Unicycle(VehicleLimits(wheel_step=0.0), HeadingMode.TURN_IN_PLACE, heading_gain=2.0)
    cmd, _ = car.command(np.array([[-0.2, 0.02]]), np.zeros(1))
    assert cmd[0, 0] == pytest.approx(-0.2)
    assert abs(cmd[0, 1]) < 0.2  # a small correction, not a half turn


@settings(max_examples=50)
@given(u=st.lists(physical(-0.6, 0.6), min_size=2, max_size=2), theta=physical(-3.1, 3.1))
def test_unicycle_commands_are_on_the_grid_and_within_limits_with_feedback(u: list[float], theta: float) -> None:
    car = Unicycle()
    residual = None
    for _ in range(5):
        cmd, residual = car.command(np.array([u]), np.array([theta]), residual)
        assert abs(cmd[0, 0]) <= LIMITS.max_speed + 1e-12 and abs(cmd[0, 1]) <= LIMITS.max_turn_rate + 1e-12
        for wheel in wheel_speeds(cmd[:, 0], cmd[:, 1], LIMITS.wheel_base):
            assert wheel[0] / LIMITS.wheel_step == pytest.approx(round(wheel[0] / LIMITS.wheel_step), abs=1e-9)
        assert np.all(np.abs(residual) <= LIMITS.wheel_step + 1e-15)


def test_error_feedback_delivers_speeds_below_one_wheel_step_on_average() -> None:
    """2 mm/s straight ahead: a quarter of a wheel step, zero without feedback."""
    u = np.array([[0.002, 0.0]])
    plain = Unicycle(dither=False)
    assert np.all(plain.command(u, np.zeros(1))[0] == 0.0)
    car = Unicycle()
    residual = None
    speeds = []
    for _ in range(400):
        cmd, residual = car.command(u, np.zeros(1), residual)
        speeds.append(cmd[0, 0])
    assert np.mean(speeds) == pytest.approx(0.002, abs=2e-5)
    assert set(np.round(np.array(speeds) / LIMITS.wheel_step, 9)) <= {0.0, 1.0}


def test_unicycle_integration_is_exact_on_circles_and_lines() -> None:
    car = Unicycle()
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
    [({"max_speed": 0.0}, "max_speed"), ({"max_turn_rate": -1.0}, "max_turn_rate"),
     ({"wheel_base": float("nan")}, "wheel_base"), ({"wheel_step": -0.1}, "wheel_step")],
)
def test_limits_name_the_bad_field(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        VehicleLimits(**kwargs)


def test_bad_vehicle_parameters_are_errors() -> None:
    with pytest.raises(ConfigError, match="dim"):
        SingleIntegrator(4)
    with pytest.raises(ConfigError, match="look_ahead"):
        Unicycle(look_ahead=0.0)
    with pytest.raises(ValueError):
        Unicycle(mode="sideways")  # type: ignore[arg-type]
