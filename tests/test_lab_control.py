"""The lab's control step: the robots' commands equal the per-robot law on each one's local view."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.controller import NSBController
from control.interface import Obstacles, Rendezvous
from control.local_view import sense
from control.params import NSBParams
from control.vehicles import Unicycle
from flocklab.lab_control import ControlInput, LocalControl
from flocklab.loop import LoopSettings, _Outbox
from recordings.from_control import local_views_payload
from robots.model import KheperaModel


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 12), seed=st.integers(0, 2**32 - 1), spread=st.sampled_from([0.3, 0.6, 1.2]),
       obstacle=st.booleans())
def test_each_controlled_robot_gets_the_per_robot_law_on_its_own_local_view(
        n: int, seed: int, spread: float, obstacle: bool) -> None:
    rng = np.random.default_rng(seed)
    ids = np.arange(1, n + 1) * 2  # ids are not rows
    xy = rng.random((n, 2)) * spread
    active = rng.random(n) < 0.7
    params = NSBParams()
    rendezvous = Rendezvous(np.array([0.1, 0.2]))
    obstacles = Obstacles(np.array([[0.2, 0.2]]), np.array([0.08])) if obstacle else Obstacles.none(2)
    vehicle = Unicycle(KheperaModel())
    control = LocalControl(ids, params, vehicle, rendezvous=rendezvous, obstacles=obstacles)
    inp = ControlInput(1.5, ids, xy, rng.uniform(-np.pi, np.pi, n), active)
    step = control.step(inp, np.zeros((n, 2)))
    robot = NSBController(params)
    for j in range(n):
        if not active[j]:
            assert not step.controlled[j] and not step.wheels[j].any()
            continue
        expected = robot.command(sense(j, xy, 1.5, rendezvous, obstacles, params.r))
        np.testing.assert_allclose(step.velocity[j], expected.velocity, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(step.tasks[j], expected.tasks)
        np.testing.assert_array_equal(step.targets[j], expected.targets)
    if active.any():  # the controllers' r-graph gives the local views the recording would search for
        assert local_views_payload(ids, xy, params.r, pairs=step.pairs) == local_views_payload(ids, xy, params.r)
    else:
        assert step.pairs is None


def test_local_views_refuse_the_r_graph_of_other_positions() -> None:
    xy = np.array([[0.0, 0.0], [0.2, 0.0], [0.5, 0.0]])
    params = NSBParams()
    control = LocalControl([1, 2, 3], params, Unicycle(KheperaModel()))
    step = control.step(ControlInput(0.0, np.array([1, 2, 3]), xy, np.zeros(3), np.ones(3, bool)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="r-graph"):
        local_views_payload([1, 2], xy[:2], params.r, pairs=step.pairs)
    with pytest.raises(ValueError, match="r-graph"):
        local_views_payload([1, 2, 3], xy, params.r / 2, pairs=step.pairs)


@pytest.mark.parametrize("field", ["opencv_threads", "switch_interval"])
def test_loop_settings_name_a_bad_field(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        LoopSettings(robot_ids=(1,), **{field: 0})


@pytest.mark.parametrize("hold", [-0.01, 0.08, math.nan])
def test_loop_settings_refuse_a_reply_hold_past_the_command_period(hold: float) -> None:
    with pytest.raises(ValueError, match="reply_hold"):
        LoopSettings(robot_ids=(1,), command_period=0.08, reply_hold=hold)


def test_the_command_tick_holds_the_replies_until_the_vision_tick_publishes() -> None:
    outbox = _Outbox(2, stale_after=0.25)
    outbox.hold()  # a vision tick is released
    done = threading.Event()
    waiter = threading.Thread(target=lambda: (outbox.wait_published(30.0), done.set()))
    waiter.start()
    try:
        assert not done.wait(0.2)
        outbox.publish(np.zeros((2, 2), dtype=np.int64), np.ones(2, dtype=bool), np.zeros(2), 0.0)
        assert done.wait(10.0)
    finally:
        outbox.release()
        waiter.join(10.0)
    outbox.wait_published(30.0)  # no vision tick computing: at once (else this test takes 30 s)
