"""An experiment: cameras, markers, robots, controller, mission, rates, limits, links, recording
and viewer, as one frozen configuration validated before anything moves.

:func:`flocklab.experiment_file.load_experiment` reads it from a TOML file (the format is in
``docs/experiments.md``; shipped examples in ``flocklab/experiments/``). Units are SI: metres,
seconds, radians (fields of the file whose name ends in ``_deg`` are degrees). Positions are in
the world frame of the camera calibration (``docs/frames-and-units.md``), on the floor plane.

>>> from flocklab.experiment_file import load_experiment
>>> exp = load_experiment("demo-7")
>>> exp.robot_kind, len(exp.robots), [c.source for c in exp.cameras]
('emulated', 7, ['synthetic', 'synthetic'])
>>> exp.controller.nsb.lambda_lattice, exp.rates.vision, exp.rates.commands
(0.3, 0.1, 0.08)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from calibration.camera import CameraModel
from control.errors import ConfigError
from control.interface import FleetController, Obstacles, Rendezvous
from control.olfati import OlfatiParams, OlfatiSaberController
from control.params import NSBParams
from control.simulator import Mission
from control.vehicles import HeadingMode, Unicycle
from recordings.rerun_sinks import DEFAULT_PORT, ViewerTarget
from robots.fleet import FleetConfig
from robots.link import KheperaConfig
from robots.model import KheperaModel
from vision.markers import MarkerConfig

__all__ = [
    "CAMERA_SOURCES",
    "CONTROLLERS",
    "ROBOT_KINDS",
    "CameraSpec",
    "ControllerSpec",
    "Experiment",
    "ExperimentError",
    "ObstacleSpec",
    "Rates",
    "RecordingSpec",
    "RobotSpec",
    "StartSpec",
    "ViewerSpec",
    "plain_data",
]

CAMERA_SOURCES = ("device", "file", "synthetic")
ROBOT_KINDS = ("port", "emulated", "simulated")
CONTROLLERS = ("nsb", "olfati")


class ExperimentError(ConfigError):
    """An experiment file that cannot be run; the message names the file and the field."""


@dataclass(frozen=True)
class CameraSpec:
    """One camera of the experiment.

    Attributes
    ----------
    name:
        The camera's name (on its frames, in the recording).
    source:
        ``"device"`` (a live camera), ``"file"`` (an image folder, a video or a dataset folder
        written by ``flocklab render``) or ``"synthetic"`` (frames rendered from the emulated world).
    device:
        V4L2 index or device path (``source = "device"``).
    file:
        The image folder, video or dataset folder (``source = "file"``), resolved against the
        experiment file's folder.
    calibration:
        The calibration file (resolved like ``file``); ``None`` for a synthetic camera of the
        built-in rig or a dataset's camera (its own calibration).
    model:
        The loaded calibration, with the camera's pose in the world frame.
    exposure, white_balance:
        Fixed exposure (driver units) and white balance (K) of a device, ``None`` = automatic off only.
    exposure_s, latency_s:
        Exposure time and delivery latency of a device, seconds (frame timestamps are corrected).
    """

    name: str
    source: str
    model: CameraModel = field(compare=False, repr=False)
    device: int | str | None = None
    file: Path | None = None
    calibration: Path | None = None
    exposure: float | None = None
    white_balance: float | None = None
    exposure_s: float = 0.0
    latency_s: float = 0.0

    @property
    def dataset(self) -> bool:
        """Whether ``file`` is a dataset folder (it holds a ``rig.yaml``)."""
        return self.file is not None and (self.file / "rig.yaml").is_file()

    def describe(self) -> str:
        """One line for ``flocklab run --check``."""
        where = {"device": f"device {self.device}", "file": f"file {self.file}",
                 "synthetic": "synthetic frames"}[self.source]
        calib = str(self.calibration) if self.calibration else "built-in"
        return f"{self.name}: {where}, calibration {calib}, {self.model.image_size[0]}x{self.model.image_size[1]} px"


@dataclass(frozen=True)
class RobotSpec:
    """One robot: its marker id and how it is reached.

    ``kind`` is ``"port"`` (a serial device path or pyserial URL in ``port``), ``"emulated"``
    (an emulated Khepera II on a pseudo-terminal, driven through the real driver) or
    ``"simulated"`` (the robot model moved directly, no serial link).
    """

    id: int
    kind: str
    port: str | None = None

    def describe(self) -> str:
        """One line for ``flocklab run --check``."""
        return f"robot {self.id}: {self.port if self.kind == 'port' else self.kind}"


@dataclass(frozen=True)
class ControllerSpec:
    """The flocking controller and the unicycle heading controller.

    Attributes
    ----------
    kind:
        ``"nsb"`` (the paper) or ``"olfati"`` (Olfati-Saber's Algorithm 2).
    nsb, olfati:
        Their parameters, ``d`` and ``r`` (m) shared (``olfati.period`` is the command period).
    heading, look_ahead, heading_gain, dither:
        How a desired velocity becomes ``(v, omega)`` (:class:`control.vehicles.Unicycle`):
        mode, look-ahead distance (m), turn-in-place gain (1/s), wheel-speed error feedback.
    """

    kind: str = "nsb"
    nsb: NSBParams = field(default_factory=NSBParams)
    olfati: OlfatiParams = field(default_factory=OlfatiParams)
    heading: HeadingMode = HeadingMode.LOOK_AHEAD
    look_ahead: float = 0.03
    heading_gain: float = 3.0
    dither: bool = True

    @property
    def d(self) -> float:
        """Lattice scale, m."""
        return self.nsb.d

    @property
    def r(self) -> float:
        """Interaction range, m."""
        return self.nsb.r

    def make(self) -> FleetController:
        """A fresh fleet controller of this kind."""
        if self.kind == "olfati":
            return OlfatiSaberController(self.olfati)
        from control.fleet import NSBFleetController

        return NSBFleetController(self.nsb)


@dataclass(frozen=True)
class ObstacleSpec:
    """A circular obstacle on the floor: centre (m), radius (m) and the margin (m) a robot centre
    keeps beyond the radius."""

    centre: tuple[float, float]
    radius: float
    margin: float = 0.08


@dataclass(frozen=True)
class Rates:
    """Periods of the loop, seconds: vision (a tracker tick), commands (a driver tick), and the age
    after which a robot's pose is stale and the robot is stopped until it is seen again."""

    vision: float = 0.1
    commands: float = 0.08
    stale_after: float = 0.3


@dataclass(frozen=True)
class StartSpec:
    """Where emulated and simulated robots start: a random placement in a square of ``side`` (m)
    around ``centre`` (m), ``min_spacing`` (m) apart, connected within ``reach`` (m) if set."""

    side: float = 0.7
    centre: tuple[float, float] = (0.0, 0.0)
    min_spacing: float = 0.08
    reach: float | None = None


@dataclass(frozen=True)
class RecordingSpec:
    """Where the run log goes: ``path`` (``{name}`` and ``{time}`` are replaced; relative to the
    working folder), camera frames every ``frames_every`` vision ticks (0: none), and whether an
    existing file is replaced. ``path = None``: no recording."""

    path: str | None = None
    frames_every: int = 0
    overwrite: bool = False

    def resolved(self, name: str, now: datetime | None = None) -> Path | None:
        """The recording's path for experiment ``name`` started at ``now`` (UTC)."""
        if self.path is None:
            return None
        stamp = (now or datetime.now(timezone.utc)).strftime("%Y%m%d-%H%M%S")
        return Path(self.path.replace("{name}", name).replace("{time}", stamp))


@dataclass(frozen=True)
class ViewerSpec:
    """The rerun viewer: at most one of ``save`` (an ``.rrd`` path), ``spawn``, ``serve`` (on
    ``host:port``)."""

    save: Path | None = None
    spawn: bool = False
    serve: bool = False
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT

    def target(self, *, overwrite: bool = False) -> ViewerTarget | None:
        """The rerun target, or ``None`` when no viewer is asked for."""
        if self.save is None and not self.spawn and not self.serve:
            return None
        return ViewerTarget(save=self.save, spawn=self.spawn, serve=self.serve, host=self.host,
                            port=self.port, overwrite=overwrite)


@dataclass(frozen=True)
class Experiment:
    """A whole experiment, validated (see :func:`flocklab.experiment_file.load_experiment`).

    Attributes
    ----------
    path:
        The file it came from (named in every message).
    name, description, seed:
        Identification and the seed of everything random (start placement, synthetic frames).
    duration:
        Seconds to run, or ``None`` to run until Ctrl-C.
    cameras, markers, markers_file:
        The cameras, the marker set and its file (``None``: the built-in set).
    robots:
        The robots, all of one kind (:attr:`robot_kind`).
    controller, rendezvous, rendezvous_velocity, obstacles:
        The controller and the mission: rendez-vous point (m) and its velocity (m/s), or ``None``.
    rates, start:
        Loop periods; the start of emulated or simulated robots.
    table:
        ``(length along X, width along Y)`` of the table the synthetic cameras render, metres,
        centred on the world origin (``None`` unless the cameras are synthetic).
    link, fleet:
        The driver's settings (serial framing, timeouts, the robot model with its limits) and the
        fleet's (command period, watchdog, lost-after, stop timeout).
    recording, viewer:
        Outputs.
    """

    path: Path
    name: str
    cameras: tuple[CameraSpec, ...]
    markers: MarkerConfig = field(compare=False, repr=False)
    robots: tuple[RobotSpec, ...]
    description: str = ""
    seed: int = 0
    duration: float | None = None
    markers_file: Path | None = None
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    rendezvous: tuple[float, float] | None = (0.0, 0.0)
    rendezvous_velocity: tuple[float, float] | None = None
    obstacles: tuple[ObstacleSpec, ...] = ()
    rates: Rates = field(default_factory=Rates)
    start: StartSpec = field(default_factory=StartSpec)
    table: tuple[float, float] | None = None
    link: KheperaConfig = field(default_factory=KheperaConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    recording: RecordingSpec = field(default_factory=RecordingSpec)
    viewer: ViewerSpec = field(default_factory=ViewerSpec)

    @property
    def robot_kind(self) -> str:
        """``"port"``, ``"emulated"`` or ``"simulated"``: every robot's."""
        return self.robots[0].kind

    @property
    def robot_ids(self) -> np.ndarray:
        """Marker ids of the robots, in file order, shape (N,) int64."""
        return np.array([r.id for r in self.robots], dtype=np.int64)

    @property
    def ports(self) -> tuple[str, ...]:
        """Serial ports of the robots (empty unless :attr:`robot_kind` is ``"port"``)."""
        return tuple(r.port for r in self.robots if r.port is not None)

    @property
    def model(self) -> KheperaModel:
        """The robot model: geometry, units and limits."""
        return self.link.model

    def mission(self) -> Mission:
        """Mission of the controllers (period: the command period)."""
        rv = None
        if self.rendezvous is not None:
            velocity = None if self.rendezvous_velocity is None else np.array(self.rendezvous_velocity)
            rv = Rendezvous(np.array(self.rendezvous, dtype=float), velocity)
        obstacles = Obstacles.none(2)
        if self.obstacles:
            obstacles = Obstacles(np.array([ob.centre for ob in self.obstacles], dtype=float),
                                  np.array([ob.radius + ob.margin for ob in self.obstacles]))
        return Mission(d=self.controller.d, r=self.controller.r, dt=self.rates.commands,
                       rendezvous=rv, obstacles=obstacles)

    def vehicle(self) -> Unicycle:
        """The heading controller that turns desired velocities into ``(v, omega)``."""
        c = self.controller
        return Unicycle(self.model, c.heading, c.look_ahead, c.heading_gain, dither=c.dither)

    def to_dict(self) -> dict[str, Any]:
        """The experiment as JSON data (paths as strings; the loaded calibrations and markers,
        which are files of their own, left out), for a recording's manifest."""
        return plain_data(self)

    def describe(self, *, record: Path | None = None) -> str:
        """What would run, for ``flocklab run --check`` (several lines)."""
        c, rt = self.controller, self.rates
        lines = [f"experiment {self.name} ({self.path})" + (f": {self.description}" if self.description else ""),
                 f"  duration {'until Ctrl-C' if self.duration is None else f'{self.duration:g} s'}, seed {self.seed}",
                 f"  cameras ({len(self.cameras)}):"]
        lines += [f"    {cam.describe()}" for cam in self.cameras]
        if self.table is not None:
            lines.append(f"  table {self.table[0]:g} m x {self.table[1]:g} m (synthetic frames)")
        lines.append(f"  markers: {self.markers_file or 'built-in set'} (ids {', '.join(map(str, self.markers.ids.tolist()))})")
        if self.robot_kind == "port":
            lines.append(f"  robots ({len(self.robots)}, on serial ports):")
            lines += [f"    {r.describe()}" for r in self.robots]
        else:
            lines.append(f"  robots ({len(self.robots)}, {self.robot_kind}): ids {', '.join(map(str, self.robot_ids.tolist()))}")
        if self.robot_kind != "simulated":
            s = self.link.serial
            lines.append(f"  serial {s.baudrate} {s.bytesize}{s.parity}{s.stopbits}, reply timeout {self.link.reply_timeout:g} s, "
                         f"watchdog {self.fleet.watchdog_timeout:g} s, lost after {self.fleet.lost_after:g} s")
        gains = (f"lambda_lattice {c.nsb.lambda_lattice:g}, lambda_rendezvous {c.nsb.lambda_rendezvous:g}, "
                 f"lambda_obstacle {c.nsb.lambda_obstacle:g}") if c.kind == "nsb" else f"c1 {c.olfati.c1:g}"
        lines.append(f"  controller {c.kind}: d {c.d:g} m, r {c.r:g} m, {gains}; heading {c.heading.value}")
        rv = "none" if self.rendezvous is None else f"{list(self.rendezvous)} m" + (
            f" moving {list(self.rendezvous_velocity)} m/s" if self.rendezvous_velocity else "")
        lines.append(f"  rendez-vous {rv}; obstacles {len(self.obstacles)}")
        lines += [f"    centre {list(o.centre)} m, radius {o.radius:g} m, margin {o.margin:g} m" for o in self.obstacles]
        lines.append(f"  rates: vision {rt.vision:g} s, commands {rt.commands:g} s, stale after {rt.stale_after:g} s")
        m = self.model
        lines.append(f"  limits: v_max {m.v_max:g} m/s, omega_max {np.degrees(m.omega_max):g} deg/s, wheel base {m.wheel_base_m:g} m")
        path = record if record is not None else self.recording.resolved(self.name)
        lines.append(f"  recording: {path if path is not None else 'none'}"
                     + (f", frames every {self.recording.frames_every}" if path is not None and self.recording.frames_every else ""))
        target = self.viewer.target()
        lines.append(f"  viewer: {target.describe() if target is not None else 'none'}")
        return "\n".join(lines)


def plain_data(value: Any) -> Any:
    """Dataclasses (their compared fields), paths, enums and bytes of a configuration as JSON data."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain_data(getattr(value, f.name)) for f in dataclasses.fields(value) if f.compare}
    if isinstance(value, HeadingMode):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, bytes):
        return value.decode("ascii")
    if isinstance(value, list | tuple):
        return [plain_data(v) for v in value]
    return value
