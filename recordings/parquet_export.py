"""Export a recorded run to Parquet: one table per stream, long format, for pandas, polars or DuckDB.

Every table has the columns ``tick`` (int64) and ``t`` (s, run clock). Per-robot streams have one
row per tick per robot, keyed by ``robot`` (the robot's id); per-tick streams one row per tick.
Units are the run log's (SI; world frame; pixels for detections); ``docs/recordings.md`` documents
each field. The tables:

========================  =====================================================================
``ticks.parquet``         every complete tick
``poses.parquet``         x, y (m), theta (rad), quality, error (m), age (s), cameras (bitmask)
``scene.parquet``         the arena state per robot (true state in simulation): x, y, theta
``lost.parquet``          robots reported lost, one row per robot and tick
``tracker.parquet``       camera disagreement (m) and uncovered cameras per tick
``obstacles.parquet``     index, x, y, radius, clearance (m) per tick
``local_views.parquet``   r (m) and each robot's neighbour ids
``tasks.parquet``         each robot's active tasks (priority order) and their targets
``commands.parquet``      vx, vy (m/s) desired; command_0.. (v, omega or velocity); wheel_left/right (m/s)
``links.parquet``         replied, latency (s, null without reply), health
``metrics.parquet``       energy, energy_normalized, delta, edges, components, min_distance, ...
``events.parquet``        level, kind, text, robot
``blobs.parquet``         camera, u, v (px), colour
``markers.parquet``       camera, robot, body_u, body_v, head_u, head_v (px)
========================  =====================================================================

A stream the run does not have gives no file.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from recordings import schema
from recordings.errors import RecordingError, RunExistsError
from recordings.reader import RunLog
from recordings.rerun_export import expected_ticks

Progress = Callable[[int, int], None]

# Per-robot streams: topic -> (table, fields holding one value per robot).
_PER_ROBOT = {
    schema.POSES: ("poses", ("x", "y", "z", "theta", "quality", "error", "age", "cameras")),
    schema.SCENE: ("scene", ("x", "y", "z", "theta")),
    schema.LOCAL_VIEWS: ("local_views", ("neighbours",)),
    schema.TASKS: ("tasks", ("tasks", "targets")),
    schema.COMMANDS: ("commands", ("velocity", "command", "wheels")),
    schema.LINKS: ("links", ("replied", "latency", "health")),
}
# Per-tick scalars kept in the per-robot tables (repeated on each robot's row).
_REPEATED = {
    schema.POSES: (),
    schema.SCENE: ("truth",),
    schema.LOCAL_VIEWS: ("r",),
    schema.TASKS: (),
    schema.COMMANDS: ("kind", "sent"),
    schema.LINKS: (),
}
# Vector fields split into one column per component.
_SPLIT = {
    "velocity": ("vx", "vy", "vz"),
    "command": ("command_0", "command_1", "command_2"),
    "wheels": ("wheel_left", "wheel_right"),
}


class _Table:
    """Columns of one table being built: name -> list of values, padded with None."""

    def __init__(self) -> None:
        self.cols: dict[str, list[Any]] = defaultdict(list)
        self.n = 0

    def add(self, row: dict[str, Any]) -> None:
        for k, v in row.items():
            col = self.cols[k]
            if len(col) < self.n:
                col.extend([None] * (self.n - len(col)))
            col.append(v)
        self.n += 1

    def columns(self) -> dict[str, list[Any]]:
        for col in self.cols.values():
            if len(col) < self.n:
                col.extend([None] * (self.n - len(col)))
        return self.cols


def _robot_rows(tick: int, t: float, payload: dict[str, Any], fields: tuple[str, ...],
                repeated: tuple[str, ...]) -> list[dict[str, Any]]:
    ids = payload["ids"]
    rows = []
    for r, robot in enumerate(ids):
        row: dict[str, Any] = {"tick": tick, "t": t, "robot": int(robot)}
        for k in repeated:
            if k in payload:
                row[k] = payload[k]
        for k in fields:
            values = payload.get(k)
            if values is None:
                if k in _SPLIT and k in payload:  # null vectors (wheels of integrators)
                    row.update({name: None for name in _SPLIT[k]})
                continue
            v = values[r]
            if k in _SPLIT:
                row.update(dict(zip(_SPLIT[k], v, strict=False)))
            else:
                row[k] = v
        rows.append(row)
    return rows


def _tables(run: RunLog, progress: Progress | None, total: int) -> dict[str, _Table]:
    tables: dict[str, _Table] = defaultdict(_Table)
    n = 0
    for tick, t, msgs in run.ticks():
        n += 1
        tables["ticks"].add({"tick": tick, "t": t})
        for topic, payloads in msgs.items():
            cam = schema.camera_of(topic)
            for p in payloads:
                if topic in _PER_ROBOT:
                    name, fields = _PER_ROBOT[topic]
                    for row in _robot_rows(tick, t, p, fields, _REPEATED[topic]):
                        tables[name].add(row)
                if topic == schema.POSES:
                    for robot in p.get("lost", []):
                        tables["lost"].add({"tick": tick, "t": t, "robot": int(robot)})
                    tables["tracker"].add({"tick": tick, "t": t, "disagreement": p.get("disagreement"),
                                           "uncovered": list(p.get("uncovered", []))})
                elif topic == schema.SCENE:
                    for k, o in enumerate(p.get("obstacles") or []):
                        tables["obstacles"].add({"tick": tick, "t": t, "index": k, **o})
                elif topic == schema.METRICS:
                    row = {"tick": tick, "t": t, **{k: v for k, v in p.items() if k != "closest_pair"}}
                    pair = p.get("closest_pair") or [None, None]
                    row["closest_a"], row["closest_b"] = pair[0], pair[1]
                    tables["metrics"].add(row)
                elif topic == schema.EVENTS:
                    tables["events"].add({"tick": tick, "t": t, "level": p.get("level"), "kind": p.get("kind"),
                                          "text": p.get("text"), "robot": p.get("robot")})
                elif cam is not None and topic.endswith("/detections"):
                    b = p.get("blobs") or {}
                    for u, v, c in zip(b.get("u", []), b.get("v", []), b.get("colour", []), strict=True):
                        tables["blobs"].add({"tick": tick, "t": t, "camera": cam, "u": u, "v": v, "colour": c})
                    m = p.get("markers") or {}
                    for i, bu, bv, hu, hv in zip(m.get("ids", []), m.get("body_u", []), m.get("body_v", []),
                                                 m.get("head_u", []), m.get("head_v", []), strict=True):
                        tables["markers"].add({"tick": tick, "t": t, "camera": cam, "robot": int(i),
                                               "body_u": bu, "body_v": bv, "head_u": hu, "head_v": hv})
        if progress is not None and n % 200 == 0:
            progress(n, max(total, n))
    if progress is not None:
        progress(n, n)
    return tables


#: Every table an export may write.
TABLES = ("ticks", "poses", "scene", "lost", "tracker", "obstacles", "local_views", "tasks", "commands",
          "links", "metrics", "events", "blobs", "markers")


def export_parquet(
    run: RunLog,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> dict[str, Path]:
    """Write the run's tables to ``out_dir`` (created if missing); returns table name -> file.

    Refuses, before writing anything, when a table file already exists and ``overwrite`` is not
    set (:class:`RunExistsError` naming the file). ``progress`` gets ``(ticks read, expected)``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RecordingError(f"{out}: exists and is not a folder")
    if not overwrite:
        existing = [out / f"{name}.parquet" for name in TABLES if (out / f"{name}.parquet").exists()]
        if existing:
            raise RunExistsError(f"{existing[0]}: exists; refusing to overwrite it (use --force)")
    tables = _tables(run, progress, expected_ticks(run.manifest))
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    for name in TABLES:
        table = tables.get(name)
        if table is None or table.n == 0:
            continue
        path = out / f"{name}.parquet"
        try:
            pq.write_table(pa.table(table.columns()), path)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise RecordingError(f"{run.path}: table {name} cannot be written to {path}: {exc}") from None
        written[name] = path
    return written
