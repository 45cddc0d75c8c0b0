"""Find a calibration board in one image: its points in the image and on the board.

Pixel convention: u to the right, v down, the centre of the top-left pixel at ``(0, 0)``
(OpenCV's).

- chessboard: ``findChessboardCornersSB`` with ``EXHAUSTIVE | ACCURACY``;
- circles / acircles: ``findCirclesGrid``, with OpenCV's defaults, then with
  ``CALIB_CB_CLUSTERING`` (steeply tilted views), then with a blob detector whose area limits
  follow the image size (OpenCV's default detector drops blobs above 5000 px, i.e. big circles
  in big images);
- charuco: ``CharucoDetector(board).detectBoard`` (OpenCV 5 API), then the board's
  ``matchImagePoints``.
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike

import cv2
import numpy as np

from calibration.boards import Board
from calibration.errors import CalibrationError, PatternNotFound
from calibration.image_io import read_image_file

#: Least number of ChArUco corners for a usable view (a homography needs 4; fewer than 6 is
#: rarely worth calibrating on).
MIN_CHARUCO_CORNERS = 6


@dataclass(frozen=True)
class Detection:
    """The board found in one image.

    Attributes
    ----------
    name:
        The image's name (file name, or ``"camera 0 frame 12"``).
    image_size:
        ``(width, height)`` pixels.
    image_points:
        ``(N, 2)`` float64, pixels.
    object_points:
        ``(N, 3)`` float64, board frame, metres.
    ids:
        ``(N,)`` index of each point in :attr:`Board.object_points`.
    """

    name: str
    image_size: tuple[int, int]
    image_points: np.ndarray
    object_points: np.ndarray
    ids: np.ndarray

    @property
    def n_points(self) -> int:
        """Number of points found."""
        return int(self.image_points.shape[0])


def to_grey(image: np.ndarray, name: str = "image") -> np.ndarray:
    """An 8-bit single-channel view of a grey or BGR(A) image."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise CalibrationError(f"{name}: image must be 8-bit, not {image.dtype}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    raise CalibrationError(f"{name}: image of shape {image.shape} is neither grey nor BGR")


def read_image(path: str | PathLike[str]) -> np.ndarray:
    """Read an image file as 8-bit grey; a :class:`CalibrationError` naming the file if unreadable."""
    image = read_image_file(path, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise CalibrationError(f"{path}: not a readable image")
    return image


def blob_detector(image_size: tuple[int, int]) -> cv2.SimpleBlobDetector:
    """A dark-blob detector for circle grids whose area limits follow the image size."""
    params = cv2.SimpleBlobDetector_Params()
    w, h = image_size
    params.minArea = 9.0
    params.maxArea = 0.02 * w * h
    params.filterByColor = True
    params.blobColor = 0
    params.minDistBetweenBlobs = 3.0
    params.filterByConvexity = True
    params.minConvexity = 0.8
    params.filterByInertia = True
    params.minInertiaRatio = 0.05
    return cv2.SimpleBlobDetector_create(params)


def detect(image: np.ndarray, board: Board, *, name: str = "image") -> Detection:
    """Find ``board`` in ``image``.

    Parameters
    ----------
    image:
        8-bit grey or BGR image.
    board:
        The board to look for.
    name:
        The image's name, for errors and reports.

    Returns
    -------
    Detection
        For chessboards and circle grids all points, in :attr:`Board.object_points` order.

    Raises
    ------
    PatternNotFound
        Naming the image, when the board (or, for ChArUco, at least
        :data:`MIN_CHARUCO_CORNERS` corners) is not found.
    """
    grey = to_grey(image, name)
    size = (int(grey.shape[1]), int(grey.shape[0]))
    if board.kind == "chessboard":
        flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        found, corners = cv2.findChessboardCornersSB(grey, board.pattern_size, flags=flags)
        if not found or corners is None:
            raise PatternNotFound(name, f"no {board.describe()}")
        pts = corners.reshape(-1, 2).astype(np.float64)
        ids = np.arange(board.n_points)
    elif board.kind in ("circles", "acircles"):
        grid = cv2.CALIB_CB_SYMMETRIC_GRID if board.kind == "circles" else cv2.CALIB_CB_ASYMMETRIC_GRID
        found, centres = False, None
        # OpenCV's defaults first; then clustering (steep views), then blob limits for the image size
        for flags, tuned in ((grid, False), (grid | cv2.CALIB_CB_CLUSTERING, False), (grid, True),
                             (grid | cv2.CALIB_CB_CLUSTERING, True)):
            if tuned:
                found, centres = cv2.findCirclesGrid(
                    grey, board.pattern_size, flags=flags, blobDetector=blob_detector(size)
                )
            else:
                found, centres = cv2.findCirclesGrid(grey, board.pattern_size, flags=flags)
            if found:
                break
        if not found or centres is None:
            raise PatternNotFound(name, f"no {board.describe()}")
        pts = centres.reshape(-1, 2).astype(np.float64)
        ids = np.arange(board.n_points)
    else:
        detector = cv2.aruco.CharucoDetector(board.cv_board)
        corners, corner_ids, _, marker_ids = detector.detectBoard(grey)
        n = 0 if corner_ids is None else len(corner_ids)
        if n < MIN_CHARUCO_CORNERS:
            markers = 0 if marker_ids is None else len(marker_ids)
            raise PatternNotFound(
                name, f"{n} ChArUco corners from {markers} markers of {board.describe()}"
            )
        ids = np.asarray(corner_ids, dtype=np.int64).ravel()
        pts = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
        if board.cv_board.checkCharucoCornersCollinear(corner_ids):
            raise PatternNotFound(name, f"the {n} ChArUco corners found lie on one line")
    return Detection(name, size, pts, board.object_points[ids].copy(), ids)


def draw_detection(image: np.ndarray, detection: Detection | None, board: Board) -> np.ndarray:
    """A BGR copy of ``image`` with the detection drawn (or a red cross when none was found)."""
    grey = to_grey(image)
    out = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    if detection is None:
        h, w = grey.shape
        cv2.line(out, (0, 0), (w - 1, h - 1), (0, 0, 255), 2)
        cv2.line(out, (w - 1, 0), (0, h - 1), (0, 0, 255), 2)
        return out
    pts = detection.image_points.astype(np.float32).reshape(-1, 1, 2)
    if board.kind == "charuco":
        cv2.aruco.drawDetectedCornersCharuco(out, pts, detection.ids.astype(np.int32).reshape(-1, 1))
    else:
        cv2.drawChessboardCorners(out, board.pattern_size, pts, True)
    return out
