"""The run log's schema: version, topics and the JSON Schema of each topic's messages.

A run is one MCAP file. Every message is a JSON object (``message_encoding="json"``) described by
a JSON Schema (schema encoding ``"jsonschema"``), so Foxglove and the ``mcap`` tools open a run
without a plugin. Camera frames use Foxglove's well-known ``foxglove.CompressedImage`` schema.
Each message's MCAP ``sequence`` is its tick index and its ``log_time`` / ``publish_time`` is the
tick's time on the run clock in integer nanoseconds; the exact float time (seconds) is the ``t`` of
the tick's ``/tick`` marker, which is written last in every tick.

Frames and units: world frame (metres, right-handed, floor Z = 0, +Z up, headings in radians
counter-clockwise from +X); image pixels in OpenCV's convention (origin at the centre of the top-left
pixel, +v down); times in seconds on the run clock; velocities in m/s and rad/s. Robots are named by
their ids (the marker configuration's, or ``0..N-1`` in simulation), never by row index. A value
that has no finite number (no closest pair with one robot, no disagreement without overlap) is
``null``. The documentation of every field is ``docs/recordings.md``.

Versioning: ``SCHEMA_VERSION = (major, minor)``. A minor bump only adds topics or optional fields
(an older reader ignores what it does not know); anything else is a major bump, and a reader refuses
a run of a newer major version.

>>> from recordings.schema import SCHEMA_VERSION, camera_of, image_topic, schema_for
>>> SCHEMA_VERSION[0] >= 1
True
>>> schema_for("/cameras/cam0/image")[0]
'foxglove.CompressedImage'
>>> image_topic("cam1"), camera_of("/cameras/cam1/detections")
('/cameras/cam1/image', 'cam1')
"""

from __future__ import annotations

import re
from typing import Any

from recordings.errors import PayloadError

#: (major, minor) of the run-log schema written by this code.
SCHEMA_VERSION: tuple[int, int] = (1, 1)

#: MCAP message encoding and schema encoding of every channel.
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

#: Name of the MCAP metadata record that carries the schema version (written before any message).
METADATA_NAME = "flocklab"

MANIFEST = "/manifest"
TICK = "/tick"
POSES = "/poses"
SCENE = "/scene"
LOCAL_VIEWS = "/control/local_views"
CONTROL_INPUTS = "/control/inputs"
TASKS = "/control/tasks"
COMMANDS = "/control/commands"
LINKS = "/robots/links"
METRICS = "/metrics"
EVENTS = "/events"

_CAMERA = re.compile(r"^/cameras/([A-Za-z0-9_.-]+)/(detections|image)$")


def detections_topic(camera: str) -> str:
    """Topic of a camera's detections (blobs and markers in pixels)."""
    return _camera_topic(camera, "detections")


def image_topic(camera: str) -> str:
    """Topic of a camera's JPEG frames (``foxglove.CompressedImage``)."""
    return _camera_topic(camera, "image")


def camera_of(topic: str) -> str | None:
    """The camera name of a ``/cameras/<name>/...`` topic, else ``None``."""
    m = _CAMERA.match(topic)
    return m.group(1) if m else None


def _camera_topic(camera: str, kind: str) -> str:
    topic = f"/cameras/{camera}/{kind}"
    if not _CAMERA.match(topic):
        raise PayloadError(f"camera name {camera!r}: use letters, digits, '_', '-' or '.' only")
    return topic


# ---------------------------------------------------------------------- JSON Schemas

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_INT = {"type": "integer"}


def _arr(item: dict[str, Any], description: str) -> dict[str, Any]:
    return {"type": "array", "items": item, "description": description}


def _obj(description: str, properties: dict[str, Any], required: list[str] | None = None) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "type": "object",
        "description": description,
        "properties": properties,
        "required": list(properties) if required is None else required,
    }


_IDS = _arr(_INT, "robot ids, one per row of the other arrays")

_SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    MANIFEST: ("flocklab.Manifest", _obj(
        "What the run was: software, command line, configuration, calibrations, markers, robots, "
        "start time, seeds. Written once, before the first tick.",
        {
            "schema_version": _arr(_INT, "[major, minor] of the run-log schema"),
            "software": {"type": "object", "description": "name and version of the program that wrote the run"},
            "command": {"type": "string", "description": "sub-command that recorded: sim, track, run, demo"},
            "command_line": _arr({"type": "string"}, "argv of the recording process"),
            "start_time": {"type": "string", "description": "wall-clock start, ISO 8601 UTC"},
            "config": {"type": "object", "description": "the run's configuration (scenario, tracker, rates)"},
            "calibration": {"type": "object", "description": "camera name -> calibration file text"},
            "markers": {"type": ["object", "null"], "description": "marker configuration (ids, colours)"},
            "robots": _arr(_INT, "ids of the robots of the run"),
            "robot_model": {"type": ["object", "null"],
                            "description": "the robot model's fields (diameter_m, wheel_base_m, speed unit, "
                                          "limits; docs/frames-and-units.md), null when unknown"},
            "cameras": _arr({"type": "string"}, "camera names, in the tracker's order (bit i of a camera mask)"),
            "seeds": {"type": "object", "description": "name -> seed of every random generator"},
        },
        ["schema_version", "software", "command", "start_time"],
    )),
    TICK: ("flocklab.Tick", _obj(
        "End-of-tick marker: every message of tick `tick` was written before it.",
        {"tick": _INT, "t": {"type": "number", "description": "time of the tick, s, run clock"},
         "ended": {"type": "integer", "description": "number of ticks ended before this one (0, 1, 2, ...)"}},
    )),
    POSES: ("flocklab.Poses", _obj(
        "What the fleet's sensors report this tick: the tracker's fused poses, or the simulator's "
        "measured state. World frame.",
        {
            "t": {"type": "number", "description": "time of the poses, s (mid-exposure for cameras)"},
            "ids": _IDS,
            "x": _arr(_NUM, "m"), "y": _arr(_NUM, "m"),
            "z": _arr(_NUM, "m; only in 3-D simulations"),
            "theta": _arr(_NUM, "heading, rad, (-pi, pi]"),
            "quality": _arr(_NUM, "0..1, exp(-error / 5 mm)"),
            "error": _arr(_NUM, "expected 1-sigma position error, m"),
            "age": _arr(_NUM, "s since the robot was last seen (0: seen this tick)"),
            "cameras": _arr(_INT, "bitmask of the cameras that saw the robot (bit i: manifest cameras[i])"),
            "lost": _arr(_INT, "ids reported lost at this tick"),
            "disagreement": {"type": ["number", "null"], "description": "median distance between the two cameras' positions, m"},
            "uncovered": _arr({"type": "string"}, "cameras that delivered no usable frame this tick"),
        },
        ["t", "ids", "x", "y", "theta", "quality", "error", "age", "cameras", "lost"],
    )),
    SCENE: ("flocklab.Scene", _obj(
        "The arena: robots' true state (simulation) or the tracked state, obstacles, rendez-vous point, bounds.",
        {
            "truth": {"type": "boolean", "description": "true when ids/x/y/theta are the simulated true state"},
            "ids": _IDS, "x": _arr(_NUM, "m"), "y": _arr(_NUM, "m"), "z": _arr(_NUM, "m; 3-D only"),
            "theta": _arr(_NUM, "rad"),
            "obstacles": _arr({"type": "object", "properties": {
                "x": _NUM, "y": _NUM, "z": _NUM, "radius": _NUM, "clearance": _NUM}},
                "circular obstacles: centre (m), radius (m), clearance d_o kept by the controller (m)"),
            "rendezvous": {"type": ["array", "null"], "items": _NUM, "description": "rendez-vous point now, m"},
            "bounds": {"type": ["array", "null"], "items": _NUM, "description": "[xmin, ymin, xmax, ymax], m"},
        },
        ["truth", "ids", "x", "y", "theta", "obstacles", "rendezvous", "bounds"],
    )),
    LOCAL_VIEWS: ("flocklab.LocalViews", _obj(
        "Each robot's local view: the ids of the neighbours strictly within the interaction range r.",
        {"r": {"type": "number", "description": "interaction range, m"}, "ids": _IDS,
         "neighbours": _arr(_arr(_INT, "neighbour ids"), "per robot")},
    )),
    CONTROL_INPUTS: ("flocklab.ControlInputs", _obj(
        "What the lab loop's controllers were given at a vision tick (schema 1.1): the known robots' "
        "positions and headings as the controllers saw them, the time, and which robots were controlled "
        "(the others were commanded to stop and held as neighbours where last seen). World frame.",
        {"t": {"type": "number", "description": "time of the poses, s, run clock"}, "ids": _IDS,
         "x": _arr(_NUM, "m"), "y": _arr(_NUM, "m"), "theta": _arr(_NUM, "heading, rad"),
         "active": _arr({"type": "boolean"}, "controlled this tick (false: stopped, held where last seen)")},
    )),
    TASKS: ("flocklab.Tasks", _obj(
        "Each robot's active NSB tasks in priority order (highest first) and the other party of each.",
        {
            "ids": _IDS,
            "tasks": _arr(_arr({"type": "string"}, "lattice | rendezvous | obstacle"), "per robot"),
            "targets": _arr(_arr(_INT, "neighbour id (lattice), obstacle index (obstacle), -1"), "per robot"),
            "velocities": _arr(_arr(_arr(_NUM, "m/s, world frame"), "per task, in priority order"),
                               "per robot: each active task's own CLIK velocity u_k (eq. 8 of the paper), "
                               "before the null-space composition; absent for controllers without tasks"),
        },
        ["ids", "tasks", "targets"],
    )),
    COMMANDS: ("flocklab.Commands", _obj(
        "Commands of the tick: the controller's desired world velocity, the vehicle command, the wheel speeds.",
        {
            "ids": _IDS,
            "velocity": _arr(_arr(_NUM, "m/s"), "desired world velocity per robot, (vx, vy[, vz])"),
            "kind": {"type": "string", "description": "v_omega (unicycle) or velocity (integrator)"},
            "command": _arr(_arr(_NUM, "(v m/s, omega rad/s) or (vx, vy[, vz]) m/s"), "vehicle command per robot"),
            "wheels": {"type": ["array", "null"], "items": _arr({"type": "integer"}, "(left, right) speed units"),
                       "description": "wheel speeds per robot in Khepera speed units (pulses per 10 ms; "
                                      "docs/frames-and-units.md); null for integrators"},
            "sent": {"type": "boolean", "description": "false in simulation and --dry-run"},
        },
    )),
    LINKS: ("flocklab.Links", _obj(
        "Each robot's serial link this tick.",
        {
            "ids": _IDS,
            "replied": _arr({"type": "boolean"}, "the robot answered this tick's command"),
            "latency": _arr(_NUM_OR_NULL, "round trip, s; null without reply"),
            "health": _arr({"type": "string"}, "ok | late | lost"),
        },
    )),
    METRICS: ("flocklab.Metrics", _obj(
        "Flocking metrics (paper Sec. II) of the state in /scene (true state in simulation).",
        {
            "energy": {"type": "number", "description": "deviation energy E, m^2"},
            "energy_normalized": {"type": "number", "description": "E / d^2"},
            "delta": {"type": "number", "description": "quasi-alpha-lattice tolerance, m"},
            "edges": _INT, "components": _INT,
            "min_distance": {"type": ["number", "null"], "description": "closest pair's distance, m"},
            "closest_pair": {"type": ["array", "null"], "items": _INT, "description": "ids of the closest pair"},
            "centroid_to_rendezvous": {"type": ["number", "null"], "description": "m"},
        },
    )),
    EVENTS: ("flocklab.Event", _obj(
        "Something an operator must know: a robot lost, a fault, an operator stop.",
        {
            "level": {"type": "string", "enum": ["info", "warning", "error"]},
            "kind": {"type": "string", "description": "lost | found | fault | stop | link | camera | ..."},
            "text": {"type": "string"},
            "robot": {"type": ["integer", "null"], "description": "robot id, if one is concerned"},
        },
    )),
}

_DETECTIONS = ("flocklab.Detections", _obj(
    "One camera's detections this tick, image pixels.",
    {
        "t": {"type": ["number", "null"], "description": "frame timestamp, s (null: no frame)"},
        "delivering": {"type": "boolean"},
        "full_frame": {"type": "boolean", "description": "detection ran on the whole frame (else in windows)"},
        "blobs": {"type": "object", "properties": {"u": _arr(_NUM, "px"), "v": _arr(_NUM, "px"),
                                                   "colour": _arr(_INT, "colour class index, -1 none")}},
        "markers": {"type": "object", "properties": {
            "ids": _IDS, "body_u": _arr(_NUM, "px"), "body_v": _arr(_NUM, "px"),
            "head_u": _arr(_NUM, "px"), "head_v": _arr(_NUM, "px")}},
    },
))

#: Foxglove's well-known CompressedImage, as JSON (data is base64).
_COMPRESSED_IMAGE = ("foxglove.CompressedImage", {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "$comment": "Generated by https://github.com/foxglove/schemas",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "description": "Timestamp of image",
                      "properties": {"sec": {"type": "integer", "minimum": 0},
                                     "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
        "frame_id": {"type": "string", "description": "Frame of reference for the image."},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format: jpeg, png or webp"},
    },
})


def topics() -> list[str]:
    """The fixed topics (camera topics come per camera: :func:`detections_topic`, :func:`image_topic`)."""
    return list(_SCHEMAS)


def schema_for(topic: str) -> tuple[str, dict[str, Any]]:
    """``(schema name, JSON Schema)`` of a topic; :class:`PayloadError` for an unknown topic."""
    if topic in _SCHEMAS:
        return _SCHEMAS[topic]
    m = _CAMERA.match(topic)
    if m:
        return _DETECTIONS if m.group(2) == "detections" else _COMPRESSED_IMAGE
    raise PayloadError(f"unknown topic {topic!r}: known are {', '.join(_SCHEMAS)} and /cameras/<name>/(detections|image)")


def required_fields(topic: str) -> list[str]:
    """Fields every message of ``topic`` must carry."""
    schema = schema_for(topic)[1]
    return list(schema.get("required", ()))
