"""Anti-aliased drawing of discs and upright cylinders through a calibrated camera.

Discs (the marker discs, occluders, sheets) are drawn exactly, backwards, pixel by pixel: every
pixel centre is undistorted (the camera model's exact inverse of OpenCV's distortion), turned into
a ray from the optical centre and cut with the floor ``Z = 0`` once per camera
(:func:`camera_rays`, cached). Cutting the same ray with a plane ``Z = z`` is then a scaling
towards the camera centre, so any height costs a multiply. Each disc is drawn only over the pixels
of its bounding box, all discs of a layer at once (one flat numpy pass, no loop per robot).

Their anti-aliasing is analytic: for each pixel near the edge, the signed distance ``s`` (pixels)
from its centre to the disc's edge and the edge's direction in the image give the exact fraction
of the pixel's square on the inner side of a straight edge (:func:`halfplane_coverage`). A disc
5 px in radius bends away from its tangent by 1/40 px across a pixel, so this is a box-filtered
render to about 1 % per edge pixel, with no bias to any side of the disc (the tests compare it with
brute-force supersampling). Projection and distortion enter through the per-pixel mapping itself,
so a disc's image is exactly the projected, distorted disc.

Cylinders (robot bodies, cups) are not measured, only seen: they are drawn as OpenCV polygons
through exactly projected rim vertices (:func:`draw_cylinders`).

Frames and units: world frame in metres (floor ``Z = 0``, ``Z`` up); pixels in OpenCV's convention
(``u`` right, ``v`` down, the centre of the top-left pixel at ``(0, 0)``); colours BGR 0..255.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from calibration.camera import CameraModel
from vision.errors import VisionError

#: Where a pixel's ray misses the floor (or cannot be undistorted) its floor point is put this far
#: away (metres), so it lies inside nothing.
_FAR_M = 1.0e6

#: Points sampled around a circle to bound its image.
_BOUND_SAMPLES = 24


def unit_ring(samples: int) -> np.ndarray:
    """``(samples, 2)`` points of the unit circle from angle 0, evenly spaced (read-only, cached)."""
    return _unit_ring(int(samples))


@lru_cache(maxsize=8)
def _unit_ring(samples: int) -> np.ndarray:
    ang = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    ring.setflags(write=False)
    return ring


@dataclass(frozen=True, eq=False)
class CameraRays:
    """Every pixel's ray of one camera, as its floor intersection and that point's derivative.

    Attributes
    ----------
    centre:
        ``(3,)`` optical centre, world frame, metres.
    floor:
        ``(H, W, 2)`` float64: where each pixel centre's ray meets ``Z = 0``, world ``(X, Y)``,
        metres (:data:`_FAR_M` where it does not).
    jac:
        ``(H, W, 2, 2)`` float32: ``d floor / d (u, v)``, metres per pixel (``jac[..., i, j]`` is
        the derivative of world axis ``i`` along pixel axis ``j``).
    """

    centre: np.ndarray
    floor: np.ndarray
    jac: np.ndarray

    def plane_scale(self, z: np.ndarray | float) -> np.ndarray | float:
        """Factor ``k`` with ``P_z = C + k (P_0 - C)`` for the plane ``Z = z`` (metres)."""
        return 1.0 - np.asarray(z, dtype=np.float64) / self.centre[2]


def _camera_key(camera: CameraModel) -> tuple[bytes, bytes, tuple[int, int], bytes, bytes]:
    return (
        camera.K.tobytes(),
        camera.dist.tobytes(),
        camera.image_size,
        camera.rvec.tobytes(),
        camera.tvec.tobytes(),
    )


@lru_cache(maxsize=4)
def _rays_for_key(key: tuple[bytes, bytes, tuple[int, int], bytes, bytes]) -> CameraRays:
    K = np.frombuffer(key[0]).reshape(3, 3)
    dist = np.frombuffer(key[1])
    rvec = np.frombuffer(key[3])
    tvec = np.frombuffer(key[4])
    cam = CameraModel(K=K, dist=dist, image_size=key[2], rvec=rvec, tvec=tvec)
    width, height = key[2]
    centre = cam.center
    if not centre[2] > 0:
        raise VisionError(f"camera {cam.name!r}: optical centre at Z = {centre[2]:.3f} m, must be above the floor")
    vv, uu = np.mgrid[0:height, 0:width]
    pix = np.column_stack([uu.ravel(), vv.ravel()]).astype(np.float64)
    floor = cam.image_to_plane(pix, 0.0)[:, :2].reshape(height, width, 2)
    floor = np.where(np.isfinite(floor), floor, _FAR_M)
    jac = np.empty((height, width, 2, 2), dtype=np.float32)
    for i in range(2):
        d_v, d_u = np.gradient(floor[..., i], edge_order=2)
        jac[..., i, 0] = d_u
        jac[..., i, 1] = d_v
    far = np.abs(floor).max(axis=2) >= _FAR_M
    jac[far] = 0.0
    for a in (centre, floor, jac):
        a.setflags(write=False)
    return CameraRays(centre=centre, floor=floor, jac=jac)


def camera_rays(camera: CameraModel) -> CameraRays:
    """The per-pixel rays of ``camera`` (computed once per distinct calibration, then cached)."""
    return _rays_for_key(_camera_key(camera))


def halfplane_coverage(s: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Fraction of a unit pixel square on the inner side of a straight edge.

    Parameters
    ----------
    s:
        Signed distance from the pixel centre to the edge, pixels, positive inside.
    gx, gy:
        Unit vector along which ``s`` grows (the inward normal of the edge) in pixel axes.

    Returns
    -------
    Coverage in ``[0, 1]``: exact for a straight edge (the projection of the uniform square on the
    normal has a trapezoidal density).
    """
    a = np.maximum(np.abs(gx), np.abs(gy))
    b = np.minimum(np.abs(gx), np.abs(gy))
    b = np.where(b < 1e-9, 0.0, b)  # an axis-aligned edge (and no underflow in a * b)
    x = np.abs(s)
    lo = (a - b) / 2
    hi = (a + b) / 2
    corner = np.square(np.maximum(hi - x, 0.0)) / (2 * np.maximum(a * b, 1e-12))
    small = np.where(x >= hi, 0.0, np.where(x > lo, corner, 0.5 - x / a))
    return np.where(s >= 0, 1.0 - small, small)


@dataclass(frozen=True)
class Discs:
    """Flat horizontal discs (marker discs, occluders, sheets).

    Attributes
    ----------
    xy:
        ``(M, 2)`` centres, world frame, metres.
    radius:
        ``(M,)`` radii, metres.
    z:
        ``(M,)`` heights of their planes above the floor, metres.
    bgr:
        ``(M, 3)`` colours, 0..255.
    """

    xy: np.ndarray
    radius: np.ndarray
    z: np.ndarray
    bgr: np.ndarray


@dataclass(frozen=True)
class Cylinders:
    """Solid upright cylinders standing on ``Z = z0`` (robot bodies, cups).

    Attributes
    ----------
    xy:
        ``(M, 2)`` axis positions, world frame, metres.
    radius:
        ``(M,)`` radii, metres.
    z0, z1:
        ``(M,)`` bottom and top heights, metres (``z1 > z0``).
    top_bgr, side_bgr:
        ``(M, 3)`` colours of the top face and of the side, 0..255.
    """

    xy: np.ndarray
    radius: np.ndarray
    z0: np.ndarray
    z1: np.ndarray
    top_bgr: np.ndarray
    side_bgr: np.ndarray


def _bounds(camera: CameraModel, xy: np.ndarray, radius: np.ndarray, heights: list[np.ndarray]) -> np.ndarray:
    """``(M, 4)`` int pixel boxes ``[u0, v0, u1, v1)`` holding circles of ``xy, radius`` at ``heights``."""
    m = xy.shape[0]
    ring = unit_ring(_BOUND_SAMPLES)
    pts = []
    for z in heights:
        p = np.empty((m, _BOUND_SAMPLES, 3))
        p[..., :2] = xy[:, None, :] + radius[:, None, None] * ring[None]
        p[..., 2] = z[:, None]
        pts.append(p)
    uv = camera.world_to_image(np.concatenate(pts, axis=1).reshape(-1, 3)).reshape(m, -1, 2)
    width, height = camera.image_size
    boxes = np.zeros((m, 4), dtype=np.int64)
    ok = np.all(np.isfinite(uv), axis=(1, 2))
    if np.any(ok):
        lo = np.floor(uv[ok].min(axis=1)) - 2
        hi = np.ceil(uv[ok].max(axis=1)) + 3
        boxes[ok, 0] = np.clip(lo[:, 0], 0, width)
        boxes[ok, 1] = np.clip(lo[:, 1], 0, height)
        boxes[ok, 2] = np.clip(hi[:, 0], 0, width)
        boxes[ok, 3] = np.clip(hi[:, 1], 0, height)
    boxes[:, 2] = np.maximum(boxes[:, 2], boxes[:, 0])
    boxes[:, 3] = np.maximum(boxes[:, 3], boxes[:, 1])
    return boxes


def _box_pixels(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All pixels of all boxes at once: ``(owner, u, v)``, each ``(P,)`` int64."""
    w = boxes[:, 2] - boxes[:, 0]
    h = np.where(w > 0, boxes[:, 3] - boxes[:, 1], 0)  # a box without columns has no pixels
    # Rows first (each box's rows top to bottom), then each row's pixels left to right: the
    # row-major order of every box, with repeats instead of a division per pixel.
    row_owner = np.repeat(np.arange(boxes.shape[0]), h)
    row_first = np.cumsum(h) - h
    row_v = boxes[row_owner, 1] + np.arange(row_owner.size) - np.repeat(row_first, h)
    row_w = w[row_owner]
    owner = np.repeat(row_owner, row_w)
    v = np.repeat(row_v, row_w)
    pixel_first = np.cumsum(row_w) - row_w
    u = boxes[owner, 0] + np.arange(owner.size) - np.repeat(pixel_first, row_w)
    return owner, u, v


def _disc_signed_px(
    p_plane: np.ndarray, jac_plane: np.ndarray, centre: np.ndarray, radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed pixel distance to a disc's edge and the edge's unit inward normal in pixel axes."""
    diff = p_plane - centre
    d = np.hypot(diff[:, 0], diff[:, 1])
    safe = d > 1e-12
    dn = np.where(safe, d, 1.0)
    n = np.where(safe[:, None], diff / dn[:, None], np.array([1.0, 0.0]))
    # d(distance)/d(pixel) = n^T J; the inward normal is its opposite.
    g = n[:, 0, None] * jac_plane[:, 0, :] + n[:, 1, None] * jac_plane[:, 1, :]
    gn = np.hypot(g[:, 0], g[:, 1])
    gn = np.where(gn > 1e-15, gn, 1e-15)
    s = (radius - d) / gn
    return s, -g[:, 0] / gn, -g[:, 1] / gn


def _half_diagonal(rays: CameraRays, boxes: np.ndarray) -> np.ndarray:
    """``(M,)`` bound (metres on the floor) on how far a point moves within one pixel of each box.

    Half the sum of the two pixel-axis derivatives, taken at the box centre with a 25 % margin
    for the variation of the scale across a box.
    """
    uc = np.clip((boxes[:, 0] + boxes[:, 2]) // 2, 0, rays.floor.shape[1] - 1)
    vc = np.clip((boxes[:, 1] + boxes[:, 3]) // 2, 0, rays.floor.shape[0] - 1)
    j = rays.jac[vc, uc].astype(np.float64)
    return 0.625 * (np.hypot(j[:, 0, 0], j[:, 1, 0]) + np.hypot(j[:, 0, 1], j[:, 1, 1]))


def disc_coverage(
    rays: CameraRays,
    u: np.ndarray,
    v: np.ndarray,
    xy: np.ndarray,
    radius: np.ndarray,
    z: np.ndarray,
    half_diag: np.ndarray | None = None,
) -> np.ndarray:
    """Coverage in ``[0, 1]`` of pixels ``(u, v)`` by discs (one disc per pixel, arrays ``(P, ...)``).

    ``half_diag`` (metres on the floor, per pixel) bounds how far a point moves within the pixel:
    pixels farther than that from the edge are wholly in or out and skip the edge computation.
    """
    k = rays.plane_scale(z)
    c = rays.centre[:2]
    width = rays.floor.shape[1]
    pixel = v * width + u  # flat pixel index: np.take is several times faster than [v, u]
    p = c + k[:, None] * (np.take(rays.floor.reshape(-1, 2), pixel, axis=0) - c)
    d = np.hypot(p[:, 0] - xy[:, 0], p[:, 1] - xy[:, 1])
    if half_diag is None:
        band = np.ones(d.shape, dtype=bool)
    else:
        hd = half_diag * k
        band = np.abs(d - radius) <= hd
    cov = (d < radius).astype(np.float64)
    if np.any(band):
        jac = np.take(rays.jac.reshape(-1, 2, 2), pixel[band], axis=0) * k[band, None, None]
        s, gx, gy = _disc_signed_px(p[band], jac, xy[band], radius[band])
        cov[band] = halfplane_coverage(s, gx, gy)
    return cov


def _composite(flat: np.ndarray, idx: np.ndarray, alpha: np.ndarray, colour: np.ndarray) -> None:
    """``flat[idx] = flat[idx] * (1 - alpha) + colour`` where ``alpha > 0`` (colour premultiplied).

    ``flat`` is ``(H * W, 3)`` uint8 or float32; uint8 results are rounded.
    """
    keep = alpha > 0
    idx, alpha, colour = idx[keep], alpha[keep], colour[keep]
    out = flat[idx] * (1.0 - alpha[:, None]) + colour
    if flat.dtype == np.uint8:
        out = np.rint(np.clip(out, 0.0, 255.0))
    flat[idx] = out


def draw_discs(image: np.ndarray, camera: CameraModel, discs: Discs) -> None:
    """Draw ``discs`` into ``image`` (``(H, W, 3)`` uint8 or float32 BGR, in place), anti-aliased exactly."""
    if discs.xy.shape[0] == 0:
        return
    rays = camera_rays(camera)
    boxes = _bounds(camera, discs.xy, discs.radius, [discs.z])
    owner, u, v = _box_pixels(boxes)
    if owner.size == 0:
        return
    hd = _half_diagonal(rays, boxes)[owner]
    cov = disc_coverage(rays, u, v, discs.xy[owner], discs.radius[owner], discs.z[owner], hd)
    flat = image.reshape(-1, 3)
    _composite(flat, v * image.shape[1] + u, cov, cov[:, None] * discs.bgr[owner])


#: Vertices of the polygons that stand for a cylinder's rim in :func:`draw_cylinders`.
_RIM_VERTICES = 48

#: Fractional bits of OpenCV's polygon vertices (1/16 px).
_SHIFT = 4


def _polygons(uv: np.ndarray) -> list[np.ndarray]:
    """``(M, K, 2)`` pixel vertices to the fixed-point ``int32`` polygons OpenCV draws."""
    return list(np.rint(uv * (1 << _SHIFT)).astype(np.int32))


def draw_cylinders(image: np.ndarray, camera: CameraModel, cyl: Cylinders) -> None:
    """Draw solid upright cylinders into ``image`` (``(H, W, 3)`` uint8 BGR, in place).

    Their images are polygons through the rims' exactly projected vertices: the side silhouette
    (bottom rim, top rim and the band joining them along the direction from the bottom centre's
    image to the top centre's) in the side colour, then the top face in the top colour, both with
    OpenCV's anti-aliasing (1/16 px vertices). Cylinders are bodies and props, not measured
    markers: this is exact at the vertices, to a fraction of a pixel in between.
    """
    if image.dtype != np.uint8:
        raise VisionError("draw_cylinders: image must be uint8 (OpenCV anti-aliases only 8-bit images)")
    m = cyl.xy.shape[0]
    if m == 0:
        return
    ring = unit_ring(_RIM_VERTICES)
    pts = np.empty((2, m, _RIM_VERTICES + 1, 3))
    for i, z in enumerate((cyl.z0, cyl.z1)):
        pts[i, :, :-1, :2] = cyl.xy[:, None, :] + cyl.radius[:, None, None] * ring[None]
        pts[i, :, -1, :2] = cyl.xy
        pts[i, :, :, 2] = z[:, None]
    uv = camera.world_to_image(pts.reshape(-1, 3)).reshape(2, m, _RIM_VERTICES + 1, 2)
    ok = np.all(np.isfinite(uv), axis=(0, 2, 3))
    if not np.any(ok):
        return
    uv = uv[:, ok]
    rims, centres = uv[:, :, :-1], uv[:, :, -1]
    radius_px = np.sqrt(np.mean(np.sum((rims - centres[:, :, None]) ** 2, axis=3), axis=2))
    axis = centres[1] - centres[0]
    length = np.hypot(axis[:, 0], axis[:, 1])
    perp = np.column_stack([-axis[:, 1], axis[:, 0]]) / np.maximum(length, 1e-9)[:, None]
    normal = np.where(length[:, None] > 1e-9, perp, [0.0, 1.0])
    band = np.stack(
        [
            centres[0] + radius_px[0, :, None] * normal,
            centres[1] + radius_px[1, :, None] * normal,
            centres[1] - radius_px[1, :, None] * normal,
            centres[0] - radius_px[0, :, None] * normal,
        ],
        axis=1,
    )
    # OpenCV fills a list of polygons in one call: group them by colour (usually one group).
    for colours, shapes in ((cyl.side_bgr[ok], (rims[0], band)), (cyl.top_bgr[ok], (rims[1],))):
        if np.all(colours == colours[0]):  # one colour (robot bodies): no grouping to do
            groups: list[tuple[list[float], np.ndarray | slice]] = [(colours[0].tolist(), slice(None))]
        else:
            palette, which = np.unique(colours, axis=0, return_inverse=True)
            groups = [(colour, np.flatnonzero(which.ravel() == g)) for g, colour in enumerate(palette.tolist())]
        for colour, members in groups:
            polys = [p for shape in shapes for p in _polygons(shape[members])]
            cv2.fillPoly(image, polys, colour, lineType=cv2.LINE_AA, shift=_SHIFT)
