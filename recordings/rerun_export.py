"""Export a recorded run to rerun: a ``.rrd`` file (or any recording stream) with a default layout.

The run is read once, tick by tick, into whole arrays per stream; each stream then goes to rerun
in one ``send_columns`` call (rerun's advice for bulk data: one call per entity instead of one
``log`` per row). What goes where, and why the arena view mirrors y, is in
:mod:`recordings.rerun_layout`. Timelines: ``tick`` and ``time`` (s, run clock).

Camera frames are sent in blocks of :data:`IMAGE_BLOCK` so that a long run with frames never holds
all its JPEGs in memory at once.
"""

from __future__ import annotations

import base64
import math
from collections import defaultdict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from recordings import rerun_layout as L
from recordings import schema
from recordings.reader import RunLog
from recordings.rerun_sinks import ViewerTarget, open_stream

if TYPE_CHECKING:
    import rerun as rr

    from calibration.camera import CameraModel

#: Camera frames sent per ``send_columns`` call.
IMAGE_BLOCK = 64
#: Trail length (s) and spacing of its points (ticks).
TRAIL_S = 10.0
TRAIL_STEP = 2
#: Points of an obstacle's circle.
CIRCLE_POINTS = 48

Progress = Callable[[int, int], None]


@dataclass
class ExportSummary:
    """What an export wrote: ticks, entity paths, frames and the run's torn-tail report."""

    ticks: int = 0
    entities: list[str] = field(default_factory=list)
    frames: int = 0
    torn: str | None = None


class _Rows:
    """Rows of one entity: the ticks and times it has data at, and per row a batch of values."""

    def __init__(self) -> None:
        self.tick: list[int] = []
        self.t: list[float] = []
        self.cols: dict[str, list[Any]] = defaultdict(list)

    def add(self, tick: int, t: float, **values: Any) -> None:
        self.tick.append(tick)
        self.t.append(t)
        for k, v in values.items():
            self.cols[k].append(v)

    def __len__(self) -> int:
        return len(self.tick)

    def indexes(self, rr: Any) -> list[Any]:
        return [rr.TimeColumn(L.TICK_TIMELINE, sequence=np.asarray(self.tick, dtype=np.int64)),
                rr.TimeColumn(L.TIME_TIMELINE, duration=np.asarray(self.t, dtype=np.float64))]


def _circle(cx: float, cy: float, r: float) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, CIRCLE_POINTS + 1)
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])


class _Exporter:
    def __init__(self, run: RunLog, rec: rr.RecordingStream, cameras: Mapping[str, CameraModel],
                 marker_height_m: float, frames: bool) -> None:
        import rerun as rr

        self.rr, self.rec, self.run = rr, rec, run
        self.cameras = dict(cameras)
        self.marker_height_m = float(marker_height_m)
        self.frames = frames
        self.rows: dict[str, _Rows] = defaultdict(_Rows)
        self.images: dict[str, _Rows] = defaultdict(_Rows)
        self.static_obstacles: list[Any] | None = None
        self.obstacles_move = False
        self.bounds: list[float] | None = None
        self.trail: dict[int, _Rows] = defaultdict(_Rows)
        self.summary = ExportSummary()

    # -------------------------------------------------------------- one pass over the run

    def read(self, progress: Progress | None, total: int) -> None:
        for tick, t, msgs in self.run.ticks():
            self.summary.ticks += 1
            scene = msgs.get(schema.SCENE, [None])[-1]
            poses = msgs.get(schema.POSES, [None])[-1]
            if scene is not None:
                self._scene(tick, t, scene)
            if poses is not None:
                self._poses(tick, t, poses, arena=scene is None)
            for view in msgs.get(schema.LOCAL_VIEWS, ()):
                self._local_views(tick, t, view, scene if scene is not None else poses)
            for m in msgs.get(schema.METRICS, ()):
                self._metrics(tick, t, m)
            for c in msgs.get(schema.COMMANDS, ()):
                self._commands(tick, t, c)
            for link in msgs.get(schema.LINKS, ()):
                self._links(tick, t, link)
            for ev in msgs.get(schema.EVENTS, ()):
                self._event(tick, t, ev)
            for topic, payloads in msgs.items():
                cam = schema.camera_of(topic)
                if cam is None:
                    continue
                for p in payloads:
                    if topic.endswith("/detections"):
                        self._detections(tick, t, cam, p)
                    elif self.frames:
                        self._image(tick, t, cam, p)
            if progress is not None and self.summary.ticks % 200 == 0:
                progress(self.summary.ticks, max(total, self.summary.ticks))
        self.summary.torn = self.run.torn

    def _arena(self, tick: int, t: float, ids: np.ndarray, xy: np.ndarray, theta: np.ndarray) -> None:
        self.rows[L.ROBOTS].add(tick, t, xy=xy, ids=ids)
        self.rows[L.HEADINGS].add(tick, t, vec=L.HEADING_ARROW_M * np.column_stack([np.cos(theta), np.sin(theta)]),
                                  xy=xy, ids=ids)
        for i, p in zip(ids.tolist(), xy, strict=True):
            self.trail[i].add(tick, t, xy=p)

    def _scene(self, tick: int, t: float, s: dict[str, Any]) -> None:
        ids = np.asarray(s["ids"], dtype=np.int64)
        xy = np.column_stack([s["x"], s["y"]]).reshape(-1, 2).astype(np.float64)
        self._arena(tick, t, ids, xy, np.asarray(s["theta"], dtype=np.float64))
        obstacles = s.get("obstacles") or []
        if self.static_obstacles is None:
            self.static_obstacles = obstacles
        elif obstacles != self.static_obstacles:
            self.obstacles_move = True
        if obstacles:
            self.rows[L.OBSTACLES].add(tick, t, strips=[_circle(o["x"], o["y"], o["radius"]) for o in obstacles])
        rv = s.get("rendezvous")
        if rv is not None:
            self.rows[L.RENDEZVOUS].add(tick, t, xy=np.asarray(rv[:2], dtype=np.float64).reshape(1, 2))
        if self.bounds is None and s.get("bounds") is not None:
            self.bounds = [float(b) for b in s["bounds"]]

    def _poses(self, tick: int, t: float, p: dict[str, Any], *, arena: bool) -> None:
        ids = np.asarray(p["ids"], dtype=np.int64)
        xy = np.column_stack([p["x"], p["y"]]).reshape(-1, 2).astype(np.float64)
        if arena:
            self._arena(tick, t, ids, xy, np.asarray(p["theta"], dtype=np.float64))
        for i, q in zip(ids.tolist(), p["quality"], strict=True):
            self.rows[L.robot_path(L.QUALITY, i)].add(tick, t, value=q)
        dis = p.get("disagreement")
        if dis is not None:
            self.rows[L.DISAGREEMENT].add(tick, t, value=dis)
        for name, cam in self.cameras.items():
            if len(ids) == 0:
                continue
            z = np.full(len(ids), self.marker_height_m)
            uv = cam.world_to_image(np.column_stack([xy, z]))
            ok = np.all(np.isfinite(uv), axis=1)
            self.rows[L.camera_path(name, "projected")].add(tick, t, uv=uv[ok], ids=ids[ok])

    def _local_views(self, tick: int, t: float, v: dict[str, Any], state: dict[str, Any] | None) -> None:
        if state is None:
            return
        where = {int(i): (x, y) for i, x, y in zip(state["ids"], state["x"], state["y"], strict=True)}
        segs = [
            (where[i], where[j])
            for i, nbrs in zip(v["ids"], v["neighbours"], strict=True)
            for j in nbrs
            if i < j and i in where and j in where
        ]
        self.rows[L.EDGES].add(tick, t, segs=np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2))
        rows = [where[i] for i in v["ids"] if i in where]
        self.rows[L.RANGES].add(tick, t, xy=np.asarray(rows, dtype=np.float64).reshape(-1, 2),
                                r=float(v["r"]))

    def _metrics(self, tick: int, t: float, m: dict[str, Any]) -> None:
        for path, key in ((L.ENERGY, "energy_normalized"), (L.DELTA, "delta"), (L.COMPONENTS, "components")):
            if m.get(key) is not None:
                self.rows[path].add(tick, t, value=m[key])

    def _commands(self, tick: int, t: float, c: dict[str, Any]) -> None:
        for i, v in zip(c["ids"], c["velocity"], strict=True):
            self.rows[L.robot_path(L.SPEED, i)].add(tick, t, value=math.hypot(*v))

    def _links(self, tick: int, t: float, link: dict[str, Any]) -> None:
        for i, lat in zip(link["ids"], link["latency"], strict=True):
            if lat is not None:
                self.rows[L.robot_path(L.LATENCY, i)].add(tick, t, value=lat)

    def _event(self, tick: int, t: float, ev: dict[str, Any]) -> None:
        level = {"info": "INFO", "warning": "WARN", "error": "ERROR"}.get(ev.get("level", "info"), "INFO")
        robot = ev.get("robot")
        who = f" robot {robot}" if robot is not None else ""
        self.rows[L.EVENTS].add(tick, t, text=f"{ev.get('kind', 'event')}{who}: {ev.get('text', '')}", level=level)

    def _detections(self, tick: int, t: float, cam: str, d: dict[str, Any]) -> None:
        b = d.get("blobs") or {}
        if b.get("u") is not None:
            uv = np.column_stack([b["u"], b["v"]]).reshape(-1, 2)
            self.rows[L.camera_path(cam, "blobs")].add(tick, t, uv=uv, cls=np.clip(b.get("colour", []), 0, None))
        m = d.get("markers") or {}
        if m.get("ids") is not None:
            body = np.column_stack([m["body_u"], m["body_v"]]).reshape(-1, 2)
            head = np.column_stack([m["head_u"], m["head_v"]]).reshape(-1, 2)
            self.rows[L.camera_path(cam, "markers")].add(tick, t, uv=body, vec=head - body,
                                                          ids=np.asarray(m["ids"], dtype=np.int64))

    def _image(self, tick: int, t: float, cam: str, img: dict[str, Any]) -> None:
        rows = self.images[cam]
        rows.add(tick, t, blob=base64.b64decode(img["data"]), fmt=img.get("format", "jpeg"))
        self.summary.frames += 1
        if len(rows) >= IMAGE_BLOCK:
            self._send_images(cam)

    # -------------------------------------------------------------- sending

    def _send(self, path: str, rows: _Rows, columns: Any) -> None:
        self.rec.send_columns(path, indexes=rows.indexes(self.rr), columns=columns)
        if path not in self.summary.entities:
            self.summary.entities.append(path)

    def _send_images(self, cam: str) -> None:
        rows = self.images.pop(cam, None)
        if not rows:
            return
        types = [f"image/{f}" for f in rows.cols["fmt"]]
        self._send(L.camera_path(cam, "image"), rows,
                   self.rr.EncodedImage.columns(blob=rows.cols["blob"], media_type=types))

    def send(self) -> None:
        rr = self.rr
        robot_ids = sorted({int(i) for ids in self.rows[L.ROBOTS].cols["ids"] for i in ids}
                           | {int(i) for i in self.run.manifest.get("robots", [])})
        L.log_world_frame(self.rec, robot_ids)
        if self.bounds is not None:
            x0, y0, x1, y1 = self.bounds
            self.rec.log(L.BOUNDS, rr.LineStrips2D([[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]],
                                                   colors=[[90, 90, 90]]), static=True)
            self.summary.entities.append(L.BOUNDS)
        for path, rows in list(self.rows.items()):
            if rows:
                self._send_entity(path, rows)
        for i, rows in sorted(self.trail.items()):
            self._send_trail(i, rows)
        for cam in list(self.images):
            self._send_images(cam)

    def _send_entity(self, path: str, rows: _Rows) -> None:
        rr, c = self.rr, rows.cols
        lengths = lambda key: [len(v) for v in c[key]]  # noqa: E731
        cat = lambda key, shape: (np.concatenate(c[key]) if c[key] else np.empty(shape)).reshape(shape)  # noqa: E731
        if path in (L.ROBOTS,):
            ids = cat("ids", (-1,))
            cols = rr.Points2D.columns(positions=cat("xy", (-1, 2)), class_ids=ids.astype(np.uint16),
                                       labels=[str(i) for i in ids.tolist()]).partition(lengths("ids"))
            radius = (self.run.manifest.get("robot_model") or {}).get("diameter_m")
            if radius is not None:  # the robot's own size; rerun's default dot otherwise
                self.rec.log(path, rr.Points2D.from_fields(radii=0.5 * float(radius)), static=True)
        elif path == L.HEADINGS:
            cols = rr.Arrows2D.columns(vectors=cat("vec", (-1, 2)), origins=cat("xy", (-1, 2)),
                                       class_ids=cat("ids", (-1,)).astype(np.uint16)).partition(lengths("ids"))
        elif path == L.RANGES:
            n = lengths("xy")
            radii = np.repeat(np.asarray(c["r"], dtype=np.float32), n)
            cols = rr.Points2D.columns(positions=cat("xy", (-1, 2)), radii=radii).partition(n)
            self.rec.log(path, rr.Points2D.from_fields(colors=[[120, 160, 255, 28]]), static=True)
        elif path == L.EDGES:
            cols = rr.LineStrips2D.columns(strips=list(cat("segs", (-1, 2, 2)))).partition(lengths("segs"))
            self.rec.log(path, rr.LineStrips2D.from_fields(colors=[[60, 60, 60]], radii=0.003), static=True)
        elif path == L.OBSTACLES:
            if not self.obstacles_move:
                self.rec.log(path, rr.LineStrips2D(c["strips"][0], colors=[[200, 40, 40]],
                                                   labels=[f"obstacle {k}" for k in range(len(c["strips"][0]))]),
                             static=True)
                self.summary.entities.append(path)
                return
            strips = [s for row in c["strips"] for s in row]
            cols = rr.LineStrips2D.columns(strips=strips).partition(lengths("strips"))
            self.rec.log(path, rr.LineStrips2D.from_fields(colors=[[200, 40, 40]]), static=True)
        elif path == L.RENDEZVOUS:
            cols = rr.Points2D.columns(positions=cat("xy", (-1, 2)))
            self.rec.log(path, rr.Points2D.from_fields(colors=[[0, 0, 0]], radii=0.02, labels=["rendez-vous"]),
                         static=True)
        elif path == L.EVENTS:
            cols = rr.TextLog.columns(text=c["text"], level=c["level"])
        elif path.endswith("/blobs"):
            cols = rr.Points2D.columns(positions=cat("uv", (-1, 2)),
                                       class_ids=cat("cls", (-1,)).astype(np.uint16)).partition(lengths("uv"))
            self.rec.log(path, rr.Points2D.from_fields(radii=2.0), static=True)
        elif path.endswith("/markers"):
            ids = cat("ids", (-1,))
            cols = rr.Arrows2D.columns(origins=cat("uv", (-1, 2)), vectors=cat("vec", (-1, 2)),
                                       class_ids=ids.astype(np.uint16),
                                       labels=[str(i) for i in ids.tolist()]).partition(lengths("ids"))
        elif path.endswith("/projected"):
            ids = cat("ids", (-1,))
            cols = rr.Points2D.columns(positions=cat("uv", (-1, 2)), class_ids=ids.astype(np.uint16),
                                       labels=[str(i) for i in ids.tolist()]).partition(lengths("ids"))
            self.rec.log(path, rr.Points2D.from_fields(radii=4.0), static=True)
        else:  # a time series
            cols = rr.Scalars.columns(scalars=np.asarray(c["value"], dtype=np.float64))
        self._send(path, rows, cols)

    def _send_trail(self, robot: int, rows: _Rows) -> None:
        rr = self.rr
        xy = np.asarray(rows.cols["xy"], dtype=np.float64).reshape(-1, 2)
        t = np.asarray(rows.t)
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
        k = max(2, int(round(TRAIL_S / max(dt, 1e-9) / TRAIL_STEP)))
        # Row n holds the points n - (k-1)*step, ..., n - step, n, clipped at the first row.
        idx = np.arange(len(xy))[:, None] - TRAIL_STEP * np.arange(k - 1, -1, -1)[None, :]
        strips = xy[np.clip(idx, 0, None)]
        path = f"{L.TRAILS}/{robot}"
        self.rec.log(path, rr.LineStrips2D.from_fields(class_ids=[robot], radii=0.002), static=True)
        self._send(path, rows, rr.LineStrips2D.columns(strips=list(strips)))


def log_run(
    run: RunLog,
    rec: rr.RecordingStream,
    *,
    cameras: Mapping[str, CameraModel] | None = None,
    marker_height_m: float = 0.0,
    frames: bool = True,
    progress: Progress | None = None,
) -> ExportSummary:
    """Send a whole run to an open recording stream (a file, a viewer or a server).

    Parameters
    ----------
    run:
        The run (:class:`recordings.reader.RunLog`).
    rec:
        Where to send it; its blueprint is the caller's (see :func:`recordings.rerun_layout.blueprint`).
    cameras:
        Camera name -> calibration, to draw the fused poses projected on each camera's image.
    marker_height_m:
        Height of the marker plane (m) at which poses are projected onto the images.
    frames:
        Send the recorded camera frames (when the run has them).
    progress:
        Called with ``(ticks read, expected ticks)`` while reading (see :func:`expected_ticks`).
    """
    ex = _Exporter(run, rec, cameras or {}, marker_height_m, frames)
    ex.read(progress, expected_ticks(run.manifest))
    ex.send()
    if progress is not None:
        progress(ex.summary.ticks, ex.summary.ticks)
    return ex.summary


def export_rrd(
    run: RunLog,
    out: str | Path,
    *,
    cameras: Mapping[str, CameraModel] | None = None,
    marker_height_m: float = 0.0,
    frames: bool = True,
    progress: Progress | None = None,
    overwrite: bool = False,
) -> ExportSummary:
    """Write a run to a ``.rrd`` file with the default blueprint; see :func:`log_run` for the options.

    Refuses to replace an existing file unless ``overwrite`` (:class:`recordings.errors.RunExistsError`).
    """
    target = ViewerTarget(save=Path(out), overwrite=overwrite)
    rec = open_stream("flocklab", target, blueprint=run_blueprint(run))
    try:
        return log_run(run, rec, cameras=cameras, marker_height_m=marker_height_m, frames=frames, progress=progress)
    finally:
        rec.flush()
        rec.disconnect()


def run_blueprint(run: RunLog) -> Any:
    """The default blueprint for ``run``: its cameras (from the manifest) and its arena bounds."""
    bounds = run.manifest.get("config", {}).get("bounds")
    return L.blueprint(run.manifest.get("cameras", []), bounds=bounds)


def expected_ticks(manifest: Mapping[str, Any]) -> int:
    """Ticks the manifest says the run was set up for (``config.steps`` or ``config.scenario.steps``), else 0.

    >>> from recordings.rerun_export import expected_ticks
    >>> expected_ticks({"config": {"scenario": {"steps": 300}}}), expected_ticks({})
    (300, 0)
    """
    config = manifest.get("config") or {}
    for steps in (config.get("steps"), (config.get("scenario") or {}).get("steps")):
        if isinstance(steps, int) and steps > 0:
            return steps
    return 0
