"""The scene: validation that names what is wrong, read-only arrays, and an exact plain-data round trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.errors import VisionError
from vision.scene import Distractor, Occluder, Scene


def test_a_scene_holds_read_only_arrays_of_the_right_shapes() -> None:
    s = Scene(t=1, ids=[3, 1], xy=[0.1, 0.2, 0.3, 0.4], theta=[0.0, 1.0])
    assert s.t == 1.0 and s.ids.dtype == np.int64 and s.xy.shape == (2, 2)
    assert s.obstacles.shape == (0, 3) and s.bounds is None and s.n_robots == 2
    with pytest.raises(ValueError):
        s.xy[0, 0] = 5.0
    empty = Scene(0.0, [], np.empty((0, 2)), [])
    assert empty.n_robots == 0 and empty.xy.shape == (0, 2)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"ids": [1, 2], "xy": [[0, 0]], "theta": [0]}, "disagree"),
        ({"ids": [1, 1], "xy": [[0, 0], [1, 1]], "theta": [0, 0]}, "repeated"),
        ({"ids": [-1], "xy": [[0, 0]], "theta": [0]}, "non-negative"),
        ({"ids": [1], "xy": [[math.nan, 0]], "theta": [0]}, "finite"),
        ({"ids": [1], "xy": [[0, 0]], "theta": [math.inf]}, "finite"),
        ({"ids": [1], "xy": [[0, 0, 0]], "theta": [0]}, "expected"),
        ({"ids": [1], "xy": [[0, 0]], "theta": [0], "obstacles": [[0, 0, 0]]}, "radius > 0"),
        ({"ids": [1], "xy": [[0, 0]], "theta": [0], "obstacles": [[0, 0]]}, "expected"),
        ({"ids": [1], "xy": [[0, 0]], "theta": [0], "bounds": (0, 0, 1)}, "bounds"),
        ({"ids": [1], "xy": [[0, 0]], "theta": [0], "bounds": (1, 0, 0, 1)}, "x0 < x1"),
        ({"ids": [1], "xy": [[0, 0]], "theta": [0], "bounds": (0, 0, 1, math.nan)}, "bounds"),
    ],
)
def test_bad_scenes_are_refused_with_a_reason(kwargs: dict, message: str) -> None:
    with pytest.raises(VisionError, match=message):
        Scene(t=0.0, **kwargs)


def test_a_bad_time_or_extra_is_refused() -> None:
    with pytest.raises(VisionError, match="finite"):
        Scene(math.nan, [1], [[0, 0]], [0])
    with pytest.raises(VisionError, match="radius_m"):
        Distractor("cup", (0, 0), 0.0, 0.1, (0, 0, 200))
    with pytest.raises(VisionError, match="xy"):
        Occluder((0.0, math.nan), 0.1, 0.5)
    with pytest.raises(VisionError, match="plain data lacks theta"):
        Scene.from_dict({"t": 0.0, "ids": [], "xy": []})


def test_scenes_compare_by_value() -> None:
    a = Scene(0.0, [1], [[0.0, 0.0]], [0.0], bounds=(-1, -1, 1, 1))
    assert a == Scene(0.0, [1], [[0.0, 0.0]], [0.0], bounds=(-1.0, -1.0, 1.0, 1.0))
    assert a != Scene(0.0, [1], [[0.0, 0.0]], [0.0])
    assert a != Scene(0.0, [1], [[0.0, 1e-12]], [0.0], bounds=(-1, -1, 1, 1))
    assert a != "a scene"


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-6, 1e3, allow_nan=False, allow_infinity=False)
colour = st.tuples(*[st.integers(0, 255)] * 3)


@st.composite
def scenes(draw: st.DrawFn) -> Scene:
    n = draw(st.integers(0, 8))
    ids = draw(st.lists(st.integers(0, 2**40), min_size=n, max_size=n, unique=True))
    xy = draw(st.lists(st.tuples(finite, finite), min_size=n, max_size=n))
    theta = draw(st.lists(finite, min_size=n, max_size=n))
    obstacles = draw(st.lists(st.tuples(finite, finite, positive), max_size=4))
    bounds = draw(st.none() | st.tuples(finite, finite, positive, positive).map(
        lambda b: (b[0], b[1], b[0] + b[2], b[1] + b[3])).filter(lambda b: b[0] < b[2] and b[1] < b[3]))
    distractors = draw(st.lists(st.builds(Distractor, st.sampled_from(["cup", "sheet"]), st.tuples(finite, finite),
                                          positive, st.floats(0, 1), colour), max_size=2))
    occluders = draw(st.lists(st.builds(Occluder, st.tuples(finite, finite), positive, positive, colour,
                                        st.none() | st.lists(st.sampled_from(["cam0", "cam1"]), max_size=2).map(tuple)),
                              max_size=2))
    return Scene(draw(finite), ids, np.array(xy, dtype=float).reshape(-1, 2), theta, np.array(obstacles).reshape(-1, 3),
                 bounds, tuple(distractors), tuple(occluders))


@settings(deadline=None, max_examples=60)
@given(scenes())
def test_the_plain_data_form_round_trips_exactly_also_through_json(scene: Scene) -> None:
    d = scene.to_dict()
    assert Scene.from_dict(d) == scene
    text = json.dumps(d, allow_nan=False)
    again = Scene.from_dict(json.loads(text))
    assert again == scene
    assert again.to_dict() == d
    np.testing.assert_array_equal(again.xy, scene.xy)
