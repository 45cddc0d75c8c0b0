"""Pairing blobs into markers (one-to-one assignment, gates, rejections) and their geometry.

Rendered frames come from the synthetic renderer (real images through the camera model); the
assignment's corner cases use hand-made blob tables.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from flocklab.scenes import random_scene

from vision.degrade import Degradations
from vision.detect import Blobs, ColourTable, DetectConfig, detect
from vision.errors import VisionError
from vision.geometry import PlaneMap, expected_pair_distance_px, markers_to_world
from vision.identify import IdentifyConfig, Identifier
from vision.markers import default_markers
from vision.render import Renderer
from vision.rig import synthetic_rig
from vision.scene import Distractor, Scene

MARKERS = default_markers(30)
CAM0, CAM1 = synthetic_rig()
TABLE = ColourTable(MARKERS.colours)
CFG = DetectConfig(patch_px=33)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(MARKERS, rng=0)


def crowded_world(seed: int, distractors=()) -> Scene:
    # Robots only 75 mm apart (centre to centre): 5 mm between two 70 mm bodies.
    start = random_scene(MARKERS.ids, min_separation=0.075, rng=seed)
    return Scene(0.0, MARKERS.ids, start.xy, start.theta, distractors=tuple(distractors))


def test_every_visible_robot_is_identified_once_in_a_crowd(renderer: Renderer) -> None:
    world = crowded_world(1)
    frame = renderer.render(CAM0, world, Degradations.realistic(), rng=1)
    blobs = detect(frame.image, TABLE, CFG)
    found = Identifier(MARKERS).identify(blobs, CAM0)
    truth = frame.truth
    visible = truth.ids[truth.visible]
    assert sorted(found.ids.tolist()) == sorted(visible.tolist())
    # Every blob in at most one marker.
    used = np.concatenate([found.body_blob, found.head_blob])
    assert np.unique(used).size == used.size
    rows = np.searchsorted(truth.ids, found.ids)
    assert np.hypot(*(found.body_uv - truth.body_px[rows]).T).max() < 0.25
    assert np.hypot(*(found.head_uv - truth.heading_px[rows]).T).max() < 0.25
    np.testing.assert_allclose(found.body_xyz[:, 2], MARKERS.height_m)


def test_a_red_cup_and_a_red_sheet_are_not_robots(renderer: Renderer) -> None:
    red = MARKERS.paint["red"]
    cup = Distractor("cup", (-0.35, 0.05), 0.04, 0.10, red)
    sheet = Distractor("sheet", (-0.5, -0.2), 0.016, 0.0, red)  # a body-sized red disc, alone
    world = Scene(0.0, MARKERS.ids[:3], [[-0.6, 0.2], [-0.2, -0.3], [-0.3, 0.3]], [0.0, 1.0, 2.0],
                       distractors=(cup, sheet))
    frame = renderer.render(CAM0, world, Degradations.realistic(), rng=2)
    blobs = detect(frame.image, TABLE, CFG)
    found = Identifier(MARKERS).identify(blobs, CAM0)
    assert sorted(found.ids.tolist()) == [1, 2, 3]
    assert found.unmatched >= 1  # the sheet (the cup may not even be a blob)
    sheet_px = CAM0.world_to_image([[-0.5, -0.2, 0.0]])
    near = cKDTree(blobs.uv).query(sheet_px)[0][0]
    assert near < 2.0  # the sheet was detected as a blob...
    for uv in (found.body_uv, found.head_uv):  # ...and used by no marker
        assert np.hypot(*(uv - sheet_px).T).min() > 5.0


def _blobs(uv, colour, area, names=MARKERS.colour_names) -> Blobs:
    uv = np.asarray(uv, dtype=float)
    n = uv.shape[0]
    return Blobs(
        uv=uv,
        area=np.asarray(area, dtype=float),
        colour=np.asarray(colour, dtype=np.int64),
        hue_deg=np.zeros(n),
        sat=np.full(n, 0.75),
        val=np.full(n, 0.8),
        roundness=np.ones(n),
        fill=np.ones(n),
        colour_names=names,
    )


def _expected_px(uv) -> tuple[float, float, float]:
    plane = CAM0.image_to_plane(np.array([uv]), MARKERS.height_m)
    fp = float(CAM0.pixel_footprint(plane)[0])
    d = MARKERS.heading_offset_m / fp
    body_area = np.pi * (MARKERS.body_diameter_m / 2 / fp) ** 2
    head_area = np.pi * (MARKERS.heading_diameter_m / 2 / fp) ** 2
    return d, body_area, head_area


def test_two_bodies_never_share_one_heading_disc() -> None:
    names = MARKERS.colour_names
    idx = {n: i for i, n in enumerate(names)}
    spec = MARKERS.robots[0]
    other = next(s for s in MARKERS.robots if s.heading == spec.heading and s.body != spec.body)
    c = np.array([500.0, 400.0])
    d, ab, ah = _expected_px(c)
    head = c
    body_a = c + [d * 1.02, 0.0]
    body_b = c - [0.0, d * 0.95]
    blobs = _blobs(
        [head, body_a, body_b],
        [idx[spec.heading], idx[spec.body], idx[other.body]],
        [ah, ab, ab],
    )
    found = Identifier(MARKERS).identify(blobs, CAM0)
    assert len(found) == 1
    assert found.ids[0] == spec.robot_id  # the better-fitting distance wins
    assert found.unmatched == 1


def test_assignment_pairs_a_tight_cluster_one_to_one() -> None:
    # Two robots of the same heading colour side by side: greedy nearest pairing would give
    # both bodies the same heading disc; the assignment keeps them apart.
    idx = {n: i for i, n in enumerate(MARKERS.colour_names)}
    spec = MARKERS.robots[0]
    other = next(s for s in MARKERS.robots if s.heading == spec.heading and s.body != spec.body)
    c = np.array([400.0, 300.0])
    d, ab, ah = _expected_px(c)
    body_a, head_a = c, c + [d, 0.0]
    body_b, head_b = c + [d * 1.8, d * 0.9], c + [d * 1.8, d * 0.9] - [d * 0.75, d * 0.66]
    blobs = _blobs(
        [body_a, head_a, body_b, head_b],
        [idx[spec.body], idx[spec.heading], idx[other.body], idx[other.heading]],
        [ab, ah, ab, ah],
    )
    found = Identifier(MARKERS).identify(blobs, CAM0)
    assert sorted(found.ids.tolist()) == sorted([spec.robot_id, other.robot_id])
    used = np.concatenate([found.body_blob, found.head_blob])
    assert np.unique(used).size == 4


def test_wrong_sizes_shapes_and_unknown_pairs_are_rejected() -> None:
    idx = {n: i for i, n in enumerate(MARKERS.colour_names)}
    spec = MARKERS.robots[0]
    c = np.array([600.0, 300.0])
    d, ab, ah = _expected_px(c)
    ident = Identifier(MARKERS)
    good = _blobs([c, c + [d, 0]], [idx[spec.body], idx[spec.heading]], [ab, ah])
    assert len(ident.identify(good, CAM0)) == 1
    swapped = _blobs([c, c + [d, 0]], [idx[spec.body], idx[spec.heading]], [ah, ab])
    # The sizes say which disc is the body: the other robot of the two colours.
    reverse = MARKERS.pairs()[(spec.heading, spec.body)]
    assert ident.identify(swapped, CAM0).ids.tolist() == [reverse]
    neither = _blobs([c, c + [d, 0]], [idx[spec.body], idx[spec.heading]], [ab, ab])
    assert len(ident.identify(neither, CAM0)) == 0  # two body-sized discs
    far = _blobs([c, c + [1.5 * d, 0]], [idx[spec.body], idx[spec.heading]], [ab, ah])
    assert len(ident.identify(far, CAM0)) == 0
    ring = Blobs(**{**good.__dict__, "fill": np.array([0.5, 1.0])})
    assert len(ident.identify(ring, CAM0)) == 0
    same = _blobs([c, c + [d, 0]], [idx[spec.body], idx[spec.body]], [ab, ah])
    assert len(ident.identify(same, CAM0)) == 0  # (red, red) is no robot
    unknown = _blobs([c, c + [d, 0]], [-1, idx[spec.heading]], [ab, ah])
    assert ident.identify(unknown, CAM0).unmatched == 2


def test_empty_and_mismatched_inputs() -> None:
    ident = Identifier(MARKERS)
    empty = ident.identify(Blobs(colour_names=MARKERS.colour_names), CAM0)
    assert empty.ids.shape == (0,) and empty.body_uv.shape == (0, 2) and empty.body_xyz.shape == (0, 3)
    other = _blobs([[1.0, 1.0], [2.0, 2.0]], [0, 1], [10, 10], names=("a", "b"))
    with pytest.raises(VisionError, match="colour classes"):
        ident.identify(other, CAM0)
    with pytest.raises(VisionError, match="distance_tolerance"):
        IdentifyConfig(distance_tolerance=0)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-0.75, 0.1, allow_subnormal=False),
    st.floats(-0.45, 0.45, allow_subnormal=False),
    st.floats(-np.pi, np.pi, allow_subnormal=False),
)
def test_geometry_inverts_the_projection_on_the_marker_plane(x: float, y: float, theta: float) -> None:
    h, d = MARKERS.height_m, MARKERS.heading_offset_m
    body = np.array([[x, y, h]])
    head = body + [[d * np.cos(theta), d * np.sin(theta), 0.0]]
    xy, th, err = markers_to_world(CAM0, CAM0.world_to_image(body), CAM0.world_to_image(head), h,
                                   centroid_error_px=0.05)
    np.testing.assert_allclose(xy[0], (x, y), atol=1e-9)
    assert abs((th[0] - theta + np.pi) % (2 * np.pi) - np.pi) < 1e-9
    assert 0 < err[0] < 1e-4  # 0.05 px at about 1.3 mm per pixel


def test_the_floor_plane_would_misplace_markers_by_centimetres() -> None:
    # A marker 31 mm above the floor, 0.6 m from the camera's nadir: mapping its pixel onto the
    # floor instead of the marker plane displaces it by h * r / (H - h), about a centimetre.
    centre = CAM0.center
    marker = np.array([[centre[0] + 0.0, centre[1] + 0.45, MARKERS.height_m]])
    px = CAM0.world_to_image(marker)
    on_plane = CAM0.image_to_plane(px, MARKERS.height_m)[0, :2]
    on_floor = CAM0.image_to_plane(px, 0.0)[0, :2]
    r = np.hypot(*(marker[0, :2] - centre[:2]))
    expected = MARKERS.height_m * r / (centre[2] - MARKERS.height_m)
    assert np.hypot(*(on_plane - marker[0, :2])) < 1e-9
    assert np.hypot(*(on_floor - marker[0, :2])) == pytest.approx(expected, rel=1e-6)
    assert expected > 0.005


def test_expected_pair_distance_matches_the_projection() -> None:
    uv = CAM0.world_to_image([[-0.3, 0.1, MARKERS.height_m]])
    d = expected_pair_distance_px(CAM0, uv, MARKERS.height_m, MARKERS.heading_offset_m)
    head = CAM0.world_to_image([[-0.3 + MARKERS.heading_offset_m, 0.1, MARKERS.height_m]])
    assert d[0] == pytest.approx(np.hypot(*(head - uv)[0]), rel=0.02)
    assert expected_pair_distance_px(CAM0, np.empty((0, 2)), 0.03, 0.02).shape == (0,)


def test_plane_map_is_the_exact_inverse_of_the_projection() -> None:
    rng = np.random.default_rng(15)
    for cam in (CAM0, CAM1):
        plane = PlaneMap(cam, MARKERS.height_m)
        uv = rng.uniform((0, 0), np.subtract(cam.image_size, 1), (500, 2))
        fast = plane.image_to_plane(uv, MARKERS.height_m)
        np.testing.assert_allclose(fast, cam.image_to_plane(uv, MARKERS.height_m), atol=1e-10)
        np.testing.assert_allclose(cam.world_to_image(fast), uv, atol=1e-7)
        # Other heights and pixels beyond the image go to the camera itself.
        np.testing.assert_array_equal(plane.image_to_plane(uv[:3], 0.0), cam.image_to_plane(uv[:3], 0.0))
        out = np.array([[-3.0, 10.0]])
        np.testing.assert_array_equal(plane.image_to_plane(out, MARKERS.height_m), cam.image_to_plane(out, MARKERS.height_m))
