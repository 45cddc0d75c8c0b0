"""The manifest of a run: what produced it and with which configuration, written once at its start.

>>> from recordings.manifest import build_manifest
>>> m = build_manifest("sim", software_version="0.1.0", config={"agents": 7}, robots=range(7),
...                    seeds={"scenario": 3}, start_time="2026-01-01T00:00:00+00:00", command_line=["sim"])
>>> m["robots"], m["seeds"], m["software"]["version"]
([0, 1, 2, 3, 4, 5, 6], {'scenario': 3}, '0.1.0')
"""

from __future__ import annotations

import datetime as _dt
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any


def build_manifest(
    command: str,
    *,
    software_version: str,
    config: Mapping[str, Any] | None = None,
    calibration_files: Iterable[str | os.PathLike[str]] = (),
    calibration: Mapping[str, str] | None = None,
    markers: Mapping[str, Any] | None = None,
    robots: Iterable[int] = (),
    robot_model: Mapping[str, Any] | None = None,
    cameras: Sequence[str] = (),
    seeds: Mapping[str, int | None] | None = None,
    command_line: Sequence[str] | None = None,
    start_time: str | None = None,
) -> dict[str, Any]:
    """A JSON-ready manifest.

    Parameters
    ----------
    command:
        The sub-command that records (``sim``, ``track``, ``run``, ``demo``).
    software_version:
        Version of the program (``flocklab.__version__``).
    config:
        The run's configuration as plain JSON data (scenario fields, tracker options, rates).
    calibration_files:
        Calibration files whose text is copied into the manifest (keyed by file name).
    calibration:
        Calibration texts already in hand (camera name -> text), merged with the files.
    markers:
        The marker configuration as plain data, or ``None``.
    robots, cameras:
        Robot ids and camera names of the run (camera order = bit order of the camera masks).
    robot_model:
        The robot model as plain data (``dataclasses.asdict`` of ``robots.KheperaModel``): its
        size, wheel base and limits, or ``None``.
    seeds:
        Name -> seed of every random generator of the run.
    command_line:
        argv of the run (default ``sys.argv``).
    start_time:
        ISO 8601 start (default: now, UTC).
    """
    texts: dict[str, str] = dict(calibration or {})
    for f in calibration_files:
        p = Path(f)
        texts[p.name] = p.read_text(encoding="utf-8")
    return {
        "software": {"name": "flocklab", "version": software_version,
                     "python": ".".join(str(v) for v in sys.version_info[:3])},
        "command": command,
        "command_line": list(sys.argv if command_line is None else command_line),
        "start_time": start_time or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "config": dict(config or {}),
        "calibration": texts,
        "markers": None if markers is None else dict(markers),
        "robots": [int(i) for i in robots],
        "robot_model": None if robot_model is None else dict(robot_model),
        "cameras": list(cameras),
        "seeds": dict(seeds or {}),
    }
