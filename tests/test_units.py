"""Khepera II wheel kinematics and units."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.errors import RobotConfigError
from robots.units import (
    EncoderUnwrapper,
    KheperaUnits,
    counts_to_metres,
    metres_to_counts,
    unicycle_to_wheels,
    unicycle_to_wheels_reference,
    wheels_to_unicycle,
    wrap_delta,
    wrap_int32,
)

DEFAULT = KheperaUnits()
speeds = st.floats(-5.0, 5.0, allow_nan=False)
turns = st.floats(-20.0, 20.0, allow_nan=False)
unit_sets = st.builds(
    KheperaUnits,
    wheel_base_m=st.floats(0.03, 0.2),
    max_units=st.integers(1, 127),
    v_max=st.floats(0.01, 2.0),
    omega_max=st.floats(0.1, 10.0),
    saturation=st.sampled_from(["clip", "scale"]),
)


def test_default_constants_match_the_paper() -> None:
    assert DEFAULT.speed_unit_mps == pytest.approx(0.008333, abs=1e-6)
    # one speed unit of difference is about 9 deg/s, the paper's angular quantisation
    assert math.degrees(DEFAULT.omega_unit_radps) == pytest.approx(9.0, abs=0.05)
    # 40 cm/s is 48 units
    left, right = unicycle_to_wheels(0.40, 0.0)
    assert (int(left), int(right)) == (48, 48)


def test_examples() -> None:
    left, right = unicycle_to_wheels([0.0, 0.1, -0.1, 0.0], [0.0, 0.0, 0.0, math.radians(90)])
    assert left.dtype == np.int64 and left.shape == (4,)
    assert left.tolist() == [0, 12, -12, -5]
    assert right.tolist() == [0, 12, -12, 5]
    # saturation at 40 cm/s and 100 deg/s (clip each)
    left, right = unicycle_to_wheels(3.0, 30.0)
    v, omega = wheels_to_unicycle(left, right)
    assert (int(left), int(right)) == (42, 54)
    assert v == pytest.approx(0.40)
    assert omega == pytest.approx(math.radians(100), abs=DEFAULT.omega_unit_radps)


def test_scale_saturation_keeps_curvature() -> None:
    units = KheperaUnits(saturation="scale")
    left, right = unicycle_to_wheels(0.8, 3.0, units)  # twice v_max: both halved
    v, omega = wheels_to_unicycle(left, right, units)
    assert float(v) == pytest.approx(0.4, abs=units.speed_unit_mps / 2)
    assert float(omega) == pytest.approx(1.5, abs=units.omega_unit_radps)
    clipped = wheels_to_unicycle(*unicycle_to_wheels(0.8, 3.0))
    assert float(clipped[1]) == pytest.approx(DEFAULT.omega_max, abs=DEFAULT.omega_unit_radps)


def test_empty_input_gives_empty_output() -> None:
    left, right = unicycle_to_wheels(np.empty(0), np.empty(0))
    assert left.shape == (0,) and right.shape == (0,) and left.dtype == np.int64


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_commands_are_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="finite"):
        unicycle_to_wheels([0.1, bad], [0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        unicycle_to_wheels_reference(0.0, bad)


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
    ],
)
def test_config_is_validated(field: str, value: object) -> None:
    with pytest.raises(RobotConfigError, match=field):
        KheperaUnits(**{field: value})  # type: ignore[arg-type]


@settings(max_examples=300)
@given(st.lists(st.tuples(speeds, turns), min_size=1, max_size=20), unit_sets)
def test_outputs_within_limits_and_match_reference(
    commands: list[tuple[float, float]], units: KheperaUnits
) -> None:
    v = np.array([c[0] for c in commands])
    omega = np.array([c[1] for c in commands])
    left, right = unicycle_to_wheels(v, omega, units)
    for wheel in (left, right):
        assert wheel.dtype == np.int64
        assert np.all(np.abs(wheel) <= units.max_units)
        assert np.all(np.abs(wheel) <= 127)
    reference = [unicycle_to_wheels_reference(a, b, units) for a, b in commands]
    assert list(zip(left.tolist(), right.tolist(), strict=True)) == reference


@settings(max_examples=300)
@given(speeds, turns)
def test_round_trip_within_half_a_unit(v: float, omega: float) -> None:
    """Inside the limits, going to the grid and back moves each wheel by at most half a unit."""
    v_sat = min(max(v, -DEFAULT.v_max), DEFAULT.v_max)
    omega_sat = min(max(omega, -DEFAULT.omega_max), DEFAULT.omega_max)
    left, right = unicycle_to_wheels(v, omega)
    v_back, omega_back = wheels_to_unicycle(left, right)
    unit = DEFAULT.speed_unit_mps
    assert abs(float(v_back) - v_sat) <= unit / 2 + 1e-12
    assert abs(float(omega_back) - omega_sat) <= unit / DEFAULT.wheel_base_m + 1e-12
    assert abs(float(omega_back)) <= DEFAULT.omega_max + unit / DEFAULT.wheel_base_m


@settings(max_examples=200)
@given(st.integers(-127, 127), st.integers(-127, 127))
def test_grid_points_are_fixed_points(left: int, right: int) -> None:
    """Wheel speeds that are already on the grid and inside the limits come back unchanged."""
    units = KheperaUnits(v_max=10.0, omega_max=100.0)
    v, omega = wheels_to_unicycle(left, right, units)
    back = unicycle_to_wheels(v, omega, units)
    assert (int(back[0]), int(back[1])) == (left, right)


def test_counts_and_metres() -> None:
    assert counts_to_metres(12000) == pytest.approx(1.0)
    assert counts_to_metres([12, -24]).tolist() == pytest.approx([0.001, -0.002])
    assert metres_to_counts([0.001, 1.0]).tolist() == [12, 12000]
    assert counts_to_metres(np.empty((0, 2))).shape == (0, 2)


@settings(max_examples=300)
@given(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1))
def test_wrap_delta_recovers_true_change(start: int, change: int) -> None:
    new = int(wrap_int32(start + change))
    assert -(2**31) <= new < 2**31
    assert int(wrap_delta(new, start)) == change


@settings(max_examples=100)
@given(
    st.integers(-(2**31), 2**31 - 1),
    st.lists(st.integers(-(2**20), 2**20), min_size=1, max_size=50),
)
def test_unwrapper_totals_follow_the_true_path(start: int, steps: list[int]) -> None:
    unwrapper = EncoderUnwrapper()
    true = start
    assert unwrapper.update([wrap_int32(true), wrap_int32(-true)]).tolist() == [
        true,
        int(wrap_int32(-true)),
    ]
    for step in steps:
        true += step
        totals = unwrapper.update([wrap_int32(true), wrap_int32(-true)])
        assert totals.tolist() == [true, -true + start + int(wrap_int32(-start))]


def test_unwrapper_crosses_the_wrap_and_resets() -> None:
    unwrapper = EncoderUnwrapper()
    unwrapper.update([2**31 - 100])
    assert unwrapper.update([-(2**31) + 100]).tolist() == [2**31 + 100]
    unwrapper.reset()
    assert unwrapper.update([5]).tolist() == [5]
    with pytest.raises(ValueError, match="shape"):
        unwrapper.update([1, 2])
