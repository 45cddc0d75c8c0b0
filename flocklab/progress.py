"""A small progress bar for long command-line work, drawn on standard error.

Library code never draws: procedures accept a ``progress`` callback ``(done, total) -> None`` and
the command line passes :meth:`Progress.update_to` of one of these.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType
from typing import TextIO


class Progress:
    """A one-line progress bar that appears only once work has taken longer than ``delay``.

    Parameters
    ----------
    total:
        Number of steps of the work, or 0 when unknown.
    label:
        Short text in front of the bar ("images", "steps").
    stream:
        Where to draw; standard error by default.
    delay:
        Seconds of work after which the bar appears; quick runs print nothing.
    enabled:
        Draw at all. By default only when ``stream`` is a terminal, so logs and pipes stay clean.
    """

    def __init__(
        self,
        total: int,
        label: str,
        *,
        stream: TextIO | None = None,
        delay: float = 1.0,
        enabled: bool | None = None,
    ) -> None:
        self.total = int(total)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.delay = float(delay)
        self.enabled = self.stream.isatty() if enabled is None else bool(enabled)
        self.done = 0
        self.note = ""
        """Text drawn after the bar (counts the bar does not show, such as failures)."""
        self._start = time.monotonic()
        self._last_draw = 0.0
        self._drawn = False

    def update(self, n: int = 1) -> None:
        """Advance by ``n`` steps."""
        self.update_to(self.done + n, self.total)

    def update_to(self, done: int, total: int | None = None) -> None:
        """Set the number of steps done (and the total, when it became known)."""
        self.done = int(done)
        if total is not None:
            self.total = int(total)
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._start < self.delay:
            return
        if self._drawn and now - self._last_draw < 0.1 and self.done < self.total:
            return
        self._last_draw = now
        self._drawn = True
        self.stream.write("\r" + self._line(now - self._start))
        self.stream.flush()

    def _line(self, elapsed: float) -> str:
        return self._bar(elapsed) + (f", {self.note}" if self.note else "")

    def _bar(self, elapsed: float) -> str:
        if self.total > 0:
            frac = min(1.0, self.done / self.total)
            width = 30
            filled = int(round(frac * width))
            eta = elapsed / frac - elapsed if frac > 0 else float("nan")
            return (
                f"{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                f"{self.done}/{self.total} {elapsed:5.1f}s eta {eta:5.1f}s"
            )
        return f"{self.label} {self.done} {elapsed:5.1f}s"

    def close(self) -> None:
        """Finish the line so later output starts on a fresh one."""
        if self._drawn:
            self.stream.write("\r" + self._line(time.monotonic() - self._start) + "\n")
            self.stream.flush()
            self._drawn = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
