"""Recorded runs as sources: poses back through the controllers (re-control), frames back through
the tracker (re-tracking).

Re-control feeds each tick's recorded ``/poses`` (positions and headings exactly as the
controllers saw them: JSON keeps every float bit for bit, Python writes ``repr``) through a fleet
controller and a vehicle model, with the sensor velocities rebuilt as the simulator builds them
(finite differences of consecutive measured positions over ``dt``, zero at the first tick), and
compares the commands with the recorded ``/control/commands``. The caller builds the controller,
the vehicle and the mission from the run's manifest (``flocklab`` knows how).

Frames: :class:`RecordedFrameSource` is a :class:`vision.sources.FrameSource` over one camera's
``/cameras/<name>/image`` messages.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from types import TracebackType

import numpy as np

from control.interface import FleetController, Obstacles, Rendezvous
from control.vehicles import Vehicle
from recordings import schema
from recordings.errors import ReplayError
from recordings.images import decode_image, stamp_of
from recordings.reader import RunLog
from vision.frames import Frame


@dataclass(frozen=True)
class RecontrolTick:
    """One re-controlled tick.

    Attributes
    ----------
    tick, t:
        Tick index and time (s).
    ids:
        Robot ids of the rows.
    velocity:
        ``(N, l)`` controller velocity of the replay, m/s.
    command, recorded:
        ``(N, c)`` vehicle command of the replay and as recorded.
    """

    tick: int
    t: float
    ids: tuple[int, ...]
    velocity: np.ndarray
    command: np.ndarray
    recorded: np.ndarray

    @property
    def identical(self) -> bool:
        """Replayed and recorded commands are equal bit for bit."""
        return self.command.shape == self.recorded.shape and self.command.tobytes() == self.recorded.tobytes()


@dataclass(frozen=True)
class RecontrolReport:
    """The whole comparison: ``ticks`` replayed, ticks whose command differs, largest difference."""

    ticks: int
    mismatched: tuple[int, ...]
    max_abs_difference: float
    torn: str | None

    @property
    def identical(self) -> bool:
        """Every replayed command equals the recorded one bit for bit."""
        return not self.mismatched


def _measured(poses: dict) -> np.ndarray:
    cols = [poses["x"], poses["y"]] + ([poses["z"]] if "z" in poses else [])
    return np.array(cols, dtype=float).T.reshape(len(poses["ids"]), len(cols))


def recontrol(
    run: RunLog,
    controller: FleetController,
    vehicle: Vehicle,
    *,
    dt: float,
    rendezvous: Rendezvous | None = None,
    obstacles: Obstacles | None = None,
) -> Iterator[RecontrolTick]:
    """Replay the run's poses through ``controller`` and ``vehicle``, one tick at a time.

    Parameters
    ----------
    run:
        The recorded run (it must carry ``/poses`` and ``/control/commands`` every tick).
    controller, vehicle:
        Fresh instances configured as in the recording.
    dt:
        Control period, s (sensor velocities are finite differences over it).
    rendezvous, obstacles:
        The mission of the recording.
    """
    previous: np.ndarray | None = None
    previous_ids: tuple[int, ...] | None = None
    residual: np.ndarray | None = None
    for tick, t, msgs in run.ticks(topics=(schema.POSES, schema.COMMANDS)):
        if schema.POSES not in msgs or schema.COMMANDS not in msgs:
            raise ReplayError(f"{run.path}: tick {tick} has no {schema.POSES} or {schema.COMMANDS}: nothing to re-control")
        poses, commands = msgs[schema.POSES][0], msgs[schema.COMMANDS][0]
        ids = tuple(int(i) for i in poses["ids"])
        if previous_ids is not None and ids != previous_ids:
            raise ReplayError(f"{run.path}: tick {tick}: the robots changed ({list(previous_ids)} -> {list(ids)}); "
                              "re-control replays runs whose fleet stays the same")
        measured = _measured(poses)
        headings = np.array(poses["theta"], dtype=float)
        vel = np.zeros_like(measured) if previous is None else (measured - previous) / dt
        previous, previous_ids = measured, ids
        obs = obstacles if obstacles is not None else Obstacles.none(measured.shape[1])
        out = controller.step(measured, vel, t, rendezvous, obs)
        command, residual, _ = vehicle.command(out.velocity, headings, residual)
        recorded = np.array(commands["command"], dtype=float).reshape(command.shape[0], -1)
        yield RecontrolTick(tick, t, ids, out.velocity, command, recorded)


def compare_commands(replayed: Iterator[RecontrolTick], run: RunLog) -> RecontrolReport:
    """Run a :func:`recontrol` iterator to its end and report where the commands differ."""
    count, bad, worst = 0, [], 0.0
    for rt in replayed:
        count += 1
        if not rt.identical:
            bad.append(rt.tick)
            if rt.command.shape == rt.recorded.shape:
                worst = max(worst, float(np.max(np.abs(rt.command - rt.recorded))))
            else:
                worst = float("inf")
    return RecontrolReport(count, tuple(bad), worst, run.torn)


class RecordedFrameSource:
    """One camera's recorded JPEG frames as a :class:`vision.sources.FrameSource`.

    Frames come in tick order with their recorded timestamps (s, run clock) and are numbered from
    0; the source is exhausted after the run's last complete tick (a torn tail ends it early).

    Parameters
    ----------
    run:
        The recorded run.
    camera:
        The camera's name (``/cameras/<camera>/image``).
    """

    def __init__(self, run: RunLog, camera: str) -> None:
        self.run = run
        self.camera = camera
        self._topic = schema.image_topic(camera)
        self._stream: Iterator[tuple[str, int, float, dict]] | None = run.messages([self._topic])
        self._index = itertools.count()

    def read(self) -> Frame | None:
        """The next recorded frame, or ``None`` when none is left (or after :meth:`close`)."""
        if self._stream is None:
            return None
        item = next(self._stream, None)
        if item is None:
            self.close()
            return None
        _, _, _, payload = item
        return Frame(image=decode_image(payload), timestamp=stamp_of(payload), camera=self.camera,
                     index=next(self._index))

    def close(self) -> None:
        """Stop reading; further reads return ``None``."""
        if self._stream is not None:
            self._stream.close()  # type: ignore[attr-defined]
            self._stream = None

    def __enter__(self) -> RecordedFrameSource:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame


def recorded_sources(run: RunLog) -> tuple[RecordedFrameSource, ...]:
    """One :class:`RecordedFrameSource` per camera of the manifest that has frames, in manifest order."""
    cameras = [str(c) for c in run.manifest.get("cameras", [])]
    if not cameras:
        raise ReplayError(f"{run.path}: the manifest names no cameras: no frames to re-track")
    return tuple(RecordedFrameSource(run, c) for c in cameras)
