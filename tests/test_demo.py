"""End to end: the demo with vision, driver and emulator all real (synthetic frames, real ptys).

Most runs use the simulated clock (``--fast``): deterministic for the seed and independent of the
machine's load. One run is in real time, with wide margins. Every emulator, pty and driver thread
is ended by the rig's context manager, also when a test fails.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flocklab.clock import MonotonicClock, SimulatedClock
from flocklab.demo_rig import DemoFault, build_demo_rig, demo_scenario
from flocklab.loop import run_loop
from flocklab.loop_record import LoopRecording, loop_manifest, recontrol_loop
from recordings import schema
from recordings.reader import RunLog
from robots.model import KheperaModel

ROOT = Path(__file__).resolve().parents[1]
DIAMETER = KheperaModel().diameter_m


def _run(tmp_path: Path, *, seconds: float, faults=(), scenario=None, clock=None, record: bool = True):
    clock = clock if clock is not None else SimulatedClock()
    with build_demo_rig(clock, scenario=scenario, seconds=seconds, faults=faults) as rig:
        if record:
            manifest = loop_manifest("demo", rig.settings, rig.parts.vehicle, cameras=[c.name for c in rig.cameras])
            rig.parts.recording = LoopRecording(tmp_path / "run.mcap", manifest, rig.settings)
        summary = run_loop(rig.parts, rig.settings, clock)
        received = [[r for r in emu.received if r.command is not None and r.command.letter == "D"]
                    for emu in rig.emulators]
    return summary, received


def _ends_stopped(received) -> bool:
    return all(lines and list(lines[-1].command.args) == [0, 0] for lines in received)


def test_seven_robots_reach_a_lattice_without_collisions_and_replay_bit_for_bit(tmp_path: Path) -> None:
    summary, received = _run(tmp_path, seconds=25.0)
    d = summary.to_json()
    assert d["deviation_energy_normalized"] <= 0.02
    assert d["components"] == 1
    assert d["min_distance"] >= DIAMETER and d["collisions"] == 0
    assert d["stop_confirmed"] and d["robots_stopped"] == [1, 2, 3, 4, 5, 6, 7]
    assert _ends_stopped(received)
    run = RunLog.open(tmp_path / "run.mcap")
    report = recontrol_loop(run)
    assert report.ticks == d["steps"] and report.identical, report
    tasks = [m for _, _, _, m in run.messages([schema.TASKS])]
    assert all(len(v) == len(t) for m in tasks for v, t in zip(m["velocities"], m["tasks"], strict=True))
    assert any(m["velocities"][k] for m in tasks for k in range(len(m["ids"])))  # tasks with their velocities


@pytest.mark.slow
def test_an_obstacle_keeps_every_robot_out_of_its_clearance(tmp_path: Path) -> None:
    ob = (0.0, 0.0, 0.05)
    sc = demo_scenario(obstacles=[ob], seed=1)
    summary, _ = _run(tmp_path, seconds=20.0, scenario=sc)
    run = RunLog.open(tmp_path / "run.mcap")
    closest = np.inf
    for _, _, msgs in run.ticks(topics=(schema.SCENE,)):
        if schema.SCENE not in msgs:
            continue  # the stop's tick
        s = msgs[schema.SCENE][0]
        clearance = s["obstacles"][0]["clearance"]
        closest = min(closest, float(np.min(np.hypot(np.array(s["x"]) - ob[0], np.array(s["y"]) - ob[1]))))
    assert closest >= clearance, (closest, clearance)
    assert summary.stop_confirmed


@pytest.mark.slow
def test_faults_the_run_goes_on_the_affected_robots_stop_and_every_robot_ends_stopped(tmp_path: Path) -> None:
    faults = (DemoFault("link", 2, at=3.0, seconds=2.0),    # robot id 3's link drops, comes back
              DemoFault("occlude", 5, at=6.0, seconds=2.0),  # robot 5 hidden from both cameras
              DemoFault("camera", 1, at=10.0))               # camera cam1 stops for good
    summary, received = _run(tmp_path, seconds=14.0, faults=faults)
    assert summary.stopped_by == "duration" and summary.ticks == 140
    assert _ends_stopped(received) and summary.stop_confirmed
    kinds = [(e["kind"], e["robot"]) for e in summary.events]
    assert ("link", 3) in kinds and ("camera", None) in kinds and ("stale", 5) in kinds
    # while robot 5 was unseen it was commanded to stop (wheels 0, 0) in the recording
    run = RunLog.open(tmp_path / "run.mcap")
    stopped_while_hidden = []
    for _, t, msgs in run.ticks(topics=(schema.COMMANDS, schema.CONTROL_INPUTS)):
        if 6.5 <= t < 8.0 and schema.COMMANDS in msgs:
            c = msgs[schema.COMMANDS][0]
            stopped_while_hidden.append(c["wheels"][c["ids"].index(5)] == [0, 0])
    assert stopped_while_hidden and all(stopped_while_hidden)
    # robot 5 is controlled again once seen, and robot 3's link comes back to health
    stale5 = kinds.index(("stale", 5))
    assert ("control", 5) in kinds[stale5:]
    health3 = [m["health"][m["ids"].index(3)] for _, _, _, m in run.messages([schema.LINKS])]
    bad = [k for k, h in enumerate(health3) if h != "ok"]
    assert bad and "ok" in health3[bad[-1]:], health3  # it went bad, and was ok again afterwards
    # and it was driven again (not only stopped) after its link came back
    back = [m["wheels"][m["ids"].index(3)] for _, t, _, m in run.messages([schema.COMMANDS]) if t > 6.0]
    assert any(w != [0, 0] for w in back)


@pytest.mark.slow
def test_real_time_demo_runs_and_stops_every_robot(tmp_path: Path) -> None:
    summary, received = _run(tmp_path, seconds=4.0, clock=MonotonicClock(), record=False)
    assert 25 <= summary.ticks <= 41
    assert summary.stop_confirmed and _ends_stopped(received)
    assert summary.latency_median is not None and summary.latency_median < 0.5


@pytest.mark.slow
def test_real_time_run_of_simulated_robots_sends_through_the_same_ticker() -> None:
    clock = MonotonicClock()
    with build_demo_rig(clock, seconds=2.0, robots="simulated") as rig:
        summary = run_loop(rig.parts, rig.settings, clock)
    assert summary.command_ticks >= 20 and summary.ticks >= 15
    assert summary.stop_confirmed and summary.stopped_by == "duration"


def test_demo_cli_json(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "flocklab", "demo", "--fast", "--seconds", "3", "--json",
         "--record", str(tmp_path / "demo.mcap")],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=True)
    data = json.loads(out.stdout)
    for key in ("deviation_energy_normalized", "min_distance", "convergence_time", "latency_median",
                "latency_p99", "deadline_misses", "recording", "capture_latency_median", "capture_latency_p99",
                "world", "render_median", "render_p99", "command_jitter_median", "command_jitter_p99"):
        assert key in data
    assert data["world"] == "inline" and data["render_median"] > 0  # --fast: the world in the lab process
    assert data["command_jitter_median"] is not None
    assert Path(data["recording"]).is_file() and Path(data["rrd"]).is_file()


def test_demo_streams_to_a_live_viewer_on_this_machine_only(tmp_path: Path) -> None:
    """``--serve``: a rerun server for the run's live view, bound to 127.0.0.1; the run ends by itself."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    out = subprocess.run(
        [sys.executable, "-m", "flocklab", "demo", "--fast", "--seconds", "2", "--json", "--serve", "--port", str(port),
         "--record", str(tmp_path / "demo.mcap")],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=True)
    assert f"rerun+http://127.0.0.1:{port}/proxy" in out.stderr
    assert json.loads(out.stdout)["stop_confirmed"]


@pytest.mark.parametrize(("sig", "stopped_by"), [("SIGTERM", "signal"), ("SIGINT", "interrupt")])
def test_a_signal_ends_the_run_with_every_robot_confirmed_stopped(sig: str, stopped_by: str, tmp_path: Path,
                                                                  spawn) -> None:  # noqa: ANN001
    """SIGTERM (a service manager, ``kill``) or Ctrl-C mid-run: the loop stops, every robot answers
    its ``D,0,0``, the recording is closed and the summary still comes out."""
    import signal
    import time

    record = tmp_path / "demo.mcap"
    proc = spawn([sys.executable, "-m", "flocklab", "demo", "--seconds", "120", "--json", "--record", str(record)],
                 cwd=ROOT)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (record.exists() and record.stat().st_size > 20_000):
        time.sleep(0.1)  # the run is under way: ticks are being recorded
    assert proc.poll() is None, proc.stderr.read()
    proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=120)
    data = json.loads(out)
    assert data["stopped_by"] == stopped_by and data["stop_confirmed"], err
    assert data["robots_stopped"] == [1, 2, 3, 4, 5, 6, 7]
    run = RunLog.open(record)
    assert run.torn is None  # closed cleanly, not cut
    assert any("every robot confirmed" in m["text"] for _, _, _, m in run.messages([schema.EVENTS]))
