"""Errors of the calibration package.

Every error the package raises derives from :class:`CalibrationError`, so a caller (the CLI, the
lab loop) can catch the whole family at once. Messages are one line a lab operator can act on:
they name the field, file or image at fault.
"""

from __future__ import annotations

from os import PathLike


class CalibrationError(ValueError):
    """Base of every error raised by :mod:`calibration` (a bad parameter, model or input).

    It is a :class:`ValueError` too, because every one of them is a value the caller passed or
    loaded that cannot be used.
    """


class CalibrationFileError(CalibrationError):
    """A calibration or colour file that cannot be used: corrupt, incomplete or for another camera.

    Parameters
    ----------
    path:
        The file at fault.
    field:
        The field at fault, dotted for nested fields (``"camera_matrix"``,
        ``"colours.red.hue"``); ``""`` when the file as a whole is at fault (empty, not YAML).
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


class PatternNotFound(CalibrationError):
    """The calibration pattern (board, grid, markers) was not found in an image.

    Parameters
    ----------
    image:
        The image's name or path (or a live camera's frame label, e.g. ``"camera 0 frame 12"``).
    detail:
        Optional detail (which pattern, how many corners were found).
    """

    def __init__(self, image: str | PathLike[str], detail: str = "") -> None:
        self.image = str(image)
        self.detail = detail
        message = f"{self.image}: calibration pattern not found"
        super().__init__(f"{message} ({detail})" if detail else message)

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        return (type(self), (self.image, self.detail))
