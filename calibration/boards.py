"""Calibration boards: what is printed, and where its points lie on the board, in metres.

Four kinds, with OpenCV's pattern-size convention (``cols`` points per row, ``rows`` points per
column, as ``patternSize = (cols, rows)``):

``chessboard``
    ``cols x rows`` inner corners, squares of side ``spacing``; point ``(i, j)`` (row ``i``,
    column ``j``) at ``(j * s, i * s, 0)``. Printed with ``(cols + 1) x (rows + 1)`` squares.
``circles``
    Symmetric grid of ``cols x rows`` dark circles, centres ``spacing`` apart:
    ``(j * s, i * s, 0)``.
``acircles``
    Asymmetric grid of OpenCV's samples: ``rows`` rows of ``cols`` circles, each row shifted by
    half a period; centre ``(i, j)`` at ``((2 j + i mod 2) * s, i * s, 0)``. ``spacing`` ``s`` is
    the distance between neighbouring rows, so circles in one row lie ``2 s`` apart and diagonal
    neighbours ``s * sqrt(2)`` apart.
``charuco``
    ChArUco board of ``cols x rows`` *squares* (OpenCV's ``CharucoBoard((squaresX, squaresY))``),
    squares of side ``spacing``, ArUco markers of side ``marker`` from ``dictionary``; its points
    are the ``(cols - 1) x (rows - 1)`` inner corners, identified by id, at the positions OpenCV's
    ``getChessboardCorners`` gives (origin at the board's outer top-left corner).

The board frame: x along a row, y down the columns (as printed, seen from the front), z into the
board, so a board seen from the front has z pointing away from the viewer (right-handed).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import cv2
import numpy as np

from calibration.errors import CalibrationError
from calibration.meta import BoardSpec

BoardKind = Literal["chessboard", "circles", "acircles", "charuco"]
BOARD_KINDS: tuple[str, ...] = ("chessboard", "circles", "acircles", "charuco")


@dataclass(frozen=True)
class Board:
    """A calibration board.

    Parameters
    ----------
    kind:
        ``"chessboard"``, ``"circles"``, ``"acircles"`` or ``"charuco"``.
    cols, rows:
        OpenCV's pattern size ``(cols, rows)``: points per row and per column (squares for
        ChArUco).
    spacing:
        Square side (chessboard, ChArUco) or grid spacing (circles), metres.
    marker:
        ChArUco only: side of the ArUco markers, metres (default ``0.75 * spacing``).
    dictionary:
        ChArUco only: name of the predefined ArUco dictionary (``"DICT_4X4_50"``).
    legacy:
        ChArUco only: the pre-4.6 layout for an even number of rows (boards printed with
        OpenCV before 4.6 or by calib.io).
    """

    kind: BoardKind
    cols: int
    rows: int
    spacing: float
    marker: float | None = None
    dictionary: str = "DICT_4X4_50"
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.kind not in BOARD_KINDS:
            raise CalibrationError(
                f"board kind: {self.kind!r} is not one of {', '.join(BOARD_KINDS)}"
            )
        least = 3 if self.kind == "charuco" else 2
        if int(self.cols) != self.cols or int(self.rows) != self.rows:
            raise CalibrationError(f"board size: {self.cols}x{self.rows} must be whole numbers")
        if self.cols < least or self.rows < least:
            raise CalibrationError(
                f"board size: {self.cols}x{self.rows} is too small for a {self.kind} "
                f"(at least {least}x{least})"
            )
        if not (np.isfinite(self.spacing) and self.spacing > 0):
            raise CalibrationError(f"board spacing: {self.spacing} m must be positive")
        if self.kind == "charuco":
            if not hasattr(cv2.aruco, self.dictionary):
                raise CalibrationError(f"board dictionary: unknown ArUco dictionary {self.dictionary!r}")
            marker = 0.75 * self.spacing if self.marker is None else float(self.marker)
            object.__setattr__(self, "marker", marker)
            if not (0 < marker < self.spacing):
                raise CalibrationError(
                    f"board marker: {marker} m must be positive and below the square side "
                    f"{self.spacing} m"
                )
            n_markers = (self.cols * self.rows) // 2
            capacity = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
            if n_markers > capacity.bytesList.shape[0]:
                raise CalibrationError(
                    f"board dictionary: {self.dictionary} has {capacity.bytesList.shape[0]} "
                    f"markers, the board needs {n_markers}"
                )
        elif self.marker is not None:
            raise CalibrationError(f"board marker: only a charuco board has markers, not {self.kind}")

    # ------------------------------------------------------------------ geometry
    @property
    def pattern_size(self) -> tuple[int, int]:
        """OpenCV's ``patternSize`` ``(cols, rows)`` (squares for ChArUco)."""
        return (int(self.cols), int(self.rows))

    @property
    def n_points(self) -> int:
        """Number of points a full detection has."""
        if self.kind == "charuco":
            return (self.cols - 1) * (self.rows - 1)
        return self.cols * self.rows

    @cached_property
    def object_points(self) -> np.ndarray:
        """Every point of the board in the board frame, ``(n_points, 3)`` float64, metres.

        In OpenCV's detection order (row by row); for ChArUco, index = corner id.
        """
        s = float(self.spacing)
        if self.kind == "charuco":
            return np.asarray(self.cv_board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        i, j = np.divmod(np.arange(self.cols * self.rows), self.cols)
        if self.kind == "acircles":
            x = (2 * j + i % 2) * s
        else:
            x = j * s
        pts = np.zeros((self.cols * self.rows, 3))
        pts[:, 0] = x
        pts[:, 1] = i * s
        return pts

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """The printed area ``(x_min, y_min, x_max, y_max)`` in the board frame, metres.

        Includes the outer squares of a chessboard and a quiet margin of one spacing around
        circle grids (the detectors need white space around the pattern).
        """
        s = float(self.spacing)
        if self.kind == "charuco":
            return (0.0, 0.0, self.cols * s, self.rows * s)
        pts = self.object_points
        lo = pts[:, :2].min(axis=0)
        hi = pts[:, :2].max(axis=0)
        pad = s if self.kind == "chessboard" else 1.5 * s
        return (lo[0] - pad, lo[1] - pad, hi[0] + pad, hi[1] + pad)

    @property
    def circle_diameter(self) -> float:
        """Diameter of the printed circles, metres (circle grids only)."""
        if self.kind == "circles":
            return 0.5 * float(self.spacing)
        if self.kind == "acircles":
            return 0.7 * float(self.spacing)
        raise CalibrationError(f"board: a {self.kind} has no circles")

    @cached_property
    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV ``CharucoBoard`` (ChArUco only)."""
        if self.kind != "charuco":
            raise CalibrationError(f"board: a {self.kind} is not a ChArUco board")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard(
            (int(self.cols), int(self.rows)), float(self.spacing), float(self.marker), dictionary
        )
        board.setLegacyPattern(bool(self.legacy))
        return board

    def describe(self) -> str:
        """One line for calibration files and reports, e.g. ``acircles 4x11, 20 mm``."""
        text = f"{self.kind} {self.cols}x{self.rows}, {self.spacing * 1000:g} mm"
        if self.kind == "charuco":
            text += f", markers {float(self.marker or 0.0) * 1000:g} mm {self.dictionary}"
            if self.legacy:
                text += " (legacy layout)"
        return text

    def spec(self) -> BoardSpec:
        """What a calibration file records of this board (:class:`~calibration.meta.BoardSpec`)."""
        charuco = self.kind == "charuco"
        return BoardSpec(
            self.kind, self.pattern_size, self.spacing,
            self.marker if charuco else None, self.dictionary if charuco else "",
        )


def board_from_options(
    kind: str,
    size: str,
    spacing_mm: float,
    *,
    marker_mm: float | None = None,
    dictionary: str = "DICT_4X4_50",
    legacy: bool = False,
) -> Board:
    """A board from command-line style options: ``size`` ``"WxH"``, lengths in millimetres."""
    parts = size.lower().replace("*", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise CalibrationError(f"--size: {size!r} is not WxH, e.g. 9x6")
    return Board(
        kind,  # type: ignore[arg-type]  # validated in Board.__post_init__
        int(parts[0]),
        int(parts[1]),
        float(spacing_mm) / 1000.0,
        marker=None if marker_mm is None else float(marker_mm) / 1000.0,
        dictionary=dictionary,
        legacy=legacy,
    )


def floor_board_pose(x: float, y: float, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Board-to-world transform of a board lying face up on the floor (Z = 0).

    Parameters
    ----------
    x, y:
        World position of the board's origin (its first point), metres.
    yaw:
        Direction of the board's x axis (along a row) in the world frame, radians from +X.

    Returns
    -------
    R, t:
        ``X_world = R @ X_board + t``; the board's z axis points down into the floor.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    x_axis = np.array([c, s, 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])
    y_axis = np.cross(z_axis, x_axis)
    return np.column_stack([x_axis, y_axis, z_axis]), np.array([x, y, 0.0])
