"""Crash safety of the run log: a recorder killed with SIGKILL leaves a log that reads through its
last ended tick, and a cut or damaged file gives the reader's own error or a torn-tail report,
never another exception."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flocklab.recording import recontrol_simulation
from recordings import NotARunError, Recorder, RecordingError, RunLog, build_manifest
from recordings import schema
from tests.conftest import REPO

# A recorder that prints each tick index once end_tick has returned, forever.
CHILD = """
import sys
from recordings import Recorder, build_manifest
rec = Recorder(sys.argv[1], manifest=build_manifest("child", software_version="0"))
k = 0
while True:
    t = 0.1 * k
    rec.log("/poses", {"t": t, "ids": list(range(7)), "x": [0.01 * k] * 7, "y": [0.0] * 7, "theta": [0.0] * 7,
                       "quality": [1.0] * 7, "error": [0.0] * 7, "age": [0.0] * 7, "cameras": [0] * 7,
                       "lost": []}, tick=k, t=t)
    rec.end_tick(k, t)
    print(k, flush=True)
    k += 1
"""


@pytest.fixture
def processes() -> Iterator[list[subprocess.Popen[str]]]:
    """Processes a test starts; each is killed and reaped at the end, whatever happens."""
    started: list[subprocess.Popen[str]] = []
    yield started
    for proc in started:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        if proc.stdout is not None:
            proc.stdout.close()


def _env() -> dict[str, str]:
    return {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}


def test_sigkill_after_end_tick_keeps_that_tick(tmp_path: Path, processes: list) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True,
                            env=_env(), cwd=tmp_path)
    processes.append(proc)
    ended = -1
    assert proc.stdout is not None
    while ended < 40:
        line = proc.stdout.readline()
        assert line, "the recorder stopped before 40 ticks"
        ended = int(line)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    run = RunLog.open(path)
    ticks = [k for k, _, _ in run.ticks()]
    assert ticks == list(range(len(ticks))) and ticks[-1] >= ended
    assert run.torn is not None and str(path) in run.torn
    assert "not closed" in run.torn or "torn tail" in run.torn


def test_sim_killed_mid_run_reads_back_and_replays(tmp_path: Path, processes: list) -> None:
    """A real ``flocklab sim --record`` killed mid-run: every complete tick reads back, the torn tail
    is reported, and the complete ticks re-control to the recorded commands bit for bit."""
    path = tmp_path / "sim.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "flocklab", "sim", "paper-7", "--noise", "--steps", "1000000",
                             "--record", str(path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            text=True, env=_env(), cwd=tmp_path)
    processes.append(proc)
    deadline = time.monotonic() + 120
    while not (path.exists() and path.stat().st_size > 60_000):
        assert proc.poll() is None, "flocklab sim ended early"
        assert time.monotonic() < deadline, "flocklab sim wrote too little in 120 s"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    run = RunLog.open(path)
    ticks = [k for k, _, _ in run.ticks()]
    assert len(ticks) >= 10 and ticks == list(range(len(ticks)))
    assert run.torn is not None and str(path) in run.torn
    report = recontrol_simulation(run)
    assert report.ticks == len(ticks) and report.identical


def _good_run(path: Path) -> None:
    rng = np.random.default_rng(0)
    with Recorder(path, manifest=build_manifest("test", software_version="0", start_time="x")) as rec:
        for k in range(12):
            rec.log(schema.POSES, {"t": 0.1 * k, "ids": [1, 2], "x": rng.normal(size=2).tolist(),
                                   "y": rng.normal(size=2).tolist(), "theta": [0.0, 1.0], "quality": [1.0, 1.0],
                                   "error": [0.0, 0.0], "age": [0.0, 0.0], "cameras": [1, 3], "lost": []},
                    tick=k, t=0.1 * k)
            if k % 4 == 0:
                rec.log(schema.EVENTS, {"level": "info", "kind": "x", "text": "y" * 300, "robot": 1}, tick=k, t=0.1 * k)
            rec.end_tick(k, 0.1 * k)


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list]:
    path = tmp_path_factory.mktemp("good") / "good.mcap"
    _good_run(path)
    return path.read_bytes(), list(RunLog.open(path).ticks())


def _check_damaged(data: bytes, reference: list) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "damaged.mcap"
        path.write_bytes(data)
        try:
            run = RunLog.open(path)
        except NotARunError as exc:
            assert str(path) in str(exc)
            return
        except RecordingError:
            return
        got = list(run.ticks())
        assert [k for k, _, _ in got] == [k for k, _, _ in reference][: len(got)]
        if run.torn is not None:
            assert str(path) in run.torn


@settings(deadline=None, max_examples=150, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0))
def test_a_file_cut_anywhere_reads_a_prefix_or_refuses(good: tuple[bytes, list], cut: float) -> None:
    data, reference = good
    n = int(cut * len(data))
    _check_damaged(data[:n], reference)
    if n < len(data) - 1:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "cut.mcap"
            path.write_bytes(data[:n])
            try:
                run = RunLog.open(path)
            except NotARunError:
                return
            assert run.torn is not None


@settings(deadline=None, max_examples=150, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 1.0), value=st.integers(0, 255))
def test_a_damaged_byte_gives_a_report_never_a_crash(good: tuple[bytes, list], where: float, value: int) -> None:
    data, reference = good
    i = min(int(where * len(data)), len(data) - 1)
    damaged = bytearray(data)
    damaged[i] = value
    _check_damaged(bytes(damaged), reference)


def test_a_chunk_skipped_as_unknown_is_reported_not_silently_lost(tmp_path: Path) -> None:
    """A damaged opcode makes MCAP's stream reader skip the whole chunk as an unknown record; the
    tick count in each /tick marker shows the gap, and the reader stops there."""
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    _good_run(path)
    with path.open("rb") as f:
        chunks = sorted(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    data = bytearray(path.read_bytes())
    data[chunks[2]] = 0x7F  # chunk 0 holds the manifest, chunk 2 tick 1
    path.write_bytes(bytes(data))
    run = RunLog.open(path)
    assert [k for k, _, _ in run.ticks()] == [0]
    assert run.torn is not None and "1 ticks missing before tick 2" in run.torn
