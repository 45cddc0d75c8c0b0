"""Fuzzing of every loader: arbitrary bytes and mutated valid files give the package's own error.

Scenario TOML (:class:`control.errors.ConfigError`), marker file
(:class:`vision.errors.MarkerConfigError`), calibration file
(:class:`calibration.errors.CalibrationFileError`), dataset folder (:class:`vision.errors.VisionError`:
``DatasetError``, ``SourceError``) and run log (:class:`recordings.errors.RecordingError`): never another
exception, a crash, or a result that breaks its own invariants (issue 11).
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calibration.errors import CalibrationFileError
from calibration.files import format_camera, load_camera_with_meta
from control.errors import ConfigError
from flocklab import scenario as scen
from flocklab.cli import main
from recordings.errors import RecordingError
from recordings.reader import RunLog
from vision.dataset import load_dataset
from vision.errors import MarkerConfigError, VisionError
from vision.marker_files import load_markers
from vision.rig import synthetic_rig
from vision.sources import ReplaySource

REPO = Path(__file__).resolve().parent.parent
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])


@st.composite
def mutated(draw: st.DrawFn, data: bytes) -> bytes:
    """``data`` with a few bytes replaced, deleted, inserted or duplicated, or cut short."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["replace", "delete", "insert", "cut", "swap-digit"]))
        at = draw(st.integers(0, max(0, len(out) - 1)))
        if kind == "replace" and out:
            out[at] = draw(st.integers(0, 255))
        elif kind == "delete" and out:
            del out[at : at + draw(st.integers(1, 16))]
        elif kind == "insert":
            out[at:at] = draw(st.sampled_from([b"nan", b"-", b"1e309", b"\x00", b"\xff\xfe", b"[", b"]", b"\n",
                                               b'"', b"=", b":", b"inf", b"-1", b"99999999999999999999"]))
        elif kind == "cut":
            out = out[:at]
        elif kind == "swap-digit":
            digits = [i for i, b in enumerate(out) if 48 <= b <= 57]
            if digits:
                out[draw(st.sampled_from(digits))] = draw(st.integers(48, 57))
    return bytes(out)


def inputs(valid: bytes) -> st.SearchStrategy[bytes]:
    return st.one_of(st.binary(max_size=400), mutated(valid))


def _scratch(name: str) -> Path:
    return Path(tempfile.mkdtemp(prefix="fuzz-")) / name


def _only(error: type[BaseException] | tuple[type[BaseException], ...], load: Callable[[], object]) -> object | None:
    try:
        return load()
    except error:
        return None


# ------------------------------------------------------------------------------------- scenario
SCENARIO = (REPO / "flocklab" / "scenarios" / "paper-7.toml").read_bytes()


@FUZZ
@given(data=inputs(SCENARIO))
def test_scenario_loader(data: bytes) -> None:
    path = _scratch("s.toml")
    try:
        path.write_bytes(data)
        sc = _only(ConfigError, lambda: scen.load(str(path)))
        if sc is not None:  # accepted: a scenario that holds its own rules
            assert isinstance(sc, scen.Scenario)
            assert 1 <= sc.agents <= scen.MAX_AGENTS and sc.seed >= 0
            assert all(math.isfinite(v) and v > 0 for v in (sc.d, sc.r, sc.dt, sc.look_ahead, sc.heading_gain))
    finally:
        shutil.rmtree(path.parent)


# -------------------------------------------------------------------------------------- markers
MARKERS = (REPO / "flocklab" / "configs" / "markers-7.toml").read_bytes()


@FUZZ
@given(data=inputs(MARKERS))
def test_marker_loader(data: bytes) -> None:
    path = _scratch("m.toml")
    try:
        path.write_bytes(data)
        config = _only(MarkerConfigError, lambda: load_markers(path))
        if config is not None:  # accepted: no two colours a pixel could belong to at once
            classes = list(config.colours.values())
            assert not any(a.overlaps(b) for i, a in enumerate(classes) for b in classes[i + 1 :])
    finally:
        shutil.rmtree(path.parent)


# ---------------------------------------------------------------------------------- calibration
CALIBRATION = format_camera(synthetic_rig()[0]).encode()


@FUZZ
@given(data=inputs(CALIBRATION))
def test_calibration_loader(data: bytes) -> None:
    path = _scratch("cam0.yaml")
    try:
        path.write_bytes(data)
        loaded = _only(CalibrationFileError, lambda: load_camera_with_meta(path))
        if loaded is not None:
            model, _ = loaded
            assert np.all(np.isfinite(model.K)) and np.all(np.isfinite(model.dist))
            assert min(model.image_size) > 0
            assert data.endswith(b"\n")  # never a cut-off file
    finally:
        shutil.rmtree(path.parent)


# -------------------------------------------------------------------------------------- dataset
@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ds") / "ds"
    assert main(["render", "-o", str(root), "--robots", "2", "--frames", "2"]) == 0
    return root


@FUZZ
@given(which=st.sampled_from(["rig.yaml", "truth.jsonl", "cam0.yaml", "frames/cam0/000000.png"]), data=st.data())
def test_dataset_loader(dataset: Path, which: str, data: st.DataObject) -> None:
    work = Path(tempfile.mkdtemp(prefix="fuzz-")) / "ds"
    try:
        shutil.copytree(dataset, work)
        target = work / which
        if not target.exists():  # the frame's name follows the dataset's numbering
            target = sorted((work / "frames" / "cam0").iterdir())[0]
        target.write_bytes(data.draw(inputs(target.read_bytes()[:4000] if target.suffix == ".png" else target.read_bytes())))

        def read_all() -> int:
            ds = load_dataset(work)
            frames = 0
            for camera in ds.cameras:
                with ReplaySource(work, camera) as src:
                    while (frame := src.read()) is not None:
                        assert frame.image.shape[1::-1] == src.calibration().image_size
                        frames += 1
            return frames

        _only(VisionError, read_all)
    finally:
        shutil.rmtree(work.parent)


# -------------------------------------------------------------------------------------- run log
@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("run") / "run.mcap"
    assert main(["sim", "paper-7", "--steps", "4", "--record", str(path)]) == 0
    return path.read_bytes()


@FUZZ
@given(data=st.data())
def test_run_log_reader(run_log: bytes, data: st.DataObject) -> None:
    path = _scratch("run.mcap")
    try:
        path.write_bytes(data.draw(inputs(run_log)))

        def read_all() -> int:
            log = RunLog.open(path)
            return sum(1 for _ in log.ticks())

        _only(RecordingError, read_all)
    finally:
        shutil.rmtree(path.parent)
