"""Reading and writing the package's text files (calibration YAML, colour, region and survey TOML).

One place says how a file is read (UTF-8, every failure a :class:`CalibrationFileError` naming the
file) and how it is written (whole, to a temporary file beside it that is then renamed, so a
reader never sees half a file and a crash leaves the old one in place).
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from calibration.errors import CalibrationFileError


def read_text(path: str | os.PathLike[str]) -> str:
    """The text of a UTF-8 file.

    Raises
    ------
    CalibrationFileError
        Naming the file: no such file, unreadable, or not UTF-8 text.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CalibrationFileError(path, "", "no such file") from None
    except OSError as exc:
        raise CalibrationFileError(path, "", f"cannot be read ({exc.strerror})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise CalibrationFileError(path, "", "not a text (UTF-8) file") from None


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The document of a TOML file; as :func:`read_text`, and ``not TOML (...)`` when it does not parse."""
    text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationFileError(path, "", f"not TOML ({exc})") from None


def _umask() -> int:
    """The process's umask, read without changing it where Linux tells it."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mode_for(path: Path) -> int:
    """Permission bits for a file written at ``path``: the old file's, or the umask's default."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~_umask()


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to a temporary file beside ``path``, then rename it.

    Readers never see half a file, and a crash leaves the old file in place. The file keeps the
    permissions of the file it replaces; a new file gets the umask's default (as ``open`` gives),
    not the temporary file's 0600, so the lab's other accounts can still read a calibration.

    Raises
    ------
    CalibrationFileError
        The file cannot be written (no such directory, no permission), naming the file.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise CalibrationFileError(path, "", f"cannot be written ({exc.strerror})") from None
    try:
        os.fchmod(fd, _mode_for(path))
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise CalibrationFileError(path, "", f"cannot be written ({exc.strerror})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
