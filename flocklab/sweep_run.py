"""Running a sweep on Dask: a few (parameter set, seed) runs per task, results written as they arrive.

Each run is :func:`run_one`, the code of ``flocklab sim --json`` (the figures of
:func:`flocklab.commands.sim.checked_report`); a run that raises becomes a row with its error.
A task runs a batch of runs (:func:`run_batch`, sizes from :func:`batch_sizes`: up to
:data:`LARGEST_BATCH`, fewer towards the end so that the workers finish together). The client
writes the rows of every batch of finished tasks as a part file of the results folder
(:mod:`flocklab.sweep_results`), so an interrupted sweep loses only the batches in flight, and a
sweep started again on the same folder runs only what the folder lacks.

Dask and distributed are imported here only, when a sweep runs: ``flocklab --help`` stays quick.

>>> from flocklab.sweep_file import from_mapping
>>> from flocklab.sweep_run import run_one
>>> sweep = from_mapping({"scenario": "paper-7", "seeds": 1,
...                       "set": {"steps": 5, "vehicle": {"model": "integrator"}}})
>>> run_one(sweep.runs[0].scenario)["steps"]
5
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import logging
import os
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa

from flocklab import __version__
from flocklab import scenario as scen
from flocklab.sweep_file import Run, Sweep
from flocklab.sweep_results import (
    MANIFEST,
    ResultsError,
    leftovers,
    next_part_number,
    parts,
    read_manifest,
    read_results,
    row,
    schema,
    write_manifest,
    write_part,
)

if TYPE_CHECKING:
    from distributed import Client


def run_one(scenario: scen.Scenario) -> dict[str, Any]:
    """One run of a sweep: what ``flocklab sim --json`` prints for this scenario."""
    from flocklab.commands.sim import checked_report

    return checked_report(scenario, scen.simulate_scenario(scenario))


def run_batch(scenarios: Sequence[scen.Scenario]) -> list[tuple[dict[str, Any] | None, str | None]]:
    """One task of a sweep: :func:`run_one` of each scenario in turn, as ``(figures, None)``, or
    ``(None, "ExceptionType: message")`` for a run that raised (the next runs still run)."""
    out: list[tuple[dict[str, Any] | None, str | None]] = []
    for scenario in scenarios:
        try:
            out.append((run_one(scenario), None))
        except Exception as exc:  # the run's error is its row's, the sweep goes on
            out.append((None, f"{type(exc).__name__}: {exc}"))
    return out


LARGEST_BATCH = 8
"""Most runs in one task."""

BATCHES_PER_WORKER = 4
"""A task holds at most the runs left over this many times the worker threads: batches shrink to
one run towards the end, so that no worker is left with long work while the others idle."""


def batch_sizes(runs: int, workers: int) -> list[int]:
    """The number of runs in each task of a sweep of ``runs`` runs on ``workers`` worker threads,
    in the order they run: ``ceil(left / (BATCHES_PER_WORKER * workers))`` of the runs left, at
    most :data:`LARGEST_BATCH`, at least 1.

    >>> from flocklab.sweep_run import batch_sizes
    >>> batch_sizes(40, 1)
    [8, 8, 6, 5, 4, 3, 2, 1, 1, 1, 1]
    >>> batch_sizes(6, 2)
    [1, 1, 1, 1, 1, 1]
    """
    sizes = []
    left = runs
    while left > 0:
        size = max(1, min(LARGEST_BATCH, -(-left // (BATCHES_PER_WORKER * max(1, workers)))))
        sizes.append(size)
        left -= size
    return sizes


QUIET_WORKERS = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "10s",
    "distributed.worker.memory.monitor-interval": "1s",
}
"""Dask settings of the local cluster's workers (see docs/sweeps.md, Speed)."""

CONNECT_TIMEOUT_S = 10.0
"""How long to wait for an existing scheduler to answer, seconds."""


class ClusterError(Exception):
    """The Dask scheduler cannot be reached."""


@contextlib.contextmanager
def dask_client(*, workers: int | None = None, scheduler: str | None = None) -> Iterator[Client]:
    """A client of the scheduler at ``scheduler``, or of a local cluster of ``workers``
    single-threaded worker processes (one per core by default), closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"cannot connect to the Dask scheduler at {scheduler!r}: {exc}") from None
        with client:
            yield client
        return
    n = workers if workers is not None else os.cpu_count() or 1
    # The workers' own error log would repeat every failed task on the terminal: the sweep
    # records the errors in its rows. A Ctrl-C on the terminal reaches the whole process group:
    # the worker processes start with SIGINT ignored (inherited), so that only this process
    # handles it and closes the cluster, without a traceback from each worker.
    # A worker's diagnostics share the interpreter with the run: the sampling profiler walks the
    # task's stack every 10 ms, the event loop's tick watch wakes every 20 ms, the memory monitor
    # every 100 ms and the system monitor every 500 ms. Together they made a paper-30 run about
    # 20 % slower in a worker than in a plain loop; with these settings it runs the same
    # instructions, within a few per cent of the time (about what two fresh processes differ by).
    with _sigint_ignored(), dask.config.set(QUIET_WORKERS):
        # The scheduler's HTTP server listens on a free port, not 8787 (other clusters may hold it).
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               scheduler_kwargs={"dashboard": False}, silence_logs=logging.CRITICAL)
    with cluster, Client(cluster) as client:
        yield client


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@dataclass
class Outcome:
    """Counts of a sweep: ``total`` runs, ``before`` already in the folder, and of those run now
    ``done`` (failed included) and ``failed``."""

    total: int
    before: int
    done: int = 0
    failed: int = 0

    @property
    def to_run(self) -> int:
        """Runs this session had to run."""
        return self.total - self.before


@contextlib.contextmanager
def results_folder(sweep: Sweep, folder: Path, *, overwrite: bool = False) -> Iterator[Path]:
    """The sweep's results folder, created, checked to belong to the sweep and locked against a
    second writer while the block runs. ``overwrite`` empties a folder of another sweep or run."""
    if folder.exists() and not folder.is_dir():
        raise ResultsError(f"{folder}: is a file, not a results folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ResultsError(f"{folder}: cannot create the results folder ({exc.strerror or exc})") from None
    with open(folder / ".lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ResultsError(f"{folder}: another sweep is writing to this folder") from None
        if overwrite:
            for p in parts(folder):
                p.unlink()
            (folder / MANIFEST).unlink(missing_ok=True)
        manifest = check_folder(sweep, folder)
        for tmp in leftovers(folder):
            tmp.unlink()
        if manifest is None:
            write_manifest(folder, {"name": sweep.name, "file": None if sweep.path is None else str(sweep.path),
                                    "scenario": sweep.scenario, "fingerprint": sweep.fingerprint,
                                    "version": __version__})
        yield folder


def check_folder(sweep: Sweep, folder: Path) -> dict[str, Any] | None:
    """The manifest of a results folder (``None`` for a new or empty one), checked to be the
    sweep's: a folder of another sweep (or of this one before its scenario or ``[set]``
    changed) is a :class:`ResultsError`."""
    if folder.exists() and not folder.is_dir():
        raise ResultsError(f"{folder}: is a file, not a results folder")
    if not folder.is_dir():
        return None
    manifest = read_manifest(folder)
    if manifest is None and parts(folder):
        raise ResultsError(f"{folder}: holds part files but no sweep.json: not a sweep's results folder")
    if manifest is not None and manifest.get("fingerprint") != sweep.fingerprint:
        raise ResultsError(
            f"{folder}: holds the results of another sweep ({manifest.get('name')!r}, or this one before "
            "its scenario or [set] changed): choose another --out, or --overwrite to replace them")
    return manifest


def pending(sweep: Sweep, folder: Path, *, retry_failed: bool = False) -> list[Run]:
    """The sweep's runs the folder has no row of (or only a failed one, with ``retry_failed``)."""
    table = read_results(folder)
    keys = table.column("run").to_pylist()
    if retry_failed:
        errors = table.column("error").to_pylist()
        keys = [k for k, e in zip(keys, errors, strict=True) if e is None]
    done = set(keys)
    return [run for run in sweep.runs if run.key not in done]


def run_sweep(
    sweep: Sweep,
    folder: Path,
    client: Client,
    *,
    retry_failed: bool = False,
    overwrite: bool = False,
    progress: Callable[[Outcome], None] | None = None,
) -> Outcome:
    """Run what the results folder lacks of the sweep on ``client``'s cluster, in tasks of
    :func:`batch_sizes` runs (from the runs to do and the cluster's worker threads when it
    starts), writing the rows of each group of finished tasks as a part file; at the end the
    parts are merged into one.

    ``overwrite`` first deletes the folder's results; ``progress`` is called with the counts after
    each part. On ``KeyboardInterrupt`` the tasks still queued are cancelled and the interrupt
    propagates; what finished is in the folder (the runs of unfinished tasks are not).
    """
    from distributed import as_completed

    with results_folder(sweep, folder, overwrite=overwrite):
        todo = pending(sweep, folder, retry_failed=retry_failed)
        outcome = Outcome(total=len(sweep.runs), before=len(sweep.runs) - len(todo))
        row_schema = schema(sweep.kinds)
        if progress is not None:
            progress(outcome)
        batches = []
        first = 0
        for size in batch_sizes(len(todo), sum(client.nthreads().values())):
            batches.append(todo[first:first + size])
            first += size
        # The batches run in this order (the largest first): the priority says so.
        # A task written to the folder is forgotten (popped from in_flight): the worker then frees
        # its result, and holds only the results not yet fetched, whatever the sweep's size.
        in_flight = {}
        for i, batch in enumerate(batches):
            future = client.submit(run_batch, [run.scenario for run in batch], key=_task_key(sweep, batch),
                                   priority=len(batches) - i)
            in_flight[future.key] = (future, batch)
        done = as_completed([future for future, _ in in_flight.values()])
        number = next_part_number(folder)
        try:
            for finished in done.batches():
                rows = [r for f in finished for r in _rows(in_flight.pop(f.key)[1], f)]
                del finished
                write_part(folder, pa.Table.from_pylist(rows, schema=row_schema), number=number)
                number += 1
                outcome.done += len(rows)
                outcome.failed += sum(r["error"] is not None for r in rows)
                if progress is not None:
                    progress(outcome)
        except BaseException:
            client.cancel([future for future, _ in in_flight.values()])
            raise
        if len(parts(folder)) > 1:
            _merge(folder)
    return outcome


def _task_key(sweep: Sweep, batch: Sequence[Run]) -> str:
    """The Dask key of a task: the same runs give the same key."""
    digest = hashlib.sha256("\n".join(run.key for run in batch).encode()).hexdigest()[:20]
    return f"flocklab-sweep-{sweep.fingerprint}-{digest}"


def _rows(batch: Sequence[Run], future: Any) -> list[dict[str, Any]]:
    """The rows of a finished task's runs; every run of a task that failed as a whole (its worker
    died, the scheduler cancelled it) holds that error."""
    if future.status == "error":
        exc = future.exception()
        results = [(None, f"{type(exc).__name__}: {exc}")] * len(batch)
    elif future.status != "finished":
        results = [(None, f"the task was {future.status} by the scheduler")] * len(batch)
    else:
        results = future.result()
    return [row(run.key, run.seed, run.params, figures, error)
            for run, (figures, error) in zip(batch, results, strict=True)]


def _merge(folder: Path) -> None:
    """Replace the part files by one holding every row (written before the old ones go, so a
    crash in between leaves duplicates the reader resolves, never a loss)."""
    old = parts(folder)
    write_part(folder, read_results(folder))
    for p in old:
        p.unlink()
