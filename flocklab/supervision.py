"""Supervision of the lab loop: cameras that fail, links that are lost, signals that stop the run.

Each watcher turns what it sees into ``/events`` payloads (:func:`recordings.from_control.event_payload`)
when something changes, so the run log and the operator learn of a camera that stops or a robot
whose link is lost once, not every tick. Stale poses are the loop's business (it stops the robot);
the tracker's lost / found robots are :class:`recordings.from_tracker.TrackEvents`'.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from recordings.from_control import event_payload
from vision.frames import Frame


class CameraWatch:
    """Reads one frame per camera per tick; a source that raises counts as delivering nothing.

    Parameters
    ----------
    sources:
        The frame sources (anything with ``read() -> Frame | None``), in the tracker's camera order.
    names:
        Their camera names (for the events).
    """

    def __init__(self, sources: Sequence[Any], names: Sequence[str]) -> None:
        self.sources = list(sources)
        self.names = list(names)
        self._down = [False] * len(self.sources)

    def read(self) -> tuple[list[Frame | None], list[dict[str, Any]]]:
        """One frame per camera (``None`` where it failed) and the events of changes."""
        frames: list[Frame | None] = []
        events = []
        for k, source in enumerate(self.sources):
            why = ""
            try:
                frame = source.read()
            except Exception as exc:  # a camera's failure must not stop the robots' loop
                frame, why = None, f": {type(exc).__name__}: {exc}"
            frames.append(frame)
            down = frame is None
            if down and not self._down[k]:
                events.append(event_payload("warning", "camera", f"camera {self.names[k]} delivers no frame{why}"))
            elif not down and self._down[k]:
                events.append(event_payload("info", "camera", f"camera {self.names[k]} delivers again"))
            self._down[k] = down
        return frames, events


class LinkWatch:
    """Events when a robot's link state (``ok``, ``degraded``, ``lost``) changes.

    Parameters
    ----------
    ids:
        Robot ids in fleet order.
    """

    def __init__(self, ids: Sequence[int]) -> None:
        self.ids = [int(i) for i in ids]
        self.state = ["ok"] * len(self.ids)
        self.lost_events = 0

    def update(self, health: Sequence[Any], *, settled: bool) -> list[dict[str, Any]]:
        """The events of this tick's :class:`robots.fleet.RobotHealth` s. Until ``settled`` (the
        links had time to answer once), a robot that never answered is not reported lost."""
        out = []
        for k, h in enumerate(health):
            s = h.state
            if s == "lost" and h.commands_confirmed == 0 and not settled:
                continue
            before = self.state[k]
            if s == before:
                continue
            rid = self.ids[k]
            if s == "lost":
                self.lost_events += 1
                out.append(event_payload("error", "link", f"robot {rid}: link lost (the others go on)", rid))
            elif before == "lost":
                out.append(event_payload("info", "link", f"robot {rid}: link back ({s})", rid))
            elif s == "degraded":
                out.append(event_payload("warning", "link", f"robot {rid}: link degraded (retries or failures)", rid))
            self.state[k] = s
        return out


@contextmanager
def stop_on_signals(stop: threading.Event,
                    signals: Sequence[signal.Signals] = (signal.SIGTERM, signal.SIGHUP)) -> Iterator[list[int]]:
    """Within the block, SIGTERM and SIGHUP set ``stop`` (the loop then stops every robot and
    closes the recording) instead of killing the process. Installed only from the main thread;
    yields the list of signal numbers received."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def handler(signum: int, frame: object) -> None:
        received.append(signum)
        stop.set()

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield received
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
