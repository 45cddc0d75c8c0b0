"""Khepera II robots: the robot model, serial protocol, driver, fleet and a pseudo-terminal emulator.

Imports nothing else of the project. SI units in and out; Khepera units only at the serial edge
(see ``docs/frames-and-units.md`` and ``docs/khepera-protocol.md``). The names below are loaded on
first use, so ``import robots`` stays cheap.

>>> from robots import KheperaModel
>>> wheels, carry = KheperaModel().wheel_commands([0.40], [0.0])
>>> wheels.tolist()
[[48, 48]]
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "KheperaModel": "robots.model",
    "wrap_angle": "robots.model",
    "EncoderUnwrapper": "robots.units",
    "Khepera": "robots.khepera",
    "KheperaConfig": "robots.khepera",
    "Fleet": "robots.fleet",
    "FleetConfig": "robots.fleet",
    "Ticker": "robots.fleet",
    "Guardian": "robots.guardian",
    "GuardianConfig": "robots.guardian",
    "EmulatedWorld": "robots.world",
    "WorldConfig": "robots.world",
    "EmulatorConfig": "robots.emulator_config",
    "EmulatorFleet": "robots.emulator_fleet",
    "SimulatedFleet": "robots.simulated",
    "KheperaEmulator": "robots.emulator",
    "RobotError": "robots.errors",
    "RobotConfigError": "robots.errors",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'robots' has no attribute {name!r}")
    return getattr(importlib.import_module(home), name)
