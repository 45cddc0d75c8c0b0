"""The Khepera II model: constants, saturation, the wheel-speed grid with carried error, the arc
step and the angle convention; the vectorised law equals the per-robot reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.errors import RobotConfigError
from robots.model import KheperaModel, wrap_angle

DEFAULT = KheperaModel()
UNIT = DEFAULT.speed_unit_mps
speeds = st.floats(-5.0, 5.0, allow_nan=False).map(lambda x: 0.0 if abs(x) < 1e-100 else x)
turns = st.floats(-20.0, 20.0, allow_nan=False).map(lambda x: 0.0 if abs(x) < 1e-100 else x)
models = st.builds(
    KheperaModel,
    wheel_base_m=st.floats(0.03, 0.2),
    max_units=st.integers(1, 127),
    v_max=st.floats(0.01, 2.0),
    omega_max=st.floats(0.1, 10.0),
    saturation=st.sampled_from(["clip", "scale"]),
)


def grid(v: object, omega: object, model: KheperaModel = DEFAULT) -> np.ndarray:
    """Plain nearest grid point (no carried error), wheels (N, 2)."""
    return model.wheel_commands(v, omega, feedback=False)[0]


def test_default_constants_match_the_paper() -> None:
    assert UNIT == pytest.approx(0.008333, abs=1e-6)
    # one speed unit of difference is about 9 deg/s, the paper's angular quantisation
    assert math.degrees(DEFAULT.omega_unit_radps) == pytest.approx(9.0, abs=0.05)
    assert (DEFAULT.wheel_base_m, DEFAULT.diameter_m) == (0.053, 0.07)
    # 40 cm/s is 48 units
    assert grid(0.40, 0.0).tolist() == [[48, 48]]


def test_examples() -> None:
    wheels = grid([0.0, 0.1, -0.1, 0.0], [0.0, 0.0, 0.0, math.radians(90)])
    assert wheels.dtype == np.int64 and wheels.shape == (4, 2)
    assert wheels.tolist() == [[0, 0], [12, 12], [-12, -12], [-5, 5]]
    # saturation at 40 cm/s and 100 deg/s (clip each): 11 units of difference, the odd sum below 96
    wheels = grid(3.0, 30.0)
    v, omega = DEFAULT.body_velocity(wheels)
    assert wheels.tolist() == [[42, 53]]
    assert float(v[0]) == pytest.approx(0.40, abs=UNIT / 2 + 1e-12)
    assert float(omega[0]) == pytest.approx(math.radians(100), abs=DEFAULT.omega_unit_radps)


def test_scale_saturation_keeps_curvature() -> None:
    model = KheperaModel(saturation="scale")
    v, omega = model.body_velocity(grid(0.8, 3.0, model))  # twice v_max: both halved
    assert float(v[0]) == pytest.approx(0.4, abs=UNIT / 2 + 1e-12)
    assert float(omega[0]) == pytest.approx(1.5, abs=model.omega_unit_radps)
    clipped = DEFAULT.body_velocity(grid(0.8, 3.0))
    assert float(clipped[1][0]) == pytest.approx(DEFAULT.omega_max, abs=DEFAULT.omega_unit_radps)


def test_empty_input_gives_empty_output() -> None:
    wheels, carry = DEFAULT.wheel_commands(np.empty(0), np.empty(0))
    assert wheels.shape == (0, 2) and wheels.dtype == np.int64 and carry.shape == (0, 2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_commands_are_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="finite"):
        DEFAULT.wheel_commands([0.1, bad], [0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        DEFAULT.wheel_commands([0.1], [0.0], [[bad, 0.0]])
    with pytest.raises(ValueError, match="finite"):
        DEFAULT.wheel_commands_reference(0.0, bad)


def test_carry_of_the_wrong_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="shape"):
        DEFAULT.wheel_commands([0.1, 0.2], [0.0, 0.0], np.zeros((3, 2)))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("wheel_base_m", 0.0),
        ("wheel_base_m", -0.05),
        ("metres_per_pulse", math.nan),
        ("v_max", math.inf),
        ("omega_max", "fast"),
        ("max_units", 128),
        ("max_units", 0),
        ("max_units", 12.0),
        ("saturation", "wrap"),
        ("diameter_m", 0.0),
        ("height_m", -0.03),
    ],
)
def test_config_is_validated(field: str, value: object) -> None:
    with pytest.raises(RobotConfigError, match=field):
        KheperaModel(**{field: value})  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(speeds, turns), min_size=1, max_size=20),
    models,
    st.integers(1, 4),
    st.booleans(),
)
def test_outputs_within_limits_and_match_reference(
    commands: list[tuple[float, float]], model: KheperaModel, ticks: int, feedback: bool
) -> None:
    """Vectorised and per-robot laws agree tick for tick, carry included; wheels stay in range."""
    v = np.array([c[0] for c in commands])
    omega = np.array([c[1] for c in commands])
    carry = None
    reference_carry = [(0.0, 0.0)] * len(commands)
    for _ in range(ticks):
        wheels, carry = model.wheel_commands(v, omega, carry, feedback=feedback)
        assert wheels.dtype == np.int64
        assert np.all(np.abs(wheels) <= model.max_units)
        assert np.all(np.abs(carry) <= model.speed_unit_mps)
        reference = [
            model.wheel_commands_reference(a, b, c, feedback=feedback)
            for (a, b), c in zip(commands, reference_carry, strict=True)
        ]
        assert wheels.tolist() == [list(w) for w, _ in reference]
        np.testing.assert_array_equal(carry, np.array([c for _, c in reference]))
        reference_carry = [c for _, c in reference]


@settings(max_examples=300, deadline=None)
@given(speeds, turns)
def test_round_trip_within_half_a_unit(v: float, omega: float) -> None:
    """Going to the grid and back moves v by at most half a unit and omega by half a difference
    step (one unit of difference within the clip at omega_max)."""
    v_sat = min(max(v, -DEFAULT.v_max), DEFAULT.v_max)
    omega_sat = min(max(omega, -DEFAULT.omega_max), DEFAULT.omega_max)
    v_back, omega_back = DEFAULT.body_velocity(grid(v, omega))
    assert abs(float(v_back[0]) - v_sat) <= UNIT / 2 + 1e-12
    assert abs(float(omega_back[0]) - omega_sat) <= UNIT / DEFAULT.wheel_base_m + 1e-12
    assert abs(float(omega_back[0])) <= DEFAULT.omega_max + 1e-12


@settings(max_examples=200, deadline=None)
@given(st.integers(-127, 127), st.integers(-127, 127))
def test_grid_points_are_fixed_points(left: int, right: int) -> None:
    """Wheel speeds that are already on the grid and inside the limits come back unchanged."""
    model = KheperaModel(v_max=10.0, omega_max=100.0)
    v, omega = model.body_velocity([[left, right]])
    assert grid(v, omega, model).tolist() == [[left, right]]
    wheels, carry = model.wheel_commands(v, omega)
    assert wheels.tolist() == [[left, right]] and np.abs(carry).max() < 1e-12


def test_carried_error_delivers_sub_unit_speeds_on_average() -> None:
    """2 mm/s straight ahead is a quarter of a unit: a stop without the carry, 2 mm/s on average with it."""
    assert grid(0.002, 0.0).tolist() == [[0, 0]]
    carry = None
    sums = []
    for _ in range(400):
        wheels, carry = DEFAULT.wheel_commands([0.002], [0.0], carry)
        sums.append(DEFAULT.body_velocity(wheels)[0][0])
    assert np.mean(sums) == pytest.approx(0.002, abs=2e-5)


def test_body_velocity_of_wheels() -> None:
    v, omega = DEFAULT.body_velocity([[12, 12], [-5, 5]])
    np.testing.assert_allclose(v, [12 * UNIT, 0.0])
    np.testing.assert_allclose(omega, [0.0, 10 * UNIT / DEFAULT.wheel_base_m])


def test_arc_step_is_exact_on_circles_and_lines() -> None:
    xy = np.zeros((2, 2))
    theta = np.array([0.0, np.pi / 2])
    v, omega = np.array([0.1, 0.1]), np.array([0.0, 0.5])
    fine_xy, fine_theta = xy, theta
    for _ in range(100):
        fine_xy, fine_theta = DEFAULT.arc_step(fine_xy, fine_theta, v, omega, 0.01)
    big_xy, big_theta = DEFAULT.arc_step(xy, theta, v, omega, 1.0)
    np.testing.assert_allclose(big_xy, fine_xy, atol=1e-12)
    np.testing.assert_allclose(big_theta, fine_theta, atol=1e-12)
    np.testing.assert_allclose(big_xy[0], [0.1, 0.0], atol=1e-15)
    radius = 0.1 / 0.5
    assert np.linalg.norm(big_xy[1] - [-radius, 0.0]) == pytest.approx(radius)


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e3, 1e3))
def test_wrap_angle_is_in_minus_pi_to_pi_and_keeps_the_direction(a: float) -> None:
    w = float(wrap_angle(a))
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)
    assert float(wrap_angle(math.pi)) == -math.pi


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_the_robot_and_the_tracker_wrap_angles_alike(a: float) -> None:
    """robots and vision may not import each other; their one-line wraps keep one convention."""
    from vision.poses import wrap_angle as vision_wrap

    assert float(wrap_angle(a)) == float(vision_wrap(a))


def test_an_angle_just_below_minus_pi_wraps_to_minus_pi_not_plus_pi() -> None:
    just_below = np.nextafter(-np.pi, -np.inf)
    assert -np.pi <= float(wrap_angle(just_below)) < np.pi
