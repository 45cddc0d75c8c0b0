"""Vehicle models the fleet controllers drive: single integrators and differential-drive unicycles.

Frames and units: world frame, metres, seconds, radians. Headings are measured from the world x
axis, counter-clockwise. Every function works on the whole fleet at once: arrays have one row per
robot.

A controller outputs a desired world velocity ``u`` per robot. A :class:`SingleIntegrator` moves with
``u`` after saturating its norm. A :class:`Unicycle` cannot move sideways: a heading controller turns
``u`` into a forward speed ``v`` and a turn rate ``omega``, which are saturated and then quantised on
the wheel-speed grid of the Khepera II (one speed unit, 1 pulse per 10 ms = 8.33 mm/s, per wheel).

Heading controllers
-------------------
``look-ahead`` (the default): feedback linearisation about a point at distance ``L`` ahead of the
axle. The point ``p + L h(theta)`` is fully actuated: ``v = u . h`` and ``omega = (u . h_perp) / L``
make it move with exactly ``u``. We feed the controller the robot centre (what the tracker reports)
and apply ``u`` to the point ahead, so the closed loop rests exactly where ``u`` vanishes, as for an
integrator; the turn rate vanishes with ``u``, so a converged flock does not spin in place on
measurement noise. A shorter ``L`` turns faster (``omega = u_perp / L``) but amplifies lateral
requests; ``L = 3 cm`` was the best of 2, 3, 4, 5.3 and 8 cm on paper-7 with unicycles over 60 seeds
(all 60 met E/d^2 <= 0.01 within 60 s, one connected component, no collision; 2 cm and 5.3 cm
missed on 1 and 3 seeds, 4 cm and 8 cm on more). At that length one quantum of ``omega`` (9 deg/s)
moves the point by 4.7 mm/s, about half a wheel step, so the turn rate is not the coarser input.

``turn-in-place`` (selectable): proportional heading ``omega = k (theta_u - theta)`` toward the
direction of ``u`` (or of ``-u`` when driving backwards is shorter), with forward speed
``v = u . h``, which is zero while the robot faces across ``u``: it turns on the spot first.
It needs no look-ahead length but keeps turning on every change of direction of ``u``, which near
convergence is dominated by measurement noise. On paper-7 (60 seeds, gain 5/s) it converged a little
faster (median 5.0 s against 6.3 s) but ended one seed at E/d^2 = 0.0100, converged only at 59.8 s
(gain 3/s: one seed above 0.01), where the look-ahead law at 3 cm passed all 60.

Wheel-speed error feedback (``dither``, on by default)
-----------------------------------------------------
Rounding each wheel to the nearest 8.33 mm/s makes every requested speed below about 4 mm/s a
stop. The NSB velocities of a nearly converged flock are that small (a lattice error of 1.4 cm
asks for 0.3 x 1.4 = 4.2 mm/s), so without feedback the flock freezes with centimetre errors, and
a pair whose null-space rendez-vous pull is a few mm/s stalls. With error feedback each wheel's
rounding error is added to the next tick's request (clipped to one step), so the wheels deliver the
requested speed on average, as a sigma-delta converter does. On paper-7 with unicycles (60 seeds,
look-ahead 3 cm) it lowered the median final E/d^2 from 0.0031 to 0.0009 and the seeds failing
E/d^2 <= 0.01 within 60 s from 3 to 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from control.errors import ConfigError

#: One Khepera II speed unit (1 pulse of 1/12 mm per 10 ms), metres per second.
KHEPERA_SPEED_UNIT = (1.0 / 12.0e3) / 0.010


class HeadingMode(str, Enum):
    """How a unicycle turns the desired velocity into (v, omega)."""

    LOOK_AHEAD = "look-ahead"
    TURN_IN_PLACE = "turn-in-place"


@dataclass(frozen=True)
class VehicleLimits:
    """Actuator limits of a robot, in SI units.

    Parameters
    ----------
    max_speed:
        Saturation of the linear speed, m/s (the paper: 40 cm/s).
    max_turn_rate:
        Saturation of the angular speed, rad/s (the paper: 100 deg/s).
    wheel_step:
        Quantum of each wheel's speed, m/s (one Khepera speed unit, 8.33 mm/s); ``0`` disables
        the quantisation.
    wheel_base:
        Distance between the wheels, metres (53 mm).
    """

    max_speed: float = 0.40
    max_turn_rate: float = math.radians(100.0)
    wheel_step: float = KHEPERA_SPEED_UNIT
    wheel_base: float = 0.053

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_turn_rate", "wheel_base"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"VehicleLimits.{name} must be a positive number, got {value!r}")
        if not (math.isfinite(self.wheel_step) and self.wheel_step >= 0):
            raise ConfigError(f"VehicleLimits.wheel_step must be >= 0, got {self.wheel_step!r}")

    @property
    def max_sum_steps(self) -> int:
        """Largest ``|n_r + n_l|`` (in wheel steps) allowed by ``max_speed``."""
        return int(math.floor(2.0 * self.max_speed / self.wheel_step + 1e-9))

    @property
    def max_diff_steps(self) -> int:
        """Largest ``|n_r - n_l|`` (in wheel steps) allowed by ``max_turn_rate``."""
        return int(math.floor(self.max_turn_rate * self.wheel_base / self.wheel_step + 1e-9))


def wheel_speeds(v: np.ndarray, omega: np.ndarray, wheel_base: float) -> tuple[np.ndarray, np.ndarray]:
    """Left and right wheel speeds (m/s) of a differential drive moving with ``v`` (m/s), ``omega`` (rad/s)."""
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    half = 0.5 * wheel_base * omega
    return v - half, v + half


def body_velocity(left: np.ndarray, right: np.ndarray, wheel_base: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear (m/s) and angular (rad/s) speed of a differential drive from its wheel speeds (m/s)."""
    left = np.asarray(left, dtype=float)
    right = np.asarray(right, dtype=float)
    return 0.5 * (left + right), (right - left) / wheel_base


def saturate_unicycle(
    v: np.ndarray, omega: np.ndarray, limits: VehicleLimits
) -> tuple[np.ndarray, np.ndarray]:
    """Clip ``v`` to ``[-max_speed, max_speed]`` and ``omega`` to ``[-max_turn_rate, max_turn_rate]``."""
    v = np.clip(np.asarray(v, dtype=float), -limits.max_speed, limits.max_speed)
    omega = np.clip(np.asarray(omega, dtype=float), -limits.max_turn_rate, limits.max_turn_rate)
    return v, omega


def quantise_unicycle(
    v: np.ndarray, omega: np.ndarray, limits: VehicleLimits
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest (v, omega) whose wheel speeds lie on the wheel-step grid and within the limits.

    The wheel speeds are ``n_l * s`` and ``n_r * s`` with integers ``n``. We choose the difference
    ``D = n_r - n_l`` first (nearest integer to ``omega b / s``, clipped), so the heading is rendered
    to half a quantum, then the sum ``S = n_r + n_l`` as the nearest integer of the parity of ``D``
    to ``2 v / s``, clipped to the largest such integer within ``max_speed``. The speed error is then
    at most one wheel step divided by two when the input lies within the limits.

    Returns
    -------
    v, omega:
        Quantised linear (m/s) and angular (rad/s) speeds, same shape as the input.
    """
    v, omega = saturate_unicycle(v, omega, limits)
    if limits.wheel_step == 0:
        return v, omega
    s = limits.wheel_step
    d_max = limits.max_diff_steps
    diff = np.clip(np.rint(omega / (s / limits.wheel_base)), -d_max, d_max)
    total = 2.0 * np.rint((v / (0.5 * s) - diff) / 2.0) + diff
    # The largest admissible |S| with the parity of D.
    s_max = limits.max_sum_steps - np.mod(limits.max_sum_steps - diff, 2.0)
    total = np.clip(total, -s_max, s_max)
    right = 0.5 * (total + diff) * s
    left = 0.5 * (total - diff) * s
    return body_velocity(left, right, limits.wheel_base)


def saturate_norm(u: np.ndarray, max_speed: float) -> np.ndarray:
    """Scale each row of ``u`` (N, l) down to norm at most ``max_speed``, keeping its direction."""
    u = np.asarray(u, dtype=float)
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    scale = np.minimum(1.0, max_speed / np.maximum(norm, max_speed))
    return u * scale


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to ``[-pi, pi)``, radians."""
    return np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class SingleIntegrator:
    """A holonomic point robot in 2-D or 3-D: ``p' = sat(u)``.

    Parameters
    ----------
    dim:
        2 or 3.
    limits:
        Only ``max_speed`` applies (norm saturation of the velocity).
    """

    dim: int = 2
    limits: VehicleLimits = VehicleLimits()

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise ConfigError(f"SingleIntegrator.dim must be 2 or 3, got {self.dim!r}")

    def command(
        self, u: np.ndarray, headings: np.ndarray, residual: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Saturated world velocity (N, dim), m/s; ``headings`` and ``residual`` are unused.

        Returns the command and an empty ``(N, 0)`` residual (an integrator is not quantised).
        """
        return saturate_norm(u, self.limits.max_speed), np.empty((len(u), 0))

    def integrate(
        self, positions: np.ndarray, headings: np.ndarray, command: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Positions (m) and headings after ``dt`` seconds of ``command``."""
        return positions + command * dt, headings

    def world_velocity(self, command: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """World velocity (N, dim), m/s, of a command."""
        return command


@dataclass(frozen=True)
class Unicycle:
    """A differential-drive robot in the plane with a heading controller.

    Parameters
    ----------
    limits:
        Saturation and wheel-speed quantisation.
    mode:
        :class:`HeadingMode`; see the module docstring for the choice.
    look_ahead:
        Distance of the controlled point ahead of the axle, metres (``look-ahead`` mode).
    heading_gain:
        Proportional heading gain, 1/s (``turn-in-place`` mode).
    reverse:
        ``turn-in-place`` may drive backwards when ``-u`` is closer to the heading than ``u``.
    dither:
        Carry each wheel's quantisation error into the next tick (error feedback, as a
        sigma-delta converter does), so that over a few ticks the wheels deliver the requested
        speed on average even when it is below one wheel step; see the module docstring.
    """

    limits: VehicleLimits = VehicleLimits()
    mode: HeadingMode = HeadingMode.LOOK_AHEAD
    look_ahead: float = 0.03
    heading_gain: float = 3.0
    reverse: bool = True
    dither: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", HeadingMode(self.mode))
        if not (math.isfinite(self.look_ahead) and self.look_ahead > 0):
            raise ConfigError(f"Unicycle.look_ahead must be positive, got {self.look_ahead!r}")
        if not (math.isfinite(self.heading_gain) and self.heading_gain > 0):
            raise ConfigError(f"Unicycle.heading_gain must be positive, got {self.heading_gain!r}")

    @property
    def dim(self) -> int:
        """Unicycles move in the plane."""
        return 2

    def heading_control(self, u: np.ndarray, headings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unsaturated (v, omega) (m/s, rad/s) that make robot ``i`` follow ``u[i]`` (N, 2)."""
        u = np.asarray(u, dtype=float)
        c, s = np.cos(headings), np.sin(headings)
        forward = u[:, 0] * c + u[:, 1] * s
        lateral = -u[:, 0] * s + u[:, 1] * c
        if self.mode is HeadingMode.LOOK_AHEAD:
            return forward, lateral / self.look_ahead
        error = np.arctan2(lateral, forward)
        if self.reverse:
            error = wrap_angle(2.0 * error) / 2.0
        moving = np.hypot(forward, lateral) > 1e-9
        return forward, np.where(moving, self.heading_gain * error, 0.0)

    def command(
        self, u: np.ndarray, headings: np.ndarray, residual: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Heading control, saturation and quantisation of one tick.

        Parameters
        ----------
        u:
            ``(N, 2)`` desired world velocity, m/s.
        headings:
            ``(N,)`` measured headings, radians.
        residual:
            ``(N, 2)`` left and right wheel-speed quantisation error carried from the previous
            tick, m/s (``None``: zeros). Used only with ``dither``.

        Returns
        -------
        command:
            ``(N, 2)`` of (v, omega) in m/s and rad/s, on the wheel grid and within the limits.
        residual:
            ``(N, 2)`` the error to carry into the next tick.
        """
        v, omega = saturate_unicycle(*self.heading_control(u, headings), self.limits)
        carry = np.zeros((len(v), 2)) if residual is None else np.asarray(residual, dtype=float)
        left, right = wheel_speeds(v, omega, self.limits.wheel_base)
        if self.dither:
            left, right = left + carry[:, 0], right + carry[:, 1]
        qv, qw = quantise_unicycle(*body_velocity(left, right, self.limits.wheel_base), self.limits)
        if self.dither and self.limits.wheel_step > 0:
            q_left, q_right = wheel_speeds(qv, qw, self.limits.wheel_base)
            step = self.limits.wheel_step
            carry = np.clip(np.stack([left - q_left, right - q_right], axis=1), -step, step)
        return np.stack([qv, qw], axis=1), carry

    def integrate(
        self, positions: np.ndarray, headings: np.ndarray, command: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact motion over ``dt`` seconds at constant (v, omega): arcs of circle, or segments."""
        v, omega = command[:, 0], command[:, 1]
        turn = omega * dt
        straight = np.abs(turn) < 1e-9
        safe = np.where(straight, 1.0, turn)
        # Displacement along and across the initial heading: sin(w)/w and (1-cos w)/w, w = omega dt.
        along = np.where(straight, 1.0 - turn**2 / 6.0, np.sin(turn) / safe) * v * dt
        across = np.where(straight, turn / 2.0, (1.0 - np.cos(turn)) / safe) * v * dt
        c, s = np.cos(headings), np.sin(headings)
        moved = positions + np.stack([along * c - across * s, along * s + across * c], axis=1)
        return moved, wrap_angle(headings + turn)

    def world_velocity(self, command: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """World velocity (N, 2), m/s, of the axle centre at the start of a tick."""
        return command[:, :1] * np.stack([np.cos(headings), np.sin(headings)], axis=1)


Vehicle = SingleIntegrator | Unicycle
