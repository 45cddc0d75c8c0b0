"""Speed and memory of the NSB fleet controller, against a per-robot Python loop of the same law;
then the whole simulator tick, the random start and ``flocklab --help``.

Run: ``.venv/bin/python bench/control.py [--sizes 7,30,1000,10000,100000] [--baseline-max 10000]
[--sim-sizes 10000,100000]``

For each fleet size (2-D) the robots start near a triangular quasi-lattice of spacing ``d`` (noise
of 3 cm, shuffled order) around a rendez-vous point, so neighbour counts are realistic, and the
fleet is advanced by ``u dt`` between ticks. It prints the median wall time per tick of
:class:`control.fleet.NSBFleetController` and, as the baseline measured in the same run, of
:class:`control.controller.ReferenceFleetController` (sense each robot's local view and call the
per-robot law in a Python loop), up to ``--baseline-max`` agents ("-" beyond: nothing is
extrapolated). ``ms/1000`` shows whether the cost is linear in N. Then it prints the peak memory
of one tick at the largest size (tracemalloc) and the traced memory after tick 1 and tick 50.

The simulator part runs ``flocklab sim paper-7 --agents N --dim 2 --vehicle V`` tick by tick
(integrators and unicycles) and prints the median ms per tick of :func:`control.simulator.run`
(``tick``) and of its parts, timed in the same loop as the simulator's: the controller (with and
without task velocities: the run summary needs none), the vehicle (command and integration), and
the metrics (reusing the controller's r-graph). The baselines, measured in the same process: the
metrics before the grid (fresh KD-trees, kept as the reference of ``tests/test_metrics.py``) and
the random start before the batch decision (a loop over candidates, the reference of
``tests/test_placement.py``), which must give the same start. Last, the wall time of
``python -m flocklab --help`` in a fresh interpreter, against importing every command module first
(what ``--help`` did before the command registry).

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
import dataclasses  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

from control import metrics  # noqa: E402
from control.controller import ReferenceFleetController  # noqa: E402
from control.fleet import NSBFleetController  # noqa: E402
from control.interface import Obstacles, Rendezvous  # noqa: E402
from control.neighbours import nearest_within  # noqa: E402
from control.noise import Sensor  # noqa: E402
from control.params import NSBParams  # noqa: E402
from control.simulator import run as sim_run  # noqa: E402
from flocklab import scenario as scen  # noqa: E402

sys.path.insert(0, str(_here.parent / "tests"))  # the previous implementations, kept as references
from test_metrics import kd_tree_measure  # noqa: E402
from test_placement import loop_start  # noqa: E402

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


def _median_ms(seconds: list[float]) -> float:
    return statistics.median(seconds) * 1e3


def sim_tick(sc: scen.Scenario, ticks: int, baseline_ticks: int) -> dict[str, float]:
    """Median ms per tick of the simulator and of its parts, at the scenario's start.

    The parts are timed in a copy of :func:`control.simulator.run`'s tick (sensor, controller,
    vehicle command, metrics, integration) on the same states; ``old metrics`` on the first
    ``baseline_ticks`` of them.
    """
    rng = np.random.default_rng(sc.seed)
    start, headings = sc.start(rng)
    mission = sc.make_mission()
    point = None if mission.rendezvous is None else mission.rendezvous.at(0.0)[0]
    obstacles = mission.obstacles
    out: dict[str, list[float]] = {k: [] for k in ("tick", "ctl", "ctl+tv", "vehicle", "metrics", "old metrics")}
    # The simulator itself, end to end, one tick of it before each tick of the parts (so both see
    # the same load on a shared machine); its first tick warms the caches up.
    gen = sim_run(sc.make_controller(task_velocities=False), sc.make_vehicle(), start, headings, mission,
                  ticks + 1, rng=np.random.default_rng(sc.seed + 1))
    next(gen)
    # The parts, in the simulator's order.
    lean, full = sc.make_controller(task_velocities=False), sc.make_controller()
    vehicle, sensor = sc.make_vehicle(), Sensor(mission.noise, np.random.default_rng(sc.seed + 1))
    p, h, previous, residual = start, headings, None, None
    for k in range(ticks):
        t0 = time.perf_counter()
        next(gen)
        out["tick"].append(time.perf_counter() - t0)
        t = k * mission.dt
        measured, measured_h = sensor.measure(p, h)
        vel = np.zeros_like(p) if previous is None else (measured - previous) / mission.dt
        previous = measured
        t0 = time.perf_counter()
        ctl = lean.step(measured, vel, t, mission.rendezvous, obstacles)
        t1 = time.perf_counter()
        full.step(measured, vel, t, mission.rendezvous, obstacles)
        t2 = time.perf_counter()
        command, residual, _ = vehicle.command(ctl.velocity, measured_h, residual)
        t3 = time.perf_counter()
        m = metrics.measure(p, mission.d, mission.r, point, pairs=ctl.pairs)
        t4 = time.perf_counter()
        p_tick = p
        p, h = vehicle.integrate(p, h, command, mission.dt)
        t5 = time.perf_counter()
        out["ctl"].append(t1 - t0)
        out["ctl+tv"].append(t2 - t1)
        out["vehicle"].append(t3 - t2 + t5 - t4)
        out["metrics"].append(t4 - t3)
        if k < baseline_ticks:
            t6 = time.perf_counter()
            old = kd_tree_measure(p_tick, mission.d, mission.r)
            out["old metrics"].append(time.perf_counter() - t6)
            if dataclasses.replace(m, centroid_to_rendezvous=None) != old:
                raise AssertionError(f"tick {k}: the grid metrics {m} differ from the KD-tree ones {old}")
    return {k: _median_ms(v) for k, v in out.items()}


def start_time(sc: scen.Scenario, baseline: bool) -> tuple[float, float | None]:
    """Seconds of the scenario's random start, and of the loop over candidates (``None``
    without ``baseline``); both must give the same start."""
    t0 = time.perf_counter()
    new = sc.start(np.random.default_rng(sc.seed))[0]
    new_s = time.perf_counter() - t0
    if not baseline:
        return new_s, None
    t0 = time.perf_counter()
    old = loop_start(sc.agents, sc.dim, sc.start_side, sc.min_spacing, np.random.default_rng(sc.seed),
                     sc.start_reach) + np.array(sc.start_centre)
    old_s = time.perf_counter() - t0
    if not np.array_equal(new, old):
        raise AssertionError(f"{sc.agents} agents: the batch start differs from the loop's")
    return new_s, old_s


def help_time(runs: int) -> tuple[float, float]:
    """Median wall seconds of ``python -m flocklab --help`` in a fresh interpreter, and of the same
    after importing every command module (the old start-up)."""
    every = ("import runpy, sys; from flocklab import commands\n"
             "for name in commands.COMMANDS: __import__('flocklab.commands.' + name)\n"
             "sys.argv = ['flocklab', '--help']; runpy.run_module('flocklab', run_name='__main__')")
    out = []
    for argv in ([sys.executable, "-m", "flocklab", "--help"], [sys.executable, "-c", every]):
        times = []
        for _ in range(runs):
            t0 = time.perf_counter()
            subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
            times.append(time.perf_counter() - t0)
        out.append(statistics.median(times))
    return out[0], out[1]


def simulator_tables(sizes: list[int], baseline_max: int) -> None:
    print("\nsimulator tick, `flocklab sim paper-7 --agents N --dim 2 --vehicle V` from its random start")
    print("median ms per tick: tick = control.simulator.run end to end; ctl = controller without task "
          "velocities (ctl+tv: with them); veh = vehicle command + integration; met = metrics on the "
          "controller's r-graph; old met = fresh KD-trees, same values\n")
    header = (f"{'agents':>7} {'vehicle':>10} | {'tick':>7} {'ms/1000':>7} | {'ctl':>6} {'ctl+tv':>6} "
              f"{'veh':>5} {'met':>5} | {'old met':>7} {'old/met':>7} | {'start s':>7} {'old s':>6} "
              f"{'old/new':>7}")
    print(header)
    print("-" * len(header))
    base = scen.load("paper-7")
    for n in sizes:
        for vehicle in scen.VEHICLES:
            sc = scen.with_overrides(base, agents=n, dim=2, vehicle=vehicle)
            ticks = 30 if n <= 10_000 else 12
            part = sim_tick(sc, ticks, baseline_ticks=3 if n > 10_000 else 10)
            new_s, old_s = start_time(sc, baseline=n <= baseline_max and vehicle == scen.VEHICLES[0])
            old = "-" if old_s is None else f"{old_s:>6.2f} {old_s / new_s:>6.1f}x"
            print(f"{n:>7} {vehicle:>10} | {part['tick']:>7.1f} {part['tick'] / n * 1000:>7.2f} | "
                  f"{part['ctl']:>6.1f} {part['ctl+tv']:>6.1f} {part['vehicle']:>5.1f} {part['metrics']:>5.1f} | "
                  f"{part['old metrics']:>7.1f} {part['old metrics'] / part['metrics']:>6.1f}x | "
                  f"{new_s:>7.2f} {old:>14}", flush=True)
    new_help, old_help = help_time(7)
    print(f"\npython -m flocklab --help: {new_help * 1e3:.0f} ms (median of 7 fresh interpreters); "
          f"after importing every command module {old_help * 1e3:.0f} ms ({old_help / new_help:.1f}x)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="7,30,1000,10000,100000",
                        help="comma-separated fleet sizes (agents)")
    parser.add_argument("--baseline-max", type=int, default=10_000,
                        help="largest size at which the per-robot loop baseline is run")
    parser.add_argument("--seed", type=int, default=1, help="seed of the start configurations")
    parser.add_argument("--sim-sizes", default="10000,100000",
                        help="comma-separated fleet sizes of the simulator tick ('' for none)")
    parser.add_argument("--start-baseline-max", type=int, default=100_000,
                        help="largest size at which the loop over start candidates is run")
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
    simulator_tables([int(s) for s in args.sim_sizes.split(",") if s], args.start_baseline_max)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
