"""Measurement model of the simulated tracker: bounded noise and a delay of whole ticks.

The paper's vision system has an error bound of about 0.5 cm and 1 deg and delivers poses every
100 ms. We draw the position error uniformly in the disk (ball in 3-D) of radius
``position_bound`` and the heading error uniformly in ``[-heading_bound, heading_bound]``: an error
that respects the stated upper bound everywhere. A delay of ``k`` ticks hands the controller the
measurement taken ``k`` ticks earlier (the first one until ``k`` have been taken).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from control.errors import ConfigError


@dataclass(frozen=True)
class MeasurementNoise:
    """Noise and delay of the simulated measurements.

    Parameters
    ----------
    position_bound:
        Largest position error, metres (0.005 in the paper's lab; 0 for none).
    heading_bound:
        Largest heading error, radians (1 deg in the paper's lab; 0 for none).
    delay_ticks:
        Number of control periods between a measurement and its use.
    """

    position_bound: float = 0.0
    heading_bound: float = 0.0
    delay_ticks: int = 0

    def __post_init__(self) -> None:
        for name in ("position_bound", "heading_bound"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"MeasurementNoise.{name} must be >= 0, got {value!r}")
        if not (isinstance(self.delay_ticks, int) and self.delay_ticks >= 0):
            raise ConfigError(f"MeasurementNoise.delay_ticks must be an integer >= 0, got {self.delay_ticks!r}")

    @classmethod
    def lab(cls, delay_ticks: int = 0) -> MeasurementNoise:
        """The paper's error bounds: 0.5 cm and 1 deg."""
        return cls(position_bound=0.005, heading_bound=math.radians(1.0), delay_ticks=delay_ticks)


def ball_samples(n: int, dim: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    """``(n, dim)`` points uniform in the ball of ``radius`` about the origin."""
    direction = rng.normal(size=(n, dim))
    norm = np.linalg.norm(direction, axis=1, keepdims=True)
    direction = direction / np.where(norm > 0, norm, 1.0)
    return direction * radius * rng.random((n, 1)) ** (1.0 / dim)


class Sensor:
    """Turns the true fleet state into what the controllers see.

    Parameters
    ----------
    noise:
        Error bounds and delay.
    rng:
        Seed or generator (``np.random.default_rng(rng)``); the draws depend only on it.
    """

    def __init__(self, noise: MeasurementNoise, rng: np.random.Generator | int | None = None) -> None:
        self.noise = noise
        self.rng = np.random.default_rng(rng)
        self._queue: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=noise.delay_ticks + 1)

    def measure(self, positions: np.ndarray, headings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured positions (N, l), m, and headings (N,), rad, for the current tick."""
        n, dim = positions.shape
        p = positions.copy()
        h = headings.copy()
        if self.noise.position_bound > 0:
            p += ball_samples(n, dim, self.noise.position_bound, self.rng)
        if self.noise.heading_bound > 0:
            h += self.rng.uniform(-self.noise.heading_bound, self.noise.heading_bound, size=n)
        self._queue.append((p, h))
        return self._queue[0]
