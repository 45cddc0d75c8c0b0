"""Export time and size of a 10-minute 7-robot simulated run without frames (rerun .rrd and Parquet).

Run: ``python bench/export.py [--steps 6000]``. The baseline of the table is one plain read of the
run (``RunLog.ticks()``), which every export does once; the target of the rrd export is 5 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

# bench/ holds scripts named like the packages (control.py): keep this folder off the import path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from flocklab import scenario as scen  # noqa: E402
from flocklab.recording import record_simulation  # noqa: E402
from recordings import RunLog  # noqa: E402
from recordings.parquet_export import export_parquet  # noqa: E402
from recordings.rerun_export import export_rrd  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=6000, help="ticks of the run (default 6000 = 10 min at 0.1 s)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run_path = Path(tmp) / "run.mcap"
        sc = scen.with_overrides(scen.load("paper-7"), steps=args.steps)
        record_simulation(sc, run_path)
        rows = []
        t0 = time.perf_counter()
        n = sum(1 for _ in RunLog.open(run_path).ticks())
        rows.append(("read the run (baseline)", time.perf_counter() - t0, run_path.stat().st_size))
        t0 = time.perf_counter()
        export_rrd(RunLog.open(run_path), Path(tmp) / "run.rrd", frames=False)
        rows.append(("export .rrd", time.perf_counter() - t0, (Path(tmp) / "run.rrd").stat().st_size))
        t0 = time.perf_counter()
        written = export_parquet(RunLog.open(run_path), Path(tmp) / "pq")
        rows.append(("export Parquet", time.perf_counter() - t0, sum(p.stat().st_size for p in written.values())))
    print(f"7 robots, {n} ticks ({n * sc.dt / 60:.1f} min), no frames")
    print(f"{'step':28s} {'seconds':>8s} {'MB':>8s}")
    for name, s, size in rows:
        print(f"{name:28s} {s:8.2f} {size / 1e6:8.2f}")


if __name__ == "__main__":
    main()
