"""The lab loop's run log: every vision tick's messages, the manifest, and re-control of a loop run.

Per vision tick (topics in :mod:`recordings.schema`): the tracker's ``/poses`` and each camera's
detections, ``/scene`` (the true state when the world is emulated, else the tracked one),
``/control/inputs`` (what the controllers were given), ``/control/local_views``,
``/control/tasks``, ``/control/commands`` (desired velocity, (v, omega) and the wheel speeds),
``/robots/links``, ``/metrics``, ``/events`` and the camera frames every ``frames_every`` ticks.

Re-control (:func:`recontrol_loop`) rebuilds the per-robot controllers and the vehicle from the
manifest's ``config.loop`` and feeds them each tick's ``/control/inputs`` with the carried wheel
rounding error, and compares (v, omega) and the wheel speeds with ``/control/commands`` bit for bit.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from control.interface import Obstacles, Rendezvous
from control.metrics import FlockMetrics
from control.params import NSBParams
from control.vehicles import HeadingMode, Unicycle, Vehicle
from flocklab import __version__
from flocklab.lab_control import ControlInput, ControlStep, LocalControl
from flocklab.loop import LoopSettings
from recordings import Recorder, build_manifest, schema
from recordings.errors import ReplayError
from recordings.from_control import commands_payload, links_payload, local_views_payload, metrics_payload, tasks_payload
from recordings.from_tracker import TrackEvents, detections_payload, frame_payload, poses_payload
from recordings.reader import RunLog
from recordings.replay import RecontrolReport, RecontrolTick, compare_commands
from robots.model import KheperaModel
from vision.frames import Frame
from vision.poses import PoseSet
from vision.tracker import CameraTick

_HEALTH = {"ok": "ok", "degraded": "late", "lost": "lost"}


# ---------------------------------------------------------------------- configuration as data

def vehicle_config(vehicle: Vehicle) -> dict[str, Any]:
    """The unicycle and its robot model as JSON data (floats exact)."""
    if not isinstance(vehicle, Unicycle) or not isinstance(vehicle.plant, KheperaModel):
        raise TypeError(f"the lab loop drives unicycles over robots.KheperaModel, got {vehicle!r}")
    return {"kind": "unicycle", "mode": vehicle.mode.value, "look_ahead": vehicle.look_ahead,
            "heading_gain": vehicle.heading_gain, "reverse": vehicle.reverse, "dither": vehicle.dither,
            "robot": dataclasses.asdict(vehicle.plant)}


def vehicle_from_config(c: dict[str, Any]) -> Unicycle:
    """Inverse of :func:`vehicle_config`."""
    return Unicycle(KheperaModel(**c["robot"]), HeadingMode(c["mode"]), c["look_ahead"], c["heading_gain"],
                    reverse=c["reverse"], dither=c["dither"])


def loop_config(settings: LoopSettings, vehicle: Vehicle) -> dict[str, Any]:
    """``config.loop`` of the manifest: what re-control needs, and the loop's rates and limits."""
    rv = settings.rendezvous
    ob = settings.obstacles
    return {
        "robot_ids": [int(i) for i in settings.robot_ids],
        "nsb": dataclasses.asdict(settings.nsb),
        "rendezvous": None if rv is None else {
            "position": np.asarray(rv.position, dtype=float).tolist(),
            "velocity": None if rv.velocity is None else np.asarray(rv.velocity, dtype=float).tolist()},
        "obstacles": None if ob is None else {"positions": np.asarray(ob.positions, dtype=float).tolist(),
                                              "clearance": np.asarray(ob.clearance, dtype=float).tolist()},
        "obstacle_radii": None if settings.obstacle_radii is None else list(settings.obstacle_radii),
        "vehicle": vehicle_config(vehicle),
        "vision_period": settings.vision_period, "command_period": settings.command_period,
        "stale_after": settings.stale_after, "duration": settings.duration, "dry_run": settings.dry_run,
        "frames_every": settings.frames_every,
    }


def control_from_config(c: dict[str, Any]) -> LocalControl:
    """The per-robot controllers and the vehicle of a recorded loop run's ``config.loop``."""
    rv = c["rendezvous"]
    ob = c["obstacles"]
    rendezvous = None if rv is None else Rendezvous(
        np.array(rv["position"], dtype=float), None if rv["velocity"] is None else np.array(rv["velocity"], dtype=float))
    obstacles = None if ob is None else Obstacles(np.array(ob["positions"], dtype=float).reshape(-1, 2),
                                                  np.array(ob["clearance"], dtype=float))
    return LocalControl(c["robot_ids"], NSBParams(**c["nsb"]), vehicle_from_config(c["vehicle"]),
                        rendezvous=rendezvous, obstacles=obstacles)


def loop_manifest(command: str, settings: LoopSettings, vehicle: Vehicle, *, cameras: Sequence[str],
                  calibration: dict[str, str] | None = None, markers: dict[str, Any] | None = None,
                  extra: dict[str, Any] | None = None, seeds: dict[str, int | None] | None = None,
                  argv: Sequence[str] | None = None, start_time: str | None = None) -> dict[str, Any]:
    """The manifest of a loop run (``demo`` or ``run``): ``config.loop`` plus the caller's ``extra``."""
    plant = vehicle.plant if isinstance(vehicle, Unicycle) else None
    return build_manifest(
        command, software_version=__version__, config={"loop": loop_config(settings, vehicle), **(extra or {})},
        calibration=calibration, markers=markers, robots=settings.robot_ids,
        robot_model=None if plant is None else dataclasses.asdict(plant), cameras=cameras, seeds=seeds,
        command_line=sys.argv if argv is None else argv, start_time=start_time)


# ---------------------------------------------------------------------- writing

class LoopRecording:
    """The run log of a loop run.

    Parameters
    ----------
    path:
        The ``.mcap`` file.
    manifest:
        From :func:`loop_manifest`.
    settings:
        The loop's settings (mission for the scene, ``frames_every``).
    overwrite:
        Replace an existing file.
    bounds:
        ``(xmin, ymin, xmax, ymax)`` of the arena, m, for the scene.
    jpeg_quality:
        Quality of the recorded frames.
    """

    def __init__(self, path: str | Path, manifest: dict[str, Any], settings: LoopSettings, *,
                 overwrite: bool = False, bounds: tuple[float, float, float, float] | None = None,
                 jpeg_quality: int = 90) -> None:
        self.path = Path(path)
        self.settings = settings
        self.bounds = bounds
        self.quality = jpeg_quality
        self.rec = Recorder(self.path, manifest=manifest, overwrite=overwrite)
        self.track_events = TrackEvents()
        self._confirmed: list[int] | None = None
        ob = settings.obstacles
        self._obstacles: list[dict[str, float]] = []
        if ob is not None:
            radii = settings.obstacle_radii
            for k, (c, d_o) in enumerate(zip(np.asarray(ob.positions).tolist(), np.asarray(ob.clearance).tolist(),
                                             strict=True)):
                self._obstacles.append({"x": c[0], "y": c[1], "radius": float(radii[k]) if radii else d_o,
                                        "clearance": d_o})

    def _links(self, ids: np.ndarray, health: Sequence[Any]) -> dict[str, Any] | None:
        if len(health) != len(ids):
            return None
        confirmed = [h.commands_confirmed for h in health]
        before = self._confirmed if self._confirmed is not None else [0] * len(confirmed)
        self._confirmed = confirmed
        replied = [c > b for c, b in zip(confirmed, before, strict=True)]
        latency = [h.rtt_last if r else None for h, r in zip(health, replied, strict=True)]
        return links_payload(ids, replied, latency, [_HEALTH.get(h.state, h.state) for h in health])

    def record_tick(self, tick: int, t: float, *, poses: PoseSet, cameras: Sequence[CameraTick],
                    frames: Sequence[Frame | None], inputs: ControlInput, step: ControlStep, fleet_ids: np.ndarray,
                    health: Sequence[Any], metrics_positions: np.ndarray, metrics: FlockMetrics | None,
                    truth: tuple[np.ndarray, np.ndarray, np.ndarray] | None, events: Sequence[dict[str, Any]],
                    sent: bool) -> None:
        """Log every message of vision tick ``tick`` at run-clock time ``t`` (s) and end it."""
        t = max(0.0, float(t))
        s = self.settings

        def log(topic: str, payload: dict[str, Any]) -> None:
            self.rec.log(topic, payload, tick=tick, t=t)

        log(schema.POSES, poses_payload(poses))
        for cam in cameras:
            log(schema.detections_topic(cam.camera), detections_payload(cam))
        if truth is not None:
            sid, sxy, sth = truth
            scene_ids, sxy, sth = [int(i) for i in sid], np.asarray(sxy, dtype=float), np.asarray(sth, dtype=float)
        else:
            scene_ids, sxy, sth = [int(i) for i in inputs.ids], inputs.xy, inputs.theta
        log(schema.SCENE, {"truth": truth is not None, "ids": scene_ids, "x": sxy[:, 0].tolist(),
                           "y": sxy[:, 1].tolist(), "theta": sth.tolist(), "obstacles": self._obstacles,
                           "rendezvous": None if s.rendezvous is None else s.rendezvous.at(t)[0].tolist(),
                           "bounds": None if self.bounds is None else [float(b) for b in self.bounds]})
        log(schema.CONTROL_INPUTS, inputs.to_payload())
        log(schema.LOCAL_VIEWS, local_views_payload(inputs.ids, inputs.xy, s.r, pairs=step.pairs))
        log(schema.TASKS, tasks_payload(inputs.ids, step.tasks, step.targets, step.task_velocities))
        log(schema.COMMANDS, commands_payload(fleet_ids, step.velocity, step.command, wheels=step.wheels, sent=sent))
        links = self._links(fleet_ids, health)
        if links is not None:
            log(schema.LINKS, links)
        if metrics is not None and len(metrics_positions):
            mids = scene_ids if truth is not None else [int(i) for i in inputs.ids[inputs.active]]
            log(schema.METRICS, metrics_payload(mids, metrics_positions, metrics))
        if s.frames_every and tick % s.frames_every == 0:
            for frame in frames:
                if frame is not None:
                    log(schema.image_topic(frame.camera), frame_payload(frame, self.quality))
        tracker_events = [e for e in self.track_events.events(poses) if e["kind"] != "camera"]
        for event in (*events, *tracker_events):
            log(schema.EVENTS, event)
        self.rec.end_tick(tick, t)

    def close(self, tick: int, t: float, events: Sequence[dict[str, Any]] = ()) -> None:
        """Log the final ``events`` (the stop) as tick ``tick`` and close the file."""
        t = max(0.0, float(t))
        for event in events:
            self.rec.log(schema.EVENTS, event, tick=tick, t=t)
        self.rec.end_tick(tick, t)
        self.rec.close()


# ---------------------------------------------------------------------- re-control

def _recontrol(run: RunLog, control: LocalControl) -> Iterator[RecontrolTick]:
    n = len(control.fleet_ids)
    carry = np.zeros((n, 2))
    for tick, t, msgs in run.ticks(topics=(schema.CONTROL_INPUTS, schema.COMMANDS)):
        if schema.COMMANDS not in msgs:
            continue  # the final tick holds only the stop's events
        if schema.CONTROL_INPUTS not in msgs:
            raise ReplayError(f"{run.path}: tick {tick} has commands but no {schema.CONTROL_INPUTS}")
        commands = msgs[schema.COMMANDS][0]
        step = control.step(ControlInput.from_payload(msgs[schema.CONTROL_INPUTS][0]), carry)
        carry = step.carry
        replayed = np.hstack([step.command, step.wheels.astype(float)])
        recorded = np.hstack([np.array(commands["command"], dtype=float).reshape(n, -1),
                              np.array(commands["wheels"], dtype=float).reshape(n, -1)])
        yield RecontrolTick(tick, t, tuple(int(i) for i in commands["ids"]), step.velocity, replayed, recorded)


def recontrol_loop(run: RunLog, control: LocalControl | None = None) -> RecontrolReport:
    """Feed a loop run's ``/control/inputs`` through its controllers and vehicle (the manifest's
    ``config.loop``, or ``control``: new settings) and compare (v, omega) and wheel speeds with the
    recorded ``/control/commands``.

    Raises
    ------
    KeyError
        The manifest has no ``config.loop`` (not a loop run) and no ``control`` was given.
    recordings.errors.ReplayError
        A tick with commands lacks its inputs.
    """
    if control is None:
        control = control_from_config(run.manifest["config"]["loop"])
    return compare_commands(_recontrol(run, control), run)
