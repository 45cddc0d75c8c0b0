"""Replay of recorded runs: re-control reproduces the recorded commands bit for bit, recorded frames
re-track to the recorded truth, and the committed samples are what their script regenerates."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from calibration.files import load_camera
from flocklab import scenario as scen
from flocklab.recording import recontrol_simulation, record_simulation, scenario_from_config
from recordings import RunLog
from recordings import schema
from recordings.replay import RecordedFrameSource, recorded_sources
from tests.conftest import REPO
from vision.marker_files import markers_from_dict
from vision.sources import FrameSource
from vision.tracker import Tracker, TrackerConfig

SAMPLES = REPO / "recordings" / "samples"


@pytest.mark.parametrize("name", ["flock-7", "obstacle-7"])
def test_samples_recontrol_bit_for_bit(name: str) -> None:
    run = RunLog.open(SAMPLES / f"{name}.mcap")
    report = recontrol_simulation(run)
    assert report.ticks == run.tick_count >= 30
    assert report.identical and report.max_abs_difference == 0.0 and report.torn is None


@pytest.mark.parametrize("scenario,noise,vehicle,controller", [
    ("paper-7", True, "unicycle", "nsb"), ("paper-7", False, "integrator", "nsb"),
    ("paper-30", True, "unicycle", "nsb"), ("paper-7", True, "unicycle", "olfati")])
def test_a_simulated_run_recontrols_bit_for_bit(tmp_path: Path, scenario: str, noise: bool, vehicle: str,
                                                controller: str) -> None:
    sc = scen.with_overrides(scen.load(scenario), steps=40, noise=noise, vehicle=vehicle, delay_ticks=1,
                             controller=controller)
    record_simulation(sc, tmp_path / "run.mcap")
    run = RunLog.open(tmp_path / "run.mcap")
    report = recontrol_simulation(run)
    assert report.ticks == 40 and report.identical


def test_a_changed_controller_is_caught(tmp_path: Path) -> None:
    """The comparison is not vacuous: another lattice gain gives other commands."""
    run = RunLog.open(SAMPLES / "flock-7.mcap")
    sc = scenario_from_config(run.manifest["config"]["scenario"])
    other = dataclasses.replace(sc, nsb=dataclasses.replace(sc.nsb, lambda_lattice=0.31))
    report = recontrol_simulation(run, other)
    assert not report.identical and report.max_abs_difference > 0


def test_obstacle_sample_keeps_out_of_the_clearance() -> None:
    run = RunLog.open(SAMPLES / "obstacle-7.mcap")
    closest = np.inf
    for _, _, msgs in run.ticks([schema.SCENE]):
        scene = msgs[schema.SCENE][0]
        (ob,) = scene["obstacles"]
        d = np.hypot(np.array(scene["x"]) - ob["x"], np.array(scene["y"]) - ob["y"])
        closest = min(closest, float(d.min()))
    assert ob["radius"] == 0.04 and closest > ob["radius"] + 0.035  # no robot body touches it


def test_recorded_frames_retrack_to_the_recorded_truth(tmp_path: Path) -> None:
    run = RunLog.open(SAMPLES / "flock-7.mcap")
    cams = []
    for name, text in run.manifest["calibration"].items():
        (tmp_path / f"{name}.yaml").write_text(text)
        cams.append(load_camera(tmp_path / f"{name}.yaml"))
    markers = markers_from_dict(run.manifest["markers"])
    sources = recorded_sources(run)
    assert all(isinstance(s, FrameSource) for s in sources)
    truth = {k: m[schema.SCENE][0] for k, _, m in run.ticks([schema.SCENE])}
    frame_ticks = [k for k in truth if k % run.manifest["config"]["frames_every"] == 0]
    tracker = Tracker(cams, markers, TrackerConfig(full_frame_every=1))
    try:
        poses = list(tracker.track(sources))
    finally:
        for s in sources:
            s.close()
    assert len(poses) == len(frame_ticks) == 10
    for k, p in zip(frame_ticks, poses, strict=True):
        scene = truth[k]
        assert p.t == pytest.approx(0.1 * k, abs=1e-9)
        assert p.ids.tolist() == scene["ids"]
        err = np.hypot(p.xy[:, 0] - scene["x"], p.xy[:, 1] - scene["y"])
        assert err.max() < 0.005


def test_frame_source_ends_and_closes() -> None:
    run = RunLog.open(SAMPLES / "obstacle-7.mcap")
    with RecordedFrameSource(run, "cam1") as src:
        frames = list(src)
        assert [f.index for f in frames] == list(range(5)) and frames[0].image.shape == (768, 1024, 3)
        assert src.read() is None


@pytest.mark.slow
def test_samples_are_what_their_script_regenerates(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location("regenerate", SAMPLES / "regenerate.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(tmp_path)
    for name in ("flock-7.mcap", "obstacle-7.mcap"):
        assert (tmp_path / name).read_bytes() == (SAMPLES / name).read_bytes(), name
