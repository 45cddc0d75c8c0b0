"""The progress bar: silent on quick work, drawn on long work, finishing its line."""

from __future__ import annotations

import io

from flocklab.progress import Progress


def test_quick_work_prints_nothing() -> None:
    out = io.StringIO()
    with Progress(10, "steps", stream=out, delay=60.0, enabled=True) as bar:
        for _ in range(10):
            bar.update()
    assert out.getvalue() == ""


def test_long_work_draws_and_ends_the_line() -> None:
    out = io.StringIO()
    with Progress(4, "images", stream=out, delay=0.0, enabled=True) as bar:
        for _ in range(4):
            bar.update()
    text = out.getvalue()
    assert "images" in text and "4/4" in text
    assert text.endswith("\n")


def test_disabled_when_not_a_terminal() -> None:
    out = io.StringIO()  # StringIO is not a tty
    with Progress(3, "x", stream=out, delay=0.0) as bar:
        bar.update(3)
    assert out.getvalue() == ""
