"""Loading an experiment file (TOML, ``docs/experiments.md``) into a validated
:class:`flocklab.experiment.Experiment`.

Everything is checked before anything moves: unknown fields (a misspelt option is an error, never
ignored), types, ranges, NaN, duplicate robot ids and ports, cameras without calibration, marker
ids that do not cover the robots, robots and cameras that cannot see each other (synthetic
cameras render emulated robots only). Calibration and marker files are loaded here, so a broken
one is reported before the run. Every error is an :class:`~flocklab.experiment.ExperimentError`
whose message starts with the file and names the field::

    lab.toml: field 'robots[2].port' = 3 must be of type str

Input paths in the file (calibrations, markers, frame files) are relative to the file's folder.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.files import load_camera
from control.errors import ConfigError
from control.olfati import OlfatiParams
from control.params import NSBParams
from control.vehicles import HeadingMode
from flocklab.experiment import (
    CAMERA_SOURCES,
    CONTROLLERS,
    CameraSpec,
    ControllerSpec,
    Experiment,
    ExperimentError,
    ObstacleSpec,
    Rates,
    RecordingSpec,
    RobotSpec,
    StartSpec,
    ViewerSpec,
)
from flocklab.scenes import table_cameras, table_for
from flocklab.toml_fields import (
    MISSING,
    ROBOT_FIELDS,
    builtin_files,
    get,
    known,
    read_toml,
    resolve_file,
    robot_model,
    table,
    tables,
    vector,
    wrap,
)
from robots.errors import RobotConfigError
from robots.fleet import FleetConfig
from robots.guardian import GuardianConfig
from robots.link import KheperaConfig
from robots.transport import SerialSettings
from vision.errors import MarkerConfigError, VisionError
from vision.marker_files import load_markers
from vision.markers import MarkerConfig, default_markers
from vision.render import MAX_TABLE_M

__all__ = ["builtin_experiments", "experiment_from_mapping", "load_experiment"]

_TOP = {"experiment", "cameras", "markers", "robots", "start", "table", "controller", "rendezvous", "obstacles",
        "rates", "limits", "serial", "link", "guardian", "recording", "viewer"}
_CAMERA = {"name", "device", "file", "synthetic", "calibration", "exposure", "white_balance",
           "exposure_s", "latency_s"}
_TERMINATORS = {"CR": b"\r", "LF": b"\n", "CRLF": b"\r\n"}
_LINK = {"reply_timeout", "retries", "stop_retries", "resync_settle", "reconnect_initial", "reconnect_max"}
_FLEET = {"watchdog_timeout", "lost_after", "stop_timeout"}
_LONGEST_PERIOD = 60.0  # s: a period or timeout beyond this is a typo (ms for s)
BUILTIN_MARKER_IDS = 30


def builtin_experiments() -> list[str]:
    """Names of the experiment files shipped in ``flocklab/experiments``."""
    return builtin_files("experiments")


def load_experiment(spec: str | Path) -> Experiment:
    """Load and validate an experiment given as a built-in name or a file path.

    Raises
    ------
    ExperimentError
        Naming the file and the field at fault.
    """
    try:
        path = resolve_file(str(spec), "experiments", "experiment")
        data = read_toml(path)
    except ConfigError as exc:
        raise ExperimentError(str(exc)) from None
    return experiment_from_mapping(data, path)


def experiment_from_mapping(data: Mapping[str, Any], path: Path) -> Experiment:
    """Build an experiment from a parsed document; ``path`` is named in errors and anchors
    relative paths."""
    try:
        return _build(data, path)
    except ExperimentError:
        raise
    except ConfigError as exc:
        raise ExperimentError(f"{path}: {exc}") from None


def _input(base: Path, name: str) -> Path:
    """An input path of the file, relative to the file's folder (``..`` folded)."""
    return Path(os.path.normpath(base / Path(name).expanduser()))


def _fail(field: str, value: Any, rule: str) -> ConfigError:
    return ConfigError(f"field '{field}' = {value!r} {rule}")


def _positive(values: Mapping[str, Any], key: str, default: Any, prefix: str, *, zero: bool = False,
              most: float = math.inf) -> Any:
    value = get(values, key, float, default, prefix=prefix)
    if value is not None and not ((value >= 0 if zero else value > 0) and value <= most):
        bound = "" if most == math.inf else f" and at most {most:g}"
        raise _fail(f"{prefix}{key}", value, f"must be {'>= 0' if zero else '> 0'}{bound}")
    return value


def _build(data: Mapping[str, Any], path: Path) -> Experiment:
    known(data, _TOP, "")
    base = path.parent
    head = table(data, "experiment", {"name", "description", "duration", "seed"})
    name = get(head, "name", str, path.stem, prefix="experiment.")
    if not name.strip():
        raise _fail("experiment.name", name, "must not be empty")
    duration = head.get("duration", "none")
    if duration == "none":
        duration = None
    else:
        duration = _positive(head, "duration", None, "experiment.")
    seed = get(head, "seed", int, 0, prefix="experiment.")
    if seed < 0:
        raise _fail("experiment.seed", seed, "must be >= 0")

    rates = _rates(table(data, "rates", {"vision", "commands", "stale_after"}))
    robots = _robots(data.get("robots", []))
    kind = robots[0].kind
    arena = _table(table(data, "table", {"size"}), len(robots))
    cameras = _cameras(data.get("cameras", []), base, kind, arena)
    if cameras[0].source != "synthetic":
        if "table" in data:
            raise ConfigError("field 'table' applies to synthetic cameras only (real cameras see the real table)")
        arena = None
    markers_file, markers = _markers(table(data, "markers", {"file", "builtin"}), base, robots)
    controller = _controller(data.get("controller", {}), rates)
    rendezvous, velocity = _rendezvous(table(data, "rendezvous", {"position", "velocity"}))
    obstacles = _obstacles(data.get("obstacles", []))
    if "start" in data and kind == "port":
        raise ConfigError("field 'start' applies to emulated or simulated robots only (real robots start where they stand)")
    start = _start(table(data, "start", {"side", "centre", "min_spacing", "reach"}), len(robots), controller.r)
    if arena is not None and kind != "port":
        for axis in (0, 1):
            if abs(start.centre[axis]) + start.side / 2 > arena[axis] / 2:
                raise _fail("start.side", start.side, f"with start.centre = {list(start.centre)} reaches beyond the "
                            f"table ({arena[0]:g} m x {arena[1]:g} m, table.size)")
    limits = table(data, "limits", ROBOT_FIELDS | {"saturation"})
    model = robot_model(limits, "limits.")
    if "saturation" in limits:
        model = wrap("limits.", type(model), {**{f.name: getattr(model, f.name) for f in dataclasses.fields(model)},
                                              "saturation": get(limits, "saturation", str, prefix="limits.")})
    if start.min_spacing < model.diameter_m:
        raise _fail("start.min_spacing", start.min_spacing, f"must be at least the robot diameter {model.diameter_m} m")
    link, fleet = _link(data, model, rates, guarded=kind == "port")
    if rates.stale_after < rates.vision:
        raise _fail("rates.stale_after", rates.stale_after, f"must be at least the vision period {rates.vision} s")
    return Experiment(
        path=path, name=name, description=get(head, "description", str, "", prefix="experiment."),
        seed=seed, duration=duration, cameras=cameras, markers=markers, markers_file=markers_file,
        robots=robots, controller=controller, rendezvous=rendezvous, rendezvous_velocity=velocity,
        obstacles=obstacles, rates=rates, start=start, table=arena, link=link, fleet=fleet,
        recording=_recording(table(data, "recording", {"path", "frames_every", "overwrite"})),
        viewer=_viewer(table(data, "viewer", {"save", "spawn", "serve", "host", "port"})),
    )


# -- robots ----------------------------------------------------------------------------------------


def _robots(items: Any) -> tuple[RobotSpec, ...]:
    robots: list[RobotSpec] = []
    seen_ids: dict[int, str] = {}
    seen_ports: dict[str, str] = {}
    names = {"id", "ids", "port", "emulated", "simulated"}
    for k, prefix, item in tables(items, "robots", names, at_least_one="robot"):
        ways = [key for key in ("port", "emulated", "simulated") if key in item]
        if len(ways) != 1:
            raise ConfigError(f"field 'robots[{k}]' needs exactly one of port, emulated = true, simulated = true"
                              + (f" (has {', '.join(ways)})" if ways else ""))
        kind = ways[0]
        if kind != "port" and get(item, kind, bool, prefix=prefix) is not True:
            raise _fail(f"{prefix}{kind}", item[kind], "must be true (or give a port)")
        if ("id" in item) == ("ids" in item):
            raise ConfigError(f"field 'robots[{k}]' needs exactly one of id (one robot) or ids (a list)")
        if "id" in item:
            ids = [get(item, "id", int, prefix=prefix)]
            where = [f"{prefix}id"]
        else:
            ids = item["ids"]
            if kind == "port":
                raise ConfigError(f"field '{prefix}ids' cannot share one port: give each robot its own [[robots]] with id and port")
            if not isinstance(ids, list) or not ids or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
                raise _fail(f"{prefix}ids", ids, "must be a non-empty list of integers")
            where = [f"{prefix}ids[{j}]" for j in range(len(ids))]
        port = None
        if kind == "port":
            port = get(item, "port", str, prefix=prefix)
            if not port.strip():
                raise _fail(f"{prefix}port", port, "must name a device path or pyserial URL")
            if port in seen_ports:
                raise _fail(f"{prefix}port", port, f"is already the port of {seen_ports[port]}")
            seen_ports[port] = f"robots[{k}]"
        for robot_id, at in zip(ids, where, strict=True):
            if not 1 <= robot_id <= 255:
                raise _fail(at, robot_id, "must be a marker id in 1..255")
            if robot_id in seen_ids:
                raise _fail(at, robot_id, f"repeats the id of {seen_ids[robot_id]}")
            seen_ids[robot_id] = at
            robots.append(RobotSpec(robot_id, kind, port))
        if robots[0].kind != kind:
            raise _fail(f"{prefix}{kind}", item[kind],
                        f"mixes {kind} robots with {robots[0].kind} ones (robots[0]); one experiment drives one kind")
    return tuple(robots)


# -- cameras and markers ---------------------------------------------------------------------------


def _table(values: Mapping[str, Any], n: int) -> tuple[float, float]:
    """The synthetic table, metres (default: the demo's table for ``n`` robots)."""
    size = vector(values, "size", "table.", table_for(n))
    if len(size) != 2 or not all(0 < v <= MAX_TABLE_M for v in size):
        raise _fail("table.size", list(size), f"must be 2 lengths (along X, along Y) in (0, {MAX_TABLE_M:g}] m")
    return (float(size[0]), float(size[1]))


def _cameras(items: Any, base: Path, robot_kind: str, arena: tuple[float, float]) -> tuple[CameraSpec, ...]:
    rig = {c.name: c for c in table_cameras(arena)}
    cameras: list[CameraSpec] = []
    for k, prefix, item in tables(items, "cameras", _CAMERA, at_least_one="camera"):
        ways = [key for key in CAMERA_SOURCES if key in item]
        if len(ways) != 1:
            raise ConfigError(f"field 'cameras[{k}]' needs exactly one source: device, file or synthetic = true"
                              + (f" (has {', '.join(ways)})" if ways else ""))
        source = ways[0]
        for key in ("exposure", "white_balance", "exposure_s", "latency_s"):
            if key in item and source != "device":
                raise ConfigError(f"field '{prefix}{key}' applies to device cameras only")
        device: int | str | None = None
        file: Path | None = None
        if source == "device":
            device = item["device"]
            if isinstance(device, bool) or not isinstance(device, int | str) or (isinstance(device, int) and device < 0) or device == "":
                raise _fail(f"{prefix}device", device, "must be a V4L2 index (0, 1, ...) or a device path")
        elif source == "file":
            file = _input(base, get(item, "file", str, prefix=prefix))
            if not file.exists() and not any(ch in file.name for ch in "*?["):
                raise _fail(f"{prefix}file", str(file), "does not exist (image folder, video or dataset folder)")
        elif get(item, "synthetic", bool, prefix=prefix) is not True:
            raise _fail(f"{prefix}synthetic", item["synthetic"], "must be true (or give a device or file)")
        name = get(item, "name", str, None, prefix=prefix)
        calibration = None
        if "calibration" in item:
            calibration = _input(base, get(item, "calibration", str, prefix=prefix))
            model = _calibration(calibration, f"{prefix}calibration")
        elif source == "synthetic":
            default = name or f"cam{k}"
            if default not in rig:
                raise ConfigError(f"field '{prefix}calibration' is missing: the built-in synthetic rig has cameras "
                                  f"{', '.join(rig)}, not {default!r}")
            model = rig[default]
        elif source == "file" and (file / "rig.yaml").is_file():
            model = _dataset_camera(file, name, f"{prefix}name")
        else:
            raise ConfigError(f"field '{prefix}calibration' is missing: a {source} camera needs its calibration file")
        if name is None:
            name = model.name or f"cam{k}"
        elif model.name and model.name != name:
            raise _fail(f"{prefix}name", name, f"differs from the calibration's camera_name {model.name!r}")
        if model.name != name:
            model = CameraModel(model.K, model.dist, model.image_size, model.rvec, model.tvec, name=name)
        if any(c.name == name for c in cameras):
            raise _fail(f"{prefix}name", name, "repeats another camera's name")
        cameras.append(CameraSpec(
            name=name, source=source, model=model, device=device, file=file, calibration=calibration,
            exposure=_positive(item, "exposure", None, prefix),
            white_balance=_positive(item, "white_balance", None, prefix),
            exposure_s=_positive(item, "exposure_s", 0.0, prefix, zero=True, most=1.0),
            latency_s=_positive(item, "latency_s", 0.0, prefix, zero=True, most=1.0),
        ))
    sources = {c.source for c in cameras}
    if "synthetic" in sources and sources != {"synthetic"}:
        raise ConfigError("field 'cameras': synthetic cameras cannot be mixed with devices or files")
    if sources == {"synthetic"} and robot_kind == "port":
        raise ConfigError("field 'cameras': synthetic cameras render emulated or simulated robots, not robots on ports")
    if "device" in sources and robot_kind != "port":
        raise ConfigError(f"field 'cameras': device cameras cannot see {robot_kind} robots (use synthetic = true)")
    if "file" in sources and robot_kind != "port":
        raise ConfigError(f"field 'cameras': recorded frames cannot see {robot_kind} robots (use synthetic = true)")
    return tuple(cameras)


def _calibration(path: Path, field: str) -> CameraModel:
    try:
        return load_camera(path, posed=True)
    except CalibrationError as exc:
        raise ConfigError(f"field '{field}': {exc}") from None


def _dataset_camera(folder: Path, name: str | None, field: str) -> CameraModel:
    from vision.dataset import load_dataset
    from vision.sources import ReplaySource

    try:
        names = load_dataset(folder).cameras
    except VisionError as exc:
        raise ConfigError(f"field '{field}': {exc}") from None
    if name not in names:
        raise _fail(field, name, f"must name one of the dataset's cameras ({', '.join(names)})")
    try:
        source = ReplaySource(folder, name)
        try:
            return source.calibration()
        finally:
            source.close()
    except VisionError as exc:
        raise ConfigError(f"field '{field}': {exc}") from None


def _markers(values: Mapping[str, Any], base: Path, robots: tuple[RobotSpec, ...]) -> tuple[Path | None, MarkerConfig]:
    ids = [r.id for r in robots]
    if "file" in values and "builtin" in values:
        raise ConfigError("field 'markers' needs one of file or builtin, not both")
    if "file" in values:
        path = _input(base, get(values, "file", str, prefix="markers."))
        try:
            markers = load_markers(path)
        except MarkerConfigError as exc:
            raise ConfigError(f"field 'markers.file': {exc}") from None
    else:
        if get(values, "builtin", bool, True, prefix="markers.") is not True:
            raise _fail("markers.builtin", values["builtin"], "must be true (or give a marker file)")
        path = None
        if max(ids) > BUILTIN_MARKER_IDS:
            raise ConfigError(f"field 'markers': the built-in set has ids 1..{BUILTIN_MARKER_IDS}; robot id {max(ids)} "
                              "needs a marker file (markers.file)")
        markers = default_markers(max(ids))
    missing = sorted(set(ids) - set(markers.ids.tolist()))
    if missing:
        raise ConfigError(f"field 'markers{'.file' if path else ''}': no marker for robot ids {missing}"
                          f" ({path or 'built-in set'} has ids {markers.ids.tolist()})")
    return path, markers


# -- controller and mission ------------------------------------------------------------------------


def _controller(values: Any, rates: Rates) -> ControllerSpec:
    if not isinstance(values, Mapping):
        raise ConfigError("field 'controller' must be a table")
    known(values, {"kind", "d", "r", "nsb", "olfati", "heading"}, "controller.")
    kind = get(values, "kind", str, "nsb", prefix="controller.")
    if kind not in CONTROLLERS:
        raise _fail("controller.kind", kind, f"must be one of {CONTROLLERS}")
    shared = {"d": get(values, "d", float, 0.25, prefix="controller."),
              "r": get(values, "r", float, 0.30, prefix="controller.")}
    tables = {}
    for key, cls in (("nsb", NSBParams), ("olfati", OlfatiParams)):
        own = table(values, key, {f.name for f in dataclasses.fields(cls)}, "controller.")
        for reserved in ("d", "r", "period", "max_speed"):
            if reserved in own:
                raise ConfigError(f"field 'controller.{key}.{reserved}' is set by the experiment, not in [controller.{key}]")
        extra = {"period": rates.commands} if key == "olfati" else {}
        tables[key] = wrap(f"controller.{key}.", cls, {**own, **shared, **extra})
    heading = table(values, "heading", {"mode", "look_ahead", "heading_gain", "dither"}, "controller.")
    mode = get(heading, "mode", str, HeadingMode.LOOK_AHEAD.value, prefix="controller.heading.")
    modes = [m.value for m in HeadingMode]
    if mode not in modes:
        raise _fail("controller.heading.mode", mode, f"must be one of {modes}")
    return ControllerSpec(
        kind=kind, nsb=tables["nsb"], olfati=tables["olfati"], heading=HeadingMode(mode),
        look_ahead=_positive(heading, "look_ahead", 0.03, "controller.heading.", most=1.0),
        heading_gain=_positive(heading, "heading_gain", 3.0, "controller.heading."),
        dither=get(heading, "dither", bool, True, prefix="controller.heading."),
    )


def _point(values: Mapping[str, Any], key: str, prefix: str, default: Any) -> tuple[float, float] | None:
    point = vector(values, key, prefix, default)
    if point is not None and len(point) != 2:
        raise _fail(f"{prefix}{key}", list(point), "needs 2 coordinates (x, y on the floor), m")
    return point  # type: ignore[return-value]


def _rendezvous(values: Mapping[str, Any]) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
    if not values:
        return None, None
    if "position" not in values:
        raise ConfigError("field 'rendezvous.position' is missing (delete [rendezvous] for free flocking)")
    position = _point(values, "position", "rendezvous.", None)
    velocity = _point(values, "velocity", "rendezvous.", None)
    return position, velocity


def _obstacles(items: Any) -> tuple[ObstacleSpec, ...]:
    out = []
    for _, prefix, item in tables(items, "obstacles", {"centre", "radius", "margin"}):
        centre = _point(item, "centre", prefix, None)
        if centre is None:
            raise ConfigError(f"field '{prefix}centre' is missing")
        out.append(ObstacleSpec(centre, _positive(item, "radius", MISSING, prefix),
                                _positive(item, "margin", 0.08, prefix, zero=True)))
    return tuple(out)


def _start(values: Mapping[str, Any], n: int, r: float) -> StartSpec:
    side = _positive(values, "side", 0.7 * math.sqrt(n / 7), "start.")
    spacing = _positive(values, "min_spacing", 0.08, "start.")
    reach = _positive(values, "reach", None, "start.")
    if reach is not None and not spacing < reach <= r:
        raise _fail("start.reach", reach, f"must lie above start.min_spacing = {spacing} and at most r = {r}")
    if n * spacing**2 > 0.5 * (side + spacing) ** 2:
        raise _fail("start.side", side, f"is too small for {n} robots {spacing} m apart: enlarge it")
    return StartSpec(side=side, centre=_point(values, "centre", "start.", (0.0, 0.0)), min_spacing=spacing, reach=reach)


# -- rates, links, outputs -------------------------------------------------------------------------


def _rates(values: Mapping[str, Any]) -> Rates:
    kw = {key: _positive(values, key, getattr(Rates, key), "rates.", most=_LONGEST_PERIOD)
          for key in ("vision", "commands", "stale_after")}
    return Rates(**kw)


def _guardian(values: Mapping[str, Any], guarded: bool) -> GuardianConfig | None:
    """The guardian of robots on ports (on by default): a process that stops them when this one dies."""
    if not get(values, "enabled", bool, guarded, prefix="guardian."):
        return None
    if not guarded:
        raise _fail("guardian.enabled", True, "applies to robots on ports only (emulated robots stop with the run)")
    settings = {k: v for k, v in values.items() if k != "enabled"}
    try:
        return GuardianConfig(**settings)
    except RobotConfigError as exc:
        raise ConfigError(f"[guardian] {exc}") from None


def _link(data: Mapping[str, Any], model: Any, rates: Rates, *, guarded: bool) -> tuple[KheperaConfig, FleetConfig]:
    serial = dict(table(data, "serial", {f.name for f in dataclasses.fields(SerialSettings)}))
    if "terminator" in serial:
        name = serial["terminator"]
        if name not in _TERMINATORS:
            raise _fail("serial.terminator", name, f"must be one of {', '.join(_TERMINATORS)}")
        serial["terminator"] = _TERMINATORS[name]
    settings = wrap("serial.", SerialSettings, serial)
    link = dict(table(data, "link", _LINK | _FLEET))
    fleet = {key: link.pop(key) for key in _FLEET if key in link}
    robot = wrap("link.", KheperaConfig, {**link, "serial": settings, "model": model})
    names = {f.name for f in dataclasses.fields(GuardianConfig)} | {"enabled"}
    guardian = _guardian(table(data, "guardian", names), guarded)
    try:
        return robot, FleetConfig(robot=robot, period=rates.commands, guardian=guardian, **fleet)
    except (RobotConfigError, TypeError) as exc:
        raise ConfigError(f"[link] {exc}") from None


def _recording(values: Mapping[str, Any]) -> RecordingSpec:
    path = get(values, "path", str, None, prefix="recording.")
    if path is not None and not path.strip():
        raise _fail("recording.path", path, "must name a file (or delete [recording])")
    every = get(values, "frames_every", int, 0, prefix="recording.")
    if every < 0:
        raise _fail("recording.frames_every", every, "must be >= 0 (0: no frames)")
    if values and path is None:
        raise ConfigError("field 'recording.path' is missing (delete [recording] for no recording)")
    return RecordingSpec(path=path, frames_every=every, overwrite=get(values, "overwrite", bool, False, prefix="recording."))


def _viewer(values: Mapping[str, Any]) -> ViewerSpec:
    save = get(values, "save", str, None, prefix="viewer.")
    spawn = get(values, "spawn", bool, False, prefix="viewer.")
    serve = get(values, "serve", bool, False, prefix="viewer.")
    if [save is not None, spawn, serve].count(True) > 1:
        raise ConfigError("field 'viewer' takes at most one of save, spawn = true, serve = true")
    port = get(values, "port", int, ViewerSpec.port, prefix="viewer.")
    if not 0 < port < 65536:
        raise _fail("viewer.port", port, "is not a TCP port (1..65535)")
    return ViewerSpec(save=None if save is None else Path(save), spawn=spawn, serve=serve,
                      host=get(values, "host", str, ViewerSpec.host, prefix="viewer."), port=port)
