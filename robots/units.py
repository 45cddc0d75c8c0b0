"""Khepera II wheel kinematics and device units.

SI inside the program (metres, seconds, radians); Khepera units only at the serial edge:

- position: pulses, 1 pulse = ``metres_per_pulse`` (1/12 mm);
- speed: pulses per 10 ms, 1 unit = ``metres_per_pulse / speed_period_s`` (8.33 mm/s).

Frames: ``v`` is the robot's forward speed along its heading and ``omega`` its turn rate,
counter-clockwise positive (the world z axis points up, out of the floor). Left/right are seen from
the robot looking forward, so a positive ``omega`` makes the right wheel faster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.errors import RobotConfigError

__all__ = [
    "EncoderUnwrapper",
    "KheperaUnits",
    "counts_to_metres",
    "metres_to_counts",
    "unicycle_to_wheels",
    "unicycle_to_wheels_reference",
    "wheels_to_unicycle",
    "wrap_int32",
    "wrap_delta",
]

PROTOCOL_MAX_UNITS = 127
SATURATIONS = ("clip", "scale")


@dataclass(frozen=True)
class KheperaUnits:
    """Geometry and unit conversion of a Khepera II, validated on construction.

    Attributes
    ----------
    wheel_base_m:
        Distance between the wheel contact points, metres (sources say 52 or 53 mm).
    metres_per_pulse:
        Encoder resolution, metres per pulse (1/12 mm).
    speed_period_s:
        The period of the speed unit, seconds: one speed unit is one pulse per this period.
    max_units:
        Largest wheel speed magnitude ever sent, speed units (1..127; the protocol allows 127).
    v_max:
        Saturation of the linear speed, m/s (the paper: 0.40).
    omega_max:
        Saturation of the angular speed, rad/s (the paper: 100 deg/s).
    saturation:
        ``"clip"`` clips ``v`` and ``omega`` each to its limit (what the paper states, and the
        default); ``"scale"`` scales both by one factor so that the curvature ``omega / v`` is
        kept.
    """

    wheel_base_m: float = 0.053
    metres_per_pulse: float = 1.0 / 12000.0
    speed_period_s: float = 0.010
    max_units: int = PROTOCOL_MAX_UNITS
    v_max: float = 0.40
    omega_max: float = math.radians(100.0)
    saturation: str = "clip"

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "saturation":
                if value not in SATURATIONS:
                    raise RobotConfigError(
                        f"saturation: must be one of {', '.join(SATURATIONS)}, got {value!r}"
                    )
            elif f.name == "max_units":
                if isinstance(value, bool) or not isinstance(value, int) or not (
                    1 <= value <= PROTOCOL_MAX_UNITS
                ):
                    raise RobotConfigError(
                        f"max_units: must be an integer in 1..{PROTOCOL_MAX_UNITS}, got {value!r}"
                    )
            elif (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or value <= 0
            ):
                raise RobotConfigError(
                    f"{f.name}: must be a positive finite number, got {value!r}"
                )

    @property
    def speed_unit_mps(self) -> float:
        """One speed unit (one pulse per ``speed_period_s``) in m/s: 8.33 mm/s by default."""
        return self.metres_per_pulse / self.speed_period_s

    @property
    def omega_unit_radps(self) -> float:
        """Turn rate of one speed unit of difference between the wheels, rad/s (about 9 deg/s)."""
        return self.speed_unit_mps / self.wheel_base_m


def _finite(name: str, value: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return array


def _saturate(
    v: NDArray[np.float64], omega: NDArray[np.float64], units: KheperaUnits
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if units.saturation == "clip":
        return (
            np.clip(v, -units.v_max, units.v_max),
            np.clip(omega, -units.omega_max, units.omega_max),
        )
    ratio = np.maximum(np.abs(v) / units.v_max, np.abs(omega) / units.omega_max)
    factor = 1.0 / np.maximum(ratio, 1.0)
    return v * factor, omega * factor


def unicycle_to_wheels(
    v: ArrayLike, omega: ArrayLike, units: KheperaUnits | None = None
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Wheel speed commands for unicycle velocities, vectorised over robots.

    Parameters
    ----------
    v:
        Forward speeds, m/s (any shape, broadcast with ``omega``).
    omega:
        Turn rates, rad/s, counter-clockwise positive.
    units:
        Geometry and limits; the defaults of :class:`KheperaUnits` when None.

    Returns
    -------
    left, right : ndarray of int64
        Wheel speeds in speed units (pulses per 10 ms), of the broadcast shape. ``v`` and
        ``omega`` are saturated first (``units.saturation``), then each wheel speed
        ``v -+ omega * b / 2`` is rounded to the nearest unit (half to even) and clipped to
        ``+-units.max_units``, so the result is never beyond +-127.

    Raises
    ------
    ValueError
        If any input is NaN or infinite (a controller bug must never reach a motor).
    """
    units = units or KheperaUnits()
    v_in, omega_in = _finite("v", v), _finite("omega", omega)
    limit = units.max_units
    with np.errstate(under="ignore"):  # a speed of 1e-308 m/s rounds to 0 units: harmless
        v_sat, omega_sat = _saturate(v_in, omega_in, units)
        half_turn = omega_sat * (units.wheel_base_m / 2.0)
        left = np.clip(np.rint((v_sat - half_turn) / units.speed_unit_mps), -limit, limit)
        right = np.clip(np.rint((v_sat + half_turn) / units.speed_unit_mps), -limit, limit)
    return left.astype(np.int64), right.astype(np.int64)


def unicycle_to_wheels_reference(
    v: float, omega: float, units: KheperaUnits | None = None
) -> tuple[int, int]:
    """One robot's wheel speeds, written out plainly: the law that
    :func:`unicycle_to_wheels` vectorises."""
    units = units or KheperaUnits()
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ValueError(f"v and omega must be finite, got {v!r}, {omega!r}")
    if units.saturation == "clip":
        v = min(max(v, -units.v_max), units.v_max)
        omega = min(max(omega, -units.omega_max), units.omega_max)
    else:
        factor = 1.0 / max(abs(v) / units.v_max, abs(omega) / units.omega_max, 1.0)
        v, omega = v * factor, omega * factor
    wheels = []
    for speed in (v - omega * units.wheel_base_m / 2.0, v + omega * units.wheel_base_m / 2.0):
        quantised = round(speed / units.speed_unit_mps)  # Python rounds half to even, like rint
        wheels.append(min(max(quantised, -units.max_units), units.max_units))
    return wheels[0], wheels[1]


def wheels_to_unicycle(
    left: ArrayLike, right: ArrayLike, units: KheperaUnits | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unicycle velocities ``(v, omega)`` in m/s and rad/s for wheel speeds in speed units."""
    units = units or KheperaUnits()
    left_mps = np.asarray(left, dtype=np.float64) * units.speed_unit_mps
    right_mps = np.asarray(right, dtype=np.float64) * units.speed_unit_mps
    return (left_mps + right_mps) / 2.0, (right_mps - left_mps) / units.wheel_base_m


def counts_to_metres(counts: ArrayLike, units: KheperaUnits | None = None) -> NDArray[np.float64]:
    """Encoder counts (pulses) to wheel travel in metres."""
    units = units or KheperaUnits()
    return np.asarray(counts, dtype=np.float64) * units.metres_per_pulse


def metres_to_counts(metres: ArrayLike, units: KheperaUnits | None = None) -> NDArray[np.int64]:
    """Wheel travel in metres to the nearest whole number of encoder pulses."""
    units = units or KheperaUnits()
    travel = _finite("metres", metres)
    return np.rint(travel / units.metres_per_pulse).astype(np.int64)


def wrap_int32(counts: ArrayLike) -> NDArray[np.int64]:
    """Wrap integers into the signed 32-bit range, as the robot's counters do."""
    array = np.asarray(counts, dtype=np.int64)
    return (array + 2**31) % 2**32 - 2**31


def wrap_delta(new: ArrayLike, old: ArrayLike) -> NDArray[np.int64]:
    """The change between two signed 32-bit counter readings, taking one wrap into account.

    Correct whenever the true change lies within -2**31..2**31-1 pulses (about 179 km).
    """
    return wrap_int32(np.asarray(new, dtype=np.int64) - np.asarray(old, dtype=np.int64))


class EncoderUnwrapper:
    """Turns a stream of wrapped 32-bit counter readings into unwrapped totals.

    The first reading sets the origin (its total is the reading itself); every later reading adds
    :func:`wrap_delta` to the total. Works on arrays of any fixed shape (e.g. ``(2,)`` for the two
    wheels of one robot, or ``(n, 2)`` for a fleet).
    """

    def __init__(self) -> None:
        self._last: NDArray[np.int64] | None = None
        self._total: NDArray[np.int64] | None = None

    def reset(self) -> None:
        """Forget the history (after the counters were set with G, or the robot was reset)."""
        self._last = None
        self._total = None

    def update(self, reading: ArrayLike) -> NDArray[np.int64]:
        """Add one raw reading (pulses); return the unwrapped totals (pulses, int64)."""
        raw = np.asarray(reading, dtype=np.int64)
        if self._last is None or self._total is None:
            self._total = raw.copy()
        else:
            if raw.shape != self._last.shape:
                raise ValueError(f"reading shape {raw.shape} differs from {self._last.shape}")
            self._total = self._total + wrap_delta(raw, self._last)
        self._last = raw.copy()
        return self._total.copy()
