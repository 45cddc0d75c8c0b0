"""The synthetic renderer against its own truth, the rig, degradations and motions."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.camera import CameraModel, look_at
from control.errors import ConfigError
from flocklab.scenes import random_scene, random_walk
from vision.degrade import Degradations, motion_kernel
from vision.errors import VisionError
from vision.markers import default_markers
from vision.motion import circle_motion, random_motion
from vision.raster import Discs, camera_rays, disc_coverage, draw_discs, halfplane_coverage
from vision.render import Renderer, marker_centres
from vision.rig import synthetic_rig
from vision.scene import Distractor, Occluder, Scene

MARKERS = default_markers(30)
CAM0, CAM1 = synthetic_rig()


def _world(xy: list[tuple[float, float]], theta: list[float], ids: list[int] | None = None, **kw: object) -> Scene:
    ids = ids if ids is not None else list(range(1, len(xy) + 1))
    return Scene(t=0.0, ids=np.array(ids), xy=np.array(xy, dtype=float), theta=np.array(theta), **kw)  # type: ignore[arg-type]


def _centroid(weights: np.ndarray) -> np.ndarray:
    v, u = np.nonzero(weights > 0)
    w = weights[v, u]
    return np.array([np.sum(u * w), np.sum(v * w)]) / np.sum(w)


# ---------------------------------------------------------------------- anti-aliasing


@settings(max_examples=60, deadline=None)
@given(s=st.floats(-1.0, 1.0, allow_subnormal=False), angle=st.floats(0.0, 2 * math.pi, allow_subnormal=False))
def test_halfplane_coverage_is_the_exact_area(s: float, angle: float) -> None:
    """Coverage of a pixel by a straight edge matches a 400x400 sampling of the pixel."""
    gx, gy = math.cos(angle), math.sin(angle)
    t = (np.arange(400) + 0.5) / 400 - 0.5
    x, y = np.meshgrid(t, t)
    with np.errstate(under="ignore"):  # tiny angles: the reference's products underflow harmlessly
        brute = np.mean(x * gx + y * gy <= s)
    got = halfplane_coverage(np.array([s]), np.array([gx]), np.array([gy]))[0]
    assert got == pytest.approx(brute, abs=4e-3)


def _brute_disc(cam: CameraModel, centre: np.ndarray, radius: float, z: float, box: tuple[int, int, int, int], n: int) -> np.ndarray:
    """Coverage by ``n x n`` ray samples per pixel, each cut exactly with the plane (no shortcuts)."""
    u0, v0, u1, v1 = box
    t = (np.arange(n) + 0.5) / n - 0.5
    uu, vv = np.meshgrid(np.arange(u0, u1), np.arange(v0, v1))
    shape = uu.shape + (n, n)
    su = np.broadcast_to(uu[..., None, None] + t[None, None, None, :], shape).ravel()
    sv = np.broadcast_to(vv[..., None, None] + t[None, None, :, None], shape).ravel()
    p = cam.image_to_plane(np.column_stack([su, sv]), z)
    inside = np.hypot(p[:, 0] - centre[0], p[:, 1] - centre[1]) <= radius
    return inside.reshape(v1 - v0, u1 - u0, n * n).mean(axis=2)


@pytest.mark.parametrize("where", ["centre", "corner"])
def test_disc_coverage_matches_brute_force_supersampling(where: str) -> None:
    """Per pixel within 0.02 of 24x24 exact ray sampling; area within 0.3 %; centroid within 0.01 px."""
    h = MARKERS.height_m
    uv = np.array([[512.0, 384.0]]) if where == "centre" else np.array([[40.0, 35.0]])
    centre = CAM0.image_to_plane(uv, h)[0, :2]
    radius = MARKERS.heading_diameter_m / 2
    c_uv = CAM0.world_to_image([[centre[0], centre[1], h]])[0]
    box = (int(c_uv[0]) - 12, int(c_uv[1]) - 12, int(c_uv[0]) + 13, int(c_uv[1]) + 13)
    brute = _brute_disc(CAM0, centre, radius, h, box, 24)
    vv, uu = np.mgrid[box[1] : box[3], box[0] : box[2]]
    n = uu.size
    cov = disc_coverage(
        camera_rays(CAM0), uu.ravel(), vv.ravel(), np.tile(centre, (n, 1)), np.full(n, radius), np.full(n, h)
    ).reshape(uu.shape)
    assert np.abs(cov - brute).max() < 0.02
    assert cov.sum() == pytest.approx(brute.sum(), rel=3e-3)
    np.testing.assert_allclose(_centroid(cov), _centroid(brute), atol=0.01)


@pytest.mark.parametrize("uv", [(512.0, 384.0), (300.3, 200.6), (60.2, 50.7), (980.5, 720.1)])
def test_disc_centroid_is_its_projected_centre(uv: tuple[float, float]) -> None:
    """An exactly rendered disc's intensity centroid lies within 0.05 px of its projected centre.

    Measured: up to 0.012 px at the distorted corners (cameras look straight down, so only the
    lens distortion separates a disc's area centroid from its projected centre).
    """
    h = MARKERS.height_m
    centre = CAM0.image_to_plane(np.array([uv]), h)[0, :2]
    img = np.zeros((768, 1024, 3), np.float32)
    r = MARKERS.body_diameter_m / 2
    draw_discs(img, CAM0, Discs(xy=centre[None], radius=np.array([r]), z=np.array([h]), bgr=np.array([[255.0, 255.0, 255.0]])))
    got = _centroid(img[..., 0] / 255.0)
    want = CAM0.world_to_image([[centre[0], centre[1], h]])[0]
    assert np.hypot(*(got - want)) < 0.05
    # The area matches the projected disc: pi r^2 / footprint^2.
    fp = CAM0.pixel_footprint([[centre[0], centre[1], h]])[0]
    assert img[..., 0].sum() / 255.0 == pytest.approx(math.pi * r * r / fp**2, rel=0.01)


@settings(max_examples=15, deadline=None)
@given(u=st.floats(25.0, 998.0), v=st.floats(25.0, 742.0), radius_px=st.floats(4.0, 16.0))
def test_any_disc_renders_centred_on_its_projection(u: float, v: float, radius_px: float) -> None:
    """Anywhere in the image, any disc size: intensity centroid within 0.05 px of the projected centre."""
    h = MARKERS.height_m
    centre = CAM1.image_to_plane(np.array([[u, v]]), h)[0]
    radius = radius_px * CAM1.pixel_footprint(centre[None])[0]
    img = np.zeros((768, 1024, 3), np.float32)
    draw_discs(img, CAM1, Discs(xy=centre[None, :2], radius=np.array([radius]), z=np.array([h]), bgr=np.array([[255.0] * 3])))
    got = _centroid(img[..., 1] / 255.0)
    assert np.hypot(got[0] - u, got[1] - v) < 0.05


def test_robot_body_shows_its_side_towards_the_image_centre() -> None:
    """Seen off-axis, a cylinder shows its side between the top rim and the nadir; not beyond."""
    renderer = Renderer(MARKERS, floor_texture="plain", rng=0)
    world = _world([(-0.75, 0.3)], [0.0])
    img = renderer.render(CAM0, world).image.astype(int)
    r = MARKERS.robot_diameter_m / 2
    top = CAM0.world_to_image([[-0.75, 0.3, MARKERS.robot_height_m]])[0]
    bottom = CAM0.world_to_image([[-0.75, 0.3, 0.0]])[0]
    inward = (bottom - top) / np.linalg.norm(bottom - top)
    r_px = r / CAM0.pixel_footprint([[-0.75, 0.3, MARKERS.robot_height_m]])[0]
    side_px = np.round(top + (r_px + 1.5) * inward).astype(int)
    out_px = np.round(top - (r_px + 1.5) * inward).astype(int)
    assert np.abs(img[side_px[1], side_px[0]] - np.asarray(renderer.robot_side_bgr)).max() <= 3
    assert np.abs(img[out_px[1], out_px[0]] - renderer.floor_image(CAM0)[out_px[1], out_px[0]]).max() <= 1
    inner = np.round(top + (r_px - 2.0) * inward).astype(int)
    assert np.abs(img[inner[1], inner[0]] - np.asarray(renderer.robot_top_bgr)).max() <= 3


def test_full_render_body_disc_centroid_matches_truth() -> None:
    """On a full uint8 frame (robot body, card, discs), each body disc's centroid matches its truth."""
    renderer = Renderer(MARKERS, floor_texture="plain", rng=0)
    world = _world([(-0.5, 0.3), (-0.2, -0.25), (-0.6, -0.4)], [0.3, 2.0, -1.2])
    frame = renderer.render(CAM0, world)
    card = np.asarray(renderer.robot_top_bgr)
    for k in range(3):
        paint = MARKERS.paint_array(world.ids[k : k + 1], "body")[0]
        ch = int(np.argmax(np.abs(paint - card)))
        u, v = np.round(frame.truth.body_px[k]).astype(int)
        win = frame.image[v - 15 : v + 16, u - 15 : u + 16, ch].astype(float)
        w = np.clip((win - card[ch]) / (paint[ch] - card[ch]), 0.0, 1.0)
        # Keep the body disc only: drop the heading disc's pixels (it lies beyond the gap).
        yy, xx = np.mgrid[-15:16, -15:16]
        w[np.hypot(xx + u - frame.truth.body_px[k, 0], yy + v - frame.truth.body_px[k, 1]) > 14.5] = 0
        got = _centroid(w) + [u - 15, v - 15]
        assert np.hypot(*(got - frame.truth.body_px[k])) < 0.05


# ---------------------------------------------------------------------- truth


def test_truth_pixels_are_the_projected_disc_centres() -> None:
    renderer = Renderer(MARKERS, rng=1)
    world = _world([(-0.4, 0.1), (0.05, -0.2)], [0.7, -2.5])
    truth = renderer.truth(CAM0, world)
    body, heading = marker_centres(MARKERS, world)
    h = MARKERS.height_m
    np.testing.assert_allclose(truth.body_px, CAM0.world_to_image(np.column_stack([body, np.full(2, h)])))
    back_b = CAM0.image_to_plane(truth.body_px, h)[:, :2]
    back_h = CAM0.image_to_plane(truth.heading_px, h)[:, :2]
    np.testing.assert_allclose(back_b, world.xy, atol=1e-9)
    d = back_h - back_b
    np.testing.assert_allclose(np.arctan2(d[:, 1], d[:, 0]), world.theta, atol=1e-9)
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), MARKERS.heading_offset_m, atol=1e-9)
    assert truth.visible.tolist() == [True, True]
    assert truth.camera == "cam0"


def test_visibility_follows_the_image_and_occluders() -> None:
    renderer = Renderer(MARKERS, rng=1)
    # Robot 1 only in cam0, robot 2 only in cam1, robot 3 in the overlap, under an arm seen by cam0.
    marker = np.array([0.0, 0.2, MARKERS.height_m])
    on_ray = marker + (0.5 - marker[2]) / (CAM0.center[2] - marker[2]) * (CAM0.center - marker)
    arm = Occluder(xy=(on_ray[0], on_ray[1]), radius_m=0.06, height_m=0.5, cameras=("cam0",))
    world = _world([(-0.6, 0.0), (0.6, 0.0), (0.0, 0.2)], [0.0, 0.0, 0.0], occluders=(arm,))
    t0, t1 = renderer.truth(CAM0, world), renderer.truth(CAM1, world)
    assert t0.visible.tolist() == [True, False, False]
    assert t1.visible.tolist() == [False, True, True]
    # The occluder is drawn by cam0 only: it covers the robot's marker pixels there.
    img0 = renderer.render(CAM0, world).image
    u, v = np.round(t0.body_px[2]).astype(int)
    assert np.abs(img0[v, u].astype(int) - arm.colour_bgr).max() <= 1
    img1 = renderer.render(CAM1, world).image
    u, v = np.round(t1.body_px[2]).astype(int)
    assert np.abs(img1[v, u].astype(int) - MARKERS.paint_array(np.array([3]), "body")[0]).max() <= 1


def test_a_tall_bottle_hides_a_marker_behind_it() -> None:
    renderer = Renderer(MARKERS, rng=1)
    # cam1 sits above x = 0.35; a robot at x = 0.75 is seen obliquely past a 35 cm bottle at x = 0.66.
    cup = Distractor("bottle", (0.66, 0.0), 0.04, 0.35, (40, 160, 40))
    world = _world([(0.75, 0.0)], [0.0], distractors=(cup,))
    assert not renderer.truth(CAM1, world).visible[0]
    assert renderer.truth(CAM1, _world([(0.75, 0.0)], [0.0])).visible[0]


def test_distractor_cup_is_drawn_in_its_colour() -> None:
    renderer = Renderer(MARKERS, floor_texture="plain", rng=1)
    cup = Distractor("cup", (-0.3, 0.2), 0.04, 0.10, (40, 40, 200))
    img = renderer.render(CAM0, _world([], [], distractors=(cup,))).image
    u, v = np.round(CAM0.world_to_image([[-0.3, 0.2, 0.10]])[0]).astype(int)
    assert img[v, u].tolist() == [40, 40, 200]
    red = np.all(np.abs(img.astype(int) - [40, 40, 200]) <= 2, axis=2).sum()
    fp = CAM0.pixel_footprint([[-0.3, 0.2, 0.10]])[0]
    assert red == pytest.approx(math.pi * 0.04**2 / fp**2, rel=0.1)


def test_unknown_robot_id_is_an_error() -> None:
    renderer = Renderer(default_markers(3), rng=1)
    with pytest.raises(VisionError, match="robot id 9"):
        renderer.render(CAM0, _world([(-0.3, 0.0)], [0.0], ids=[9]))


def test_empty_world_renders_the_floor() -> None:
    renderer = Renderer(MARKERS, rng=1)
    frame = renderer.render(CAM0, _world([], []))
    np.testing.assert_array_equal(frame.image, renderer.floor_image(CAM0))
    assert frame.truth.body_px.shape == (0, 2) and frame.truth.visible.shape == (0,)


# ---------------------------------------------------------------------- degradations


def test_degradations_change_what_they_say() -> None:
    renderer = Renderer(MARKERS, floor_texture="plain", rng=2)
    world = _world([(-0.35, 0.0)], [0.0])
    exact = renderer.render(CAM0, world).image
    np.testing.assert_array_equal(exact, renderer.render(CAM0, world, Degradations.none()).image)
    flat = (slice(600, 700), slice(200, 300))  # plain table, far from the robot
    noisy = renderer.render(CAM0, world, Degradations(noise_sigma=3.0), rng=5).image
    assert float(np.std(noisy[flat].astype(float) - exact[flat])) == pytest.approx(3.0, rel=0.1)
    dark = renderer.render(CAM0, world, Degradations(exposure=0.5)).image
    assert float(dark[flat].mean()) == pytest.approx(exact[flat].mean() * 0.5, abs=1.0)
    wb = renderer.render(CAM0, world, Degradations(white_balance=(1.0, 1.0, 0.8))).image
    assert float(wb[flat][..., 2].mean()) == pytest.approx(exact[flat][..., 2].mean() * 0.8, abs=1.0)
    assert float(wb[flat][..., 0].mean()) == pytest.approx(exact[flat][..., 0].mean(), abs=0.5)
    vig = renderer.render(CAM0, world, Degradations(vignetting=0.3)).image.astype(float)
    assert vig[:20, :20].mean() == pytest.approx(0.7 * exact[:20, :20].astype(float).mean(), rel=0.05)
    jpeg = renderer.render(CAM0, world, Degradations(jpeg_quality=60)).image
    assert 0 < np.abs(jpeg.astype(int) - exact).mean() < 3


def test_chroma_420_keeps_luma_and_smears_colour() -> None:
    renderer = Renderer(MARKERS, floor_texture="plain", rng=2)
    world = _world([(-0.35, 0.0)], [0.0])
    exact = renderer.render(CAM0, world).image
    sub = renderer.render(CAM0, world, Degradations(chroma_420=True)).image
    y = [cv2.cvtColor(im, cv2.COLOR_BGR2YCrCb)[..., 0].astype(int) for im in (exact, sub)]
    assert np.abs(y[0] - y[1]).max() <= 3
    cr = [cv2.cvtColor(im, cv2.COLOR_BGR2YCrCb)[..., 1].astype(int) for im in (exact, sub)]
    assert np.abs(cr[0] - cr[1]).max() > 10  # colour bleeds at the discs' edges
    assert np.abs(cr[0] - cr[1]).mean() < 0.5  # and nowhere else


def test_bayer_demosaic_keeps_flat_colours_and_fringes_edges() -> None:
    renderer = Renderer(MARKERS, floor_texture="plain", rng=2)
    world = _world([(-0.35, 0.0)], [0.0])
    exact = renderer.render(CAM0, world).image.astype(int)
    bay = renderer.render(CAM0, world, Degradations(bayer=True)).image.astype(int)
    u, v = np.round(renderer.truth(CAM0, world).body_px[0]).astype(int)
    assert np.abs(bay[v - 3 : v + 4, u - 3 : u + 4] - exact[v - 3 : v + 4, u - 3 : u + 4]).max() <= 1  # flat inside
    assert np.abs(bay[600:700, 200:300] - exact[600:700, 200:300]).max() <= 1
    assert np.abs(bay - exact).max() > 20  # fringes at the edges


def test_lighting_gradient_is_the_same_room_for_both_cameras() -> None:
    renderer = Renderer(MARKERS, floor_texture="plain", rng=2)
    deg = Degradations(gradient=0.2, gradient_angle_rad=0.0)
    world = _world([], [])
    # The same floor point (x = 0, in the overlap) has the same brightness in both cameras.
    p = np.array([[0.0, 0.3, 0.0]])
    u0, v0 = np.round(CAM0.world_to_image(p)[0]).astype(int)
    u1, v1 = np.round(CAM1.world_to_image(p)[0]).astype(int)
    a = renderer.render(CAM0, world, deg).image[v0, u0].astype(int)
    b = renderer.render(CAM1, world, deg).image[v1, u1].astype(int)
    assert np.abs(a - b).max() <= 1
    # Across the table the light changes by the gradient: +-10 % at the ends.
    q = np.array([[-0.75, 0.0, 0.0]])
    u, v = np.round(CAM0.world_to_image(q)[0]).astype(int)
    lit = renderer.render(CAM0, world, deg).image[v, u].astype(float)
    plain = renderer.render(CAM0, world).image[v, u].astype(float)
    np.testing.assert_allclose(lit, plain * (1 - 0.1 * 0.75 / 0.8), atol=1.0)


@pytest.mark.parametrize(
    "deg",
    [Degradations(blur_sigma_px=1.0), Degradations(motion_blur_px=8.0, motion_blur_angle_rad=0.6)],
    ids=["gaussian", "motion"],
)
def test_blur_keeps_the_disc_centroid(deg: Degradations) -> None:
    h = MARKERS.height_m
    centre = CAM0.image_to_plane(np.array([[400.3, 300.6]]), h)[0, :2]
    img = np.zeros((768, 1024, 3), np.float32)
    draw_discs(img, CAM0, Discs(xy=centre[None], radius=np.array([0.015]), z=np.array([h]), bgr=np.array([[200.0] * 3])))
    blurred = cv2.GaussianBlur(img, (0, 0), deg.blur_sigma_px) if deg.blur_sigma_px else cv2.filter2D(
        img, -1, motion_kernel(deg.motion_blur_px, deg.motion_blur_angle_rad)
    )
    np.testing.assert_allclose(_centroid(blurred[..., 0]), _centroid(img[..., 0]), atol=0.02)


def test_motion_kernel_is_normalised_and_centred() -> None:
    k = motion_kernel(7.3, 0.4)
    assert k.sum() == pytest.approx(1.0, abs=1e-6)
    c = _centroid(k.astype(np.float64))
    np.testing.assert_allclose(c, [k.shape[1] // 2, k.shape[0] // 2], atol=1e-6)


def test_realistic_preset_matches_the_brief() -> None:
    r = Degradations.realistic()
    assert 2.0 <= r.noise_sigma <= 3.0 and r.blur_sigma_px == pytest.approx(0.8)
    assert r.gradient == pytest.approx(0.2) and r.vignetting > 0 and r.jpeg_quality == 90
    assert Degradations.from_dict(r.to_dict()) == r
    harsh = Degradations.harsh()
    assert harsh.bayer and harsh.noise_sigma > r.noise_sigma and Degradations.from_dict(harsh.to_dict()) == harsh


@pytest.mark.parametrize(
    "kwargs",
    [{"noise_sigma": -1.0}, {"exposure": 0.0}, {"vignetting": 1.0}, {"white_balance": (1.0, 0.0, 1.0)}, {"jpeg_quality": 0}],
)
def test_bad_degradations_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(VisionError, match=next(iter(kwargs))):
        Degradations(**kwargs)  # type: ignore[arg-type]


def test_renders_are_deterministic_per_seed() -> None:
    world = _world([(-0.35, 0.0), (-0.1, 0.3)], [0.0, 1.0])
    a = Renderer(MARKERS, rng=3).render(CAM0, world, Degradations.realistic(), rng=4).image
    b = Renderer(MARKERS, rng=3).render(CAM0, world, Degradations.realistic(), rng=4).image
    c = Renderer(MARKERS, rng=3).render(CAM0, world, Degradations.realistic(), rng=5).image
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


# ---------------------------------------------------------------------- rig


def test_rig_covers_the_table_with_an_overlap() -> None:
    h = MARKERS.height_m
    xs, ys = np.meshgrid(np.linspace(-0.765, 0.765, 61), np.linspace(-0.465, 0.465, 31))
    pts = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, h)])
    in0, in1 = CAM0.is_visible(pts, margin=12), CAM1.is_visible(pts, margin=12)
    assert np.all(in0 | in1)
    both = pts[in0 & in1]
    assert both[:, 0].min() <= -0.12 and both[:, 0].max() >= 0.12
    assert not np.any(in1[pts[:, 0] < -0.3]) and not np.any(in0[pts[:, 0] > 0.3])


def test_rig_cameras_look_straight_down_from_their_height() -> None:
    for cam, x in ((CAM0, -0.35), (CAM1, 0.35)):
        np.testing.assert_allclose(cam.center, [x, 0.0, 2.0], atol=1e-12)
        np.testing.assert_allclose(cam.R[2], [0.0, 0.0, -1.0], atol=1e-12)
    custom = synthetic_rig(table=(2.0, 1.2), height=2.5, overlap=0.4, image_size=(800, 600), distortion=(0.0, 0.0, 0.0, 0.0))
    assert custom[0].image_size == (800, 600) and custom[0].dist.size == 4


def test_rays_are_the_camera_models_inverse() -> None:
    rays = camera_rays(CAM1)
    for u, v in [(0, 0), (1023, 767), (517, 222)]:
        np.testing.assert_allclose(rays.floor[v, u], CAM1.image_to_plane([[u, v]], 0.0)[0, :2], atol=1e-12)
    cam = look_at(np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]]), np.zeros(5), (640, 480), (0, 0, 1.0), (0, 0, 0))
    j = camera_rays(cam).jac[240, 320]
    np.testing.assert_allclose(np.abs(j), [[1 / 800, 0], [0, 1 / 800]], atol=1e-9)


# ---------------------------------------------------------------------- motion


def test_random_motion_is_smooth_inside_the_table_and_never_overlaps() -> None:
    states = list(itertools.islice(random_walk(30, rng=7, speed=0.1), 400))
    xy = np.stack([s.xy for s in states])
    assert np.all(np.abs(xy[..., 0]) <= 0.8 - 0.06 + 1e-9) and np.all(np.abs(xy[..., 1]) <= 0.5 - 0.06 + 1e-9)
    d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=3)
    d[:, np.arange(30), np.arange(30)] = np.inf
    assert d.min() >= 0.10 - 1e-3
    step = np.linalg.norm(np.diff(xy, axis=0), axis=2)
    assert step.max() < 0.05
    assert np.median(step) > 0.005  # they move
    assert [s.t for s in states[:3]] == pytest.approx([0.0, 0.1, 0.2])
    again = list(itertools.islice(random_walk(30, rng=7, speed=0.1), 400))
    np.testing.assert_array_equal(np.stack([s.xy for s in again]), xy)


def test_circle_motion_heads_along_the_circle() -> None:
    s0, s1 = itertools.islice(circle_motion(6, radius=0.3, speed=0.05), 2)
    np.testing.assert_allclose(np.hypot(*s0.xy.T), 0.3)
    d = s1.xy - s0.xy
    np.testing.assert_allclose(np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - s0.theta))), 0.0, atol=0.01)


def test_random_motion_starts_from_its_scene_and_carries_the_arena() -> None:
    start = Scene(t=2.0, ids=[4, 9], xy=[[0.0, 0.0], [0.3, 0.0]], theta=[4.0, 0.0],
                  obstacles=[[-0.3, 0.2, 0.05]], bounds=(-0.5, -0.4, 0.7, 0.4),
                  distractors=(Distractor("cup", (0.5, -0.3), 0.04, 0.1, (40, 40, 200)),))
    s0, s1, s2 = itertools.islice(random_motion(start, rng=3), 3)
    np.testing.assert_array_equal(s0.xy, start.xy)
    assert s0.theta[0] == pytest.approx(4.0 - 2 * math.pi) and [s.t for s in (s1, s2)] == pytest.approx([2.1, 2.2])
    for s in (s1, s2):
        assert s.ids.tolist() == [4, 9] and s.bounds == start.bounds and s.distractors == start.distractors
        np.testing.assert_array_equal(s.obstacles, start.obstacles)
    far = Scene(t=0.0, ids=[1], xy=[[2.0, 0.0]], theta=[0.0], bounds=(1.0, -0.5, 3.0, 0.5))
    xy = np.stack([s.xy for s in itertools.islice(random_motion(far, speed=0.2, rng=1), 300)])
    assert np.all((xy[1:, :, 0] >= 1.06 - 1e-9) & (xy[1:, :, 0] <= 2.94 + 1e-9))  # an arena off the origin
    with pytest.raises(VisionError, match="bounds"):
        next(random_motion(Scene(0.0, [1], [[0.0, 0.0]], [0.0])))


def test_obstacles_are_drawn_as_dark_discs_of_their_clearance_radius() -> None:
    renderer = Renderer(MARKERS, floor_texture="plain", rng=0)
    bare = _world([(-0.5, 0.3)], [0.0])
    with_obstacle = _world([(-0.5, 0.3)], [0.0], obstacles=[[-0.3, -0.1, 0.08]])
    a, b = renderer.render(CAM0, bare).image, renderer.render(CAM0, with_obstacle).image
    u, v = np.round(CAM0.world_to_image(np.array([[-0.3, -0.1, 0.0]]))[0]).astype(int)
    assert b[v, u].max() < 60 and a[v, u].min() > 120
    edge = CAM0.world_to_image(np.array([[-0.3 + 0.1, -0.1, 0.0], [-0.3 + 0.06, -0.1, 0.0]]))
    (u_out, v_out), (u_in, v_in) = np.round(edge).astype(int)
    assert b[v_out, u_out].min() > 120 and b[v_in, u_in].max() < 60
    np.testing.assert_array_equal(renderer.truth(CAM0, bare).visible, renderer.truth(CAM0, with_obstacle).visible)


def test_placement_refuses_a_crowd() -> None:
    with pytest.raises(ConfigError, match="cannot place"):
        random_scene(200, rng=1)


@pytest.mark.slow
def test_renderer_memory_stays_flat_over_a_long_run() -> None:
    """Caches are bounded: the traced peak over 300 ticks (600 frames) stays within 8 MB of the first 30."""
    import tracemalloc

    renderer = Renderer(MARKERS, rng=0)
    worlds = random_walk(30, rng=11)
    deg = Degradations.realistic()
    rng = np.random.default_rng(12)
    tracemalloc.start()
    try:
        for k, world in enumerate(itertools.islice(worlds, 300)):
            for cam in (CAM0, CAM1):
                frame = renderer.render(cam, world, deg, rng)
                assert frame.truth.t == world.t
            if k == 29:
                early = tracemalloc.get_traced_memory()[1]
                tracemalloc.reset_peak()
        late = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert late <= early + 8e6
