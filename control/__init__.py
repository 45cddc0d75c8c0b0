"""NSB flocking control: tasks, null-space composition, supervisor, controllers, vehicles, metrics.

Imports nothing else of the project. Units are SI (metres, seconds, radians), world frame (see
``docs/frames-and-units.md``). The names below are loaded on first use, so ``import control``
stays cheap.

>>> import numpy as np
>>> from control import Mission, NSBFleetController, NSBParams, SingleIntegrator, simulate
>>> start = np.array([[0.0, 0.0], [0.2, 0.0], [0.0, 0.2]])
>>> summary = simulate(NSBFleetController(NSBParams()), SingleIntegrator(2, 0.4), start, None,
...                    Mission(), 50, collision_distance=0.07)
>>> summary.steps, summary.collision_ticks
(50, 0)
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "ConfigError": "control.errors",
    "ControlError": "control.errors",
    "ControlOutput": "control.interface",
    "FleetController": "control.interface",
    "Obstacles": "control.interface",
    "Rendezvous": "control.interface",
    "NSBController": "control.controller",
    "NSBFleetController": "control.fleet",
    "NSBParams": "control.params",
    "OlfatiParams": "control.olfati",
    "OlfatiSaberController": "control.olfati",
    "MeasurementNoise": "control.noise",
    "FlockMetrics": "control.metrics",
    "HeadingMode": "control.vehicles",
    "SingleIntegrator": "control.vehicles",
    "Unicycle": "control.vehicles",
    "WheelPlant": "control.vehicles",
    "Mission": "control.simulator",
    "RunSummary": "control.simulator",
    "SimClock": "control.simulator",
    "Tick": "control.simulator",
    "run": "control.simulator",
    "simulate": "control.simulator",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'control' has no attribute {name!r}")
    return getattr(importlib.import_module(home), name)
