"""Frame sources: the interface, and the sources that read images from cameras and files.

A :class:`FrameSource` gives :class:`~vision.frames.Frame` objects with ``read()`` until it is
exhausted (then ``None``), closes with ``close()``, is a context manager and iterates over its
frames. Implementations:

:class:`OpenCVDeviceSource`
    A live camera (V4L2 index or device path), exposure and white balance locked where the camera
    allows.
:class:`VideoFileSource`
    A video file (any container OpenCV reads, e.g. MJPG in AVI).
:class:`ImageFolderSource`
    A folder (or glob) of image files, sorted by name, timed by a sidecar or a fixed period.
:class:`ReplaySource`
    One camera of a frame dataset (:mod:`vision.dataset`, ``docs/datasets.md``), with its times
    and truth.

The synthetic renderer's cameras (:class:`~vision.synthetic_sources.SyntheticSource`) live in
:mod:`vision.synthetic_sources`: they render scenes rather than read images.

Timestamps are seconds on the run clock at mid-exposure. Errors are :class:`~vision.errors.SourceError`
naming the device or file.
"""

from __future__ import annotations

import csv
import glob as globmod
import math
import time
from collections.abc import Callable, Iterator, Sequence
from os import PathLike
from pathlib import Path
from types import TracebackType
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from calibration.camera import CameraModel
from calibration.image_io import opencv_name, read_image_file
from vision.dataset import load_dataset
from vision.errors import SourceError
from vision.frames import Frame
from vision.truth import FrameTruth

#: Image file suffixes an :class:`ImageFolderSource` picks up.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")

#: Sidecar file of an image folder: ``filename,timestamp_s`` lines.
TIMESTAMPS_FILE = "timestamps.csv"


@runtime_checkable
class FrameSource(Protocol):
    """Anything that delivers frames: ``read()`` until ``None``, then ``close()``."""

    def read(self) -> Frame | None:
        """The next frame, or ``None`` when the source is exhausted (or the camera stopped)."""
        ...

    def close(self) -> None:
        """Release the device or files; further reads return ``None``."""
        ...

    def __enter__(self) -> FrameSource: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...

    def __iter__(self) -> Iterator[Frame]: ...


class FrameSourceBase:
    """Shared context-manager and iteration behaviour of the sources."""

    camera: str

    def read(self) -> Frame | None:  # pragma: no cover - every subclass overrides it
        raise NotImplementedError

    def close(self) -> None:
        """Release resources (nothing to release by default)."""

    def __enter__(self) -> FrameSourceBase:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame


# ---------------------------------------------------------------------- OpenCV devices and files


def _as_bgr(image: np.ndarray) -> np.ndarray:
    """OpenCV's decoded image as ``(H, W, 3)`` uint8 BGR (grey and BGRA converted)."""
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.dtype != np.uint8:
        return cv2.convertScaleAbs(image, alpha=255.0 / float(np.iinfo(image.dtype).max))
    return np.ascontiguousarray(image)


def _check_size(image: np.ndarray, image_size: tuple[int, int] | None, where: str) -> None:
    """Refuse an image whose ``(width, height)`` is not ``image_size`` (the calibration's)."""
    if image_size is not None and (image.shape[1], image.shape[0]) != image_size:
        raise SourceError(
            where,
            f"is {image.shape[1]}x{image.shape[0]} pixels, but the camera's calibration is for "
            f"{image_size[0]}x{image_size[1]}: its poses would be wrong",
        )


class OpenCVDeviceSource(FrameSourceBase):
    """A live camera through OpenCV (V4L2 on Linux).

    Parameters
    ----------
    index_or_path:
        V4L2 device index (``0``, or the string ``"0"``) or path (``/dev/video2``; any path
        OpenCV opens).
    width, height:
        Requested image size, pixels; a camera that delivers another size is an error (its
        calibration would not fit).
    exposure:
        Fixed exposure in the driver's units (V4L2 ``exposure_time_absolute``: 100 us steps), with
        auto exposure off; ``None`` only tries to switch auto exposure off.
    white_balance:
        Fixed white-balance temperature, kelvin, with auto white balance off; ``None`` only tries
        to switch it off.
    camera:
        The camera's name on its frames (as in its calibration).
    exposure_s:
        Exposure time, seconds: a frame's timestamp is its arrival time minus half of it
        (mid-exposure) minus ``latency_s``.
    latency_s:
        Delay between the end of exposure and the frame's arrival, seconds (webcams: tens of ms).
    clock:
        The run clock, seconds (default :func:`time.monotonic`).

    Attributes
    ----------
    locked:
        ``{"exposure": bool, "white_balance": bool}``: whether each automatic control was switched
        off (a camera may not allow it; colour thresholds then drift with the scene).

    Raises
    ------
    SourceError
        The device does not open, delivers another size, or refuses an explicit exposure or
        white balance.
    """

    def __init__(
        self,
        index_or_path: int | str | PathLike[str],
        *,
        width: int = 1024,
        height: int = 768,
        exposure: float | None = None,
        white_balance: float | None = None,
        camera: str = "cam0",
        exposure_s: float = 0.0,
        latency_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.camera = camera
        self._clock = clock
        self._offset = exposure_s / 2 + latency_s
        self._index = 0
        if isinstance(index_or_path, str) and index_or_path.isdigit():
            index_or_path = int(index_or_path)  # "0" on a command line means camera 0
        if isinstance(index_or_path, int):
            self.device = f"camera {index_or_path}"
            cap = cv2.VideoCapture(index_or_path, cv2.CAP_V4L2)
        else:
            self.device = str(index_or_path)
            cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            cap.release()
            raise SourceError(self.device, "cannot be opened (no such device, or in use by another program)")
        self._cap: cv2.VideoCapture | None = cap
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self.locked = {
            # V4L2 through OpenCV takes the driver's value (1 manual, 3 aperture priority); older
            # builds and the libv4l wrapper want 0.25 for manual.
            "exposure": bool(cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1) or cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 0.25)),
            "white_balance": bool(cap.set(cv2.CAP_PROP_AUTO_WB, 0)),
        }
        if exposure is not None and not cap.set(cv2.CAP_PROP_EXPOSURE, float(exposure)):
            self.close()
            raise SourceError(self.device, f"refuses a fixed exposure of {exposure} (--exposure)")
        if white_balance is not None and not cap.set(cv2.CAP_PROP_WB_TEMPERATURE, float(white_balance)):
            self.close()
            raise SourceError(self.device, f"refuses a fixed white balance of {white_balance} K (--white-balance)")
        self._size = (width, height)

    def read(self) -> Frame | None:
        """The next frame; ``None`` once the device stops delivering or is closed."""
        if self._cap is None:
            return None
        ok, image = self._cap.read()
        arrival = self._clock()
        if not ok or image is None:
            return None
        image = _as_bgr(image)
        if (image.shape[1], image.shape[0]) != self._size:
            size = f"{image.shape[1]}x{image.shape[0]}"
            self.close()
            raise SourceError(self.device, f"delivers {size} images, not the {self._size[0]}x{self._size[1]} asked for")
        frame = Frame(image=image, timestamp=arrival - self._offset, camera=self.camera, index=self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        """Release the device."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class VideoFileSource(FrameSourceBase):
    """Frames of a video file, timed by their position in it.

    Parameters
    ----------
    path:
        The video file (any container and codec OpenCV reads: MJPG in AVI always works).
    camera:
        The camera's name on its frames.
    period:
        Time between frames, seconds; default ``1 / fps`` from the file.
    start_time:
        Timestamp of the first frame, seconds.
    image_size:
        ``(width, height)`` in pixels the frames must have (the camera calibration's); ``None``
        checks nothing.

    Raises
    ------
    SourceError
        The file does not exist, has a name that is not UTF-8, does not open as a video, or has
        no frame rate and no ``period`` was given; when read, a frame of another size than
        ``image_size``.
    """

    def __init__(
        self,
        path: str | PathLike[str],
        *,
        camera: str = "cam0",
        period: float | None = None,
        start_time: float = 0.0,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        self.path = Path(path)
        self.camera = camera
        if not self.path.is_file():
            raise SourceError(self.path, "no such video file")
        name = opencv_name(self.path)
        if name is None:
            raise SourceError(self.path, "the file name is not UTF-8, which OpenCV cannot open: rename the file")
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        cap = cv2.VideoCapture(name)
        if not cap.isOpened():
            cap.release()
            raise SourceError(self.path, "cannot be opened as a video (unknown container or codec)")
        if period is None:
            fps = cap.get(cv2.CAP_PROP_FPS)
            if not (math.isfinite(fps) and fps > 0):
                cap.release()
                raise SourceError(self.path, "has no frame rate: give the period between frames")
            period = 1.0 / fps
        self.period = float(period)
        self._start = float(start_time)
        self._cap: cv2.VideoCapture | None = cap
        self._index = 0

    def read(self) -> Frame | None:
        """The next frame, ``None`` at the end of the file."""
        if self._cap is None:
            return None
        ok, image = self._cap.read()
        if not ok or image is None:
            return None
        _check_size(image, self.image_size, f"{self.path} frame {self._index}")
        frame = Frame(
            image=_as_bgr(image),
            timestamp=self._start + self._index * self.period,
            camera=self.camera,
            index=self._index,
        )
        self._index += 1
        return frame

    def close(self) -> None:
        """Release the file."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None


# ---------------------------------------------------------------------- image files


def _image_files(folder_or_glob: str | PathLike[str]) -> tuple[list[Path], Path]:
    text = str(folder_or_glob)
    p = Path(text)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        return files, p
    if any(ch in text for ch in "*?["):
        files = sorted(Path(f) for f in globmod.glob(text) if Path(f).is_file())
        return files, Path(text).parent
    raise SourceError(text, "no such folder (give a folder of images or a glob such as 'run/*.png')")


def _read_sidecar(path: Path) -> dict[str, float]:
    out: dict[str, float] = {}
    try:
        with path.open(newline="", encoding="utf-8") as f:
            for number, row in enumerate(csv.reader(f), start=1):
                if not row or row[0].startswith("#"):
                    continue
                if len(row) != 2:
                    raise SourceError(path, f"line {number}: expected 'filename,timestamp_s'")
                try:
                    out[row[0].strip()] = float(row[1])
                except ValueError:
                    if number == 1:
                        continue  # a header line
                    raise SourceError(path, f"line {number}: timestamp {row[1]!r} is not a number") from None
    except OSError as exc:
        raise SourceError(path, f"cannot read: {exc.strerror or exc}") from exc
    return out


class ImageFolderSource(FrameSourceBase):
    """Image files, sorted by name, one frame each.

    Parameters
    ----------
    folder_or_glob:
        A folder (its ``.png .jpg .jpeg .bmp .tif .tiff`` files) or a glob pattern.
    camera:
        The camera's name on its frames.
    period:
        Time between frames, seconds, when there is no timestamp sidecar.
    timestamps:
        Explicit timestamps (seconds), one per file; overrides the sidecar and ``period``.
    start_time:
        Timestamp of the first frame with ``period``, seconds.
    truths:
        For datasets: the truth of each frame (attached to the frames).
    image_size:
        ``(width, height)`` in pixels the images must have (the camera calibration's); ``None``
        checks nothing.

    Timestamps come, in order of preference, from ``timestamps``, from a sidecar
    ``timestamps.csv`` beside the images (``filename,timestamp_s`` lines, an optional header),
    or from ``start_time + index * period``.

    Raises
    ------
    SourceError
        No such folder, no images, no way to time them, or (when read) a file that is not an image
        or not of ``image_size``.
    """

    def __init__(
        self,
        folder_or_glob: str | PathLike[str],
        *,
        camera: str = "cam0",
        period: float | None = None,
        timestamps: Sequence[float] | None = None,
        start_time: float = 0.0,
        truths: Sequence[FrameTruth | None] | None = None,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        self.camera = camera
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.files, folder = _image_files(folder_or_glob)
        if not self.files:
            raise SourceError(folder_or_glob, f"no image files ({', '.join(IMAGE_SUFFIXES)})")
        if timestamps is not None:
            times = [float(t) for t in timestamps]
        elif (folder / TIMESTAMPS_FILE).is_file():
            sidecar = _read_sidecar(folder / TIMESTAMPS_FILE)
            missing = [f.name for f in self.files if f.name not in sidecar]
            if missing:
                raise SourceError(folder / TIMESTAMPS_FILE, f"no timestamp for {missing[0]}")
            times = [sidecar[f.name] for f in self.files]
        elif period is not None:
            times = [start_time + i * float(period) for i in range(len(self.files))]
        else:
            raise SourceError(folder_or_glob, f"no {TIMESTAMPS_FILE} beside the images: give the period between frames")
        if len(times) != len(self.files):
            raise SourceError(folder_or_glob, f"{len(times)} timestamps for {len(self.files)} images")
        if truths is not None and len(truths) != len(self.files):
            raise SourceError(folder_or_glob, f"{len(truths)} truth records for {len(self.files)} images")
        self.timestamps = times
        self._truths = truths
        self._index = 0
        self._closed = False

    def __len__(self) -> int:
        return len(self.files)

    def read(self) -> Frame | None:
        """The next image, ``None`` after the last."""
        if self._closed or self._index >= len(self.files):
            return None
        path = self.files[self._index]
        image = read_image_file(path, cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(path, "cannot be read as an image")
        _check_size(image, self.image_size, str(path))
        truth = self._truths[self._index] if self._truths is not None else None
        frame = Frame(
            image=_as_bgr(image), timestamp=self.timestamps[self._index], camera=self.camera, index=self._index, truth=truth
        )
        self._index += 1
        return frame

    def close(self) -> None:
        """Stop; further reads return ``None``."""
        self._closed = True


class ReplaySource(ImageFolderSource):
    """One camera of a frame dataset (``flocklab render`` output, see :mod:`vision.dataset`).

    Frames carry the dataset's timestamps and, for rendered datasets, their truth.

    Parameters
    ----------
    dataset:
        The dataset folder.
    camera:
        The camera's name (a key of ``cameras`` in its ``rig.yaml``).

    Raises
    ------
    SourceError
        (:class:`~vision.errors.DatasetError`) a missing or malformed ``rig.yaml``, an unknown
        camera, or frame files that do not match the index.
    """

    def __init__(self, dataset: str | PathLike[str], camera: str) -> None:
        self.dataset = load_dataset(dataset)
        if camera not in self.dataset.frames:
            known = ", ".join(self.dataset.cameras)
            raise SourceError(self.dataset.root / "rig.yaml", f"no camera {camera!r} (cameras: {known})")
        self._calibration = self.dataset.camera(camera)
        times, truths = self.dataset.read_index(camera)
        folder = self.dataset.frames[camera]
        if not folder.is_dir():
            raise SourceError(folder, "frame folder missing")
        super().__init__(
            folder,
            camera=camera,
            timestamps=times,
            truths=truths if all(t is not None for t in truths) else None,
            image_size=self._calibration.image_size,
        )

    def calibration(self) -> CameraModel:
        """The camera's calibration from the dataset."""
        return self._calibration
