"""Run recordings: the run log (MCAP, JSON messages with JSON Schemas), recorder, reader, replay.

A run is one ``.mcap`` file; its format is described in ``docs/recordings.md``. Record with
:class:`Recorder` (``log`` messages of a tick, then ``end_tick``), read with :class:`RunLog`, replay
poses through the controllers with :func:`recontrol` and frames through the tracker with
:class:`RecordedFrameSource`.

>>> import tempfile, pathlib
>>> from recordings import Recorder, RunLog, build_manifest
>>> path = pathlib.Path(tempfile.mkdtemp()) / "run.mcap"
>>> manifest = build_manifest("doc", software_version="0", start_time="2026-01-01T00:00:00+00:00")
>>> with Recorder(path, manifest=manifest) as rec:
...     for k in range(3):
...         rec.log("/metrics", {"energy": 0.0, "energy_normalized": 0.0, "delta": 0.0, "edges": 0,
...                 "components": 1, "min_distance": None, "closest_pair": None,
...                 "centroid_to_rendezvous": None}, tick=k, t=0.1 * k)
...         rec.end_tick(k, 0.1 * k)
>>> run = RunLog.open(path)
>>> run.version, [k for k, t, msgs in run.ticks()], run.torn
((1, 1), [0, 1, 2], None)
"""

from recordings.errors import (
    NotARunError,
    PayloadError,
    RecordingError,
    ReplayError,
    RunExistsError,
    SchemaVersionError,
)
from recordings.manifest import build_manifest
from recordings.reader import RunLog, read_run
from recordings.replay import RecordedFrameSource, compare_commands, recontrol, recorded_sources
from recordings.schema import SCHEMA_VERSION
from recordings.writer import Recorder

__all__ = [
    "SCHEMA_VERSION",
    "NotARunError",
    "PayloadError",
    "RecordingError",
    "RecordedFrameSource",
    "Recorder",
    "ReplayError",
    "RunExistsError",
    "RunLog",
    "SchemaVersionError",
    "build_manifest",
    "compare_commands",
    "read_run",
    "recontrol",
    "recorded_sources",
]
