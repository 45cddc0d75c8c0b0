"""Encoder pulses: SI wheel travel from the robot's 32-bit position counters and back.

SI inside the program (metres); pulses only at the serial edge, 1 pulse = ``metres_per_pulse`` of
:class:`robots.model.KheperaModel` (1/12 mm). The robot's counters are signed 32-bit and wrap;
:class:`EncoderUnwrapper` undoes that. Wheel speeds and their grid live in :mod:`robots.model`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.model import KheperaModel

__all__ = [
    "EncoderUnwrapper",
    "counts_to_metres",
    "metres_to_counts",
    "wrap_int32",
    "wrap_delta",
]


def counts_to_metres(counts: ArrayLike, model: KheperaModel | None = None) -> NDArray[np.float64]:
    """Encoder counts (pulses) to wheel travel in metres."""
    model = model or KheperaModel()
    return np.asarray(counts, dtype=np.float64) * model.metres_per_pulse


def metres_to_counts(metres: ArrayLike, model: KheperaModel | None = None) -> NDArray[np.int64]:
    """Wheel travel in metres to the nearest whole number of encoder pulses."""
    model = model or KheperaModel()
    travel = np.asarray(metres, dtype=np.float64)
    if not np.all(np.isfinite(travel)):
        raise ValueError(f"metres must be finite, got {metres!r}")
    return np.rint(travel / model.metres_per_pulse).astype(np.int64)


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
