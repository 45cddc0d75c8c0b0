"""The run log: writer and reader round trip, nothing overwritten, schema versions, the mcap tools'
own reader, and the CLI's --record."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from recordings import (
    SCHEMA_VERSION,
    NotARunError,
    PayloadError,
    Recorder,
    RunExistsError,
    RunLog,
    SchemaVersionError,
    build_manifest,
)
from recordings import schema
from tests.conftest import REPO

EVENT = {"level": "info", "kind": "stop", "text": "operator stop", "robot": None}


def _manifest() -> dict:
    return build_manifest("test", software_version="0", start_time="2026-01-01T00:00:00+00:00", command_line=["t"])


def _write(path: Path, ticks: int = 3) -> None:
    with Recorder(path, manifest=_manifest()) as rec:
        for k in range(ticks):
            rec.log(schema.EVENTS, {**EVENT, "text": f"tick {k}"}, tick=k, t=0.1 * k)
            rec.end_tick(k, 0.1 * k)


def test_round_trip_keeps_every_float_bit_for_bit(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    values = np.concatenate([rng.normal(size=200) * 10.0 ** rng.integers(-300, 300, size=200),
                             [0.1, 1 / 3, -0.0, 5e-324, 1.7976931348623157e308, 0.30000000000000004]])
    path = tmp_path / "run.mcap"
    with Recorder(path, manifest=_manifest()) as rec:
        rec.log(schema.COMMANDS, {"ids": [1], "velocity": [values.tolist()], "kind": "velocity",
                                  "command": [values.tolist()], "wheels": None, "sent": False}, tick=0, t=0.1)
        rec.end_tick(0, 0.1)
    ((tick, t, msgs),) = list(RunLog.open(path).ticks())
    back = np.array(msgs[schema.COMMANDS][0]["command"][0])
    assert back.tobytes() == values.tobytes()
    assert (tick, t) == (0, 0.1)


def test_ticks_messages_manifest_and_version(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write(path, ticks=4)
    run = RunLog.open(path)
    assert run.version == SCHEMA_VERSION
    assert run.manifest["command"] == "test" and run.manifest["schema_version"] == list(SCHEMA_VERSION)
    assert [k for k, _, _ in run.ticks()] == [0, 1, 2, 3]
    assert [(topic, k, p["text"]) for topic, k, _, p in run.messages()][-1] == (schema.EVENTS, 3, "tick 3")
    assert list(run.messages(topics=[schema.POSES])) == []
    assert run.torn is None and run.last_tick == 3 and run.tick_count == 4


def test_an_existing_run_is_never_replaced_without_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write(path, ticks=2)
    before = path.read_bytes()
    with pytest.raises(RunExistsError, match=str(path)):
        Recorder(path, manifest=_manifest())
    assert path.read_bytes() == before
    with Recorder(path, manifest=_manifest(), overwrite=True) as rec:
        rec.end_tick(0, 0.0)
    assert RunLog.open(path).tick_count == 1


def test_bad_payloads_name_the_topic(tmp_path: Path) -> None:
    with Recorder(tmp_path / "run.mcap", manifest=_manifest()) as rec:
        with pytest.raises(PayloadError, match="/metrics.*not JSON-ready"):
            rec.log(schema.METRICS, {"energy": math.nan, "energy_normalized": 0.0, "delta": 0.0, "edges": 0,
                                     "components": 1, "min_distance": None, "closest_pair": None,
                                     "centroid_to_rendezvous": None}, tick=0, t=0.0)
        with pytest.raises(PayloadError, match="/poses message lacks"):
            rec.log(schema.POSES, {"t": 0.0}, tick=0, t=0.0)
        with pytest.raises(PayloadError, match="unknown topic"):
            rec.log("/nonsense", {}, tick=0, t=0.0)
        rec.end_tick(0, 0.0)
        with pytest.raises(PayloadError, match="already ended"):
            rec.log(schema.EVENTS, EVENT, tick=0, t=0.0)


def _raw_run(path: Path, version: str) -> None:
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata(schema.METADATA_NAME, {"schema_version": version})
        sid = w.register_schema("flocklab.Manifest", "jsonschema", b"{}")
        cid = w.register_channel(schema.MANIFEST, "json", sid)
        w.add_message(cid, log_time=0, publish_time=0, data=json.dumps({"command": "future"}).encode())
        w.finish()


def test_a_newer_major_version_is_refused_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "future.mcap"
    _raw_run(path, f"{SCHEMA_VERSION[0] + 1}.0")
    with pytest.raises(SchemaVersionError, match=rf"{path}.*{SCHEMA_VERSION[0] + 1}\.0.*newer"):
        RunLog.open(path)


@pytest.mark.parametrize("version", [f"{SCHEMA_VERSION[0]}.{SCHEMA_VERSION[1] + 1}", "0.9"])
def test_newer_minor_and_older_versions_are_read(tmp_path: Path, version: str) -> None:
    path = tmp_path / "other.mcap"
    _raw_run(path, version)
    run = RunLog.open(path)
    assert run.version == tuple(int(x) for x in version.split("."))
    assert run.manifest == {"command": "future"}


def test_files_that_are_not_runs_are_refused(tmp_path: Path) -> None:
    (tmp_path / "text.mcap").write_text("hello")
    with pytest.raises(NotARunError, match="text.mcap"):
        RunLog.open(tmp_path / "text.mcap")
    with pytest.raises(NotARunError, match="no such run file"):
        RunLog.open(tmp_path / "missing.mcap")
    plain = tmp_path / "plain.mcap"
    with plain.open("wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(NotARunError, match="not a flocklab run"):
        RunLog.open(plain)


def test_the_mcap_library_reads_a_run_with_schemas_and_ticks(tmp_path: Path) -> None:
    """The standard mcap reader (seeking, with the summary) finds every channel, its JSON Schema, and
    each message's tick as its sequence number."""
    path = tmp_path / "run.mcap"
    _write(path, ticks=3)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 1 + 3 + 3
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {schema.MANIFEST, schema.EVENTS, schema.TICK}
        assert all(c.message_encoding == "json" for c in topics.values())
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        ev = [(m.sequence, m.log_time, json.loads(m.data)["text"])
              for _, ch, m in reader.iter_messages(topics=[schema.EVENTS])]
        assert ev == [(0, 0, "tick 0"), (1, 100_000_000, "tick 1"), (2, 200_000_000, "tick 2")]
        meta = list(reader.iter_metadata())
        assert meta[0].name == "flocklab" and meta[0].metadata["schema_version"] == "%d.%d" % SCHEMA_VERSION


def test_every_topic_schema_is_json_schema() -> None:
    for topic in schema.topics() + [schema.image_topic("cam0"), schema.detections_topic("cam0")]:
        name, body = schema.schema_for(topic)
        assert body["type"] == "object" and name.startswith(("flocklab.", "foxglove."))
        assert set(schema.required_fields(topic)) <= set(body["properties"])
    img = schema.schema_for(schema.image_topic("c"))[1]["properties"]
    assert set(img) == {"timestamp", "frame_id", "data", "format"}


def _flocklab(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", "flocklab", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300, check=False)


def test_sim_records_every_tick_and_refuses_to_overwrite(tmp_path: Path) -> None:
    done = _flocklab("sim", "paper-7", "--steps", "12", "--noise", "--record", "run.mcap", "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    run = RunLog.open(tmp_path / "run.mcap")
    assert run.manifest["command"] == "sim" and run.manifest["robots"] == list(range(1, 8))
    assert run.manifest["config"]["scenario"]["noise_enabled"] is True
    ticks = list(run.ticks())
    assert [k for k, _, _ in ticks] == list(range(12)) and run.torn is None
    k, t, last = ticks[-1]
    assert set(last) == {schema.POSES, schema.SCENE, schema.LOCAL_VIEWS, schema.TASKS, schema.COMMANDS, schema.METRICS}
    assert last[schema.METRICS][0]["energy"] == report["deviation_energy"]
    assert len(last[schema.COMMANDS][0]["wheels"]) == 7
    again = _flocklab("sim", "paper-7", "--steps", "3", "--record", "run.mcap", cwd=tmp_path)
    assert again.returncode == 2 and "run.mcap" in again.stderr and "overwrite" in again.stderr
    assert RunLog.open(tmp_path / "run.mcap").tick_count == 12


def test_track_records_poses_detections_and_frames(tmp_path: Path) -> None:
    done = _flocklab("track", "--source", "synthetic", "--ticks", "4", "--robots", "3", "--degrade", "none",
                     "--record", "track.mcap", "--record-frames-every", "2", "--json-lines", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    printed = [json.loads(line) for line in done.stdout.splitlines()]
    run = RunLog.open(tmp_path / "track.mcap")
    assert run.manifest["cameras"] == ["cam0", "cam1"] and set(run.manifest["calibration"]) == {"cam0", "cam1"}
    ticks = list(run.ticks())
    assert len(ticks) == 4
    for (k, t, msgs), line in zip(ticks, printed, strict=True):
        poses = msgs[schema.POSES][0]
        assert poses["x"] == [r["x"] for r in line["robots"]] and t == line["t"]
        assert (schema.image_topic("cam0") in msgs) == (k % 2 == 0)
        assert msgs[schema.detections_topic("cam1")][0]["delivering"] is True
        scene = msgs[schema.SCENE][0]
        assert scene["truth"] and scene["ids"] == [1, 2, 3]
        assert np.hypot(np.subtract(poses["x"], scene["x"]), np.subtract(poses["y"], scene["y"])).max() < 0.005


def test_control_payloads_name_robots_by_id() -> None:
    from control.interface import TaskKind
    from recordings.from_control import commands_payload, event_payload, links_payload, tasks_payload

    ids = [4, 7]
    codes = np.array([[TaskKind.LATTICE, TaskKind.RENDEZVOUS], [TaskKind.OBSTACLE, TaskKind.NONE]], dtype=np.int8)
    targets = np.array([[1, -1], [0, -1]], dtype=np.int32)
    assert tasks_payload(ids, codes, targets) == {"ids": ids, "tasks": [["lattice", "rendezvous"], ["obstacle"]],
                                                   "targets": [[7, -1], [0]]}
    cmd = commands_payload(ids, np.zeros((2, 2)), np.array([[0.1, 1.0], [0.0, 0.0]]),
                           wheels=np.array([[9, 15], [0, 0]]), sent=True)
    assert cmd["wheels"] == [[9, 15], [0, 0]] and cmd["kind"] == "v_omega" and cmd["sent"]
    flying = commands_payload(ids, np.zeros((2, 3)), np.ones((2, 3)), wheels=None, sent=False)
    assert flying["wheels"] is None and flying["kind"] == "velocity"
    assert links_payload(ids, [True, False], [0.004, math.nan], ["ok", "lost"])["latency"] == [0.004, None]
    with pytest.raises(ValueError, match="level"):
        event_payload("fatal", "fault", "x")


@pytest.mark.parametrize("options", [{"flush_every": 4}, {"fsync": True}, {"compression": "none"},
                                     {"compression": "lz4"}])
def test_writer_options_read_back(tmp_path: Path, options: dict) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(path, manifest=_manifest(), **options) as rec:
        for k in range(6):
            rec.log(schema.EVENTS, {**EVENT, "text": f"tick {k}"}, tick=k, t=0.1 * k)
            rec.end_tick(k, 0.1 * k)
    run = RunLog.open(path)
    assert [p["text"] for _, _, _, p in run.messages()] == [f"tick {k}" for k in range(6)] and run.torn is None


def test_a_tick_left_open_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(path, manifest=_manifest()) as rec:
        rec.end_tick(0, 0.0)
        rec.log(schema.EVENTS, EVENT, tick=1, t=0.1)
    run = RunLog.open(path)
    assert [k for k, _, _ in run.ticks()] == [0]
    assert run.torn is not None and "not ended" in run.torn


def test_tasks_are_recorded_with_their_own_velocities(tmp_path: Path) -> None:
    """Each active task's CLIK velocity is logged beside the task, in priority order, and equals the
    per-robot law's."""
    from control.controller import ReferenceFleetController
    from flocklab import scenario as scen
    from flocklab.recording import record_simulation

    sc = scen.with_overrides(scen.load("paper-7"), steps=5)
    record_simulation(sc, tmp_path / "run.mcap")
    run = RunLog.open(tmp_path / "run.mcap")
    seen = 0
    for _, _, msgs in run.ticks([schema.POSES, schema.TASKS]):
        tasks, poses = msgs[schema.TASKS][0], msgs[schema.POSES][0]
        xy = np.column_stack([poses["x"], poses["y"]])
        mission = sc.make_mission()
        ref = ReferenceFleetController(sc.nsb_params()).step(xy, np.zeros_like(xy), poses["t"], mission.rendezvous,
                                                             mission.obstacles)
        for row, (names, own) in enumerate(zip(tasks["tasks"], tasks["velocities"], strict=True)):
            assert len(own) == len(names)
            for k, u in enumerate(own):
                np.testing.assert_allclose(u, ref.task_velocities[row, k], rtol=0, atol=1e-12)
                seen += 1
    assert seen > 0
