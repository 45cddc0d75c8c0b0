"""The whole tracker on rendered frames: accuracy, identities, loss, and robustness.

Frames come from the synthetic renderer (``vision.render``) through the two-camera rig
(``vision.rig``) with realistic degradations (noise, blur, lighting gradient, vignetting,
white-balance drift, JPEG); every pose is compared with the truth the renderer records.

Identity soak: the slow test runs 1 500 ticks (3 000 rendered frames) of 30 crowded robots and
1 500 of 7 fast ones, within CI's budget (about 2.5 minutes on an idle machine);
``bench/vision.py --soak 10000`` renders and tracks the full 10 000 ticks and prints its swap
count.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest

from flocklab.scenes import random_walk
from vision.degrade import Degradations
from vision.errors import VisionError
from vision.frames import Frame
from vision.markers import default_markers
from vision.poses import PoseSet
from vision.render import DARK_TOP_BGR, ROBOT_TOP_BGR, Renderer, hard_clutter
from vision.rig import WIDE_TABLE_M, synthetic_rig, wide_rig
from vision.scene import Distractor, Occluder, Scene
from vision.synthetic_sources import SyntheticSource
from vision.tracker import Tracker, TrackerConfig

CAMS = synthetic_rig()
PERIOD = 0.1
#: A reported robot farther than this from its own true position is a misidentification.
SWAP_M = 0.01


@pytest.fixture(scope="module")
def renderers() -> dict[int, Renderer]:
    return {n: Renderer(default_markers(n), rng=n) for n in (7, 30)}


@dataclass
class Score:
    """Errors of the seen robots over a run, and the events that must not happen."""

    pos: list[np.ndarray] = field(default_factory=list)
    head: list[np.ndarray] = field(default_factory=list)
    swaps: int = 0
    unseen: int = 0
    ticks: int = 0
    visible: int = 0

    def add(self, poses: PoseSet, world: Scene, visible: np.ndarray) -> None:
        rows = np.searchsorted(world.ids, poses.ids)
        seen = poses.age == 0
        err = np.hypot(*(poses.xy - world.xy[rows]).T)
        dth = np.abs((poses.theta - world.theta[rows] + np.pi) % (2 * np.pi) - np.pi)
        self.pos.append(err[seen])
        self.head.append(dth[seen])
        self.swaps += int(np.count_nonzero(err[seen] > SWAP_M))
        seen_ids = set(poses.ids[seen].tolist())
        self.unseen += sum(1 for i in world.ids[visible] if int(i) not in seen_ids)
        self.ticks += 1

    @property
    def pos_rms_mm(self) -> float:
        e = np.concatenate(self.pos)
        return float(np.sqrt(np.mean(e**2)) * 1e3)

    @property
    def pos_p99_mm(self) -> float:
        return float(np.percentile(np.concatenate(self.pos), 99) * 1e3)

    @property
    def head_rms_deg(self) -> float:
        e = np.concatenate(self.head)
        return float(np.degrees(np.sqrt(np.mean(e**2))))


class ListSource:
    """A frame source over a list of frames (a camera replaying what it recorded)."""

    def __init__(self, frames: list[Frame]) -> None:
        self.frames = list(frames)

    def read(self) -> Frame | None:
        return self.frames.pop(0) if self.frames else None

    def close(self) -> None:
        self.frames = []


def frames_of(renderer: Renderer, world: Scene, k: int, deg: Degradations, rng) -> tuple[list[Frame], np.ndarray]:
    """Both cameras' frames of ``world`` and which robots at least one camera sees wholly."""
    frames, visible = [], np.zeros(world.n_robots, dtype=bool)
    for cam in CAMS:
        r = renderer.render(cam, world, deg, rng)
        frames.append(Frame(r.image, world.t, cam.name, k))
        visible |= r.truth.visible
    return frames, visible


def run(
    renderer: Renderer,
    worlds: Iterator[Scene],
    ticks: int,
    deg: Degradations | None = None,
    seed: int = 0,
    tracker: Tracker | None = None,
) -> tuple[Score, Tracker]:
    deg = Degradations.realistic() if deg is None else deg
    rng = np.random.default_rng(seed)
    tracker = tracker if tracker is not None else Tracker(CAMS, renderer.markers)
    score = Score()
    for k, world in enumerate(itertools.islice(worlds, ticks)):
        frames, visible = frames_of(renderer, world, k, deg, rng)
        score.add(tracker.process(frames), world, visible)
    return score, tracker


@pytest.mark.parametrize("n", [7, 30])
def test_accuracy_with_realistic_degradation(renderers: dict[int, Renderer], n: int) -> None:
    r = renderers[n]
    worlds = random_walk(r.markers.ids, speed=0.15, min_separation=0.08, rng=10 + n)
    score, tracker = run(r, worlds, 12, seed=n)
    assert score.pos_rms_mm <= 1.0
    assert score.pos_p99_mm <= 3.0
    assert score.head_rms_deg <= 0.5
    assert score.swaps == 0 and score.unseen == 0
    assert tracker.last[0].markers is not None


def test_robots_in_the_overlap_are_fused_and_the_cameras_agree(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    xy = np.array([[0.0, 0.0], [0.05, 0.3], [-0.05, -0.3], [-0.5, 0.0], [0.5, 0.0], [-0.6, 0.3], [0.6, -0.3]])
    world = Scene(0.0, r.markers.ids, xy, np.linspace(-3, 3, 7))
    frames, _ = frames_of(r, world, 0, Degradations.realistic(), 1)
    poses = Tracker(CAMS, r.markers).process(frames)
    both = poses.cameras == 3
    assert both.sum() == 3
    assert poses.health.n_both == 3
    assert 0 < poses.health.disagreement_m < 1e-3  # the calibrations agree to well under a mm
    assert np.all(poses.error_m[both] < poses.error_m[~both].min())
    assert np.all((poses.quality > 0.9) & (poses.quality <= 1))


def test_lost_robot_is_reported_within_two_periods(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    ids = r.markers.ids
    tracker = Tracker(CAMS, r.markers)
    rng = np.random.default_rng(3)
    worlds = list(itertools.islice(random_walk(ids, speed=0.1, rng=4), 12))
    last_seen = None
    for k, w in enumerate(worlds):
        if k >= 5:  # robot 3 is picked up off the table
            keep = w.ids != 3
            w = Scene(w.t, w.ids[keep], w.xy[keep], w.theta[keep])
        frames, _ = frames_of(r, w, k, Degradations.realistic(), rng)
        poses = tracker.process(frames)
        if k == 4:
            last_seen = poses.t
        if k == 5:
            row = poses.index_of(3)
            assert row is not None and poses.age[row] == pytest.approx(PERIOD)  # coasting, flagged
        if 3 in poses.lost:
            assert poses.index_of(3) is None
            assert poses.t - last_seen <= 2 * PERIOD + 1e-9
            break
    else:
        pytest.fail("robot 3 was never reported lost")


def test_distractors_of_marker_colours_are_ignored(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    paint = r.markers.paint
    stuff = (
        Distractor("cup", (-0.30, 0.10), 0.04, 0.10, paint["red"]),
        Distractor("cup", (0.35, -0.15), 0.035, 0.09, paint["blue"]),
        Distractor("sticker", (-0.55, -0.30), 0.007, 0.0, paint["yellow"]),  # heading-sized
        Distractor("sticker", (0.55, 0.32), 0.015, 0.0, paint["green"]),  # body-sized
    )
    worlds = (
        Scene(w.t, w.ids, w.xy, w.theta, distractors=stuff)
        for w in random_walk(r.markers.ids, speed=0.1, min_separation=0.12, rng=5)
    )
    tracker = Tracker(CAMS, r.markers)
    rng = np.random.default_rng(5)
    score = Score()
    for k, world in enumerate(itertools.islice(worlds, 8)):
        frames, visible = frames_of(r, world, k, Degradations.realistic(), rng)
        poses = tracker.process(frames)
        score.add(poses, world, visible)
        assert len(poses) == 7  # nothing else became a robot
        spots = np.array([d.xy for d in stuff])
        assert np.hypot(*(poses.xy[:, None, :] - spots[None]).transpose(2, 0, 1)).min() > 0.03
    assert score.swaps == 0 and score.unseen == 0
    assert score.pos_rms_mm <= 1.0


def test_unmatched_blobs_are_counted_in_health(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    sticker = Distractor("sticker", (-0.5, 0.2), 0.015, 0.0, r.markers.paint["green"])
    world = Scene(0.0, r.markers.ids[:2], [[-0.2, 0.0], [0.3, 0.1]], [0.0, 1.0], distractors=(sticker,))
    frames, _ = frames_of(r, world, 0, Degradations.realistic(), 6)
    poses = Tracker(CAMS, r.markers).process(frames)
    assert poses.ids.tolist() == [1, 2]
    assert poses.health.cameras[0].unmatched_blobs == 1
    assert poses.health.cameras[0].blobs == poses.health.cameras[0].markers * 2 + 1


def test_robot_occluded_in_one_camera_is_taken_from_the_other(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    xy = np.array([[0.0, 0.1], [-0.5, 0.0], [0.5, 0.0], [-0.4, 0.3], [0.4, -0.3], [-0.6, -0.3], [0.6, 0.3]])
    arm = Occluder((0.0, 0.1), 0.06, 0.4, cameras=("cam0",))
    tracker = Tracker(CAMS, r.markers)
    rng = np.random.default_rng(7)
    for k in range(4):
        w = Scene(k * PERIOD, r.markers.ids, xy + [0.01 * k, 0.0], np.zeros(7), occluders=(arm,) if k >= 2 else ())
        frames, _ = frames_of(r, w, k, Degradations.realistic(), rng)
        poses = tracker.process(frames)
        row = poses.index_of(1)
        assert row is not None and poses.age[row] == 0
        assert poses.cameras[row] == (3 if k < 2 else 2)
        assert np.hypot(*(poses.xy[row] - w.xy[0])) < 1e-3


def test_camera_that_stops_delivering_leaves_its_area_uncovered(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    ids = r.markers.ids
    xy = np.array([[-0.6, 0.0], [-0.4, 0.3], [-0.5, -0.3], [0.0, 0.0], [0.5, 0.2], [0.6, -0.2], [0.4, -0.35]])
    tracker = Tracker(CAMS, r.markers)
    rng = np.random.default_rng(8)
    only_cam1 = {5, 6, 7}
    for k in range(8):
        w = Scene(k * PERIOD, ids, xy + [0.005 * k, 0.0], np.zeros(7))
        frames, _ = frames_of(r, w, k, Degradations.realistic(), rng)
        if k >= 3:
            frames[1] = None  # cam1 stops delivering
        poses = tracker.process(frames)
        if k < 3:
            assert poses.health.uncovered == () and len(poses) == 7
            continue
        assert poses.health.uncovered == ("cam1",)
        assert not poses.health.cameras[1].delivering and poses.health.cameras[1].frames_missing == k - 2
        # cam0 goes on: its robots stay fresh.
        for i in (1, 2, 3, 4):
            row = poses.index_of(i)
            assert row is not None and poses.age[row] == 0 and poses.cameras[row] == 1
        if k >= 5:  # last seen at k = 2: lost within two periods
            assert only_cam1 <= set(poses.lost)
            assert not only_cam1 & set(poses.ids.tolist())


def test_lighting_change_keeps_tracking(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    worlds = list(itertools.islice(random_walk(r.markers.ids, speed=0.1, rng=9), 10))
    base = Degradations.realistic()
    # The lamp over the table is switched off (60 % of the light) and the white balance drifts by
    # 6 % (about 13 degrees of hue on the worst colour: within the classes' 20 degrees).
    dim = Degradations(**{**base.to_dict(), "exposure": 0.6, "white_balance": (0.94, 1.0, 1.06)})
    tracker = Tracker(CAMS, r.markers)
    score_before, _ = run(r, iter(worlds[:5]), 5, base, seed=9, tracker=tracker)
    score_after, _ = run(r, iter(worlds[5:]), 5, dim, seed=10, tracker=tracker)
    for score in (score_before, score_after):
        assert score.swaps == 0 and score.unseen == 0
        assert score.pos_rms_mm <= 1.0 and score.head_rms_deg <= 0.5


def test_stale_and_mislabelled_frames(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    w = next(random_walk(r.markers.ids, rng=11))
    frames, _ = frames_of(r, w, 0, Degradations.none(), 0)
    tracker = Tracker(CAMS, r.markers)
    tracker.process(frames)
    again = tracker.process(frames)  # the same timestamps again: stale
    assert again.health.uncovered == ("cam0", "cam1")
    assert [c.frames_stale for c in again.health.cameras] == [1, 1]
    assert np.all(again.age > 0)
    swapped = [frames[1], frames[0]]
    with pytest.raises(VisionError, match="in the place of"):
        Tracker(CAMS, r.markers).process(swapped)


def test_track_generator_reads_sources_until_they_run_out(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    worlds = list(itertools.islice(random_walk(r.markers.ids, rng=12), 6))

    rng = np.random.default_rng(12)
    per_cam: list[list[Frame]] = [[], []]
    for k, w in enumerate(worlds):
        frames, _ = frames_of(r, w, k, Degradations.realistic(), rng)
        for c in range(2):
            per_cam[c].append(frames[c])
    sources = [ListSource(per_cam[0]), ListSource(per_cam[1][:4])]  # cam1 ends early
    out = list(Tracker(CAMS, r.markers).track(sources))
    assert len(out) == 6
    assert [p.t for p in out] == pytest.approx([w.t for w in worlds])
    assert out[-1].health.uncovered == ("cam1",)


@pytest.mark.slow
# Seed 107 of the fast run bounces a robot off the table's edge, 7.5 cm off its constant-velocity
# prediction in one tick: the motion gate covers a full reversal, so it is measured at once.
@pytest.mark.parametrize(("n", "speed", "separation", "seed"), [(30, 0.12, 0.075, 130), (7, 0.35, 0.08, 107)])
def test_no_identity_swaps_over_a_long_run(
    renderers: dict[int, Renderer], n: int, speed: float, separation: float, seed: int
) -> None:
    r = renderers[n]
    worlds = random_walk(r.markers.ids, speed=speed, min_separation=separation, rng=seed)
    score, tracker = run(r, worlds, 1500, seed=n)
    assert score.swaps == 0
    assert score.unseen == 0
    assert score.pos_rms_mm <= 1.0 and score.pos_p99_mm <= 3.0 and score.head_rms_deg <= 0.5


def test_windowed_detection_gives_the_poses_of_whole_frame_detection(renderers: dict[int, Renderer]) -> None:
    r = renderers[30]
    worlds = list(itertools.islice(random_walk(r.markers.ids, speed=0.05, min_separation=0.08, rng=13), 6))
    rng = np.random.default_rng(13)
    frames = [frames_of(r, w, k, Degradations.realistic(), rng)[0] for k, w in enumerate(worlds)]
    full = Tracker(CAMS, r.markers, TrackerConfig(full_frame_every=1))
    windowed = Tracker(CAMS, r.markers, TrackerConfig(full_frame_every=100))
    used_windows = 0
    for pair in frames:
        a, b = full.process(pair), windowed.process(pair)
        used_windows += sum(not c.full_frame for c in windowed.last)
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_allclose(a.xy, b.xy, atol=1e-9)
        np.testing.assert_allclose(a.theta, b.theta, atol=1e-9)
    assert used_windows >= 6  # after the first two ticks, windows did the work


def test_worker_threads_give_the_same_poses_and_end_on_close(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    worlds = list(itertools.islice(random_walk(r.markers.ids, rng=17), 4))
    rng = np.random.default_rng(17)
    frames = [frames_of(r, w, k, Degradations.realistic(), rng)[0] for k, w in enumerate(worlds)]
    plain = Tracker(CAMS, r.markers)
    with Tracker(CAMS, r.markers, TrackerConfig(threads=True)) as threaded:
        for pair in frames:
            a, b = plain.process(pair), threaded.process(pair)
            # One thread measures both cameras in one pass, the threads one camera each: the same
            # poses bit for bit.
            np.testing.assert_array_equal(a.ids, b.ids)
            np.testing.assert_array_equal(a.xy, b.xy)
            np.testing.assert_array_equal(a.theta, b.theta)
            np.testing.assert_array_equal(a.error_m, b.error_m)
        assert any(t.name.startswith("tracker") for t in threading.enumerate())
    assert not any(t.name.startswith("tracker") for t in threading.enumerate())
    with pytest.raises(VisionError, match="full_frame_every"):
        TrackerConfig(full_frame_every=0)
    with pytest.raises(VisionError, match="clutter_every"):
        TrackerConfig(clutter_every=0)


def test_search_step_follows_the_body_disc_in_pixels() -> None:
    """The per-tick search samples about three pixels across the smallest body disc the cameras
    see (7 px at the reference rig's 22 px discs, 4 px at the wide rig's 11-14 px); an explicit
    step is kept."""
    markers = default_markers(7)
    assert Tracker(CAMS, markers).search_step == 7
    assert Tracker(wide_rig(), markers).search_step == 4
    assert Tracker(CAMS, markers, TrackerConfig(search_downscale=3)).search_step == 3
    with pytest.raises(VisionError, match="search_downscale"):
        TrackerConfig(search_downscale=0)


def test_paced_stream_gives_the_same_poses(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    worlds = list(itertools.islice(random_walk(r.markers.ids, rng=14), 3))
    rng = np.random.default_rng(14)
    per_cam: list[list[Frame]] = [[], []]
    for k, w in enumerate(worlds):
        for c, f in enumerate(frames_of(r, w, k, Degradations.none(), rng)[0]):
            per_cam[c].append(f)

    fast = list(Tracker(CAMS, r.markers).track([ListSource(f) for f in per_cam]))
    paced = list(Tracker(CAMS, r.markers, TrackerConfig(period_s=0.01)).track([ListSource(f) for f in per_cam], pace=True))
    assert len(fast) == len(paced) == 3
    for a, b in zip(fast, paced, strict=True):
        np.testing.assert_allclose(a.xy, b.xy)


def test_synthetic_camera_going_dark_mid_stream(renderers: dict[int, Renderer]) -> None:
    r = renderers[7]
    xy = np.array([[-0.6, 0.0], [-0.4, 0.3], [-0.5, -0.3], [0.0, 0.0], [0.5, 0.2], [0.6, -0.2], [0.4, -0.35]])
    worlds = [Scene(k * PERIOD, r.markers.ids, xy + [0.004 * k, 0.0], np.zeros(7)) for k in range(8)]
    sources = [
        SyntheticSource(r, CAMS[0], worlds, Degradations.realistic(), rng=1),
        SyntheticSource(r, CAMS[1], worlds, Degradations.realistic(), rng=2, fail_after=3),
    ]
    out = list(Tracker(CAMS, r.markers).track(sources))
    assert len(out) == 8
    assert all(p.health.uncovered == () for p in out[:3])
    assert all(p.health.uncovered == ("cam1",) for p in out[3:])
    assert {5, 6, 7} <= set(out[5].lost)  # last seen at tick 2: lost two periods later at most
    assert set(out[-1].ids.tolist()) == {1, 2, 3, 4}
    assert np.all(out[-1].age == 0)


# ---------------------------------------------------------------- the wide rig (issue 13)

WIDE = wide_rig()


def wide_run(n: int, ticks: int, deg: Degradations, top: tuple[int, int, int], *, clutter: bool, seed: int) -> Score:
    """``ticks`` ticks of ``n`` robots at up to 0.15 m/s on the wide rig (0.45 px/mm)."""
    markers = default_markers(n)
    renderer = Renderer(markers, table=WIDE_TABLE_M, robot_top_bgr=top, rng=n)
    stuff = hard_clutter(markers, WIDE_TABLE_M) if clutter else ()
    worlds = random_walk(markers.ids, table=WIDE_TABLE_M, speed=0.15, min_separation=0.08, rng=seed)
    tracker = Tracker(WIDE, markers)
    rng = np.random.default_rng(seed)
    score = Score()
    for k, w in enumerate(itertools.islice(worlds, ticks)):
        w = Scene(w.t, w.ids, w.xy, w.theta, distractors=stuff)
        frames, visible = [], np.zeros(n, dtype=bool)
        for cam in WIDE:
            r = renderer.render(cam, w, deg, rng)
            frames.append(Frame(r.image, w.t, cam.name, k))
            visible |= r.truth.visible
        score.add(tracker.process(frames), w, visible)
        score.visible += int(visible.sum())
    return score


TOPS = {"light": ROBOT_TOP_BGR, "dark": DARK_TOP_BGR}


@pytest.mark.parametrize("top", ["light", "dark"])
@pytest.mark.parametrize("n", [7, 30])
@pytest.mark.parametrize("ticks", [10, pytest.param(200, marks=pytest.mark.slow)])
def test_wide_rig_normal_degradation(n: int, top: str, ticks: int) -> None:
    score = wide_run(n, ticks, Degradations.realistic(), TOPS[top], clutter=False, seed=20 + n)
    assert score.swaps == 0 and score.unseen == 0
    assert score.pos_rms_mm <= 1.0 and score.pos_p99_mm <= 3.0
    assert score.head_rms_deg <= 0.5


@pytest.mark.slow
@pytest.mark.parametrize("top", ["light", "dark"])
@pytest.mark.parametrize("n", [7, 30])
def test_wide_rig_hard_degradation(n: int, top: str) -> None:
    score = wide_run(n, 100, Degradations.hard(), TOPS[top], clutter=True, seed=40 + n)
    assert score.swaps == 0
    assert score.pos_rms_mm <= 2.0
    assert score.unseen <= 0.01 * score.visible


def test_a_robot_put_back_is_found_at_the_first_tick_it_is_visible() -> None:
    markers = default_markers(7)
    renderer = Renderer(markers, table=WIDE_TABLE_M, rng=7)
    xy = np.array([[-0.8, 0.0], [-0.4, 0.4], [-0.4, -0.4], [0.0, 0.0], [0.4, 0.4], [0.4, -0.4], [0.8, 0.0]])
    tracker = Tracker(WIDE, markers)
    rng = np.random.default_rng(15)
    for k in range(25):
        here = xy + [0.005 * k, 0.0]
        keep = np.ones(7, dtype=bool)
        if 3 <= k < 7:
            keep[2] = False  # robot 3 is picked up ...
        if k >= 7:
            here[2] = [0.5, 0.1]  # ... and put back elsewhere
        w = Scene(k * PERIOD, markers.ids[keep], here[keep], np.zeros(int(keep.sum())))
        frames = [Frame(renderer.render(c, w, Degradations.realistic(), rng).image, w.t, c.name, k) for c in WIDE]
        poses = tracker.process(frames)
        if k >= 7:
            row = poses.index_of(3)
            assert row is not None and poses.age[row] == 0, f"tick {k}"
            assert np.hypot(*(poses.xy[row] - here[2])) < 1e-3
        if k == 7:  # found in a region around the blob the coarse search could not explain
            assert not any(c.full_frame for c in tracker.last) and any(c.regions for c in tracker.last)


def test_moving_robots_cost_no_whole_frame_after_the_first_tick(renderers: dict[int, Renderer]) -> None:
    r = renderers[30]
    worlds = random_walk(r.markers.ids, speed=0.15, min_separation=0.08, rng=16)
    tracker = Tracker(CAMS, r.markers)
    rng = np.random.default_rng(16)
    score = Score()
    for k, world in enumerate(itertools.islice(worlds, 12)):
        frames, visible = frames_of(r, world, k, Degradations.realistic(), rng)
        score.add(tracker.process(frames), world, visible)
        assert all(c.full_frame for c in tracker.last) == (k == 0), f"tick {k}"
    assert score.swaps == 0 and score.unseen == 0
