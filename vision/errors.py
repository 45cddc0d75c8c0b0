"""Errors of the vision package.

Every error :mod:`vision` raises derives from :class:`VisionError`, so the command line and the
lab loop can catch the whole family at once. Messages are one line a lab operator can act on: they
name the file, field, device or camera at fault.
"""

from __future__ import annotations

from os import PathLike


class VisionError(Exception):
    """Base of every error raised by :mod:`vision`."""


class MarkerConfigError(VisionError, ValueError):
    """A marker configuration that cannot be used.

    Parameters
    ----------
    path:
        The file at fault (``"<default markers>"`` for configurations built in code).
    field:
        The field at fault, dotted for nested fields (``"markers.body_diameter_m"``,
        ``"robots[3].heading"``, ``"colours.red.paint"``); ``""`` when the file as a whole is at
        fault (missing, not TOML).
    detail:
        What is wrong with it, for the operator.
    """

    def __init__(self, path: str | PathLike[str], field: str, detail: str) -> None:
        self.path = str(path)
        self.field = field
        self.detail = detail
        where = f"field '{field}'" if field else "file"
        super().__init__(f"{self.path}: {where}: {detail}")

    def __reduce__(self) -> tuple[type, tuple[str, str, str]]:
        return (type(self), (self.path, self.field, self.detail))


class SourceError(VisionError):
    """A frame source that cannot deliver: a camera that does not open, a file that cannot be read.

    Parameters
    ----------
    source:
        The device or file at fault (``"camera 0"``, ``"/dev/video2"``, ``"run/cam0.avi"``).
    detail:
        What went wrong, for the operator.
    """

    def __init__(self, source: str | PathLike[str], detail: str) -> None:
        self.source = str(source)
        self.detail = detail
        super().__init__(f"{self.source}: {detail}")

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        return (type(self), (self.source, self.detail))


class DatasetError(SourceError):
    """A rendered or recorded frame dataset (``flocklab render``'s format) that cannot be read."""
