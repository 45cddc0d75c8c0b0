"""Tracks: identities by colour code and gated assignment, coasting, loss within two periods."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.errors import VisionError
from vision.poses import wrap_angle
from vision.tracks import Measurements, TrackingConfig, TrackTable

DT = 0.1


def meas(t: float, ids, xy, theta=None, err=0.0005) -> Measurements:
    ids = np.asarray(ids, dtype=np.int64)
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    th = np.zeros(ids.size) if theta is None else np.asarray(theta, dtype=float)
    return Measurements(t, ids, xy, th, np.full(ids.size, err))


def test_robots_are_born_tracked_and_keep_their_ids() -> None:
    tt = TrackTable([3, 7])
    u = tt.step(0.0, [meas(0.0, [7, 3], [[0.5, 0.0], [0.0, 0.0]])])
    assert u.seen.all() and u.alive.all()
    np.testing.assert_allclose(u.xy, [[0.0, 0.0], [0.5, 0.0]])
    assert u.cameras.tolist() == [1, 1]


def test_neighbours_crossing_never_swap_identities() -> None:
    # Two robots pass each other 1 cm apart: nearest-neighbour association would swap them.
    tt = TrackTable([1, 2])
    for k in range(20):
        t = k * DT
        x = -0.2 + 0.02 * k
        a = (x, 0.005)
        b = (-x, -0.005)
        u = tt.step(t, [meas(t, [1, 2], [a, b])])
        np.testing.assert_allclose(u.xy, [a, b], atol=1e-12)
    assert u.alive.all()


def test_lookalike_outside_the_gate_is_ignored_and_the_nearer_wins() -> None:
    tt = TrackTable([1])
    tt.step(0.0, [meas(0.0, [1], [[0.0, 0.0]])])
    # The same colour pair twice (a robot and a look-alike): the one in the gate is taken.
    u = tt.step(DT, [meas(DT, [1, 1], [[0.4, 0.3], [0.002, 0.0]])])
    np.testing.assert_allclose(u.xy[0], [0.002, 0.0])
    # The look-alike alone, far outside the gate, does not move the track.
    u = tt.step(2 * DT, [meas(2 * DT, [1], [[0.4, 0.3]])])
    assert not u.seen[0] and u.alive[0] and u.age[0] == pytest.approx(DT)
    np.testing.assert_allclose(u.xy[0], [0.004, 0.0], atol=1e-9)  # predicted, not frozen


def test_missing_robot_coasts_then_is_lost_within_two_periods() -> None:
    cfg = TrackingConfig(lost_after_s=0.2)
    tt = TrackTable([1, 2], cfg)
    for k in range(5):
        t = k * DT
        tt.step(t, [meas(t, [1, 2], [[0.01 * k, 0.0], [0.5, 0.5]])])
    t_last_seen = 4 * DT
    # Robot 1 disappears: first tick it coasts at constant velocity with a growing age.
    u = tt.step(5 * DT, [meas(5 * DT, [2], [[0.5, 0.5]])])
    assert u.alive[0] and not u.seen[0]
    assert u.age[0] == pytest.approx(DT)
    np.testing.assert_allclose(u.xy[0], [0.05, 0.0], atol=1e-9)
    assert u.error_m[0] > 0.0005
    assert not u.lost[0]
    u = tt.step(6 * DT, [meas(6 * DT, [2], [[0.5, 0.5]])])
    assert u.lost_now[0] and u.lost[0] and not u.alive[0]
    assert 6 * DT - t_last_seen <= 2 * DT + 1e-9
    # It stays reported lost, then comes back anywhere (re-born at its colour pair).
    u = tt.step(7 * DT, [meas(7 * DT, [2], [[0.5, 0.5]])])
    assert u.lost[0] and not u.lost_now[0]
    u = tt.step(8 * DT, [meas(8 * DT, [1, 2], [[-0.6, 0.3], [0.5, 0.5]])])
    assert u.alive[0] and u.seen[0] and not u.lost[0]
    np.testing.assert_allclose(u.xy[0], [-0.6, 0.3])


def test_kidnapped_robot_is_lost_then_found_at_its_new_place() -> None:
    tt = TrackTable([1])
    tt.step(0.0, [meas(0.0, [1], [[0.0, 0.0]])])
    seen_at = []
    for k in range(1, 5):
        u = tt.step(k * DT, [meas(k * DT, [1], [[0.6, 0.0]])])
        seen_at.append(bool(u.seen[0]))
    assert seen_at == [False, False, True, True]
    assert u.xy[0, 0] == pytest.approx(0.6)


def test_two_cameras_are_fused_and_a_conflicting_camera_is_overruled() -> None:
    tt = TrackTable([1])
    u = tt.step(0.0, [meas(0.0, [1], [[0.0, 0.0]]), meas(0.0, [1], [[0.002, 0.0]])])
    assert u.cameras[0] == 3
    assert u.xy[0, 0] == pytest.approx(0.001)
    assert u.fused.median_disagreement_m == pytest.approx(0.002)
    # Camera 1 sees a look-alike 5 cm off (beyond the merge gate, inside the motion gate).
    u = tt.step(DT, [meas(DT, [1], [[0.01, 0.0]]), meas(DT, [1], [[0.06, 0.0]])])
    assert u.cameras[0] == 1
    assert u.xy[0, 0] == pytest.approx(0.01)


def test_markers_are_moved_to_the_tick_time_along_the_velocity() -> None:
    tt = TrackTable([1])
    for k in range(4):
        t = k * DT
        tt.step(t, [meas(t, [1], [[0.1 * t, 0.0]])])  # 0.1 m/s along x
    t = 4 * DT
    # Camera 1's frame is 20 ms older than the tick.
    u = tt.step(t, [meas(t, [1], [[0.1 * t, 0.0]]), meas(t - 0.02, [1], [[0.1 * (t - 0.02), 0.0]])])
    assert u.fused.disagreement_m[0] < 2e-4


def test_time_going_backwards_is_an_error() -> None:
    tt = TrackTable([1])
    tt.step(1.0, [meas(1.0, [1], [[0.0, 0.0]])])
    with pytest.raises(VisionError, match="backwards"):
        tt.step(0.5, [meas(0.5, [1], [[0.0, 0.0]])])


def test_config_is_validated() -> None:
    with pytest.raises(VisionError, match="lost_after_s"):
        TrackingConfig(lost_after_s=0)
    with pytest.raises(VisionError, match="velocity_gain"):
        TrackingConfig(velocity_gain=1.5)
    with pytest.raises(VisionError, match="distinct"):
        TrackTable([1, 1])


def test_unknown_ids_and_empty_ticks() -> None:
    tt = TrackTable([1])
    u = tt.step(0.0, [meas(0.0, [99], [[0.0, 0.0]]), Measurements.empty(0.0)])
    assert not u.alive.any() and not u.lost.any()
    assert u.xy.shape == (1, 2)


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 12), st.integers(0, 2**32 - 1))
def test_association_does_not_depend_on_the_order_of_the_markers(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    ids = np.arange(1, n + 1)
    xy = rng.uniform(-0.5, 0.5, (n, 2))
    a, b = TrackTable(ids), TrackTable(ids)
    for k in range(3):
        t = k * DT
        xy = xy + rng.normal(0, 0.005, (n, 2))
        perm = rng.permutation(n)
        ua = a.step(t, [meas(t, ids, xy)])
        ub = b.step(t, [meas(t, ids[perm], xy[perm])])
        np.testing.assert_allclose(ua.xy, ub.xy)
        np.testing.assert_allclose(ua.xy, xy)


def test_wrap_angle_keeps_to_minus_pi_inclusive() -> None:
    edges = np.array([np.pi, -np.pi, np.nextafter(-np.pi, -4.0), 3 * np.pi, -3 * np.pi, np.nan])
    w = wrap_angle(edges)
    assert np.all((w[:-1] >= -np.pi) & (w[:-1] < np.pi)) and np.isnan(w[-1])
    assert w[0] == -np.pi and w[1] == -np.pi


@settings(max_examples=100, deadline=None)
@given(st.floats(-50, 50, allow_subnormal=False))
def test_wrap_angle(a: float) -> None:
    w = float(wrap_angle(np.array(a)))
    assert -np.pi <= w < np.pi
    assert np.cos(w) == pytest.approx(np.cos(a), abs=1e-9)
    assert np.sin(w) == pytest.approx(np.sin(a), abs=1e-9)
