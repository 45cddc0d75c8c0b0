"""Regenerate the sample runs of this folder (deterministic: same seed, same bytes).

Run from the repository root::

    python recordings/samples/regenerate.py

``flock-7.mcap``
    The paper's 7-robot scenario (``paper-7``) with the lab's measurement noise, 3 s (30 ticks of
    0.1 s), and the two synthetic cameras' frames (realistic degradations, JPEG quality 80) every 3
    ticks: a re-control and a re-tracking test in one.
``obstacle-7.mcap``
    ``paper-7`` starting left of an obstacle of radius 4 cm at (0.1, 0), the rendez-vous point
    beyond it at (0.45, 0), 5 s, frames every 10 ticks.

Both record the start time 2026-01-01T00:00:00+00:00 and this script as the command line, so
the files depend only on the code.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from flocklab import scenario as scen
from flocklab.recording import record_simulation

HERE = Path(__file__).resolve().parent
START = "2026-01-01T00:00:00+00:00"
QUALITY = 80


def samples() -> dict[str, tuple[scen.Scenario, int]]:
    """Sample name -> (scenario, frames every N ticks)."""
    base = scen.load("paper-7")
    flock = scen.with_overrides(base, steps=30, noise=True)
    obstacle = dataclasses.replace(
        scen.with_overrides(base, steps=50, rendezvous=(0.45, 0.0), obstacles=(scen.Obstacle((0.1, 0.0), 0.04),)),
        start_centre=(-0.3, 0.0), start_side=0.5,
    )
    return {"flock-7": (flock, 3), "obstacle-7": (obstacle, 10)}


def main(folder: Path = HERE) -> None:
    for name, (sc, every) in samples().items():
        path = folder / f"{name}.mcap"
        summary = record_simulation(sc, path, overwrite=True, frames_every=every, start_time=START,
                                    argv=["recordings/samples/regenerate.py"], jpeg_quality=QUALITY)
        print(f"{path.name}: {summary.steps} ticks, {path.stat().st_size / 1e6:.2f} MB, "
              f"final E/d^2 {summary.final.deviation_energy_normalized:.4f}, "
              f"min distance {summary.min_distance * 100:.1f} cm")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
