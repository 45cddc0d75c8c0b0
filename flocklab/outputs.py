"""Output files of the commands: checked before the work, and never lost after it.

:func:`check_output` runs before a command computes anything: it refuses an output that is one of
the command's inputs, an existing file without ``--force``, and a folder that does not exist or
cannot be written, each as a :class:`~flocklab.cli.CliError` naming the option.
:func:`write_or_rescue` writes a computed result; when the write fails after all (the disk
filled, the folder went away), the text goes to a file in the temporary folder instead, or to
standard output, and the error says where.

>>> import tempfile
>>> from pathlib import Path
>>> from flocklab.cli import CliError
>>> from flocklab.outputs import check_output
>>> folder = Path(tempfile.mkdtemp())
>>> (folder / "left01.jpg").write_bytes(b"jpeg")
4
>>> check_output(folder / "cam.yaml", option="-o", inputs=[folder / "left01.jpg"]).name
'cam.yaml'
>>> try:
...     check_output(folder / "left01.jpg", option="-o", inputs=[folder / "left01.jpg"])
... except CliError as exc:
...     print(str(exc).replace(str(folder), "DIR"))
-o DIR/left01.jpg: is one of the inputs; give another output file
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from flocklab.cli import CliError


def _same(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def check_output(
    path: str | os.PathLike[str],
    *,
    option: str,
    inputs: Iterable[str | os.PathLike[str]] = (),
    force: bool = False,
    may_replace: Iterable[str | os.PathLike[str]] = (),
) -> Path:
    """Check an output file before the work; returns it as a :class:`Path`.

    Parameters
    ----------
    path:
        The output file.
    option:
        The option that named it (``"-o"``, ``"--save"``), for messages.
    inputs:
        The command's input files and folders: the output may not be one of them (nor an
        existing file inside an input folder).
    force:
        Whether an existing file may be replaced (``--force``).
    may_replace:
        Inputs the command updates in place (``calibrate extrinsics`` adds the pose to its
        calibration file): replacing one of them needs no ``--force``.

    Raises
    ------
    CliError
        Naming ``option`` and the path.
    """
    out = Path(path)
    if any(_same(out, Path(p)) for p in may_replace):
        return out
    for item in inputs:
        item = Path(item)
        if _same(out, item) or (item.is_dir() and out.exists() and _same(out.parent, item)):
            raise CliError(f"{option} {out}: is one of the inputs; give another output file")
    if out.is_dir():
        raise CliError(f"{option} {out}: is a folder; give a file name")
    if out.exists() and not force:
        raise CliError(f"{option} {out}: exists; refusing to replace it (add --force)")
    parent = out.parent
    if not parent.is_dir():
        raise CliError(f"{option} {out}: cannot be written (folder {parent} does not exist)")
    if not os.access(parent, os.W_OK | os.X_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise CliError(f"{option} {out}: cannot be written (permission denied)")
    return out


def write_or_rescue(path: str | os.PathLike[str], text: str, write: Callable[[], None], *, option: str) -> None:
    """Run ``write`` (which writes ``text`` to ``path``); if it fails, keep ``text`` elsewhere.

    The rescue copy goes to the temporary folder (``flocklab-rescued-<name>-<pid>``), or when
    that fails too, to standard output; then a :class:`~flocklab.cli.CliError` (exit code 1)
    says what failed and where the result is.

    ``write`` may raise :class:`OSError` or any error with a message (the library's file errors).
    """
    try:
        write()
        return
    except (OSError, ValueError) as exc:
        reason = str(exc)
    out = Path(path)
    rescue = Path(tempfile.gettempdir()) / f"flocklab-rescued-{out.stem}-{os.getpid()}{out.suffix}"
    try:
        with open(rescue, "x", encoding="utf-8", newline="\n") as f:
            f.write(text)
    except OSError:
        sys.stdout.write(text)
        sys.stdout.flush()
        raise CliError(f"{option}: {reason}; the result is printed above on standard output", 1) from None
    raise CliError(f"{option}: {reason}; the result was saved to {rescue} instead", 1) from None
