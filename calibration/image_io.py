"""Image files read and written through bytes, so any file name works.

``cv2.imread`` and ``cv2.imwrite`` take the name as a C string: a name that is not UTF-8 (a
Linux file name may be any bytes) crashes the process inside OpenCV. These functions do the file
input and output in Python (``np.fromfile``, ``Path.write_bytes``) and leave only the decoding and
encoding to OpenCV (``cv2.imdecode``, ``cv2.imencode``).

>>> import tempfile, numpy as np
>>> from pathlib import Path
>>> from calibration.image_io import read_image_file, write_image_file
>>> folder = Path(tempfile.mkdtemp())
>>> image = np.full((4, 6, 3), 200, np.uint8)
>>> write_image_file(folder / "grey.png", image)
>>> read_image_file(folder / "grey.png").shape
(4, 6, 3)
>>> read_image_file(folder / "missing.png") is None
True
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np


def read_image_file(path: str | os.PathLike[str], flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    """The decoded image of a file (``flags`` as ``cv2.imread``'s), or ``None`` as ``cv2.imread`` gives.

    ``None`` when the file is missing, unreadable, empty or not an image OpenCV decodes.
    """
    try:
        data = np.fromfile(os.fspath(path), dtype=np.uint8)
    except (OSError, ValueError):
        return None
    if data.size == 0:
        return None
    return cv2.imdecode(data, flags)


def write_image_file(path: str | os.PathLike[str], image: np.ndarray, params: Sequence[int] = ()) -> None:
    """Encode ``image`` in the format of ``path``'s suffix (``params`` as ``cv2.imwrite``'s) and write it.

    Raises
    ------
    OSError
        The file cannot be written (its ``strerror`` says why), or ``ValueError`` when OpenCV cannot
        encode the image in that format (an unknown suffix).
    """
    path = Path(path)
    try:
        ok, data = cv2.imencode(path.suffix or ".png", image, list(params))
    except cv2.error as exc:
        raise ValueError(f"{path}: cannot encode a {image.shape} image as {path.suffix!r}") from exc
    if not ok:
        raise ValueError(f"{path}: cannot encode a {image.shape} image as {path.suffix!r}")
    path.write_bytes(data.tobytes())


def opencv_name(path: str | os.PathLike[str]) -> str | None:
    """``path`` as a name OpenCV's own file functions (``cv2.VideoCapture``) can take, or ``None``.

    ``None`` when the name is not valid UTF-8 (OpenCV would crash on it): the caller refuses it.

    >>> import os
    >>> from calibration.image_io import opencv_name
    >>> opencv_name("run/left.avi")
    'run/left.avi'
    >>> opencv_name(os.fsdecode(b"run/l\\xe9ft.avi")) is None
    True
    """
    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return None
    return name
