"""The demo's world in a process of its own, so the lab process looks like the real lab.

In real time the stand-ins for hardware (:class:`flocklab.demo_world.DemoWorld`: the emulated
Khepera IIs on their ptys, and the renderer of the two synthetic cameras) run in a second process;
the lab process keeps the tracker, the controllers, the driver and the recording. Commands reach
the robots over the real ptys; frames arrive from the "cameras" through shared memory:

- **trigger**: at each vision tick the lab sends ``("capture", k, t)`` down a pipe (a triggered
  camera pair). The world applies the fault schedule at ``t``, renders both cameras, writes each
  image into slot ``k % 2`` of the camera's double buffer in one shared mapping (a file in
  ``/dev/shm`` that the lab maps and then the world; the world removes its name as soon as it has
  mapped it, the lab at the latest when it closes the world), and sends one notification on a second
  pipe: ``(k, [(slot or -1, capture time) per camera], delivery time, true poses, render s)``.
- **frames** (:class:`SharedFrameSource`): ``read()`` waits (at most ``frame_timeout`` after the
  trigger) for tick ``k``'s notification. A frame's ``timestamp`` is its capture time (the scene's
  time) and ``delivered`` the time its image was in shared memory, both on the run clock. Its
  image is a read-only view of its slot, not a copy: slot ``k % 2`` is written again only at
  trigger ``k + 2``, which the loop sends after it has finished tick ``k`` and started tick
  ``k + 1`` (a frame wanted for longer must be copied). A notification that comes too late is
  dropped; its tick's frames count as not delivered.

Faults of the world process: it ignores SIGINT (a Ctrl-C in the terminal reaches the whole process
group; the lab stops the robots first, and then ends the world), and ends by itself when the lab's
pipe closes (the lab died). A world that dies is a camera fault (every ``read()`` raises
:class:`WorldProcessError`, which the loop reports as a camera that delivers nothing) and a robot
fault (the ptys close: the driver reports the links lost); the lab never waits on it for longer
than a frame timeout.

Times are seconds on the run clock, shared by both processes: ``time.monotonic() - start`` (the
lab's :class:`flocklab.clock.MonotonicClock` start is handed to the world).
"""

from __future__ import annotations

import math
import mmap
import multiprocessing as mp
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from flocklab import scenario as scen
from flocklab.demo_world import DemoFault, DemoLayout, DemoWorld, demo_layout
from robots.realtime import nice_threads, realtime_threads, share_one_processor
from robots.responder import Received
from vision.degrade import Degradations
from vision.frames import Frame

#: The world process's interpreter switch interval, s: an emulator thread stamping a command's
#: arrival waits at most this long for the renderer to hand over the interpreter lock.
WORLD_SWITCH_INTERVAL_S = 0.0002


class WorldProcessError(RuntimeError):
    """The world process failed to start, died, or did not answer."""


def _layout(cameras: Sequence[Any]) -> list[tuple[int, tuple[int, int, int]]]:
    """Byte offset and ``(H, W, 3)`` shape of slot 0 of each camera's double buffer."""
    out, offset = [], 0
    for cam in cameras:
        w, h = cam.image_size
        shape = (int(h), int(w), 3)
        out.append((offset, shape))
        offset += 2 * shape[0] * shape[1] * 3
    return out


def _slot(pixels: np.ndarray, layout: list[tuple[int, tuple[int, int, int]]], camera: int, slot: int) -> np.ndarray:
    """Slot ``slot`` of ``camera``'s double buffer, a view of the whole buffer's ``pixels``."""
    offset, shape = layout[camera]
    size = shape[0] * shape[1] * 3
    start = offset + slot * size
    return pixels[start:start + size].reshape(shape)


def _buffer_size(layout: list[tuple[int, tuple[int, int, int]]]) -> int:
    last_offset, last_shape = layout[-1]
    return last_offset + 2 * last_shape[0] * last_shape[1] * 3


def _map_file(path: str, size: int) -> mmap.mmap:
    """``size`` bytes of the file at ``path``, mapped shared (the file's descriptor is closed again)."""
    fd = os.open(path, os.O_RDWR)
    try:
        return mmap.mmap(fd, size)
    finally:
        os.close(fd)


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def _world_main(scenario: scen.Scenario, faults: tuple[DemoFault, ...], degradations: Degradations | None,
                layout: DemoLayout, start: float, buffer_path: str, ctrl: Connection, frames_out: Connection) -> None:
    """The world process: serve the emulated robots, render on each trigger, until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.setswitchinterval(WORLD_SWITCH_INTERVAL_S)
    parent = os.getppid()
    slots = _layout(layout.cameras)
    pixels = np.frombuffer(_map_file(buffer_path, _buffer_size(slots)), dtype=np.uint8)
    _remove(buffer_path)  # the lab mapped it before it started this process: the name is not needed
    world = None
    try:
        world = DemoWorld(scenario, clock=lambda: time.monotonic() - start, simulated=False, faults=faults,
                          degradations=degradations, layout=layout)
        paths = world.start()
        _, xy, theta = world.truth()
        ctrl.send(("ready", paths, xy, theta))
        while True:
            if not ctrl.poll(0.5):
                if os.getppid() != parent:
                    return  # the lab is gone
                continue
            msg = ctrl.recv()
            if msg[0] == "capture":
                _, k, t = msg
                t_render = time.perf_counter()
                world.apply_faults(t)
                _, xy, theta = world.truth()
                entries = []
                for j, source in enumerate(world.sources):
                    frame = source.read()
                    if frame is None or world.camera_down[j]:
                        entries.append((-1, math.nan))
                        continue
                    _slot(pixels, slots, j, k % 2)[...] = frame.image
                    entries.append((k % 2, frame.timestamp))
                frames_out.send((k, entries, time.monotonic() - start, xy, theta, time.perf_counter() - t_render))
            elif msg[0] == "priority":
                robots = [t for t in threading.enumerate() if t.name.startswith("khepera-emulator-")]
                why = realtime_threads(robots, msg[1]) or share_one_processor(robots)
                if why is None and msg[2] is not None:
                    why = nice_threads([0], msg[2])  # the renderer, this thread
                ctrl.send(("priority", why))
            elif msg[0] == "received":
                ctrl.send(("received", [e.received for e in world.emulators]))
            elif msg[0] == "stop":
                return
    except (EOFError, BrokenPipeError, ConnectionResetError):
        return  # the lab is gone
    except BaseException as exc:
        try:
            ctrl.send(("error", f"{type(exc).__name__}: {exc}"))
        except OSError:
            pass
        raise
    finally:
        if world is not None:
            world.stop()


class WorldProcess:
    """The lab's handle on the world process: start it, trigger frames, read them, end it.

    Parameters
    ----------
    scenario:
        What the world holds (robots, start, obstacles).
    layout:
        Table, robot ids, markers and cameras (default: the demo's, :func:`flocklab.demo_world.demo_layout`).
    start:
        ``time.monotonic()`` value that is 0 on the run clock.
    faults:
        The fault schedule, applied in the world at each trigger's time.
    degradations:
        What the cameras do to their images.
    frame_timeout:
        Seconds after a trigger that a read waits for its frames before the camera counts as
        delivering nothing.
    start_timeout:
        Seconds to wait for the world to come up (a fresh interpreter imports numpy and OpenCV).
    robot_priority:
        Run the emulated robots' serving threads on ``SCHED_FIFO`` at this priority (they stand
        in for robots with processors of their own, which the lab's load does not slow down), all on
        one processor where the machine has more (:func:`robots.realtime.share_one_processor`:
        woken together by a command tick, each on the processor it last ran on, they took it from
        the lab's vision tick while another idled); ``None``: the ordinary policy.
        :attr:`priority_error` says why when the system refused.
    render_nice:
        With ``robot_priority``, run the renderer's thread at this nice value: the thread that holds
        the world's interpreter lock while it renders then waits little for a processor on a busy
        machine while a robot's thread waits for the lock. Not ``SCHED_FIFO``: a renderer there
        would keep the kernel's workers that carry the commands' bytes through the ptys off its
        processor (:mod:`robots.realtime`).

    Raises
    ------
    WorldProcessError
        The world did not start (its error is named).
    """

    def __init__(self, scenario: scen.Scenario, *, start: float, faults: Sequence[DemoFault] = (),
                 degradations: Degradations | None = None, frame_timeout: float = 0.1,
                 start_timeout: float = 60.0, layout: DemoLayout | None = None,
                 robot_priority: int | None = None, render_nice: int | None = None) -> None:
        self.start = float(start)
        self.frame_timeout = float(frame_timeout)
        lay = layout if layout is not None else demo_layout(scenario.agents)
        self.table, self.markers, self.cameras = lay.table, lay.markers, lay.cameras
        self._layout = _layout(self.cameras)
        size = _buffer_size(self._layout)
        fd, self._buffer_path = tempfile.mkstemp(prefix="flocklab-frames-",
                                                 dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        try:
            os.ftruncate(fd, size)
            # Frames are read-only views of it; the mapping goes when the last of them does.
            self._pixels = np.frombuffer(_map_file(self._buffer_path, size), dtype=np.uint8)
        except BaseException:
            os.unlink(self._buffer_path)
            raise
        finally:
            os.close(fd)
        self._pixels.flags.writeable = False
        self._lock = threading.Lock()
        self._k = -1  # the latest trigger
        self._trigger_at = math.nan
        self._notice: tuple[Any, ...] | None = None  # the newest notification
        self.dead: str | None = None
        """Why the world is gone (``None`` while it runs)."""
        self.render_s: list[float] = []
        """Seconds the world spent on each trigger (faults, truth, rendering both cameras)."""
        self.truth_xy = np.zeros((scenario.agents, 2))
        """The robots' true positions (m) at the latest frames' capture (at the start: the start)."""
        self.truth_theta = np.zeros(scenario.agents)
        """Their true headings (rad), likewise."""
        ctx = mp.get_context("spawn")
        self._ctrl, child_ctrl = ctx.Pipe(duplex=True)
        self._frames, child_frames = ctx.Pipe(duplex=False)
        self.process = ctx.Process(
            target=_world_main, name="flocklab-world", daemon=True,
            args=(scenario, tuple(faults), degradations, lay, self.start, self._buffer_path, child_ctrl,
                  child_frames))
        try:
            self.process.start()
            child_ctrl.close()
            child_frames.close()
            reply = self._wait_ctrl(start_timeout, "start")
            if reply[0] != "ready":
                raise WorldProcessError(f"world process did not start: {reply[1]}")
            self.paths: list[str] = list(reply[1])
            self.truth_xy, self.truth_theta = reply[2], reply[3]
            self.priority_error = (None if robot_priority is None
                                   else self.robots_realtime(robot_priority, render_nice))
        except BaseException:
            self.close()
            raise

    def _wait_ctrl(self, timeout: float, what: str) -> tuple[Any, ...]:
        deadline = time.monotonic() + timeout
        while True:
            try:
                if self._ctrl.poll(min(0.2, max(0.0, deadline - time.monotonic()))):
                    return self._ctrl.recv()
            except (EOFError, OSError):
                raise WorldProcessError(f"world process ended during {what} "
                                        f"(exit code {self.process.exitcode})") from None
            if not self.process.is_alive():
                raise WorldProcessError(f"world process ended during {what} (exit code {self.process.exitcode})")
            if time.monotonic() >= deadline:
                raise WorldProcessError(f"world process: no answer to {what} within {timeout:.0f} s")

    def trigger(self, t: float) -> None:
        """Ask for the frames of a vision tick; ``t`` (s) is the time of the fault schedule."""
        if self.dead is not None:
            return
        with self._lock:
            self._k += 1
            self._trigger_at = time.monotonic()
            try:
                self._ctrl.send(("capture", self._k, float(t)))
            except OSError as exc:
                self.dead = f"world process gone ({type(exc).__name__})"

    def notice(self) -> tuple[Any, ...] | None:
        """The notification of the latest trigger, waiting for it up to ``frame_timeout`` after the
        trigger; ``None`` when it did not come in time.

        Raises
        ------
        WorldProcessError
            The world process is gone.
        """
        with self._lock:
            if self._notice is not None and self._notice[0] == self._k:
                return self._notice
            deadline = self._trigger_at + self.frame_timeout
            while self.dead is None:
                try:
                    if not self._frames.poll(max(0.0, deadline - time.monotonic())):
                        return None
                    notice = self._frames.recv()
                except (EOFError, OSError):
                    self.dead = f"world process ended (exit code {self.process.exitcode})"
                    break
                self.render_s.append(notice[5])
                self.truth_xy, self.truth_theta = notice[3], notice[4]
                if notice[0] == self._k:
                    self._notice = notice
                    return notice
            raise WorldProcessError(self.dead)

    def image(self, camera: int, slot: int) -> np.ndarray:
        """The image in ``slot`` of ``camera``'s double buffer: a read-only view (valid until the
        world writes that slot again, two triggers on)."""
        return _slot(self._pixels, self._layout, camera, slot)

    def robots_realtime(self, priority: int, render_nice: int | None = None) -> str | None:
        """Put the emulated robots' serving threads on ``SCHED_FIFO`` at ``priority`` (they stand in
        for robots with processors of their own) on one processor, and the renderer at nice value ``render_nice``
        when given; ``None``, or why not."""
        if self.dead is not None:
            raise WorldProcessError(self.dead)
        with self._lock:
            self._ctrl.send(("priority", int(priority), render_nice))
            return self._wait_ctrl(10.0, "a request for real-time robots")[1]

    def received(self) -> list[list[Received]]:
        """Every command line each emulated robot received so far, in robot order (from the world)."""
        if self.dead is not None:
            raise WorldProcessError(self.dead)
        with self._lock:
            self._ctrl.send(("received",))
            reply = self._wait_ctrl(30.0, "a request for the received commands")
        return reply[1]

    def close(self, timeout: float = 10.0) -> None:
        """End the world process (asked, then terminated, then killed) and remove the frame buffer's
        name if it is still there (the mapping itself goes with the last frame that views it)."""
        try:
            if self.process.is_alive():
                try:
                    self._ctrl.send(("stop",))
                except OSError:
                    pass
                self.process.join(timeout)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(2.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join(2.0)
        finally:
            self._ctrl.close()
            self._frames.close()
            _remove(self._buffer_path)  # the world removes it once mapped; not if it never came up


class SharedFrameSource:
    """One camera of the world process, as a frame source (``read() -> Frame | None``).

    Parameters
    ----------
    world:
        The world's handle.
    index:
        The camera's position in the world's cameras.
    """

    def __init__(self, world: WorldProcess, index: int) -> None:
        self.world = world
        self.index = index
        self.camera = world.cameras[index].name

    def read(self) -> Frame | None:
        """The frame of the latest trigger; ``None`` when the camera delivered nothing in time.

        Raises
        ------
        WorldProcessError
            The world process is gone (the loop reports the camera down).
        """
        notice = self.world.notice()
        if notice is None:
            return None
        k, entries, delivered = notice[0], notice[1], notice[2]
        slot, captured = entries[self.index]
        if slot < 0:
            return None
        return Frame(image=self.world.image(self.index, slot), timestamp=captured, camera=self.camera, index=k,
                     delivered=delivered)

    def close(self) -> None:
        """Nothing to close here: the world's handle owns the shared memory."""


class RemoteEmulator:
    """What a test or a bench reads of one emulated robot in the world process."""

    def __init__(self, world: WorldProcess, index: int) -> None:
        self.world = world
        self.index = index

    @property
    def received(self) -> list[Received]:
        """Every command line the robot received so far, oldest first (fetched from the world)."""
        return self.world.received()[self.index]


class RemoteEmulators:
    """The world process's emulated robots, indexable like :class:`robots.EmulatorFleet`."""

    def __init__(self, world: WorldProcess, count: int) -> None:
        self._robots = [RemoteEmulator(world, k) for k in range(count)]
        self.world = world

    def __len__(self) -> int:
        return len(self._robots)

    def __getitem__(self, k: int) -> RemoteEmulator:
        return self._robots[k]

    def __iter__(self) -> Iterator[RemoteEmulator]:
        return iter(self._robots)

    @property
    def paths(self) -> list[str]:
        """The robots' stable pty paths, in robot order."""
        return list(self.world.paths)
