"""Speed of ``flocklab sweep`` on local Dask clusters, against a plain loop in one process.

Run: ``.venv/bin/python bench/sweep.py [--runs 200] [--steps 600] [--workers 1,2] [--repeat 1]``

The sweep is paper-30 (30 unicycles) for ``--steps`` ticks of 100 ms (60 s by default) over
``--runs`` seeds. The baseline is a loop over the same runs in one process
(:func:`flocklab.sweep_run.run_one`, rows built as the sweep builds them, no file written): a
fresh process each pass, started as a worker is (spawned, flocklab imported before the clock
starts), for the same reason that each sweep gets a fresh cluster: the same runs in two fresh
processes took up to 5 % more or less time from one process to the other here, so a loop that
always ran in one same process would measure that process's luck against the workers'. Then,
for each worker count, a local cluster is started and its workers import flocklab (the "start"
column, paid once per sweep, not in the wall time), and :func:`flocklab.sweep_run.run_sweep` runs
every run into a fresh results folder (the "wall" column: from the call to its return, so the
results folder's set-up, the submission, the runs in batches, the part files and the final merge;
not the cluster's start or close).

The first table gives the wall time of each, the worker time per run spent outside the
simulation, the speed-up against one worker, the overhead against the loop (the sweep's wall time
against the loop's) and whether the rows (all but the measured wall time) equal the loop's. The
second splits each sweep's wall time into its phases, read from the progress calls: up to the first
call (results folder, submission), the runs (up to the last part file), the merge, and the
cluster's close after it; and the CPU time per run of the workers (their whole processes) and of
this process (scheduler, nannies, client, part files) against the loop's.

``--repeat K`` runs the loop and the sweeps in turn K times (on a busy machine the times drift),
every other pass in the reverse order, and prints medians, the ratios taken within each pass. The
processor migrations per second of the processes that ran the simulations (``moves/s``, from
``/proc/PID/task/*/sched``) come last: a thread moved to another processor runs on cold caches.

numpy runs single-threaded here and in the workers (distributed sets the thread variables of its
worker processes too).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# bench/ holds scripts named like the packages they measure (control.py, robots.py...): drop it
# from the import path so that ``import control`` finds the package.
_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

# Single-threaded numpy in this process, as in the workers, before numpy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import multiprocessing  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import pyarrow as pa  # noqa: E402

from flocklab.sweep_file import Sweep, from_mapping  # noqa: E402
from flocklab.sweep_results import MEASURED, read_results, row, schema, write_part  # noqa: E402
from flocklab.sweep_run import dask_client, run_one, run_sweep  # noqa: E402


@dataclass
class Measure:
    """One timed pass: the loop (``start_s`` None) or a sweep on ``workers`` workers; seconds."""

    start_s: float | None
    wall_s: float
    equal: bool
    workers: int
    in_sim_s: float
    cpu_s: float
    submit_s: float = 0.0
    runs_s: float = 0.0
    merge_s: float = 0.0
    close_s: float = 0.0
    client_cpu_s: float = 0.0
    migrations: int = 0


def migrations() -> int:
    """Processor migrations so far of every thread of the calling process."""
    total = 0
    for task in Path("/proc/self/task").iterdir():
        try:
            text = (task / "sched").read_text()
        except OSError:
            continue  # a thread that ended
        for line in text.splitlines():
            if line.startswith("se.nr_migrations"):
                total += int(line.split(":")[1])
    return total


def _loop(mapping: dict[str, object]) -> tuple[list[dict[str, object]], float, float, int]:
    """In the loop's own process: every run in turn; the rows, wall and CPU seconds, migrations."""
    sweep = from_mapping(mapping)
    m0 = migrations()
    t0, c0 = time.perf_counter(), time.process_time()
    rows = [row(r.key, r.seed, r.params, run_one(r.scenario), None) for r in sweep.runs]
    return rows, time.perf_counter() - t0, time.process_time() - c0, migrations() - m0


def loop_pass(sweep: Sweep, mapping: dict[str, object], folder: Path) -> tuple[Measure, pa.Table]:
    """The runs in a plain loop in a fresh process; the measure and the rows but wall time."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        rows, wall_s, cpu_s, moved = pool.submit(_loop, mapping).result()
    folder.mkdir()
    write_part(folder, pa.Table.from_pylist(rows, schema=schema(sweep.kinds)))
    computed = read_results(folder).drop_columns(list(MEASURED))
    return Measure(None, wall_s, True, 1, sum(r["wall_time"] for r in rows), cpu_s, migrations=moved), computed


def sweep_pass(sweep: Sweep, folder: Path, workers: int) -> Measure:
    """The runs as a sweep on a fresh local cluster of ``workers`` workers (``equal`` is set by
    the caller, against the loop's rows)."""
    t0 = time.perf_counter()
    with dask_client(workers=workers) as client:
        client.run(__import__, "flocklab.sweep_run")
        start_s = time.perf_counter() - t0
        calls: list[float] = []
        w0, c0 = sum(client.run(time.process_time).values()), time.process_time()
        m0 = sum(client.run(migrations).values())
        t0 = time.perf_counter()
        run_sweep(sweep, folder, client, progress=lambda _: calls.append(time.perf_counter()))
        end = time.perf_counter()
        cpu_s = sum(client.run(time.process_time).values()) - w0
        moved = sum(client.run(migrations).values()) - m0
        client_cpu_s = time.process_time() - c0
    close_s = time.perf_counter() - end
    table = read_results(folder)
    return Measure(start_s, end - t0, False, workers,
                   sum(table.column("wall_time").to_pylist()), cpu_s, calls[0] - t0, calls[-1] - calls[0],
                   end - calls[-1], close_s, client_cpu_s, moved)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200, help="number of runs (seeds of paper-30)")
    parser.add_argument("--steps", type=int, default=600, help="ticks of 100 ms per run")
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    parser.add_argument("--repeat", type=int, default=1,
                        help="passes of the loop and the sweeps in turn; the tables give medians")
    args = parser.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    mapping: dict[str, object] = {"name": "bench", "scenario": "paper-30", "seeds": args.runs,
                                  "set": {"steps": args.steps}}
    sweep = from_mapping(mapping)
    print(f"{args.runs} runs of paper-30 ({sweep.runs[0].scenario.vehicle}s, {args.steps} ticks = "
          f"{args.steps * sweep.runs[0].scenario.dt:g} s each); {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    names = ["loop in one process"] + [f"dask, {n} worker{'s' if n > 1 else ''}" for n in counts]
    passes: list[list[Measure]] = []
    with tempfile.TemporaryDirectory(prefix="flocklab-bench-sweep-") as tmp:
        for k in range(args.repeat):
            root = Path(tmp) / str(k)
            root.mkdir()
            if k % 2 == 0:
                loop, reference = loop_pass(sweep, mapping, root / "loop")
                sweeps = {n: sweep_pass(sweep, root / f"w{n}", n) for n in counts}
            else:
                sweeps = {n: sweep_pass(sweep, root / f"w{n}", n) for n in counts[::-1]}
                loop, reference = loop_pass(sweep, mapping, root / "loop")
            for n, m in sweeps.items():
                m.equal = read_results(root / f"w{n}").drop_columns(list(MEASURED)).equals(reference)
            passes.append([loop] + [sweeps[n] for n in counts])
            if args.repeat > 1:
                print(f"pass {k + 1}: " + ", ".join(f"{name} {m.wall_s:.1f} s" for name, m in zip(names, passes[-1])),
                      flush=True)

    def median(f: Callable[[list[Measure]], float]) -> float:
        return statistics.median(f(one) for one in passes)

    one = names.index("dask, 1 worker") if "dask, 1 worker" in names else None
    print(f"\n{'':22}{'start (s)':>10}{'wall (s)':>10}{'ms/run':>9}{'outside':>9}{'speed-up':>10}{'overhead':>10}"
          "  rows equal")
    for i, name in enumerate(names):
        m = passes[0][i]
        wall_s = median(lambda p: p[i].wall_s)
        outside = f"{1000 * median(lambda p: p[i].workers * p[i].wall_s - p[i].in_sim_s) / args.runs:.0f}"
        speed = f"{median(lambda p: p[one].wall_s / p[i].wall_s):.2f}x" if one is not None and i else "-"
        overhead = f"{100 * median(lambda p: p[i].wall_s / p[0].wall_s - 1):+.1f}%" if i else "-"
        start = f"{median(lambda p: p[i].start_s):.1f}" if i else "-"
        equal = all(p[i].equal for p in passes)
        print(f"{name:22}{start:>10}{wall_s:>10.1f}{1000 * wall_s / args.runs:>9.0f}{outside:>9}{speed:>10}{overhead:>10}"
              f"  {'yes' if equal else 'NO'}")
    print("\nms/run: wall time per run; outside: worker time per run (workers x wall) not spent inside the "
          "simulation (the rows' wall_time): scheduling, transfers, part files, idle workers at the end; "
          "speed-up: against 1 worker; overhead: the sweep's wall time against the loop's "
          "(targets: >= 1.8x on 2 cores, < 5 % on 1 worker)"
          + ("; medians over the passes (ratios taken within each pass)" if args.repeat > 1 else ""))
    print(f"\n{'':22}{'submit (s)':>11}{'runs (s)':>10}{'merge (s)':>10}{'close (s)':>10}"
          f"{'worker cpu':>12}{'client cpu':>12}{'moves/s':>9}")
    for i, name in enumerate(names):
        cpu = f"{1000 * median(lambda p: p[i].cpu_s) / args.runs:.0f} ms"
        moves = f"{median(lambda p: p[i].migrations / p[i].wall_s):.1f}"
        if not i:
            print(f"{name:22}{'-':>11}{median(lambda p: p[0].wall_s):>10.1f}{'-':>10}{'-':>10}{cpu:>12}{'-':>12}"
                  f"{moves:>9}")
            continue
        client = f"{1000 * median(lambda p: p[i].client_cpu_s) / args.runs:.1f} ms"
        print(f"{name:22}{median(lambda p: p[i].submit_s):>11.2f}{median(lambda p: p[i].runs_s):>10.1f}"
              f"{median(lambda p: p[i].merge_s):>10.2f}{median(lambda p: p[i].close_s):>10.1f}{cpu:>12}{client:>12}"
              f"{moves:>9}")
    print("\nsubmit: folder set-up and submission, to the first progress call; runs: to the last part file; "
          "merge: the parts into one (these three are the wall time); close: the cluster's shutdown (not in "
          "it); worker cpu: CPU time per run of the worker processes (the loop's: its process); client cpu: "
          "of this process during the sweep (scheduler, nannies, client, part files); moves/s: processor "
          "migrations per second of wall time of every thread of the worker processes (the loop's process)")
    return 0 if all(m.equal for one_pass in passes for m in one_pass) else 1


if __name__ == "__main__":
    # Workers are spawned processes that import this file as their main module: the guard keeps
    # them from running the benchmark.
    sys.exit(main())
