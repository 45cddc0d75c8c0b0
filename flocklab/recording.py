"""Recording from the command line's runs: manifests, the scenario back from a manifest, and the
synthetic camera frames of a simulated run (the composition of :mod:`recordings` with
:mod:`vision`'s renderer, which :mod:`recordings` may not import).

A simulated run names its robots ``1..N`` (row ``k`` is id ``k + 1``), the ids of the built-in
marker set, so its frames, its poses and a re-tracking of its frames agree on who is who.
"""

from __future__ import annotations

import dataclasses
import enum
import sys
import tomllib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from calibration.camera import CameraModel
from calibration.files import CalibrationMeta, format_camera
from control.noise import MeasurementNoise
from control.olfati import OlfatiParams
from control.params import NSBParams
from control.simulator import RunSummary, Tick
from control.vehicles import HeadingMode
from flocklab import __version__
from flocklab import scenario as scen
from recordings import Recorder, build_manifest
from recordings.from_sim import SimContext, record_sim_tick
from recordings.from_tracker import TrackEvents, record_track_tick
from recordings.images import DEFAULT_JPEG_QUALITY, compressed_image, encode_jpeg
from recordings.reader import RunLog
from recordings.replay import RecontrolReport, compare_commands, recontrol
from recordings.schema import image_topic
from vision.degrade import Degradations
from vision.frames import Frame
from vision.marker_files import default_markers_dict
from vision.markers import default_markers
from vision.poses import PoseSet
from vision.render import Renderer
from vision.rig import synthetic_rig
from vision.tracker import CameraTick
from robots.model import KheperaModel
from vision.scene import Scene

def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def scenario_config(sc: scen.Scenario) -> dict[str, Any]:
    """The scenario as JSON data (every field; floats exact), for the manifest."""
    return _plain(dataclasses.asdict(sc))


def scenario_from_config(config: dict[str, Any]) -> scen.Scenario:
    """Inverse of :func:`scenario_config`: the scenario a simulated run was recorded with."""
    c = dict(config)

    def vec(v: Any) -> tuple[float, ...] | None:
        return None if v is None else tuple(float(x) for x in v)

    c["start_centre"] = vec(c["start_centre"])
    c["rendezvous"] = vec(c["rendezvous"])
    c["rendezvous_velocity"] = vec(c["rendezvous_velocity"])
    c["obstacles"] = tuple(scen.Obstacle(tuple(o["centre"]), o["radius"]) for o in c["obstacles"])
    c["heading"] = HeadingMode(c["heading"])
    c["robot"] = KheperaModel(**c["robot"])
    c["noise"] = MeasurementNoise(**c["noise"])
    c["nsb"] = NSBParams(**c["nsb"])
    c["olfati"] = OlfatiParams(**c["olfati"])
    return scen.Scenario(**c)


def recontrol_simulation(run: RunLog, sc: scen.Scenario | None = None) -> RecontrolReport:
    """Feed a simulated run's recorded poses through the controller and vehicle of its scenario
    (the manifest's, or ``sc``: new settings) and compare the commands with the recorded ones.

    Raises
    ------
    KeyError, TypeError, ValueError
        The manifest carries no loadable ``config.scenario`` (and no ``sc`` was given).
    recordings.errors.ReplayError
        The run lacks what a re-control needs (poses and commands every tick).
    """
    if sc is None:
        sc = scenario_from_config(run.manifest["config"]["scenario"])
    mission = sc.make_mission()
    return compare_commands(recontrol(run, sc.make_controller(), sc.make_vehicle(), dt=sc.dt,
                                      rendezvous=mission.rendezvous, obstacles=mission.obstacles), run)


def sim_context(sc: scen.Scenario) -> SimContext:
    """What the recorder needs to name and complete a simulated run's ticks."""
    mission = sc.make_mission()
    half = sc.start_side / 2
    cx, cy = sc.start_centre[0], sc.start_centre[1]
    return SimContext(
        r=sc.r, ids=range(1, sc.agents + 1),
        rendezvous=mission.rendezvous, obstacles=mission.obstacles,
        obstacle_radii=[ob.radius for ob in sc.obstacles], bounds=(cx - half, cy - half, cx + half, cy + half),
        age=sc.noise.delay_ticks * sc.dt,
    )


class SimFrames:
    """Renders a simulated run's true state through the synthetic two-camera rig, as JPEG messages.

    Parameters
    ----------
    sc:
        The scenario (2-D, at most 30 robots: the built-in marker set).
    every:
        Render every this many ticks (tick 0 included).
    degrade:
        Camera degradations (``Degradations.realistic()`` by default), drawn from ``seed``.
    jpeg_quality:
        OpenCV JPEG quality of the recorded frames.
    """

    def __init__(self, sc: scen.Scenario, every: int, *, degrade: Degradations | None = None,
                 jpeg_quality: int = DEFAULT_JPEG_QUALITY) -> None:
        if sc.dim != 2:
            raise ValueError("frames need a 2-D scenario (the cameras look at the floor)")
        if not 1 <= sc.agents <= 30:
            raise ValueError(f"frames need 1..30 robots (the built-in markers), got {sc.agents}")
        if every < 1:
            raise ValueError(f"frames every {every} ticks: must be >= 1")
        self.every = every
        self.markers = default_markers(sc.agents)
        self.cameras = synthetic_rig()
        self.renderer = Renderer(self.markers, rng=sc.seed)
        self.degrade = Degradations.realistic() if degrade is None else degrade
        self.quality = jpeg_quality
        self.rng = np.random.default_rng([sc.seed, 1])
        self.obstacles = np.array([[ob.centre[0], ob.centre[1], ob.radius] for ob in sc.obstacles],
                                  dtype=float).reshape(-1, 3)
        self.ids = np.arange(1, sc.agents + 1)

    @property
    def names(self) -> list[str]:
        """Camera names, in rig order."""
        return [c.name for c in self.cameras]

    def messages(self, tick: Tick) -> list[tuple[str, dict[str, Any]]]:
        """The frames of ``tick`` (none between every ``every``-th tick)."""
        if tick.step % self.every:
            return []
        scene = Scene(tick.t, self.ids, tick.positions, tick.headings, obstacles=self.obstacles)
        out = []
        for cam in self.cameras:
            frame = self.renderer.render(cam, scene, self.degrade, rng=self.rng)
            out.append((image_topic(cam.name), compressed_image(encode_jpeg(frame.image, self.quality),
                                                                  stamp=tick.t, frame_id=cam.name)))
        return out


def sim_manifest(sc: scen.Scenario, *, frames: SimFrames | None, argv: Sequence[str] | None = None,
                 start_time: str | None = None) -> dict[str, Any]:
    """The manifest of a simulated run."""
    return build_manifest(
        "sim", software_version=__version__, config={"scenario": scenario_config(sc),
                                                     "frames_every": None if frames is None else frames.every},
        markers=default_markers_dict(sc.agents) if frames is not None else None,
        robots=range(1, sc.agents + 1), robot_model=dataclasses.asdict(sc.robot),
        cameras=frames.names if frames is not None else (),
        calibration={} if frames is None else calibration_texts(frames.cameras), seeds={"scenario": sc.seed}, command_line=sys.argv if argv is None else argv,
        start_time=start_time,
    )


def record_simulation(
    sc: scen.Scenario,
    path: str | Path,
    *,
    overwrite: bool = False,
    frames_every: int | None = None,
    argv: Sequence[str] | None = None,
    start_time: str | None = None,
    progress: Any = None,
    jpeg_quality: int = DEFAULT_JPEG_QUALITY,
    on_tick: Callable[[Tick], None] | None = None,
) -> RunSummary:
    """Simulate ``sc`` and record every tick to ``path`` (frames every ``frames_every`` ticks);
    ``on_tick`` also receives every tick, after it is recorded."""
    frames = None if frames_every is None else SimFrames(sc, frames_every, jpeg_quality=jpeg_quality)
    ctx = sim_context(sc)
    with Recorder(path, manifest=sim_manifest(sc, frames=frames, argv=argv, start_time=start_time),
                  overwrite=overwrite) as rec:
        def record_tick(tick: Tick) -> None:
            record_sim_tick(rec, tick, ctx, frames.messages(tick) if frames is not None else ())
            if on_tick is not None:
                on_tick(tick)

        return scen.simulate_scenario(sc, progress=progress, on_tick=record_tick)


class FrameTap:
    """A frame source that passes another's frames through and keeps the last one (for the recorder).

    Parameters
    ----------
    source:
        Any :class:`vision.sources.FrameSource`.
    """

    def __init__(self, source: Any) -> None:
        self.source = source
        self.camera = getattr(source, "camera", "")
        self.last: Frame | None = None

    def read(self) -> Frame | None:
        """The source's next frame (also kept in :attr:`last`)."""
        self.last = self.source.read()
        return self.last

    def close(self) -> None:
        """Close the source."""
        self.source.close()

    def __enter__(self) -> FrameTap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame


def calibration_texts(cameras: Sequence[CameraModel], files: Sequence[Path] | None = None) -> dict[str, str]:
    """Camera name -> calibration file text: the files' own text when given (one per camera), else
    the models written as calibration files (undated, so a run's bytes do not depend on the day)."""
    if files:
        return {c.name: Path(f).read_text(encoding="utf-8") for c, f in zip(cameras, files, strict=True)}
    return {c.name: format_camera(c, CalibrationMeta(date=None, notes="as used by this run")) for c in cameras}


def track_manifest(*, config: dict[str, Any], cameras: Sequence[CameraModel], markers: dict[str, Any] | None,
                   robots: Sequence[int], seeds: dict[str, int | None], calibration_files: Sequence[Path] | None = None,
                   argv: Sequence[str] | None = None) -> dict[str, Any]:
    """The manifest of a ``flocklab track`` run: the calibration of every camera as file text."""
    return build_manifest(
        "track", software_version=__version__, config=config,
        calibration=calibration_texts(cameras, calibration_files), markers=markers, robots=robots,
        robot_model=dataclasses.asdict(KheperaModel()),
        cameras=[c.name for c in cameras], seeds=seeds, command_line=sys.argv if argv is None else argv,
    )


def markers_document(path: Path | None, n_default: int) -> dict[str, Any]:
    """The marker configuration as plain data: the TOML file's content, or the built-in set's."""
    if path is None:
        return default_markers_dict(n_default)
    with open(path, "rb") as f:
        return tomllib.load(f)


class TrackRecording:
    """The run log of a ``flocklab track`` run: poses, detections and events each tick, the true
    scene when the frames are rendered, frames every ``frames_every`` ticks (the sources are
    wrapped in :class:`FrameTap` s)."""

    def __init__(self, path: Path, manifest: dict[str, Any], *, overwrite: bool = False,
                 frames_every: int | None = None) -> None:
        self.rec = Recorder(path, manifest=manifest, overwrite=overwrite)
        self.frames_every = frames_every
        self.events = TrackEvents()
        self.taps: list[FrameTap] = []

    def tap(self, sources: Sequence[Any]) -> list[Any]:
        """The sources to hand the tracker, tapped: the recorder sees their frames (and truth)."""
        self.taps = [FrameTap(s) for s in sources]
        return list(self.taps)

    def record(self, tick: int, poses: PoseSet, cameras: Sequence[CameraTick]) -> None:
        """Log tick ``tick`` and end it (with the true scene when the frames carry their truth)."""
        last = [t.last for t in self.taps]
        frames = last if self.frames_every and tick % self.frames_every == 0 else []
        truth = next((f.truth for f in last if f is not None and f.truth is not None), None)
        record_track_tick(self.rec, tick, poses, cameras, self.events, frames=frames, truth=truth)

    def close(self) -> None:
        """Close the run log."""
        self.rec.close()
