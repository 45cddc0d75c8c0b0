"""The synthetic camera: what a calibrated camera would see of a scene, and the truth of it.

A frame is drawn back to front (painter's order, every layer at once for all objects): the
floor (a cached, per-camera image of the table's texture), the scene's obstacles (flat dark discs
of their clearance radius on the floor: the region the robots keep out of, not a model of the
object), low distractors (sheets lying on the table), the robots' bodies (solid upright
cylinders ``robot_diameter_m`` wide and ``robot_height_m`` tall: top face and side silhouette),
the marker discs on their plane ``Z = height_m``, tall distractors (a cup), then occluders. Every object is mapped through the
camera's projection and OpenCV distortion exactly, with analytic anti-aliasing
(:mod:`vision.raster`), so the image of a marker disc is the projected, distorted disc. The
exact render is then degraded (:mod:`vision.degrade`).

Truth. Each frame comes with a :class:`~vision.truth.FrameTruth`: for every robot its true pose,
the pixels of its two disc centres (the disc centres on the marker plane projected through the
camera, distortion included) and whether both discs are wholly visible. The area centroid of a
disc's image is not exactly its projected centre: perspective and distortion stretch the far side
of the disc. For the default rig (cameras looking straight down, so the marker plane is parallel to the image
plane and perspective alone maps discs to circles) only the lens distortion shifts it: measured
against 32x32 ray sampling per pixel, 0 at the image centre, 0.005 px half-way out and up to
0.012 px at the image corners for the 30 mm body disc (0.005 px for the 14 mm heading disc),
towards the image centre. A tilted camera adds perspective's share (measured without distortion,
30 mm disc, worst over the image): 0.025 px at 15 degrees of tilt, 0.042 px at 30 degrees. Both
are below a detector's centroid noise, so the truth reports the projected centre (the robot's true
point), not the area centroid.

The arena bounds of a scene are not drawn: the table is the renderer's own (``table``), since its
floor image is cached per camera.

Frames and units: world frame in metres (floor ``Z = 0``, ``Z`` up, the table's centre at the
origin, its long side along ``X``; ``docs/frames-and-units.md``); headings in radians
counter-clockwise from ``+X``; pixels in OpenCV's convention (``u`` right, ``v`` down, the centre
of the top-left pixel at ``(0, 0)``; ``docs/calibration-files.md``); colours BGR 0..255; times in
seconds. The markers drawn are those of ``docs/markers.md``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.camera import CameraModel
from vision.degrade import Degradations, degrade, illumination_gain
from vision.errors import VisionError
from vision.markers import MarkerConfig
from vision.raster import Cylinders, Discs, camera_rays, draw_cylinders, draw_discs, unit_ring
from vision.scene import Distractor, Occluder, Scene
from vision.truth import FrameTruth

#: Colours of the robot (BGR): a white card on top, black plastic on the side.
ROBOT_TOP_BGR: tuple[int, int, int] = (212, 214, 210)
ROBOT_SIDE_BGR: tuple[int, int, int] = (42, 44, 46)

#: A dark-grey plastic top (HSV value about 0.25), for robots whose discs lie on no light card.
DARK_TOP_BGR: tuple[int, int, int] = (60, 62, 65)

#: The table's surface and the lab floor around it (BGR), both low in saturation.
TABLE_BGR: tuple[int, int, int] = (150, 158, 164)
FLOOR_BGR: tuple[int, int, int] = (72, 74, 78)

#: Colour of an obstacle's clearance disc (BGR): dark and unsaturated, never a marker colour.
OBSTACLE_BGR: tuple[int, int, int] = (34, 34, 38)

#: Texel size of the floor texture, metres.
#: Longest table side the renderer draws, metres (its floor texture then takes some 400 MB to draw).
MAX_TABLE_M = 10.0
_TEXEL_M = 0.002

#: Points sampled on each disc's rim for the visibility test.
_RIM_SAMPLES = 16

#: Cameras whose floor image and illumination gain a renderer keeps (oldest dropped first).
_CACHED_CAMERAS = 8

#: Standard normals kept for the sensor noise (a few frames' worth).
_NOISE_BANK_FRAMES = 3


@dataclass(frozen=True)
class RenderedFrame:
    """One rendered image and what it shows.

    Attributes
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR.
    truth:
        The truth of every robot in this camera.
    """

    image: np.ndarray
    truth: FrameTruth


def _far_side_shade(bgr: tuple[int, int, int], factor: float = 0.65) -> np.ndarray:
    return np.asarray(bgr, dtype=np.float64) * factor


class Renderer:
    """Renders cameras' views of scenes with the markers of a fleet.

    Parameters
    ----------
    markers:
        The marker configuration: colours (their paint), disc sizes and heights, the robot's size.
    floor_texture:
        ``"speckle"`` (the default: a table with faint low-frequency mottling and grain, drawn from
        ``rng``) or ``"plain"`` (uniform colours, for exact tests).
    table:
        ``(length along X, width along Y)`` of the table, metres, centred on the origin; outside
        it lies the darker lab floor.
    robot_top_bgr, robot_side_bgr:
        Colours of the robot's top face and side.
    rng:
        Seed or generator for the floor texture and the sensor noise
        (``np.random.default_rng(rng)``).

    Notes
    -----
    Per camera the renderer caches the floor image and the illumination gain of the last
    degradations. Sensor noise is cut from a bank of standard normals drawn once (a few frames'
    worth) at a random offset per frame: each frame's noise is i.i.d. Gaussian, at a fraction of
    the cost of drawing 2.4 million normals per frame.
    """

    def __init__(
        self,
        markers: MarkerConfig,
        *,
        floor_texture: str = "speckle",
        table: tuple[float, float] = (1.6, 1.0),
        robot_top_bgr: tuple[int, int, int] = ROBOT_TOP_BGR,
        robot_side_bgr: tuple[int, int, int] = ROBOT_SIDE_BGR,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        if floor_texture not in ("speckle", "plain"):
            raise VisionError(f"renderer: floor_texture must be 'speckle' or 'plain', got {floor_texture!r}")
        self.markers = markers
        self.floor_texture = floor_texture
        self.table = (float(table[0]), float(table[1]))
        if not all(math.isfinite(v) and 0 < v <= MAX_TABLE_M for v in self.table):
            raise VisionError(
                f"renderer: table must be two lengths in (0, {MAX_TABLE_M:g}] metres (the floor texture "
                f"holds a texel per {_TEXEL_M * 1000:g} mm), got {table[0]} x {table[1]}"
            )
        self.robot_top_bgr = np.asarray(robot_top_bgr, dtype=np.float64)
        self.robot_side_bgr = np.asarray(robot_side_bgr, dtype=np.float64)
        self._rng = np.random.default_rng(rng)
        self._texture, self._texture_origin = self._make_texture()
        self._floors: dict[tuple[object, ...], np.ndarray] = {}
        self._gains: dict[tuple[object, ...], tuple[Degradations, np.ndarray]] = {}
        self._noise_bank: np.ndarray | None = None
        order = np.argsort(markers.ids)
        self._ids = markers.ids[order]
        self._body_paint = markers.paint_array(self._ids, "body")
        self._heading_paint = markers.paint_array(self._ids, "heading")

    # ------------------------------------------------------------------ the floor

    def _make_texture(self) -> tuple[np.ndarray, tuple[float, float]]:
        """World-aligned floor texture (uint8 BGR, ``_TEXEL_M`` texels) and its origin (metres)."""
        half_x = self.table[0] / 2 + 0.5  # beyond this, plain lab floor (remap's border value)
        half_y = self.table[1] / 2 + 0.5
        nx, ny = int(np.ceil(2 * half_x / _TEXEL_M)), int(np.ceil(2 * half_y / _TEXEL_M))
        xs = -half_x + (np.arange(nx) + 0.5) * _TEXEL_M
        ys = -half_y + (np.arange(ny) + 0.5) * _TEXEL_M
        on_table = (np.abs(ys)[:, None] <= self.table[1] / 2) & (np.abs(xs)[None, :] <= self.table[0] / 2)
        tex = np.where(on_table[..., None], np.asarray(TABLE_BGR, np.float32), np.asarray(FLOOR_BGR, np.float32))
        if self.floor_texture == "speckle":
            mottle = self._rng.standard_normal((ny // 16 + 2, nx // 16 + 2)).astype(np.float32)
            mottle = cv2.resize(mottle, (nx, ny), interpolation=cv2.INTER_CUBIC)
            mottle = cv2.GaussianBlur(mottle, (0, 0), 12)
            mottle *= 5.0 / max(float(mottle.std()), 1e-6)
            grain = cv2.GaussianBlur(self._rng.standard_normal((ny, nx)).astype(np.float32), (0, 0), 1.0)
            grain *= 2.0 / max(float(grain.std()), 1e-6)
            tex = tex + (mottle + grain)[..., None]
        return np.rint(np.clip(tex, 0, 255)).astype(np.uint8), (-half_x, -half_y)

    def floor_image(self, camera: CameraModel) -> np.ndarray:
        """``(H, W, 3)`` uint8 BGR image of the empty floor seen by ``camera`` (cached, read-only)."""
        key = _key(camera)
        floor = self._floors.get(key)
        if floor is None:
            rays = camera_rays(camera)
            map_x = ((rays.floor[..., 0] - self._texture_origin[0]) / _TEXEL_M - 0.5).astype(np.float32)
            map_y = ((rays.floor[..., 1] - self._texture_origin[1]) / _TEXEL_M - 0.5).astype(np.float32)
            floor = cv2.remap(self._texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=tuple(float(c) for c in FLOOR_BGR))
            floor.setflags(write=False)
            if len(self._floors) >= _CACHED_CAMERAS:
                self._floors.pop(next(iter(self._floors)))
            self._floors[key] = floor
        return floor

    # ------------------------------------------------------------------ scene layers

    def _layers(self, camera: CameraModel, scene: Scene) -> Iterator[Discs | Cylinders]:
        m = self.markers
        n = scene.n_robots
        low = [d for d in scene.distractors if d.height_m <= m.robot_height_m]
        tall = [d for d in scene.distractors if d.height_m > m.robot_height_m]
        if scene.obstacles.shape[0]:
            k = scene.obstacles.shape[0]
            yield Discs(
                xy=scene.obstacles[:, :2],
                radius=scene.obstacles[:, 2],
                z=np.zeros(k),
                bgr=np.broadcast_to(np.asarray(OBSTACLE_BGR, dtype=np.float64), (k, 3)),
            )
        yield from _distractor_layers(low)
        if n:
            yield Cylinders(
                xy=scene.xy,
                radius=np.full(n, m.robot_diameter_m / 2),
                z0=np.zeros(n),
                z1=np.full(n, m.robot_height_m),
                top_bgr=np.broadcast_to(self.robot_top_bgr, (n, 3)),
                side_bgr=np.broadcast_to(self.robot_side_bgr, (n, 3)),
            )
            body, heading = marker_centres(m, scene)
            row = np.clip(np.searchsorted(self._ids, scene.ids), 0, self._ids.size - 1)
            unknown = self._ids[row] != scene.ids
            if np.any(unknown):
                bad = int(scene.ids[np.argmax(unknown)])
                raise VisionError(f"renderer: robot id {bad} is not in the marker configuration ({m.source})")
            body_paint, heading_paint = self._body_paint[row], self._heading_paint[row]
            yield Discs(
                xy=np.concatenate([body, heading]),
                radius=np.concatenate([np.full(n, m.body_diameter_m / 2), np.full(n, m.heading_diameter_m / 2)]),
                z=np.full(2 * n, m.height_m),
                bgr=np.concatenate([body_paint, heading_paint]),
            )
        yield from _distractor_layers(tall)
        occ = sorted((o for o in scene.occluders if o.seen_by(camera.name)), key=lambda o: o.height_m)
        if occ:
            yield Discs(
                xy=np.array([o.xy for o in occ], dtype=np.float64),
                radius=np.array([o.radius_m for o in occ]),
                z=np.array([o.height_m for o in occ]),
                bgr=np.array([o.colour_bgr for o in occ], dtype=np.float64),
            )

    def render_exact(self, camera: CameraModel, scene: Scene) -> np.ndarray:
        """``(H, W, 3)`` uint8 BGR exact render (anti-aliased, no degradation)."""
        img = self.floor_image(camera).copy()
        for layer in self._layers(camera, scene):
            if isinstance(layer, Cylinders):
                draw_cylinders(img, camera, layer)
            else:
                draw_discs(img, camera, layer)
        return img

    # ------------------------------------------------------------------ truth

    def truth(self, camera: CameraModel, scene: Scene) -> FrameTruth:
        """What ``camera`` truly sees of ``scene``'s robots (see :class:`~vision.truth.FrameTruth`)."""
        m = self.markers
        n = scene.n_robots
        body, heading = marker_centres(m, scene)
        h = m.height_m
        centres = np.concatenate([body, heading])
        px = camera.world_to_image(np.column_stack([centres, np.full(2 * n, h)])) if n else np.empty((0, 2))
        # Rim and centre points of every disc: visible when all are inside the image and unhidden.
        ring = np.concatenate([np.zeros((1, 2)), unit_ring(_RIM_SAMPLES)])
        radii = np.concatenate([np.full(n, m.body_diameter_m / 2), np.full(n, m.heading_diameter_m / 2)])
        pts2 = centres[:, None, :] + radii[:, None, None] * ring[None]
        pts = np.concatenate([pts2, np.full(pts2.shape[:2] + (1,), h)], axis=2).reshape(-1, 3)
        ok = camera.is_visible(pts, margin=0.5) if n else np.zeros(0, dtype=bool)
        ok &= ~_hidden(camera, pts, scene, m.height_m)
        per_disc = ok.reshape(2 * n, ring.shape[0]).all(axis=1)
        visible = per_disc[:n] & per_disc[n:]
        return FrameTruth(
            camera=camera.name,
            t=scene.t,
            ids=scene.ids,
            xy=scene.xy,
            theta=scene.theta,
            body_px=px[:n],
            heading_px=px[n:],
            visible=visible,
        )

    # ------------------------------------------------------------------ frames

    def _gain(self, camera: CameraModel, deg: Degradations) -> np.ndarray | None:
        plain = Degradations(white_balance=deg.white_balance, exposure=deg.exposure, gradient=deg.gradient,
                             gradient_angle_rad=deg.gradient_angle_rad, vignetting=deg.vignetting)
        if plain.is_none:
            return None
        key = _key(camera)
        cached = self._gains.get(key)
        if cached is not None and cached[0] == plain:
            return cached[1]
        gain = illumination_gain(camera_rays(camera).floor, camera.image_size, plain, self.table)
        if key not in self._gains and len(self._gains) >= _CACHED_CAMERAS:
            self._gains.pop(next(iter(self._gains)))
        self._gains[key] = (plain, gain)
        return gain

    def _noise(self, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        size = int(np.prod(shape))
        bank = self._noise_bank
        if bank is None or bank.size < _NOISE_BANK_FRAMES * size:
            bank = self._rng.standard_normal(_NOISE_BANK_FRAMES * size, dtype=np.float32)
            self._noise_bank = bank
        offset = int(rng.integers(0, bank.size - size + 1))
        return bank[offset : offset + size].reshape(shape)

    def render(
        self,
        camera: CameraModel,
        scene: Scene,
        degradations: Degradations | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> RenderedFrame:
        """Render ``camera``'s view of ``scene``.

        Parameters
        ----------
        camera:
            The calibrated camera (its ``name`` labels the truth and selects occluders).
        scene:
            The scene.
        degradations:
            What the camera does to the image (default: none, the exact render).
        rng:
            Seed or generator for this frame's noise.

        Returns
        -------
        The image (uint8 BGR, ``camera.image_size``) and its truth.
        """
        deg = Degradations.none() if degradations is None else degradations
        gen = np.random.default_rng(rng)
        exact = self.render_exact(camera, scene)
        if deg.is_none:
            return RenderedFrame(image=exact, truth=self.truth(camera, scene))
        noise = self._noise(exact.shape, gen) if deg.noise_sigma > 0 else None
        image = degrade(exact, self._gain(camera, deg), deg, noise)
        return RenderedFrame(image=image, truth=self.truth(camera, scene))


def _key(camera: CameraModel) -> tuple[object, ...]:
    return (camera.K.tobytes(), camera.dist.tobytes(), camera.image_size, camera.rvec.tobytes(), camera.tvec.tobytes())


def marker_centres(markers: MarkerConfig, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 2)`` world ``(X, Y)`` of the body and heading disc centres (on the marker plane), metres."""
    body = np.asarray(scene.xy, dtype=np.float64).reshape(-1, 2)
    direction = np.column_stack([np.cos(scene.theta), np.sin(scene.theta)])
    return body, body + markers.heading_offset_m * direction


def _distractor_layers(items: list[Distractor]) -> Iterator[Discs | Cylinders]:
    flat = [d for d in items if d.height_m == 0]
    solid = sorted((d for d in items if d.height_m > 0), key=lambda d: d.height_m)
    if flat:
        yield Discs(
            xy=np.array([d.xy for d in flat], dtype=np.float64),
            radius=np.array([d.radius_m for d in flat]),
            z=np.zeros(len(flat)),
            bgr=np.array([d.colour_bgr for d in flat], dtype=np.float64),
        )
    if solid:
        yield Cylinders(
            xy=np.array([d.xy for d in solid], dtype=np.float64),
            radius=np.array([d.radius_m for d in solid]),
            z0=np.zeros(len(solid)),
            z1=np.array([d.height_m for d in solid]),
            top_bgr=np.array([d.colour_bgr for d in solid], dtype=np.float64),
            side_bgr=np.array([_far_side_shade(d.colour_bgr) for d in solid]),
        )


def _hidden(camera: CameraModel, points: np.ndarray, scene: Scene, height: float) -> np.ndarray:
    """``(M,)`` bool: world points at ``height`` hidden from ``camera`` by occluders or taller objects."""
    hidden = np.zeros(points.shape[0], dtype=bool)
    c = camera.center
    if not c[2] > height:
        return hidden
    occ: list[Occluder] = [o for o in scene.occluders if o.seen_by(camera.name) and o.height_m > height]
    tall = [d for d in scene.distractors if d.height_m > height]
    xy = points[:, :2]
    towards = c[:2] - xy  # ground track of the ray from the point up to the camera, per metre of rise
    rise = c[2] - height
    for o in occ:
        q = xy + towards * ((o.height_m - height) / rise)
        hidden |= np.hypot(q[:, 0] - o.xy[0], q[:, 1] - o.xy[1]) <= o.radius_m
    for d in tall:
        a = xy
        b = xy + towards * ((d.height_m - height) / rise)
        ab = b - a
        den = np.einsum("pi,pi->p", ab, ab)
        t = np.clip(np.einsum("pi,pi->p", np.asarray(d.xy) - a, ab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
        closest = a + t[:, None] * ab
        hidden |= np.hypot(closest[:, 0] - d.xy[0], closest[:, 1] - d.xy[1]) <= d.radius_m
    return hidden


def hard_clutter(markers: MarkerConfig, table: tuple[float, float] = (1.6, 1.0)) -> tuple[Distractor, ...]:
    """Marker-coloured clutter on the floor: a red-ish cup and two loose discs of marker colours.

    The cup (8 cm across, 10 cm tall) takes the first colour's paint, the loose discs (one the
    size of a body disc, one of a heading disc) the second and third colours'; they lie near the
    corners of ``table`` (metres, centred on the origin), where robots also drive.
    """
    paint = list(markers.paint.values())
    hx, hy = table[0] / 2, table[1] / 2
    return (
        Distractor("cup", (-0.6 * hx, 0.5 * hy), 0.04, 0.10, paint[0]),
        Distractor("disc", (0.55 * hx, -0.6 * hy), markers.body_diameter_m / 2, 0.0, paint[1 % len(paint)]),
        Distractor("disc", (0.25 * hx, 0.7 * hy), markers.heading_diameter_m / 2, 0.0, paint[2 % len(paint)]),
    )
