"""Shared test helpers.

Property tests (hypothesis) run without a deadline: the suite must hold on a loaded machine, where
one example's wall time says nothing about the code. They are derandomised when the environment
variable ``CI`` is set.

Subprocesses are started through the :func:`spawn` fixture, which ends them (and whatever they
started) when the test ends, also when it fails.

Every test runs with ``np.seterr(all="raise", under="ignore")`` so that a silent NaN, a division by
zero or an overflow fails loudly. Underflow to a subnormal or to zero is numpy's default "ignore":
it is harmless here, and hypothesis likes to generate subnormal inputs.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import settings

# CI runs the property tests derandomised, so that a submission's CI result is reproducible; runs on
# a developer's machine keep exploring new examples (and keep the ones that failed in .hypothesis/).
settings.register_profile("local", deadline=None)
settings.register_profile("ci", derandomize=True, print_blob=True, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "local")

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


Spawn = Callable[..., "subprocess.Popen[str]"]


@pytest.fixture
def spawn() -> Iterator[Spawn]:
    """Start subprocesses that end with the test: ``spawn(argv, **popen_options)``.

    Each child runs in its own session (process group) with text pipes for stdout and stderr
    unless the options say otherwise; at teardown a child still running is killed with its whole
    process group (SIGKILL) and reaped, so nothing outlives a failed test.

    A child gets SIGINT at its default disposition (Python: ``KeyboardInterrupt``) even when
    pytest itself runs with SIGINT ignored, as a background job of a non-interactive shell does;
    otherwise a test that interrupts its child would hang on how pytest was started.
    """
    children: list[subprocess.Popen[str]] = []

    def start(argv: Sequence[str], **options: Any) -> subprocess.Popen[str]:
        options = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True} | options
        ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        if ignored:  # a Python-level handler becomes SIG_DFL in the child at exec
            signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            child = subprocess.Popen(list(argv), start_new_session=True, **options)
        finally:
            if ignored:
                signal.signal(signal.SIGINT, signal.SIG_IGN)
        children.append(child)
        return child

    yield start
    for child in children:
        if child.returncode is None:  # not reaped yet: its process group id is still its own
            try:
                os.killpg(child.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            child.communicate()
        for pipe in (child.stdin, child.stdout, child.stderr):
            if pipe is not None:
                pipe.close()
