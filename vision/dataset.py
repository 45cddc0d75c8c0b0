"""The frame dataset: rendered (or recorded) frames of several cameras with their times and truth.

``flocklab render`` writes it; :class:`vision.sources.ReplaySource` reads it back; any tool that
reads PNG/JPEG and JSON can use it. ``docs/datasets.md`` describes the format in full. Layout of
a dataset folder::

    rig.yaml                  the index (below)
    cam0.yaml, cam1.yaml      each camera's calibration (calibration.files format)
    markers.toml              the marker configuration the robots wear (docs/markers.md)
    frames/cam0/000000.png    frame 0 of cam0 (PNG, or JPEG with image_format "jpg")
    frames/cam1/000000.png
    truth.jsonl               one JSON object per frame index, in order

``rig.yaml`` (the YAML subset of :mod:`calibration.yaml_subset`)::

    %YAML:1.0
    ---
    format: "flocklab-frames"
    version: 1
    frames: 100               # frames per camera
    period_s: 0.1             # time between frames, seconds
    image_format: "png"
    markers: "markers.toml"
    truth: "truth.jsonl"
    cameras:
       cam0:
          calibration: "cam0.yaml"
          frames: "frames/cam0"
       cam1:
          ...
    render:                   # how it was made (informative, not read back)
       seed: 1
       ...

A ``truth.jsonl`` line: ``{"index": 0, "t": 0.0, "ids": [...], "xy": [[x, y], ...], "theta":
[...], "cameras": {"cam0": {"body_px": [[u, v], ...], "heading_px": [...], "visible": [...]}}}``,
world frame in metres and radians, pixels in OpenCV's convention (the centre of the top-left pixel
at (0, 0)), ``t`` the frames' mid-exposure time in seconds; ``null`` for pixels of discs behind a
camera. A recorded (not rendered) dataset has no ``truth.jsonl`` but a ``times.jsonl`` of
``{"index": i, "t": t}`` lines instead.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.files import load_camera, save_camera
from calibration.yaml_subset import YamlSubsetError, parse
from vision.errors import DatasetError
from vision.truth import FrameTruth

FORMAT = "flocklab-frames"
VERSION = 1
IMAGE_FORMATS = ("png", "jpg")


def frame_name(index: int, image_format: str) -> str:
    """File name of frame ``index`` (``000123.png``)."""
    return f"{index:06d}.{image_format}"


def _yaml_str(s: str) -> str:
    return json.dumps(s)


def _yaml_scalar(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        return "[ " + ", ".join(_yaml_scalar(v) for v in value) + " ]"
    return _yaml_str(str(value))


def format_rig(
    cameras: Sequence[str],
    n_frames: int,
    period_s: float,
    image_format: str,
    render_info: Mapping[str, object] | None = None,
    *,
    truth: bool = True,
) -> str:
    """The text of ``rig.yaml`` for a dataset of ``cameras`` (names)."""
    lines = [
        "%YAML:1.0",
        "---",
        "# flocklab frame dataset: see docs/datasets.md for the layout",
        f"format: {_yaml_str(FORMAT)}",
        f"version: {VERSION}",
        f"frames: {int(n_frames)}",
        f"period_s: {float(period_s)!r}",
        f"image_format: {_yaml_str(image_format)}",
        f"markers: {_yaml_str('markers.toml')}",
        f"truth: {_yaml_str('truth.jsonl' if truth else 'times.jsonl')}",
        "cameras:",
    ]
    for name in cameras:
        lines += [
            f"   {name}:",
            f"      calibration: {_yaml_str(name + '.yaml')}",
            f"      frames: {_yaml_str('frames/' + name)}",
        ]
    if render_info:
        lines.append("render:")
        for key, value in render_info.items():
            lines.append(f"   {key}: {_yaml_scalar(value)}")
    return "\n".join(lines) + "\n"


def _nan_to_none(rows: np.ndarray) -> list[Any]:
    return [[None if not math.isfinite(x) else x for x in row] for row in rows.tolist()]


def truth_line(index: int, truths: Sequence[FrameTruth]) -> str:
    """One ``truth.jsonl`` line for frame ``index`` from each camera's truth (same scene)."""
    first = truths[0]
    doc = {
        "index": int(index),
        "t": first.t,
        "ids": first.ids.tolist(),
        "xy": first.xy.tolist(),
        "theta": first.theta.tolist(),
        "cameras": {
            tr.camera: {
                "body_px": _nan_to_none(tr.body_px),
                "heading_px": _nan_to_none(tr.heading_px),
                "visible": tr.visible.tolist(),
            }
            for tr in truths
        },
    }
    return json.dumps(doc, allow_nan=False)


def save_cameras(folder: str | PathLike[str], cameras: Sequence[CameraModel]) -> None:
    """Write each camera's calibration file ``<name>.yaml`` into ``folder``."""
    for cam in cameras:
        save_camera(Path(folder) / f"{cam.name}.yaml", cam)


@dataclass(frozen=True)
class Dataset:
    """A frame dataset's index, read from its ``rig.yaml``.

    Attributes
    ----------
    root:
        The dataset folder.
    n_frames:
        Frames per camera.
    period_s:
        Time between frames, seconds.
    image_format:
        ``"png"`` or ``"jpg"``.
    cameras:
        Camera names in file order.
    calibration:
        Calibration file of each camera (absolute paths).
    frames:
        Frame folder of each camera (absolute paths).
    markers_path:
        The marker configuration file.
    index_path:
        ``truth.jsonl`` (rendered) or ``times.jsonl`` (recorded).
    """

    root: Path
    n_frames: int
    period_s: float
    image_format: str
    cameras: tuple[str, ...]
    calibration: Mapping[str, Path]
    frames: Mapping[str, Path]
    markers_path: Path
    index_path: Path

    def camera(self, name: str) -> CameraModel:
        """Load the calibration of camera ``name``."""
        if name not in self.calibration:
            raise DatasetError(self.root / "rig.yaml", f"no camera {name!r} (cameras: {', '.join(self.cameras)})")
        try:
            return load_camera(self.calibration[name])
        except CalibrationError as exc:
            raise DatasetError(self.calibration[name], str(exc)) from exc

    def read_index(self, camera: str) -> tuple[list[float], list[FrameTruth | None]]:
        """Per frame of ``camera``: its time (s) and its truth (``None`` in recorded datasets)."""
        times: list[float] = []
        truths: list[FrameTruth | None] = []
        try:
            lines = self.index_path.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise DatasetError(self.index_path, f"cannot read: {exc.strerror or exc}") from exc
        except UnicodeDecodeError:
            raise DatasetError(self.index_path, "not a text (UTF-8) file") from None
        for number, text in enumerate(lines, start=1):
            if not text.strip():
                continue
            try:
                doc = json.loads(text)
                if int(doc["index"]) != len(times):
                    raise DatasetError(self.index_path, f"line {number}: index {doc['index']}, expected {len(times)}")
                t = float(doc["t"])
                times.append(t)
                if "cameras" in doc:
                    cam = doc["cameras"][camera]
                    truths.append(
                        FrameTruth.from_dict(
                            {
                                "camera": camera,
                                "t": t,
                                "ids": doc["ids"],
                                "xy": doc["xy"],
                                "theta": doc["theta"],
                                "body_px": _none_to_nan(cam["body_px"]),
                                "heading_px": _none_to_nan(cam["heading_px"]),
                                "visible": cam["visible"],
                            }
                        )
                    )
                else:
                    truths.append(None)
            except DatasetError:
                raise
            except (ValueError, KeyError, TypeError) as exc:
                raise DatasetError(self.index_path, f"line {number}: not a frame record ({exc!r})") from exc
        return times, truths


def _none_to_nan(rows: list[list[float | None]]) -> list[list[float]]:
    return [[math.nan if x is None else float(x) for x in row] for row in rows]


def load_dataset(root: str | PathLike[str]) -> Dataset:
    """Read a dataset's ``rig.yaml``; errors name the file and field."""
    root_p = Path(root)
    index = root_p / "rig.yaml"
    try:
        text = index.read_text(encoding="utf-8")
    except OSError as exc:
        raise DatasetError(index, f"cannot read: {exc.strerror or exc} (is {root_p} a flocklab dataset?)") from exc
    except UnicodeDecodeError:
        raise DatasetError(index, "not a text (UTF-8) file") from None
    try:
        doc = parse(text)
    except YamlSubsetError as exc:
        raise DatasetError(index, f"not a rig file: {exc}") from exc

    def need(key: str, kind: type | tuple[type, ...]) -> Any:
        if key not in doc:
            raise DatasetError(index, f"field '{key}': missing")
        value = doc[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise DatasetError(index, f"field '{key}': has the wrong type ({value!r})")
        return value

    if need("format", str) != FORMAT:
        raise DatasetError(index, f"field 'format': expected {FORMAT!r}, got {doc['format']!r}")
    if need("version", int) != VERSION:
        raise DatasetError(index, f"field 'version': this flocklab reads version {VERSION}, got {doc['version']}")
    n_frames = need("frames", int)
    period = float(need("period_s", (int, float)))
    image_format = need("image_format", str)
    if image_format not in IMAGE_FORMATS:
        raise DatasetError(index, f"field 'image_format': expected one of {IMAGE_FORMATS}, got {image_format!r}")
    cams = need("cameras", dict)
    calibration: dict[str, Path] = {}
    frames: dict[str, Path] = {}
    for name, entry in cams.items():
        ok = isinstance(entry, dict) and all(isinstance(entry.get(k), str) for k in ("calibration", "frames"))
        if not ok:
            raise DatasetError(index, f"field 'cameras.{name}': needs 'calibration' and 'frames' file names")
        calibration[name] = root_p / entry["calibration"]
        frames[name] = root_p / entry["frames"]
    return Dataset(
        root=root_p,
        n_frames=n_frames,
        period_s=period,
        image_format=image_format,
        cameras=tuple(cams),
        calibration=calibration,
        frames=frames,
        markers_path=root_p / need("markers", str),
        index_path=root_p / need("truth", str),
    )
