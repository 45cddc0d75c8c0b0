"""From a validated :class:`flocklab.experiment.Experiment` to the lab loop's settings and parts:
frame sources for the cameras, the tracker, the vehicle, the robots' link.

Cameras on devices and files open through :mod:`vision.sources`; robots on ports through
:class:`robots.Fleet`. Emulated and simulated robots with synthetic cameras come from the demo rig
(:mod:`flocklab.demo_rig`), built from :func:`demo_scenario_of` with the file's own cameras, table,
markers, ids and link settings (:func:`rig_options`). :func:`probe` says, before anything opens,
which devices and ports are missing.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from flocklab.experiment import CameraSpec, Experiment, ExperimentError
from flocklab.loop import LoopSettings
from flocklab.scenario import Obstacle as ScenarioObstacle
from flocklab.scenario import Scenario
from vision.sources import FrameSource, ImageFolderSource, OpenCVDeviceSource, ReplaySource, VideoFileSource

__all__ = ["Missing", "demo_scenario_of", "loop_settings", "open_camera", "probe", "rig_options"]


def loop_settings(exp: Experiment, *, dry_run: bool = False, duration: float | None = None) -> LoopSettings:
    """The loop's settings for ``exp``; ``duration`` (s) overrides the file's."""
    mission = exp.mission()
    obstacles = mission.obstacles if exp.obstacles else None
    return LoopSettings(
        robot_ids=tuple(int(i) for i in exp.robot_ids), nsb=exp.controller.nsb,
        rendezvous=mission.rendezvous, obstacles=obstacles,
        obstacle_radii=tuple(o.radius for o in exp.obstacles) if exp.obstacles else None,
        vision_period=exp.rates.vision, command_period=exp.rates.commands,
        stale_after=exp.rates.stale_after, duration=exp.duration if duration is None else duration,
        dry_run=dry_run, frames_every=exp.recording.frames_every or None,
        collision_distance=exp.model.diameter_m, name=exp.name, seed=exp.seed,
    )


def open_camera(cam: CameraSpec, *, period: float, clock: Callable[[], float]) -> FrameSource:
    """The frame source of a device or file camera; image folders without timestamps are timed
    every ``period`` seconds. A device's frames are stamped on ``clock`` (the run clock's ``now``,
    seconds), the clock of the loop's deadlines and latencies. Raises
    :class:`vision.errors.SourceError` naming the device or file."""
    width, height = cam.model.image_size
    if cam.source == "device":
        return OpenCVDeviceSource(cam.device, width=width, height=height, camera=cam.name,
                                  exposure=cam.exposure, white_balance=cam.white_balance,
                                  exposure_s=cam.exposure_s, latency_s=cam.latency_s, clock=clock)
    if cam.source != "file" or cam.file is None:
        raise ValueError(f"camera {cam.name}: a {cam.source} camera has no frame source of its own")
    if cam.dataset:
        return ReplaySource(cam.file, cam.name)
    if cam.file.is_dir() or any(ch in cam.file.name for ch in "*?["):
        return ImageFolderSource(cam.file, camera=cam.name, period=period)
    return VideoFileSource(cam.file, camera=cam.name)


@dataclass(frozen=True)
class Missing:
    """A device or port of the experiment that is not there: what (``camera`` or ``robot``), its
    name or id, the path, why, and the file's field that names it."""

    what: str
    name: str
    path: str
    reason: str
    field: str = ""

    def __str__(self) -> str:
        return f"{self.what} {self.name}: {self.path} {self.reason}"


def _device_path(device: int | str) -> str:
    return f"/dev/video{device}" if isinstance(device, int) else device


def probe(exp: Experiment) -> list[Missing]:
    """Camera devices and robot ports that do not exist (without opening anything; URLs are not probed)."""
    missing = []
    for k, cam in enumerate(exp.cameras):
        if cam.source == "device" and cam.device is not None:
            path = _device_path(cam.device)
            if "://" not in path and not os.path.exists(path):  # URLs are not probed
                missing.append(Missing("camera", cam.name, path, "does not exist", f"cameras[{k}].device"))
    for k, robot in enumerate(exp.robots):
        if robot.port is None or "://" in robot.port:
            continue
        field = f"robots[{k}].port"
        if not os.path.exists(robot.port):
            missing.append(Missing("robot", str(robot.id), robot.port, "does not exist", field))
        elif not os.access(robot.port, os.R_OK | os.W_OK):
            missing.append(Missing("robot", str(robot.id), robot.port, "is not readable and writable by this user", field))
    return missing



def demo_scenario_of(exp: Experiment) -> Scenario:
    """The scenario :func:`flocklab.demo_rig.build_demo_rig` assembles an emulated or simulated
    experiment from: its robots, start, controller, heading controller, mission and robot model
    (the cameras, table, markers and link settings go to the rig as options: :func:`rig_options`)."""
    n = len(exp.robots)
    c = exp.controller
    margin = exp.obstacles[0].margin if exp.obstacles else 0.08
    return Scenario(
        name=exp.name, description=exp.description, agents=n, dim=2, vehicle="unicycle", controller="nsb",
        d=c.d, r=c.r, dt=exp.rates.commands, seed=exp.seed, start_side=exp.start.side,
        start_centre=exp.start.centre, min_spacing=exp.start.min_spacing, start_reach=exp.start.reach,
        rendezvous=exp.rendezvous, rendezvous_velocity=exp.rendezvous_velocity,
        obstacles=tuple(ScenarioObstacle(o.centre, o.radius) for o in exp.obstacles),
        obstacle_margin=margin if margin > 0 else 1e-9, heading=c.heading, look_ahead=c.look_ahead,
        heading_gain=c.heading_gain, dither=c.dither, robot=exp.model, nsb=c.nsb,
    )


def rig_options(exp: Experiment) -> dict[str, Any]:
    """The keyword options of :func:`flocklab.demo_rig.build_demo_rig` that carry the file's own
    settings: robot kind and ids, markers, the synthetic cameras' calibrations, the table, the
    driver's serial and link settings, the loop's periods and the stale age."""
    if exp.robot_kind == "port" or any(cam.source != "synthetic" for cam in exp.cameras):
        raise ExperimentError(f"{exp.path}: field 'robots': the demo rig runs emulated or simulated robots "
                              "seen by synthetic cameras")
    return {"robots": exp.robot_kind, "robot_ids": tuple(int(i) for i in exp.robot_ids), "markers": exp.markers,
            "cameras": tuple(cam.model for cam in exp.cameras), "table": exp.table, "fleet_config": exp.fleet,
            "vision_period": exp.rates.vision, "command_period": exp.rates.commands,
            "stale_after": exp.rates.stale_after}
