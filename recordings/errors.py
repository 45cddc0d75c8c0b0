"""Errors of the run log: every message names the file (and the topic or field) at fault."""

from __future__ import annotations


class RecordingError(Exception):
    """Base of every error :mod:`recordings` raises."""


class RunExistsError(RecordingError):
    """A run file already exists and the caller did not ask to overwrite it."""


class NotARunError(RecordingError):
    """The file is not a flocklab run log (not MCAP, or no flocklab manifest at its start)."""


class SchemaVersionError(RecordingError):
    """The run was written with a newer major schema version than this reader knows."""


class PayloadError(RecordingError):
    """A message does not fit its topic (unknown topic, missing field, a value JSON cannot hold)."""


class ReplayError(RecordingError):
    """A recorded run cannot be replayed as asked (missing topic, mismatching configuration)."""
