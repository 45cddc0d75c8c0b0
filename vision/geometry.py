"""From the pixels of a marker's two disc centres to a robot pose in the world.

Pixel convention (as everywhere in :mod:`vision` and :mod:`calibration`): OpenCV's, ``(u, v)`` with
u to the right and v down, the centre of the top-left pixel at (0, 0). World frame: right-handed,
metres, floor Z = 0, Z up.

The marker discs lie on the plane Z = h above the floor (the top of the robot). Their image
positions are undistorted and their rays intersected with that plane through the camera model
(:meth:`calibration.camera.CameraModel.image_to_plane`); a floor homography would displace them
radially by ``h * r / (H - h)`` (2.6 cm at 1 m from the nadir for a camera at 2 m and h = 5 cm).
The robot's position is the body disc's centre on that plane (it sits on the robot's axis, so its
X, Y are the robot's floor position) and its heading the direction from the body disc's centre to
the heading disc's centre, in the world frame.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from calibration.camera import CameraModel
from vision.errors import VisionError
from vision.poses import wrap_angle


class PlaneCamera(Protocol):
    """The part of :class:`calibration.camera.CameraModel` this module uses."""

    def image_to_plane(self, pixels: np.ndarray, z: float = 0.0) -> np.ndarray: ...

    def pixel_footprint(self, points: np.ndarray) -> np.ndarray: ...


def markers_to_world(
    camera: PlaneCamera,
    body_uv: np.ndarray,
    head_uv: np.ndarray,
    height_m: float,
    *,
    centroid_error_px: float | np.ndarray = 0.1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World poses of markers from the image positions of their disc centres.

    Parameters
    ----------
    camera:
        The calibrated camera that saw the markers.
    body_uv, head_uv:
        ``(M, 2)`` image positions (pixels) of the body and heading disc centres.
    height_m:
        Height of the marker plane above the floor (m).
    centroid_error_px:
        Expected 1-sigma error of a disc centroid (pixels), scalar or ``(M,)``.

    Returns
    -------
    xy:
        ``(M, 2)`` world positions (m) of the robots' axes.
    theta:
        ``(M,)`` headings (rad, world frame, counter-clockwise from +X).
    error_m:
        ``(M,)`` expected 1-sigma position error (m): centroid error times the camera's pixel
        footprint on the marker plane at the robot.
    """
    body_uv = np.asarray(body_uv, dtype=np.float64).reshape(-1, 2)
    head_uv = np.asarray(head_uv, dtype=np.float64).reshape(-1, 2)
    m = body_uv.shape[0]
    if m == 0:
        return np.empty((0, 2)), np.empty(0), np.empty(0)
    world = camera.image_to_plane(np.concatenate([body_uv, head_uv]), float(height_m))
    body, head = world[:m], world[m:]
    return poses_from_plane(body, head, camera.pixel_footprint(body), centroid_error_px)


def poses_from_plane(
    body_xyz: np.ndarray,
    head_xyz: np.ndarray,
    footprint_m: np.ndarray,
    centroid_error_px: float | np.ndarray = 0.1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses from the disc centres already mapped onto the marker plane.

    Parameters
    ----------
    body_xyz, head_xyz:
        ``(M, 3)`` world points (m) of the body and heading disc centres on the marker plane.
    footprint_m:
        ``(M,)`` the camera's pixel footprint (m per pixel) at the body discs.
    centroid_error_px:
        Expected 1-sigma error of a disc centroid (pixels), scalar or ``(M,)``.

    Returns
    -------
    ``(xy (M, 2), theta (M,), error_m (M,))`` as :func:`markers_to_world`.
    """
    body_xyz = np.asarray(body_xyz, dtype=np.float64).reshape(-1, 3)
    head_xyz = np.asarray(head_xyz, dtype=np.float64).reshape(-1, 3)
    m = body_xyz.shape[0]
    d = head_xyz[:, :2] - body_xyz[:, :2]
    theta = wrap_angle(np.arctan2(d[:, 1], d[:, 0]))
    error = np.broadcast_to(np.asarray(centroid_error_px, dtype=np.float64), (m,)) * np.asarray(
        footprint_m, dtype=np.float64
    )
    return body_xyz[:, :2].copy(), theta, error.astype(np.float64)


def expected_pair_distance_px(
    camera: PlaneCamera, uv: np.ndarray, height_m: float, offset_m: float
) -> np.ndarray:
    """Expected image distance (pixels) between a body disc at ``uv`` and its heading disc.

    The heading disc lies ``offset_m`` from the body disc on the marker plane, in a direction not
    known yet; the distance in pixels is ``offset_m`` over the pixel footprint at the body disc.

    Parameters
    ----------
    uv:
        ``(M, 2)`` image positions (pixels) of candidate body discs.
    height_m:
        Height of the marker plane (m).
    offset_m:
        Centre-to-centre distance of the two discs on the marker plane (m).

    Returns
    -------
    ``(M,)`` distances in pixels.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if uv.shape[0] == 0:
        return np.empty(0)
    points = camera.image_to_plane(uv, float(height_m))
    return float(offset_m) / camera.pixel_footprint(points)


class PlaneMap:
    """A camera's pixel -> marker-plane mapping, cached for speed and exact to rounding.

    :meth:`calibration.camera.CameraModel.image_to_plane` undistorts by a Newton iteration on
    every call; the tracker maps a few dozen pixels per frame onto the same plane, so this class
    maps a grid of pixels once and then, for any pixels, interpolates the grid (bilinear) and
    refines each point with Newton steps on the forward projection
    (:meth:`~calibration.camera.CameraModel.world_to_image`): two steps take the bilinear guess
    (about 0.01 px off) to the exact inverse of the projection within about 1e-8 pixels
    (``tests/test_identify.py`` checks it against ``image_to_plane``), not a homography's
    approximation.

    It has the :class:`PlaneCamera` interface, so it stands in for the camera in
    :func:`markers_to_world` and :class:`vision.identify.Identifier`.

    Parameters
    ----------
    camera:
        The calibrated camera (:class:`calibration.camera.CameraModel`).
    z:
        Height of the plane (m), e.g. the marker height.
    step_px:
        Grid spacing (pixels).
    """

    _NEWTON_STEPS = 2

    def __init__(self, camera: CameraModel, z: float, *, step_px: float = 16.0) -> None:
        self.camera = camera
        self.z = float(z)
        w, h = camera.image_size
        self._u = np.append(np.arange(0.0, w - 1, step_px), w - 1.0)
        self._v = np.append(np.arange(0.0, h - 1, step_px), h - 1.0)
        uu, vv = np.meshgrid(self._u, self._v)
        plane = camera.image_to_plane(np.column_stack([uu.ravel(), vv.ravel()]), self.z)
        # Row j * len(u) + i: grid point (u[i], v[j]): its x, y and the camera's pixel footprint there.
        self._grid = np.column_stack([plane[:, :2], camera.pixel_footprint(plane)])
        if not np.all(np.isfinite(self._grid)):
            raise VisionError(f"camera {camera.name!r}: part of its image does not map onto the plane Z = {z} m")

    def image_to_plane(self, pixels: np.ndarray, z: float = 0.0) -> np.ndarray:
        """``(N, 3)`` world points (m) on the plane ``Z = z`` of pixels ``(N, 2)``.

        The cached grid serves ``z`` equal to the map's height; other heights go to the camera.
        Pixels outside the image are mapped by the camera too.
        """
        pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if float(z) != self.z or not self._inside(pixels):
            return self.camera.image_to_plane(pixels, z)
        return self._map(pixels)[0]

    def plane_and_footprint(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`image_to_plane` on the map's plane, and the pixel footprint (m per pixel) there.

        The footprint is interpolated on the grid (to about 1e-5 of itself): one lookup for both,
        where :meth:`pixel_footprint` of the mapped points costs about as much again as the mapping.
        """
        pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if not self._inside(pixels):
            plane = self.camera.image_to_plane(pixels, self.z)
            return plane, self.camera.pixel_footprint(plane)
        return self._map(pixels)

    def _inside(self, pixels: np.ndarray) -> bool:
        """Whether there are pixels and the grid covers them all."""
        u, v = pixels[:, 0], pixels[:, 1]
        return pixels.shape[0] > 0 and bool(
            np.all((u >= self._u[0]) & (u <= self._u[-1]) & (v >= self._v[0]) & (v <= self._v[-1]))
        )

    def _map(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plane points ``(N, 3)`` and footprints ``(N,)`` of ``pixels`` the grid covers."""
        u, v = pixels[:, 0], pixels[:, 1]
        nu = self._u.size
        i = np.minimum(np.searchsorted(self._u, u, side="right") - 1, nu - 2)
        j = np.minimum(np.searchsorted(self._v, v, side="right") - 1, self._v.size - 2)
        du = (self._u[i + 1] - self._u[i])[:, None]
        dv = (self._v[j + 1] - self._v[j])[:, None]
        fu = (u - self._u[i])[:, None] / du
        fv = (v - self._v[j])[:, None] / dv
        cell = j * nu + i  # rows of the flattened grid
        grid = self._grid
        p00, p01 = grid[cell], grid[cell + 1]
        p10, p11 = grid[cell + nu], grid[cell + nu + 1]
        guess = (1 - fv) * ((1 - fu) * p00 + fu * p01) + fv * ((1 - fu) * p10 + fu * p11)
        xy, footprint = guess[:, :2], guess[:, 2]
        p00, p01, p10, p11 = p00[:, :2], p01[:, :2], p10[:, :2], p11[:, :2]
        # Local inverse Jacobian (metres per pixel) of the cell, for the Newton steps.
        d_du = ((p01 - p00) * (1 - fv) + (p11 - p10) * fv) / du
        d_dv = ((p10 - p00) * (1 - fu) + (p11 - p01) * fu) / dv
        out = np.empty((xy.shape[0], 3))
        out[:, 2] = self.z
        for _ in range(self._NEWTON_STEPS):
            out[:, :2] = xy
            r = self.camera.world_to_image(out) - pixels
            xy = xy - d_du * r[:, :1] - d_dv * r[:, 1:]
        out[:, :2] = xy
        return out, footprint

    def pixel_footprint(self, points: np.ndarray) -> np.ndarray:
        """The camera's pixel footprint (m per pixel) at world points ``(N, 3)``."""
        return self.camera.pixel_footprint(points)
