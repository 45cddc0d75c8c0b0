"""Speed of ``flocklab sweep`` on local Dask clusters, against a plain loop in one process.

Run: ``.venv/bin/python bench/sweep.py [--runs 200] [--steps 600] [--workers 1,2]``

The sweep is paper-30 (30 unicycles) for ``--steps`` ticks of 100 ms (60 s by default) over
``--runs`` seeds. The baseline is a loop over the same runs in this process
(:func:`flocklab.sweep_run.run_one`, rows built as the sweep builds them). Then, for each worker
count, a local cluster is started and its workers import flocklab (the "start" column, paid once
per sweep), and :func:`flocklab.sweep_run.run_sweep` runs every run into a fresh results folder,
part files and final merge included. It prints the wall time of each, the speed-up against one
worker, the Dask overhead per run against the loop (one worker's time minus the loop's, per run,
as a share of the loop's time per run), and whether the rows (all but the measured wall time)
equal the loop's.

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
import tempfile  # noqa: E402
import time  # noqa: E402

import pyarrow as pa  # noqa: E402

from flocklab.sweep_file import from_mapping  # noqa: E402
from flocklab.sweep_results import MEASURED, read_results, row, schema, write_part  # noqa: E402
from flocklab.sweep_run import dask_client, run_one, run_sweep  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200, help="number of runs (seeds of paper-30)")
    parser.add_argument("--steps", type=int, default=600, help="ticks of 100 ms per run")
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    args = parser.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    sweep = from_mapping({"name": "bench", "scenario": "paper-30", "seeds": args.runs,
                          "set": {"steps": args.steps}})
    print(f"{args.runs} runs of paper-30 ({sweep.runs[0].scenario.vehicle}s, {args.steps} ticks = "
          f"{args.steps * sweep.runs[0].scenario.dt:g} s each); {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    with tempfile.TemporaryDirectory(prefix="flocklab-bench-sweep-") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        rows = [row(r.key, r.seed, r.params, run_one(r.scenario), None) for r in sweep.runs]
        loop_s = time.perf_counter() - t0
        (root / "loop").mkdir()
        write_part(root / "loop", pa.Table.from_pylist(rows, schema=schema(sweep.kinds)))
        reference = read_results(root / "loop").drop_columns(list(MEASURED))
        results = [("loop in one process", None, loop_s, True)]
        for n in counts:
            t0 = time.perf_counter()
            with dask_client(workers=n) as client:
                client.run(__import__, "flocklab.sweep_run")
                start_s = time.perf_counter() - t0
                t0 = time.perf_counter()
                run_sweep(sweep, root / f"w{n}", client)
                wall_s = time.perf_counter() - t0
            equal = read_results(root / f"w{n}").drop_columns(list(MEASURED)).equals(reference)
            results.append((f"dask, {n} worker{'s' if n > 1 else ''}", start_s, wall_s, equal))
    one = next((wall for name, _, wall, _ in results if name == "dask, 1 worker"), None)
    print(f"\n{'':22}{'start (s)':>10}{'wall (s)':>10}{'ms/run':>9}{'speed-up':>10}{'overhead':>10}  rows equal")
    for name, start_s, wall_s, equal in results:
        speed = f"{one / wall_s:.2f}x" if one is not None and start_s is not None else "-"
        overhead = f"{100 * (wall_s - loop_s) / loop_s:+.1f}%" if start_s is not None else "-"
        start = "-" if start_s is None else f"{start_s:.1f}"
        print(f"{name:22}{start:>10}{wall_s:>10.1f}{1000 * wall_s / args.runs:>9.0f}{speed:>10}{overhead:>10}"
              f"  {'yes' if equal else 'NO'}")
    print("\nspeed-up: against 1 worker; overhead: the cluster's time per run against the loop's "
          "(targets: >= 1.8x on 2 cores, < 5 % on 1 worker)")
    return 0 if all(equal for *_, equal in results) else 1


if __name__ == "__main__":
    # Workers are spawned processes that import this file as their main module: the guard keeps
    # them from running the benchmark.
    sys.exit(main())
