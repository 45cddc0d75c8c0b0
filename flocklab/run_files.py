"""Opening a recorded run for the command line: errors that name the file, calibrations from the manifest."""

from __future__ import annotations

import sys
import tempfile
import threading
from pathlib import Path

from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.files import load_camera
from flocklab.cli import CliError
from flocklab.progress import Progress
from recordings.errors import RecordingError
from recordings.reader import RunLog
from recordings.rerun_export import expected_ticks, log_run, run_blueprint
from recordings.rerun_sinks import ViewerTarget, open_stream


def open_run(path: Path) -> RunLog:
    """The run at ``path``; a missing, foreign or too new file is a :class:`CliError` (exit 2)."""
    try:
        return RunLog.open(path)
    except RecordingError as exc:
        raise CliError(str(exc)) from None


def run_cameras(run: RunLog) -> tuple[dict[str, CameraModel], float]:
    """The run's calibrations (camera name -> model, from the manifest's texts) and marker height (m).

    A calibration text that does not load is a :class:`CliError` naming the run and the camera.
    """
    texts = run.manifest.get("calibration") or {}
    cameras: dict[str, CameraModel] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, text in texts.items():
            path = Path(tmp) / f"{Path(name).name}.yaml"
            path.write_text(text, encoding="utf-8")
            try:
                cam = load_camera(path)
            except CalibrationError as exc:
                raise CliError(f"{run.path}: manifest calibration {name!r} does not load: {exc}") from None
            if cam.has_extrinsics:
                cameras[cam.name or Path(name).stem] = cam
    markers = run.manifest.get("markers") or {}
    height = markers.get("height_m", markers.get("markers", {}).get("height_m", 0.0)) if isinstance(markers, dict) else 0.0
    return cameras, float(height or 0.0)


def send_to_viewer(run: RunLog, target: ViewerTarget, *, frames: bool = True, who: str = "flocklab") -> None:
    """Send a recorded run to the rerun viewer the options asked for, with the default layout and
    a progress bar; ``--serve`` keeps serving until Ctrl-C. ``who`` names the command in messages."""
    cameras, height = run_cameras(run)
    try:
        rec = open_stream("flocklab", target, blueprint=run_blueprint(run))
    except RecordingError as exc:
        raise CliError(f"--save: {exc}") from None
    if target.url is not None:
        print(f"{who}: streaming to {target.describe()}", file=sys.stderr)
    try:
        with Progress(expected_ticks(run.manifest), "ticks") as bar:
            summary = log_run(run, rec, cameras=cameras, marker_height_m=height, frames=frames,
                              progress=bar.update_to)
    finally:
        rec.flush()
        if not target.serve:
            rec.disconnect()
    print(f"{target.describe()}: {summary.ticks} ticks, {len(summary.entities)} entities, {summary.frames} frames",
          file=sys.stderr)
    if target.serve:
        print("serving until Ctrl-C", file=sys.stderr)
        try:
            threading.Event().wait()
        finally:
            rec.disconnect()
