"""Vehicle models the fleet controllers drive: single integrators and differential-drive unicycles.

Frames and units: world frame, metres, seconds, radians. Headings are measured from the world x
axis, counter-clockwise (see ``docs/frames-and-units.md``). Every function works on the whole
fleet at once: arrays have one row per robot.

A controller outputs a desired world velocity ``u`` per robot. A :class:`SingleIntegrator` moves with
``u`` after saturating its norm. A :class:`Unicycle` cannot move sideways: a heading controller turns
``u`` into a forward speed ``v`` and a turn rate ``omega``, and an injected :class:`WheelPlant`
saturates them, puts them on its wheel-speed grid and moves the robot. This package holds no robot
constants: the composition root hands in the Khepera II model (``robots.KheperaModel``).

Heading controllers
-------------------
``look-ahead`` (the default): feedback linearisation about a point at distance ``L`` ahead of the
axle. The point ``p + L h(theta)`` is fully actuated: ``v = u . h`` and ``omega = (u . h_perp) / L``
make it move with exactly ``u``. We feed the controller the robot centre (what the tracker reports)
and apply ``u`` to the point ahead, so the closed loop rests exactly where ``u`` vanishes, as for an
integrator; the turn rate vanishes with ``u``, so a converged flock does not spin in place on
measurement noise. A shorter ``L`` turns faster (``omega = u_perp / L``) but amplifies lateral
requests; the default of 3 cm is short enough that one quantum of ``omega`` (9 deg/s on a Khepera)
moves the point by about half a wheel step, so the turn rate is not the coarser input.

``turn-in-place`` (selectable): proportional heading ``omega = k (theta_u - theta)`` toward the
direction of ``u`` (or of ``-u`` when driving backwards is shorter), with forward speed
``v = u . h``, which is zero while the robot faces across ``u``: it turns on the spot first.
It needs no look-ahead length but keeps turning on every change of direction of ``u``, which near
convergence is dominated by measurement noise.

Wheel-speed error feedback (``dither``, on by default)
-----------------------------------------------------
A wheel grid turns small requests into stops, and the velocities of a nearly converged flock are
small (a lattice error of 1.4 cm asks for 0.3 x 1.4 = 4.2 mm/s, half a Khepera wheel step), so
without feedback the flock freezes with centimetre errors and a pair whose null-space rendez-vous
pull is a few mm/s stalls. With ``dither`` the plant carries each wheel's rounding error into the
next tick, so the wheels deliver the requested speed on average.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np

from control.errors import ConfigError


class WheelPlant(Protocol):
    """What a :class:`Unicycle` needs of the robot it drives (``robots.KheperaModel`` is one).

    Wheel speeds are ``(N, 2)`` (left, right) in the plant's own units; the unicycle only passes
    them from :meth:`wheel_commands` to :meth:`body_velocity`.
    """

    def wheel_commands(
        self, v: np.ndarray, omega: np.ndarray, carry: np.ndarray | None = None, *, feedback: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Saturated wheel speeds for ``(v, omega)`` (m/s, rad/s) with a carried rounding error
        ``(N, 2)`` (m/s; ``None``: zeros); returns the wheel speeds and the error to carry on."""
        ...

    def body_velocity(self, wheels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(v, omega)`` (m/s, rad/s) that wheel speeds deliver."""
        ...

    def arc_step(
        self, xy: np.ndarray, theta: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Poses ``(N, 2)`` m, ``(N,)`` rad after ``dt`` seconds at constant ``(v, omega)``."""
        ...


class HeadingMode(str, Enum):
    """How a unicycle turns the desired velocity into (v, omega)."""

    LOOK_AHEAD = "look-ahead"
    TURN_IN_PLACE = "turn-in-place"


def saturate_norm(u: np.ndarray, max_speed: float) -> np.ndarray:
    """Scale each row of ``u`` (N, l) down to norm at most ``max_speed``, keeping its direction."""
    u = np.asarray(u, dtype=float)
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    scale = np.minimum(1.0, max_speed / np.maximum(norm, max_speed))
    return u * scale


@dataclass(frozen=True)
class SingleIntegrator:
    """A holonomic point robot in 2-D or 3-D: ``p' = sat(u)``.

    Parameters
    ----------
    dim:
        2 or 3.
    max_speed:
        Norm saturation of the velocity, m/s.
    """

    dim: int
    max_speed: float

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise ConfigError(f"SingleIntegrator.dim must be 2 or 3, got {self.dim!r}")
        if not (math.isfinite(self.max_speed) and self.max_speed > 0):
            raise ConfigError(f"SingleIntegrator.max_speed must be positive, got {self.max_speed!r}")

    def command(
        self, u: np.ndarray, headings: np.ndarray, residual: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, None]:
        """Saturated world velocity (N, dim), m/s; ``headings`` and ``residual`` are unused.

        Returns the command, an empty ``(N, 0)`` residual (an integrator is not quantised) and
        ``None`` for the wheel speeds (it has no wheels).
        """
        return saturate_norm(u, self.max_speed), np.empty((len(u), 0)), None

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
    """A differential-drive robot in the plane: a heading controller over an injected plant.

    Parameters
    ----------
    plant:
        The robot's wheels: saturation, wheel-speed grid and motion (``robots.KheperaModel``).
    mode:
        :class:`HeadingMode`; see the module docstring for the choice.
    look_ahead:
        Distance of the controlled point ahead of the axle, metres (``look-ahead`` mode).
    heading_gain:
        Proportional heading gain, 1/s (``turn-in-place`` mode).
    reverse:
        ``turn-in-place`` may drive backwards when ``-u`` is closer to the heading than ``u``.
    dither:
        Carry each wheel's rounding error into the next tick (error feedback, as a sigma-delta
        converter does), so that over a few ticks the wheels deliver the requested speed on
        average even when it is below one wheel step; see the module docstring.
    """

    plant: WheelPlant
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
        # With reverse, aim the back at u when u lies behind: the error stays within +-pi/2.
        flip = np.where(forward < 0.0, -1.0, 1.0) if self.reverse else 1.0
        error = np.arctan2(flip * lateral, flip * forward)
        moving = np.hypot(forward, lateral) > 1e-9
        return forward, np.where(moving, self.heading_gain * error, 0.0)

    def drive(
        self, v: np.ndarray, omega: np.ndarray, residual: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The plant's wheel speeds for requested ``(v, omega)`` (N,) each, m/s and rad/s.

        Returns the wheel speeds (plant units), the command ``(N, 2)`` of (v, omega) they
        deliver, and the rounding error ``(N, 2)`` to carry into the next tick (zeros without
        ``dither``).
        """
        wheels, carry = self.plant.wheel_commands(v, omega, residual, feedback=self.dither)
        qv, qw = self.plant.body_velocity(wheels)
        return wheels, np.stack([qv, qw], axis=1), carry

    def command(
        self, u: np.ndarray, headings: np.ndarray, residual: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Heading control, saturation and quantisation of one tick.

        Parameters
        ----------
        u:
            ``(N, 2)`` desired world velocity, m/s.
        headings:
            ``(N,)`` measured headings, radians.
        residual:
            ``(N, 2)`` left and right wheel-speed rounding error carried from the previous
            tick, m/s (``None``: zeros). Used only with ``dither``.

        Returns
        -------
        command:
            ``(N, 2)`` of (v, omega) in m/s and rad/s, on the plant's wheel grid and limits.
        residual:
            ``(N, 2)`` the error to carry into the next tick.
        wheels:
            ``(N, 2)`` the left and right wheel speeds that deliver ``command``, in the plant's
            units (Khepera speed units for the Khepera model): what the lab sends.
        """
        wheels, command, carry = self.drive(*self.heading_control(u, headings), residual)
        return command, carry, wheels

    def integrate(
        self, positions: np.ndarray, headings: np.ndarray, command: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The plant's exact motion over ``dt`` seconds at constant (v, omega)."""
        return self.plant.arc_step(positions, headings, command[:, 0], command[:, 1], dt)

    def world_velocity(self, command: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """World velocity (N, 2), m/s, of the axle centre at the start of a tick."""
        return command[:, :1] * np.stack([np.cos(headings), np.sin(headings)], axis=1)


Vehicle = SingleIntegrator | Unicycle
