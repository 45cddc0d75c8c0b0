"""``flocklab sweep`` on real local Dask clusters: failed tasks, determinism across worker counts,
kill and resume, Ctrl-C.

The clusters are opened by fixtures (closed when the test ends, also when it fails); the command
line runs in subprocesses started by the ``spawn`` fixture, which kills their whole process group
(the cluster's worker processes included) at teardown.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import pyarrow as pa
import pytest

from flocklab import scenario as scen
from flocklab.cli import main
from flocklab.commands.sim import checked_report
from flocklab.sweep_file import Sweep, load
from flocklab.sweep_results import FIGURES, MEASURED, parts, read_results
from flocklab.sweep_run import batch_sizes, dask_client, run_batch, run_one, run_sweep

REPO = Path(__file__).resolve().parent.parent

QUICK = 'scenario = "paper-7"\n[set]\nvehicle.model = "integrator"\n'


@pytest.fixture(scope="module")
def two_workers() -> Iterator:
    """A local cluster of 2 worker processes, shared by the tests of this module."""
    with dask_client(workers=2) as client:
        yield client


def _sweep(tmp_path: Path, text: str) -> tuple[Path, Sweep]:
    path = tmp_path / "sweep.toml"
    path.write_text(text, encoding="utf-8")
    return path, load(str(path))


def _computed(table: pa.Table) -> pa.Table:
    """The table without the measured columns (wall time)."""
    return table.drop_columns(list(MEASURED))


def test_a_failing_task_is_recorded_and_the_others_finish(tmp_path: Path, two_workers) -> None:
    # A start reach just above the minimum spacing leaves a shell too thin to place 7 robots in:
    # the file is valid, the run raises in the random start.
    _, sweep = _sweep(tmp_path, QUICK.replace("[set]", "seeds = 2\n[set]\nsteps = 20")
                      + "[grid]\nstart.reach = [0.0801, 0.27]\n")
    seen = []
    outcome = run_sweep(sweep, tmp_path / "out", two_workers, progress=lambda o: seen.append((o.done, o.failed)))
    assert (outcome.total, outcome.before, outcome.done, outcome.failed) == (4, 0, 4, 2)
    assert seen[0] == (0, 0) and seen[-1] == (4, 2)
    table = read_results(tmp_path / "out")
    rows = table.to_pylist()
    assert [r["param.start.reach"] for r in rows] == [0.0801, 0.0801, 0.27, 0.27]
    for failed in rows[:2]:
        assert failed["error"].startswith("ConfigError: cannot place 7 robots 0.08 m apart")
        assert all(failed[k] is None for k in FIGURES)
    for good in rows[2:]:
        assert good["error"] is None and good["steps"] == 20
    assert len(parts(tmp_path / "out")) == 1  # merged at the end
    # Run again: nothing to do; with --retry-failed only the failed ones run (and fail again).
    assert run_sweep(sweep, tmp_path / "out", two_workers).done == 0
    again = run_sweep(sweep, tmp_path / "out", two_workers, retry_failed=True)
    assert (again.before, again.done, again.failed) == (2, 2, 2)
    assert read_results(tmp_path / "out").num_rows == 4


def test_a_run_that_raises_inside_a_batch_leaves_the_others_of_the_batch(tmp_path: Path) -> None:
    _, sweep = _sweep(tmp_path, QUICK.replace("[set]", "seeds = 1\n[set]\nsteps = 20")
                      + "[grid]\nstart.reach = [0.0801, 0.27]\n")
    bad, good = (run.scenario for run in sweep.runs)
    results = run_batch([bad, good, bad, good])
    assert [error is None for _, error in results] == [False, True, False, True]
    assert results[0] == (None, results[2][1]) and results[0][1].startswith("ConfigError: cannot place 7 robots")
    assert {k: v for k, v in results[1][0].items() if k not in MEASURED} == {
        k: v for k, v in run_one(good).items() if k not in MEASURED}


def test_batches_shrink_to_single_runs_and_cover_every_run() -> None:
    for runs in range(0, 300, 7):
        for workers in (1, 2, 8):
            sizes = batch_sizes(runs, workers)
            assert sum(sizes) == runs and all(1 <= s <= 8 for s in sizes)
            assert sizes == sorted(sizes, reverse=True)
            assert not sizes or sizes[-1] == 1


@pytest.mark.slow
def test_the_same_rows_with_one_and_two_workers(tmp_path: Path, two_workers) -> None:
    _, sweep = _sweep(tmp_path, QUICK.replace("[set]", "seeds = 3\n[set]\nsteps = 150")
                      + "[grid]\nr = [0.3, 0.35]\nnsb.lambda_lattice = [0.3, 0.6]\n")
    run_sweep(sweep, tmp_path / "two", two_workers)
    with dask_client(workers=1) as one:
        run_sweep(sweep, tmp_path / "one", one)
    a, b = read_results(tmp_path / "one"), read_results(tmp_path / "two")
    assert a.num_rows == b.num_rows == 12
    assert _computed(a).equals(_computed(b))
    # Each row holds what `flocklab sim --json` computes for its scenario, bit for bit.
    run = sweep.runs[5]
    direct = checked_report(run.scenario, scen.simulate_scenario(run.scenario))
    got = next(r for r in a.to_pylist() if r["run"] == run.key)
    assert {k: got[k] for k in FIGURES if k not in MEASURED} == {k: direct[k] for k in FIGURES if k not in MEASURED}


def _start(spawn, path: Path, out: Path, *extra: str):
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return spawn([sys.executable, "-m", "flocklab", "sweep", str(path), "--out", str(out), *extra], env=env)


def _wait_for_parts(out: Path, child, count: int, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while not (out.is_dir() and len(parts(out)) >= count):
        assert child.poll() is None, f"the sweep ended early: {child.communicate()}"
        assert time.monotonic() < deadline, "the sweep wrote no results in time"
        time.sleep(0.05)


@pytest.mark.slow
def test_a_sweep_killed_half_way_resumes_and_holds_every_run_once(tmp_path: Path, spawn, two_workers) -> None:
    path, sweep = _sweep(tmp_path, QUICK.replace("[set]", "seeds = 8\n[set]\nsteps = 300")
                         + "[grid]\nr = [0.3, 0.35]\n")
    out = tmp_path / "out"
    child = _start(spawn, path, out, "--workers", "1")
    _wait_for_parts(out, child, 3)
    os.killpg(child.pid, signal.SIGKILL)
    child.communicate()
    with warnings.catch_warnings(record=True):  # a part being written may be left half-done
        warnings.simplefilter("always")
        saved = read_results(out).num_rows
    assert 3 <= saved < len(sweep.runs)
    outcome = run_sweep(sweep, out, two_workers)
    assert (outcome.before, outcome.done) == (saved, len(sweep.runs) - saved)
    table = read_results(out)
    keys = table.column("run").to_pylist()
    assert sorted(keys) == sorted(r.key for r in sweep.runs) and len(set(keys)) == len(keys)
    run_sweep(sweep, tmp_path / "fresh", two_workers)
    assert _computed(table).equals(_computed(read_results(tmp_path / "fresh")))


def _live_members(group: int, timeout: float = 20.0) -> list[int]:
    """Processes of a process group that are still running (not zombies awaiting their reaper),
    after waiting up to ``timeout`` seconds for them to end."""
    deadline = time.monotonic() + timeout
    while True:
        live = []
        for entry in Path("/proc").iterdir():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(fields[2]) == group and fields[0] != "Z":
                live.append(int(entry.name))
        if not live or time.monotonic() > deadline:
            return live
        time.sleep(0.1)


@pytest.mark.slow
@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_ctrl_c_stops_the_cluster_and_says_how_to_resume(tmp_path: Path, spawn, how: str) -> None:
    path, sweep = _sweep(tmp_path, QUICK.replace("[set]", "seeds = 30\n[set]\nsteps = 300"))
    out = tmp_path / "out"
    child = _start(spawn, path, out, "--workers", "2")
    _wait_for_parts(out, child, 2)
    if how == "ctrl-c":
        os.killpg(child.pid, signal.SIGINT)  # what a Ctrl-C on the terminal does: the whole group
    else:
        os.kill(child.pid, signal.SIGTERM)  # a kill, or a batch system ending the job
    stdout, stderr = child.communicate(timeout=60)
    assert child.returncode == 130, stderr
    assert "run the same command again to resume" in stderr and "Traceback" not in stderr
    assert _live_members(child.pid) == []  # no worker process outlived it
    resumed = _start(spawn, path, out, "--workers", "2", "--json")
    stdout, stderr = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, stderr
    assert f'"rows": {len(sweep.runs)}' in stdout
    assert read_results(out).num_rows == len(sweep.runs)


def test_the_command_line_on_an_existing_scheduler(tmp_path: Path, two_workers,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path, sweep = _sweep(tmp_path, QUICK.replace("[set]", "seeds = 2\n[set]\nsteps = 20")
                         + "[grid]\nvehicle.dither = [true, false]\n")
    argv = ["sweep", str(path), "--scheduler", two_workers.scheduler.address, "--out", str(tmp_path / "out")]
    assert main([*argv, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["runs"], data["rows"], data["ran"], data["failed_now"]) == (4, 4, 4, 0)
    assert [(e["field"], e["value"], e["runs"]) for e in data["summary"]] == [
        (None, None, 4), ("vehicle.dither", False, 2), ("vehicle.dither", True, 2)]
    assert main(argv) == 0  # nothing left to run: the summary again, as a table
    out = capsys.readouterr().out
    assert out.startswith(f"sweep sweep: 4 of 4 runs in {tmp_path / 'out'} (0 run now, 0 of them failed)\n")
    assert "vehicle.dither  False" in out


def test_the_command_line_plots_the_sweep_it_summed_up(tmp_path: Path, two_workers,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    from flocklab.figures_sweep import sweep_stats
    from flocklab.sweep_results import success

    path, _ = _sweep(tmp_path, QUICK.replace("[set]", "seeds = 2\n[set]\nsteps = 20")
                     + "[grid]\nnsb.lambda_lattice = [0.5, 1.0]\n")
    out, plots = tmp_path / "out", tmp_path / "plots"
    argv = ["sweep", str(path), "--scheduler", two_workers.scheduler.address, "--out", str(out), "--plot", str(plots)]
    assert main(argv) == 0
    capsys.readouterr()
    png = plots / "sweep-nsb.lambda_lattice.png"
    assert cv2.imread(str(png)) is not None and (plots / "sweep-nsb.lambda_lattice.svg").is_file()
    table = read_results(out)
    (stats,) = sweep_stats(table)
    ok = success(table)
    lam = table.column("param.nsb.lambda_lattice").to_pylist()
    assert stats.values == (0.5, 1.0)
    assert stats.successes.tolist() == [sum(o for o, v in zip(ok, lam) if v == x) for x in (0.5, 1.0)]
    assert main(argv) != 0  # the figures exist now: refused before the (empty) work
    assert "--replace-plots" in capsys.readouterr().err
    assert main([*argv, "--replace-plots"]) == 0
