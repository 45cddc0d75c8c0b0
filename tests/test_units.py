"""Encoder pulses: counts and metres, the 32-bit wrap and its unwrapping."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.units import EncoderUnwrapper, counts_to_metres, metres_to_counts, wrap_delta, wrap_int32


def test_counts_and_metres() -> None:
    assert counts_to_metres(12000) == pytest.approx(1.0)
    assert counts_to_metres([12, -24]).tolist() == pytest.approx([0.001, -0.002])
    assert metres_to_counts([0.001, 1.0]).tolist() == [12, 12000]
    assert counts_to_metres(np.empty((0, 2))).shape == (0, 2)


@settings(max_examples=300, deadline=None)
@given(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1))
def test_wrap_delta_recovers_true_change(start: int, change: int) -> None:
    new = int(wrap_int32(start + change))
    assert -(2**31) <= new < 2**31
    assert int(wrap_delta(new, start)) == change


@settings(max_examples=100, deadline=None)
@given(
    st.integers(-(2**31), 2**31 - 1),
    st.lists(st.integers(-(2**20), 2**20), min_size=1, max_size=50),
)
def test_unwrapper_totals_follow_the_true_path(start: int, steps: list[int]) -> None:
    unwrapper = EncoderUnwrapper()
    true = start
    assert unwrapper.update([wrap_int32(true), wrap_int32(-true)]).tolist() == [
        true,
        int(wrap_int32(-true)),
    ]
    for step in steps:
        true += step
        totals = unwrapper.update([wrap_int32(true), wrap_int32(-true)])
        assert totals.tolist() == [true, -true + start + int(wrap_int32(-start))]


def test_unwrapper_crosses_the_wrap_and_resets() -> None:
    unwrapper = EncoderUnwrapper()
    unwrapper.update([2**31 - 100])
    assert unwrapper.update([-(2**31) + 100]).tolist() == [2**31 + 100]
    unwrapper.reset()
    assert unwrapper.update([5]).tolist() == [5]
    with pytest.raises(ValueError, match="shape"):
        unwrapper.update([1, 2])
