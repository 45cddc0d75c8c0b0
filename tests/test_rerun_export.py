"""rerun and Parquet export of a recorded run, the live viewer log and the replay/export commands.

Every ``.rrd`` is read back with rerun's own reader (``rerun.chunk.RrdReader``) and checked with
``rerun rrd verify``. Tests run rerun in strict mode, so a logging error fails them.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from flocklab.cli import main
from recordings import RunExistsError, RunLog
from recordings import rerun_layout as L
from recordings.parquet_export import export_parquet
from recordings.rerun_export import export_rrd
from recordings.rerun_live import LiveRerunLog
from recordings.rerun_sinks import ViewerTarget
from run_files import BOUNDS, robot_xy, write_run
from vision.poses import PoseSet

RERUN = Path(sys.executable).parent / "rerun"
# The console script runs the viewer binary as a child; the server fixture starts the binary itself,
# so that killing it really takes the viewer away.
RERUN_BINARY = Path(rr.__file__).resolve().parent.parent / "rerun_cli" / "rerun"
QUIET = {**os.environ, "RERUN_ANALYTICS": "0", "RERUN_TELEMETRY_ENABLED": "false"}


@pytest.fixture(autouse=True)
def _strict() -> Iterator[None]:
    rr.set_strict_mode(True)
    yield


@pytest.fixture
def run_file(tmp_path: Path) -> Path:
    return write_run(tmp_path / "run.mcap", ticks=6, robots=3, cameras=("cam0", "cam1"))


def chunks(path: Path) -> dict[tuple[str, bool], list]:
    out: dict[tuple[str, bool], list] = {}
    for c in RrdReader(path).stream().collect().stream():
        out.setdefault((c.entity_path, c.is_static), []).append(c.to_record_batch())
    return out


def rows(batches: list) -> list[dict]:
    return sorted((r for b in batches for r in b.to_pylist()), key=lambda r: r.get("tick", 0))


def verify(path: Path) -> None:
    done = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True,
                          timeout=120, env=QUIET, check=False)
    assert done.returncode == 0, done.stdout + done.stderr


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_rrd_holds_entities_timelines_and_values(run_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.rrd"
    seen = []
    summary = export_rrd(RunLog.open(run_file), out, progress=lambda d, t: seen.append((d, t)))
    assert summary.ticks == 6 and summary.frames == 12 and summary.torn is None
    assert seen[-1] == (6, 6)
    verify(out)
    got = chunks(out)
    for path in (L.ROBOTS, L.HEADINGS, L.EDGES, L.RANGES, L.RENDEZVOUS, L.ENERGY, L.DELTA, L.COMPONENTS,
                 L.robot_path(L.SPEED, 1), L.robot_path(L.QUALITY, 3), L.robot_path(L.LATENCY, 3),
                 L.DISAGREEMENT, f"{L.TRAILS}/2", L.camera_path("cam1", "image"), L.camera_path("cam0", "blobs"),
                 L.camera_path("cam0", "markers"), L.EVENTS):
        assert (path, False) in got, path
        assert {"tick", "time"} <= set(got[(path, False)][0].schema.names), path
    for path in (L.BOUNDS, L.OBSTACLES, L.WORLD):
        assert (path, True) in got, path
    # Robots at their world positions, labelled with their ids, every tick.
    robots = rows(got[(L.ROBOTS, False)])
    assert [r["tick"] for r in robots] == list(range(6))
    for r in robots:
        assert r["Points2D:labels"] == ["1", "2", "3"]
        want = [robot_xy(i, r["tick"]) for i in (1, 2, 3)]
        np.testing.assert_allclose(r["Points2D:positions"], want, rtol=0, atol=1e-6)
    assert robots[3]["time"].total_seconds() == pytest.approx(0.3)
    # Time series and events carry the recorded values.
    energy = [r["Scalars:scalars"][0] for r in rows(got[(L.ENERGY, False)])]
    assert energy == pytest.approx([1.0 / (k + 1) for k in range(6)])
    speed = [r["Scalars:scalars"][0] for r in rows(got[(L.robot_path(L.SPEED, 2), False)])]
    assert speed == pytest.approx([np.hypot(0.02, 0.02 * k) for k in range(6)])
    assert (L.robot_path(L.LATENCY, 2), False) not in got  # robot 2 never answered: no latency
    events = rows(got[(L.EVENTS, False)])
    assert [(e["tick"], e["TextLog:text"]) for e in events] == [(2, ["lost robot 2: not seen for 0.5 s"])]
    # Edges: every pair of the 3 robots, as segments between their positions.
    edges = rows(got[(L.EDGES, False)])
    assert all(len(e["LineStrips2D:strips"]) == 3 for e in edges)
    # The frames are the recorded JPEGs.
    image = rows(got[(L.camera_path("cam0", "image"), False)])
    assert len(image) == 6 and bytes(image[0]["EncodedImage:blob"][0][:2]) == b"\xff\xd8"


def test_arena_view_draws_world_y_up(run_file: Path, tmp_path: Path) -> None:
    """rerun's 2-D views are y-down; the world is y-up. How the export handles it:

    entities under /arena/world keep their world coordinates, and one static Transform3D with scale
    (1, -1, 1) at /arena/world maps them into the view whose origin is /arena. A robot at +y is
    therefore drawn at view -y, i.e. above the origin, and the picture is not mirrored (x keeps
    its sign, so the handedness seen from above is the world's).
    """
    out = tmp_path / "run.rrd"
    export_rrd(RunLog.open(run_file), out, frames=False)
    got = chunks(out)
    (transform,) = rows(got[(L.WORLD, True)])
    assert transform["Transform3D:scale"] == [[1.0, -1.0, 1.0]]
    assert np.allclose(L.world_to_view([[0.2, 0.5]]), [[0.2, -0.5]])  # +y above the origin in y-down view
    # The view opens on the arena's bounds, flipped the same way (the blueprint's visual bounds).
    reader = RrdReader(out)
    assert reader.blueprints(), "a default blueprint is stored with the recording"
    bounds = []
    for c in reader.stream(store=reader.blueprints()[0]):
        batch = c.to_record_batch()
        for name in batch.schema.names:
            if "VisualBounds2D" in name:
                bounds += [v for v in batch.column(name).to_pylist() if v is not None]
    x0, y0, x1, y1 = BOUNDS
    (vb,) = bounds
    x_range, y_range = vb[0]["x_range"], vb[0]["y_range"]
    assert x_range[0] < x0 < x1 < x_range[1]
    assert y_range[0] < -y1 < -y0 < y_range[1]
    # Headings keep their sense: a robot heading +y has a heading arrow pointing +y in world data.
    heads = rows(got[(L.HEADINGS, False)])
    theta1 = 0.1 * 0 + 1 + np.pi / 2
    np.testing.assert_allclose(heads[0]["Arrows2D:vectors"][0],
                               [L.HEADING_ARROW_M * np.cos(theta1), L.HEADING_ARROW_M * np.sin(theta1)], atol=1e-6)


def test_parquet_tables_read_back_equal_the_logged_values(run_file: Path, tmp_path: Path) -> None:
    written = export_parquet(RunLog.open(run_file), tmp_path / "pq")
    assert {"ticks", "poses", "scene", "commands", "links", "metrics", "events", "blobs", "markers"} <= set(written)
    poses = pq.read_table(written["poses"]).to_pylist()
    assert len(poses) == 6 * 3
    for r in poses:
        assert (r["x"], r["y"]) == pytest.approx(robot_xy(r["robot"], r["tick"]), abs=0)
        assert r["t"] == pytest.approx(0.1 * r["tick"])
    links = pq.read_table(written["links"]).to_pylist()
    assert [r["latency"] for r in links if r["robot"] == 2] == [None] * 6
    assert [r["latency"] for r in links if r["robot"] == 3] == [0.03 + 0.001 * k for k in range(6)]
    commands = pq.read_table(written["commands"]).to_pylist()
    assert [(r["vx"], r["vy"], r["wheel_left"]) for r in commands if r["tick"] == 4 and r["robot"] == 1] == [
        (0.01, 0.08, 5)]
    metrics = pq.read_table(written["metrics"])
    assert metrics.column("components").to_pylist() == [1 + k % 2 for k in range(6)]
    events = pq.read_table(written["events"]).to_pylist()
    assert [(e["tick"], e["kind"], e["robot"]) for e in events] == [(2, "lost", 2)]
    with pytest.raises(RunExistsError, match="ticks.parquet: exists"):
        export_parquet(RunLog.open(run_file), tmp_path / "pq")
    assert export_parquet(RunLog.open(run_file), tmp_path / "pq", overwrite=True).keys() == written.keys()


def test_export_and_replay_commands(run_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.rrd"
    assert main(["export", str(run_file), "--parquet", str(tmp_path / "t"), "--rrd", str(out)]) == 0
    verify(out)
    assert main(["export", str(run_file), "--rrd", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "missing.mcap"), "--parquet", str(tmp_path / "t2")]) == 2
    assert "missing.mcap" in capsys.readouterr().err
    (tmp_path / "junk.mcap").write_bytes(b"not a run")
    assert main(["replay", str(tmp_path / "junk.mcap"), "--save", str(tmp_path / "j.rrd")]) == 2
    assert "junk.mcap" in capsys.readouterr().err
    assert main(["replay", str(run_file), "--save", str(tmp_path / "r.rrd"), "--no-frames"]) == 0
    assert (L.camera_path("cam0", "image"), False) not in chunks(tmp_path / "r.rrd")
    assert main(["replay", str(run_file)]) == 2


def _poses(k: int) -> PoseSet:
    xy = np.array([robot_xy(i, k) for i in (1, 2)])
    return PoseSet(t=0.1 * k, ids=np.array([1, 2]), xy=xy, theta=np.zeros(2), age=np.zeros(2),
                   error_m=np.full(2, 1e-3), quality=np.full(2, 0.8), cameras=np.ones(2, dtype=np.uint8))


@pytest.fixture
def grpc_server() -> Iterator[tuple[subprocess.Popen, int]]:
    port = free_port()
    proc = subprocess.Popen([str(RERUN_BINARY), "--serve-grpc", "--port", str(port)], env=QUIET,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    pytest.fail("rerun --serve-grpc did not start listening")
                time.sleep(0.05)
        yield proc, port
    finally:
        proc.kill()
        proc.wait(timeout=30)


def test_viewer_that_goes_away_is_reported_once_and_the_run_goes_on(grpc_server: tuple[subprocess.Popen, int]) -> None:
    proc, port = grpc_server
    reports: list[str] = []
    target = ViewerTarget(connect=f"rerun+http://127.0.0.1:{port}/proxy")
    log = LiveRerunLog(target, robot_ids=[1, 2], report=reports.append, probe_period=0.05)
    try:
        for k in range(5):
            log.log_poses(k, _poses(k))
        proc.kill()
        proc.wait(timeout=30)
        assert log.viewer_gone.wait(timeout=60), "the watchdog never noticed the viewer had gone"
        for k in range(5, 50):  # the loop goes on: logging is a no-op now, never an error
            log.log_poses(k, _poses(k))
            log.log_event(k, 0.1 * k, "tick")
    finally:
        log.close()
    assert len(reports) == 1 and "went away" in reports[0] and str(port) in reports[0]


def test_logging_error_raises_in_strict_mode_and_is_reported_once_otherwise(tmp_path: Path) -> None:
    # Positions with three columns: rerun refuses them (a logging error, not a viewer problem).
    bad = PoseSet(t=0.0, ids=np.array([1, 2]), xy=np.zeros((2, 3)), theta=np.zeros(2), quality=np.full(2, 0.5))
    with LiveRerunLog(ViewerTarget(save=tmp_path / "strict.rrd"), strict=True) as log, pytest.raises(ValueError, match="shape"):
        log.log_poses(0, bad)
    reports: list[str] = []
    with LiveRerunLog(ViewerTarget(save=tmp_path / "lax.rrd"), strict=False, report=reports.append) as log:
        log.log_poses(0, _poses(0))
        log.log_poses(1, bad)
        log.log_poses(2, _poses(2))
    assert len(reports) == 1 and "lax.rrd" in reports[0]
    with pytest.raises(RunExistsError):
        LiveRerunLog(ViewerTarget(save=tmp_path / "lax.rrd"))


def test_serve_binds_localhost_by_default(tmp_path: Path) -> None:
    port = free_port()
    target = ViewerTarget(serve=True, port=port)
    assert target.host == "127.0.0.1" and target.url == f"rerun+http://127.0.0.1:{port}/proxy"
    with LiveRerunLog(target) as log:
        log.log_poses(0, _poses(0))
        socket.create_connection(("127.0.0.1", port), timeout=5).close()
        listening = Path("/proc/net/tcp").read_text().splitlines()[1:]
        local = [line.split()[1] for line in listening if line.split()[3] == "0A"]  # state LISTEN
        assert f"0100007F:{port:04X}" in local  # 127.0.0.1, not 0.0.0.0
