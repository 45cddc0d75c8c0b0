"""Olfati-Saber's flocking, Algorithm 2 (and the beta-agents of Algorithm 3 for obstacles).

R. Olfati-Saber, "Flocking for multi-agent dynamic systems: algorithms and theory", IEEE TAC 51(3),
2006. For agent ``i`` with position ``q_i`` and velocity ``p_i``::

    u_i = sum_{j in N_i} phi_alpha(|q_j - q_i|_sigma) n_ij            (gradient)
        + sum_{j in N_i} a_ij(q) (p_j - p_i)                            (velocity consensus)
        - c1 (q_i - q_r) - c2 (p_i - p_r)                               (navigational feedback)
        + c1_beta sum_k phi_beta(|qhat_k - q_i|_sigma) nhat_ik + c2_beta sum_k b_ik (phat_k - p_i)

with the sigma-norm ``|z|_sigma = (sqrt(1 + eps |z|^2) - 1) / eps``, ``n_ij = sigma_eps(q_j - q_i) =
(q_j - q_i) / sqrt(1 + eps |q_j - q_i|^2)``, the bump ``rho_h`` and ``a_ij = rho_h(|q_j - q_i|_sigma /
r_alpha)``. ``(q_r, p_r)`` is the gamma agent, here the rendez-vous point; without one the
navigational term is absent (free flocking).

Units. The sigma-norm is not scale invariant, so the paper's constants (eps = 0.1, a = b = 5,
h = 0.2) belong to its length unit, in which d = 7. We evaluate the law in a length unit of
``length_scale`` metres (by default ``d / 7``, the paper's geometry) and convert the acceleration
back to m/s^2; time stays in seconds.

The law is for double integrators. :class:`OlfatiSaberController` integrates the acceleration into a
commanded velocity once per tick, clipped at ``max_speed`` (anti-windup), so it drives the same
velocity-controlled vehicles as NSB. Neighbours' velocities are the measured ones the simulator or
tracker passes to :meth:`OlfatiSaberController.step`; so is each robot's own velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from control.errors import ConfigError
from control.interface import ControlOutput, Obstacles, Rendezvous


@dataclass(frozen=True)
class OlfatiParams:
    """Parameters of Algorithm 2 (SI units, except the unit-free shape constants).

    Parameters
    ----------
    d, r:
        Lattice scale and interaction range, metres (the paper: r = 1.2 d).
    eps:
        Sigma-norm parameter (0.1).
    a, b:
        Shape of the action function phi (5, 5: an even pair potential).
    h_alpha, h_beta:
        Bump-function plateau for agent-agent (0.2) and agent-obstacle (0.9) interaction.
    c1, c2:
        Navigational feedback gains toward the gamma agent (position 1/s^2, velocity 1/s); the
        default ``c2 = 2 sqrt(c1)`` damps it critically.
    c1_beta, c2_beta:
        Obstacle (beta-agent) gradient and damping gains.
    obstacle_range:
        Distance d' (m) from an obstacle's surface kept by the beta-agents; they act within 1.2 d'.
    length_scale:
        Metres per unit of the law's length; ``None`` means ``d / 7``.
    max_speed:
        Clip of the commanded velocity, m/s (anti-windup; the vehicle saturates too).
    period:
        Integration step of the first tick, seconds; later ticks use the time between calls.
    """

    d: float = 0.25
    r: float = 0.30
    eps: float = 0.1
    a: float = 5.0
    b: float = 5.0
    h_alpha: float = 0.2
    h_beta: float = 0.9
    c1: float = 0.3
    c2: float | None = None
    c1_beta: float = 10.0
    c2_beta: float = 2.0
    obstacle_range: float = 0.15
    length_scale: float | None = None
    max_speed: float = 0.40
    period: float = 0.1

    def __post_init__(self) -> None:
        positive = ("d", "r", "eps", "a", "b", "c1", "c1_beta", "obstacle_range", "max_speed", "period")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"OlfatiParams.{name} must be a positive number, got {value!r}")
        for name in ("c2", "length_scale"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigError(f"OlfatiParams.{name} must be positive or None, got {value!r}")
        if self.c2_beta < 0:
            raise ConfigError(f"OlfatiParams.c2_beta must be >= 0, got {self.c2_beta!r}")
        if self.r <= self.d:
            raise ConfigError(f"OlfatiParams.r ({self.r}) must exceed d ({self.d})")
        for name in ("h_alpha", "h_beta"):
            value = getattr(self, name)
            if not 0 <= value < 1:
                raise ConfigError(f"OlfatiParams.{name} must lie in [0, 1), got {value!r}")

    @property
    def scale(self) -> float:
        """Metres per unit of the law's length."""
        return self.d / 7.0 if self.length_scale is None else self.length_scale

    @property
    def damping(self) -> float:
        """The velocity gain c2 (1/s)."""
        return 2.0 * math.sqrt(self.c1) if self.c2 is None else self.c2


def sigma_norm(z: np.ndarray, eps: float) -> np.ndarray:
    """Sigma-norm of each row of ``z`` (..., l); differentiable everywhere, unlike the norm."""
    sq = np.sum(np.asarray(z, dtype=float) ** 2, axis=-1)
    return (np.sqrt(1.0 + eps * sq) - 1.0) / eps


def _sigma_of_length(length: float, eps: float) -> float:
    """Sigma-norm of any vector of the given Euclidean ``length``."""
    return (math.sqrt(1.0 + eps * length**2) - 1.0) / eps


def sigma_grad(z: np.ndarray, eps: float) -> np.ndarray:
    """Gradient ``sigma_eps(z) = z / sqrt(1 + eps |z|^2)`` of the sigma-norm, row by row."""
    z = np.asarray(z, dtype=float)
    return z / np.sqrt(1.0 + eps * np.sum(z**2, axis=-1, keepdims=True))


def bump(z: np.ndarray, h: float) -> np.ndarray:
    """Bump function ``rho_h``: 1 on [0, h), a half cosine down to 0 on [h, 1], 0 elsewhere."""
    z = np.asarray(z, dtype=float)
    ramp = 0.5 * (1.0 + np.cos(np.pi * (np.clip(z, h, 1.0) - h) / (1.0 - h)))
    return np.where((z >= 0) & (z < h), 1.0, np.where((z >= h) & (z <= 1.0), ramp, 0.0))


def sigma_1(z: np.ndarray) -> np.ndarray:
    """``z / sqrt(1 + z^2)``."""
    z = np.asarray(z, dtype=float)
    return z / np.sqrt(1.0 + z**2)


def phi(z: np.ndarray, a: float, b: float) -> np.ndarray:
    """Uneven sigmoid ``((a + b) sigma_1(z + c) + (a - b)) / 2`` with ``c = |a - b| / sqrt(4ab)``."""
    c = abs(a - b) / math.sqrt(4.0 * a * b)
    return 0.5 * ((a + b) * sigma_1(np.asarray(z, dtype=float) + c) + (a - b))


def phi_alpha(z: np.ndarray, r_alpha: float, d_alpha: float, h: float, a: float, b: float) -> np.ndarray:
    """Action function ``rho_h(z / r_alpha) phi(z - d_alpha)`` of sigma-norm distances ``z``."""
    z = np.asarray(z, dtype=float)
    return bump(z / r_alpha, h) * phi(z - d_alpha, a, b)


def phi_beta(z: np.ndarray, d_beta: float, h: float) -> np.ndarray:
    """Repulsive action ``rho_h(z / d_beta) (sigma_1(z - d_beta) - 1)`` toward obstacles."""
    z = np.asarray(z, dtype=float)
    return bump(z / d_beta, h) * (sigma_1(z - d_beta) - 1.0)


def olfati_acceleration(
    q: np.ndarray,
    p: np.ndarray,
    params: OlfatiParams,
    gamma: tuple[np.ndarray, np.ndarray] | None,
    obstacles: Obstacles,
) -> np.ndarray:
    """Acceleration (N, l), m/s^2, of Algorithm 2 (+ beta-agents) for all agents at once.

    Parameters
    ----------
    q, p:
        ``(N, l)`` positions (m) and velocities (m/s), world frame.
    gamma:
        Position (m) and velocity (m/s) of the gamma agent, or ``None`` (no navigational term).
    obstacles:
        Spherical obstacles: centres and radii (the ``clearance`` field), metres.
    """
    s = params.scale
    eps = params.eps
    q = np.asarray(q, dtype=float) / s
    p = np.asarray(p, dtype=float) / s
    n, dim = q.shape
    acc = np.zeros((n, dim))
    r_alpha = _sigma_of_length(params.r / s, eps)
    d_alpha = _sigma_of_length(params.d / s, eps)
    if n >= 2:
        pairs = cKDTree(q).query_pairs(params.r / s, output_type="ndarray")
        if len(pairs):
            i = np.concatenate([pairs[:, 0], pairs[:, 1]])
            j = np.concatenate([pairs[:, 1], pairs[:, 0]])
            diff = q[j] - q[i]
            z = sigma_norm(diff, eps)
            gradient = phi_alpha(z, r_alpha, d_alpha, params.h_alpha, params.a, params.b)[:, None]
            gradient = gradient * sigma_grad(diff, eps)
            consensus = bump(z / r_alpha, params.h_alpha)[:, None] * (p[j] - p[i])
            np.add.at(acc, i, gradient + consensus)
    if gamma is not None:
        q_r = np.asarray(gamma[0], dtype=float) / s
        p_r = np.asarray(gamma[1], dtype=float) / s
        acc += -params.c1 * (q - q_r) - params.damping * (p - p_r)
    if len(obstacles.positions):
        acc += _beta_terms(q, p, params, obstacles)
    return acc * s


def _beta_terms(q: np.ndarray, p: np.ndarray, params: OlfatiParams, obstacles: Obstacles) -> np.ndarray:
    """Obstacle terms of Algorithm 3: one beta-agent per (agent, spherical obstacle) in range."""
    s = params.scale
    eps = params.eps
    centres = np.asarray(obstacles.positions, dtype=float) / s
    radii = np.asarray(obstacles.clearance, dtype=float) / s
    d_prime = params.obstacle_range / s
    d_beta = _sigma_of_length(d_prime, eps)
    offset = q[:, None, :] - centres[None, :, :]  # (N, M, l)
    dist = np.linalg.norm(offset, axis=2)
    mu = radii[None, :] / np.maximum(dist, 1e-12)
    a_k = offset / np.maximum(dist, 1e-12)[:, :, None]
    q_hat = mu[:, :, None] * q[:, None, :] + (1.0 - mu[:, :, None]) * centres[None, :, :]
    proj = p[:, None, :] - np.sum(a_k * p[:, None, :], axis=2, keepdims=True) * a_k
    p_hat = mu[:, :, None] * proj
    diff = q_hat - q[:, None, :]
    z = sigma_norm(diff, eps)
    active = (dist - radii[None, :]) < 1.2 * d_prime
    gradient = phi_beta(z, d_beta, params.h_beta)[:, :, None] * sigma_grad(diff, eps)
    damping = bump(z / d_beta, params.h_beta)[:, :, None] * (p_hat - p[:, None, :])
    total = params.c1_beta * gradient + params.c2_beta * damping
    return np.sum(np.where(active[:, :, None], total, 0.0), axis=1)


class OlfatiSaberController:
    """Algorithm 2 as a :class:`~control.interface.FleetController` for velocity-driven vehicles.

    Parameters
    ----------
    params:
        The law's parameters.

    Notes
    -----
    The double integrator's velocity state is the robot's measured velocity, so the command is
    ``v_k = clip(p_k + u_k dt)``: a vehicle that does not realise the previous command (a
    unicycle still turning, a saturated wheel) does not wind the state up. Integrating from the
    previous command instead left 8 of 10 unicycle runs of paper-7 disconnected after 60 s. The
    only state is the time of the last call, for ``dt``; :meth:`reset` forgets it.
    """

    def __init__(self, params: OlfatiParams) -> None:
        self.params = params
        self._t: float | None = None

    def reset(self) -> None:
        """Forget the time of the last tick (start of a new run)."""
        self._t = None

    def step(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        t: float,
        rendezvous: Rendezvous | None,
        obstacles: Obstacles,
    ) -> ControlOutput:
        """Commanded velocity (N, l), m/s, after one tick at time ``t`` (s); no NSB tasks."""
        q = np.asarray(positions, dtype=float)
        p = np.asarray(velocities, dtype=float)
        dt = self.params.period if self._t is None else float(t) - self._t
        self._t = float(t)
        gamma = None if rendezvous is None else rendezvous.at(t)
        acc = olfati_acceleration(q, p, self.params, gamma, obstacles)
        velocity = p + acc * dt
        speed = np.linalg.norm(velocity, axis=1, keepdims=True)
        velocity = velocity * np.minimum(1.0, self.params.max_speed / np.maximum(speed, self.params.max_speed))
        n = len(q)
        return ControlOutput(
            velocity=velocity.copy(),
            tasks=np.empty((n, 0), dtype=np.int8),
            targets=np.empty((n, 0), dtype=np.int32),
        )
