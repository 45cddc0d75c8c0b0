"""Synthetic calibration images: boards and floor markers seen through a known camera.

A printed plane (a board, or the floor with ArUco markers) is drawn as a texture; each image pixel
is traced back through the exact inverse of OpenCV's distortion model to a ray, the ray is cut with
the plane, and the texture is sampled there (``cv2.remap``). Every pixel is supersampled
(``supersample**2`` rays averaged), then the image is blurred and noise is added. The distortion is
therefore exactly OpenCV's (what ``cv2.projectPoints`` computes), and the truth of every point is
known: project the board's object points with the same camera.

Pixel convention (as everywhere in :mod:`calibration`): u to the right, v down, the centre of the
top-left pixel at ``(0, 0)``. Textures follow the same convention in texel units.
"""

from __future__ import annotations

import functools
from typing import Any

import cv2
import numpy as np

from calibration.boards import Board
from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.fiducials import FloorMarker, FloorSurvey


# ------------------------------------------------------------------------------ camera rays
@functools.lru_cache(maxsize=8)
def _rays_cached(key: tuple[bytes, bytes, int, int, int]) -> np.ndarray:
    k_bytes, d_bytes, w, h, ss = key
    K = np.frombuffer(k_bytes).reshape(3, 3)
    dist = np.frombuffer(d_bytes)
    offsets = (np.arange(ss) + 0.5) / ss - 0.5
    u = (np.arange(w)[:, None] + offsets[None, :]).ravel()
    v = (np.arange(h)[:, None] + offsets[None, :]).ravel()
    uu, vv = np.meshgrid(u, v)
    # The camera model's exact inverse of the lens (skew is not rendered: calibrations here never
    # estimate it, and CameraModel refuses it).
    xy = CameraModel(K, dist, (w, h)).undistort_pixels(np.column_stack([uu.ravel(), vv.ravel()]))
    if not np.all(np.isfinite(xy)):
        raise CalibrationError("synthetic: the lens distortion cannot be inverted over the image")
    rays = xy.reshape(h * ss, w * ss, 2).astype(np.float32)
    rays.setflags(write=False)
    return rays


def camera_rays(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int], supersample: int) -> np.ndarray:
    """Undistorted normalised ray coordinates ``(h*ss, w*ss, 2)`` float32 of every sub-pixel sample.

    Cached per camera: rendering many views through one camera traces the lens once.
    """
    K = np.ascontiguousarray(K, dtype=np.float64)
    d = np.ascontiguousarray(np.asarray(dist, dtype=np.float64).ravel())
    w, h = int(image_size[0]), int(image_size[1])
    return _rays_cached((K.tobytes(), d.tobytes(), w, h, int(supersample)))


# ------------------------------------------------------------------------- textures
def board_texture(board: Board, texel: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The printed board as a greyscale texture, and its texel -> board-frame affine map.

    Parameters
    ----------
    board:
        The board.
    texel:
        Texel side in metres (default ``spacing / 48``).

    Returns
    -------
    texture:
        ``uint8`` image (white paper 235, black ink 20), anti-aliased.
    texel_to_board:
        ``(2, 3)`` affine: board ``(x, y)`` metres of the texel ``(u, v)``.
    """
    texel = float(board.spacing) / 48.0 if texel is None else float(texel)
    if board.kind == "charuco":
        # a whole number of texels per square, so generateImage draws every square edge on a
        # texel boundary; a quiet margin of one square all round
        n = max(8, int(round(board.spacing / texel)))
        texel = board.spacing / n
        size = (board.cols * n + 2 * n, board.rows * n + 2 * n)
        img = board.cv_board.generateImage(size, marginSize=n, borderBits=1)
        # ink 20, paper 235, like the other boards
        img = (20 + (img.astype(np.float64) / 255.0) * 215).astype(np.uint8)
        affine = np.array([[texel, 0.0, (0.5 - n) * texel], [0.0, texel, (0.5 - n) * texel]])
        return img, affine
    x0, y0, x1, y1 = board.extent
    margin = board.spacing
    x0, y0, x1, y1 = x0 - margin, y0 - margin, x1 + margin, y1 + margin
    w = int(np.ceil((x1 - x0) / texel))
    h = int(np.ceil((y1 - y0) / texel))
    ss = 4
    u = (np.arange(w * ss) + 0.5) / ss
    v = (np.arange(h * ss) + 0.5) / ss
    bx = x0 + u * texel
    by = y0 + v * texel
    if board.kind == "chessboard":
        s = board.spacing
        inside_x = (bx >= -s) & (bx < board.cols * s)
        inside_y = (by >= -s) & (by < board.rows * s)
        parity = (np.floor(by / s)[:, None] + np.floor(bx / s)[None, :]) % 2 == 1
        ink = parity & inside_y[:, None] & inside_x[None, :]
    else:
        ink = np.zeros((h * ss, w * ss), dtype=bool)
        r = 0.5 * board.circle_diameter
        pts = board.object_points
        for cx, cy in pts[:, :2]:
            ju = slice(max(0, int((cx - r - x0) / texel * ss)), int((cx + r - x0) / texel * ss) + 2)
            iv = slice(max(0, int((cy - r - y0) / texel * ss)), int((cy + r - y0) / texel * ss) + 2)
            dx = bx[ju][None, :] - cx
            dy = by[iv][:, None] - cy
            ink[iv, ju] |= dx * dx + dy * dy <= r * r
    fine = np.where(ink, 20.0, 235.0).astype(np.float32)
    img = cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA)
    affine = np.array([[texel, 0.0, x0 + 0.5 * texel], [0.0, texel, y0 + 0.5 * texel]])
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), affine


def floor_texture(
    survey: FloorSurvey, *, texel: float = 0.0005, margin: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """The floor with its ArUco markers, seen from above with world +Y up the page.

    Returns the ``uint8`` texture (floor 150, marker ink 20, white quiet zone 235) and the
    ``(2, 3)`` affine from texel ``(u, v)`` to world ``(x, y)`` metres.
    """
    corners = np.concatenate([m.corners() for m in survey.markers])
    quiet = max(m.size for m in survey.markers) * 0.25 + margin
    x0, y0 = corners[:, :2].min(axis=0) - quiet
    x1, y1 = corners[:, :2].max(axis=0) + quiet
    w = int(np.ceil((x1 - x0) / texel))
    h = int(np.ceil((y1 - y0) / texel))
    tex = np.full((h, w), 150.0, dtype=np.float32)
    # texel (u, v) <-> world (x0 + (u + 0.5) texel, y1 - (v + 0.5) texel)
    to_world = np.array([[texel, 0.0, x0 + 0.5 * texel], [0.0, -texel, y1 - 0.5 * texel]])
    dictionary = survey.cv_dictionary()
    for m in survey.markers:
        _paint_marker(tex, m, dictionary, to_world)
    return np.clip(np.rint(tex), 0, 255).astype(np.uint8), to_world


def _paint_marker(tex: np.ndarray, m: FloorMarker, dictionary: cv2.aruco.Dictionary, to_world: np.ndarray) -> None:
    """Warp one marker (with a white quiet zone of a quarter side) into the floor texture."""
    bits = dictionary.markerSize + 2
    px = 40 * bits
    marker = cv2.aruco.generateImageMarker(dictionary, m.id, px, borderBits=1).astype(np.float32)
    marker = 20.0 + marker / 255.0 * 215.0
    quiet = px // 4
    sheet = np.full((px + 2 * quiet, px + 2 * quiet), 235.0, dtype=np.float32)
    sheet[quiet : quiet + px, quiet : quiet + px] = marker
    # sheet pixel corners (top-left, top-right, bottom-left) -> world corners of the sheet
    world_tl, world_tr, _, world_bl = m.corners()[:, :2]
    grow = (px + 2 * quiet) / px
    centre = np.array([m.x, m.y])
    tl = centre + (world_tl - centre) * grow
    tr = centre + (world_tr - centre) * grow
    bl = centre + (world_bl - centre) * grow
    inv = cv2.invertAffineTransform(to_world)

    def texel_of(p: np.ndarray) -> np.ndarray:
        return inv[:, :2] @ p + inv[:, 2]

    n = px + 2 * quiet
    src = np.float32([[-0.5, -0.5], [n - 0.5, -0.5], [-0.5, n - 0.5]])
    dst = np.float32([texel_of(tl), texel_of(tr), texel_of(bl)])
    A = cv2.getAffineTransform(src, dst)
    h, w = tex.shape
    warped = cv2.warpAffine(sheet, A, (w, h), flags=cv2.INTER_AREA, borderValue=-1.0)
    cover = cv2.warpAffine(np.ones_like(sheet), A, (w, h), flags=cv2.INTER_LINEAR, borderValue=0.0)
    mask = cover > 0.999
    tex[mask] = warped[mask]


# -------------------------------------------------------------------------- rendering
def render_plane(
    K: np.ndarray,
    dist: np.ndarray,
    image_size: tuple[int, int],
    texture: np.ndarray,
    texel_to_plane: np.ndarray,
    plane_to_camera: tuple[np.ndarray, np.ndarray],
    *,
    background: float = 70.0,
    supersample: int = 3,
    blur_sigma: float = 0.0,
    noise_sigma: float = 0.0,
    rng: np.random.Generator | int | None = None,
) -> np.ndarray:
    """Render a textured plane through a camera with distortion.

    Parameters
    ----------
    K, dist:
        Camera matrix (pixels) and OpenCV distortion coefficients.
    image_size:
        ``(width, height)`` pixels.
    texture:
        ``uint8`` greyscale texture of the plane.
    texel_to_plane:
        ``(2, 3)`` affine from texel ``(u, v)`` to plane ``(x, y)`` metres.
    plane_to_camera:
        ``(R, t)``: ``X_cam = R @ [x, y, 0] + t`` (metres).
    background:
        Grey level where a ray misses the texture.
    supersample:
        Rays per pixel side; the image is their average (area anti-aliasing).
    blur_sigma, noise_sigma:
        Gaussian blur (pixels) and additive Gaussian noise (grey levels) applied at the end.
    rng:
        Seed or generator for the noise.

    Returns
    -------
    ``uint8`` image ``(height, width)``.
    """
    if supersample < 1:
        raise CalibrationError(f"synthetic: supersample {supersample} must be at least 1")
    R, t = (np.asarray(a, dtype=np.float64) for a in plane_to_camera)
    t = t.reshape(3)
    w, h = int(image_size[0]), int(image_size[1])
    rays = camera_rays(K, dist, image_size, supersample)
    rx, ry = rays[..., 0], rays[..., 1]
    # ray X = lam * (rx, ry, 1) meets the plane n . X = n . t; plane coordinates R^T (X - t)
    normal = R[:, 2]
    denom = normal[0] * rx + normal[1] * ry + np.float32(normal[2])
    safe = np.where(np.abs(denom) > 1e-9, denom, np.float32(1.0))
    lam = np.where(np.abs(denom) > 1e-9, np.float32(normal @ t) / safe, np.float32(-1.0))
    front = lam > 0
    Rt_t = R.T @ t
    px = lam * (R[0, 0] * rx + R[1, 0] * ry + np.float32(R[2, 0])) - np.float32(Rt_t[0])
    py = lam * (R[0, 1] * rx + R[1, 1] * ry + np.float32(R[2, 1])) - np.float32(Rt_t[1])
    inv = cv2.invertAffineTransform(np.asarray(texel_to_plane, dtype=np.float64))
    map_u = (inv[0, 0] * px + inv[0, 1] * py + inv[0, 2]).astype(np.float32)
    map_v = (inv[1, 0] * px + inv[1, 1] * py + inv[1, 2]).astype(np.float32)
    map_u[~front] = -1e6
    map_v[~front] = -1e6
    fine = cv2.remap(
        texture.astype(np.float32),
        map_u,
        map_v,
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=float(background),
    )
    img = cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA) if supersample > 1 else fine
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(blur_sigma))
    if noise_sigma > 0:
        img = img + np.random.default_rng(rng).normal(0.0, float(noise_sigma), img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _compose(camera: CameraModel, plane_to_world: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    R_pw, t_pw = (np.asarray(a, dtype=np.float64) for a in plane_to_world)
    return camera.R @ R_pw, camera.R @ t_pw.reshape(3) + camera.tvec


def render_board(
    board: Board,
    camera: CameraModel,
    board_to_world: tuple[np.ndarray, np.ndarray],
    *,
    texel: float | None = None,
    **kwargs: Any,
) -> np.ndarray:
    """Render ``board`` at pose ``board_to_world`` ``(R, t)`` (``X_world = R X_board + t``).

    For intrinsic calibration views give a camera without extrinsics: the world frame is then
    the camera frame. Keyword arguments go to :func:`render_plane`.
    """
    texture, affine = _board_texture_cached(board, texel)
    return render_plane(
        camera.K, camera.dist, camera.image_size, texture, affine, _compose(camera, board_to_world), **kwargs
    )


@functools.lru_cache(maxsize=8)
def _board_texture_cached(board: Board, texel: float | None) -> tuple[np.ndarray, np.ndarray]:
    return board_texture(board, texel)


def render_floor(survey: FloorSurvey, camera: CameraModel, *, texel: float = 0.0005, **kwargs: Any) -> np.ndarray:
    """Render the floor (Z = 0) with the surveyed markers through ``camera`` (with its pose)."""
    texture, affine = floor_texture(survey, texel=texel)
    kwargs.setdefault("background", 150.0)
    return render_plane(
        camera.K, camera.dist, camera.image_size, texture, affine, (camera.R, camera.tvec), **kwargs
    )


def true_pixels(camera: CameraModel, points_world: np.ndarray) -> np.ndarray:
    """The exact image ``(N, 2)`` of world points ``(N, 3)`` (``cv2.projectPoints``)."""
    img, _ = cv2.projectPoints(
        np.asarray(points_world, np.float64).reshape(-1, 1, 3), camera.rvec, camera.tvec, camera.K, camera.dist
    )
    return img.reshape(-1, 2)


# ------------------------------------------------------------------------ view poses
def random_board_poses(
    board: Board,
    camera: CameraModel,
    n: int,
    *,
    rng: np.random.Generator | int | None = None,
    max_tilt_deg: float = 40.0,
    fill: tuple[float, float] = (0.25, 0.6),
    margin_px: float = 20.0,
    partial: bool = False,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Board-to-camera poses ``(R, t)`` for ``n`` calibration views spread over the image.

    Each view puts the whole printed board inside the image (``margin_px`` from the edges),
    tilted up to ``max_tilt_deg`` about a random axis, covering a fraction ``fill`` (range) of the
    image width; the view centres follow a shuffled grid so the set covers the whole image.
    With ``partial`` (ChArUco boards, whose corners are identified one by one) a view only needs
    half of the board's points inside the image, so views reach into the image corners.
    """
    gen = np.random.default_rng(rng)
    K = camera.K
    w, h = camera.image_size
    fx = float(K[0, 0])
    intrinsic = camera.with_pose(np.zeros(3), np.zeros(3))
    x0, y0, x1, y1 = board.extent
    size = max(x1 - x0, y1 - y0)
    centre_b = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    outline = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float64)
    cells = int(np.ceil(np.sqrt(n)))
    slots = [((i + 0.5) / cells, (j + 0.5) / cells) for i in range(cells) for j in range(cells)]
    gen.shuffle(slots)
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > 200 * n:
            raise CalibrationError("synthetic: could not place the board in view; smaller board?")
        frac = gen.uniform(*fill)
        depth = fx * size / (frac * w)
        su, sv = slots[len(poses) % len(slots)]
        u = margin_px + (w - 2 * margin_px) * (su + gen.uniform(-0.5, 0.5) / cells)
        v = margin_px + (h - 2 * margin_px) * (sv + gen.uniform(-0.5, 0.5) / cells)
        if partial:
            u = w * (su + gen.uniform(-0.5, 0.5) / cells)
            v = h * (sv + gen.uniform(-0.5, 0.5) / cells)
        ray = np.array([(u - K[0, 2]) / fx, (v - K[1, 2]) / K[1, 1], 1.0])
        axis = gen.normal(size=3)
        axis[2] = 0.0
        axis /= np.linalg.norm(axis)
        tilt = np.radians(gen.uniform(0.3, 1.0) * max_tilt_deg)
        spin = gen.uniform(-np.pi, np.pi)
        R_spin, _ = cv2.Rodrigues(np.array([0.0, 0.0, spin]))
        R_tilt, _ = cv2.Rodrigues(axis * tilt)
        R = R_tilt @ R_spin
        t = ray * depth - R @ centre_b
        points = outline if not partial else board.object_points
        cam_pts = points @ R.T + t
        if np.any(cam_pts[:, 2] <= 0):
            continue
        img = true_pixels(intrinsic, cam_pts)
        inside = (
            (img[:, 0] > margin_px)
            & (img[:, 0] < w - 1 - margin_px)
            & (img[:, 1] > margin_px)
            & (img[:, 1] < h - 1 - margin_px)
        )
        if (inside.mean() >= 0.5 and intrinsic.is_visible(cam_pts).all()) if partial else inside.all():
            poses.append((R, t))
    return poses


def marker_grid(
    x_range: tuple[float, float],
    y_range: tuple[float, float],
    step: float,
    size: float,
    *,
    dictionary: str = "DICT_4X4_50",
    first_id: int = 0,
) -> FloorSurvey:
    """A survey of markers of side ``size`` on a grid ``step`` apart over a floor area (metres)."""
    xs = np.arange(x_range[0], x_range[1] + 1e-9, step)
    ys = np.arange(y_range[0], y_range[1] + 1e-9, step)
    markers = [
        FloorMarker(first_id + k, float(x), float(y), float(size))
        for k, (y, x) in enumerate((y, x) for y in ys for x in xs)
    ]
    return FloorSurvey(dictionary, tuple(markers))
