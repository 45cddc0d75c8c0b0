"""Speed and memory of the NSB fleet controller, against a per-robot Python loop of the same law.

Run: ``.venv/bin/python bench/control.py [--sizes 7,30,1000,10000,100000] [--baseline-max 10000]``

For each fleet size (2-D) the robots start near a triangular quasi-lattice of spacing ``d`` (noise
of 3 cm, shuffled order) around a rendez-vous point, so neighbour counts are realistic, and the
fleet is advanced by ``u dt`` between ticks. It prints the median wall time per tick of
:class:`control.fleet.NSBFleetController` and, as the baseline measured in the same run, of
:class:`control.controller.ReferenceFleetController` (sense each robot's local view and call the
per-robot law in a Python loop), up to ``--baseline-max`` agents ("-" beyond: nothing is
extrapolated). ``ms/1000`` shows whether the cost is linear in N. Then it prints the peak memory
of one tick at the largest size (tracemalloc) and the traced memory after tick 1 and tick 50.

numpy runs single-threaded (the thread variables are set before numpy is imported).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# This script is named like the package it measures: drop its own folder from the import path
# so that ``import control`` finds the package (installed editable), not this file.
_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

from control.controller import ReferenceFleetController  # noqa: E402
from control.fleet import NSBFleetController  # noqa: E402
from control.interface import Obstacles, Rendezvous  # noqa: E402
from control.neighbours import nearest_within  # noqa: E402
from control.params import NSBParams  # noqa: E402

DT = 0.1  # s, the paper's control period


def quasi_lattice(n: int, d: float, rng: np.random.Generator) -> np.ndarray:
    """``(n, 2)`` positions near a triangular lattice of spacing ``d`` (m), centred, shuffled."""
    side = int(np.ceil(np.sqrt(n)))
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    p = np.column_stack([ij[:, 0] + 0.5 * (ij[:, 1] % 2), ij[:, 1] * np.sqrt(3) / 2]) * d
    p = p - p.mean(axis=0) + rng.normal(0.0, 0.03, size=p.shape)
    return p[rng.permutation(n)]


def time_ticks(controller, positions: np.ndarray, ticks: int) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds of each tick, after one warm-up tick; the fleet moves by ``u dt``
    between ticks. CPU time (of this process) is less disturbed by other load on the machine."""
    p = positions.copy()
    rendezvous = Rendezvous(np.zeros(2))
    obstacles = Obstacles.none(2)
    zeros = np.zeros_like(p)
    out = controller.step(p, zeros, 0.0, rendezvous, obstacles)
    wall, cpu = [], []
    for k in range(ticks):
        p = p + DT * out.velocity
        start, start_cpu = time.perf_counter(), time.process_time()
        out = controller.step(p, zeros, (k + 1) * DT, rendezvous, obstacles)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return wall, cpu


def memory_profile(controller, positions: np.ndarray, ticks: int) -> tuple[float, float, float]:
    """Peak traced MB during one tick, and traced MB held after tick 1 and after tick ``ticks``."""
    p = positions.copy()
    rendezvous, obstacles, zeros = Rendezvous(np.zeros(2)), Obstacles.none(2), np.zeros_like(p)
    tracemalloc.start()
    peak = first = 0.0
    for k in range(1, ticks + 1):
        tracemalloc.reset_peak()
        out = controller.step(p, zeros, k * DT, rendezvous, obstacles)
        p = p + DT * out.velocity
        peak = max(peak, tracemalloc.get_traced_memory()[1] / 2**20)
        if k == 1:
            first = tracemalloc.get_traced_memory()[0] / 2**20
    last = tracemalloc.get_traced_memory()[0] / 2**20
    tracemalloc.stop()
    return peak, first, last


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="7,30,1000,10000,100000",
                        help="comma-separated fleet sizes (agents)")
    parser.add_argument("--baseline-max", type=int, default=10_000,
                        help="largest size at which the per-robot loop baseline is run")
    parser.add_argument("--seed", type=int, default=1, help="seed of the start configurations")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    params = NSBParams()
    fleet, loop = NSBFleetController(params), ReferenceFleetController(params)
    rng = np.random.default_rng(args.seed)

    print("NSB fleet controller, 2-D, quasi-lattice d = 0.25 m, r = 0.30 m, fixed rendez-vous")
    print("ms per tick: median wall time (cpu ms: median CPU time of this process); "
          "nbrs: mean neighbours within r; numpy single-threaded\n")
    header = (f"{'agents':>8} {'nbrs':>5} {'fleet ms':>9} {'ms/1000':>8} {'cpu ms':>8} "
              f"{'ticks':>5} | "
              f"{'loop ms':>9} {'ms/1000':>8} {'ticks':>5} | {'loop/fleet':>10} {'max|dv|':>8}")
    print(header)
    print("-" * len(header))
    for n in sizes:
        positions = quasi_lattice(n, params.d, rng)
        ticks = 50 if n <= 10_000 else 30
        wall, cpu = time_ticks(fleet, positions, ticks)
        fast, fast_cpu = statistics.median(wall) * 1e3, statistics.median(cpu) * 1e3
        mean_nbrs = float(nearest_within(positions, params.r, 0).counts.mean())
        row = (f"{n:>8} {mean_nbrs:>5.2f} {fast:>9.3f} {fast / n * 1000:>8.3f} {fast_cpu:>8.3f} "
               f"{ticks:>5} | ")
        if n <= args.baseline_max:
            loop_ticks = max(3, min(20, 20_000 // n))
            slow = statistics.median(time_ticks(loop, positions, loop_ticks)[0]) * 1e3
            # Same law: compare both on the start configuration.
            args_ = (positions, np.zeros_like(positions), 0.0, Rendezvous(np.zeros(2)),
                     Obstacles.none(2))
            dv = float(np.abs(fleet.step(*args_).velocity - loop.step(*args_).velocity).max())
            row += (f"{slow:>9.1f} {slow / n * 1000:>8.1f} {loop_ticks:>5} | "
                    f"{slow / fast:>9.0f}x {dv:>8.1e}")
        else:
            row += f"{'-':>9} {'-':>8} {'-':>5} | {'-':>10} {'-':>8}"
        print(row, flush=True)

    n = max(sizes)
    peak, first, last = memory_profile(fleet, quasi_lattice(n, params.d, rng), 50)
    print(f"\nmemory at {n} agents (tracemalloc): peak during a tick {peak:.1f} MB; "
          f"held after tick 1 {first:.2f} MB, after tick 50 {last:.2f} MB")
    print(f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
