"""``flocklab sweep``: run a scenario over a grid of parameters and seeds on Dask (docs/sweeps.md).

Nothing heavy is imported until the command runs: the sweep file's loader, pyarrow and
distributed come in with :func:`run`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from flocklab.cli import CliError, write_stdout
from flocklab.commands import add_command


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` sub-command."""
    parser = add_command(
        subparsers,
        "sweep",
        description="Run every (parameter set, seed) of a sweep file on Dask (a local cluster by "
        "default, one worker per core), write one Parquet row per run as the tasks finish, and print the success rate and the spread of convergence time and E/d^2 per "
        "parameter value. A task runs a batch of runs (at most 8, a quarter of the runs left per "
        "worker, single runs towards the end); the rows of a batch are written when it finishes, so "
        "an interrupted sweep loses at most the batches in flight. Started again on the same --out, "
        "a sweep runs only what is missing. "
        "See docs/sweeps.md; shipped sweeps live in flocklab/sweeps.",
    )
    parser.add_argument("sweep", metavar="FILE", help="sweep TOML file, or the name of a shipped sweep")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="results folder (default: ./NAME.sweep, NAME the sweep's name)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local cluster (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (its workers need "
                       "this flocklab installed)")
    parser.add_argument("--retry-failed", action="store_true",
                        help="run again the runs whose row in --out holds an error")
    parser.add_argument("--overwrite", action="store_true",
                        help="delete the results already in --out and start again")
    parser.add_argument("--dry-run", action="store_true",
                        help="validate the sweep file, say how many runs it holds and how many --out lacks, run nothing")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--plot", type=Path, metavar="DIR",
                        help="also draw success rate and convergence time against each swept parameter "
                        "(sweep-FIELD.png and .svg in DIR; see docs/figures.md)")
    parser.add_argument("--replace-plots", action="store_true", help="replace figure files already in --plot DIR")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Handler of ``flocklab sweep``."""
    from control.errors import ConfigError
    from flocklab import sweep_file
    from flocklab.sweep_results import ResultsError

    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers {args.workers}: must be >= 1")
    try:
        sweep = sweep_file.load(args.sweep)
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    out = args.out if args.out is not None else Path(f"{sweep.name}.sweep")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            return _run(args, sweep, out)
        except ResultsError as exc:
            raise CliError(f"--out: {exc}") from None
        finally:
            for w in caught:
                print(f"flocklab sweep: warning: {w.message}", file=sys.stderr)


def _run(args: argparse.Namespace, sweep: Any, out: Path) -> int:
    import pyarrow as pa
    import pyarrow.compute as pc

    from flocklab.progress import Progress
    from flocklab.sweep_results import read_results
    from flocklab.sweep_run import ClusterError, Outcome, check_folder, dask_client, pending, run_sweep
    from flocklab.sweep_summary import summarise, table_text

    if not args.overwrite:
        check_folder(sweep, out)
    if args.plot is not None:
        if not sweep.fields:
            raise CliError(f"--plot: sweep {sweep.name} varies only the seed; there is no parameter to plot against")
        from flocklab.figure_files import check_plot_dir
        from flocklab.figures_sweep import figure_names

        check_plot_dir(args.plot, figure_names(sweep.fields), option="--plot", force=args.replace_plots,
                       force_flag="--replace-plots")
    if args.dry_run:
        fresh = not out.is_dir() or args.overwrite
        todo = len(sweep.runs) if fresh else len(pending(sweep, out, retry_failed=args.retry_failed))
        write_stdout(f"sweep {sweep.name}: {len(sweep.runs)} runs ({len(sweep.runs) // len(sweep.seeds)} parameter "
                     f"sets x {len(sweep.seeds)} seeds) over {', '.join(sweep.fields) or 'seeds only'}; "
                     f"{todo} to run into {out}\n")
        return 0
    state = Outcome(total=len(sweep.runs), before=0)
    nothing_to_do = out.is_dir() and not args.overwrite and not pending(sweep, out, retry_failed=args.retry_failed)
    with contextlib.ExitStack() as bar_stack:
        # The bar starts with the first counts, once the cluster is up: its start-up (seconds)
        # would spoil the estimate of the time left.
        bars: list[Progress] = []

        def progress(outcome: Outcome) -> None:
            nonlocal state
            state = outcome
            if not bars:
                bars.append(bar_stack.enter_context(Progress(outcome.to_run, "sweep")))
            bars[0].note = f"{outcome.failed} failed" + (f", {outcome.before} done before" if outcome.before else "")
            bars[0].update_to(outcome.done, outcome.to_run)

        try:
            if not nothing_to_do:  # a cluster takes seconds to start: none for a finished sweep
                with _terminate_as_interrupt(), dask_client(workers=args.workers, scheduler=args.scheduler) as client:
                    run_sweep(sweep, out, client, retry_failed=args.retry_failed, overwrite=args.overwrite,
                              progress=progress)
        except ClusterError as exc:
            raise CliError(f"--scheduler: {exc}", 1) from None
        except KeyboardInterrupt:
            bar_stack.close()
            print(f"flocklab sweep: interrupted: {state.before + state.done} of {state.total} runs are in {out}; "
                  "run the same command again to resume", file=sys.stderr)
            return 130
    table = read_results(out)
    # The folder may hold runs of a larger grid this file no longer names: they are not summed up.
    table = table.filter(pc.is_in(table.column("run"), value_set=pa.array([r.key for r in sweep.runs])))
    entries = summarise(table)
    if args.json:
        data = {"sweep": sweep.name, "out": str(out), "runs": len(sweep.runs), "rows": table.num_rows,
                "ran": state.done, "failed_now": state.failed, "fields": list(sweep.fields), "summary": entries}
        write_stdout(json.dumps(data, allow_nan=False) + "\n")
    else:
        write_stdout(f"sweep {sweep.name}: {table.num_rows} of {len(sweep.runs)} runs in {out} "
                     f"({state.done} run now, {state.failed} of them failed)\n" + table_text(entries) + "\n")
    if args.plot is not None:
        from flocklab.figures_sweep import plot_sweep

        try:
            files = plot_sweep(table, args.plot, force=args.replace_plots)
        except (OSError, ValueError) as exc:
            raise CliError(f"--plot {args.plot}: cannot write the figures ({exc})", 1) from None
        print(f"flocklab sweep: {len(files)} figure files in {args.plot}", file=sys.stderr)
    return 0


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM and SIGHUP (a ``kill``, a closed terminal, a batch system's end of
    job) interrupt as Ctrl-C does: the queued runs are cancelled and the cluster is closed."""
    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, interrupt) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
