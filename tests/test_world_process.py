"""The demo's world in its own process: frames through shared memory, commands over real ptys, and
a world that ends with the rig on every exit path, or dies and is reported, never hanging the lab.

Real time (the world process exists only there), with wide margins; every rig, and so every world
process, is closed by the ``rigs`` fixture also when a test fails.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from flocklab.clock import MonotonicClock
from flocklab.demo_rig import DemoFault, DemoRig, build_demo_rig, command_jitter, demo_scenario
from flocklab.loop import run_loop
from flocklab.world_process import WorldProcessError


@pytest.fixture
def rigs() -> Iterator[Callable[..., DemoRig]]:
    """``rigs(clock, **options)``: a real-time demo rig whose world runs in a process; closed at teardown."""
    made: list[DemoRig] = []
    timers: list[threading.Timer] = []

    def make(clock: MonotonicClock, **options: Any) -> DemoRig:
        rig = build_demo_rig(clock, world="process", **options)
        made.append(rig)
        return rig

    make.timers = timers  # type: ignore[attr-defined]
    yield make
    for t in timers:
        t.cancel()
        t.join()
    for rig in made:
        rig.close()
        assert not rig.process.process.is_alive()


def test_frames_come_from_the_world_process_with_capture_and_delivery_times(rigs) -> None:  # noqa: ANN001
    clock = MonotonicClock()
    rig = rigs(clock, scenario=demo_scenario(7), seconds=3.0)
    assert rig.world_mode == "process" and rig.world is None and rig.process.process.is_alive()
    rig.on_vision(clock.now())
    frames = [s.read() for s in rig.parts.sources]
    assert all(f is not None for f in frames)
    for f, cam in zip(frames, rig.cameras, strict=True):
        assert f.camera == cam.name and f.image.shape == (cam.image_size[1], cam.image_size[0], 3)
        assert f.timestamp <= f.delivered <= clock.now()
        assert not f.image.flags.writeable  # a view of the shared buffer, read in place
    assert not os.path.exists(rig.process._buffer_path)  # mapped by both: its name is gone already
    poses = rig.parts.tracker.process(frames)
    assert sorted(poses.ids.tolist()) == list(rig.settings.robot_ids)  # the tracker sees every robot
    _, true_xy, _ = rig.truth(clock.now())
    found = {int(i): xy for i, xy in zip(poses.ids.tolist(), poses.xy, strict=True)}
    err = [np.hypot(*(found[i] - true_xy[k])) for k, i in enumerate(rig.settings.robot_ids)]
    assert max(err) < 0.01  # m


def test_a_run_drives_the_robots_in_the_world_process_and_ends_them_stopped(rigs) -> None:  # noqa: ANN001
    clock = MonotonicClock()
    rig = rigs(clock, scenario=demo_scenario(7), seconds=3.0)
    opencv_threads = cv2.getNumThreads()
    summary = run_loop(rig.parts, rig.settings, clock)
    assert cv2.getNumThreads() == opencv_threads  # one OpenCV thread during the run only
    assert summary.stop_confirmed and summary.robots_stopped == list(rig.settings.robot_ids)
    received = [[r for r in emu.received if r.command is not None and r.command.letter == "D"]
                for emu in rig.emulators]
    assert all(lines and list(lines[-1].command.args) == [0, 0] for lines in received)
    assert any(list(r.command.args) != [0, 0] for lines in received for r in lines)  # driven, not only stopped
    assert len(rig.render_seconds()) == summary.ticks
    med, p99 = command_jitter(rig.command_arrivals(), rig.settings.command_period)
    assert med is not None and med < 0.04  # s: commands arrive on the 80 ms schedule (wide margin)
    assert summary.latency_median is not None and summary.capture_latency_median is not None
    assert summary.latency_median < summary.capture_latency_median  # delivery comes after capture


def test_the_world_process_ends_when_the_rig_is_left_by_an_exception(tmp_path: Path) -> None:
    clock = MonotonicClock()
    with pytest.raises(RuntimeError, match="boom"):
        with build_demo_rig(clock, scenario=demo_scenario(3), seconds=2.0, world="process") as rig:
            process = rig.process.process
            assert process.is_alive()
            raise RuntimeError("boom")
    assert not process.is_alive()


def test_a_world_that_dies_is_a_camera_and_robot_fault_and_the_lab_goes_on(rigs) -> None:  # noqa: ANN001
    clock = MonotonicClock()
    rig = rigs(clock, scenario=demo_scenario(3), seconds=4.0)
    killer = threading.Timer(1.5, rig.process.process.kill)
    rigs.timers.append(killer)
    killer.start()
    summary = run_loop(rig.parts, rig.settings, clock)
    assert summary.stopped_by == "duration" and summary.ticks >= 30  # it went on, on schedule
    assert summary.wall_time < 4.0 + 5.0  # s: no read or stop waited on the dead world for long
    kinds = [(e["kind"], e["robot"]) for e in summary.events]
    assert ("camera", None) in kinds
    assert summary.link_lost_events >= 1
    assert not summary.stop_confirmed  # the robots are gone with their world: no reply to the stop
    with pytest.raises(WorldProcessError):
        rig.parts.sources[0].read()


@pytest.mark.slow
def test_faults_act_in_the_world_process(rigs) -> None:  # noqa: ANN001
    clock = MonotonicClock()
    faults = (DemoFault("link", 2, at=2.0, seconds=1.5), DemoFault("camera", 1, at=4.0))  # after the link grace
    rig = rigs(clock, scenario=demo_scenario(7), seconds=6.0, faults=faults)
    summary = run_loop(rig.parts, rig.settings, clock)
    kinds = [(e["kind"], e["robot"]) for e in summary.events]
    assert ("link", 3) in kinds and ("camera", None) in kinds
    assert summary.stop_confirmed
