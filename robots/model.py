"""The Khepera II model: geometry, speed unit, limits, the wheel-speed grid and the arc step.

This is the one owner of what the program knows about the robot's body and wheels. The serial
driver (:class:`robots.fleet.Fleet`) quantises with it, the emulator (:mod:`robots.world`) moves
with it, and the simulator's unicycle (:class:`control.vehicles.Unicycle`) gets it injected by the
composition root (``flocklab.scenario``); see ``docs/frames-and-units.md``.

Frames and units: world frame, metres, seconds, radians; ``v`` is the forward speed along the
heading, ``omega`` the turn rate, counter-clockwise positive (z up, out of the floor). Left and
right are seen from the robot looking forward, so a positive ``omega`` makes the right wheel
faster. Wheel speeds are integers in speed units, one pulse (1/12 mm) per 10 ms, 8.33 mm/s.

Why the grid rounding carries its error
---------------------------------------
Rounding each wheel to the nearest 8.33 mm/s turns every request below about 4 mm/s into a stop,
and the velocities of a nearly converged flock are that small, so the flock would freeze with
centimetre errors. :meth:`KheperaModel.wheel_commands` therefore adds each wheel's rounding error of
the previous tick to the request (clipped to one step), so the wheels deliver the requested speed
on average, as a sigma-delta converter does. It picks the wheel difference first (the heading is
rendered to half a quantum), then the wheel sum with the parity of the difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.errors import RobotConfigError

__all__ = ["PROTOCOL_MAX_UNITS", "SATURATIONS", "KheperaModel", "wrap_angle"]

#: Largest wheel speed magnitude the ``D`` command accepts, speed units.
PROTOCOL_MAX_UNITS = 127
SATURATIONS = ("clip", "scale")

FloatArray = NDArray[np.float64]


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Angles wrapped to ``[-pi, pi)``, radians: the one angle convention of the project.

    >>> from robots.model import wrap_angle
    >>> float(wrap_angle(np.pi)) == -np.pi
    True
    """
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    # An angle just below -pi lands on +pi after rounding: fold it back to -pi.
    return np.where(wrapped >= np.pi, wrapped - 2.0 * np.pi, wrapped)


@dataclass(frozen=True)
class KheperaModel:
    """Geometry, units and limits of a Khepera II, validated on construction.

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
    diameter_m, height_m:
        The body, a cylinder: 70 mm across, 30 mm high. Two robot centres closer than the
        diameter have collided.

    Examples
    --------
    >>> from robots.model import KheperaModel
    >>> model = KheperaModel()
    >>> round(model.speed_unit_mps * 1000, 2)
    8.33
    >>> wheels, carry = model.wheel_commands([0.1, 0.0], [0.0, np.pi / 2])
    >>> wheels.tolist()
    [[12, 12], [-5, 5]]
    """

    wheel_base_m: float = 0.053
    metres_per_pulse: float = 1.0 / 12000.0
    speed_period_s: float = 0.010
    max_units: int = PROTOCOL_MAX_UNITS
    v_max: float = 0.40
    omega_max: float = math.radians(100.0)
    saturation: str = "clip"
    diameter_m: float = 0.07
    height_m: float = 0.03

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

    # -- units ----------------------------------------------------------------------------------

    @property
    def speed_unit_mps(self) -> float:
        """One speed unit (one pulse per ``speed_period_s``) in m/s: 8.33 mm/s by default."""
        return self.metres_per_pulse / self.speed_period_s

    @property
    def omega_unit_radps(self) -> float:
        """Turn rate of one speed unit of difference between the wheels, rad/s (about 9 deg/s)."""
        return self.speed_unit_mps / self.wheel_base_m

    @property
    def max_sum_steps(self) -> int:
        """Largest ``|n_r + n_l|`` (speed units) that ``v_max`` allows."""
        return int(math.floor(2.0 * self.v_max / self.speed_unit_mps + 1e-9))

    @property
    def max_diff_steps(self) -> int:
        """Largest ``|n_r - n_l|`` (speed units) that ``omega_max`` and ``max_units`` allow."""
        by_rate = int(math.floor(self.omega_max * self.wheel_base_m / self.speed_unit_mps + 1e-9))
        return min(by_rate, 2 * self.max_units)

    # -- wheel commands -------------------------------------------------------------------------

    def saturate(self, v: ArrayLike, omega: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(v, omega)`` (m/s, rad/s) within ``v_max`` and ``omega_max`` by ``saturation``."""
        v = np.asarray(v, dtype=np.float64)
        omega = np.asarray(omega, dtype=np.float64)
        if self.saturation == "clip":
            return (
                np.clip(v, -self.v_max, self.v_max),
                np.clip(omega, -self.omega_max, self.omega_max),
            )
        ratio = np.maximum(np.abs(v) / self.v_max, np.abs(omega) / self.omega_max)
        factor = 1.0 / np.maximum(ratio, 1.0)
        return v * factor, omega * factor

    def wheel_commands(
        self,
        v: ArrayLike,
        omega: ArrayLike,
        carry: ArrayLike | None = None,
        *,
        feedback: bool = True,
    ) -> tuple[NDArray[np.int64], FloatArray]:
        """Wheel speeds for unicycle requests, vectorised over robots.

        Parameters
        ----------
        v, omega:
            Shape ``(N,)`` (or scalars): forward speeds, m/s, and turn rates, rad/s.
        carry:
            Shape ``(N, 2)``: each wheel's rounding error of the previous tick, m/s (left,
            right); ``None`` means zeros.
        feedback:
            Add ``carry`` to the request and return the new error. ``False`` gives the plain
            nearest grid point (``carry`` is ignored and the returned carry is zero).

        Returns
        -------
        wheels:
            ``(N, 2)`` int64 (left, right) in speed units. The request is saturated, the wheel
            speeds ``v -+ omega b / 2`` plus the carry are taken back to ``(v, omega)`` and
            saturated again; then the difference ``D = n_r - n_l`` is the nearest integer to
            ``omega b / s`` (within the limits), and the sum ``S = n_r + n_l`` the nearest
            integer of the parity of ``D`` to ``2 v / s``, clipped to the largest such integer
            within ``v_max`` and ``max_units``.
        carry:
            ``(N, 2)`` requested minus delivered wheel speed, each clipped to one speed unit, m/s.

        Raises
        ------
        ValueError
            If any input is NaN or infinite (a controller bug must never reach a motor).
        """
        v_in = np.atleast_1d(_finite("v", v))
        omega_in = np.atleast_1d(_finite("omega", omega))
        v_in, omega_in = np.broadcast_arrays(v_in, omega_in)
        n = v_in.shape[0]
        if feedback and carry is not None:
            owed = _finite("carry", carry)
            if owed.shape != (n, 2):
                raise ValueError(f"carry must have shape ({n}, 2), got {owed.shape}")
        else:
            owed = np.zeros((n, 2))
        b, s = self.wheel_base_m, self.speed_unit_mps
        with np.errstate(under="ignore"):  # a speed of 1e-308 m/s rounds to 0 units: harmless
            v_sat, omega_sat = self.saturate(v_in, omega_in)
            half = 0.5 * b * omega_sat
            left = v_sat - half + owed[:, 0]
            right = v_sat + half + owed[:, 1]
            v_req, omega_req = self.saturate(0.5 * (left + right), (right - left) / b)
            d_max = self.max_diff_steps
            diff = np.clip(np.rint(omega_req / (s / b)), -d_max, d_max)
            total = 2.0 * np.rint((v_req / (0.5 * s) - diff) / 2.0) + diff
            # The largest admissible |S| with the parity of D (2 max_units - |D| has that parity).
            by_speed = self.max_sum_steps - np.mod(self.max_sum_steps - diff, 2.0)
            s_max = np.minimum(by_speed, 2 * self.max_units - np.abs(diff))
            total = np.clip(total, -s_max, s_max)
            wheels = np.stack([0.5 * (total - diff), 0.5 * (total + diff)], axis=1)
            if feedback:
                error = np.stack([left, right], axis=1) - wheels * s
                new_carry = np.clip(error, -s, s)
            else:
                new_carry = np.zeros((n, 2))
        return wheels.astype(np.int64), new_carry

    def wheel_commands_reference(
        self,
        v: float,
        omega: float,
        carry: tuple[float, float] = (0.0, 0.0),
        *,
        feedback: bool = True,
    ) -> tuple[tuple[int, int], tuple[float, float]]:
        """One robot's wheel speeds and carry, written out plainly: the law that
        :meth:`wheel_commands` vectorises (same arguments, one robot)."""
        if not all(math.isfinite(x) for x in (v, omega, *carry)):
            raise ValueError(f"v, omega and carry must be finite, got {v!r}, {omega!r}, {carry!r}")
        b, s = self.wheel_base_m, self.speed_unit_mps
        owed = carry if feedback else (0.0, 0.0)
        v, omega = self._saturate_one(v, omega)
        left = v - 0.5 * b * omega + owed[0]
        right = v + 0.5 * b * omega + owed[1]
        v, omega = self._saturate_one(0.5 * (left + right), (right - left) / b)
        d_max = self.max_diff_steps
        diff = min(max(round(omega / (s / b)), -d_max), d_max)  # round: half to even, like rint
        total = 2 * round((v / (0.5 * s) - diff) / 2.0) + diff
        by_speed = self.max_sum_steps - (self.max_sum_steps - diff) % 2
        s_max = min(by_speed, 2 * self.max_units - abs(diff))
        total = min(max(total, -s_max), s_max)
        n_left, n_right = (total - diff) // 2, (total + diff) // 2
        if not feedback:
            return (n_left, n_right), (0.0, 0.0)
        carry_left = min(max(left - n_left * s, -s), s)
        carry_right = min(max(right - n_right * s, -s), s)
        return (n_left, n_right), (carry_left, carry_right)

    def _saturate_one(self, v: float, omega: float) -> tuple[float, float]:
        """:meth:`saturate` for one robot, plainly."""
        if self.saturation == "clip":
            v = min(max(v, -self.v_max), self.v_max)
            return v, min(max(omega, -self.omega_max), self.omega_max)
        factor = 1.0 / max(abs(v) / self.v_max, abs(omega) / self.omega_max, 1.0)
        return v * factor, omega * factor

    def body_velocity(self, wheels: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(v, omega)`` in m/s and rad/s of wheel speeds ``(N, 2)`` (left, right), speed units."""
        metres = np.asarray(wheels, dtype=np.float64).reshape(-1, 2) * self.speed_unit_mps
        left, right = metres[:, 0], metres[:, 1]
        return 0.5 * (left + right), (right - left) / self.wheel_base_m

    # -- motion ---------------------------------------------------------------------------------

    def arc_step(
        self, xy: ArrayLike, theta: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Exact motion over ``dt`` seconds at constant ``(v, omega)``: arcs of circle, or segments.

        Parameters
        ----------
        xy:
            ``(N, 2)`` axle centres, world metres.
        theta:
            ``(N,)`` headings, radians.
        v, omega:
            ``(N,)`` forward speeds (m/s) and turn rates (rad/s), held over the step.
        dt:
            Duration, seconds.

        Returns
        -------
        xy, theta:
            The poses after ``dt``; headings wrapped to ``[-pi, pi)``.
        """
        xy = np.asarray(xy, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        turn = np.asarray(omega, dtype=np.float64) * dt
        straight = np.abs(turn) < 1e-9
        safe = np.where(straight, 1.0, turn)
        # Displacement along and across the initial heading: sin(w)/w and (1-cos w)/w, w = omega dt.
        along = np.where(straight, 1.0 - turn**2 / 6.0, np.sin(turn) / safe) * v * dt
        across = np.where(straight, turn / 2.0, (1.0 - np.cos(turn)) / safe) * v * dt
        c, s = np.cos(theta), np.sin(theta)
        moved = xy + np.stack([along * c - across * s, along * s + across * c], axis=-1)
        return moved, wrap_angle(theta + turn)


def _finite(name: str, value: ArrayLike) -> FloatArray:
    array = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return array
