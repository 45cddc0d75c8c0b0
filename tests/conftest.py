"""Shared test helpers.

Property tests (hypothesis) are derandomised when the environment variable ``CI`` is set.

Every test runs with ``np.seterr(all="raise", under="ignore")`` so that a silent NaN, a division by
zero or an overflow fails loudly. Underflow to a subnormal or to zero is numpy's default "ignore":
it is harmless here, and hypothesis likes to generate subnormal inputs.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# CI runs the property tests derandomised, so that a submission's CI result is reproducible; runs on
# a developer's machine keep exploring new examples (and keep the ones that failed in .hypothesis/).
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"


@pytest.fixture(autouse=True)
def _numpy_errors_raise() -> Iterator[None]:
    old = np.seterr(all="raise", under="ignore")
    try:
        yield
    finally:
        np.seterr(**old)


@pytest.fixture
def shared_dir() -> Path:
    """``../shared`` beside the repository; tests that need it skip with a reason if absent."""
    if not SHARED.is_dir():
        pytest.skip(f"shared material not found at {SHARED} (it lies beside the repository)")
    return SHARED
